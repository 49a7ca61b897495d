"""Augmentation paths: shortest paths in the training scans with R2R's length statistics.

Speaker-Follower and EnvDrop train their followers on paths the data does not have, with
instructions a speaker writes for them (Speaker-Follower's ``tasks/R2R/train.py``, EnvDrop's
``r2r_src/train.py`` with its augmentation environment). The paths are
shortest paths between viewpoint pairs of the training scans, shaped like R2R's: 4 to 7
viewpoints and about 5 to 20 m. Pairs that R2R's validation or test paths use (in either
direction) are left out, so augmentation never teaches an evaluated route.

The file is R2R's format without instructions: ``distance`` (metres, the shortest-path length),
``scan``, ``path_id``, ``path`` (viewpoint ids, start first) and ``heading`` (radians, uniform
in [0, 2pi)). Everything is deterministic from the seed.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from fgr2r.atomic import write_json
from fgr2r.data.episodes import SPLITS, _check_path, _field, read_items, split_file
from fgr2r.data.graph import NavGraph
from fgr2r.errors import DataError, read_json

FIRST_PATH_ID = 1_000_000  # above R2R's path ids, so augmented and real instr_ids never collide


@dataclass(frozen=True)
class PathShape:
    """The accepted paths (R2R's statistics)."""

    min_viewpoints: int = 4  # viewpoints on the path, start and goal included
    max_viewpoints: int = 7
    min_distance: float = 5.0  # [m] shortest-path length
    max_distance: float = 20.0  # [m]

    def __post_init__(self):
        if not (2 <= self.min_viewpoints <= self.max_viewpoints):
            raise ValueError(f"need 2 <= min_viewpoints <= max_viewpoints, got {self.min_viewpoints}, "
                             f"{self.max_viewpoints}")
        if not (0 <= self.min_distance <= self.max_distance):
            raise ValueError(f"need 0 <= min_distance <= max_distance, got {self.min_distance}, {self.max_distance}")


def viewpoint_counts(graph: NavGraph, scan: str, limit: int) -> np.ndarray:
    """(N, N) int64 viewpoints on the graph's shortest path between each pair of the scan
    (start and goal included; 1 on the diagonal), following the graph's next hops; pairs that
    need more than ``limit`` viewpoints, or cannot reach each other, get ``limit + 1``."""
    nodes = graph.scan_viewpoints(scan)
    n, offset = len(nodes), int(nodes[0])
    k = graph.scans.index(scan)  # the scan's block of the all-pairs arrays
    a, b = graph.pair_offset[k], graph.pair_offset[k + 1]
    next_slot = graph.next_slot_flat[a:b].reshape(n, n).astype(np.int64)
    local_nb = np.where(graph.neighbours[nodes] >= 0, graph.neighbours[nodes] - offset, -1)  # (N, K)
    goal = np.broadcast_to(np.arange(n)[None, :], (n, n))
    cur = np.broadcast_to(np.arange(n)[:, None], (n, n)).copy()
    counts = np.ones((n, n), dtype=np.int64)
    for _ in range(limit):
        going = cur != goal
        slot = next_slot[cur, goal]
        going &= slot >= 0
        if not going.any():
            break
        cur = np.where(going, local_nb[cur, np.maximum(slot, 0)], cur)
        counts += going
    counts[cur != goal] = limit + 1
    return counts


def _split_pairs(root: Path, splits: Sequence[str]) -> dict[str, set[tuple[str, str]]]:
    """Per scan, (a, b) for the start and goal of every path of ``splits``, both directions; a
    missing split file is skipped (the test split has only start viewpoints: nothing)."""
    pairs: dict[str, set[tuple[str, str]]] = {}
    for split in splits:
        file = split_file("r2r", split, root)
        if not file.exists():
            continue
        for k, item in enumerate(read_items(file)):
            scan = _field(item, "scan", str, str(file), k)
            path = _field(item, "path", list, str(file), k)
            if len(path) >= 2:
                pairs.setdefault(scan, set()).update({(path[0], path[-1]), (path[-1], path[0])})
    return pairs


def train_scans(root: str | os.PathLike, split: str = "train") -> list[str]:
    """The scans of an R2R split, sorted."""
    file = split_file("r2r", split, root)
    return sorted({_field(item, "scan", str, str(file), k) for k, item in enumerate(read_items(file))})


def sample_paths(root: str | os.PathLike, num_paths: int | None = None, seed: int = 0,
                 scans: Sequence[str] | None = None, shape: PathShape = PathShape(),
                 exclude_splits: Sequence[str] = ("val_seen", "val_unseen", "test"),
                 first_path_id: int = FIRST_PATH_ID, graph: NavGraph | None = None) -> list[dict]:
    """Sample ``num_paths`` augmentation paths (None: every eligible pair, shuffled).

    ``scans`` default to R2R train's. A pair (start, goal) is eligible when its graph shortest
    path has ``shape.min_viewpoints..max_viewpoints`` viewpoints and ``min_distance..max_distance``
    metres, and no path of ``exclude_splits`` joins the two (either way). Pairs are drawn
    uniformly without replacement over all scans; ``path_id`` counts from ``first_path_id`` in
    the order returned. -> R2R-format items without instructions.
    """
    root = Path(root)
    scans = sorted(scans) if scans is not None else train_scans(root)
    if graph is None:
        graph = NavGraph.load(root, scans=scans)
    excluded = _split_pairs(root, [s for s in exclude_splits if s in SPLITS])
    found: list[np.ndarray] = []  # per scan, (M, 2) global start and goal
    for scan in scans:
        if not graph.has_scan(scan):
            raise DataError(f"unknown scan '{scan}' (not in the navigation graph)", field="scan")
        nodes = graph.scan_viewpoints(scan)
        counts = viewpoint_counts(graph, scan, shape.max_viewpoints)
        dist = graph.distance(nodes[:, None], nodes[None, :])  # (N, N) metres
        ok = (counts >= shape.min_viewpoints) & (counts <= shape.max_viewpoints)
        ok &= (dist >= shape.min_distance) & (dist <= shape.max_distance)
        for a, b in excluded.get(scan, ()):
            try:
                ok[graph.index(scan, a) - nodes[0], graph.index(scan, b) - nodes[0]] = False
            except DataError:  # a split's viewpoint this graph lacks cannot be sampled anyway
                pass
        i, j = np.nonzero(ok)
        found.append(np.stack([nodes[i], nodes[j]], 1))
    pairs = np.concatenate(found) if found else np.zeros((0, 2), np.int64)
    rng = np.random.default_rng(seed)
    if num_paths is not None and num_paths < 0:
        raise ValueError(f"num_paths must be >= 0, got {num_paths}")
    take = len(pairs) if num_paths is None else min(num_paths, len(pairs))
    chosen = pairs[rng.permutation(len(pairs))[:take]]
    headings = rng.uniform(0.0, 2 * np.pi, size=take)
    items = []
    for k, ((a, b), heading) in enumerate(zip(chosen, headings)):
        path = graph.shortest_path(int(a), int(b))
        items.append({"distance": round(float(graph.distance(a, b)), 2), "scan": graph.scans[graph.scan_of[a]],
                      "path_id": first_path_id + k, "path": [graph.viewpoints[v] for v in path],
                      "heading": round(float(heading), 4)})
    return items


def write_paths(items: Sequence[dict], out: str | os.PathLike, inputs=()) -> Path:
    """Write items as an R2R-format JSON list (atomically); never over one of ``inputs``."""
    write_json(out, list(items), inputs=inputs, indent=1)
    return Path(out)


@dataclass(frozen=True)
class PathItem:
    """One path of a paths file, checked against the graph."""

    item: dict  # the file's item as read (extra keys kept)
    path_id: int
    scan: str
    path: np.ndarray  # (T,) global viewpoint indices
    heading: float  # radians


def read_paths(file: str | os.PathLike, graph: NavGraph) -> list[PathItem]:
    """An R2R-format file (instructions optional) -> its paths, validated: a missing file,
    malformed JSON, a missing or mistyped field, an unknown scan or viewpoint, a path with
    non-neighbours, a duplicate path_id are one :class:`DataError` naming the file, item and field."""
    file = str(file)
    items = read_json(file, missing="no such paths file")
    if not isinstance(items, list):
        raise DataError("expected a list of items", file=file)
    out, seen = [], set()
    for k, item in enumerate(items):
        scan = _field(item, "scan", str, file, k)
        path_id = _field(item, "path_id", int, file, k)
        path = _field(item, "path", list, file, k)
        heading = _field(item, "heading", (int, float), file, k)
        if path_id in seen:
            raise DataError("duplicate path_id", file=file, item=str(path_id), field="path_id")
        seen.add(path_id)
        if not path or not all(isinstance(v, str) for v in path):
            raise DataError("expected a non-empty list of viewpoint ids", file=file, item=str(path_id), field="path")
        _check_path(path, scan, graph, file, str(path_id))
        out.append(PathItem(item, path_id, scan, graph.indices(scan, path), float(heading)))
    return out
