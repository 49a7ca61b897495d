"""The navigation (``unobstructed``) and ``visible`` graphs of a house's viewpoints: wall- and
furniture-free edges thinned to a relaxed Gabriel graph, the stairs, and repairs of rooms that
furniture cut off."""

from __future__ import annotations

import itertools
import math

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import connected_components

from fgr2r.data.synthetic.house.geometry import _rect_segments, crosses
from fgr2r.data.synthetic.house.parts import House, _Retry

EDGE_MAX = 3.3  # metres, longest navigable edge
REPAIR_MAX = 3.5  # metres, longest edge added to reconnect a room cut off by furniture
VISIBLE_MAX = 12.0  # metres, farthest visible viewpoint
GABRIEL = 0.8  # an edge is dropped when a common neighbour k has d_ik^2 + d_kj^2 < GABRIEL * d_ij^2


def _floor_edges(xy: np.ndarray, walls: np.ndarray, blocks: np.ndarray) -> np.ndarray:
    """Navigable edges among one floor's viewpoints: (N, N) bool (see :mod:`fgr2r.data.synthetic.house`)."""
    n = len(xy)
    d2 = ((xy[:, None] - xy[None]) ** 2).sum(-1)
    ii, jj = np.triu_indices(n, 1)
    near = d2[ii, jj] <= EDGE_MAX ** 2
    ii, jj = ii[near], jj[near]
    ok = ~crosses(xy[ii], xy[jj], np.concatenate([walls, blocks]))
    cand = np.zeros((n, n), dtype=bool)
    cand[ii[ok], jj[ok]] = True
    cand |= cand.T
    inside = cand[:, None, :] & cand[None, :, :] & (d2[:, None, :] + d2[None, :, :] < GABRIEL * d2[:, :, None])
    return cand & ~inside.any(-1)


def _visible_pairs(xy: np.ndarray, walls: np.ndarray) -> np.ndarray:
    n = len(xy)
    ii, jj = np.triu_indices(n, 1)
    near = ((xy[ii] - xy[jj]) ** 2).sum(-1) <= VISIBLE_MAX ** 2
    ii, jj = ii[near], jj[near]
    ok = ~crosses(xy[ii], xy[jj], walls)
    vis = np.zeros((n, n), dtype=bool)
    vis[ii[ok], jj[ok]] = True
    return vis | vis.T


def _reconnect(adj: np.ndarray, xy: np.ndarray, floor_of: np.ndarray, walls: dict[int, np.ndarray]) -> None:
    """Join components cut off by furniture with the shortest wall-free edge (<= REPAIR_MAX)."""
    while True:
        ncomp, label = connected_components(csr_matrix(adj), directed=False)
        if ncomp == 1:
            return
        main = np.bincount(label).argmax()
        a = np.flatnonzero(label == main)
        b = np.flatnonzero(label != main)
        d = np.linalg.norm(xy[a][:, None] - xy[b][None], axis=-1)
        d[floor_of[a][:, None] != floor_of[b][None]] = np.inf
        for flat in np.argsort(d, axis=None):
            i, j = np.unravel_index(flat, d.shape)
            if d[i, j] > REPAIR_MAX:
                raise _Retry("a part of the house cannot be reached")
            p, q = a[i], b[j]
            if not crosses(xy[[p]], xy[[q]], walls[int(floor_of[p])])[0]:
                adj[p, q] = adj[q, p] = True
                break


def _connect(house: House) -> None:
    """Fill ``adjacency`` and ``visible`` from the local geometry (see :mod:`fgr2r.data.synthetic.house`)."""
    vps = house.viewpoints
    n = len(vps)
    xy = np.array([v.xy for v in vps], dtype=np.float64)
    inc = house.included
    floor_of = np.array([v.floor for v in vps])
    flat = np.array([v.kind != "stair" for v in vps]) & inc
    adj = np.zeros((n, n), dtype=bool)
    vis = np.zeros((n, n), dtype=bool)
    for f, walls in house.walls.items():
        idx = np.flatnonzero(flat & (floor_of == f))
        blocks = np.array([s for o in house.objects if o.obstacle and o.floor == f
                           for s in _rect_segments(o.box[0:2] + o.box[3:5], shrink=0.05)]).reshape(-1, 4)
        adj[np.ix_(idx, idx)] = _floor_edges(xy[idx], walls, blocks)
        vis[np.ix_(idx, idx)] = _visible_pairs(xy[idx], walls)
    # stairs: bottom landing - steps - top landing, seen from the hallway ends around them
    rooms = house.rooms
    for well in (r for r in rooms if r.kind == "stairs"):
        steps = sorted((k for k, v in enumerate(vps) if v.kind == "stair" and v.room == well.id),
                       key=lambda k: vps[k].xy[0])
        below = [k for k, v in enumerate(vps) if v.included and v.kind == "room" and rooms[v.room].kind == "hallway"
                 and v.floor == well.floor]
        above = [k for k, v in enumerate(vps) if v.included and v.kind == "room" and rooms[v.room].kind == "hallway"
                 and v.floor == well.floor + 1]
        bottom = max(below, key=lambda k: vps[k].xy[0])
        top = min(above, key=lambda k: vps[k].xy[0])
        chain = [bottom] + steps + [top]
        for a, b in itertools.pairwise(chain):
            adj[a, b] = adj[b, a] = True
        near = [k for k in below if math.dist(vps[k].xy, vps[bottom].xy) < 6.0] + \
               [k for k in above if math.dist(vps[k].xy, vps[top].xy) < 6.0]
        group = sorted(set(near) | set(steps))
        vis[np.ix_(group, group)] = True
    idx = np.flatnonzero(inc)
    sub = adj[np.ix_(idx, idx)]
    _reconnect(sub, xy[idx], floor_of[idx], house.walls)
    adj[np.ix_(idx, idx)] = sub
    vis |= adj
    np.fill_diagonal(vis, False)
    np.fill_diagonal(adj, False)
    house.adjacency, house.visible = adj, vis
