"""From the sub-path aligner's scores to sub-paths, and how alignments are compared.

Decoding over end indices (:func:`decode`: posterior marginals by forward-backward, or Viterbi),
the proportional baseline (:func:`proportional_sub_paths`) and the agreement of sub-path ends
(:func:`end_agreement`).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

SubPath = tuple[int, int]


# ------------------------------------------------------------------------------------ decoding
def _logsumexp(x: np.ndarray, axis: int) -> np.ndarray:
    m = np.max(x, axis=axis, keepdims=True)
    m = np.where(np.isfinite(m), m, 0.0)
    with np.errstate(divide="ignore"):
        return np.squeeze(m, axis) + np.log(np.sum(np.exp(x - m), axis=axis))


def end_marginals(scores: np.ndarray) -> np.ndarray:
    """(n, P) posterior probability that sub-instruction i ends at viewpoint k, under the CRF
    with ``scores`` (n, P, P) (forward-backward over end indices)."""
    n, p, _ = scores.shape
    fwd = np.full((n, p), -np.inf)
    fwd[0] = scores[0, 0]
    for i in range(1, n):
        fwd[i] = _logsumexp(fwd[i - 1][:, None] + scores[i], axis=0)
    bwd = np.full((n, p), -np.inf)
    bwd[n - 1, p - 1] = 0.0
    for i in range(n - 2, -1, -1):
        bwd[i] = _logsumexp(scores[i + 1] + bwd[i + 1][None, :], axis=1)
    return np.exp(fwd + bwd - fwd[n - 1, p - 1])


def _best_monotone(gain: np.ndarray, pairwise: np.ndarray | None = None) -> list[int]:
    """Non-decreasing ends e_0 <= ... <= e_{n-1} = P-1 with e_0 >= 0 maximising
    ``sum_i gain[i, e_i]`` (+ ``pairwise[i, e_{i-1}, e_i]`` when given, with e_{-1} = 0)."""
    n, p = gain.shape
    upper = np.triu(np.ones((p, p), dtype=bool))
    best = gain[0] + (pairwise[0, 0] if pairwise is not None else 0.0)
    back = np.zeros((n, p), dtype=np.int64)
    for i in range(1, n):
        step = best[:, None] + (pairwise[i] if pairwise is not None else gain[i][None, :])
        step = np.where(upper, step, -np.inf)  # (from, to)
        back[i] = step.argmax(0)
        best = step.max(0)
    ends = [p - 1]
    for i in range(n - 1, 0, -1):
        ends.append(int(back[i, ends[-1]]))
    return ends[::-1]


def decode(scores: np.ndarray, method: str = "marginal") -> tuple[SubPath, ...]:
    """Sub-paths from (n, P, P) scores: ``viterbi`` (the best alignment) or ``marginal`` (the
    alignment maximising the expected number of exact ends)."""
    if method == "viterbi":
        ends = _best_monotone(np.zeros(scores.shape[:2]), scores)
    elif method == "marginal":
        ends = _best_monotone(end_marginals(scores))
    else:
        raise ValueError(f"unknown decode method '{method}'; known: marginal, viterbi")
    return ends_to_sub_paths(ends)


def ends_to_sub_paths(ends: Sequence[int]) -> tuple[SubPath, ...]:
    """``[2, 3, 4]`` -> ``((0, 2), (2, 3), (3, 4))``."""
    out, start = [], 0
    for e in ends:
        out.append((start, int(e)))
        start = int(e)
    return tuple(out)


# ------------------------------------------------------------------------------------ baseline
def proportional_sub_paths(word_counts: Sequence[int], path_len: int) -> tuple[SubPath, ...]:
    """The proportional baseline: sub-instruction i ends at round(share_i * (P - 1)), share_i the
    fraction of words in sub-instructions 0..i (halves round up); the last ends at the goal.

    >>> proportional_sub_paths([2, 2, 4], 5)   # shares 1/4, 1/2, 1 of 4 edges
    ((0, 1), (1, 2), (2, 4))
    """
    if path_len < 1 or not word_counts:
        raise ValueError("need a path and at least one sub-instruction")
    wc = np.asarray(word_counts, dtype=np.float64)
    share = np.cumsum(wc) / wc.sum() if wc.sum() > 0 else np.arange(1, len(wc) + 1) / len(wc)
    ends = np.floor(share * (path_len - 1) + 0.5).astype(int)
    ends = np.maximum.accumulate(np.clip(ends, 0, path_len - 1))
    ends[-1] = path_len - 1
    return ends_to_sub_paths(ends)


# ------------------------------------------------------------------------------------ metrics
def end_agreement(predicted: Sequence[Sequence[SubPath]], reference: Sequence[Sequence[SubPath]]) -> dict:
    """Agreement of sub-path ends, the last of each instruction excluded (it is the goal by
    construction): ``exact`` (fraction in [0, 1] of ends equal), ``mae`` (mean absolute end
    difference, viewpoints), ``ends`` (how many were compared) and ``instructions_exact`` (fraction
    of instructions with every end right)."""
    if len(predicted) != len(reference):
        raise ValueError(f"{len(predicted)} predictions for {len(reference)} references")
    diffs, whole = [], []
    for pred, ref in zip(predicted, reference):
        if len(pred) != len(ref):
            raise ValueError(f"an alignment of {len(pred)} sub-paths for {len(ref)} sub-instructions")
        d = [abs(a[1] - b[1]) for a, b in zip(pred[:-1], ref[:-1])]
        diffs.extend(d)
        whole.append(not any(d))
    diffs_a = np.asarray(diffs, dtype=np.float64)
    return {"exact": float((diffs_a == 0).mean()) if len(diffs_a) else 1.0,
            "mae": float(diffs_a.mean()) if len(diffs_a) else 0.0,
            "ends": len(diffs_a),
            "instructions_exact": float(np.mean(whole)) if whole else 1.0}
