"""Per-episode records (episodes_<split>.csv): what an evaluation writes beside its metrics, read
back, and refused when malformed."""

import json

import numpy as np
import pytest

from fgr2r.errors import DataError
from fgr2r.eval.records import format_episodes, read_episodes


@pytest.mark.realdata
@pytest.mark.parametrize("subinstr", [True, False])
def test_an_evaluation_writes_each_episode_s_outcome_beside_its_metrics(real_root, tmp_path, subinstr):
    from agent_fixtures import tiny_experiment

    from fgr2r.eval.evaluate import evaluate

    _, exp = tiny_experiment(real_root, "selfmonitor", subinstr, tmp_path / "run", episodes=8)
    items = exp.eval_items["val_seen"]
    evaluate(exp.agent, exp.make_env(), items, exp.features, "val_seen").save(tmp_path / "eval")
    records = read_episodes(tmp_path / "eval" / "episodes_val_seen.csv")
    metrics = json.loads((tmp_path / "eval" / "metrics_val_seen.json").read_text())
    assert records.ids == tuple(it.episode.instr_id for it in items)  # the split's order
    assert records.values["sr"].mean() == pytest.approx(metrics["sr"], abs=1e-12)
    for column in ("ndtw", "spl"):  # four decimals: each within 5e-5, so is the mean
        assert records.values[column].mean() == pytest.approx(metrics[column], abs=5e-5)
    for column in ("ne", "pl"):
        assert records.values[column].mean() == pytest.approx(metrics[column], abs=5e-4)
    if subinstr:  # the shifts, counted again from the per-step records
        steps = json.loads((tmp_path / "eval" / "steps_val_seen.json").read_text())
        assert records.values["shifts"].tolist() == [sum(s["shift"] for s in steps[i]) for i in records.ids]
    else:
        assert "shifts" not in records.values


def test_a_split_s_records_are_about_thirty_bytes_an_episode():
    per = {f"{k}_0": {"sr": 1.0, "ndtw": 0.123456, "spl": 0.654321, "ne": 12.3456, "pl": 10.98765} for k in range(2349)}
    text = format_episodes(per, {i: 3 for i in per})
    assert len(text.encode()) < 2349 * 40
    assert text.splitlines()[1] == "0_0,1,0.1235,0.6543,12.346,10.988,3"


def _write(tmp_path, lines):
    path = tmp_path / "episodes_val_unseen.csv"
    path.write_text("\n".join(["instr_id,sr,ndtw,spl,ne,pl", *lines]) + "\n")
    return path


@pytest.mark.parametrize("line,field", [
    ("1_0,1,nan,0.5,1.0,9.0", "ndtw"),
    ("1_0,2,0.5,0.5,1.0,9.0", "sr"),
    ("1_0,1,0.5,x,1.0,9.0", "spl"),
    ("1_0,1,0.5,0.5,inf,9.0", "ne"),
])
def test_a_value_that_is_not_a_finite_number_of_its_kind_names_the_line_and_field(tmp_path, line, field):
    path = _write(tmp_path, ["0_0,0,0.1,0.0,5.0,9.0", line])
    with pytest.raises(DataError, match=f"line 3: field '{field}'") as err:
        read_episodes(path)
    assert str(path) in str(err.value)


def test_a_repeated_episode_or_a_missing_column_is_refused(tmp_path):
    with pytest.raises(DataError, match="line 3: field 'instr_id'"):
        read_episodes(_write(tmp_path, ["0_0,0,0.1,0.0,5.0,9.0", "0_0,0,0.1,0.0,5.0,9.0"]))
    (tmp_path / "short.csv").write_text("instr_id,sr\n0_0,1\n")
    with pytest.raises(DataError, match="expected the header"):
        read_episodes(tmp_path / "short.csv")


def test_records_read_back_as_written():
    per = {"a_0": {"sr": 0.0, "ndtw": 0.25, "spl": 0.0, "ne": 4.5, "pl": 7.0},
           "b_1": {"sr": 1.0, "ndtw": 0.75, "spl": 0.5, "ne": 1.0, "pl": 3.0}}
    import pathlib
    import tempfile

    with tempfile.TemporaryDirectory() as d:
        path = pathlib.Path(d) / "episodes_x.csv"
        path.write_text(format_episodes(per))
        records = read_episodes(path)
    assert records.ids == ("a_0", "b_1")
    np.testing.assert_array_equal(records.values["ndtw"], [0.25, 0.75])
