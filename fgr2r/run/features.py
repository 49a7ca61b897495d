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


def load_features(cfg: DictConfig, graph: NavGraph, train_scans: list[str], log: Callable = print,
                  object_store: Path | None = None) -> FeatureTable:
    """The view features ``cfg.features`` names, gathered on ``cfg.device``: ``random`` (seeded),
    ``store`` (a memmap store at ``features.path``, relative to the data root) or ``objects``
    (``object_store``, the step :func:`object_store_path` gives; without it, that step runs here:
    built on first use into the cache from the per-view object annotations, the vocabulary from
    ``train_scans``)."""
    fc = cfg.features
    root = Path(cfg.data.root)
    if fc.kind == "random":
        store = RandomFeatureStore(graph.keys, dim=int(fc.dim), seed=int(fc.seed))
    elif fc.kind == "store":
        path = Path(fc.path) if Path(fc.path).is_absolute() else root / fc.path
        store = MemmapFeatureStore(path)
    elif fc.kind == "objects":
        store = MemmapFeatureStore(object_store if object_store is not None
                                   else object_store_path(cfg, graph, train_scans, log))
    else:
        raise ValueError(f"features.kind={fc.kind}; known: objects, store, random")
    return FeatureTable(store, graph.keys, cfg.device)


def object_store_settings(cfg: DictConfig, train_scans: list[str]) -> dict:
    """What an object-feature store built for this run records in its ``vocabulary.json``: the
    format's version, the vocabulary's ``min_count`` (entries a name needs) and the scans it
    is counted over (the training split's), ``num_buckets`` (hash buckets for other names)."""
    from fgr2r.data.object_features import FORMAT_VERSION

    return {"version": FORMAT_VERSION, "min_count": int(cfg.features.min_count),
            "num_buckets": int(cfg.features.num_buckets), "vocab_scans": sorted(train_scans)}


def store_differences(meta: dict, wanted: dict, keys) -> list[str]:
    """``key=recorded (the run's value)`` for each of ``keys`` where a store's ``vocabulary.json``
    (``meta``) differs from ``wanted``; a setting it records as null (a store built from a given
    vocabulary has no ``min_count``) is not compared."""
    found = {**meta, "vocab_scans": sorted(meta["vocab_scans"]) if isinstance(meta.get("vocab_scans"), list)
             else meta.get("vocab_scans")}
    return [f"{k}={found.get(k)} (the run's {wanted[k]})" for k in keys
            if found.get(k) != wanted[k] and not (k in found and found[k] is None and k != "version")]


def object_store_path(cfg: DictConfig, graph: NavGraph, train_scans: list[str], log: Callable = print) -> Path:
    """The folder of the run's object-feature store (a step of :func:`fgr2r.run.prepare.prepare`).
    ``features.path`` (a store the user built): its
    recorded version, ``min_count`` and ``num_buckets`` must be the run's, else one
    :class:`DataError` naming its ``vocabulary.json`` and each setting. Otherwise the cache's,
    keyed on the graph, the object files, the training scans and the settings, and rebuilt when
    what it records is not the run's (a store of an older format version at the same key)."""
    from fgr2r.data.object_features import (
        VOCAB_FILE,
        load_vocabulary,
        save_object_store,
    )

    fc, root = cfg.features, Path(cfg.data.root)
    wanted = object_store_settings(cfg, train_scans)
    if fc.path is not None:
        meta_file = Path(fc.path) / VOCAB_FILE
        if not meta_file.is_file():
            raise DataError("features.kind=objects needs an object-feature store, with the vocabulary.json "
                            "that `python -m fgr2r.features build-objects` writes beside it", file=str(meta_file),
                            field="features.path")
        differ = store_differences(load_vocabulary(meta_file), wanted, ("version", "min_count", "num_buckets"))
        if differ:
            raise DataError(f"the store was built with {', '.join(differ)}: set features.min_count and "
                            "features.num_buckets to the store's, or build one with the run's",
                            file=str(meta_file), field="features." + differ[0].split("=")[0])
        return Path(fc.path)
    # keyed on content: the graph's and the object files' (an edit in place gets its own store)
    objects = sorted((root / "objects").glob("*_objects.json"))
    key = hashlib.sha1(f"{graph.fingerprint}|{sorted(train_scans)}|{fc.min_count}|{fc.num_buckets}|".encode())
    for file in objects:
        key.update(f"{file.name}:{file_sha256(file)};".encode())
    path = cache_dir() / "features" / f"objects_{key.hexdigest()[:16]}"
    stale = []
    if path.exists():
        try:
            stale = store_differences(load_vocabulary(path), wanted, tuple(wanted))
        except DataError as exc:  # a store without its vocabulary: not one this run can trust
            stale = [str(exc)]
        if stale:
            log(f"features: the cached store {path} records {', '.join(stale)}; rebuilding it")
    if not path.exists() or stale:
        log(f"features: building object features into {path}")
        try:
            save_object_store(path, graph, root / "objects", vocab_scans=train_scans, min_count=int(fc.min_count),
                              num_buckets=int(fc.num_buckets), overwrite=bool(stale))
        except DataError:
            # The store appears whole (a rename) or not at all: when it is there now,
            # another process (another DDP rank on a fresh machine) built it first.
            if not path.exists():
                raise
    return path
