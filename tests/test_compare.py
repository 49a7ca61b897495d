"""Paired comparisons (python -m fgr2r.results A --against B): differences with hierarchical
bootstrap intervals, checked against intervals worked out by hand, a normal-theory width, a
known null, and clear refusals."""

import json

import numpy as np
import pytest

from fgr2r.errors import DataError
from fgr2r.eval.compare import bootstrap_differences, comparison_table
from fgr2r.eval.records import format_episodes


def _run(root, name, seed, outcomes=None, means=None, subinstr=True, ids=None):
    """A run evaluated at iteration 1000: ``outcomes`` {metric: per-episode values} written as
    episodes_val_unseen.csv, its means as metrics_val_unseen.json (or ``means`` alone: a record
    from before per-episode files)."""
    run = root / name
    (run / "eval" / "iter001000").mkdir(parents=True)
    (run / "config.yaml").write_text(
        f"agent: {{name: selfmonitor}}\nsubinstr: {str(subinstr).lower()}\nseed: {seed}\n"
        f"features: {{kind: objects}}\nselect: {{split: val_unseen, metric: sr}}\nrun_dir: /runs/{name}\n")
    if outcomes is not None:
        n = len(outcomes["sr"])
        ids = ids or [f"{k}_0" for k in range(n)]
        full = {m: np.asarray(outcomes.get(m, np.zeros(n)), dtype=float) for m in ("sr", "ndtw", "spl", "ne", "pl")}
        per = {iid: {m: full[m][k] for m in full} for k, iid in enumerate(ids)}
        (run / "eval" / "iter001000" / "episodes_val_unseen.csv").write_text(format_episodes(per))
        means = {m: float(v.mean()) for m, v in full.items()}
    metrics = {"pl": 10.0, "ne": 5.0, "osr": 0.5, **means}
    (run / "eval" / "iter001000" / "metrics_val_unseen.json").write_text(json.dumps(metrics))
    (run / "metrics.jsonl").write_text(json.dumps({"iteration": 1000, "val_unseen/sr": metrics["sr"]}) + "\n")
    return run


def _cells(table):
    """The first data row's ΔSR, ΔnDTW, ΔSPL cells and its 'compared' cell."""
    row = [line for line in table.splitlines() if line.startswith("| ")][1]
    cells = [c.strip() for c in row.strip("|").split("|")]
    return cells[-4:-1], cells[-5]


def _welch(table):
    row = [line for line in table.splitlines() if line.startswith("| ")][1]
    return row.strip("|").split("|")[-1].strip()


def _interval(cell):
    estimate, rest = cell.split(" [")
    low, high = rest.rstrip("]*").split(", ")
    return float(estimate), float(low), float(high)


def test_two_episodes_one_seed_a_side_give_the_interval_worked_out_by_hand(tmp_path):
    # differences (0, 1) by episode: a resample's mean is 0, 1/2 or 1 with probabilities 1/4, 1/2, 1/4,
    # so the 2.5 % and 97.5 % points are 0 and 100 points, around 50
    a = _run(tmp_path, "a", 1, {"sr": [1, 1], "ndtw": [0.5, 0.5]})
    b = _run(tmp_path, "b", 1, {"sr": [1, 0], "ndtw": [0.5, 0.5]}, subinstr=False)
    (sr, ndtw, _), compared = _cells(comparison_table([a], [b], resamples=2000))
    assert compared == "2 episodes, paired"
    assert _interval(sr) == (50.0, 0.0, 100.0)
    assert _interval(ndtw) == (0.0, 0.0, 0.0)  # the same on every episode: every resample gives zero


def test_a_difference_the_same_on_every_episode_and_seed_is_an_interval_of_one_point(tmp_path):
    a = [_run(tmp_path, f"a{s}", s, {"sr": [1, 1, 1], "ndtw": [0.7, 0.3, 0.5]}) for s in (1, 2)]
    b = [_run(tmp_path, f"b{s}", s, {"sr": [0, 0, 0], "ndtw": [0.6, 0.2, 0.4]}, subinstr=False) for s in (1, 2)]
    (sr, ndtw, _), _ = _cells(comparison_table(a, b, resamples=500))
    assert _interval(sr) == (100.0, 100.0, 100.0) and sr.endswith("*")
    assert _interval(ndtw) == (10.0, 10.0, 10.0)


def test_the_interval_of_one_seed_a_side_has_the_normal_theory_width(tmp_path):
    # one seed a side, paired: the bootstrap's spread is that of a mean of E differences, sd(d)/sqrt(E)
    rng = np.random.default_rng(3)
    a_sr, b_sr = rng.integers(0, 2, 400), rng.integers(0, 2, 400)
    a = _run(tmp_path, "a", 1, {"sr": a_sr})
    b = _run(tmp_path, "b", 1, {"sr": b_sr}, subinstr=False)
    (sr, _, _), _ = _cells(comparison_table([a], [b], resamples=20000))
    estimate, low, high = _interval(sr)
    d = 100.0 * (a_sr - b_sr)
    assert estimate == pytest.approx(d.mean(), abs=0.05)
    assert (high - low) / 2 == pytest.approx(1.96 * d.std() / np.sqrt(d.size), rel=0.05)


def test_seed_level_records_are_bootstrapped_over_seeds_and_named_in_one_line_each(tmp_path):
    # two seeds at SR 0.3 and 0.4 against one at 0.2: a resample's difference is 10, 15 or 20 points
    a = [_run(tmp_path, f"old{s}", s, means={"sr": sr, "ndtw": 0.5, "spl": 0.2}) for s, sr in ((1, 0.3), (2, 0.4))]
    b = _run(tmp_path, "base", 1, means={"sr": 0.2, "ndtw": 0.5, "spl": 0.2}, subinstr=False)
    table = comparison_table(a, [b], resamples=2000)
    (sr, _, _), compared = _cells(table)
    assert compared == "seed-level" and _interval(sr) == (15.0, 10.0, 20.0)
    assert _welch(table) == "–"  # one seed on B: no variance to estimate
    named = [line for line in table.splitlines() if "no per-episode records" in line]
    assert [line.split(":")[0] for line in named] == [str(r) for r in (*a, b)]


def test_one_seed_a_side_without_per_episode_records_has_no_interval(tmp_path):
    a = _run(tmp_path, "a", 1, means={"sr": 0.3, "ndtw": 0.5, "spl": 0.2})
    b = _run(tmp_path, "b", 1, means={"sr": 0.2, "ndtw": 0.5, "spl": 0.2}, subinstr=False)
    (sr, _, _), _ = _cells(comparison_table([a], [b], resamples=200))
    assert sr == "+10.0 (no interval)"


def _seeds(root, prefix, seeds, p, subinstr=True):
    """Runs of one setting: each seed succeeds on episode e with probability p[e] (the episodes'
    difficulty, shared by every run), nDTW and SPL following success."""
    runs = []
    for s in seeds:
        rng = np.random.default_rng(100 + s)
        sr = (rng.random(p.size) < p).astype(float)
        runs.append(_run(root, f"{prefix}{s}", s, {"sr": sr, "ndtw": np.round(0.3 + 0.5 * sr, 4),
                                                   "spl": np.round(0.8 * sr, 4)}, subinstr=subinstr))
    return runs


def test_two_groups_of_seeds_of_one_setting_differ_by_an_interval_that_includes_zero(tmp_path):
    p = np.random.default_rng(0).beta(1, 2, 600)  # 600 episodes, SR about a third
    runs = _seeds(tmp_path, "s", (1, 2, 3, 4), p)
    cells, compared = _cells(comparison_table(runs[:2], runs[2:], resamples=4000))
    assert compared == "600 episodes, paired"
    for cell in cells:
        estimate, low, high = _interval(cell)
        assert low < 0 < high and estimate != 0
    # the same interval is not wide enough to hide a real effect: 15 points more success is found
    better = _seeds(tmp_path, "t", (1, 2), np.minimum(p + 0.15, 1))
    (sr, _, _), _ = _cells(comparison_table(better, runs[2:], resamples=4000))
    assert _interval(sr)[1] > 0


def test_pairing_by_episode_narrows_the_interval_where_episodes_differ_in_difficulty(tmp_path):
    p = np.random.default_rng(1).beta(0.5, 0.5, 400)  # easy and hard episodes
    a = _seeds(tmp_path / "p", "a", (1,), p)
    b = _seeds(tmp_path / "p", "b", (2,), p, subinstr=False)
    (paired, _, _), how = _cells(comparison_table(a, b, resamples=4000))
    assert how == "400 episodes, paired"
    # the same outcomes under other instr_ids: nothing to pair, each side's episodes drawn apart
    shifted = _run(tmp_path / "u", "b2", 2, {"sr": np.loadtxt(b[0] / "eval" / "iter001000" / "episodes_val_unseen.csv",
                                                               delimiter=",", skiprows=1, usecols=1)},
                   subinstr=False, ids=[f"x{k}_0" for k in range(400)])
    (unpaired, _, _), how = _cells(comparison_table(a, [shifted], resamples=4000))
    assert how == "episodes, unpaired"
    width = {k: _interval(c)[2] - _interval(c)[1] for k, c in (("paired", paired), ("unpaired", unpaired))}
    assert width["paired"] < 0.8 * width["unpaired"]
    # unpaired, one seed a side: the spread of a difference of two independent means
    sr_a = np.loadtxt(a[0] / "eval" / "iter001000" / "episodes_val_unseen.csv", delimiter=",", skiprows=1, usecols=1)
    sr_b = np.loadtxt(shifted / "eval" / "iter001000" / "episodes_val_unseen.csv", delimiter=",", skiprows=1, usecols=1)
    sd = 100 * np.sqrt(sr_a.var() / sr_a.size + sr_b.var() / sr_b.size)
    assert width["unpaired"] / 2 == pytest.approx(1.96 * sd, rel=0.07)


def test_the_bootstrap_draws_seeds_then_episodes_as_a_loop_would():
    # the vectorised draw against a plain loop over resamples with the same distribution: the
    # means and spreads of the two agree (paired: one episode draw for both sides)
    rng = np.random.default_rng(5)
    a = [rng.random((1, 50)) for _ in range(3)]
    b = [rng.random((1, 50)) * 0.8 for _ in range(2)]
    fast = bootstrap_differences(a, b, True, 20000, np.random.default_rng(0))[:, 0]
    loop, g = [], np.random.default_rng(1)
    for _ in range(20000):
        e = g.integers(0, 50, 50)
        loop.append(np.mean([a[i][0, e].mean() for i in g.integers(0, 3, 3)])
                    - np.mean([b[j][0, e].mean() for j in g.integers(0, 2, 2)]))
    assert fast.mean() == pytest.approx(np.mean(loop), abs=0.003)
    assert fast.std() == pytest.approx(np.std(loop), rel=0.03)


def test_the_same_command_gives_the_same_intervals_and_says_how_many_comparisons(tmp_path, capsys):
    from fgr2r.results import main

    p = np.random.default_rng(2).beta(1, 2, 200)
    a, b = _seeds(tmp_path, "a", (1, 2), p), _seeds(tmp_path, "b", (3, 4), p, subinstr=False)
    argv = [*map(str, a), "--against", *map(str, b), "--resamples", "1000"]
    assert main(argv) == 0
    first = capsys.readouterr().out
    assert main(argv) == 0
    assert capsys.readouterr().out == first
    assert "3 comparisons (1 row × 3 metrics)" in first and "1000 resamples" in first


def test_a_run_on_both_sides_or_a_baseline_of_two_settings_is_refused(tmp_path, capsys):
    from fgr2r.results import main

    a = _run(tmp_path, "a", 1, {"sr": [1, 0]})
    b = _run(tmp_path, "b", 1, {"sr": [0, 0]}, subinstr=False)
    with pytest.raises(DataError, match="the same run as"):
        comparison_table([a], [b, a])
    with pytest.raises(DataError, match="of 2 settings"):
        comparison_table([a], [b, _run(tmp_path, "c", 2, {"sr": [0, 1]})])
    assert main([str(a), "--against", str(b), str(a)]) == 2
    assert capsys.readouterr().err.count("\n") == 1


def test_runs_of_two_budgets_are_not_one_side_unless_cut_at_a_common_iteration(tmp_path):
    a = _run(tmp_path, "a", 1, {"sr": [1, 0]})
    b1 = _run(tmp_path, "b1", 1, {"sr": [0, 0]}, subinstr=False)
    b2 = _run(tmp_path, "b2", 2, {"sr": [0, 1]}, subinstr=False)
    for run, budget in ((a, 1000), (b1, 1000), (b2, 3000)):
        with open(run / "config.yaml", "a") as f:
            f.write(f"iterations: {budget}\n")
    with pytest.raises(DataError, match="of 2 settings"):  # a baseline at 1,000 and one at 3,000
        comparison_table([a], [b1, b2], resamples=50)
    assert "| 1,2 |" in comparison_table([a], [b1, b2], max_iteration=1000, resamples=50)


def test_per_episode_records_that_are_not_of_the_evaluation_are_refused(tmp_path):
    a = _run(tmp_path, "a", 1, {"sr": [1, 0]})
    b = _run(tmp_path, "b", 1, {"sr": [0, 0]}, subinstr=False)
    metrics = b / "eval" / "iter001000" / "metrics_val_unseen.json"
    metrics.write_text(json.dumps({**json.loads(metrics.read_text()), "sr": 0.25}))
    with pytest.raises(DataError, match="field 'sr'") as err:
        comparison_table([a], [b])
    assert "episodes_val_unseen.csv" in str(err.value)


def test_unpaired_each_drawn_seed_draws_its_own_episodes(tmp_path):
    # two seeds with the same outcomes against a constant side: where each drawn seed draws its
    # own episodes the side's mean has the variance of 2E draws, var/(2E) (a draw shared by the
    # seeds would give var/E)
    sr = (np.random.default_rng(4).random(300) < 0.4).astype(float)
    a = [_run(tmp_path, f"a{s}", s, {"sr": sr}) for s in (1, 2)]
    b = _run(tmp_path, "b", 1, {"sr": np.zeros(300)}, subinstr=False, ids=[f"x{k}_0" for k in range(300)])
    (cell, _, _), how = _cells(comparison_table(a, [b], resamples=20000))
    assert how == "episodes, unpaired"
    estimate, low, high = _interval(cell)
    assert estimate == pytest.approx(100 * sr.mean(), abs=0.05)
    assert (high - low) / 2 == pytest.approx(1.96 * 100 * np.sqrt(sr.var() / (2 * sr.size)), rel=0.05)


def test_the_welch_column_is_the_t_interval_worked_out_by_hand(tmp_path):
    # SR 0.3, 0.4 against 0.1, 0.2: difference 20 points, each side's variance of its mean 0.0025,
    # standard error sqrt(0.005), Welch-Satterthwaite degrees of freedom 2, t(0.975, 2) = 4.3027
    a = [_run(tmp_path, f"a{s}", s, means={"sr": sr, "ndtw": 0.5, "spl": 0.2}) for s, sr in ((1, 0.3), (2, 0.4))]
    b = [_run(tmp_path, f"b{s}", s, means={"sr": sr, "ndtw": 0.5, "spl": 0.2}, subinstr=False)
         for s, sr in ((1, 0.1), (2, 0.2))]
    half = 100 * 4.302653 * np.sqrt(0.005)
    assert _welch(comparison_table(a, b, resamples=200)) == f"[{20 - half:+.1f}, {20 + half:+.1f}]"


def test_episodes_are_paired_by_instr_id_not_by_line(tmp_path):
    # the same outcomes, B's file in the other order: paired by instr_id, every difference is zero
    a = _run(tmp_path, "a", 1, {"sr": [1, 0]}, ids=["0_0", "1_0"])
    b = _run(tmp_path, "b", 1, {"sr": [0, 1]}, subinstr=False, ids=["1_0", "0_0"])
    (sr, _, _), compared = _cells(comparison_table([a], [b], resamples=500))
    assert compared == "2 episodes, paired" and _interval(sr) == (0.0, 0.0, 0.0)
