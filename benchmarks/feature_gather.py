"""Gathering a batch's model inputs from a feature store, as GB/s beside a plain copy.

For a batch of 64 agents (val_unseen starts, random walks), the model inputs of one step are
the candidates (B, K+1, D + 128) with STOP first and the panorama (B, 36, D + 128), each view
or candidate feature followed by its 128 angle features (4 blocks of 32). They are built with
``FeatureTable.views_with_angles`` and ``panorama_with_angles``, as the backbones build them,
from (a) the object-feature store (D = 196): in memory (``objects``); in memory without the
spare zero row that padding is gathered from, so padding is zero-filled after the gather
(``objects_zero_fill``); written as the memmap store training opens (``objects_memmap``); and
(b) a ResNet-size store (D = 2048, random values, 10,567 viewpoints, 3.1 GB in memory). The
physical limit is a plain ``copy_`` of the same number of bytes as one step on the same
machine, measured twice: from a source that stays in the CPU caches, and from a source rotating
through 1 GiB (main memory, where a gather from a 3 GB table reads). Target: >= 50% of the copy.

    python benchmarks/feature_gather.py [--data-dir DIR] [--steps 200]
"""

from __future__ import annotations

import argparse
import random
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import emit, real_data_root  # noqa: E402

from fgr2r.data.episodes import load_r2r  # noqa: E402
from fgr2r.data.features import (  # noqa: E402
    FeatureTable,
    InMemoryFeatureStore,
    RandomFeatureStore,
    write_memmap_store,
)
from fgr2r.data.graph import NavGraph  # noqa: E402
from fgr2r.data.object_features import build_object_features  # noqa: E402
from fgr2r.perf import keep_freed_memory  # noqa: E402
from fgr2r.sim.actions import StopLayout  # noqa: E402
from fgr2r.sim.panoramic import PanoramicEnv  # noqa: E402


def observations(graph, batch, steps, seed=0):
    env, rng, layout = PanoramicEnv(graph), np.random.default_rng(seed), StopLayout("first")
    obs = env.reset(batch)
    out = []
    for _ in range(steps):
        cands = layout.arrange(obs)
        out.append((obs.viewpoint, obs.heading, cands))
        obs = env.step((rng.random(len(obs.viewpoint)) * obs.candidate_mask.sum(1)).astype(np.int64))
    return out


def model_inputs(table, vp, heading, cands):
    """Candidate inputs (B, K+1, D+128) and panorama inputs (B, 36, D+128), built with the
    calls the Speaker-Follower backbone makes (``fgr2r.agents.inputs``): ``views_with_angles``
    and ``panorama_with_angles``, features and angle features written into one buffer each."""
    cand = table.views_with_angles(cands.viewpoint, cands.view, cands.heading, cands.elevation)
    pano = table.panorama_with_angles(vp, heading)
    return cand, pano


def bandwidth(table, obs, repeats):
    best = 0.0
    for _ in range(repeats):
        nbytes = 0
        t = time.perf_counter()
        for vp, heading, cands in obs:
            cand, pano = model_inputs(table, vp, heading, cands)
            nbytes += cand.numel() * 4 + pano.numel() * 4
        best = max(best, nbytes / (time.perf_counter() - t))
    return best, nbytes / len(obs)


def copy_bandwidth(nbytes, repeats=200, source_bytes=None):
    """Best GB/s of ``dst.copy_(src)`` for ``nbytes``; with ``source_bytes`` the source rotates
    through a buffer that large, so each copy reads main memory rather than the caches."""
    n = int(nbytes // 4)
    pool = torch.randn(max(n, int((source_bytes or nbytes) // 4)))
    chunks = [pool[i:i + n] for i in range(0, len(pool) - n + 1, n)]
    dst = torch.empty(n)
    dst.copy_(chunks[0])
    best = 0.0
    for _ in range(5):
        t = time.perf_counter()
        for k in range(repeats):
            dst.copy_(chunks[k % len(chunks)])
        best = max(best, nbytes * repeats / (time.perf_counter() - t))
    return best


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--data-dir", default=None)
    parser.add_argument("--steps", type=int, default=200)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--default-allocator", action="store_true",
                        help="leave glibc's allocator as it is (training sets keep_freed_memory)")
    args = parser.parse_args()
    torch.set_num_threads(2)
    if not args.default_allocator:
        keep_freed_memory()  # as training does (keep_freed_memory: true)
    root = real_data_root(args.data_dir)
    graph = NavGraph.load(root)
    episodes = load_r2r("val_unseen", root, graph)
    batch = random.Random(0).sample(episodes, 64)
    obs = observations(graph, batch, args.steps)
    train_scans = sorted({e.scan for e in load_r2r("train", root, graph)})
    keys, array, _ = build_object_features(graph, root / "objects", vocab_scans=train_scans)
    results = {}
    big = None
    scratch = tempfile.TemporaryDirectory(prefix="fgr2r-gather-")
    stores = (("objects", lambda: InMemoryFeatureStore(keys, array)),
              # the same values in an array without the spare zero row: padding zero-filled
              ("objects_zero_fill", lambda: InMemoryFeatureStore(keys, array.copy())),
              ("objects_memmap", lambda: write_memmap_store(Path(scratch.name) / "objects", keys,
                                                            array, array.shape[-1])),
              ("resnet_size", lambda: RandomFeatureStore(graph.keys, dim=2048, seed=0)))
    for name, make_store in stores:
        store = make_store()
        table = FeatureTable(store, graph.keys, "cpu")
        gbps, per_step = bandwidth(table, obs, args.repeats)
        copy = copy_bandwidth(per_step)
        big = copy_bandwidth(per_step, repeats=100, source_bytes=2**30)
        results[name] = {"dim": store.dim, "padding_row": store.flat_with_padding_row() is not None,
                         "bytes_per_step": int(per_step), "gather_gb_s": gbps / 1e9,
                         "copy_same_bytes_gb_s": copy / 1e9, "fraction_of_copy_same_bytes": gbps / copy,
                         "copy_same_bytes_from_memory_gb_s": big / 1e9, "fraction_of_copy_from_memory": gbps / big}
        print(f"{name:17s} D={store.dim:5d}  {per_step / 2**20:6.2f} MiB/step  gather {gbps / 1e9:6.2f} GB/s  "
              f"= {100 * gbps / copy:5.1f}% of a same-size copy in cache ({copy / 1e9:.2f} GB/s), "
              f"{100 * gbps / big:5.1f}% of a same-size copy from main memory ({big / 1e9:.2f} GB/s)")
        del table, store
    scratch.cleanup()
    emit({f"{k}_{m}": (round(v, 4) if isinstance(v, float) else v) for k, r in results.items() for m, v in r.items()}
         | {"batch": 64, "target_fraction_of_copy": 0.5, "keep_freed_memory": not args.default_allocator})


if __name__ == "__main__":
    main()
