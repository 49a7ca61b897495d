"""The physical traversal: the trajectory an agent walks to carry out its search and then its
chosen route (:func:`physical_traversal`, the leaderboard's rule for search-based agents)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from fgr2r.data.graph import NavGraph
from fgr2r.eval.pragmatic.search import Route, SearchState
from fgr2r.sim.panoramic import PanoramicEnv


def _walks(graph: NavGraph, src: np.ndarray, dst: np.ndarray) -> list[list[tuple[int, int]]]:
    """For each leg k, the hops ``(from, to)`` of the graph's shortest path src[k] -> dst[k]
    (global indices; none where they are equal), all legs advanced at once, one hop per pass."""
    legs: list[list[tuple[int, int]]] = [[] for _ in range(len(src))]
    cur = np.asarray(src, dtype=np.int64).copy()
    dst = np.asarray(dst, dtype=np.int64)
    while True:
        moving = np.flatnonzero(cur != dst)
        if not len(moving):
            return legs
        nxt = graph.next_hop(cur[moving], dst[moving])
        stuck = moving[nxt == cur[moving]]  # next_hop stays put only when dst is unreachable
        if len(stuck):
            k = int(stuck[0])
            raise ValueError(f"{graph.keys[cur[k]]} cannot reach {graph.keys[dst[k]]}")
        for k, v in zip(moving.tolist(), nxt.tolist()):
            legs[k].append((int(cur[k]), v))
        cur[moving] = nxt


def physical_traversal(graph: NavGraph, expanded: Sequence[SearchState], route: Route,
                       env: PanoramicEnv | None = None) -> list[list]:
    """The trajectory an agent physically walks to carry out its search and then ``route``.

    ``expanded``: the instruction's expanded states in expansion order (the root first, as
    :func:`search_with_expansions` gives them); ``route``: the chosen candidate. -> the
    leaderboard list ``[[viewpoint_id, heading, elevation], ...]`` (radians): each expanded state
    in turn, joined by shortest-path walks, then the walk to the route's end and its last state,
    then, if the route stopped, its STOP (a repeat of the last entry, as the environment records
    it). A walk's move faces the next viewpoint at elevation 0 (the environment's own move, from
    ``env``, a :class:`PanoramicEnv` of ``graph``, built when not given); consecutive identical
    entries collapse.
    """
    env = PanoramicEnv(graph) if env is None else env
    end = route.trajectory[-1]
    stops = [(s.viewpoint, float(s.heading), float(s.elevation)) for s in expanded]
    stops.append((int(route.viewpoints[-1]), float(end[1]), float(end[2])))
    legs = _walks(graph, np.array([v for v, _, _ in stops[:-1]], dtype=np.int64),
                  np.array([v for v, _, _ in stops[1:]], dtype=np.int64))
    hops = [h for leg in legs for h in leg]
    heading = elevation = np.zeros(0)
    if hops:
        # one environment step for every hop at once: the heading a move leaves the agent facing
        # comes from the simulator's table, bit for bit what the search's own moves recorded
        src = np.array([a for a, _ in hops], dtype=np.int64)
        dst = np.array([b for _, b in hops], dtype=np.int64)
        slot = np.argmax(graph.neighbours[src] == dst[:, None], axis=1)
        env.reset_arrays(src, np.full(len(src), -1), np.zeros(len(src)))
        moved = env.step(slot)
        heading, elevation = moved.heading, moved.elevation
    out: list[list] = []

    def visit(vp: int, h: float, e: float) -> None:
        entry = [graph.viewpoints[vp], float(h), float(e)]
        if not out or out[-1] != entry:
            out.append(entry)

    k = 0
    for i, (vp, h, e) in enumerate(stops):
        if i:
            for _, b in legs[i - 1]:
                visit(b, heading[k], elevation[k])
                k += 1
        visit(vp, h, e)  # at the state itself: turn to face as the search did there
    if route.stopped:
        out.append(list(out[-1]))
    return out
