"""Paired comparisons of evaluated runs: ΔSR, ΔnDTW, ΔSPL (A − B, points) with bootstrap intervals.

A side is a set of runs that differ only by their seed (a row of the results table). Its value is
the mean over seeds of each run's mean over episodes. The interval of A − B is the percentile
interval of a two-level (hierarchical) bootstrap: each resample draws each side's seeds with
replacement, then the episodes with replacement. Where every run of both sides evaluated the same
episodes (the same ``instr_id`` set), one draw of episodes serves every run of the resample, so an
episode's difficulty, shared by both sides, cancels out of the difference (paired by
``instr_id``); where they did not, each drawn seed draws its own episodes (unpaired). The episode
draw is what a seed-only interval leaves out: the split is a sample of instructions too.

A run whose evaluation predates per-episode records (``episodes_<split>.csv``,
:mod:`fgr2r.eval.records`) has only its means: its rows fall back to a seed-level bootstrap (the
seeds drawn, each run's mean as is), and say so.
"""

from __future__ import annotations

import zlib
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from fgr2r.errors import DataError
from fgr2r.eval.records import episodes_file, read_episodes
from fgr2r.eval.results import evaluated_runs, grouped_rows, natural

DELTAS = ("sr", "ndtw", "spl")  # fractions: differences shown in points (x 100)
# a CSV's mean may differ from metrics_<split>.json's by its rounding (four decimals) and no more
ROUNDING = {"sr": 1e-9, "ndtw": 5e-5, "spl": 5e-5}


def bootstrap_differences(a: Sequence[np.ndarray], b: Sequence[np.ndarray], paired: bool, resamples: int,
                          rng: np.random.Generator, chunk: int = 500) -> np.ndarray:
    """Resampled differences of side means, A − B: (resamples, K).

    ``a`` and ``b``: one array per seed, (K, E_i): K metrics of E_i episodes (E_i = 1 for a run's
    mean alone: a seed-level bootstrap). A side's value is the mean over its drawn seeds of each
    drawn seed's mean over its drawn episodes. ``paired``: every array has the same episodes in the
    same order, and each resample draws them once for all runs; else each drawn seed draws its own.
    The draws come from ``rng`` in chunks of ``chunk`` resamples (the same ``rng`` state and
    arguments give the same result).
    """
    if not a or not b:
        raise ValueError("each side needs at least one run")
    k = a[0].shape[0]
    if paired and len({x.shape[1] for x in (*a, *b)}) != 1:
        raise ValueError("paired sides need the same episodes in every run")
    out = np.empty((resamples, k))
    for start in range(0, resamples, chunk):
        r = min(chunk, resamples - start)
        if paired:
            e = a[0].shape[1]
            weights = episode_counts(rng, r, e) / e  # (r, E): each episode's share of a run's mean
            sides = []
            for runs in (a, b):
                means = np.einsum("ske,re->rsk", np.stack(runs), weights)  # (r, seeds, K)
                drawn = rng.integers(0, len(runs), (r, len(runs)))  # (r, seeds) seed indices
                sides.append(np.take_along_axis(means, drawn[:, :, None], axis=1).mean(axis=1))
        else:
            sides = []
            for runs in (a, b):
                total = np.zeros((r, k))
                for _ in range(len(runs)):  # each drawn seed with episodes of its own draw
                    drawn = rng.integers(0, len(runs), r)
                    for i, x in enumerate(runs):  # the resamples whose seed is run i draw episodes of run i
                        where = np.flatnonzero(drawn == i)
                        total[where] += episode_counts(rng, where.size, x.shape[1]) @ x.T / x.shape[1]  # (drawn, K)
                sides.append(total / len(runs))
        out[start:start + r] = sides[0] - sides[1]
    return out


def episode_counts(rng: np.random.Generator, resamples: int, episodes: int) -> np.ndarray:
    """(resamples, episodes) how often each episode is drawn in each resample of ``episodes``
    draws with replacement."""
    drawn = rng.integers(0, episodes, (resamples, episodes)) + episodes * np.arange(resamples)[:, None]
    return np.bincount(drawn.ravel(), minlength=resamples * episodes).reshape(resamples, episodes).astype(float)


@dataclass(frozen=True)
class Side:
    """A row's runs: per seed, the K = len(DELTAS) metrics, (K, E) over its episodes (``ids``),
    or (K, 1) its means where a run lacks per-episode records (``seed_level``)."""

    label: str
    seeds: tuple[int, ...]
    values: tuple[np.ndarray, ...]
    ids: tuple[tuple[str, ...] | None, ...]

    @property
    def seed_level(self) -> bool:
        return any(i is None for i in self.ids)


def run_outcomes(r: dict, split: str) -> tuple[np.ndarray, tuple[str, ...] | None]:
    """An evaluated run's (K, E) per-episode outcomes and their instr_ids, from its evaluation's
    episodes file, checked against its metrics; ((K, 1) means, None) without the file."""
    folder = r["run"] / "eval" / r["evaluation"]
    path = folder / episodes_file(split)
    metrics = r["splits"][split]
    if not path.is_file():
        return np.array([[float(metrics[c])] for c in DELTAS]), None
    records = read_episodes(path)
    for c in DELTAS:
        mean = float(records.values[c].mean())
        if abs(mean - float(metrics[c])) > ROUNDING[c]:
            raise DataError(f"its mean {c} {mean:.6f} is not that of metrics_{split}.json ({float(metrics[c]):.6f}): "
                            "not the records of that evaluation", file=str(path), field=c)
    return np.stack([records.values[c] for c in DELTAS]), records.ids


def aligned(sides: Sequence[Side]) -> tuple[list[list[np.ndarray]], str]:
    """Each side's arrays ready for :func:`bootstrap_differences` and how the row is compared:
    ``paired`` (every run evaluated the same instr_ids: reordered as the first run's),
    ``unpaired`` (episodes that differ) or ``seed-level`` (a run without per-episode records:
    every run's means alone)."""
    if any(s.seed_level for s in sides):
        return [[x.mean(axis=1, keepdims=True) for x in s.values] for s in sides], "seed-level"
    first = sides[0].ids[0]
    if all(set(ids) == set(first) for s in sides for ids in s.ids):
        order = {iid: k for k, iid in enumerate(first)}
        out = []
        for s in sides:
            out.append([x[:, np.argsort([order[i] for i in ids])] for x, ids in zip(s.values, s.ids)])
        return out, "paired"
    return [list(s.values) for s in sides], "unpaired"


def comparison_table(runs: Sequence[str | Path], against: Sequence[str | Path], split: str = "val_unseen",
                     max_iteration: int | None = None, evaluation: str | None = None, resamples: int = 10000,
                     seed: int = 0, level: float = 0.95, module_evaluation: str | None = None) -> str:
    """Markdown: one row per setting of ``runs`` (grouped as in the results table), its ΔSR,
    ΔnDTW and ΔSPL against the one setting of ``against`` (points, A − B) with ``level``
    percentile intervals of :func:`bootstrap_differences` (``resamples``, numpy's
    ``default_rng(seed)``), how each row was compared, and how many comparisons the table holds.
    A run given on both sides, or twice, is refused; so are ``against`` runs of several settings.
    ``evaluation`` and ``module_evaluation`` choose each run's evaluation (:func:`best_evaluation`)."""
    if not 0 < level < 1:
        raise ValueError(f"level {level} is not between 0 and 1")
    if resamples < 1:
        raise ValueError(f"resamples {resamples} is not a positive count")
    # each run once, both sides
    evaluated = evaluated_runs([*runs, *against], split, max_iteration, evaluation, module_evaluation)
    groups, varying = grouped_rows(evaluated, budgets=max_iteration is None)
    in_b = {id(r) for r in evaluated[len(runs):]}
    baseline = [(key, rs) for key, rs in groups.items() if any(id(r) in in_b for r in rs)]
    if len(baseline) != 1:
        names = "; ".join(describe(key) for key, _ in baseline)
        raise DataError(f"the --against runs are of {len(baseline)} settings ({names}): compare with one")
    b_key, b_runs = baseline[0][0], [r for r in baseline[0][1] if id(r) in in_b]
    rows = []
    for key, rs in sorted(groups.items(), key=lambda g: natural(g[0])):
        a_runs = [r for r in rs if id(r) not in in_b]
        if a_runs:
            rows.append((key, a_runs))
    lost = {}
    for r in evaluated:
        if not (r["run"] / "eval" / r["evaluation"] / episodes_file(split)).is_file():
            lost[r["run"]] = f"eval/{r['evaluation']}/{episodes_file(split)}"
    b_seeds = tuple(sorted(r["seed"] for r in b_runs))
    head = ["agent", "module", "features"] + (["settings"] if varying else []) + \
        ["seeds", "against seeds", "compared", "ΔSR", "ΔnDTW", "ΔSPL", "ΔSR, Welch t on seeds"]
    title = (f"{split}: A − B in points, each A a row, B = {describe(b_key)}, seeds "
             f"{','.join(map(str, b_seeds))}; [{100 * level:g} % interval] of a hierarchical bootstrap, "
             f"{resamples} resamples, numpy default_rng([{seed}, crc32 of the compared runs' folder names])")
    lines = [title, "", "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    notes, one_seed = [], False
    for key, a_runs in rows:
        d = difference(a_runs, b_runs, split, describe(key), resamples, seed, level)
        one_seed |= min(len(d.seeds_a), len(d.seeds_b)) == 1
        cells = [key[2], "yes" if key[3] else "no", key[4]] + \
            ([f"`{key[5]}`" if key[5] != "–" else "–"] if varying else []) + \
            [",".join(map(str, d.seeds_a)), ",".join(map(str, d.seeds_b)), d.compared] + d.cells()
        lines.append("| " + " | ".join(cells) + " |")
    lines += ["", family_note(len(rows), level), WELCH_NOTE]
    for run, name in lost.items():
        notes.append(f"{run}: no per-episode records ({name}; an evaluation from before they were kept): "
                     "its rows are compared seed-level (seeds drawn, each run's mean as is; no episode draw)")
    if one_seed:
        notes.append("a side of one seed: its seed-to-seed spread is not in the interval"
                     + ("; seed-level with one seed a side: no interval" if any(
                         "(no interval)" in line for line in lines) else ""))
    return "\n".join(lines + notes)


@dataclass(frozen=True)
class Difference:
    """A − B of one row, in points: ``estimate``, ``low`` and ``high`` (K,) = len(DELTAS), the
    bootstrap interval's ends; ``welch`` Welch's t interval of ΔSR on the seeds (None with one
    seed a side); ``how`` paired | unpaired | seed-level; ``episodes`` per run."""

    estimate: np.ndarray
    low: np.ndarray
    high: np.ndarray
    welch: tuple[float, float] | None
    how: str
    episodes: int
    seeds_a: tuple[int, ...]
    seeds_b: tuple[int, ...]

    @property
    def degenerate(self) -> bool:
        """Seed-level with one seed a side: nothing to resample."""
        return self.how == "seed-level" and len(self.seeds_a) == 1 and len(self.seeds_b) == 1

    @property
    def compared(self) -> str:
        return f"{self.episodes} episodes, paired" if self.how == "paired" else \
            "episodes, unpaired" if self.how == "unpaired" else "seed-level"

    def cells(self) -> list[str]:
        """The ΔSR, ΔnDTW, ΔSPL cells ("estimate [low, high]", * where it excludes zero) and the
        Welch cell."""
        out = [f"{points(e)} (no interval)" if self.degenerate else
               f"{points(e)} [{points(lo)}, {points(hi)}]" + ("*" if lo > 0 or hi < 0 else "")
               for e, lo, hi in zip(self.estimate, self.low, self.high)]
        w = self.welch
        return out + ["–" if w is None else f"[{points(w[0])}, {points(w[1])}]" + ("*" if w[0] > 0 or w[1] < 0 else "")]


def difference(a_runs: Sequence[dict], b_runs: Sequence[dict], split: str, name: str, resamples: int = 10000,
               seed: int = 0, level: float = 0.95) -> Difference:
    """A − B of two sides' evaluated runs (:func:`~fgr2r.eval.results.evaluated_runs` dicts) with
    the ``level`` percentile interval of :func:`bootstrap_differences`; the generator is numpy's
    ``default_rng([seed, crc32(key)])`` of the compared runs' :func:`comparison_key`, so the same
    two groups of runs get the same interval in whatever table or command compares them (``name``
    labels the A side in messages)."""
    a_side, b_side = side(name, a_runs, split), side("B", b_runs, split)
    arrays, how = aligned([a_side, b_side])
    estimate = 100 * (np.mean([x.mean(axis=1) for x in arrays[0]], axis=0)
                      - np.mean([x.mean(axis=1) for x in arrays[1]], axis=0))
    rng = np.random.default_rng([seed, zlib.crc32(comparison_key(a_runs, b_runs).encode())])
    samples = 100 * bootstrap_differences(arrays[0], arrays[1], how != "unpaired", resamples, rng)
    tail = (1 - level) / 2
    low, high = np.quantile(samples, [tail, 1 - tail], axis=0)
    welch = welch_interval(100 * np.array([x[0].mean() for x in arrays[0]]),
                           100 * np.array([x[0].mean() for x in arrays[1]]), level)
    return Difference(estimate, low, high, welch, how, arrays[0][0].shape[1], a_side.seeds, b_side.seeds)


def comparison_key(a_runs: Sequence[dict], b_runs: Sequence[dict]) -> str:
    """What a comparison compares, as text: each side's run folder names, sorted ("A: x, y | B: z").
    The bootstrap's generator is seeded from it rather than from a row's label, which differs
    between ``results --against`` and ``curves --budget``."""
    return " | ".join(f"{label}: " + ", ".join(sorted(Path(r["run"]).name for r in rs))
                      for label, rs in (("A", a_runs), ("B", b_runs)))


def family_note(rows: int, level: float) -> str:
    """How many comparisons a table of ``rows`` rows holds, and how many intervals exclude zero by
    chance alone at ``level``."""
    count = rows * len(DELTAS)
    return (f"{count} comparisons ({rows} row{'s' * (rows != 1)} × {len(DELTAS)} metrics); * marks an "
            f"interval that excludes zero. Where nothing differs, each does so with probability about "
            f"{1 - level:.2g}: about {count * (1 - level):.2g} of these by chance alone (a level of "
            f"1 − {1 - level:.2g}/{count} = {1 - (1 - level) / count:.4g} holds for the whole table).")


WELCH_NOTE = ("ΔSR, Welch t on seeds: Welch's t interval of the seeds' SR at the same level (– with one seed a "
              "side). With few seeds it is the wider one and the one to read: a bootstrap draws seeds as if the seen "
              "ones were all there are, so with three a side its seed term is about 0.8 of the usual estimate and has "
              "no t quantile (a seed-level interval of 3 against 3 is about half of Welch's or less).")


def welch_interval(a: np.ndarray, b: np.ndarray, level: float) -> tuple[float, float] | None:
    """Welch's t interval of mean(a) − mean(b) at ``level`` (unequal variances, Welch–Satterthwaite
    degrees of freedom); None with fewer than two values a side."""
    from scipy import stats

    if len(a) < 2 or len(b) < 2:
        return None
    d = float(a.mean() - b.mean())
    va, vb = a.var(ddof=1) / len(a), b.var(ddof=1) / len(b)
    if va + vb == 0:
        return d, d
    df = (va + vb) ** 2 / (va ** 2 / (len(a) - 1) + vb ** 2 / (len(b) - 1))
    half = float(stats.t.ppf(0.5 + level / 2, df) * np.sqrt(va + vb))
    return d - half, d + half


def points(x: float) -> str:
    """A difference in points, signed, one decimal; no "-0.0" for a value that rounds to zero."""
    return f"{x + 0.0:+.1f}" if round(x, 1) != 0 else "+0.0"


def side(label: str, runs: Sequence[dict], split: str) -> Side:
    """One side's outcomes, its runs in order of seed (then folder), so that the bootstrap's draw
    does not depend on the order the runs were given in."""
    runs = sorted(runs, key=lambda r: (r["seed"], Path(r["run"]).name))
    outcomes = [run_outcomes(r, split) for r in runs]
    return Side(label, tuple(r["seed"] for r in runs), tuple(o[0] for o in outcomes), tuple(o[1] for o in outcomes))


def describe(key: tuple) -> str:
    """A row's name: agent, module, features and setting (and the dataset and rule where R4R)."""
    dataset, rule, agent, sub, features, setting = key[:6]
    where = f"{dataset.upper()} {rule} " if dataset != "r2r" else ""
    return f"{where}{agent} {'with' if sub else 'without'} the module, {features}" + \
        (f", {setting}" if setting != "–" else "")
