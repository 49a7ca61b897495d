"""Plane geometry of a floor plan, in the local frame (metres): whether segments cross walls
(:func:`crosses`), a rectangle's sides, cutting a gap out of a wall line, rectangle overlap."""

from __future__ import annotations

import numpy as np


def _orient(ax, ay, bx, by, cx, cy):
    return (bx - ax) * (cy - ay) - (by - ay) * (cx - ax)


def crosses(p: np.ndarray, q: np.ndarray, segs: np.ndarray) -> np.ndarray:
    """(N,) bool: segment p[i] -> q[i] properly crosses one of ``segs`` (M, 4) [x0, y0, x1, y1].

    Touching (an end on a wall line, as a doorway viewpoint is) is not crossing."""
    if len(segs) == 0 or len(p) == 0:
        return np.zeros(len(p), dtype=bool)
    px, py = p[:, 0:1], p[:, 1:2]
    qx, qy = q[:, 0:1], q[:, 1:2]
    ax, ay, bx, by = (segs[None, :, k] for k in range(4))
    d1 = _orient(ax, ay, bx, by, px, py)
    d2 = _orient(ax, ay, bx, by, qx, qy)
    d3 = _orient(px, py, qx, qy, ax, ay)
    d4 = _orient(px, py, qx, qy, bx, by)
    eps = 1e-9
    return ((d1 * d2 < -eps) & (d3 * d4 < -eps)).any(axis=1)


def _rect_segments(r, shrink: float = 0.0) -> list[tuple[float, float, float, float]]:
    x0, y0, x1, y1 = r[0] + shrink, r[1] + shrink, r[2] - shrink, r[3] - shrink
    return [(x0, y0, x1, y0), (x1, y0, x1, y1), (x1, y1, x0, y1), (x0, y1, x0, y0)]


def _cut(seg, axis: str, at: float, lo: float, hi: float):
    """Remove the gap [lo, hi] of a wall line from ``seg`` if ``seg`` lies on that line."""
    x0, y0, x1, y1 = seg
    if axis == "x" and abs(y0 - at) < 1e-6 and abs(y1 - at) < 1e-6:
        a, b = sorted((x0, x1))
        make = lambda u, v: (u, at, v, at)
    elif axis == "y" and abs(x0 - at) < 1e-6 and abs(x1 - at) < 1e-6:
        a, b = sorted((y0, y1))
        make = lambda u, v: (at, u, at, v)
    else:
        return [seg]
    if hi <= a or lo >= b:
        return [seg]
    out = []
    if lo > a + 1e-6:
        out.append(make(a, lo))
    if hi < b - 1e-6:
        out.append(make(hi, b))
    return out


def _overlaps(r, others, gap: float = 0.0) -> bool:
    for o in others:
        if r[0] < o[2] + gap and o[0] < r[2] + gap and r[1] < o[3] + gap and o[1] < r[3] + gap:
            return True
    return False


def _inside(pt, r) -> bool:
    return r[0] <= pt[0] <= r[2] and r[1] <= pt[1] <= r[3]
