"""Which sub-instructions and sub-paths an evaluation reads (diagnostics of the pointer): the
released ones, another FGR2R-format file per split (e.g. the aligner's sub-paths), or the
released ones merged by the training rule."""

import json

import pytest
from omegaconf import OmegaConf
from worlds import grid_world

from fgr2r.data.graph import NavGraph
from fgr2r.errors import DataError
from fgr2r.run.experiment import load_eval_episodes

SPLIT = "val_unseen"


def _item(cells, chunk_view):
    return {"scan": "grid", "path_id": 7, "path": [cells[(0, c)] for c in range(3)], "heading": 0.0,
            "distance": 2.0, "instructions": ["Walk ahead. Turn left. Walk on and stop."],
            "new_instructions": repr([[["walk", "ahead"], ["turn", "left"], ["walk", "on", "and", "stop"]]]),
            "chunk_view": [chunk_view]}


@pytest.fixture
def world(tmp_path):
    root = tmp_path / "data"
    cells = grid_world(root)
    (root / "FGR2R").mkdir()
    # released: "turn left" stands at (0,1), a one-viewpoint sub-path
    (root / "FGR2R" / f"FGR2R_{SPLIT}.json").write_text(json.dumps([_item(cells, [[1, 2], [2, 2], [2, 3]])]))
    other = tmp_path / "aligned"
    other.mkdir()
    (other / f"FGR2R_{SPLIT}.json").write_text(json.dumps([_item(cells, [[1, 1], [1, 2], [2, 3]])]))
    return root, other, NavGraph.load(root, cache=False)


def _cfg(root, **data):
    return OmegaConf.create({"subinstr": True, "data": {"root": str(root), "official_ids": True,
                                                        "max_eval_episodes": None, **data}})


def test_the_released_sub_paths_by_default(world):
    root, _, graph = world
    (ep,) = load_eval_episodes(_cfg(root), SPLIT, graph)
    assert ep.sub_paths == ((0, 1), (1, 1), (1, 2))


def test_another_folder_s_file_replaces_the_released_sub_paths(world):
    root, other, graph = world
    (ep,) = load_eval_episodes(_cfg(root, eval_subinstr_dir=str(other)), SPLIT, graph)
    assert ep.sub_paths == ((0, 0), (0, 1), (1, 2))


def test_merging_by_the_training_rule_joins_the_one_viewpoint_sub_instruction_to_the_next(world):
    root, _, graph = world
    (ep,) = load_eval_episodes(_cfg(root, merge_eval_single_viewpoint=True), SPLIT, graph)
    assert ep.sub_paths == ((0, 1), (1, 2))
    assert ep.sub_instructions == (("walk", "ahead"), ("turn", "left", "walk", "on", "and", "stop"))


def test_a_folder_without_the_split_s_file_names_the_file_and_the_option(world, tmp_path):
    root, _, graph = world
    with pytest.raises(DataError, match="data.eval_subinstr_dir") as err:
        load_eval_episodes(_cfg(root, eval_subinstr_dir=str(tmp_path / "nowhere")), SPLIT, graph)
    assert f"FGR2R_{SPLIT}.json" in str(err.value)
