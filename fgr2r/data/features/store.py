"""The base of every feature store: the viewpoint key, the 36 views, and the in-memory store.

:class:`FeatureStore` holds ``keys`` (N,) (``"<scan>_<viewpoint>"``, :func:`viewpoint_key`) and
``array`` (N, 36, D) float32; :class:`InMemoryFeatureStore` is one over an array already in
memory. :func:`allocate_features` allocates such an array with the spare zero view row that
:class:`~fgr2r.data.features.table.FeatureTable` gathers padding from. ``NUM_VIEWS``,
``VIEW_HEADINGS`` and ``VIEW_ELEVATIONS`` give the order and the centres of the 36 views.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from fgr2r.errors import DataError

NUM_VIEWS = 36
# The centre of view ix (the features file's row order, MatterSim's viewIndex), radians.
VIEW_HEADINGS = (np.arange(NUM_VIEWS) % 12) * (np.pi / 6)  # (36,) absolute, clockwise from +y
VIEW_ELEVATIONS = (np.arange(NUM_VIEWS) // 12 - 1) * (np.pi / 6)  # (36,) from the horizon


def first_non_finite(array: np.ndarray) -> tuple[int, ...] | None:
    """The index of the first NaN or infinite value of ``array`` (C order), or None when all are
    finite. Features must be finite: one NaN view reaches every attention score of its batch."""
    bad = ~np.isfinite(array)
    if not bad.any():
        return None
    return tuple(int(i) for i in np.unravel_index(int(np.argmax(bad)), array.shape))


def check_finite_row(row: np.ndarray, file: str, item: str, field: str = "features") -> None:
    """Refuse a (36, D) viewpoint row with a NaN or infinite value: one :class:`DataError`
    naming the file, the viewpoint, the first bad view and its value."""
    at = first_non_finite(row)
    if at is not None:
        raise DataError(f"view {at[0]} holds {row[at]} at position {at[1]} (features must be finite)",
                        file=file, item=item, field=field)


def viewpoint_key(scan: str, viewpoint: str) -> str:
    """The key of a viewpoint in every store: ``"<scan>_<viewpoint>"`` (as in the official env)."""
    return f"{scan}_{viewpoint}"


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
