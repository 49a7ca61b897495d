"""Safe writes: every file fgr2r writes goes through :func:`atomic_path` (or its text and JSON
forms), so that the final path holds either the old content or the complete new content.

The new content goes to a temporary file in the target's directory (same filesystem, so the
rename is atomic), named ``.<name>.<host>.<pid>-<random>.partial<suffix>`` (the target's suffix last,
so writers that pick a format from it, ``np.save`` or ``savefig``, see the right one). It is
renamed over the target only when the writer finished; on any failure (an exception, a full
disk, Ctrl-C) it is removed. A process killed with SIGKILL cannot remove its temporary file:
the next write to the same target, and the next training start in a run directory
(:func:`remove_stale_temps`), delete the ones whose process is gone (only this machine's: on a
shared filesystem another machine's process ids mean nothing here).

A target that exists and is not a regular file (a directory, a device such as ``/dev/null``, a
FIFO, a symlink to one of those) is refused: a rename would replace it. A symlink to a regular
file is written through (the file it names is replaced, the link stays).

A command never writes over what it read: its writes name their ``inputs``, and a target that is
one of them (the same resolved path, or the same file by device and inode: a symlink, a hard
link, a bind mount) is refused before any work (:func:`check_not_input`).
"""

from __future__ import annotations

import errno
import json
import os
import re
import secrets
import shutil
import socket
import stat
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from fgr2r.errors import DataError, os_error

HOST = re.sub(r"[^A-Za-z0-9-]", "-", socket.gethostname()) or "host"
# .<name>.<host>.<pid>-<6 hex>.partial<suffix>; the legacy forms are what earlier versions left behind:
# <stem>.tmp<pid> (checkpoints), .<name>.<pid>.tmp, <stem>.<pid>.tmp.npz, .<name>.tmp-<pid>-<hex>
_TEMP = re.compile(r"^\.(?P<name>.+)\.(?P<host>[A-Za-z0-9-]+)\.(?P<pid>\d+)-[0-9a-f]{6}\.partial(\.[^.]*)?$")
_LEGACY = (re.compile(r"^(?P<name>.+)\.tmp(?P<pid>\d+)$"),
           re.compile(r"^\.(?P<name>.+)\.(?P<pid>\d+)\.tmp(\.json)?$"),
           re.compile(r"^(?P<name>.+)\.(?P<pid>\d+)\.tmp\.npz$"),
           re.compile(r"^\.(?P<name>.+)\.tmp-(?P<pid>\d+)-[0-9a-f]{8}$"))


def temp_path(target: Path) -> Path:
    """A fresh temporary name beside ``target`` (see the module docstring)."""
    return target.parent / f".{target.name}.{HOST}.{os.getpid()}-{secrets.token_hex(3)}.partial{target.suffix}"


def _same(a: Path, b: Path) -> bool:
    """``a`` and ``b`` are one file or folder: the same resolved path, or the same inode."""
    if a.resolve() == b.resolve():
        return True
    try:
        return os.path.samefile(a, b)
    except OSError:  # one of them does not exist (yet)
        return False


def check_not_input(target: str | os.PathLike, inputs=(), folder: bool = False) -> None:
    """Refuse (one :class:`DataError` naming ``target``) to write ``target`` when it is one of
    ``inputs`` (paths; None entries are skipped) by resolved path or by inode, so that no command
    replaces a file it read, through a symlink or a hard link included. With ``folder`` the
    target is a folder that is replaced as a whole: an input inside it is refused too."""
    target = Path(target)
    for src in inputs:
        if src is None:
            continue
        src = Path(src)
        inside = folder and any(_same(target, p) for p in Path(src).resolve().parents)
        if _same(target, src) or inside:
            what = "holds" if inside and not _same(target, src) else "is"
            raise DataError(f"{what} an input of this command ({src}): writing it would replace what was read; "
                            "give another output", file=str(target))


def checked_target(path: str | os.PathLike, inputs=()) -> Path:
    """``path`` as a write target, its parent folders created. Refused (one :class:`DataError`):
    one of ``inputs`` (:func:`check_not_input`), an existing non-regular file, a symlink to one
    or to nothing, a parent that is a file. A symlink to a regular file resolves to that file."""
    path = Path(path)
    check_not_input(path, inputs)
    if path.is_symlink() or path.exists():
        try:
            mode = os.stat(path).st_mode  # follows symlinks
        except FileNotFoundError:
            raise DataError("is a symlink to nothing; give a file path", file=str(path)) from None
        if stat.S_ISDIR(mode):
            raise DataError("is a directory; give a file path", file=str(path))
        if not stat.S_ISREG(mode):
            raise DataError("is not a regular file (a device, FIFO or socket); refusing to replace it",
                            file=str(path))
        path = path.resolve()
    parent = path.parent
    try:
        parent.mkdir(parents=True, exist_ok=True)
    except (FileExistsError, NotADirectoryError):
        blocker = next((p for p in (parent, *parent.parents) if p.exists() and not p.is_dir()), parent)
        raise DataError(f"cannot write here: {blocker} is a file, not a folder", file=str(path)) from None
    except OSError as exc:
        raise os_error(exc, parent) from None
    return path


def _remove(path: Path) -> None:
    try:
        if path.is_dir() and not path.is_symlink():
            shutil.rmtree(path, ignore_errors=True)
        else:
            path.unlink(missing_ok=True)
    except OSError:
        pass


@contextmanager
def atomic_path(path: str | os.PathLike, inputs=()) -> Iterator[Path]:
    """``with atomic_path(out) as tmp: write(tmp)``: the writer writes ``tmp`` (a file or a
    folder); on a normal exit it replaces ``out``, on any exception (KeyboardInterrupt
    included) it is removed and ``out`` is untouched. An OSError of the writer (a full disk, a
    read-only folder), or torch's RuntimeError around one (``torch.save`` reports a failed
    write as ``RuntimeError: ... file write failed``), becomes one :class:`DataError` naming
    ``out``. ``inputs``: see :func:`check_not_input`."""
    target = checked_target(path, inputs)
    remove_stale_temps(target.parent, name=target.name)
    tmp = temp_path(target)
    try:
        yield tmp
        if not tmp.exists():
            raise DataError("the writer produced nothing", file=str(target))
        os.replace(tmp, target)
    except OSError as exc:
        _remove(tmp)
        raise os_error(exc, target) from None
    except RuntimeError as exc:
        _remove(tmp)
        cause = _os_cause(exc)
        if cause is None:
            raise
        raise os_error(cause, target) from None
    except BaseException:
        _remove(tmp)
        raise


def _os_cause(exc: BaseException) -> OSError | None:
    """The OSError behind a writer's RuntimeError: one in its chain, or torch's own report of a
    failed write (its C++ writer keeps no errno: ``PytorchStreamWriter failed writing file ...:
    file write failed``), read as a full disk when the folder has no space left."""
    seen: BaseException | None = exc
    while seen is not None:
        if isinstance(seen, OSError):
            return seen
        seen = seen.__cause__ or seen.__context__
    text = str(exc)
    if "No space left" in text:
        return OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
    if "write failed" in text or "failed writing" in text or "unexpected pos" in text:
        return OSError(errno.EIO, "the write failed (torch: file write failed; is the disk full?)")
    return None


def write_text(path: str | os.PathLike, text: str, encoding: str = "utf-8", *, inputs=()) -> Path:
    """Write ``text`` to ``path`` atomically; returns the path written (a symlink's file).
    ``inputs``: see :func:`check_not_input`."""
    with atomic_path(path, inputs) as tmp:
        tmp.write_text(text, encoding=encoding)
    return checked_target(path)


def write_json(path: str | os.PathLike, obj, *, inputs=(), **dumps) -> Path:
    """``json.dumps(obj, **dumps)`` to ``path`` atomically (serialised first: an object JSON
    cannot hold fails before anything is written). ``inputs``: see :func:`check_not_input`."""
    return write_text(path, json.dumps(obj, **dumps), inputs=inputs)


def _pid_alive(pid: int) -> bool:
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except OSError:  # EPERM: alive, another user's
        return True
    return True


def remove_stale_temps(directory: str | os.PathLike, name: str | None = None, recursive: bool = False) -> list[Path]:
    """Delete the temporary files (and folders) that killed writers left in ``directory`` (only
    those of ``name`` when given; every subfolder too with ``recursive``): those whose process
    is no longer running. Returns what was removed."""
    directory = Path(directory)
    removed: list[Path] = []
    try:
        entries = list(os.scandir(directory))
    except OSError:
        return removed
    for entry in entries:
        match = _TEMP.match(entry.name) or next((m for p in _LEGACY if (m := p.match(entry.name))), None)
        if match is not None and (name is None or match["name"] in (name, Path(name).stem)) \
                and match.groupdict().get("host", HOST) == HOST and not _pid_alive(int(match["pid"])):
            _remove(Path(entry.path))
            removed.append(Path(entry.path))
        elif recursive and entry.is_dir(follow_symlinks=False):
            removed += remove_stale_temps(entry.path, name, recursive)
    return removed


def save_figure(fig, path: str | os.PathLike, **savefig) -> Path:
    """``fig.savefig(path)`` atomically; the format is the path's suffix (png without one)."""
    target = Path(path)
    with atomic_path(target) as tmp:
        fig.savefig(tmp, format=target.suffix[1:] or "png", **savefig)
    return target
