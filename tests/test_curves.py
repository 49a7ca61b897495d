"""Learning curves from run directories: values per iteration, a rerun iteration's later line
wins, the gain over the last iterations, the table, the picture, and clear errors."""

import json

import numpy as np
import pytest

from fgr2r.curves import main
from fgr2r.errors import DataError
from fgr2r.eval.curves import curves_table, learning_curve, plot_curves


def _run(tmp_path, name, evals, subinstr=False, seed=1, extra_lines=()):
    """A run directory with a config and a metrics history: ``evals`` {iteration: SR}."""
    run = tmp_path / name
    run.mkdir()
    (run / "config.yaml").write_text(f"agent:\n  name: selfmonitor\nsubinstr: {str(subinstr).lower()}\n"
                                     f"seed: {seed}\nfeatures:\n  kind: objects\n")
    lines = [json.dumps({"iteration": it, "train/loss/total": 1.0}) for it in evals]
    lines += [json.dumps({"iteration": it, "val_unseen/sr": sr, "val_unseen/ne": 5.0}) for it, sr in evals.items()]
    (run / "metrics.jsonl").write_text("\n".join([*lines, *extra_lines]) + "\n")
    return run


def test_a_curve_holds_each_evaluated_iteration_in_order(tmp_path):
    run = _run(tmp_path, "a", {1000: 0.2, 500: 0.1, 1500: 0.25})
    curve = learning_curve(run)
    assert curve.iterations.tolist() == [500, 1000, 1500]
    np.testing.assert_allclose(curve.values, [0.1, 0.2, 0.25])
    assert (curve.agent, curve.subinstr, curve.seed) == ("selfmonitor", False, 1)


def test_a_resumed_run_s_rerun_iteration_takes_its_later_line(tmp_path):
    rerun = json.dumps({"iteration": 1000, "val_unseen/sr": 0.3})
    curve = learning_curve(_run(tmp_path, "a", {500: 0.1, 1000: 0.2}, extra_lines=[rerun]))
    np.testing.assert_allclose(curve.values, [0.1, 0.3])


def test_the_gain_over_the_last_iterations_interpolates_between_evaluations(tmp_path):
    curve = learning_curve(_run(tmp_path, "a", {0: 0.0, 1000: 0.1, 2000: 0.4}))
    assert curve.gain_over_last(1000) == pytest.approx(0.3)
    assert curve.gain_over_last(1500) == pytest.approx(0.4 - 0.05)  # halfway from 0.0 to 0.1 at 500
    assert curve.gain_over_last(2500) is None  # the run is shorter


def test_the_table_has_a_row_per_iteration_and_a_column_per_run(tmp_path):
    a = learning_curve(_run(tmp_path, "a", {500: 0.1, 1000: 0.2}))
    b = learning_curve(_run(tmp_path, "b", {500: 0.15}, subinstr=True, seed=2))
    table = curves_table([a, b], last=500)
    rows = [line for line in table.splitlines() if line.startswith("| ")]
    assert rows[0] == "| iteration | selfmonitor −module s1 | selfmonitor +module s2 |"
    assert rows[1] == "| 500 | 10.0 | 15.0 |" and rows[2] == "| 1000 | 20.0 |  |"
    assert rows[3] == "| gain over the last 500 | +10.0 | – |"


def test_two_settings_of_one_agent_and_seed_are_named_by_their_run_folders(tmp_path):
    paper = learning_curve(_run(tmp_path, "sm-paper-seed1", {500: 0.1}, subinstr=True))
    adjacent = learning_curve(_run(tmp_path, "sm-span-adjacent-seed1", {500: 0.2}, subinstr=True))
    rows = [line for line in curves_table([paper, adjacent]).splitlines() if line.startswith("| ")]
    assert rows[0] == "| iteration | sm-paper-seed1 | sm-span-adjacent-seed1 |"
    legend = [t.get_text() for t in plot_curves([paper, adjacent]).axes[0].get_legend().get_texts()]
    assert sorted(legend) == ["sm-paper-seed1", "sm-span-adjacent-seed1"]


def test_metres_are_not_scaled_to_percent(tmp_path):
    curve = learning_curve(_run(tmp_path, "a", {500: 0.1}), metric="ne")
    assert "| 500 | 5.0 |" in curves_table([curve])


def test_the_picture_has_a_line_per_run(tmp_path):
    curves = [learning_curve(_run(tmp_path, n, {500: 0.1, 1000: s}, subinstr=n == "b")) for n, s in (("a", .2), ("b", .3))]
    fig = plot_curves(curves)
    lines = fig.axes[0].get_lines()
    assert len(lines) == 2
    np.testing.assert_allclose(lines[1].get_ydata(), [10.0, 30.0])  # percent


def test_the_command_prints_the_table_and_writes_the_picture(tmp_path, capsys):
    run = _run(tmp_path, "a", {500: 0.1, 1000: 0.2})
    assert main([str(run), "-o", str(tmp_path / "c.png")]) == 0
    assert "| 1000 | 20.0 |" in capsys.readouterr().out
    assert (tmp_path / "c.png").read_bytes()[:4] == b"\x89PNG"


def test_a_run_without_that_evaluation_is_a_clear_error(tmp_path, capsys):
    run = _run(tmp_path, "a", {500: 0.1})
    with pytest.raises(DataError, match="val_seen/sr"):
        learning_curve(run, split="val_seen")
    assert main([str(tmp_path / "nothing")]) == 2
    assert "config.yaml" in capsys.readouterr().err


def test_a_corrupt_metrics_line_names_the_line(tmp_path):
    run = _run(tmp_path, "a", {500: 0.1}, extra_lines=['{"iteration": 600, "val_unseen/sr": '])
    with pytest.raises(DataError, match="line 3"):
        learning_curve(run)


def test_a_nan_evaluation_is_no_point_of_the_curve_and_is_never_printed_as_nan(tmp_path):
    nan = json.dumps({"iteration": 1500, "val_unseen/sr": float("nan")})
    curve = learning_curve(_run(tmp_path, "a", {500: 0.1, 1000: 0.2}, extra_lines=[nan]))
    assert curve.iterations.tolist() == [500, 1000] and curve.not_finite == (1500,)
    table = curves_table([curve], last=500)
    assert not any("nan" in line.lower() for line in table.splitlines() if line.startswith("| "))
    assert "| 1500 | – |" in table and "| gain over the last 500 | +10.0 |" in table  # 1000 -> 500, finite points


def test_a_run_of_nan_evaluations_only_is_a_clear_error(tmp_path):
    nan = json.dumps({"iteration": 500, "val_unseen/sr": float("nan")})
    with pytest.raises(DataError, match="finite value"):
        learning_curve(_run(tmp_path, "a", {}, extra_lines=[nan]))


def test_a_string_where_a_number_belongs_names_the_file_iteration_and_key(tmp_path, capsys):
    bad = json.dumps({"iteration": 700, "val_unseen/sr": "0.2"})
    run = _run(tmp_path, "a", {500: 0.1}, extra_lines=[bad])
    assert main([str(run)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and str(run / "metrics.jsonl") in err and "item iteration 700: field 'val_unseen/sr'" in err


@pytest.mark.parametrize("seed", ["1.5", "one"])
def test_a_non_integer_seed_names_the_config_and_the_key(tmp_path, capsys, seed):
    run = _run(tmp_path, "a", {500: 0.1})
    config = run / "config.yaml"
    config.write_text(config.read_text().replace("seed: 1", f"seed: {seed}"))
    assert main([str(run)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and str(config) in err and "field 'seed'" in err


def test_the_same_run_twice_or_through_a_symlink_is_refused(tmp_path, capsys):
    run = _run(tmp_path, "a", {500: 0.1})
    (tmp_path / "link").symlink_to(run)
    for argv in ([str(run), str(run)], [str(run), str(tmp_path / "link")]):
        assert main(argv) == 2
        assert "the same run as" in capsys.readouterr().err


def test_a_picture_in_an_unsupported_format_is_one_line_before_any_run_is_read(tmp_path, capsys):
    run = _run(tmp_path, "a", {500: 0.1})
    assert main([str(run), "-o", str(tmp_path / "x.txt")]) == 2
    captured = capsys.readouterr()
    assert captured.err.count("\n") == 1 and "x.txt" in captured.err and ".png" in captured.err
    assert captured.out == "" and not (tmp_path / "x.txt").exists()
