"""Episodes: R2R / FGR2R loading, the paper's merge rule, and clear errors on bad input."""

import json

import pytest

from fgr2r.data.episodes import (Episode, load_fgr2r, load_r2r, merge_single_viewpoint_sub_paths,
                                 parse_items, to_chunk_view)
from fgr2r.data.graph import NavGraph
from fgr2r.errors import DataError
from worlds import write_connectivity


@pytest.mark.realdata
@pytest.mark.parametrize("split,count", [("train", 14039), ("val_seen", 1021), ("val_unseen", 2349), ("test", 4173)])
def test_r2r_has_one_episode_per_instruction(real_root, real_graph, split, count):
    episodes = load_r2r(split, real_root, real_graph)
    assert len(episodes) == count
    assert len({e.instr_id for e in episodes}) == count
    first = json.loads((real_root / "R2R" / f"R2R_{split}.json").read_text())[0]
    assert episodes[0].instr_id == f"{first['path_id']}_0" and episodes[0].path == tuple(first["path"])


@pytest.mark.realdata
def test_test_split_has_only_the_start(real_root, real_graph):
    episodes = load_r2r("test", real_root, real_graph)
    assert all(len(e.path) == 1 and e.goal is None for e in episodes)


@pytest.mark.realdata
def test_fgr2r_instruction_without_annotation_stays_a_plain_episode(real_root, real_graph):
    episodes = [e for e in load_fgr2r("val_seen", real_root, real_graph) if e.path_id == 757]
    assert [e.instr_id for e in episodes] == ["757_0", "757_1", "757_2", "757_3"]
    assert [e.has_sub_instructions for e in episodes] == [True, True, True, False]
    kept = load_fgr2r("val_seen", real_root, real_graph, require_fine_grained=True)
    assert len(kept) == 1020


@pytest.mark.realdata
def test_fgr2r_sub_paths_round_trip_to_the_released_chunk_view(real_root, real_graph):
    items = {i["path_id"]: i for i in json.loads((real_root / "FGR2R" / "FGR2R_val_unseen.json").read_text())}
    for e in load_fgr2r("val_unseen", real_root, real_graph)[:300]:
        k = int(e.instr_id.split("_")[1])
        assert to_chunk_view(e.sub_paths) == items[e.path_id]["chunk_view"][k]
        assert len(e.sub_instructions) == len(e.sub_paths)


@pytest.mark.realdata
def test_merged_training_sub_paths_have_no_single_viewpoint_and_still_cover_the_path(real_root, real_graph):
    for e in load_fgr2r("val_unseen", real_root, real_graph, merge_single_viewpoint=True):
        assert all(s < t for s, t in e.sub_paths)
        assert e.sub_paths[0][0] == 0 and e.sub_paths[-1][1] == len(e.path) - 1
        assert all(a[1] == b[0] for a, b in zip(e.sub_paths, e.sub_paths[1:]))


def _ep(words, paths):
    return Episode("1_0", 1, "s", tuple("abcdef"), 0.0, "x", sub_instructions=tuple(tuple(w) for w in words),
                   sub_paths=tuple(paths))


def test_single_viewpoint_sub_instruction_merges_into_the_next():
    e = merge_single_viewpoint_sub_paths(_ep([["a"], ["turn", "left"], ["go"]], [(0, 2), (2, 2), (2, 4)]))
    assert e.sub_paths == ((0, 2), (2, 4))
    assert e.sub_instructions == (("a",), ("turn", "left", "go"))


def test_last_single_viewpoint_sub_instruction_merges_into_the_previous():
    e = merge_single_viewpoint_sub_paths(_ep([["go"], ["walk"], ["stop"]], [(0, 2), (2, 4), (4, 4)]))
    assert e.sub_paths == ((0, 2), (2, 4))
    assert e.sub_instructions == (("go",), ("walk", "stop"))


def test_consecutive_single_viewpoints_all_merge_forward():
    e = merge_single_viewpoint_sub_paths(_ep([["a"], ["b"], ["c"], ["d"]], [(0, 0), (0, 0), (0, 3), (3, 3)]))
    assert e.sub_paths == ((0, 3),)
    assert e.sub_instructions == (("a", "b", "c", "d"),)


# ------------------------------------------------------------------------------------ bad input
@pytest.fixture()
def line_world(tmp_path):
    vps = write_connectivity(tmp_path, "s", [(0, 0, 0), (2, 0, 0), (4, 0, 0), (9, 9, 0)], [(0, 1), (1, 2)])
    return tmp_path, NavGraph.load(tmp_path, ["s"]), vps


def _item(vps, **over):
    item = {"scan": "s", "path_id": 7, "path": vps[:3], "heading": 0.5, "distance": 4.0,
            "instructions": ["go forward and stop."],
            "new_instructions": str([[["go", "forward"], ["and", "stop"]]]), "chunk_view": [[[1, 2], [2, 3]]]}
    item.update(over)
    return item


def _write(root, items, name="FGR2R_val_seen.json"):
    (root / "FGR2R").mkdir(exist_ok=True)
    (root / "FGR2R" / name).write_text(json.dumps(items) if not isinstance(items, str) else items)


def test_a_valid_fine_grained_item_loads(line_world):
    root, g, vps = line_world
    _write(root, [_item(vps)])
    (e,) = load_fgr2r("val_seen", root, g)
    assert e.sub_instructions == (("go", "forward"), ("and", "stop")) and e.sub_paths == ((0, 1), (1, 2))


@pytest.mark.parametrize("over,message", [
    ({"scan": "zz"}, "item 7: field 'scan': unknown scan 'zz'"),
    ({"path": ["svp00", "nope"]}, "item 7: field 'path': viewpoint 'nope'"),
    ({"path": ["svp00", "svp02"]}, "item 7: field 'path': viewpoints svp00 and svp02 .* not adjacent"),
    ({"instructions": ["  "]}, "item 7: field 'instructions': instruction 0 is empty"),
    ({"chunk_view": [[[1, 2], [2, 4]]]}, "item 7.*: field 'chunk_view': sub-path 1 \\[2, 4\\] is out of range"),
    ({"chunk_view": [[[1, 2], [3, 3]]]}, "item 7.*: field 'chunk_view': sub-paths 0 and 1 .* do not share"),
    ({"chunk_view": [[[1, 2], [2, 2]]]}, "item 7.*: field 'chunk_view': .* do not cover the path"),
    ({"chunk_view": [[[1, 3]]]}, "item 7.*: field 'chunk_view': instruction 0 has 2 sub-instructions but 1"),
    ({"new_instructions": "[[['go'"}, "item 7: field 'new_instructions': not a Python literal"),
    ({"new_instructions": "__import__('os')"}, "item 7: field 'new_instructions': not a Python literal"),
])
def test_bad_items_name_the_file_item_and_field(line_world, over, message):
    root, g, vps = line_world
    _write(root, [_item(vps, **over)])
    with pytest.raises(DataError, match="FGR2R_val_seen.json: " + message):
        load_fgr2r("val_seen", root, g)


def test_missing_key_is_named(line_world):
    root, g, vps = line_world
    item = _item(vps)
    del item["heading"]
    with pytest.raises(DataError, match="item 7: field 'heading': missing key"):
        parse_items([item], "f.json", g)


def test_malformed_json_names_the_file_and_line(line_world):
    root, g, _ = line_world
    _write(root, '[{"scan": "s",\n', name="FGR2R_val_unseen.json")
    with pytest.raises(DataError, match="FGR2R_val_unseen.json: malformed JSON .* line 2"):
        load_fgr2r("val_unseen", root, g)


def test_duplicate_path_id_is_refused(line_world):
    root, g, vps = line_world
    with pytest.raises(DataError, match="item 7: field 'path_id': duplicate"):
        parse_items([_item(vps), _item(vps)], "f.json", g)
