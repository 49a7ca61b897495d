"""README "Results": the rows of its two tables, computed from the committed records of
results/r2r-budget by the commands the README names, and the rows the README shows (after its
``<!-- budget table`` and ``<!-- metrics table`` comments). tests/test_results.py checks that they
are the same."""

from __future__ import annotations

import contextlib
import io
import re
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
RECORDS = REPO / "results" / "r2r-budget"
AGENTS = ("envdrop", "selfmonitor")
MODULE_EVALUATION = ["--module-evaluation", "threshold-sr-val_seen"]
BUDGET_HEAD = ["agent", "setting", "budget", "seeds", "baseline seeds", "ΔSR", "ΔnDTW", "ΔSPL",
               "ΔSR, Welch t on seeds"]
METRIC_HEAD = ["agent", "module", "budget", "settings", "seeds", "PL", "NE", "OSR", "SR", "SPL", "NDTW", "paper SR"]
METRICS = ["PL", "NE", "OSR", "SR", "SPL", "NDTW"]


def cells_of(line: str) -> list[str]:
    return [c.strip() for c in line.strip().strip("|").split("|")] if line.startswith("|") else []


def printed(main, argv: list[str]) -> str:
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        code = main(argv)
    assert code == 0, f"{argv}: exit {code}"
    return out.getvalue()


def short(setting: str) -> str:
    """A setting as the README writes it: without the ``subinstr_module.`` prefix and the budget."""
    words = [w.removeprefix("subinstr_module.") for w in setting.strip("`").split() if not w.startswith("iterations=")]
    return f"`{' '.join(words)}`" if words and words != ["–"] else "–"


def budget_rows() -> tuple[list[str], list[list[str]]]:
    """``python -m fgr2r.curves results/r2r-budget/* --budget --module-evaluation
    threshold-sr-val_seen``, less its features and compared columns (all object features, all
    paired over the same episodes)."""
    from fgr2r.curves import main

    runs = sorted(str(p) for p in RECORDS.iterdir() if p.is_dir())
    rows = []
    for line in printed(main, [*runs, "--budget", *MODULE_EVALUATION]).splitlines():
        cells = cells_of(line)
        if len(cells) == 11 and cells[0] in AGENTS:
            agent, _features, setting, budget, seeds, baseline_seeds, _compared, *deltas = cells
            rows.append([agent, short(setting) if setting != "paper's module" else setting, budget, seeds,
                         baseline_seeds, *deltas])
    return BUDGET_HEAD, rows


def metric_rows() -> tuple[list[str], list[list[str]]]:
    """``python -m fgr2r.results results/r2r-budget/ed-* --module-evaluation threshold-sr-val_seen``
    (and ``sm-*``): each row's mean ± std over seeds, rows by agent and budget, the budget read
    from the run's iterations (the "(of)" of the best iteration)."""
    from fgr2r.results import main

    rows = []
    for prefix in ("ed", "sm"):
        runs = sorted(str(p) for p in RECORDS.glob(f"{prefix}-*") if p.is_dir())
        head = None
        for line in printed(main, [*runs, *MODULE_EVALUATION]).splitlines():
            cells = cells_of(line)
            if cells and cells[0] == "agent":
                head = cells
            elif head and len(cells) == len(head) and cells[0] in AGENTS:
                row = dict(zip(head, cells))
                budgets = set(re.findall(r"\((\d+)\)", row["best iter (of)"]))
                assert len(budgets) == 1, f"a row of several budgets: {line}"
                rows.append([row["agent"], row["module"], budgets.pop(), short(row.get("settings", "–")),
                             row["seeds"], *(row[m] for m in METRICS), row["paper SR (val unseen)"]])
    rows.sort(key=lambda r: (r[0], int(r[2])))  # stable: the results command's order within a budget
    return METRIC_HEAD, rows


def readme_rows(marker: str) -> tuple[list[str], list[list[str]]]:
    """The table after README's ``<!-- <marker>`` comment: its head and rows."""
    lines = (REPO / "README.md").read_text().splitlines()
    start = next(i for i, line in enumerate(lines) if line.startswith(f"<!-- {marker}"))
    table = []
    for line in lines[start + 1:]:
        if not line.startswith("|"):
            break
        table.append(cells_of(line))
    return table[0], [r for r in table[2:]]
