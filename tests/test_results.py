"""The results table: best evaluation per run by its selection metric, mean ± std over seeds."""

import json
from pathlib import Path

import numpy as np
import pytest
import readme_tables

from fgr2r.errors import DataError
from fgr2r.eval.results import results_table


def _run(root, seed, subinstr, evals, dataset=None):
    run = root / f"run{seed}{subinstr}{dataset['rule'] if dataset else ''}"
    run.mkdir(parents=True)
    (run / "config.yaml").write_text(
        f"agent: {{name: selfmonitor}}\nsubinstr: {str(subinstr).lower()}\nseed: {seed}\n"
        "features: {kind: objects}\nselect: {split: val_unseen, metric: sr}\n"
        + (f"dataset: {{name: {dataset['name']}, rule: {dataset['rule']}}}\n" if dataset else ""))
    with open(run / "metrics.jsonl", "w") as f:
        for it, m in evals.items():
            f.write(json.dumps({"iteration": it, "val_unseen/sr": m["sr"]}) + "\n")
            folder = run / "eval" / f"iter{it:06d}"
            folder.mkdir(parents=True)
            (folder / "metrics_val_unseen.json").write_text(json.dumps(m))
    return run


def _m(sr, ndtw):
    return {"pl": 10.0, "ne": 5.0, "osr": 0.5, "sr": sr, "spl": sr / 2, "ndtw": ndtw}


def test_table_takes_each_runs_best_iteration_and_averages_seeds(tmp_path):
    a = _run(tmp_path, 1, True, {500: _m(0.30, 0.40), 1000: _m(0.42, 0.50), 1500: _m(0.40, 0.55)})
    b = _run(tmp_path, 2, True, {500: _m(0.38, 0.45), 1000: _m(0.36, 0.44)})
    c = _run(tmp_path, 1, False, {500: _m(0.25, 0.30)})
    table = results_table([a, b, c])
    row_with = next(line for line in table.splitlines() if "| yes |" in line)
    sr = np.array([42.0, 38.0])
    assert f"{sr.mean():.1f} ± {sr.std():.1f}" in row_with  # 1000 for seed 1, 500 for seed 2
    assert "1000 (1500), 500 (1000)" in row_with and row_with.endswith("| 42.4 |")
    row_without = next(line for line in table.splitlines() if "| no |" in line)
    assert "| 25.0 |" in row_without and row_without.endswith("| 40.7 |")


def test_runs_of_two_budgets_are_two_rows_unless_cut_at_a_common_iteration(tmp_path):
    short = _run(tmp_path / "short", 1, True, {300: _m(0.20, 0.30)})
    long = _run(tmp_path / "long", 2, True, {300: _m(0.30, 0.40), 1000: _m(0.50, 0.60)})
    for run, budget in ((short, 300), (long, 1000)):
        with open(run / "config.yaml", "a") as f:
            f.write(f"iterations: {budget}\n")
    rows = [line for line in results_table([short, long]).splitlines() if "| yes |" in line]
    assert len(rows) == 2 and "`iterations=300` | 1 |" in rows[0] and "`iterations=1000` | 2 |" in rows[1]
    assert "| 20.0 |" in rows[0] and "| 50.0 |" in rows[1]
    # cut at 300, both runs are one setting at one budget: one row, the mean of 20 and 30
    (cut,) = [line for line in results_table([short, long], max_iteration=300).splitlines() if "| yes |" in line]
    assert "| 25.0 ± 5.0 |" in cut


def test_r4r_runs_of_two_rules_are_two_rows_beside_the_appendix_values(tmp_path):
    def m(sr):
        return {**_m(sr, 0.4), "sdtw": sr / 4, "cls": 0.35}

    paper = _run(tmp_path, 1, True, {500: m(0.20)}, {"name": "r4r", "rule": "paper"})
    proposed = _run(tmp_path, 1, True, {500: m(0.10)}, {"name": "r4r", "rule": "proposed"})
    baseline = _run(tmp_path, 1, False, {500: m(0.30)}, {"name": "r4r", "rule": "paper"})
    lines = results_table([paper, proposed, baseline]).splitlines()
    assert lines[0].startswith("| dataset | rule |") and "| SDTW | CLS |" in lines[0]
    rows = {tuple(c.strip() for c in line.split("|")[2:5]): line for line in lines[2:]}
    # not averaged as two seeds: each rule its own row, SR 20.0 and 10.0 (SDTW a quarter, CLS 35)
    assert "| 20.0 | 10.0 | 40.0 | 5.0 | 35.0 |" in rows[("paper", "selfmonitor", "yes")]
    assert "| 10.0 | 5.0 | 40.0 | 2.5 | 35.0 |" in rows[("proposed", "selfmonitor", "yes")]
    # the rule does not apply without the module; the paper's R4R SR and nDTW, not Table 1's R2R SR
    assert rows[("–", "selfmonitor", "no")].endswith("| 25.8 | 41 |")
    assert rows[("paper", "selfmonitor", "yes")].endswith("| 27.4 | 42 |")


def test_an_r2r_table_keeps_its_columns(tmp_path):
    a = _run(tmp_path, 1, True, {500: _m(0.30, 0.40)})
    head = results_table([a]).splitlines()[0]
    assert head.startswith("| agent |") and "SDTW" not in head and head.endswith("| paper SR (val unseen) |")


def test_max_iteration_compares_runs_at_one_budget(tmp_path):
    a = _run(tmp_path, 1, True, {500: _m(0.30, 0.40), 1000: _m(0.42, 0.50), 1500: _m(0.40, 0.55)})
    b = _run(tmp_path, 2, True, {500: _m(0.38, 0.45), 1000: _m(0.36, 0.44)})
    row = next(line for line in results_table([a, b], max_iteration=500).splitlines() if "| yes |" in line)
    sr = np.array([30.0, 38.0])  # both at iteration 500: seed 1's better 1000 is past the budget
    assert f"{sr.mean():.1f} ± {sr.std():.1f}" in row and "500 (500), 500 (500)" in row


def test_a_budget_before_any_evaluation_is_a_clear_error(tmp_path):
    a = _run(tmp_path, 1, True, {500: _m(0.30, 0.40)})
    with pytest.raises(DataError, match="before iteration 100") as err:
        results_table([a], max_iteration=100)
    assert "metrics.jsonl" in str(err.value)


def test_a_folder_that_is_not_a_run_names_the_missing_file(tmp_path):
    with pytest.raises(DataError, match="config.yaml"):
        results_table([tmp_path])


def test_kept_records_regenerate_the_same_table_without_the_heavy_files(tmp_path):
    from fgr2r.eval.results import keep_run_records

    runs = tmp_path / "runs"
    runs.mkdir()
    a = _run(runs, 1, True, {500: _m(0.30, 0.40), 1000: _m(0.42, 0.50)})
    b = _run(runs, 1, False, {500: _m(0.25, 0.30)})
    for run in (a, b):  # what a run also holds, and the records must not carry
        (run / "checkpoints").mkdir()
        (run / "checkpoints" / "last.pt").write_bytes(b"weights")
        (run / "eval" / "iter000500" / "trajectories_val_unseen.json").write_text("[]")
        (run / "eval" / "iter000500" / "steps_val_unseen.json").write_text("{}")
    # and what they must carry: the run's metadata, which checkpoint an evaluation is of, its episodes
    (a / "run.json").write_text(json.dumps({"overrides": ["seed=1"]}))
    (a / "eval" / "iter001000" / "checkpoint.json").write_text(json.dumps({"iteration": 1000}))
    for it in (500, 1000):  # the per-episode outcomes of the reported (best) evaluation only
        (a / "eval" / f"iter{it:06d}" / "episodes_val_unseen.csv").write_text("instr_id,sr,ndtw,spl,ne,pl\n1_0,1,1,1,0,5\n")
    kept = tmp_path / "results" / "r2r"
    written = keep_run_records(a, kept / a.name) + keep_run_records(b, kept / b.name)
    assert sorted(str(p.relative_to(kept)) for p in written) == sorted([
        f"{a.name}/config.yaml", f"{a.name}/run.json", f"{a.name}/eval/iter000500/metrics_val_unseen.json",
        f"{a.name}/eval/iter001000/metrics_val_unseen.json", f"{a.name}/eval/iter001000/checkpoint.json",
        f"{a.name}/eval/iter001000/episodes_val_unseen.csv", f"{a.name}/metrics.jsonl",
        f"{b.name}/config.yaml", f"{b.name}/eval/iter000500/metrics_val_unseen.json", f"{b.name}/metrics.jsonl"])
    assert results_table([kept / a.name, kept / b.name]) == results_table([a, b])


def test_keep_into_keeps_nothing_when_one_run_has_no_evaluation_and_names_each_such_run(tmp_path, capsys):
    from fgr2r.results import main

    done = _run(tmp_path, 1, True, {500: _m(0.30, 0.40)})
    training = _run(tmp_path, 2, True, {})  # still before its first evaluation
    empty = tmp_path / "empty"
    empty.mkdir()
    assert main([str(done), str(training), str(empty), "--keep-into", str(tmp_path / "kept")]) == 2
    err = capsys.readouterr().err
    assert "2 of 3 runs" in err and str(training / "metrics.jsonl") in err and str(empty / "config.yaml") in err
    assert not (tmp_path / "kept").exists()


def test_an_evaluation_name_takes_each_runs_folder_of_that_name(tmp_path):
    a = _run(tmp_path, 1, True, {1000: _m(0.30, 0.40)})
    b = _run(tmp_path, 2, True, {1000: _m(0.20, 0.30)})
    for run, sr in ((a, 0.34), (b, 0.26)):  # the checkpoints evaluated again with min_steps=2
        folder = run / "eval" / "last_min_steps-2"
        folder.mkdir()
        (folder / "metrics_val_unseen.json").write_text(json.dumps(_m(sr, 0.5)))
    row = next(line for line in results_table([a, b], evaluation="min_steps-2").splitlines() if "| yes |" in line)
    assert "| 30.0 ± 4.0 |" in row and "1000 (1000), 1000 (1000)" in row  # last: the last logged iteration


def test_a_module_evaluation_name_takes_that_folder_for_the_module_s_runs_only(tmp_path):
    module = _run(tmp_path, 1, True, {1000: _m(0.30, 0.40)})
    baseline = _run(tmp_path, 1, False, {500: _m(0.22, 0.40), 1000: _m(0.20, 0.30)})
    folder = module / "eval" / "last_threshold-sr-val_seen"  # the threshold chosen on val_seen
    folder.mkdir()
    (folder / "metrics_val_unseen.json").write_text(json.dumps(_m(0.34, 0.5)))
    lines = results_table([module, baseline], module_evaluation="threshold-sr-val_seen").splitlines()
    assert "| 34.0 |" in next(line for line in lines if "| yes |" in line)
    assert "| 22.0 |" in next(line for line in lines if "| no |" in line)  # its best, as trained
    with pytest.raises(DataError, match="threshold-sr-val_seen"):  # --evaluation asks it of both
        results_table([module, baseline], evaluation="threshold-sr-val_seen")


def _set(run, overrides, config=""):
    """The run's command-line overrides (run.json) and the config lines they resolved to."""
    (run / "run.json").write_text(json.dumps({"overrides": ["agent=selfmonitor", *overrides, "seed=1"]}))
    with open(run / "config.yaml", "a") as f:
        f.write(config)


def test_runs_of_two_settings_are_two_rows_named_by_what_differs_from_the_defaults(tmp_path):
    adjacent = [_run(tmp_path / "a", seed, True, {1000: _m(sr, 0.4)}) for seed, sr in ((1, 0.30), (2, 0.40))]
    paper = [_run(tmp_path / "p", seed, True, {1000: _m(sr, 0.4)}) for seed, sr in ((1, 0.10), (2, 0.20))]
    for run in adjacent:
        _set(run, ["subinstr_module.span=adjacent"], "subinstr_module: {span: adjacent}\n")
    for run in paper:
        _set(run, [], "subinstr_module: {span: current}\n")
    lines = results_table(adjacent + paper).splitlines()
    assert "| settings |" in lines[0]
    rows = [line for line in lines if "| yes |" in line]
    assert len(rows) == 2  # not one row of four "seeds"
    assert any("| `subinstr_module.span=adjacent` | 1,2 |" in r and "| 35.0 ± 5.0 |" in r for r in rows)
    assert any("| – | 1,2 |" in r and "| 15.0 ± 5.0 |" in r for r in rows)


def test_a_default_spelled_out_or_missing_from_an_older_config_is_the_same_setting(tmp_path):
    old = _run(tmp_path / "o", 1, True, {1000: _m(0.30, 0.4)})  # from before the option existed
    new = _run(tmp_path / "n", 2, True, {1000: _m(0.40, 0.4)})
    _set(old, [])
    _set(new, ["subinstr_module.span=current"], "subinstr_module: {span: current}\n")  # the default
    lines = results_table([old, new]).splitlines()
    assert "settings" not in lines[0]
    assert "| 1,2 |" in next(line for line in lines if "| yes |" in line)


def test_an_evaluation_s_row_names_the_iteration_of_the_checkpoint_it_evaluated(tmp_path):
    a = _run(tmp_path, 1, True, {500: _m(0.30, 0.40), 1000: _m(0.20, 0.30)})
    b = _run(tmp_path, 2, True, {500: _m(0.10, 0.40), 1000: _m(0.20, 0.30)})
    for run, name in ((a, "best_val_unseen_sr_full"), (b, "iter000500_full")):  # folders named, no checkpoint.json
        (run / "eval" / name).mkdir()
        (run / "eval" / name / "metrics_val_unseen.json").write_text(json.dumps(_m(0.25, 0.5)))
    row = next(line for line in results_table([a, b], evaluation="full").splitlines() if "| yes |" in line)
    assert "| 500 (1000), 500 (1000) |" in row  # a's best is at 500; b's folder says 500
    (b / "eval" / "iter000500_full" / "checkpoint.json").write_text(json.dumps({"iteration": 700}))
    row = next(line for line in results_table([a, b], evaluation="full").splitlines() if "| yes |" in line)
    assert "| 500 (1000), 700 (1000) |" in row  # the file the evaluation wrote wins over the name


def test_an_evaluation_of_a_checkpoint_after_the_budget_is_an_error(tmp_path):
    a = _run(tmp_path, 1, True, {500: _m(0.30, 0.40), 1000: _m(0.20, 0.30)})
    (a / "eval" / "last_oracle_shift").mkdir()
    (a / "eval" / "last_oracle_shift" / "metrics_val_unseen.json").write_text(json.dumps(_m(0.25, 0.5)))
    (a / "eval" / "last_oracle_shift" / "checkpoint.json").write_text(json.dumps({"iteration": 1000}))
    assert "| 25.0 |" in results_table([a], max_iteration=1000, evaluation="oracle_shift")
    with pytest.raises(DataError, match="iteration 1000, after --max-iteration 500") as err:
        results_table([a], max_iteration=500, evaluation="oracle_shift")
    assert str(a / "eval" / "last_oracle_shift") in str(err.value)


def test_an_evaluation_without_the_split_s_metrics_names_the_run_instead_of_a_row_of_dashes(tmp_path):
    a = _run(tmp_path, 1, True, {500: _m(0.30, 0.40)})
    (a / "eval" / "best_val_unseen_sr_full").mkdir()  # an evaluation still running: no metrics yet
    with pytest.raises(DataError, match="no metrics_val_unseen.json in the evaluation best_val_unseen_sr_full") as err:
        results_table([a], evaluation="full")
    assert str(a / "eval") in str(err.value)


def test_a_missing_evaluation_folder_names_the_run(tmp_path):
    a = _run(tmp_path, 1, True, {1000: _m(0.30, 0.40)})
    with pytest.raises(DataError, match=r"eval/\*_oracle_shift") as err:
        results_table([a], evaluation="oracle_shift")
    assert str(a / "eval") in str(err.value)


REPO = Path(__file__).resolve().parent.parent


@pytest.mark.parametrize("pattern,options", [
    ("r2r/[se][md]-baseline-seed*", ["--max-iteration", "1000"]),
    ("r2r/[se][md]-paper-seed*", ["--max-iteration", "1000"]),
    ("r4r/*", ["--evaluation", "full"]),
])
def test_the_readme_s_results_tables_regenerate_from_the_committed_records(pattern, options, capsys):
    from fgr2r.results import main

    runs = sorted(str(p) for p in (REPO / "results").glob(pattern))
    assert runs, pattern
    assert main([*runs, *options]) == 0
    rows = [line for line in capsys.readouterr().out.splitlines() if line.startswith("| ") and "---" not in line]
    # the R2R tables are in the README, the R4R table in docs/findings.md
    readme = (REPO / "README.md").read_text() + (REPO / "docs" / "findings.md").read_text()
    for row in rows[1:]:  # each row as the README prints it
        assert row in readme, row


def test_overrides_that_are_not_a_list_name_the_file_and_the_field(tmp_path):
    run = _run(tmp_path, 1, True, {1000: _m(0.30, 0.4)})
    (run / "run.json").write_text(json.dumps({"overrides": "subinstr_module.span=adjacent"}))
    with pytest.raises(DataError, match="field 'overrides'") as err:
        results_table([run])
    assert str(run / "run.json") in str(err.value)


def test_a_setting_is_spelled_as_on_the_command_line(tmp_path):
    monitor = _run(tmp_path / "m", 1, False, {1000: _m(0.30, 0.4)})
    none = _run(tmp_path / "n", 1, False, {1000: _m(0.20, 0.4)})
    for run, on in ((monitor, "true"), (none, "false")):
        config = run / "config.yaml"
        config.write_text(config.read_text().replace("agent: {name: selfmonitor}",
                                                     f"agent: {{name: selfmonitor, params: {{progress_monitor: {on}}}}}"))
    _set(monitor, [])
    _set(none, ["agent.params.progress_monitor=false"])
    rows = [line for line in results_table([monitor, none]).splitlines() if "| no |" in line]
    assert any("| `agent.params.progress_monitor=false` | 1 |" in r and "| 20.0 |" in r for r in rows)
    assert any("| – | 1 |" in r and "| 30.0 |" in r for r in rows)


def test_keep_into_keeps_nothing_when_the_table_refuses_a_run(tmp_path, capsys):
    from fgr2r.results import main

    a = _run(tmp_path, 1, True, {1000: _m(0.30, 0.40)})
    b = _run(tmp_path, 2, True, {1000: _m(0.20, 0.30)})
    folder = a / "eval" / "last_min_steps-2"  # only seed 1 evaluated again with min_steps=2
    folder.mkdir()
    (folder / "metrics_val_unseen.json").write_text(json.dumps(_m(0.34, 0.5)))
    kept = tmp_path / "kept"
    assert main([str(a), str(b), "--evaluation", "min_steps-2", "--keep-into", str(kept)]) == 2
    assert "min_steps-2" in capsys.readouterr().err
    assert not kept.exists()
    assert main([str(a), "--evaluation", "min_steps-2", "--keep-into", str(kept)]) == 0
    assert (kept / a.name / "eval" / "last_min_steps-2" / "metrics_val_unseen.json").exists()


# ------------------------------------------------------------------ what the table reads, checked
def test_a_nan_evaluation_takes_no_part_in_the_best_checkpoint_selection(tmp_path):
    a = _run(tmp_path, 1, True, {500: _m(0.30, 0.40), 1000: _m(0.20, 0.30)})
    lines = [json.loads(line) for line in (a / "metrics.jsonl").read_text().splitlines()]
    lines[0]["val_unseen/sr"] = float("nan")  # iteration 500 diverged: NaN is first, and max() would keep it
    (a / "metrics.jsonl").write_text("\n".join(json.dumps(r) for r in lines) + "\n")
    row = next(line for line in results_table([a]).splitlines() if "| yes |" in line)
    assert "| 1000 (1000) |" in row and "| 20.0 |" in row


def test_the_same_run_given_twice_or_through_a_symlink_or_as_a_copy_is_refused(tmp_path):
    import shutil

    a = _run(tmp_path, 1, True, {500: _m(0.30, 0.40)})
    with pytest.raises(DataError, match="the same run as"):
        results_table([a, a])
    (tmp_path / "link").symlink_to(a)
    with pytest.raises(DataError, match="given twice or through a symlink") as err:
        results_table([a, tmp_path / "link"])
    assert str(tmp_path / "link") in str(err.value)
    shutil.copytree(a, tmp_path / "kept" / a.name)  # kept records of the same run
    with pytest.raises(DataError, match="a copy of it"):
        results_table([a, tmp_path / "kept" / a.name])
    b = _run(tmp_path, 2, True, {500: _m(0.30, 0.40)})  # another run, its config recording where it ran
    for run in (a, b):
        with open(run / "config.yaml", "a") as f:
            f.write(f"run_dir: /elsewhere/{run.name}\n")
    assert "| 1,2 |" in results_table([a, b])
    copy = tmp_path / "kept" / a.name  # a copy taken later: the run logged more since, its record is the same
    (copy / "config.yaml").write_text((a / "config.yaml").read_text())
    with open(copy / "metrics.jsonl", "a") as f:
        f.write(json.dumps({"iteration": 600, "train/loss/total": 1.0}) + "\n")
    with pytest.raises(DataError, match=f"both record run_dir /elsewhere/{a.name}, seed 1"):
        results_table([a, copy, b])


@pytest.mark.parametrize("content,field", [
    ([0.3, 0.4], None),  # a list, not the object of metrics
    ({**_m(0.30, 0.40), "sr": "0.3"}, "sr"),
    ({**_m(0.30, 0.40), "ndtw": float("nan")}, "ndtw"),
])
def test_an_evaluation_s_metrics_that_are_not_finite_numbers_are_refused_naming_the_file(tmp_path, content, field):
    a = _run(tmp_path, 1, True, {500: _m(0.30, 0.40)})
    path = a / "eval" / "iter000500" / "metrics_val_unseen.json"
    path.write_text(json.dumps(content))
    with pytest.raises(DataError) as err:
        results_table([a])
    assert str(path) in str(err.value) and (field is None or f"field '{field}'" in str(err.value))


def test_a_selection_value_that_is_a_string_names_the_file_iteration_and_key(tmp_path):
    a = _run(tmp_path, 1, True, {500: _m(0.30, 0.40)})
    (a / "metrics.jsonl").write_text(json.dumps({"iteration": 500, "val_unseen/sr": "0.3"}) + "\n")
    with pytest.raises(DataError, match="item iteration 500: field 'val_unseen/sr'") as err:
        results_table([a])
    assert str(a / "metrics.jsonl") in str(err.value)


@pytest.mark.parametrize("line,field", [("seed: 1.5", "seed"), ("seed: one", "seed"), ("subinstr: maybe", "subinstr")])
def test_a_config_value_of_the_wrong_type_names_the_file_and_key(tmp_path, line, field):
    a = _run(tmp_path, 1, True, {500: _m(0.30, 0.40)})
    config = a / "config.yaml"
    key = line.split(":")[0]
    config.write_text("\n".join(line if ln.startswith(f"{key}:") else ln for ln in config.read_text().splitlines()))
    with pytest.raises(DataError, match=f"field '{field}'") as err:
        results_table([a])
    assert str(config) in str(err.value)


def test_a_checkpoint_record_that_is_a_list_names_the_file_and_field(tmp_path):
    a = _run(tmp_path, 1, True, {500: _m(0.30, 0.40)})
    folder = a / "eval" / "last_full"
    folder.mkdir()
    (folder / "metrics_val_unseen.json").write_text(json.dumps(_m(0.25, 0.5)))
    (folder / "checkpoint.json").write_text(json.dumps([500]))
    with pytest.raises(DataError, match="field 'iteration'") as err:
        results_table([a], evaluation="full")
    assert str(folder / "checkpoint.json") in str(err.value)


def test_the_command_refuses_bad_records_in_one_line(tmp_path, capsys):
    from fgr2r.results import main

    a = _run(tmp_path, 1, True, {500: _m(0.30, 0.40)})
    (a / "eval" / "iter000500" / "metrics_val_unseen.json").write_text("[1, 2]")
    assert main([str(a)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("error: ") and "metrics_val_unseen.json" in err


def test_keep_into_refuses_two_runs_of_one_name_and_keeps_nothing(tmp_path, capsys):
    from fgr2r.results import main

    first = _run(tmp_path / "exp-a", 1, True, {1000: _m(0.30, 0.40)})
    second = _run(tmp_path / "exp-b", 2, True, {1000: _m(0.20, 0.30)})
    other = _run(tmp_path / "exp-c", 3, False, {1000: _m(0.25, 0.30)})
    second.rename(second.parent / first.name)  # two experiments' folders of one name
    second = second.parent / first.name
    kept = tmp_path / "kept"
    assert main([str(other), str(first), str(second), "--keep-into", str(kept)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and str(second) in err and str(first) in err
    assert not kept.exists()  # not even the first two runs


def test_keep_into_never_replaces_another_run_s_records_but_updates_its_own(tmp_path, capsys):
    from fgr2r.results import main

    first = _run(tmp_path / "exp-a", 1, True, {1000: _m(0.30, 0.40)})
    second = _run(tmp_path / "exp-b", 1, True, {1000: _m(0.20, 0.30)})
    for run in (first, second):  # where each ran, as training records it
        with open(run / "config.yaml", "a") as f:
            f.write(f"run_dir: {run.parent.name}/seed1\n")
    first, second = first.rename(first.parent / "seed1"), second.rename(second.parent / "seed1")
    kept = tmp_path / "kept"
    assert main([str(first), "--keep-into", str(kept)]) == 0
    before = (kept / "seed1" / "metrics.jsonl").read_text()
    assert main([str(second), "--keep-into", str(kept)]) == 2  # a later command, the same name
    assert "holds the records of another run" in capsys.readouterr().err
    assert (kept / "seed1" / "metrics.jsonl").read_text() == before
    with open(first / "metrics.jsonl", "a") as f:  # the first run logged more: kept again, updated
        f.write(json.dumps({"iteration": 1100, "train/loss/total": 1.0}) + "\n")
    assert main([str(first), "--keep-into", str(kept)]) == 0
    assert (kept / "seed1" / "metrics.jsonl").read_text() == (first / "metrics.jsonl").read_text() != before


def test_keep_into_keeps_the_per_episode_records_of_the_evaluation_the_table_reports(tmp_path, capsys):
    from fgr2r.results import main

    a = _run(tmp_path, 1, True, {500: _m(0.30, 0.40), 1000: _m(0.42, 0.50)})
    for it in (500, 1000):
        (a / "eval" / f"iter{it:06d}" / "episodes_val_unseen.csv").write_text("instr_id,sr,ndtw,spl,ne,pl\n1_0,1,1,1,0,5\n")
    kept = tmp_path / "kept"
    assert main([str(a), "--max-iteration", "500", "--keep-into", str(kept)]) == 0
    assert sorted(p.parent.name for p in kept.rglob("episodes_*.csv")) == ["iter000500"]  # at that budget, 500


@pytest.mark.parametrize("document,records,backbone,variants,baseline,extra", [
    ("docs/findings.md", "r2r", "ed", ("paper", "span-next", "span-adjacent"), "baseline", ["--max-iteration", "300"]),
    ("docs/findings.md", "r2r", "sm", ("paper", "span-adjacent"), "baseline", ["--max-iteration", "1000"]),
])
def test_the_documents_intervals_regenerate_from_the_committed_records(document, records, backbone, variants, baseline,
                                                                      extra, capsys):
    """The earlier runs' table in docs/findings.md: each row's ΔSR, ΔnDTW, ΔSPL and Welch cells are
    what ``--against`` prints from the committed records."""
    from fgr2r.results import main

    root = REPO / "results" / records
    runs = [str(p) for v in variants for p in sorted(root.glob(f"{backbone}-{v}-seed*"))]
    against = [str(p) for p in sorted(root.glob(f"{backbone}-{baseline}-seed*"))]
    assert main([*runs, "--against", *against, *extra]) == 0
    printed = {}
    for line in capsys.readouterr().out.splitlines():
        cells = [c.strip() for c in line.strip("|").split("|")]
        if line.startswith("| ") and len(cells) == 11 and cells[0] != "agent" and "---" not in line:
            setting = cells[3].strip("`").removeprefix("subinstr_module.")
            printed[(cells[0], "paper's module" if setting == "–" else setting)] = cells[7:]
    text = (REPO / document).read_text()
    shown = {}
    for line in text.splitlines():
        cells = [c.strip() for c in line.strip("|").split("|")]
        if len(cells) == 6 and cells[0] in ("envdrop", "selfmonitor") and "[" in cells[2]:
            shown[(cells[0], cells[1].strip("`"))] = cells[2:]
    agent = {"ed": "envdrop", "sm": "selfmonitor"}[backbone]
    mine = {k: v for k, v in shown.items() if k[0] == agent}
    assert mine and mine == printed


def test_the_readme_s_budget_table_is_what_curves_budget_prints_from_the_committed_records():
    """README "Results": every ΔSR, ΔnDTW, ΔSPL and Welch cell of every setting and budget."""
    assert readme_tables.readme_rows("budget table") == readme_tables.budget_rows()


def test_the_readme_s_metrics_table_is_what_results_prints_from_the_committed_records():
    """README "Results": every PL … nDTW cell (mean ± std over seeds) of every setting and budget."""
    assert readme_tables.readme_rows("metrics table") == readme_tables.metric_rows()
