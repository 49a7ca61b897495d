"""FGR4R: R4R joins of FGR2R items, both connector rules, on hand-built paths whose joined
sub-paths are written out here."""

import json

import pytest
from worlds import write_connectivity

from fgr2r import r4r as r4r_cli
from fgr2r.data.episodes import load_episodes
from fgr2r.data.fgr4r import describes_stopping, generate_fgr4r
from fgr2r.data.graph import NavGraph

# A corridor v0..v7 along +y, 1 m apart, and a branch x, y to the right (+x) of v3.
POSITIONS = [(0, k, 0) for k in range(8)] + [(1, 3, 0), (2, 3, 0)]
EDGES = [(k, k + 1) for k in range(7)] + [(3, 8), (8, 9)]


@pytest.fixture()
def world(tmp_path):
    v = write_connectivity(tmp_path, "s", POSITIONS, EDGES)
    x, y = v[8], v[9]
    items = [
        # the first path of every join below: it ends at v3, facing +y
        {"scan": "s", "path_id": 1, "path": v[0:4], "heading": 0.0, "distance": 3.0,
         "instructions": ["Walk forward to the sofa and stop there.", "Go to the sofa, turn left."],
         "new_instructions": str([[["walk", "forward", "to", "the", "sofa"], ["and", "stop", "there"]],
                                  [["go", "to", "the", "sofa"], ["turn", "left"]]]),
         "chunk_view": [[[1, 4], [4, 4]], [[1, 3], [3, 4]]]},
        # starts at v3: a connector of zero viewpoints
        {"scan": "s", "path_id": 2, "path": v[3:6], "heading": 0.0, "distance": 2.0,
         "instructions": ["Walk ahead. Wait by the door."],
         "new_instructions": str([[["walk", "ahead"], ["wait", "by", "the", "door"]]]),
         "chunk_view": [[[1, 3], [3, 3]]]},
        # starts at x, 1 m to the right of v3: one connector viewpoint
        {"scan": "s", "path_id": 3, "path": [x, y], "heading": 1.5, "distance": 1.0,
         "instructions": ["Go to the window."],
         "new_instructions": str([[["go", "to", "the", "window"]]]),
         "chunk_view": [[[1, 2]]]},
        # starts at v6, 3 m up the corridor: three connector viewpoints (v4, v5, v6)
        {"scan": "s", "path_id": 4, "path": v[6:8], "heading": 3.1, "distance": 1.0,
         "instructions": ["Turn around, walk to the bed."],
         "new_instructions": str([[["turn", "around"], ["walk", "to", "the", "bed"]]]),
         "chunk_view": [[[1, 1], [1, 2]]]},
    ]
    (tmp_path / "FGR2R").mkdir()
    (tmp_path / "FGR2R" / "FGR2R_val_unseen.json").write_text(json.dumps(items))
    return tmp_path, NavGraph.load(tmp_path, ["s"]), items, v


def _join(items, graph, rule, first, second):
    out, stats = generate_fgr4r(items, graph, rule)
    (item,) = [o for o in out if (o["first_path_id"], o["second_path_id"]) == (first, second)]
    return item, stats


def _subs(item):
    import ast

    return [[" ".join(w) for w in instr] for instr in ast.literal_eval(item["new_instructions"])]


def test_paper_rule_gives_the_connector_to_the_second_s_first_sub_instruction(world):
    _, g, items, v = world
    coincident, _ = _join(items, g, "paper", 1, 2)
    assert coincident["path"] == v[0:6] and coincident["connector_view"] == [4, 4]
    assert coincident["chunk_view"] == [[[1, 4], [4, 4], [4, 6], [6, 6]], [[1, 3], [3, 4], [4, 6], [6, 6]]]
    one, _ = _join(items, g, "paper", 1, 3)
    assert one["path"] == v[0:4] + v[8:10] and one["connector_view"] == [4, 5]
    assert one["chunk_view"] == [[[1, 4], [4, 4], [4, 6]], [[1, 3], [3, 4], [4, 6]]]
    several, _ = _join(items, g, "paper", 1, 4)
    assert several["path"] == v[0:8] and several["connector_view"] == [4, 7]
    assert several["chunk_view"] == [[[1, 4], [4, 4], [4, 7], [7, 8]], [[1, 3], [3, 4], [4, 7], [7, 8]]]
    assert _subs(several)[0] == ["walk forward to the sofa", "and stop there", "turn around", "walk to the bed"]
    assert several["instructions"][0] == "Walk forward to the sofa and stop there." + "Turn around, walk to the bed."


def test_proposed_rule_drops_the_stop_and_gives_the_connector_its_own_sub_instruction(world):
    _, g, items, _ = world
    coincident, _ = _join(items, g, "proposed", 1, 2)  # no connector edge: nothing to describe
    assert coincident["chunk_view"] == [[[1, 4], [4, 6], [6, 6]], [[1, 3], [3, 4], [4, 6], [6, 6]]]
    assert _subs(coincident)[0] == ["walk forward to the sofa", "walk ahead", "wait by the door"]
    assert coincident["instructions"][0] == "walk forward to the sofa Walk ahead. Wait by the door."
    one, _ = _join(items, g, "proposed", 1, 3)  # x is to the right of the heading on arrival at v3
    assert one["chunk_view"] == [[[1, 4], [4, 5], [5, 6]], [[1, 3], [3, 4], [4, 5], [5, 6]]]
    assert _subs(one)[0] == ["walk forward to the sofa", "turn right and walk 1 meter", "go to the window"]
    assert one["instructions"][0] == "walk forward to the sofa turn right and walk 1 meter. Go to the window."
    # the second instruction ends with a turn, not a stop: kept, text untouched
    assert _subs(one)[1] == ["go to the sofa", "turn left", "turn right and walk 1 meter", "go to the window"]
    assert one["instructions"][1] == "Go to the sofa, turn left. turn right and walk 1 meter. Go to the window."
    several, _ = _join(items, g, "proposed", 1, 4)
    assert several["chunk_view"] == [[[1, 4], [4, 7], [7, 7], [7, 8]], [[1, 3], [3, 4], [4, 7], [7, 7], [7, 8]]]
    assert _subs(several)[0] == ["walk forward to the sofa", "walk forward 3 meters", "turn around", "walk to the bed"]
    assert several["instructions"][0] == "walk forward to the sofa walk forward 3 meters. Turn around, walk to the bed."


def test_a_dropped_stop_with_its_own_viewpoints_hands_them_to_the_sub_instruction_before(world):
    _, g, items, _ = world
    items[0]["chunk_view"][0] = [[1, 3], [3, 4]]  # "and stop there" now covers v2 -> v3
    one, _ = _join(items, g, "proposed", 1, 3)
    assert one["chunk_view"][0] == [[1, 4], [4, 5], [5, 6]]


def test_counts_of_each_rule(world):
    _, g, items, _ = world
    out, paper = generate_fgr4r(items, g, "paper")
    _, proposed = generate_fgr4r(items, g, "proposed")
    connector_edges = {(o["first_path_id"], o["second_path_id"]): o["connector_view"][1] - o["connector_view"][0]
                       for o in out}
    n_instr = {1: 2, 2: 1, 3: 1, 4: 1}
    assert paper.paths == len(out) and paper.instructions == sum(n_instr[a] * n_instr[b] for a, b in connector_edges)
    with_edges = sum(n_instr[a] * n_instr[b] for (a, b), c in connector_edges.items() if c > 0)
    assert paper.connectors_assigned == with_edges == proposed.connector_sub_instructions
    # instructions whose final sub-instruction stops and is not their only one: path 1's first
    # ("and stop there"), path 2's ("wait by the door"); paths 3 and 4 end with movement
    stops = {1: 1, 2: 1, 3: 0, 4: 0}
    assert proposed.stops_dropped == sum(stops[a] * n_instr[b] for a, b in connector_edges)


@pytest.mark.parametrize("words,stops", [
    ("stop at the door", True), ("and wait there", True), ("and then stand by the bed", True),
    ("turn left and wait near the couch", False), ("walk past the table and stop", False),
    ("go to the end of the hall", False), ("and", False),
])
def test_describes_stopping_reads_the_first_word_after_the_connectives(words, stops):
    assert describes_stopping(words.split()) is stops


def test_cli_writes_fgr4r_that_the_loader_reads_with_r4r_instr_ids(world, capsys):
    root, g, _, _ = world
    assert r4r_cli.main(["--split", "val_unseen", "--data-dir", str(root), "--fine-grained", "--rule", "proposed",
                         "--stats-json"]) == 0
    stats = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    file = root / "FGR4R" / "FGR4R_val_unseen_proposed.json"
    episodes = load_episodes("fgr4r", "val_unseen", root, g, file=file)
    assert len(episodes) == stats["instructions"] and all(e.has_sub_instructions for e in episodes)
    items = json.loads(file.read_text())
    assert [e.instr_id for e in episodes] == [f"{o['path_id']}_{k}" for o in items for k in range(len(o["instructions"]))]
    (joined,) = [o for o in items if (o["first_path_id"], o["second_path_id"]) == (1, 3)]
    by_id = {e.instr_id: e for e in episodes}
    # instruction 3i + j of a 2 x 1 join is 1i + j: the first path's second instruction is k = 1
    assert by_id[f"{joined['path_id']}_1"].sub_paths == ((0, 2), (2, 3), (3, 4), (4, 5))


def test_an_fgr2r_item_without_sub_paths_is_one_error_line(world, capsys):
    root, _, items, _ = world
    del items[2]["chunk_view"]
    (root / "FGR2R" / "FGR2R_val_unseen.json").write_text(json.dumps(items))
    assert r4r_cli.main(["--split", "val_unseen", "--data-dir", str(root), "--fine-grained"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: ") and "item 3" in err and "field 'chunk_view'" in err and "\n" not in err


def test_with_a_speaker_the_connector_sub_instruction_is_its_greedy_description(tmp_path):
    import ast

    from fgr2r.data.fgr4r import arrival_heading
    from fgr2r.data.synthetic import synthetic_data_root
    from fgr2r.models.speaker import path_inputs
    from fgr2r.run.config import compose
    from fgr2r.train.speaker import load_speaker, speaker_world, train_speaker

    over = ["data.source=synthetic", f"run_dir={tmp_path / 'spk'}", "iterations=2", "batch_size=8", "eval_every=2",
            "progress=false", "tensorboard=false", "features=random", "features.dim=8", "max_eval_paths=4",
            "speaker.hidden=16", "speaker.word_embedding=8", "speaker.angle_repeat=2", "speaker.max_decode=6",
            # packed: a connector's description is then its own, whatever is described beside it
            "speaker.padding=packed"]
    train_speaker(compose(over, config_name="speaker"), over, log=lambda *a: None)
    ckpt = tmp_path / "spk" / "checkpoints" / "last.pt"
    root = synthetic_data_root(seed=0)
    out = tmp_path / "fgr4r.json"
    assert r4r_cli.main(["--split", "val_seen", "--data-dir", str(root), "--fine-grained", "--rule", "proposed",
                         "--speaker", str(ckpt), "-o", str(out)]) == 0
    loaded = load_speaker(ckpt)
    _, graph, env, features = speaker_world(loaded, str(root), "cpu", log=lambda *a: None)
    source = {i["path_id"]: i for i in json.loads((root / "FGR2R" / "FGR2R_val_seen.json").read_text())}
    checked = 0
    for item in json.loads(out.read_text()):
        g, s = item["connector_view"]
        if g == s:
            continue
        first = source[item["first_path_id"]]
        heading = arrival_heading(graph, first["scan"], first["path"], first["heading"])
        path = graph.indices(item["scan"], item["path"][g - 1:s])
        (words,) = loaded.speaker.generate(path_inputs(env, [path], [heading]), features)
        expected = [w for w in words if any(c.isalnum() for c in w)]
        for subs, views in zip(ast.literal_eval(item["new_instructions"]), item["chunk_view"]):
            assert subs[views.index([g, s])] == expected
        checked += 1
    assert checked > 0


@pytest.fixture()
def corner(tmp_path):
    """a -> b runs along +x (arrival heading pi/2) from a start facing +y (heading 0); the
    connector b -> c goes straight on along +x; the second path c -> d too."""
    a, b, c, d = write_connectivity(tmp_path, "k", [(0, 0, 0), (1, 0, 0), (2, 0, 0), (3, 0, 0)], [(0, 1), (1, 2), (2, 3)])
    items = [
        {"scan": "k", "path_id": 1, "path": [a, b], "heading": 0.0, "distance": 1.0,
         "instructions": ["Go to the lamp."], "new_instructions": str([[["go", "to", "the", "lamp"]]]),
         "chunk_view": [[[1, 2]]]},
        {"scan": "k", "path_id": 2, "path": [a, b], "heading": 0.0, "distance": 1.0,
         "instructions": ["Stop."], "new_instructions": str([[["stop"]]]), "chunk_view": [[[1, 2]]]},
        {"scan": "k", "path_id": 3, "path": [c, d], "heading": 1.57, "distance": 1.0,
         "instructions": ["Enter the hall."], "new_instructions": str([[["enter", "the", "hall"]]]),
         "chunk_view": [[[1, 2]]]},
    ]
    return NavGraph.load(tmp_path, ["k"]), items


def test_the_connector_is_described_from_the_heading_on_arrival_not_the_start_heading(corner):
    g, items = corner
    item, _ = _join(items, g, "proposed", 1, 3)
    # on arrival at b the agent faces +x, and the connector goes on along +x: straight ahead
    # (from the start heading, +y, it would be a right turn)
    assert _subs(item)[0] == ["go to the lamp", "walk forward 1 meter", "enter the hall"]
    assert item["instructions"][0] == "Go to the lamp. walk forward 1 meter. Enter the hall."


def test_the_proposed_rule_keeps_a_stop_that_is_the_instruction_s_only_sub_instruction(corner):
    g, items = corner
    item, stats = _join(items, g, "proposed", 2, 3)
    assert _subs(item)[0] == ["stop", "walk forward 1 meter", "enter the hall"]
    assert item["chunk_view"][0] == [[1, 2], [2, 3], [3, 4]]
    assert stats.stops_dropped == 0  # a lone stop is never dropped (nor is "go to the lamp": no stop)
