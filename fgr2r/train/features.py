"""The view features a run reads, from its config (``features.kind``)."""

from __future__ import annotations

import hashlib
from collections.abc import Callable
from pathlib import Path

from omegaconf import DictConfig

from fgr2r.data.features import FeatureTable, MemmapFeatureStore, RandomFeatureStore
from fgr2r.data.graph import NavGraph
from fgr2r.errors import DataError
from fgr2r.paths import cache_dir, file_sha256


def load_features(cfg: DictConfig, graph: NavGraph, train_scans: list[str], log: Callable = print) -> FeatureTable:
    """The view features ``cfg.features`` names, gathered on ``cfg.device``: ``random`` (seeded),
    ``store`` (a memmap store at ``features.path``, relative to the data root) or ``objects``
    (built on first use into the cache from the per-view object annotations, the vocabulary
    from ``train_scans``)."""
    fc = cfg.features
    root = Path(cfg.data.root)
    if fc.kind == "random":
        store = RandomFeatureStore(graph.keys, dim=int(fc.dim), seed=int(fc.seed))
    elif fc.kind == "store":
        path = Path(fc.path) if Path(fc.path).is_absolute() else root / fc.path
        store = MemmapFeatureStore(path)
    elif fc.kind == "objects":
        from fgr2r.data.object_features import save_object_store

        if fc.path is not None:
            store = MemmapFeatureStore(fc.path)
        else:
            # keyed on content: the graph's and the object files' (an edit in place gets its own store)
            objects = sorted((root / "objects").glob("*_objects.json"))
            key = hashlib.sha1(f"{graph.fingerprint}|{sorted(train_scans)}|{fc.min_count}|{fc.num_buckets}|".encode())
            for file in objects:
                key.update(f"{file.name}:{file_sha256(file)};".encode())
            path = cache_dir() / "features" / f"objects_{key.hexdigest()[:16]}"
            if not path.exists():
                log(f"features: building object features into {path}")
                try:
                    save_object_store(path, graph, root / "objects", vocab_scans=train_scans,
                                      min_count=int(fc.min_count), num_buckets=int(fc.num_buckets))
                except DataError:
                    # The store appears whole (a rename) or not at all: when it is there now,
                    # another process (another DDP rank on a fresh machine) built it first.
                    if not path.exists():
                        raise
            store = MemmapFeatureStore(path)
    else:
        raise ValueError(f"features.kind={fc.kind}; known: objects, store, random")
    return FeatureTable(store, graph.keys, cfg.device)
