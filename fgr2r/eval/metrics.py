"""Navigation metrics as pure functions of graph distances (official semantics).

Trajectories and reference paths are sequences of *global viewpoint indices* of a
:class:`~fgr2r.data.graph.NavGraph`; distances are shortest-path (geodesic) metres.
All rates are fractions in [0, 1].

The one place that decides the conventions that differ between codebases:

- success: final distance to the goal **< 3.0 m** (strict, the official R2R evaluator);
- OSR: the nearest visited viewpoint is < 3.0 m from the goal;
- SPL = S * d(start, goal) / max(PL, d(start, goal)) with the **shortest-path** distance (1 for a
  successful walk of length 0 to a goal at its start, where the ratio is 0 / 0);
- nDTW = exp(-DTW / (3.0 * |R|)), SDTW counts success with final distance **<= 3.0 m**
  (google-research r4r), CLS after Jain et al. 2019;
- consecutive repeated viewpoints (turning in place) are removed before DTW and CLS.
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np

from fgr2r.data.graph import NavGraph

SUCCESS_DISTANCE = 3.0  # metres
METRIC_KEYS = ("pl", "ne", "osr", "sr", "spl", "ndtw", "sdtw", "cls")


def dedup_consecutive(path: Sequence[int]) -> list[int]:
    """Drop consecutive repeats: [a, a, b, b, a] -> [a, b, a]."""
    out: list[int] = []
    for v in path:
        if not out or out[-1] != v:
            out.append(int(v))
    return out


def path_length(graph: NavGraph, path: Sequence[int]) -> float:
    """Sum of distances between consecutive viewpoints, metres (repeats add 0)."""
    p = np.asarray(path, dtype=np.int64)
    if len(p) < 2:
        return 0.0
    return float(np.sum(graph.distance(p[:-1], p[1:])))


def navigation_error(graph: NavGraph, path: Sequence[int], goal: int) -> float:
    """Distance from the final viewpoint to the goal, metres."""
    return graph.distance(int(path[-1]), int(goal))


def oracle_error(graph: NavGraph, path: Sequence[int], goal: int) -> float:
    """Distance from the visited viewpoint nearest the goal, metres."""
    return float(np.min(graph.distance(np.asarray(path, dtype=np.int64), int(goal))))


def success(nav_error: float) -> float:
    return float(nav_error < SUCCESS_DISTANCE)


def spl(succeeded: float, shortest: float, length: float) -> float:
    """Success weighted by path length: S * l / max(p, l), l the shortest start-goal distance
    [m], p the walk's length [m], written as S * (1 if p <= l else l / p): the same value for every
    l > 0, and 1 for a successful walk that stays at a goal equal to its start (l = p = 0, an R4R
    join that returns to its start), where l / max(p, l) is 0 / 0."""
    if not succeeded:
        return 0.0
    return succeeded * (1.0 if length <= shortest else shortest / length)


def _pairwise(graph: NavGraph, a: Sequence[int], b: Sequence[int]) -> np.ndarray:
    a = np.asarray(a, dtype=np.int64)
    b = np.asarray(b, dtype=np.int64)
    return graph.distance(a[:, None], b[None, :])  # (|a|, |b|)


def dtw(graph: NavGraph, prediction: Sequence[int], reference: Sequence[int]) -> float:
    """Dynamic time warping cost in metres (consecutive repeats removed from both)."""
    q = dedup_consecutive(prediction)
    r = dedup_consecutive(reference)
    d = _pairwise(graph, q, r).tolist()
    inf = math.inf
    prev = [0.0] + [inf] * len(r)
    for i in range(len(q)):
        cur = [inf] * (len(r) + 1)
        row = d[i]
        for j in range(1, len(r) + 1):
            cur[j] = row[j - 1] + min(prev[j], cur[j - 1], prev[j - 1])
        prev = cur
    return prev[len(r)]


def ndtw(graph: NavGraph, prediction: Sequence[int], reference: Sequence[int]) -> float:
    """Normalised DTW = exp(-DTW / (3.0 * |R|)), in (0, 1]."""
    r = dedup_consecutive(reference)
    return math.exp(-dtw(graph, prediction, r) / (SUCCESS_DISTANCE * len(r)))


def sdtw(graph: NavGraph, prediction: Sequence[int], reference: Sequence[int]) -> float:
    """Success-weighted nDTW; success here is final distance <= 3.0 m (the r4r reference)."""
    ok = graph.distance(int(prediction[-1]), int(reference[-1])) <= SUCCESS_DISTANCE
    return ndtw(graph, prediction, reference) if ok else 0.0


def cls(graph: NavGraph, prediction: Sequence[int], reference: Sequence[int]) -> float:
    """Coverage weighted by length score (Jain et al. 2019), in [0, 1]."""
    q = dedup_consecutive(prediction)
    r = dedup_consecutive(reference)
    coverage = float(np.mean(np.exp(-_pairwise(graph, r, q).min(axis=1) / SUCCESS_DISTANCE)))
    expected = coverage * path_length(graph, r)
    denom = expected + abs(expected - path_length(graph, q))
    return coverage * expected / denom if denom > 0 else 0.0


def episode_metrics(graph: NavGraph, trajectory: Sequence[int], reference: Sequence[int]) -> dict[str, float]:
    """All metrics of one episode; ``reference`` is the ground-truth path (start .. goal)."""
    start, goal = int(reference[0]), int(reference[-1])
    length = path_length(graph, trajectory)
    ne = navigation_error(graph, trajectory, goal)
    s = success(ne)
    return {
        "pl": length,
        "ne": ne,
        "osr": success(oracle_error(graph, trajectory, goal)),
        "sr": s,
        "spl": spl(s, graph.distance(start, goal), length),
        "ndtw": ndtw(graph, trajectory, reference),
        "sdtw": sdtw(graph, trajectory, reference),
        "cls": cls(graph, trajectory, reference),
    }


def summarize(per_episode: Sequence[dict[str, float]]) -> dict[str, float]:
    """Means over episodes, plus ``n``."""
    out = {k: float(np.mean([m[k] for m in per_episode])) for k in METRIC_KEYS} if per_episode else \
        {k: float("nan") for k in METRIC_KEYS}
    out["n"] = len(per_episode)
    return out


def format_metrics(label, evals: dict[str, dict]) -> str:
    """A table a person can read: one row per split, the shift confusion below it."""
    head = f"{str(label)}\n{'':<14}" + "".join(f"{k.upper():>8}" for k in METRIC_KEYS)
    rows = [head]
    for split, m in evals.items():
        rows.append(f"{split:<14}" + "".join(f"{m[k]:>8.3f}" for k in METRIC_KEYS))
        if "shift" in m:
            s = m["shift"]
            rows.append(f"{'':<14}shift TP {s['tp']} TN {s['tn']} FP {s['fp']} FN {s['fn']}  "
                        f"acc {s['accuracy']:.3f} P {s['precision']:.3f} R {s['recall']:.3f} F1 {s['f1']:.3f}")
    return "\n".join(rows)
