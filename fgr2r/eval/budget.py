"""The module's effect against training budget: ΔSR, ΔnDTW, ΔSPL of each setting against its
backbone's baseline, at each budget, with the intervals of :mod:`fgr2r.eval.compare`.

A budget is a run's ``iterations`` (training updates): each run is one point of one curve, and a
run that has not reached its budget (its last evaluation before ``iterations``) is refused rather
than drawn where it stopped. At each budget the runs are grouped as the results table groups them
(agent, module, features, the setting that differs); a backbone's baseline there is its group
without the module and without a setting, and every other group of that backbone is compared with
it (A − B, paired by ``instr_id`` where both sides evaluated the same episodes). A run with the
module is read from its evaluation folder ``eval/*_<module_evaluation>`` when one is named (the
shift threshold chosen on val_seen: ``threshold-sr-val_seen``), the baseline from its training
evaluation within the budget.
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from fgr2r.errors import DataError
from fgr2r.eval.compare import DELTAS, WELCH_NOTE, Difference, difference, family_note
from fgr2r.eval.results import best_evaluation, distinct_runs, grouped_rows


@dataclass(frozen=True)
class BudgetPoint:
    """One setting of one backbone at one budget (training updates), against the baseline there."""

    agent: str
    features: str
    setting: str  # "paper's module" or the overrides that differ, e.g. "subinstr_module.span=adjacent"
    budget: int
    difference: Difference


def budget_runs(runs: Sequence[str | Path], split: str = "val_unseen",
                module_evaluation: str | None = None) -> dict[int, list[dict]]:
    """Each run's evaluation at its budget, by budget: a finished run (an evaluation logged at its
    ``iterations``), its checkpoint selected within the budget, or its ``module_evaluation`` folder
    when it has the module and one is named."""
    by_budget: dict[int, list[dict]] = defaultdict(list)
    for run in distinct_runs(runs):
        run = Path(run)
        first = best_evaluation(run)
        budget = first["config"].get("iterations")
        if not isinstance(budget, int) or isinstance(budget, bool) or budget < 1:
            raise DataError(f"{budget!r} is not a number of training updates", file=str(run / "config.yaml"),
                            field="iterations")
        if first["last_evaluated"] != budget:
            raise DataError(f"its last evaluation is at iteration {first['last_evaluated']}, not at its budget "
                            f"{budget}: a run still going, or one that stopped", file=str(run / "metrics.jsonl"))
        r = best_evaluation(run, budget, module_evaluation=module_evaluation)
        if split not in r["splits"]:
            raise DataError(f"no metrics_{split}.json in the evaluation {r['evaluation']}", file=str(run / "eval"))
        by_budget[budget].append({**r, "run": run})
    return dict(by_budget)


def budget_points(runs: Sequence[str | Path], split: str = "val_unseen", module_evaluation: str | None = None,
                  resamples: int = 10000, seed: int = 0, level: float = 0.95) -> tuple[list[BudgetPoint], list[str]]:
    """Every setting's difference from its backbone's baseline at every budget, ordered by agent,
    setting and budget; and a note for each budget and backbone without a baseline (its settings
    are left out there)."""
    points, notes = [], []
    for budget, evaluated in sorted(budget_runs(runs, split, module_evaluation).items()):
        groups, _ = grouped_rows(evaluated)
        by_backbone: dict[tuple, dict] = defaultdict(dict)
        for key, rs in groups.items():
            dataset, rule, agent, sub, features, setting = key[:6]
            if sub:
                name = "paper's module" if setting == "–" else setting
            else:
                name = "baseline" if setting == "–" else f"without the module, {setting}"
            by_backbone[(dataset, agent, features)][name] = rs
        for (dataset, agent, features), settings in sorted(by_backbone.items()):
            where = f"{dataset.upper()} {agent}" if dataset != "r2r" else agent
            baseline = settings.pop("baseline", None)
            if baseline is None:
                notes.append(f"budget {budget}: no {where} run without the module and without a setting; "
                             f"its {len(settings)} setting(s) are left out there")
                continue
            for name, rs in sorted(settings.items()):
                d = difference(rs, baseline, split, f"{where} {features} {name} at {budget}", resamples, seed, level)
                points.append(BudgetPoint(where, features, name, budget, d))
    points.sort(key=lambda p: (p.agent, p.features, p.setting, p.budget))
    return points, notes


def budget_table(points: Sequence[BudgetPoint], notes: Sequence[str] = (), split: str = "val_unseen",
                 level: float = 0.95, resamples: int = 10000, seed: int = 0) -> str:
    """Markdown: a row per setting and budget, its seeds and the baseline's, how it was compared,
    ΔSR, ΔnDTW, ΔSPL with their intervals and Welch's ΔSR interval; then how many comparisons."""
    head = ["agent", "features", "setting", "budget (updates)", "seeds", "baseline seeds", "compared",
            "ΔSR", "ΔnDTW", "ΔSPL", "ΔSR, Welch t on seeds"]
    lines = [f"{split}: each setting A − its backbone's baseline B at the same budget, points, "
             f"[{100 * level:g} % interval] of a hierarchical bootstrap, {resamples} resamples, numpy "
             f"default_rng([{seed}, crc32 of the compared runs' folder names])", "",
             "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for p in points:
        d = p.difference
        cells = [p.agent, p.features, p.setting if p.setting == "paper's module" else f"`{p.setting}`",
                 str(p.budget), ",".join(map(str, d.seeds_a)), ",".join(map(str, d.seeds_b)), d.compared, *d.cells()]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join([*lines, "", family_note(len(points), level), WELCH_NOTE, *notes])


def plot_budget(points: Sequence[BudgetPoint], metrics: Sequence[str] = ("sr", "ndtw")):
    """A figure: a row per backbone, a column per metric (ΔSR, ΔnDTW, points), each setting's
    estimate against budget (log scale) with its bootstrap interval as error bars, zero marked; a
    point compared on fewer seeds than the figure's others is labelled with its seed counts."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    backbones = sorted({(p.agent, p.features) for p in points})
    most = max((min(len(p.difference.seeds_a), len(p.difference.seeds_b)) for p in points), default=0)
    if not backbones:
        raise DataError("no setting has a baseline at its budget: nothing to draw")
    fig, axes = plt.subplots(len(backbones), len(metrics), figsize=(4.2 * len(metrics) + 2.2, 3.0 * len(backbones)),
                             squeeze=False)
    for row, (agent, features) in enumerate(backbones):
        mine = [p for p in points if (p.agent, p.features) == (agent, features)]
        settings = sorted({p.setting for p in mine})
        for col, metric in enumerate(metrics):
            k = DELTAS.index(metric)
            ax = axes[row][col]
            ax.axhline(0.0, color="0.6", lw=0.8)
            for i, setting in enumerate(settings):
                line = sorted((p for p in mine if p.setting == setting), key=lambda p: p.budget)
                # settings side by side at a budget: a small multiplicative offset on the log axis
                x = np.array([p.budget for p in line], dtype=float) * (1.0 + 0.04 * (i - (len(settings) - 1) / 2))
                est = np.array([p.difference.estimate[k] for p in line])
                low = np.array([p.difference.low[k] for p in line])
                high = np.array([p.difference.high[k] for p in line])
                drawn = ax.errorbar(x, est, yerr=[est - low, high - est], marker="o", ms=4, capsize=3, label=setting)
                for p, xi, hi in zip(line, x, high):  # a point of fewer seeds than the others says so
                    seeds = (len(p.difference.seeds_a), len(p.difference.seeds_b))
                    if min(seeds) < most:
                        ax.annotate(f"{seeds[0]} vs {seeds[1]} seeds", (xi, hi), textcoords="offset points",
                                    xytext=(0, 3), ha="center", fontsize=6, color=drawn[0].get_color())
            ax.set_xscale("log")
            budgets = sorted({p.budget for p in mine})
            ax.set_xticks(budgets, [str(b) for b in budgets])
            # room either side of the outer budgets, so that one budget is not drawn at the edges
            ax.set_xlim(budgets[0] / 1.5, budgets[-1] * 1.5)
            ax.minorticks_off()
            ax.set_title(f"{agent} ({features}): Δ{metric.upper() if metric == 'sr' else 'nDTW'}", fontsize=9)
            ax.set_xlabel("training updates")
            ax.set_ylabel("A − baseline (points)")
        # one legend a backbone, beside its last panel, where it hides no interval
        axes[row][-1].legend(*axes[row][0].get_legend_handles_labels(), fontsize=7, loc="upper left",
                             bbox_to_anchor=(1.02, 1.0), borderaxespad=0.0)
    fig.tight_layout()
    return fig
