"""R4R and FGR4R files carry the settings they were joined with, and a run uses a file under the
data root only when they are its own; otherwise it joins the split with its settings into the cache."""

import json

import pytest
from omegaconf import OmegaConf
from worlds import r4r_line_world

from fgr2r import r4r as r4r_cli
from fgr2r.data.graph import NavGraph
from fgr2r.data.r4r import r4r_settings
from fgr2r.run.datasets import r4r_split


@pytest.fixture()
def world(tmp_path):
    items, vps = r4r_line_world(tmp_path)  # a line 0..5 and a spur 6 off 3 (tests/worlds.py)
    return tmp_path, NavGraph.load(tmp_path, ["s"])


def _cfg(root, threshold=3.0, subinstr=False):
    return OmegaConf.create({"data": {"root": str(root)}, "subinstr": subinstr,
                             "dataset": {"rule": "paper", "speaker": None, "distance_threshold": threshold}})


def test_every_written_item_carries_the_threshold_and_version(world):
    root, _ = world
    assert r4r_cli.main(["--split", "val_unseen", "--data-dir", str(root), "--distance-threshold", "2"]) == 0
    items = json.loads((root / "R4R" / "R4R_val_unseen.json").read_text())
    assert len(items) == 2 and all(it["r4r_settings"] == r4r_settings(2.0) for it in items)
    assert r4r_settings(2.0)["distance_threshold"] == 2.0 and r4r_settings(2.0)["kind"] == "r4r"


def test_a_file_of_another_threshold_is_not_used_the_run_joins_its_own(world):
    root, graph = world
    assert r4r_cli.main(["--split", "val_unseen", "--data-dir", str(root), "--distance-threshold", "2"]) == 0
    present = root / "R4R" / "R4R_val_unseen.json"
    lines = []
    used = r4r_split(_cfg(root, 3.0), "val_unseen", graph, log=lines.append)
    assert used != present and len(json.loads(used.read_text())) == 3  # the 3 m joins
    assert lines[0].startswith(f"{present}: distance_threshold=2.0, not this run's")
    assert r4r_split(_cfg(root, 2.0), "val_unseen", graph, log=lines.append) == present  # its own settings


def test_a_file_without_settings_is_taken_as_the_released_r4r_only_at_three_metres(world):
    root, graph = world
    present = root / "R4R" / "R4R_val_unseen.json"
    present.parent.mkdir()
    released = [{k: v for k, v in it.items() if k != "r4r_settings"}
                for it in json.loads(r4r_split(_cfg(root, 3.0), "val_unseen", graph, log=print).read_text())]
    present.write_text(json.dumps(released))
    assert r4r_split(_cfg(root, 3.0), "val_unseen", graph, log=print) == present
    lines = []
    assert r4r_split(_cfg(root, 2.0), "val_unseen", graph, log=lines.append) != present
    assert "no recorded settings" in lines[0]


def test_an_fgr4r_file_of_an_older_version_is_not_used(tmp_path):
    import shutil

    from fgr2r.data.synthetic import synthetic_data_root

    root = tmp_path / "data"
    shutil.copytree(synthetic_data_root(seed=0), root)
    assert r4r_cli.main(["--split", "val_seen", "--data-dir", str(root), "--fine-grained"]) == 0
    present = root / "FGR4R" / "FGR4R_val_seen.json"
    items = json.loads(present.read_text())
    graph = NavGraph.load(root, sorted({it["scan"] for it in items}))
    assert r4r_split(_cfg(root, 3.0, True), "val_seen", graph, log=print) == present
    for it in items:
        it["r4r_settings"]["version"] -= 1
    present.write_text(json.dumps(items))
    lines = []
    assert r4r_split(_cfg(root, 3.0, True), "val_seen", graph, log=lines.append) != present
    assert "version=" in lines[0] and "not this run's" in lines[0]
