"""NaN and infinity are refused where they enter: feature stores (TSV read and converted, memmap
store written and opened), checkpoints at load, the first loss of a run, trajectory headings.
Each refusal is one line naming the file and the first bad position."""

import json
import os

import numpy as np
import pytest
import torch
from test_features import keys_of, make_rows, write_tsv

from fgr2r.data.features import (
    FEATURES_FILE,
    KEYS_FILE,
    MemmapFeatureStore,
    load_tsv,
    write_memmap_store,
)
from fgr2r.errors import DataError
from fgr2r.features import main as features_main


def _poisoned(value=np.nan, row=3, view=7, pos=2):
    rows = make_rows()
    rows[row][2][view, pos] = value
    return rows


@pytest.mark.parametrize("value", [np.nan, np.inf, -np.inf])
def test_a_tsv_with_a_non_finite_value_is_refused_naming_the_line_viewpoint_and_view(tmp_path, value):
    rows = _poisoned(value)
    tsv = write_tsv(tmp_path / "f.tsv", rows)
    with pytest.raises(DataError) as err:
        load_tsv(tsv)
    message = str(err.value)
    assert message.startswith(str(tsv)) and f"line 4 ({keys_of(rows)[3]})" in message
    assert "view 7 holds" in message and "position 2" in message and "'features'" in message


def test_convert_tsv_refuses_a_nan_in_one_line_and_writes_no_store(tmp_path, capsys):
    tsv = write_tsv(tmp_path / "f.tsv", _poisoned())
    assert features_main(["convert-tsv", str(tsv), str(tmp_path / "store"), "--no-progress"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "line 4" in err and "view 7" in err
    assert not (tmp_path / "store").exists()


def test_info_on_a_nan_tsv_is_refused(tmp_path, capsys):
    tsv = write_tsv(tmp_path / "f.tsv", _poisoned())
    assert features_main(["info", str(tsv)]) == 2
    assert "view 7 holds nan" in capsys.readouterr().err


def test_write_memmap_store_refuses_a_nan_row_naming_its_key(tmp_path):
    rows = _poisoned()
    with pytest.raises(DataError, match=f"item {keys_of(rows)[3]}: field 'features': view 7 holds nan"):
        write_memmap_store(tmp_path / "s", keys_of(rows), np.stack([r[2] for r in rows]), rows[0][2].shape[1])
    assert not (tmp_path / "s").exists()


def _hand_made_store(path, rows):
    """A store written by another tool: features.npy and keys.json without the writer's check."""
    path.mkdir()
    np.save(path / FEATURES_FILE, np.stack([r[2] for r in rows]))
    (path / KEYS_FILE).write_text(json.dumps({"keys": keys_of(rows), "dim": rows[0][2].shape[1]}))
    return path


def test_opening_a_store_not_checked_by_the_writer_refuses_a_nan_naming_viewpoint_and_view(tmp_path):
    rows = _poisoned(row=4, view=35, pos=0)
    store = _hand_made_store(tmp_path / "s", rows)
    with pytest.raises(DataError) as err:
        MemmapFeatureStore(store)
    message = str(err.value)
    assert message.startswith(str(store / FEATURES_FILE)) and f"item {keys_of(rows)[4]}" in message
    assert "view 35 holds nan at position 0" in message
    assert MemmapFeatureStore(_hand_made_store(tmp_path / "clean", make_rows())).keys == keys_of(make_rows())


def test_a_checked_store_whose_array_changed_afterwards_is_read_again(tmp_path):
    rows = make_rows()
    store = write_memmap_store(tmp_path / "s", keys_of(rows), np.stack([r[2] for r in rows]), rows[0][2].shape[1])
    assert json.loads((store.path / KEYS_FILE).read_text())["finite"] is True
    array = np.load(store.path / FEATURES_FILE, mmap_mode="r+")
    array[1, 2, 3] = np.inf
    array.flush()
    del array
    later = os.stat(store.path / KEYS_FILE).st_mtime_ns + 10**9
    os.utime(store.path / FEATURES_FILE, ns=(later, later))
    with pytest.raises(DataError, match="view 2 holds inf at position 3"):
        MemmapFeatureStore(store.path)


# --- checkpoints ---------------------------------------------------------------------------------


def test_loading_weights_with_a_nan_names_the_checkpoint_and_the_key(tmp_path):
    from fgr2r.run.checkpoint import load_weights

    model = torch.nn.Sequential(torch.nn.Linear(3, 2), torch.nn.Linear(2, 1))
    state = {k: v.clone() for k, v in model.state_dict().items()}
    state["1.weight"][0, 1] = float("nan")
    before = {k: v.clone() for k, v in model.state_dict().items()}
    with pytest.raises(DataError) as err:
        load_weights(model, state, tmp_path / "last.pt")
    assert str(err.value).startswith(str(tmp_path / "last.pt")) and "1.weight" in str(err.value)
    assert "nan" in str(err.value) and "(0, 1)" in str(err.value)
    assert all(torch.equal(before[k], v) for k, v in model.state_dict().items())  # nothing loaded
    state["1.weight"][0, 1] = 0.5
    load_weights(model, state, tmp_path / "last.pt")  # the same weights, finite: loaded
    assert model.state_dict()["1.weight"][0, 1] == 0.5


def test_load_checkpoint_refuses_nan_weights(tmp_path):
    from fgr2r.run.checkpoint import load_checkpoint, save_checkpoint

    path = save_checkpoint(tmp_path / "m.pt", model={"w": torch.tensor([1.0, float("inf")])}, config={})
    with pytest.raises(DataError, match="field 'model.w': holds inf"):
        load_checkpoint(path)


# --- the first loss of a run ---------------------------------------------------------------------


def test_a_non_finite_first_loss_stops_the_run_in_one_line():
    from fgr2r.train.trainer import check_losses

    check_losses({"action": 0.7, "shift": 0.1}, 1)
    with pytest.raises(DataError, match="iteration 1: field 'train/loss/shift': the loss is nan"):
        check_losses({"action": 0.7, "shift": float("nan")}, 1)


# --- trajectories ------------------------------------------------------------------------------


@pytest.mark.parametrize("heading, field", [("nan", "heading"), ("inf", "heading"), ("elevation", "elevation")])
def test_a_trajectory_with_a_non_finite_heading_or_elevation_is_refused(heading, field):
    from fgr2r.eval.score import parse_trajectories

    step = [["vp0", 0.0, 0.0], ["vp1", float(heading) if heading != "elevation" else 0.0,
                                float("nan") if heading == "elevation" else 0.0]]
    with pytest.raises(DataError, match=f"t.json: item 7_0: field 'trajectory': step 1 has a {field} that is not a finite number"):
        parse_trajectories([{"instr_id": "7_0", "trajectory": step}], "t.json")
    assert parse_trajectories([{"instr_id": "7_0", "trajectory": [["vp0", 0.0, 0.0], "vp1"]}], "t.json") == \
        {"7_0": ["vp0", "vp1"]}
