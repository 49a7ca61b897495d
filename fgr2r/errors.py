"""The one error type for bad input: it names the file, the item and the field."""

from __future__ import annotations


class DataError(ValueError):
    """Bad input data: a malformed file, an unknown scan or viewpoint, a missing feature.

    The message always starts with the file (when there is one), then the item and the field,
    so a user can go straight to the offending line.
    """

    def __init__(self, message: str, *, file: str | None = None, item: str | None = None,
                 field: str | None = None):
        where = []
        if file is not None:
            where.append(str(file))
        if item is not None:
            where.append(f"item {item}")
        if field is not None:
            where.append(f"field '{field}'")
        self.file, self.item, self.field = file, item, field
        super().__init__(f"{': '.join(where)}: {message}" if where else message)


def read_json(path, missing: str = "no such file"):
    """Parse a JSON file; a missing file or malformed JSON is one :class:`DataError` naming the
    file (and the line and column of a syntax error). ``missing`` is the message for a missing file."""
    import json
    from pathlib import Path

    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise DataError(missing, file=str(path)) from None
    except UnicodeDecodeError as exc:
        raise DataError(f"not UTF-8 text ({exc.reason})", file=str(path)) from None
    try:
        return json.loads(text)
    except json.JSONDecodeError as exc:
        raise DataError(f"malformed JSON ({exc.msg} at line {exc.lineno}, column {exc.colno})",
                        file=str(path)) from None


def run_command(action, *also: type[BaseException], interrupted: str = "interrupted") -> int:
    """Run a command-line ``action`` (no arguments, returns an exit code or None) and return its
    exit code. Bad input — a :class:`DataError` or one of the exception types ``also`` — is one
    line ``error: ...`` on stderr and code 2 (argparse's code for a bad command line), never a
    traceback; Ctrl-C prints ``interrupted`` and gives 130. Every ``python -m fgr2r.*`` command
    ends this way."""
    import sys

    try:
        code = action()
    except (DataError, *also) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(interrupted, file=sys.stderr)
        return 130
    return 0 if code is None else int(code)
