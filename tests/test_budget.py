"""The module's effect against budget (python -m fgr2r.curves --budget): each setting against its
backbone's baseline at the same budget, with the intervals of the paired comparison, a picture,
and refusals of runs that cannot be a point."""

import json

import numpy as np
import pytest

from fgr2r.curves import main
from fgr2r.errors import DataError
from fgr2r.eval.budget import budget_points, budget_table, plot_budget
from fgr2r.eval.compare import comparison_table
from fgr2r.eval.records import format_episodes


def _run(root, name, agent, budget, seed, sr, subinstr, overrides=(), last=None, threshold_sr=None):
    """A run of ``budget`` updates evaluated at its end (or at ``last``) with per-episode SR ``sr``
    (nDTW and SPL following it); ``threshold_sr`` adds an evaluation folder
    ``last_threshold-sr-val_seen`` of the same episodes with these outcomes."""
    run = root / name
    last = budget if last is None else last
    run.mkdir(parents=True)
    (run / "config.yaml").write_text(
        f"agent: {{name: {agent}}}\nsubinstr: {str(subinstr).lower()}\nseed: {seed}\niterations: {budget}\n"
        f"features: {{kind: objects}}\nselect: {{split: val_unseen, metric: sr}}\nrun_dir: /runs/{name}\n"
        + "".join(f"{o.split('=')[0].split('.')[0]}: {{{o.split('=')[0].split('.')[1]}: {o.split('=')[1]}}}\n"
                  for o in overrides))
    (run / "run.json").write_text(json.dumps({"overrides": [f"agent={agent}", f"iterations={budget}", *overrides,
                                                            f"seed={seed}", f"run_dir=/runs/{name}"]}))
    folders = {f"iter{last:06d}": sr} | ({"last_threshold-sr-val_seen": threshold_sr} if threshold_sr is not None else {})
    for folder, outcomes in folders.items():
        out = np.asarray(outcomes, dtype=float)
        per = {f"{k}_0": {"sr": out[k], "ndtw": round(0.3 + 0.5 * out[k], 4), "spl": round(0.8 * out[k], 4),
                          "ne": 5.0, "pl": 10.0} for k in range(out.size)}
        (run / "eval" / folder).mkdir(parents=True)
        (run / "eval" / folder / "episodes_val_unseen.csv").write_text(format_episodes(per))
        means = {"sr": out.mean(), "ndtw": round(0.3 + 0.5 * out.mean(), 6), "spl": 0.8 * out.mean(),
                 "pl": 10.0, "ne": 5.0, "osr": 0.5}
        (run / "eval" / folder / "metrics_val_unseen.json").write_text(json.dumps(means))
        if folder.startswith("last_"):
            (run / "eval" / folder / "checkpoint.json").write_text(json.dumps({"iteration": budget}))
    (run / "metrics.jsonl").write_text(json.dumps({"iteration": last, "val_unseen/sr": float(np.mean(sr))}) + "\n")
    return run


def _outcomes(p, seed):
    return (np.random.default_rng(seed).random(p.size) < p).astype(float)


@pytest.fixture
def budget_world(tmp_path):
    """EnvDrop at 300 and 1000 updates, two seeds: a baseline, the paper's module (5 points better
    at 1000, as good at 300) and a span variant."""
    p = np.random.default_rng(0).beta(1, 2, 300)
    runs = []
    for budget, gain in ((300, 0.0), (1000, 0.05)):
        for seed in (1, 2):
            base = _outcomes(p, 10 * budget + seed)
            runs.append(_run(tmp_path, f"b-{budget}-{seed}", "envdrop", budget, seed, base, False))
            runs.append(_run(tmp_path, f"p-{budget}-{seed}", "envdrop", budget, seed,
                             _outcomes(np.minimum(p + gain, 1), 20 * budget + seed), True))
            runs.append(_run(tmp_path, f"s-{budget}-{seed}", "envdrop", budget, seed, _outcomes(p, 30 * budget + seed),
                             True, overrides=("subinstr_module.span=adjacent",)))
    return runs


def test_each_setting_is_compared_with_its_baseline_at_the_same_budget(budget_world):
    points, notes = budget_points(budget_world, resamples=500)
    assert notes == []
    assert [(p.setting, p.budget) for p in points] == [
        ("paper's module", 300), ("paper's module", 1000),
        ("subinstr_module.span=adjacent", 300), ("subinstr_module.span=adjacent", 1000)]
    # the same point as the paired comparison of those runs alone
    paper_1000 = [r for r in budget_world if r.name.startswith("p-1000")]
    base_1000 = [r for r in budget_world if r.name.startswith("b-1000")]
    row = [line for line in comparison_table(paper_1000, base_1000, resamples=500).splitlines()
           if line.startswith("| envdrop")][0]
    # and the same interval: the bootstrap is seeded by the compared runs, not by the row's label
    assert row.split("|")[-5].strip() == points[1].difference.cells()[0]


def test_the_bootstrap_seed_follows_the_compared_runs_and_not_their_order(budget_world):
    paper = [r for r in budget_world if r.name.startswith("p-1000")]
    base = [r for r in budget_world if r.name.startswith("b-1000")]
    forward = comparison_table(paper, base, resamples=300)
    assert comparison_table(paper[::-1], base[::-1], resamples=300) == forward


def test_a_real_gain_at_one_budget_shows_there_and_not_at_the_other(budget_world):
    points, _ = budget_points(budget_world, resamples=2000)
    paper = {p.budget: p.difference for p in points if p.setting == "paper's module"}
    assert paper[1000].estimate[0] > 0
    assert paper[300].low[0] < 0 < paper[300].high[0]


def test_the_table_has_a_row_per_setting_and_budget_and_counts_its_comparisons(budget_world):
    points, notes = budget_points(budget_world, resamples=300)
    table = budget_table(points, notes, resamples=300)
    rows = [line for line in table.splitlines() if line.startswith("| envdrop")]
    assert len(rows) == 4 and "| 1000 | 1,2 | 1,2 | 300 episodes, paired |" in rows[1]
    assert "12 comparisons (4 rows × 3 metrics)" in table


def test_runs_with_the_module_are_read_from_the_named_evaluation(tmp_path):
    p = np.full(200, 0.3)
    base = _run(tmp_path, "b", "selfmonitor", 500, 1, _outcomes(p, 1), False)
    mod = _run(tmp_path, "m", "selfmonitor", 500, 1, np.zeros(200), True, threshold_sr=np.ones(200))
    trained, _ = budget_points([base, mod], resamples=100)
    chosen, _ = budget_points([base, mod], module_evaluation="threshold-sr-val_seen", resamples=100)
    assert trained[0].difference.estimate[0] == pytest.approx(-100 * _outcomes(p, 1).mean())
    assert chosen[0].difference.estimate[0] == pytest.approx(100 * (1 - _outcomes(p, 1).mean()))


def test_a_run_short_of_its_budget_is_refused_naming_its_metrics(tmp_path):
    run = _run(tmp_path, "b", "envdrop", 1000, 1, [1.0, 0.0], False, last=500)
    with pytest.raises(DataError, match="not at its budget 1000") as err:
        budget_points([run])
    assert "metrics.jsonl" in str(err.value)


def test_a_budget_without_a_baseline_leaves_its_settings_out_and_says_so(tmp_path):
    mod = _run(tmp_path, "m", "envdrop", 300, 1, [1.0, 0.0], True)
    points, notes = budget_points([mod], resamples=50)
    assert points == [] and len(notes) == 1 and "budget 300: no envdrop run without the module" in notes[0]


def test_the_picture_has_a_panel_per_backbone_and_metric_with_a_line_per_setting(budget_world):
    points, _ = budget_points(budget_world, resamples=200)
    fig = plot_budget(points)
    axes = fig.axes
    assert len(axes) == 2  # one backbone, ΔSR and ΔnDTW
    legend = axes[1].get_legend()  # beside the row's last panel, over no interval
    assert sorted(t.get_text() for t in legend.get_texts()) == ["paper's module", "subinstr_module.span=adjacent"]
    assert not any(t.get_text().endswith("seeds") for t in axes[0].texts)  # every point of two seeds a side
    assert axes[0].get_xscale() == "log"
    low, high = axes[0].get_xlim()  # the outer budgets inside the panel, not on its edges
    assert low < 300 / 1.2 and high > 1000 * 1.2


def test_a_point_of_fewer_seeds_than_the_others_is_labelled_with_its_seed_counts(budget_world):
    fewer = [r for r in budget_world if r.name != "p-1000-2"]  # the paper's module at 1000: seed 1 only
    points, _ = budget_points(fewer, resamples=100)
    labels = [t.get_text() for t in plot_budget(points).axes[0].texts]
    assert labels == ["1 vs 2 seeds"]


def test_a_single_budget_is_drawn_inside_its_panel(budget_world):
    points, _ = budget_points([r for r in budget_world if "-300-" in r.name], resamples=100)
    low, high = plot_budget(points).axes[0].get_xlim()
    assert low < 300 / 1.2 and high > 300 * 1.2


def test_the_command_prints_the_table_and_draws_the_picture(budget_world, tmp_path, capsys):
    out = tmp_path / "budget.png"
    assert main(["--budget", *map(str, budget_world), "--resamples", "200", "-o", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "| envdrop | objects | paper's module | 1000 |" in printed
    assert out.stat().st_size > 0
