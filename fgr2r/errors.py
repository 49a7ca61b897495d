"""The one error type for bad input: it names the file, the item and the field."""

from __future__ import annotations

import argparse
import errno
import math
import os
import sys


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
    except OSError as exc:  # a directory, no permission
        raise os_error(exc, path) from None
    try:
        return json.loads(text)
    except json.JSONDecodeError as exc:
        raise DataError(f"malformed JSON ({exc.msg} at line {exc.lineno}, column {exc.colno})",
                        file=str(path)) from None
    except RecursionError:
        raise DataError("JSON nested too deeply to be an fgr2r data file", file=str(path)) from None


def os_error(exc: OSError, path: str | os.PathLike | None = None) -> DataError:
    """A failed read or write as one :class:`DataError` naming the file, e.g. ``out.json: No space
    left on device``; ``path`` defaults to the error's own file name."""
    name = path if path is not None else exc.filename
    reason = "is a directory, not a file" if exc.errno == errno.EISDIR else (exc.strerror or str(exc))
    return DataError(reason, file=None if name is None else str(name))


def run_command(action, *also: type[BaseException], interrupted: str = "interrupted") -> int:
    """Run a command-line ``action`` (no arguments, returns an exit code or None) and return its
    exit code. Bad input — a :class:`DataError` or one of the exception types ``also`` — is one
    line ``error: ...`` on stderr and code 2 (argparse's code for a bad command line), never a
    traceback, and so is an OSError (a full disk, a read-only folder, a path that is a folder); Ctrl-C prints ``interrupted`` and gives 130. Every ``python -m fgr2r.*`` command
    ends this way."""
    try:
        code = action()
    except (DataError, *also) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:  # the machine refused a read or write (a full disk, a read-only folder)
        print(f"error: {os_error(exc)}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(interrupted, file=sys.stderr)
        return 130
    return 0 if code is None else int(code)


class ArgumentParser(argparse.ArgumentParser):
    """argparse, with a bad command line as one line ``error: <prog>: <what> (see --help)`` and
    exit code 2, like every other bad input (argparse prints the usage first). Subcommand
    parsers inherit it. A ``description`` taken from a docstring's first paragraph is one
    paragraph in ``--help``, reflowed (not cut at the docstring's first line break)."""

    def __init__(self, *args, description: str | None = None, **kwargs):
        if description is not None:
            description = " ".join(description.split())
        super().__init__(*args, description=description, **kwargs)

    def error(self, message: str):
        print(f"error: {self.prog}: {message} (see --help)", file=sys.stderr)
        sys.exit(2)


def count(minimum: int = 1):
    """An argparse ``type``: an integer >= ``minimum`` (a count of paths, episodes, workers)."""
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
        if value < minimum:
            raise argparse.ArgumentTypeError(f"{value} is below the least allowed value, {minimum}")
        return value
    parse.__name__ = "count"
    return parse


def number(minimum: float | None = None, maximum: float | None = None, above: float | None = None):
    """An argparse ``type``: a finite float (NaN and infinity refused) within the bounds given
    (``minimum``/``maximum`` inclusive, ``above`` exclusive)."""
    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
        if not math.isfinite(value):
            raise argparse.ArgumentTypeError(f"{text!r} is not a finite number")
        if minimum is not None and value < minimum:
            raise argparse.ArgumentTypeError(f"{value:g} is below the least allowed value, {minimum:g}")
        if maximum is not None and value > maximum:
            raise argparse.ArgumentTypeError(f"{value:g} is above the largest allowed value, {maximum:g}")
        if above is not None and value <= above:
            raise argparse.ArgumentTypeError(f"{value:g} must be above {above:g}")
        return value
    parse.__name__ = "number"
    return parse
