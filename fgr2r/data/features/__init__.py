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

The modules: :mod:`~fgr2r.data.features.store` (the key, the 36 views, :class:`FeatureStore` and
the in-memory store), :mod:`~fgr2r.data.features.random` (the "no vision" ablation),
:mod:`~fgr2r.data.features.memmap` (the store directory, read and written),
:mod:`~fgr2r.data.features.tsv` (the official TSV, read and converted),
:mod:`~fgr2r.data.features.spec` (:func:`open_store`) and :mod:`~fgr2r.data.features.table`
(:class:`FeatureTable`). Every public name is importable from ``fgr2r.data.features`` itself.
"""

from fgr2r.data.features.memmap import (
    FEATURES_FILE,
    KEYS_FILE,
    MemmapFeatureStore,
    write_memmap_store,
)
from fgr2r.data.features.random import RandomFeatureStore
from fgr2r.data.features.spec import DEFAULT_MAX_TSV_BYTES, open_store
from fgr2r.data.features.store import (
    NUM_VIEWS,
    VIEW_ELEVATIONS,
    VIEW_HEADINGS,
    FeatureStore,
    InMemoryFeatureStore,
    allocate_features,
    viewpoint_key,
)
from fgr2r.data.features.table import FeatureTable
from fgr2r.data.features.tsv import (
    TSV_COLUMNS,
    convert_tsv,
    count_lines,
    load_tsv,
    read_tsv,
)
from fgr2r.errors import (
    DataError,  # the stores' error, importable beside them as before the split
)

__all__ = [
    "DEFAULT_MAX_TSV_BYTES", "FEATURES_FILE", "KEYS_FILE", "NUM_VIEWS", "TSV_COLUMNS", "VIEW_ELEVATIONS",
    "VIEW_HEADINGS", "DataError", "FeatureStore", "FeatureTable", "InMemoryFeatureStore", "MemmapFeatureStore",
    "RandomFeatureStore", "allocate_features", "convert_tsv", "count_lines", "load_tsv", "open_store",
    "read_tsv", "viewpoint_key", "write_memmap_store",
]
