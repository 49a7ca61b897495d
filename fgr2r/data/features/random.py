"""The "no vision" ablation: a store of seeded standard-normal features (:class:`RandomFeatureStore`)."""

from __future__ import annotations

from typing import Sequence

import numpy as np

from fgr2r.data.features.store import FeatureStore, allocate_features
from fgr2r.errors import DataError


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
