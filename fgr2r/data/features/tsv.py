"""The official feature TSV: streaming and validating it, loading it, converting it to a store.

No header; columns ``scanId, viewpointId, image_w, image_h, vfov, features``, one row per
viewpoint, ``features`` the base64 of a row-major float32 array (36, D). :func:`read_tsv` streams
validated rows, :func:`load_tsv` parses the whole file into memory (the slow path) and
:func:`convert_tsv` writes it once into a memmap store (``python -m fgr2r.features convert-tsv``).
"""

from __future__ import annotations

import base64
import binascii
import itertools
import os
import sys
from pathlib import Path
from typing import Iterator

import numpy as np

from fgr2r.atomic import check_not_input
from fgr2r.data.features.memmap import MemmapFeatureStore, _check_out_dir, _StoreWriter
from fgr2r.data.features.store import (
    NUM_VIEWS,
    InMemoryFeatureStore,
    allocate_features,
    check_finite_row,
    viewpoint_key,
)
from fgr2r.errors import DataError

TSV_COLUMNS = ("scanId", "viewpointId", "image_w", "image_h", "vfov", "features")


_BYTES_PER_VIEW_ELEMENT = NUM_VIEWS * 4  # the features field decodes to 36 * D float32 values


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
            check_finite_row(features, name, item)
            yield line_no, scan, viewpoint, features


def read_tsv(path: str | os.PathLike) -> Iterator[tuple[str, str, np.ndarray]]:
    """Stream the official feature TSV: ``(scan, viewpoint, features (36, D) float32)`` per row.

    Every row is validated (6 columns, numeric image_w/image_h/vfov, base64 that decodes to a
    multiple of 36*4 bytes, the same D on every row, finite features); a :class:`DataError` names
    the file, the line (and viewpoint), the field and for a NaN the view. The arrays are read-only views of their decoded bytes.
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
    check_not_input(out_dir, [tsv_path], folder=True)  # --force would delete the TSV it reads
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
            writer.fill(features_of_rows(), keys)
            writer.finish(keys)
    finally:
        bar.close()
    return MemmapFeatureStore(out_dir)
