"""Matterport3D navigation graphs: one type, used by the simulator, metrics, aligner and plots.

A :class:`NavGraph` holds any set of scans with one *global* viewpoint index (0..V-1, scans
concatenated in the order given). Everything hot is an array:

- ``positions``      (V, 3) float64, metres, the pose translation (pose[3], pose[7], pose[11]).
- ``neighbours``     (V, K) int32, global index of each navigable neighbour, -1 padded.
  Neighbours are sorted by their local index in the scan file, so slot order is deterministic.
- ``neighbour_dist`` (V, K) float64, metres (euclidean, = the edge weight); 0 on padding.
- all-pairs shortest distances and next hops, per scan, flattened: the pair (a, b) of the same
  scan lives at ``pair_base[a] + local_of[b]``. ``dist_flat`` is the shortest-path distance in
  metres (inf if unreachable), ``next_slot_flat`` the neighbour slot of ``a`` that starts a
  shortest path to ``b`` (-1 when a == b or unreachable).

Edges follow the official ``load_nav_graphs``: viewpoint i and j are joined when both are
``included`` and ``unobstructed[i][j]``; weight = 3-D euclidean distance of the translations.
Unlike ``load_nav_graphs`` (which only adds nodes through edges), every included viewpoint is a
node, so the 8 included viewpoints without edges still exist (with infinite distances).
"""

from __future__ import annotations

import dataclasses
import hashlib
import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable, Sequence

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

from fgr2r.atomic import atomic_path
from fgr2r.errors import DataError, read_json
from fgr2r.paths import cache_dir, data_root

_CACHE_VERSION = 1


@dataclass
class ScanData:
    """The parsed connectivity of one scan (only ``included`` viewpoints, in file order)."""

    scan: str
    viewpoints: list[str]
    positions: np.ndarray  # (N, 3) float64, metres
    heights: np.ndarray  # (N,) float64, metres above the floor (estimated)
    adjacency: np.ndarray  # (N, N) bool, unobstructed and both included
    visible: np.ndarray  # (N, N) bool, i can see j
    source: str  # the file it came from


def connectivity_file(root: str | os.PathLike, scan: str) -> Path:
    return Path(root) / "connectivity" / f"{scan}_connectivity.json"


def list_scans(root: str | os.PathLike | None = None) -> list[str]:
    """All scans of the data root, from ``connectivity/scans.txt`` or the file names."""
    conn = data_root(root) / "connectivity"
    scans_txt = conn / "scans.txt"
    if scans_txt.exists():
        return [s.strip() for s in scans_txt.read_text().split() if s.strip()]
    if not conn.is_dir():
        raise DataError("no connectivity folder; run `python -m fgr2r.download`", file=str(conn))
    return sorted(p.name[: -len("_connectivity.json")] for p in conn.glob("*_connectivity.json"))


# Files parsed in this process, by what any write to them changes: the status-change time cannot
# be set back as the modification time can, so an edit that keeps size and mtime is parsed anew.
# Loading the 90 scans again (a notebook, a test suite, evaluation after training) parses nothing.
_PARSED: dict[tuple, ScanData] = {}
_PARSED_MAX = 1024


def read_connectivity(path: str | os.PathLike, scan: str) -> ScanData:
    """Parse and check one ``<scan>_connectivity.json``; every error names the file and item.
    The arrays are read-only (a file parsed before in this process shares them)."""
    path = Path(path)
    try:
        st = path.stat()
        key = (str(path.resolve()), scan, st.st_dev, st.st_ino, st.st_size, st.st_mtime_ns, st.st_ctime_ns)
    except OSError:
        key = None  # read_json names the problem
    data = _PARSED.get(key)
    if data is None:
        data = _parse_connectivity(path, scan)
        for a in (data.positions, data.heights, data.adjacency, data.visible):
            a.setflags(write=False)
        if key is not None:
            if len(_PARSED) >= _PARSED_MAX:
                _PARSED.pop(next(iter(_PARSED)))
            _PARSED[key] = data
    return dataclasses.replace(data, viewpoints=list(data.viewpoints))  # the list is the caller's own


def _parse_connectivity(path: Path, scan: str) -> ScanData:
    items = read_json(path, missing=f"unknown scan '{scan}': no connectivity file")
    if not isinstance(items, list) or not items:
        raise DataError("expected a non-empty list of viewpoints", file=str(path))
    n_all = len(items)
    for k, item in enumerate(items):
        for field in ("image_id", "pose", "included", "unobstructed"):
            if not isinstance(item, dict) or field not in item:
                raise DataError("missing key", file=str(path), item=str(k), field=field)
        if not isinstance(item["image_id"], str) or not item["image_id"]:
            raise DataError(f"expected a viewpoint id (a string), got {item['image_id']!r}"[:200], file=str(path),
                            item=str(k), field="image_id")
        where = {"file": str(path), "item": item["image_id"]}
        if not isinstance(item["pose"], list) or len(item["pose"]) != 16:
            raise DataError("pose must be a list of 16 finite numbers (a 4x4 matrix)", **where, field="pose")
        if not isinstance(item["included"], bool):
            raise DataError(f"expected true or false, got {item['included']!r}"[:200], **where, field="included")
        if "height" in item and not _is_number(item["height"]):
            raise DataError(f"expected a number of metres, got {item['height']!r}"[:200], **where, field="height")
        for field in ("unobstructed", "visible"):
            if field not in item:
                continue
            flags = item[field]
            if not isinstance(flags, list) or len(flags) != n_all:
                got = len(flags) if isinstance(flags, list) else type(flags).__name__
                raise DataError(f"expected {n_all} flags, got {got}", **where, field=field)
    # The element checks run on whole arrays (a Python test per element costs seconds over the 90
    # scans); only a failing file is searched for the item to name.
    poses = _array([item["pose"] for item in items])
    kinds = {type(x) for item in items for x in item["pose"]}  # a JSON true would read as 1.0
    if poses is None or poses.dtype.kind not in "iuf" or bool in kinds or not np.isfinite(poses).all():
        bad = next(item for item in items if not all(_is_number(x) for x in item["pose"]))
        raise DataError("pose must be a list of 16 finite numbers (a 4x4 matrix)", file=str(path),
                        item=bad["image_id"], field="pose")
    flags = {}
    for field in ("unobstructed", "visible"):
        if all(field in item for item in items):
            flags[field] = _array([item[field] for item in items])
        if field in flags and flags[field] is not None and flags[field].dtype == np.bool_:
            continue
        bad = next((item for item in items if field in item and not all(isinstance(x, bool) for x in item[field])),
                   None)
        if bad is not None:
            raise DataError("expected a list of true/false flags", file=str(path), item=bad["image_id"], field=field)
        flags.pop(field, None)  # some items lack the field, the others' flags are fine
    keep = [k for k, item in enumerate(items) if item["included"]]
    pose = poses[keep].astype(np.float64)
    unob = flags["unobstructed"][np.ix_(keep, keep)]
    asym = np.argwhere(unob & ~unob.T)  # i lists j, j does not list i
    if len(asym):
        i, j = asym[0]
        raise DataError(f"not symmetric: {items[keep[j]]['image_id']} does not list it back",
                        file=str(path), item=items[keep[i]]["image_id"], field="unobstructed")
    np.fill_diagonal(unob, False)
    if "visible" in flags:
        visible = flags["visible"][np.ix_(keep, keep)]
    elif all("visible" in items[k] for k in keep):
        visible = np.asarray([items[k]["visible"] for k in keep], dtype=bool)[:, keep]
    else:
        visible = unob.copy()
    return ScanData(
        scan=scan,
        viewpoints=[items[k]["image_id"] for k in keep],
        positions=pose[:, [3, 7, 11]],
        heights=np.asarray([items[k].get("height", 0.0) for k in keep], dtype=np.float64),
        adjacency=unob,
        visible=visible,
        source=str(path),
    )


def _array(rows: list) -> np.ndarray | None:
    """``rows`` as one array, or None where they do not make one (a nested or ragged element)."""
    try:
        return np.asarray(rows)
    except ValueError:
        return None


def _is_number(x) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


def _all_pairs(positions: np.ndarray, adjacency: np.ndarray, neighbour_local: np.ndarray):
    """Shortest distances (N, N) float64 and next-hop slots (N, N) int8 of one scan.

    The next hop from i to j is the neighbour slot k minimising w(i, k) + d(k, j); ties go to
    the lowest slot, so the teacher is deterministic.
    """
    n = len(positions)
    ii, jj = np.nonzero(adjacency)
    w = np.linalg.norm(positions[ii] - positions[jj], axis=1)
    dist = dijkstra(csr_matrix((w, (ii, jj)), shape=(n, n)), directed=False)
    next_slot = np.full((n, n), -1, dtype=np.int8)
    if neighbour_local.shape[1]:
        valid = neighbour_local >= 0  # (N, K)
        nb = np.where(valid, neighbour_local, 0)
        w_nb = np.linalg.norm(positions[nb] - positions[:, None, :], axis=2)  # (N, K)
        via = w_nb[:, :, None] + dist[nb]  # (N, K, N): through slot k to j
        via[~valid] = np.inf
        best = via.argmin(axis=1).astype(np.int8)  # (N, N)
        reachable = np.isfinite(dist) & ~np.eye(n, dtype=bool)
        next_slot[reachable] = best[reachable]
    return dist, next_slot


def content_fingerprint(scans: Sequence[ScanData]) -> str:
    """A hash of everything a graph is built from (scan names, viewpoint ids, positions,
    heights, adjacency): the key of caches derived from the graph."""
    digest = hashlib.sha1(str(_CACHE_VERSION).encode())
    for s in scans:
        digest.update(f"{s.scan}\0{chr(1).join(s.viewpoints)}\0".encode())
        for a in (s.positions, s.heights, s.adjacency):
            digest.update(np.ascontiguousarray(a).tobytes())
    return digest.hexdigest()[:16]


class NavGraph:
    """Navigation graphs of a set of scans with one global viewpoint index. See module doc."""

    def __init__(self, scans: Sequence[ScanData], all_pairs: Sequence[tuple[np.ndarray, np.ndarray]] | None = None):
        if not scans:
            raise DataError("a navigation graph needs at least one scan")
        self.scans: list[str] = [s.scan for s in scans]
        self.fingerprint = content_fingerprint(scans)
        self.scan_data: dict[str, ScanData] = {s.scan: s for s in scans}
        sizes = np.array([len(s.viewpoints) for s in scans], dtype=np.int64)
        self.scan_offset = np.concatenate([[0], np.cumsum(sizes)])  # (S+1,)
        self.pair_offset = np.concatenate([[0], np.cumsum(sizes**2)])  # (S+1,)
        self.viewpoints: list[str] = [vp for s in scans for vp in s.viewpoints]
        self.keys: list[str] = [f"{s.scan}_{vp}" for s in scans for vp in s.viewpoints]
        self._index = {(s.scan, vp): int(self.scan_offset[k]) + i
                       for k, s in enumerate(scans) for i, vp in enumerate(s.viewpoints)}
        self._scan_index = {s: k for k, s in enumerate(self.scans)}
        self.scan_of = np.repeat(np.arange(len(scans), dtype=np.int32), sizes)  # (V,)
        self.local_of = (np.arange(len(self.viewpoints)) - self.scan_offset[self.scan_of]).astype(np.int64)
        self.positions = np.concatenate([s.positions for s in scans])  # (V, 3)
        self.heights = np.concatenate([s.heights for s in scans])  # (V,)
        self.pair_base = self.pair_offset[self.scan_of] + self.local_of * sizes[self.scan_of]  # (V,)

        degree = max(int(s.adjacency.sum(axis=1).max()) for s in scans)
        local_nb = []
        for s in scans:
            nb = np.full((len(s.viewpoints), degree), -1, dtype=np.int64)
            for i, row in enumerate(s.adjacency):
                js = np.flatnonzero(row)
                nb[i, : len(js)] = js
            local_nb.append(nb)
        self.neighbours = np.concatenate([np.where(nb >= 0, nb + self.scan_offset[k], -1)
                                          for k, nb in enumerate(local_nb)]).astype(np.int32)  # (V, K)
        valid = self.neighbours >= 0
        gathered = self.positions[np.where(valid, self.neighbours, 0)]
        self.neighbour_dist = np.where(valid, np.linalg.norm(gathered - self.positions[:, None], axis=2), 0.0)
        if all_pairs is None:
            all_pairs = [_all_pairs(s.positions, s.adjacency, nb) for s, nb in zip(scans, local_nb)]
        self.dist_flat = np.concatenate([d.ravel() for d, _ in all_pairs])  # (sum N^2,) metres
        self.next_slot_flat = np.concatenate([n.ravel() for _, n in all_pairs])  # (sum N^2,) int8

    # ----------------------------------------------------------------------------------- loading
    @classmethod
    def load(cls, root: str | os.PathLike | None = None, scans: Iterable[str] | None = None,
             cache: bool = True) -> "NavGraph":
        """Load the graphs of ``scans`` (default: every scan) from ``<root>/connectivity``.

        All-pairs distances and next hops are cached under the cache directory, keyed by the
        graphs' content (:func:`content_fingerprint`: a file edited in place, even to the same
        size and time, gets its own entry), so later loads skip Dijkstra.
        """
        root = data_root(root)
        scans = list(scans) if scans is not None else list_scans(root)
        data = [read_connectivity(connectivity_file(root, s), s) for s in scans]
        if not cache:
            return cls(data)
        path = cache_dir(root) / f"navgraph_{content_fingerprint(data)}.npz"
        if path.exists():
            try:
                with np.load(path) as z:
                    pairs = [(z[f"d{k}"], z[f"n{k}"]) for k in range(len(scans))]
                return cls(data, pairs)
            except Exception:  # a half-written or foreign cache file: rebuild it
                pass
        graph = cls(data)
        arrays = {}
        for k in range(len(scans)):
            a, b = graph.pair_offset[k], graph.pair_offset[k + 1]
            n = len(data[k].viewpoints)
            arrays[f"d{k}"] = graph.dist_flat[a:b].reshape(n, n)
            arrays[f"n{k}"] = graph.next_slot_flat[a:b].reshape(n, n)
        with atomic_path(path) as tmp:
            np.savez(tmp, **arrays)
        return graph

    # ----------------------------------------------------------------------------------- lookups
    def __len__(self) -> int:
        return len(self.viewpoints)

    def has_scan(self, scan: str) -> bool:
        return scan in self._scan_index

    def index(self, scan: str, viewpoint: str) -> int:
        """Global index of a viewpoint; a clear error for an unknown scan or viewpoint."""
        try:
            return self._index[(scan, viewpoint)]
        except KeyError:
            if scan not in self._scan_index:
                raise DataError(f"unknown scan '{scan}' (not among the {len(self.scans)} loaded scans)") from None
            raise DataError(f"unknown viewpoint '{viewpoint}' in scan '{scan}'") from None

    def indices(self, scan: str, viewpoints: Sequence[str]) -> np.ndarray:
        return np.array([self.index(scan, vp) for vp in viewpoints], dtype=np.int64)

    def scan_viewpoints(self, scan: str) -> np.ndarray:
        """Global indices of the viewpoints of one scan."""
        k = self._scan_index[scan]
        return np.arange(self.scan_offset[k], self.scan_offset[k + 1])

    def _pairs(self, a, b) -> np.ndarray:
        a = np.asarray(a, dtype=np.int64)
        b = np.asarray(b, dtype=np.int64)
        if np.any(self.scan_of[a] != self.scan_of[b]):
            raise ValueError("distance between viewpoints of different scans")
        return self.pair_base[a] + self.local_of[b]

    def distance(self, a, b) -> np.ndarray | float:
        """Shortest-path distance in metres between global indices (broadcasting)."""
        out = self.dist_flat[self._pairs(a, b)]
        return float(out) if out.ndim == 0 else out

    def next_hop(self, a, b) -> np.ndarray:
        """Global index of the next viewpoint on a shortest path a -> b (a itself when a == b)."""
        a = np.asarray(a, dtype=np.int64)
        slot = self.next_slot_flat[self._pairs(a, b)].astype(np.int64)
        return np.where(slot >= 0, self.neighbours[a, np.maximum(slot, 0)], a)

    def shortest_path(self, a: int, b: int) -> list[int]:
        """Global indices of a shortest path from a to b, both included."""
        if not np.isfinite(self.distance(a, b)):
            raise ValueError(f"{self.keys[a]} cannot reach {self.keys[b]}")
        path = [int(a)]
        while path[-1] != b:
            path.append(int(self.next_hop(path[-1], b)))
        return path

    def are_adjacent(self, a, b) -> np.ndarray:
        """Whether b is a navigable neighbour of a (elementwise)."""
        a = np.asarray(a, dtype=np.int64)
        b = np.asarray(b, dtype=np.int64)
        return (self.neighbours[a] == b[..., None]).any(axis=-1)

    def edge_length(self, a, b) -> np.ndarray:
        """Euclidean distance in metres (= the edge weight for adjacent viewpoints)."""
        return np.linalg.norm(self.positions[np.asarray(a)] - self.positions[np.asarray(b)], axis=-1)

    def heading(self, a, b) -> np.ndarray:
        """Heading in radians from a towards b, MatterSim's convention: from +y, clockwise, [0, 2pi)."""
        d = self.positions[np.asarray(b)] - self.positions[np.asarray(a)]
        return np.mod(np.arctan2(d[..., 0], d[..., 1]), 2 * np.pi)

    def elevation(self, a, b) -> np.ndarray:
        """Elevation in radians from a towards b: atan2(dz, |dxy|), up positive."""
        d = self.positions[np.asarray(b)] - self.positions[np.asarray(a)]
        return np.arctan2(d[..., 2], np.linalg.norm(d[..., :2], axis=-1))

    def to_networkx(self, scan: str):
        """The scan as a ``networkx.Graph`` keyed by viewpoint id, edge attribute ``weight`` in metres
        (what the official evaluator builds), for cross-checks and plots."""
        import networkx as nx

        g = nx.Graph()
        for i in self.scan_viewpoints(scan):
            g.add_node(self.viewpoints[i], position=self.positions[i])
            for j in self.neighbours[i][self.neighbours[i] >= 0]:
                g.add_edge(self.viewpoints[i], self.viewpoints[j], weight=float(self.edge_length(i, j)))
        return g
