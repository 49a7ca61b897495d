"""The converted store directory: ``features.npy`` (N, 36, D) float32 + ``keys.json``.

:class:`MemmapFeatureStore` opens one memory-mapped, read-only (opening reads only ``keys.json``
and the .npy header); :func:`write_memmap_store` writes one atomically (a temp directory beside
``OUT_DIR``, renamed at the end), streaming rows through small mapped windows. The TSV converter
(:func:`fgr2r.data.features.tsv.convert_tsv`) writes through the same writer.
"""

from __future__ import annotations

import errno
import json
import os
import shutil
import tempfile
from pathlib import Path
from typing import Iterable, Iterator, Sequence

import numpy as np

from fgr2r.atomic import remove_stale_temps, temp_path
from fgr2r.data.features.store import (
    NUM_VIEWS,
    FeatureStore,
    check_finite_row,
    first_non_finite,
)
from fgr2r.errors import DataError, read_json

FEATURES_FILE = "features.npy"
KEYS_FILE = "keys.json"


class MemmapFeatureStore(FeatureStore):
    """A converted store directory (``features.npy`` + ``keys.json``), memory-mapped read-only.

    Opening parses only ``keys.json`` and the .npy header; ``array`` is an ``np.memmap``
    (N, 36, D) float32 whose pages are read when indexed. A store whose ``keys.json`` does not
    say that the writer checked every value finite (``"finite": true``; stores of earlier
    versions, or written by other tools), or whose ``features.npy`` changed after it, is read
    once at opening and refused when a value is NaN or infinite, naming the viewpoint and view. Stores written by this version carry
    one zero view row (D float32) after the array in ``features.npy``, which numpy ignores and
    :meth:`flat_with_padding_row` maps; stores without it work the same, a little slower.
    """

    def __init__(self, path: str | os.PathLike):
        self.path = Path(path)
        name = str(self.path)
        if not self.path.is_dir():
            what = "is not a directory" if self.path.exists() else "does not exist"
            raise DataError(f"feature store {what} (expected a directory with {FEATURES_FILE} "
                            f"and {KEYS_FILE}; make one with `python -m fgr2r.features "
                            "convert-tsv IN.tsv OUT_DIR`)", file=name)
        meta = _read_keys_json(self.path / KEYS_FILE)
        array = self._open("r")
        if array.ndim != 3 or array.shape != (len(meta["keys"]), NUM_VIEWS, meta["dim"]):
            raise DataError(f"array shape {array.shape} does not match {KEYS_FILE} "
                            f"({len(meta['keys'])} keys, {NUM_VIEWS} views, dim {meta['dim']})",
                            file=str(self.path / FEATURES_FILE))
        super().__init__(meta["keys"], array, name=name)
        self.source: str = meta.get("source", "")
        if not _checked_by_writer(meta, self.path):
            _check_finite(array, meta["keys"], str(self.path / FEATURES_FILE))

    def _open(self, mode: str) -> np.memmap:
        file = self.path / FEATURES_FILE
        try:
            array = np.load(file, mmap_mode=mode, allow_pickle=False)
        except FileNotFoundError:
            raise DataError("missing (the store directory is incomplete)", file=str(file)) from None
        except (ValueError, OSError, EOFError) as exc:
            raise DataError(f"not a readable .npy array ({exc})", file=str(file)) from None
        if not isinstance(array, np.memmap):  # e.g. an .npz archive saved under this name
            raise DataError("not a plain .npy array", file=str(file))
        return array

    def flat_with_padding_row(self) -> np.memmap | None:
        """The (N * 36 + 1, D) data plus the file's trailing zero view row, mapped copy-on-write,
        when ``features.npy`` has that row (written since the padding row was introduced)."""
        n, _, dim = self.array.shape
        file, offset = self.path / FEATURES_FILE, self.array.offset
        rows = n * NUM_VIEWS + 1
        if n == 0 or file.stat().st_size < offset + rows * dim * 4:
            return None
        flat = np.memmap(file, dtype=np.float32, mode="c", shape=(rows, dim), offset=offset)
        return flat if not flat[-1].any() else None

    def copy_on_write_array(self) -> np.memmap:
        """The same (N, 36, D) data mapped copy-on-write (``mmap_mode='c'``): writable for
        ``torch.from_numpy`` without copying; writes stay private and never reach the file."""
        return self._open("c")


def _checked_by_writer(meta: dict, path: Path) -> bool:
    """The writer checked every row (``"finite": true`` in ``keys.json``, written after
    ``features.npy``) and ``features.npy`` has not changed since (not newer than ``keys.json``)."""
    if meta.get("finite") is not True:
        return False
    try:
        return (path / FEATURES_FILE).stat().st_mtime_ns <= (path / KEYS_FILE).stat().st_mtime_ns
    except OSError:
        return False


def _check_finite(array: np.ndarray, keys: Sequence[str], file: str, window: int = 256) -> None:
    """Refuse a store with a NaN or infinite value, naming the first bad viewpoint and view; read
    in windows of ``window`` viewpoints, so memory stays small (the pages stay in the page cache)."""
    for start in range(0, len(array), window):
        at = first_non_finite(np.asarray(array[start:start + window]))
        if at is not None:
            row, view, pos = start + at[0], at[1], at[2]
            raise DataError(f"view {view} holds {array[row, view, pos]} at position {pos} (features must be "
                            "finite); rebuild the store", file=file, item=keys[row], field="features")


def _read_keys_json(file: Path) -> dict:
    """``keys.json`` validated: ``keys`` a list of strings, ``dim`` a positive int."""
    meta = read_json(file, missing="missing (the store directory is incomplete)")
    if not isinstance(meta, dict):
        raise DataError("expected a JSON object with 'keys' and 'dim'", file=str(file))
    keys = meta.get("keys")
    if not isinstance(keys, list) or not all(isinstance(k, str) for k in keys):
        raise DataError("expected a list of strings", file=str(file), field="keys")
    dim = meta.get("dim")
    if not isinstance(dim, int) or isinstance(dim, bool) or dim <= 0:
        raise DataError(f"expected a positive integer, got {dim!r}", file=str(file), field="dim")
    return meta


# ----------------------------------------------------------------------------------------------
# Writing a memmap store (atomically: a temp directory beside OUT_DIR, renamed at the end)


class _StoreWriter:
    """Writes ``features.npy`` (capacity, 36, dim) into a temp directory next to ``out_dir`` and
    renames it into place on :meth:`finish`; on an exception the temp directory is removed, so a
    half-written store never appears under ``out_dir``.

    The file is created by ``open_memmap`` (header + size) and then filled through windows of
    ``WINDOW_ROWS`` rows, each mapped, filled and unmapped in turn: one mapping of the whole file
    would keep every written page in this process's RSS (3 GB at full size) until the end.
    """

    WINDOW_ROWS = 256  # 75 MB at D = 2048

    def __init__(self, out_dir: str | os.PathLike, capacity: int, dim: int, *, source: str,
                 overwrite: bool):
        self.out_dir = Path(out_dir)
        _check_out_dir(self.out_dir, overwrite)
        self.capacity, self.dim, self.source, self.overwrite = capacity, dim, source, overwrite
        self.out_dir.parent.mkdir(parents=True, exist_ok=True)
        # Same parent => same filesystem => os.rename is atomic. Not tempfile.mkdtemp: its 0700
        # mode would stay on the renamed store; mkdir honours the umask like any other directory.
        remove_stale_temps(self.out_dir.parent, name=self.out_dir.name)  # what a killed writer left
        self.tmp = temp_path(self.out_dir)
        self.tmp.mkdir()
        self.file = self.tmp / FEATURES_FILE
        try:
            header = np.lib.format.open_memmap(self.file, mode="w+", dtype=np.float32,
                                               shape=(capacity, NUM_VIEWS, dim))
            self._data_offset = header.offset  # bytes before row 0
            del header
            _append_padding_row(self.file, dim)
            # open_memmap leaves a sparse file; a full disk would then kill the process with
            # SIGBUS mid-write. Reserving the blocks now turns that into a clean error.
            _reserve(self.file)
        except OSError as exc:
            shutil.rmtree(self.tmp, ignore_errors=True)
            need = capacity * NUM_VIEWS * dim * 4 / 1024**3
            raise DataError(f"cannot create the store ({exc.strerror}; it needs {need:.2f} GiB)",
                            file=str(self.out_dir)) from None

    def __enter__(self) -> "_StoreWriter":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is not None:
            shutil.rmtree(self.tmp, ignore_errors=True)

    def _window(self, start: int, count: int) -> np.memmap:
        """Rows [start, start + count) of ``features.npy``, mapped writable."""
        return np.memmap(self.file, dtype=np.float32, mode="r+", shape=(count, NUM_VIEWS, self.dim),
                         offset=self._data_offset + start * NUM_VIEWS * self.dim * 4)

    def fill(self, rows: Iterable[np.ndarray], keys: Sequence[str] = ()) -> int:
        """Write (36, dim) rows in order from row 0; returns how many were written. A row with a
        NaN or infinite value is refused, naming ``keys[i]`` (when known) and the view."""
        count, window = 0, None
        for row in rows:
            if count == self.capacity:
                raise DataError(f"more feature rows than the {self.capacity} expected",
                                file=str(self.out_dir))
            check_finite_row(np.asarray(row), str(self.out_dir),
                             keys[count] if count < len(keys) else f"row {count}")
            if count % self.WINDOW_ROWS == 0:
                # Dropping the last reference unmaps the previous window (no msync needed: the
                # pages stay in the page cache and finish() fsyncs the file).
                window = None
                window = self._window(count, min(self.WINDOW_ROWS, self.capacity - count))
            window[count % self.WINDOW_ROWS] = row
            count += 1
        return count

    def finish(self, keys: Sequence[str]) -> Path:
        """Write ``keys.json`` for the first ``len(keys)`` rows and move the store into place."""
        n = len(keys)
        if n != self.capacity:
            # Fewer rows than counted (blank lines in the TSV): the .npy header fixes the shape,
            # so copy the rows into a file of the exact size (a rare path).
            src = np.load(self.file, mmap_mode="r")
            exact_file = self.tmp / (FEATURES_FILE + ".exact")
            exact = np.lib.format.open_memmap(exact_file, mode="w+", dtype=np.float32,
                                              shape=(n, NUM_VIEWS, self.dim))
            for start in range(0, n, self.WINDOW_ROWS):
                stop = min(start + self.WINDOW_ROWS, n)
                exact[start:stop] = src[start:stop]
            exact.flush()
            del exact, src
            _append_padding_row(exact_file, self.dim)
            os.replace(exact_file, self.file)
        _fsync(self.file)
        # every row went through fill's finite check: opening need not read the array again
        meta = {"keys": list(keys), "dim": self.dim, "source": self.source, "finite": True}
        (self.tmp / KEYS_FILE).write_text(json.dumps(meta), encoding="utf-8")
        _fsync(self.tmp / KEYS_FILE)
        if self.overwrite and self.out_dir.exists():
            trash = Path(tempfile.mkdtemp(prefix=f".{self.out_dir.name}.old-",
                                          dir=self.out_dir.parent))
            os.replace(self.out_dir, trash / "store")
            os.replace(self.tmp, self.out_dir)
            shutil.rmtree(trash, ignore_errors=True)
        else:
            try:
                os.replace(self.tmp, self.out_dir)
            except OSError as exc:
                if exc.errno not in (errno.ENOTEMPTY, errno.EEXIST):
                    raise
                # another process (e.g. another DDP rank) finished the same store first
                raise DataError("already exists (written meanwhile by another process); remove it "
                                "or pass overwrite=True (--force)", file=str(self.out_dir)) from None
        return self.out_dir


def _append_padding_row(file: Path, dim: int) -> None:
    """Grow ``file`` by one zero view row (``dim`` float32) after the array: the spare row that
    :meth:`MemmapFeatureStore.flat_with_padding_row` maps (``np.load`` ignores trailing bytes)."""
    with open(file, "rb+") as fh:
        fh.truncate(os.path.getsize(file) + dim * 4)  # the new bytes read as zeros


def _reserve(file: Path) -> None:
    """Allocate the blocks of ``file`` (raises OSError ENOSPC when the disk is too small)."""
    if not hasattr(os, "posix_fallocate"):
        return
    with open(file, "rb+") as fh:
        try:
            os.posix_fallocate(fh.fileno(), 0, os.path.getsize(file))
        except OSError as exc:
            if exc.errno not in (errno.EINVAL, errno.EOPNOTSUPP, errno.ENOTSUP):
                raise  # unsupported by the filesystem is fine; out of space is not


def _fsync(file: Path) -> None:
    with open(file, "rb+") as fh:
        os.fsync(fh.fileno())


def _check_out_dir(out_dir: Path, overwrite: bool) -> None:
    if out_dir.exists() and not overwrite:
        raise DataError("already exists; remove it or pass overwrite=True (--force)",
                        file=str(out_dir))
    if out_dir.exists() and not out_dir.is_dir():
        raise DataError("exists and is not a directory", file=str(out_dir))


def write_memmap_store(out_dir: str | os.PathLike, keys: Sequence[str],
                       arrays: np.ndarray | Iterable[np.ndarray], dim: int, *, source: str = "",
                       overwrite: bool = False) -> MemmapFeatureStore:
    """Write a memmap store atomically and return it opened.

    ``arrays`` is either one (N, 36, dim) array or an iterable of N arrays (36, dim), in the
    order of ``keys`` (an iterable is consumed one row at a time, so it can stream).
    """
    keys = list(keys)
    if isinstance(arrays, np.ndarray) and arrays.shape != (len(keys), NUM_VIEWS, dim):
        raise DataError(f"array shape {arrays.shape} does not match {len(keys)} keys x "
                        f"{NUM_VIEWS} views x dim {dim}", file=str(out_dir))

    def checked(rows: Iterable[np.ndarray]) -> Iterator[np.ndarray]:
        for i, row in enumerate(rows):
            if i < len(keys) and np.shape(row) != (NUM_VIEWS, dim):
                raise DataError(f"row has shape {np.shape(row)}, expected ({NUM_VIEWS}, {dim})",
                                file=str(out_dir), item=keys[i])
            yield row

    with _StoreWriter(out_dir, len(keys), dim, source=source, overwrite=overwrite) as writer:
        count = writer.fill(checked(arrays), keys)  # an array iterates over its rows (36, dim)
        if count != len(keys):
            raise DataError(f"{count} feature rows for {len(keys)} keys", file=str(out_dir))
        writer.finish(keys)
    return MemmapFeatureStore(out_dir)
