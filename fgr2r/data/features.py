"""Panoramic image-feature stores: 36 views per viewpoint, one D-dim vector per view.

The official R2R features (``img_features/ResNet-152-imagenet.tsv``, fact sheet §0.4) are a 4.4 GB
TSV: no header, columns ``scanId, viewpointId, image_w, image_h, vfov, features``, one row per
viewpoint, ``features`` = base64 of a row-major float32 array (36, D). Row ``ix`` of that array is
the simulator's ``viewIndex`` ``ix``: heading index ``ix % 12`` (30 degree steps, absolute),
elevation index ``ix // 12`` (0 = down, 1 = horizon, 2 = up).

Parsing that TSV takes minutes and holds everything in RAM, so it is converted once
(:func:`convert_tsv`, ``python -m fgr2r.features convert-tsv``) into a *memmap store*: a
directory with

- ``features.npy``: (N, 36, D) float32, opened with ``np.load(mmap_mode='r')`` so opening takes
  milliseconds and only the pages a batch touches are read;
- ``keys.json``: ``{"keys": [...], "dim": D, "source": "..."}``, key ``i`` naming row ``i``.

Every store is a :class:`FeatureStore`: ``keys`` (``"<scan>_<viewpoint>"``, see
:func:`viewpoint_key`) and ``array`` (N, 36, D) float32. :class:`FeatureTable` puts a store on a
torch device in the simulator's global viewpoint order, with a zero row for padding.
"""

from __future__ import annotations

import base64
import binascii
import errno
import itertools
import json
import os
import shutil
import sys
import tempfile
from pathlib import Path
from typing import TYPE_CHECKING, Iterable, Iterator, Sequence

import numpy as np

from fgr2r.atomic import remove_stale_temps, temp_path
from fgr2r.errors import DataError, read_json

if TYPE_CHECKING:  # torch is only needed by FeatureTable; the converter CLI stays light
    import torch

NUM_VIEWS = 36
# The centre of view ix (the features file's row order, MatterSim's viewIndex), radians.
VIEW_HEADINGS = (np.arange(NUM_VIEWS) % 12) * (np.pi / 6)  # (36,) absolute, clockwise from +y
VIEW_ELEVATIONS = (np.arange(NUM_VIEWS) // 12 - 1) * (np.pi / 6)  # (36,) from the horizon
TSV_COLUMNS = ("scanId", "viewpointId", "image_w", "image_h", "vfov", "features")
FEATURES_FILE = "features.npy"
KEYS_FILE = "keys.json"
# A TSV below this size is parsed directly by open_store; above it, convert once instead.
DEFAULT_MAX_TSV_BYTES = 256 * 1024**2
_BYTES_PER_VIEW_ELEMENT = NUM_VIEWS * 4  # the features field decodes to 36 * D float32 values


def viewpoint_key(scan: str, viewpoint: str) -> str:
    """The key of a viewpoint in every store: ``"<scan>_<viewpoint>"`` (as in the official env)."""
    return f"{scan}_{viewpoint}"


# ----------------------------------------------------------------------------------------------
# Stores


def allocate_features(num: int, dim: int) -> np.ndarray:
    """A zero float32 array (num, 36, dim) followed in memory by one spare zero view row.

    A :class:`FeatureTable` over a store of such an array gathers padding (padded candidates,
    STOP) from the spare row, so each padded model input is written once, as zeros, instead of
    gathered and then zero-filled (about 15 % of a step's gather with object features,
    BENCHMARKS.md). The builders of in-memory stores allocate with it; any other array works too,
    with the zero fill.
    """
    flat = np.zeros((num * NUM_VIEWS + 1, dim), dtype=np.float32)
    return flat[:-1].reshape(num, NUM_VIEWS, dim)


def _with_padding_row(array: np.ndarray) -> np.ndarray | None:
    """The writable (N * 36 + 1, D) array over ``array``'s memory whose last row is the spare zero
    row of :func:`allocate_features`, or None when ``array`` has none."""
    base = array.base
    n, _, dim = array.shape
    if (not isinstance(base, np.ndarray) or isinstance(base, np.memmap) or base.ndim != 2
            or base.shape != (n * NUM_VIEWS + 1, dim) or base.dtype != np.float32
            or not base.flags.c_contiguous or not base.flags.writeable
            or base.ctypes.data != array.ctypes.data or base[-1].any()):
        return None
    return base


class FeatureStore:
    """Features of N viewpoints: ``keys`` (N,) and ``array`` (N, 36, D) float32.

    ``array`` is an ``np.ndarray`` or a read-only ``np.memmap``; row ``i`` belongs to ``keys[i]``
    and view ``ix`` of a row is the simulator's ``viewIndex`` ``ix``. ``name`` (a path or a kind)
    is what errors call the store.
    """

    def __init__(self, keys: Sequence[str], array: np.ndarray, *, name: str):
        self.name = name
        self.keys: list[str] = list(keys)
        if array.ndim != 3 or array.shape[1] != NUM_VIEWS:
            raise DataError(f"feature array must have shape (N, {NUM_VIEWS}, D), got {array.shape}",
                            file=name)
        if array.dtype != np.float32:
            raise DataError(f"feature array must be float32, got {array.dtype}", file=name)
        if len(self.keys) != array.shape[0]:
            raise DataError(f"{len(self.keys)} keys but {array.shape[0]} feature rows", file=name)
        self.array = array
        self._row: dict[str, int] = {}
        for i, key in enumerate(self.keys):
            if self._row.setdefault(key, i) != i:
                raise DataError(f"key appears twice (rows {self._row[key]} and {i})",
                                file=name, item=key)

    @property
    def dim(self) -> int:
        """D, the size of one view's feature vector."""
        return int(self.array.shape[2])

    @property
    def num_views(self) -> int:
        """Views per viewpoint (always 36: 12 headings x 3 elevations)."""
        return int(self.array.shape[1])

    def __len__(self) -> int:
        return len(self.keys)

    def __contains__(self, key: object) -> bool:
        """``"<scan>_<viewpoint>"`` or a ``(scan, viewpoint)`` pair."""
        if isinstance(key, tuple) and len(key) == 2:
            key = viewpoint_key(*key)
        return key in self._row

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.name!r}, N={len(self)}, D={self.dim})"

    def row_of(self, scan: str, viewpoint: str) -> int:
        """Row index of one viewpoint; a :class:`DataError` naming the store, scan and viewpoint
        when it has no features."""
        row = self._row.get(viewpoint_key(scan, viewpoint))
        if row is None:
            raise DataError(f"no features for scan '{scan}' viewpoint '{viewpoint}' "
                            f"({len(self)} viewpoints in this store)",
                            file=self.name, item=viewpoint_key(scan, viewpoint))
        return row

    def rows_for(self, keys: Sequence[str]) -> np.ndarray:
        """Row indices (len(keys),) int64 of ``"<scan>_<viewpoint>"`` keys. All missing keys are
        reported in one :class:`DataError` (how many, and the first few)."""
        rows = np.fromiter((self._row.get(k, -1) for k in keys), dtype=np.int64, count=len(keys))
        missing = np.flatnonzero(rows < 0)
        if missing.size:
            first = ", ".join(f"'{keys[i]}'" for i in missing[:5])
            more = f" and {missing.size - 5} more" if missing.size > 5 else ""
            raise DataError(f"{missing.size} of {len(keys)} viewpoints have no features: "
                            f"{first}{more}", file=self.name)
        return rows

    def get(self, scan: str, viewpoint: str) -> np.ndarray:
        """The (36, D) features of one viewpoint."""
        return self.array[self.row_of(scan, viewpoint)]

    def gather(self, keys: Sequence[str]) -> np.ndarray:
        """(len(keys), 36, D) float32 features of the given keys (a copy, read from disk for a
        memmap store)."""
        return self.array[self.rows_for(keys)]

    def flat_with_padding_row(self) -> np.ndarray | None:
        """A writable (N * 36, D) view of ``array``'s memory plus one zero row after it, (N * 36
        + 1, D), when the store keeps such a spare row (see :func:`allocate_features`); else
        None. :class:`FeatureTable` gathers padding from that row."""
        return _with_padding_row(self.array)


class InMemoryFeatureStore(FeatureStore):
    """A store over an array already in memory: ``keys`` (N,), ``array`` (N, 36, D) float32."""

    def __init__(self, keys: Sequence[str], array: np.ndarray, *,
                 name: str = "in-memory feature store"):
        super().__init__(keys, np.asarray(array), name=name)


class RandomFeatureStore(FeatureStore):
    """The "no vision" ablation: standard-normal float32 features (N, 36, D).

    Deterministic: the same ``seed`` and the same ``keys`` in the same order give the same array
    (it is drawn in one go from ``np.random.default_rng(seed)``, row i for keys[i]); different
    seeds give different arrays.
    """

    def __init__(self, keys: Sequence[str], dim: int = 2048, seed: int = 0):
        if dim <= 0:
            raise DataError(f"random features need dim > 0, got {dim}", field="dim")
        rng = np.random.default_rng(seed)
        array = allocate_features(len(keys), dim)
        rng.standard_normal(array.shape, dtype=np.float32, out=array)
        super().__init__(keys, array, name=f"random feature store (seed={seed}, dim={dim})")
        self.seed = seed


class MemmapFeatureStore(FeatureStore):
    """A converted store directory (``features.npy`` + ``keys.json``), memory-mapped read-only.

    Opening parses only ``keys.json`` and the .npy header; ``array`` is an ``np.memmap``
    (N, 36, D) float32 whose pages are read when indexed. Stores written by this version carry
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

    def fill(self, rows: Iterable[np.ndarray]) -> int:
        """Write (36, dim) rows in order from row 0; returns how many were written."""
        count, window = 0, None
        for row in rows:
            if count == self.capacity:
                raise DataError(f"more feature rows than the {self.capacity} expected",
                                file=str(self.out_dir))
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
        meta = {"keys": list(keys), "dim": self.dim, "source": self.source}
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
        count = writer.fill(checked(arrays))  # an array iterates over its rows (36, dim)
        if count != len(keys):
            raise DataError(f"{count} feature rows for {len(keys)} keys", file=str(out_dir))
        writer.finish(keys)
    return MemmapFeatureStore(out_dir)


# ----------------------------------------------------------------------------------------------
# The official TSV


def _b64decode(data: bytes) -> bytes:
    # strict_mode (3.11+) validates in C; b64decode(validate=True) runs a regex over ~400 KB a row.
    if sys.version_info >= (3, 11):
        return binascii.a2b_base64(data, strict_mode=True)
    return base64.b64decode(data, validate=True)


def _unquote(field: bytes) -> bytes:
    # csv.writer only quotes fields with tabs, quotes or newlines, which ids and base64 never
    # contain; tolerate a plainly quoted field anyway.
    if len(field) >= 2 and field[:1] == b'"' and field[-1:] == b'"':
        return field[1:-1]
    return field


def _read_tsv_rows(path: str | os.PathLike) -> Iterator[tuple[int, str, str, np.ndarray]]:
    """Like :func:`read_tsv`, also yielding the 1-based line number of each row."""
    name = str(path)
    try:
        fh = open(path, "rb")
    except FileNotFoundError:
        raise DataError("no such file", file=name) from None
    except OSError as exc:
        raise DataError(f"cannot be read ({exc.strerror})", file=name) from None
    # Split lines by hand rather than with the csv module: same result for this format, faster,
    # and no process-wide csv.field_size_limit to raise (the features field is ~400 KB).
    dim: int | None = None
    with fh:
        for line_no, raw in enumerate(fh, start=1):
            line = raw.rstrip(b"\r\n")
            if not line.strip():
                continue  # a blank (e.g. trailing) line holds no row
            item = f"line {line_no}"
            fields = line.split(b"\t")
            if len(fields) != len(TSV_COLUMNS):
                raise DataError(f"expected {len(TSV_COLUMNS)} tab-separated columns "
                                f"({', '.join(TSV_COLUMNS)}), found {len(fields)}",
                                file=name, item=item, field="columns")
            fields = [_unquote(f) for f in fields]
            try:
                scan, viewpoint = fields[0].decode("utf-8"), fields[1].decode("utf-8")
            except UnicodeDecodeError:
                raise DataError("ids are not valid UTF-8", file=name, item=item,
                                field="scanId/viewpointId") from None
            for column in (0, 1):
                if not fields[column].strip():
                    raise DataError("is empty", file=name, item=item, field=TSV_COLUMNS[column])
            item = f"line {line_no} ({viewpoint_key(scan, viewpoint)})"
            for column in (2, 3, 4):
                try:
                    float(fields[column])
                except ValueError:
                    hint = (" (this looks like a header row; the official file has none)"
                            if line_no == 1 and fields[0] == b"scanId" else "")
                    raise DataError(f"expected a number, got {fields[column][:32]!r}{hint}",
                                    file=name, item=item, field=TSV_COLUMNS[column]) from None
            try:
                buf = _b64decode(fields[5])
            except (binascii.Error, ValueError) as exc:
                raise DataError(f"not valid base64 ({exc})", file=name, item=item,
                                field="features") from None
            if not buf or len(buf) % _BYTES_PER_VIEW_ELEMENT:
                raise DataError(f"decodes to {len(buf)} bytes, not a positive multiple of "
                                f"{NUM_VIEWS} views x 4 bytes (float32)",
                                file=name, item=item, field="features")
            row_dim = len(buf) // _BYTES_PER_VIEW_ELEMENT
            if dim is None:
                dim = row_dim
            elif row_dim != dim:
                raise DataError(f"feature size {row_dim} differs from {dim} on earlier rows",
                                file=name, item=item, field="features")
            features = np.frombuffer(buf, dtype=np.float32).reshape(NUM_VIEWS, dim)
            yield line_no, scan, viewpoint, features


def read_tsv(path: str | os.PathLike) -> Iterator[tuple[str, str, np.ndarray]]:
    """Stream the official feature TSV: ``(scan, viewpoint, features (36, D) float32)`` per row.

    Every row is validated (6 columns, numeric image_w/image_h/vfov, base64 that decodes to a
    multiple of 36*4 bytes, the same D on every row); a :class:`DataError` names the file, the
    line and the field. The arrays are read-only views of their decoded bytes.
    """
    for _, scan, viewpoint, features in _read_tsv_rows(path):
        yield scan, viewpoint, features


def _unique_keys(path: str | os.PathLike,
                 rows: Iterator[tuple[int, str, str, np.ndarray]],
                 ) -> Iterator[tuple[str, np.ndarray]]:
    """(key, features) per row; a repeated viewpoint is a DataError naming both lines."""
    seen: dict[str, int] = {}
    for line_no, scan, viewpoint, features in rows:
        key = viewpoint_key(scan, viewpoint)
        if seen.setdefault(key, line_no) != line_no:
            raise DataError(f"viewpoint repeated (first on line {seen[key]})", file=str(path),
                            item=f"line {line_no} ({key})")
        yield key, features


def load_tsv(path: str | os.PathLike) -> InMemoryFeatureStore:
    """Parse the whole TSV into memory (the slow path; prefer :func:`convert_tsv` once).

    Returns an :class:`InMemoryFeatureStore` with keys in file order, array (N, 36, D).
    """
    # Rows are decoded into fixed-size chunks, then the chunks are moved into one array and freed
    # one by one: each chunk is its own large allocation, returned to the OS when freed, so the
    # peak stays near 1x the data (a list of rows + np.stack would peak at 2x).
    chunk_rows = 256
    keys: list[str] = []
    chunks: list[np.ndarray | None] = []
    for key, features in _unique_keys(path, _read_tsv_rows(path)):
        fill = len(keys) % chunk_rows
        if fill == 0:
            chunks.append(np.empty((chunk_rows,) + features.shape, dtype=np.float32))
        chunks[-1][fill] = features
        keys.append(key)
    if not keys:
        raise DataError("holds no feature rows", file=str(path))
    array = allocate_features(len(keys), chunks[0].shape[-1])
    for i in range(len(chunks)):
        start = i * chunk_rows
        stop = min(start + chunk_rows, len(keys))
        array[start:stop] = chunks[i][:stop - start]
        chunks[i] = None
    return InMemoryFeatureStore(keys, array, name=str(path))


def count_lines(path: str | os.PathLike, chunk_bytes: int = 16 * 1024**2) -> int:
    """Number of lines (a last line without a newline counts), read in binary chunks."""
    count, last = 0, b"\n"
    with open(path, "rb") as fh:
        while chunk := fh.read(chunk_bytes):
            count += chunk.count(b"\n")
            last = chunk[-1:]
    return count + (last != b"\n")


def _progress(total: int, desc: str, enabled: bool):
    """A tqdm bar when tqdm is installed and wanted, else a no-op with the same two methods."""
    if enabled:
        try:
            from tqdm import tqdm
            return tqdm(total=total, desc=desc, unit="vp", dynamic_ncols=True)
        except ImportError:
            pass

    class _NoBar:
        def update(self, n: int = 1) -> None: ...
        def close(self) -> None: ...
    return _NoBar()


def convert_tsv(tsv_path: str | os.PathLike, out_dir: str | os.PathLike, *,
                overwrite: bool = False, progress: bool = True) -> MemmapFeatureStore:
    """Convert the official TSV into a memmap store at ``out_dir`` and return it opened.

    Streams: pass 1 counts lines (binary chunks) to size ``features.npy``; pass 2 decodes each
    row straight into the memory-mapped file, so memory stays at one row plus page cache.
    Written into a temp directory and renamed, so ``out_dir`` is either complete or absent.
    """
    tsv_path, out_dir = Path(tsv_path), Path(out_dir)
    if not tsv_path.is_file():
        raise DataError("no such file", file=str(tsv_path))
    _check_out_dir(out_dir, overwrite)  # fail before minutes of work
    capacity = count_lines(tsv_path)
    rows = _unique_keys(tsv_path, _read_tsv_rows(tsv_path))
    first = next(rows, None)
    if first is None:
        raise DataError("holds no feature rows", file=str(tsv_path))
    dim = first[1].shape[1]
    bar = _progress(capacity, f"convert {tsv_path.name}", progress)
    keys: list[str] = []

    def features_of_rows() -> Iterator[np.ndarray]:
        for key, features in itertools.chain([first], rows):
            keys.append(key)
            yield features
            bar.update()

    try:
        with _StoreWriter(out_dir, capacity, dim, source=str(tsv_path.resolve()),
                          overwrite=overwrite) as writer:
            writer.fill(features_of_rows())
            writer.finish(keys)
    finally:
        bar.close()
    return MemmapFeatureStore(out_dir)


def open_store(spec_or_path: str | os.PathLike, *, keys: Sequence[str] | None = None,
               max_tsv_bytes: int = DEFAULT_MAX_TSV_BYTES) -> FeatureStore:
    """Open a feature store from a path or spec.

    - a directory: a :class:`MemmapFeatureStore`;
    - a ``.tsv`` file: parsed in memory if at most ``max_tsv_bytes``, else refused with the
      converter command (parsing the full 4.4 GB file on every run is what the store avoids);
    - ``"random"``, ``"random:SEED"`` or ``"random:SEED:DIM"``: a :class:`RandomFeatureStore`
      over ``keys`` (required), the "no vision" ablation.
    """
    spec = str(spec_or_path)
    if spec == "random" or spec.startswith("random:"):
        parts = spec.split(":")[1:]
        try:
            seed = int(parts[0]) if parts else 0
            dim = int(parts[1]) if len(parts) > 1 else 2048
        except ValueError:
            raise DataError(f"bad random store spec '{spec}' (expected random[:SEED[:DIM]])",
                            field="features") from None
        if keys is None:
            raise DataError(f"'{spec}' needs the list of viewpoint keys (keys=...)",
                            field="features")
        return RandomFeatureStore(keys, dim=dim, seed=seed)
    path = Path(spec_or_path)
    if path.is_dir():
        return MemmapFeatureStore(path)
    if path.is_file() and path.suffix.lower() == ".tsv":
        size = path.stat().st_size
        if size > max_tsv_bytes:
            raise DataError(f"is {size / 1024**3:.1f} GiB; convert it once with `python -m "
                            f"fgr2r.features convert-tsv {path} OUT_DIR` and open OUT_DIR",
                            file=str(path))
        return load_tsv(path)
    if path.exists():
        raise DataError("is neither a store directory nor a .tsv file", file=str(path))
    raise DataError("no such feature store or file", file=str(path))


# ----------------------------------------------------------------------------------------------
# Torch view in simulator order


def _host(x, dtype=None) -> np.ndarray:
    """A numpy array of ``x`` (array, tensor on any device, or number), no copy when it already
    is one of ``dtype`` on the host."""
    if not isinstance(x, np.ndarray) and hasattr(x, "detach"):
        x = x.detach().cpu().numpy()
    return np.asarray(x, dtype=dtype)


def _check_layout(layout: str) -> None:
    if layout not in ("blocks", "interleaved"):
        raise ValueError(f"unknown angle layout '{layout}'; known: blocks, interleaved")


def _panorama_angle_basis() -> np.ndarray:
    """(4, 36 * 4) float32: the 36 views' [sin, cos] of (view heading - h) and of (view elevation
    - e), as a linear map of the agent's [cos h, sin h, cos e, sin e], by sin(a - b) = sin a cos b
    - cos a sin b and cos(a - b) = cos a cos b + sin a sin b. One small product then gives a
    whole batch's panorama angles (``FeatureTable.panorama_with_angles``)."""
    sin_h, cos_h = np.sin(VIEW_HEADINGS), np.cos(VIEW_HEADINGS)
    sin_e, cos_e = np.sin(VIEW_ELEVATIONS), np.cos(VIEW_ELEVATIONS)
    basis = np.zeros((4, NUM_VIEWS, 4))  # agent coefficient, view, output [sin h, cos h, sin e, cos e]
    basis[0, :, 0], basis[1, :, 0] = sin_h, -cos_h
    basis[0, :, 1], basis[1, :, 1] = cos_h, sin_h
    basis[2, :, 2], basis[3, :, 2] = sin_e, -cos_e
    basis[2, :, 3], basis[3, :, 3] = cos_e, sin_e
    return basis.reshape(4, NUM_VIEWS * 4).astype(np.float32)


_PANORAMA_ANGLE_BASIS = _panorama_angle_basis()


class FeatureTable:
    """Features of the simulator's viewpoints as a torch tensor on ``device``.

    ``keys`` (V,) lists the simulator's viewpoints in its global order (global index v =
    ``keys[v]``); they are mapped to store rows once, here (missing ones: one DataError).

    On CPU the store's array is shared, not copied (``zero_copy``): for a
    :class:`MemmapFeatureStore` ``torch.from_numpy`` over a copy-on-write mapping of the file
    (nothing is read up front, a batch reads only its pages, and processes share the page
    cache), for an in-memory store over its array. On other devices the V rows are copied once
    (in chunks of 512 viewpoints, each through a pinned host buffer) into a (V + 1, 36, D) tensor
    in device memory whose last row is zeros, so padded lookups are an ordinary gather (3.1 GB for
    the ResNet-152 features of 10,567 viewpoints); a step then sends only its row indices and
    angles. A shared array cannot grow that row, so there padding is masked instead.

    Padding: index -1 (any negative) in ``vp`` or ``view_ix`` gives a zero vector, so padded
    candidates and the STOP candidate (view -1) need no special case. Other indices must be in
    range (``vp < V``, ``view_ix < 36``); they are not checked, to keep lookups free of syncs.
    """

    def __init__(self, store: FeatureStore, keys: Sequence[str],
                 device: torch.device | str = "cpu"):
        import torch

        self.keys: list[str] = list(keys)
        self.device = torch.device(device)
        self.dim, self.num_views = store.dim, store.num_views
        rows = store.rows_for(self.keys)  # (V,) int64
        num = len(self.keys)
        self._pad = num  # the table index that padding is redirected to
        shared = None  # a writable array over the store's memory, for torch.from_numpy
        with_row = None  # the same plus the store's spare zero view row, flat (N * 36 + 1, D)
        # The row of the flat table ``_flat`` (rows * 36 (+ 1), D) that padded model inputs are
        # gathered from, when it is zeros; None: they are gathered from row 0 and zero-filled.
        self._padding_row: int | None = None
        if self.device.type == "cpu" and len(store) > 0:
            with_row = store.flat_with_padding_row()
            if with_row is not None:
                shared = with_row[:-1].reshape(store.array.shape)
                self._padding_row = len(with_row) - 1
            elif isinstance(store, MemmapFeatureStore):
                shared = store.copy_on_write_array()
            elif store.array.flags.writeable:
                shared = store.array
        self.zero_copy = shared is not None
        if self.zero_copy:
            # Without a padding row, padding is gathered from store row 0 and zeroed afterwards.
            self._data = torch.from_numpy(shared)  # (N, 36, D), the store's memory
            self._flat = (torch.from_numpy(with_row) if with_row is not None
                          else self._data.view(-1, self.dim))
            self._rows: torch.Tensor | None = torch.from_numpy(np.append(rows, 0))  # (V + 1,)
        else:
            from fgr2r.transfers import to_device

            data = torch.zeros((num + 1, self.num_views, self.dim), dtype=torch.float32,
                               device=self.device)  # (V + 1, 36, D); row V stays zero
            for start in range(0, num, 512):  # chunks: no second full-size host copy
                chunk = np.ascontiguousarray(store.array[rows[start:start + 512]])
                data[start:start + len(chunk)] = to_device(torch.from_numpy(chunk), self.device)
            self._data = data
            self._flat = data.view(-1, self.dim)
            self._rows = None
            self._padding_row = num * self.num_views  # row V, view 0: zeros
        # Row of view 0 of each table index in the flat (rows * 36, D) view of ``_data``; the
        # last entry is padding's row, so index -1 lands there without a ``where``.
        # Kept on the host: the index arithmetic of a step runs in numpy (see views_with_angles).
        rows_or_self = self._rows.numpy() if self._rows is not None else np.arange(num + 1)
        self._first_view = rows_or_self * self.num_views  # (V + 1,) int64
        # The flat rows of all 36 views of each table index (V + 1, 36): a panorama's index
        # arithmetic is then one lookup.
        self._view_rows = self._first_view[:, None] + np.arange(self.num_views)

    def __len__(self) -> int:
        return len(self.keys)

    def _gather(self, index: torch.Tensor, pad: torch.Tensor, view_ix: torch.Tensor | None):
        """``self._data`` at table indices ``index`` (...) (and views ``view_ix`` (...)), zeros
        where ``pad`` (...) is true -> (..., 36, D) or (..., D)."""
        import torch

        index = torch.where(pad, self._pad, index)
        if self._rows is not None:
            index = self._rows[index]
        out = self._data[index] if view_ix is None else self._data[index, view_ix]
        if self._rows is not None:
            out = out.masked_fill_(pad.reshape(pad.shape + (1,) * (out.dim() - pad.dim())), 0.0)
        return out

    def panorama(self, vp: torch.Tensor) -> torch.Tensor:
        """All 36 views: ``vp`` (B,) (or any shape (...)) long global viewpoint indices ->
        (B, 36, D) float32 on ``device``; rows where ``vp < 0`` are zeros."""
        import torch

        vp = vp.to(device=self.device, dtype=torch.long)
        return self._gather(vp, vp < 0, None)

    def views(self, vp: torch.Tensor, view_ix: torch.Tensor) -> torch.Tensor:
        """One view per entry: ``vp`` (...) global viewpoint indices and ``view_ix`` (...) view
        indices 0..35 (broadcast together) -> (..., D) float32 on ``device``. Entries with
        ``vp < 0`` or ``view_ix < 0`` (padding, STOP) are zeros."""
        import torch

        vp = vp.to(device=self.device, dtype=torch.long)
        view_ix = view_ix.to(device=self.device, dtype=torch.long)
        vp, view_ix = torch.broadcast_tensors(vp, view_ix)
        pad = (vp < 0) | (view_ix < 0)
        return self._gather(vp, pad, torch.where(pad, 0, view_ix))

    # Model inputs (features followed by angle features) are built with the index arithmetic and
    # the sines and cosines in numpy on the host: a small numpy call costs 1-3 us against 5-15 us
    # for a torch op, and a small store's step is mostly such calls, not bytes. Only the gather,
    # the angle write and the padding fill run on ``device`` (on a GPU the host sends the flat
    # row index and the (N, 4) angles, two small arrays, instead of four index and angle arrays).

    def views_with_angles(self, vp, view_ix, heading, elevation, layout: str = "blocks",
                          repeat: int = 32) -> torch.Tensor:
        """Model inputs in one buffer: the features of ``views(vp, view_ix)`` (..., D) followed by
        ``angle_features(heading, elevation, layout, repeat)`` (..., 4 repeat) -> (..., D + 4 repeat).

        ``vp``, ``view_ix`` (integer) and ``heading``, ``elevation`` (radians) are numpy arrays or
        tensors that broadcast together. Padded entries (``vp`` or ``view_ix`` < 0: padding and
        STOP) are zero in features and angles. The sines and cosines are written straight into
        the buffer, so the repeated angle block of ``angle_features`` is never materialised.
        """
        _check_layout(layout)
        vp, view_ix = _host(vp, np.int64), _host(view_ix, np.int64)
        heading, elevation = _host(heading, np.float32), _host(elevation, np.float32)
        if not vp.shape == view_ix.shape == heading.shape == elevation.shape:
            vp, view_ix, heading, elevation = np.broadcast_arrays(vp, view_ix, heading, elevation)
        shape = vp.shape
        flat = self._first_view[vp].reshape(-1)  # vp -1: padding's row
        flat += np.maximum(view_ix, 0).reshape(-1)
        pad = np.flatnonzero((vp | view_ix) < 0)  # either index negative (two's complement)
        angles = np.empty((2, 2, flat.size), dtype=np.float32)  # [h, e] x [sin, cos]
        both = np.stack((heading.reshape(-1), elevation.reshape(-1)))  # (2, N) float32
        np.sin(both, out=angles[:, 0])
        np.cos(both, out=angles[:, 1])
        return self._inputs(flat, angles.reshape(4, -1).T, pad, layout, repeat).view(*shape, -1)

    def panorama_with_angles(self, vp, heading, elevation=None, layout: str = "blocks",
                             repeat: int = 32) -> torch.Tensor:
        """The 36 views of each viewpoint as model inputs: ``vp`` (...) viewpoint indices and the
        agent's ``heading`` (...) (radians, broadcast with ``vp``) -> (..., 36, D + 4 repeat).

        View j's angles are its centre relative to the agent: heading ``VIEW_HEADINGS[j] -
        heading``; elevation ``VIEW_ELEVATIONS[j] - elevation``, or from the horizon when
        ``elevation`` is None. The same values as ``views_with_angles`` over ``arange(36)``, with
        the sines and cosines of the differences taken from those of the agent's angles (one per
        viewpoint, not 36). Entries with ``vp < 0`` are zeros.
        """
        _check_layout(layout)
        vp, heading = _host(vp, np.int64), _host(heading, np.float32)
        if vp.shape != heading.shape:
            vp, heading = np.broadcast_arrays(vp, heading)
        shape = vp.shape
        flat = self._view_rows[vp].reshape(-1)  # vp -1: padding's row
        missing = (vp < 0).reshape(-1)
        pad = (np.flatnonzero(np.repeat(missing, NUM_VIEWS)) if missing.any()
               else np.empty(0, dtype=np.int64))
        coefficients = np.zeros((vp.size, 4), dtype=np.float32)  # cos h, sin h, cos e, sin e
        np.cos(heading.reshape(-1), out=coefficients[:, 0])
        np.sin(heading.reshape(-1), out=coefficients[:, 1])
        if elevation is None:
            coefficients[:, 2] = 1.0  # e = 0: the views' own elevations
        else:
            elevation = np.broadcast_to(_host(elevation, np.float32), shape).reshape(-1)
            np.cos(elevation, out=coefficients[:, 2])
            np.sin(elevation, out=coefficients[:, 3])
        angles = (coefficients @ _PANORAMA_ANGLE_BASIS).reshape(-1, 4)  # (N * 36, 4)
        out = self._inputs(flat, angles, pad, layout, repeat)
        return out.view(*shape, NUM_VIEWS, -1)

    def _inputs(self, flat: np.ndarray, angles: np.ndarray, pad: np.ndarray, layout: str,
                repeat: int) -> torch.Tensor:
        """Rows ``flat`` (N,) of the flat (rows * 36, D) table followed by the angle features of
        ``angles`` (N, 4), padded rows ``pad`` zero throughout -> (N, D + 4 repeat) on ``device``.
        ``index_select`` with a strided ``out`` writes each feature byte once, no temporary."""
        import torch

        n, dim = flat.size, self.dim
        fill = pad.size and self._padding_row is None
        if pad.size:
            angles[pad] = 0.0
            if not fill:
                flat[pad] = self._padding_row
        out = torch.empty((n, dim + 4 * repeat), dtype=torch.float32, device=self.device)
        torch.index_select(self._flat, 0, self._on_device(flat), out=out[:, :dim])
        parts = self._on_device(angles)  # (N, 4)
        if layout == "blocks":  # [sin h]*r [cos h]*r [sin e]*r [cos e]*r
            out[:, dim:].view(n, 4, repeat).copy_(parts[:, :, None].expand(n, 4, repeat))
        else:  # [sin h, cos h, sin e, cos e]*r
            out[:, dim:].view(n, repeat, 4).copy_(parts[:, None, :].expand(n, repeat, 4))
        if fill:
            out[:, :dim].index_fill_(0, self._on_device(pad), 0.0)
        return out

    def _on_device(self, array: np.ndarray) -> torch.Tensor:
        """``array`` on ``device``: shared on the host; on CUDA copied through pinned memory without
        a host sync (``fgr2r.transfers.to_device``), so the host prepares the next step meanwhile."""
        import torch

        from fgr2r.transfers import to_device

        return to_device(torch.from_numpy(array), self.device)

