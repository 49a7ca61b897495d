"""Learning curves of training runs: a validation metric against the iteration, from each run's
``metrics.jsonl``, as a table, as a picture, and as the gain over the last iterations (has the
curve flattened?).

A run directory (written by training) holds ``config.yaml`` (agent, module, features, seed) and
``metrics.jsonl`` (one JSON object per log line; evaluation lines carry ``<split>/<metric>``
keys). A resumed run drops what its killed process logged after the last checkpoint
(fgr2r.run.folders); in a run resumed by an older version an iteration may appear twice, and the
later line wins. A NaN or infinite value (a diverged evaluation) is no point of the curve: the
table shows "–" there, and the gain and the picture leave it out.
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from fgr2r.errors import DataError
from fgr2r.eval.results import RUN_KEYS, checked_settings, distinct_runs
from fgr2r.run.config import read_run_config
from fgr2r.run.logger import read_metrics

METRICS = ("pl", "ne", "osr", "sr", "spl", "ndtw", "sdtw", "cls")
PERCENT = frozenset(METRICS) - {"pl", "ne"}  # rates, shown as percentages


@dataclass(frozen=True)
class Curve:
    """One run's ``split``/``metric`` at each evaluated iteration (ascending)."""

    run: str
    agent: str
    subinstr: bool
    features: str
    seed: int
    split: str
    metric: str
    iterations: np.ndarray  # (E,) int
    values: np.ndarray  # (E,) float, as logged (fractions for rates, metres for pl and ne), all finite
    not_finite: tuple[int, ...] = ()  # iterations that logged NaN or infinity, left out of the curve

    @property
    def label(self) -> str:
        return f"{self.agent} {'with' if self.subinstr else 'without'} the module, seed {self.seed}"

    def gain_over_last(self, iterations: int) -> float | None:
        """Value at the last evaluation minus the value ``iterations`` earlier (linearly
        interpolated between evaluations); None when the run is shorter than that."""
        last = int(self.iterations[-1])
        start = last - iterations
        if start < int(self.iterations[0]):
            return None
        return float(self.values[-1] - np.interp(start, self.iterations, self.values))


def learning_curve(run: str | Path, split: str = "val_unseen", metric: str = "sr") -> Curve:
    run = Path(run)
    if metric not in METRICS:
        raise ValueError(f"unknown metric '{metric}'; known: {', '.join(METRICS)}")
    for name in ("config.yaml", "metrics.jsonl"):
        if not (run / name).is_file():
            raise DataError("not a training run directory (missing file)", file=str(run / name))
    cfg = read_run_config(run / "config.yaml", tuple(RUN_KEYS))
    checked_settings(cfg, run / "config.yaml", RUN_KEYS)
    key = f"{split}/{metric}"
    by_iteration: dict[int, float] = {}
    for row in read_metrics(run / "metrics.jsonl"):
        if key not in row:
            continue
        if not isinstance(row[key], (int, float)) or isinstance(row[key], bool):
            raise DataError(f"{row[key]!r} is not a number", file=str(run / "metrics.jsonl"),
                            item=f"iteration {row['iteration']}", field=key)
        by_iteration[row["iteration"]] = float(row[key])  # a rerun iteration: the later wins
    finite = sorted(i for i, v in by_iteration.items() if np.isfinite(v))
    if not finite:
        raise DataError(f"no evaluation logged for {key} (with a finite value)", file=str(run / "metrics.jsonl"),
                        field=key)
    return Curve(str(run), str(cfg.agent.name), bool(cfg.subinstr), str(cfg.features.kind), int(cfg.seed),
                 split, metric, np.array(finite, dtype=np.int64), np.array([by_iteration[i] for i in finite]),
                 tuple(sorted(i for i, v in by_iteration.items() if not np.isfinite(v))))


def learning_curves(runs: Sequence[str | Path], split: str = "val_unseen", metric: str = "sr") -> list[Curve]:
    """:func:`learning_curve` of each run, each run once (a run given twice, through a symlink or
    as a copy of its folder is refused: it would be drawn as two seeds)."""
    return [learning_curve(r, split, metric) for r in distinct_runs(runs)]


def curve_labels(curves: Sequence[Curve], short: bool = False) -> list[str]:
    """A name per curve: agent, module and seed, or each run folder's name where two curves
    would share one (two settings of one agent and seed)."""
    names = [f"{c.agent} {'+' if c.subinstr else '−'}module s{c.seed}" if short else c.label for c in curves]
    return names if len(set(names)) == len(names) else [Path(c.run).name for c in curves]


def curves_table(curves: Sequence[Curve], last: int = 1000) -> str:
    """Markdown: one row per evaluated iteration, one column per run (rates in %), and a last row
    with each run's gain over its last ``last`` iterations."""
    if not curves:
        raise ValueError("no runs")
    scale = 100.0 if curves[0].metric in PERCENT else 1.0
    its = sorted({int(i) for c in curves for i in (*c.iterations.tolist(), *c.not_finite)})
    head = ["iteration"] + curve_labels(curves, short=True)
    lines = [f"{curves[0].split} {curves[0].metric.upper()}" + (" (%)" if scale == 100 else ""), "",
             "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for it in its:
        cells = [str(it)]
        for c in curves:
            hit = np.flatnonzero(c.iterations == it)
            cells.append(f"{scale * c.values[hit[0]]:.1f}" if hit.size else "–" if it in c.not_finite else "")
        lines.append("| " + " | ".join(cells) + " |")
    gains = [c.gain_over_last(last) for c in curves]
    lines.append("| " + " | ".join([f"gain over the last {last}"] +
                                   [f"{scale * g:+.1f}" if g is not None else "–" for g in gains]) + " |")
    if any(c.not_finite for c in curves):
        lines += ["", "–: the run logged NaN or infinity there (left out of its curve and its gain)"]
    return "\n".join(lines)


def plot_curves(curves: Sequence[Curve], ax=None):
    """One line per run, a colour per (agent, module), a marker per seed -> the matplotlib Figure."""
    import matplotlib

    if ax is None:
        matplotlib.use("Agg", force=False)
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(7, 4.2))
    else:
        fig = ax.figure
    labels = curve_labels(curves)
    groups: dict[tuple, list[int]] = defaultdict(list)  # (agent, module) -> indices into curves
    for i, c in enumerate(curves):
        groups[(c.agent, c.subinstr)].append(i)
    colours = matplotlib.rcParams["axes.prop_cycle"].by_key()["color"]
    markers = "os^Dv<>"
    scale = 100.0 if curves and curves[0].metric in PERCENT else 1.0
    for g, ((agent, sub), members) in enumerate(sorted(groups.items())):
        for m, i in enumerate(sorted(members, key=lambda i: curves[i].seed)):
            ax.plot(curves[i].iterations, scale * curves[i].values, color=colours[g % len(colours)],
                    marker=markers[m % len(markers)], markersize=4, linewidth=1.2,
                    linestyle="-" if sub else "--", label=labels[i])
    if curves:
        ax.set_xlabel("iteration")
        ax.set_ylabel(f"{curves[0].split} {curves[0].metric.upper()}" + (" (%)" if scale == 100 else ""))
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    return fig
