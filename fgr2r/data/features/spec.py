"""Opening a feature store from a path or spec (:func:`open_store`): a store directory, a small
TSV, or ``random[:SEED[:DIM]]``."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Sequence

from fgr2r.data.features.memmap import MemmapFeatureStore
from fgr2r.data.features.random import RandomFeatureStore
from fgr2r.data.features.store import FeatureStore
from fgr2r.data.features.tsv import load_tsv
from fgr2r.errors import DataError

# A TSV below this size is parsed directly by open_store; above it, convert once instead.
DEFAULT_MAX_TSV_BYTES = 256 * 1024**2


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
