"""``python -m fgr2r.score`` and the trajectory checks: refusals name the instr_id."""

import json

import pytest

from fgr2r import score as score_cli
from fgr2r.data.episodes import load_r2r
from fgr2r.data.graph import NavGraph
from fgr2r.errors import DataError
from fgr2r.eval.score import score, validate_submission, write_submission
from worlds import write_connectivity


@pytest.fixture()
def world(tmp_path):
    # a line a - b - c - d, 2 m apart; one path a -> c with two instructions
    vps = write_connectivity(tmp_path, "s", [(0, 0, 0), (2, 0, 0), (4, 0, 0), (6, 0, 0)], [(0, 1), (1, 2), (2, 3)])
    (tmp_path / "R2R").mkdir()
    item = {"scan": "s", "path_id": 3, "path": vps[:3], "heading": 0.0, "distance": 4.0,
            "instructions": ["walk ahead.", "go two steps."]}
    (tmp_path / "R2R" / "R2R_val_seen.json").write_text(json.dumps([item]))
    g = NavGraph.load(tmp_path, ["s"])
    return tmp_path, g, load_r2r("val_seen", tmp_path, g), vps


def _traj(vps):
    return [[v, 0.0, 0.0] for v in vps]


def test_cli_prints_the_eight_metrics_as_json(world, capsys):
    root, _, _, vps = world
    f = root / "traj.json"
    f.write_text(json.dumps([{"instr_id": "3_0", "trajectory": _traj(vps[:3])},
                             {"instr_id": "3_1", "trajectory": _traj(vps[:4])}]))
    assert score_cli.main([str(f), "--split", "val_seen", "--data-dir", str(root), "--json"]) == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert set(out) == {"pl", "ne", "osr", "sr", "spl", "ndtw", "sdtw", "cls", "n"}
    assert out["n"] == 2 and out["pl"] == pytest.approx(5.0) and out["ne"] == pytest.approx(1.0)
    assert out["sr"] == 1.0 and out["spl"] == pytest.approx((1 + 4 / 6) / 2)


@pytest.mark.parametrize("entries,message", [
    ([{"instr_id": "3_0", "trajectory": [["svp00", 0, 0]]}], "lacks 1 instruction.*3_1"),
    ([{"instr_id": "3_0", "trajectory": [["svp00", 0, 0]]}, {"instr_id": "3_0", "trajectory": [["svp00", 0, 0]]}],
     "item 3_0: field 'instr_id': instr_id appears more than once"),
    ([{"instr_id": "3_0", "trajectory": [["svp01", 0, 0]]}, {"instr_id": "3_1", "trajectory": [["svp00", 0, 0]]}],
     "item 3_0: field 'trajectory': starts at svp01"),
    ([{"instr_id": "3_0", "trajectory": [["svp00", 0, 0], ["svp02", 0, 0]]},
      {"instr_id": "3_1", "trajectory": [["svp00", 0, 0]]}], "item 3_0: field 'trajectory': moves from svp00 to svp02"),
    ([{"instr_id": "3_0", "trajectory": [["svp00", 0, 0], ["zzz", 0, 0]]},
      {"instr_id": "3_1", "trajectory": [["svp00", 0, 0]]}], "item 3_0: field 'trajectory': viewpoint zzz"),
    ([{"instr_id": "3_0"}], "entry 0: field 'trajectory': missing key"),
])
def test_bad_trajectory_files_are_refused_naming_the_instr_id(world, entries, message, capsys):
    root, _, _, _ = world
    f = root / "traj.json"
    f.write_text(json.dumps(entries))
    assert score_cli.main([str(f), "--split", "val_seen", "--data-dir", str(root)]) == 2
    err = capsys.readouterr().err
    assert "traj.json" in err
    import re
    assert re.search(message, err), err


def test_ids_outside_the_split_are_ignored_and_counted(world):
    _, g, episodes, vps = world
    result = score(g, episodes, {"3_0": vps[:3], "3_1": vps[:3], "99_0": vps[:1]})
    assert result.ignored_ids == ["99_0"] and result.summary["sr"] == 1.0


def test_turning_in_place_adds_nothing_to_the_path_length(world):
    _, g, episodes, vps = world
    result = score(g, episodes, {"3_0": [vps[0], vps[0], vps[1], vps[1], vps[2]], "3_1": vps[:3]})
    assert result.per_episode["3_0"]["pl"] == pytest.approx(4.0)
    assert result.per_episode["3_0"]["ndtw"] == pytest.approx(1.0)


def test_submission_writer_validates_and_writes_the_leaderboard_format(world, tmp_path):
    _, g, episodes, vps = world
    entries = [{"instr_id": e.instr_id, "trajectory": _traj(vps[:2])} for e in episodes]
    out = write_submission(tmp_path / "sub" / "test.json", g, episodes, entries)
    assert json.loads(out.read_text()) == entries
    with pytest.raises(DataError, match="lacks 1 instruction"):
        validate_submission(g, episodes, entries[:1])


@pytest.mark.realdata
def test_cli_scores_ground_truth_on_val_unseen_as_the_official_evaluator(real_root, tmp_path, capsys):
    items = json.loads((real_root / "R2R" / "R2R_val_unseen.json").read_text())
    f = tmp_path / "gt.json"
    f.write_text(json.dumps([{"instr_id": f"{i['path_id']}_{k}", "trajectory": _traj(i["path"])}
                             for i in items for k in range(3)]))
    assert score_cli.main([str(f), "--split", "val_unseen", "--data-dir", str(real_root), "--json"]) == 0
    out = json.loads(capsys.readouterr().out.strip())
    assert out["pl"] == pytest.approx(9.504576408359146, rel=1e-12)
    assert out["spl"] == pytest.approx(0.9984364637644498, rel=1e-12)
    assert out["n"] == 2349


def _run_folder(world, folder):
    """A training run's folder as far as scoring reads it: config.yaml (its data root), run.json
    and one evaluation of val_seen at iteration 1."""
    root, _, _, vps = world
    evaluation = folder / "eval" / "iter000001"
    evaluation.mkdir(parents=True)
    (folder / "config.yaml").write_text(f"data:\n  root: {root}\nselect:\n  split: val_seen\n  metric: sr\n")
    (folder / "run.json").write_text("{}")
    (folder / "metrics.jsonl").write_text('{"iteration": 1, "val_seen/sr": 0.5}\n')
    (evaluation / "trajectories_val_seen.json").write_text(json.dumps(
        [{"instr_id": "3_0", "trajectory": _traj(vps[:3])}, {"instr_id": "3_1", "trajectory": _traj(vps[:2])}]))
    (evaluation / "steps_val_seen.json").write_text("{}")
    return folder


def test_a_run_folder_is_scored_on_the_run_s_own_data_root(world, tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("FGR2R_DATA", str(tmp_path / "no-data-here"))
    run = _run_folder(world, tmp_path / "run")
    assert score_cli.main([str(run), "--split", "val_seen", "--json"]) == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    # 3_0 stops at c (success, NE 0), 3_1 at b (NE 2 m < 3 m: success too); PL 4 and 2 m
    assert out["n"] == 2 and out["sr"] == 1.0 and out["ne"] == pytest.approx(1.0) and out["pl"] == pytest.approx(3.0)
    file = run / "eval" / "iter000001" / "trajectories_val_seen.json"
    assert score_cli.main([str(file), "--split", "val_seen", "--json"]) == 0  # a run's file: the same root
    captured = capsys.readouterr()
    assert json.loads(captured.out.strip()) == out and f"data: {world[0]} (the run's" in captured.err


def test_a_folder_that_is_not_a_run_is_one_clear_error(tmp_path, capsys):
    assert score_cli.main([str(tmp_path), "--split", "val_seen"]) == 2
    assert capsys.readouterr().err.strip() == f"error: {tmp_path}: not a run folder (no config.yaml and run.json) " \
                                              "nor a trajectory file"
