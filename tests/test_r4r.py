"""R4R generation: the published joining rule, checked against a brute force over pairs."""

import json
import math

import networkx as nx
import pytest
from worlds import r4r_line_world, write_connectivity

from fgr2r import r4r as r4r_cli
from fgr2r import score as score_cli
from fgr2r.data.episodes import load_episodes
from fgr2r.data.graph import NavGraph
from fgr2r.data.r4r import generate_r4r


@pytest.fixture()
def world(tmp_path):
    items, vps = r4r_line_world(tmp_path)  # a line 0..5 and a spur 6 off 3 (tests/worlds.py)
    return tmp_path, NavGraph.load(tmp_path, ["s"]), items, vps


def test_joins_exactly_the_pairs_within_three_metres(world):
    _, g, items, _ = world
    out = generate_r4r(items, g)
    nxg = g.to_networkx("s")
    expected = [(a["path_id"], b["path_id"]) for a in items for b in items
                if nx.dijkstra_path_length(nxg, a["path"][-1], b["path"][0]) <= 3.0]
    assert [(o["first_path_id"], o["second_path_id"]) for o in out] == expected
    assert [o["path_id"] for o in out] == list(range(len(out)))


def test_joined_path_uses_the_shortest_connector_and_concatenates_instructions(world):
    _, g, items, vps = world
    (joined,) = [o for o in generate_r4r(items, g) if (o["first_path_id"], o["second_path_id"]) == (10, 11)]
    assert joined["path"] == vps[0:6]  # 0 1 2 + connector 2->3 + 4 5
    assert joined["instructions"] == [x + y for x in "abc" for y in "def"]
    assert joined["distance"] == pytest.approx(4.0 + 2.0 + 4.0)
    assert joined["heading"] == 0.1
    assert joined["shortest_path"] == vps[0:6]


def test_cli_writes_r4r_that_loads_with_nine_instructions_and_scores_a_walk_that_stops_halfway(world, capsys):
    root, g, _, vps = world
    assert r4r_cli.main(["--split", "val_unseen", "--data-dir", str(root)]) == 0
    episodes = load_episodes("r4r", "val_unseen", root, g)
    assert {e.instr_id.split("_")[1] for e in episodes} == {str(k) for k in range(9)}
    items = {o["path_id"]: o for o in json.loads((root / "R4R" / "R4R_val_unseen.json").read_text())}
    pairs = {(o["first_path_id"], o["second_path_id"]) for o in items.values()}
    assert pairs == {(10, 11), (12, 11), (12, 12)}
    # every agent walks the first path only and stops at its goal
    first = {10: vps[0:3], 12: [vps[6], vps[3]]}
    traj = root / "t.json"
    traj.write_text(json.dumps([{"instr_id": e.instr_id, "trajectory": [[v, 0, 0] for v in
                                                                        first[items[e.path_id]["first_path_id"]]]}
                                for e in episodes]))
    assert score_cli.main([str(traj), "--split", "val_unseen", "--data-dir", str(root), "--dataset", "r4r", "--json"]) == 0
    got = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    # (10, 11): reference 0 1 2 3 4 5 (2 m apart), walk 0 1 2: DTW 2 + 4 + 6 = 12 over 6 viewpoints;
    # (12, 11): reference 6 3 4 5, walk 6 3: DTW 2 + 4 = 6 over 4;
    # (12, 12): reference 6 3 6 3 (the path joined to itself), walk 6 3: DTW 2.5 over 4, and it ends at the goal
    expected = (math.exp(-12 / (3 * 6)) + math.exp(-6 / (3 * 4)) + math.exp(-2.5 / (3 * 4))) / 3
    assert got["ndtw"] == pytest.approx(expected, abs=1e-4)
    assert got["sr"] == pytest.approx(1 / 3, abs=1e-4) and got["n"] == 27


@pytest.fixture()
def routes(tmp_path):
    # g=0 .. s=3 two ways: straight through 1, 2 (3 edges, 2.0 m) or over 4 (2 edges, 2.79 m)
    pos = [(0, 0, 0), (0.7, 0, 0), (1.4, 0, 0), (2, 0, 0), (1, 0.97, 0), (-1, 0, 0), (3, 0, 0)]
    vps = write_connectivity(tmp_path, "r", pos, [(0, 1), (1, 2), (2, 3), (0, 4), (4, 3), (5, 0), (3, 6)])
    return NavGraph.load(tmp_path, ["r"]), vps


def _item(path_id, path, distance, text):
    return {"scan": "r", "path_id": path_id, "path": path, "heading": 0.0, "distance": distance,
            "instructions": [text]}


def test_the_connector_is_the_shorter_of_two_routes_even_with_more_viewpoints(routes):
    g, v = routes
    first, second = _item(1, [v[5], v[0]], 1.0, "a"), _item(2, [v[3], v[6]], 1.0, "b")
    (joined,) = [o for o in generate_r4r([first, second], g) if (o["first_path_id"], o["second_path_id"]) == (1, 2)]
    assert joined["path"] == [v[5], v[0], v[1], v[2], v[3], v[6]]  # not v[5] v[0] v[4] v[3] v[6]
    assert joined["distance"] == pytest.approx(1.0 + 2.0 + 1.0)
    assert joined["instructions"] == ["ab"]


def test_coincident_ends_share_one_viewpoint(routes):
    g, v = routes
    first, second = _item(1, [v[5], v[0]], 1.0, "a"), _item(2, [v[0], v[4]], 1.39, "b")
    (joined,) = [o for o in generate_r4r([first, second], g) if (o["first_path_id"], o["second_path_id"]) == (1, 2)]
    assert joined["path"] == [v[5], v[0], v[4]]
    assert joined["distance"] == pytest.approx(1.0 + 0.0 + 1.39)


def test_a_path_joined_to_itself_walks_back_to_its_start(routes):
    g, v = routes
    path = _item(1, [v[0], v[1], v[2]], 1.4, "a")
    (joined,) = generate_r4r([path], g)
    assert (joined["first_path_id"], joined["second_path_id"]) == (1, 1)
    assert joined["path"] == [v[0], v[1], v[2], v[1], v[0], v[1], v[2]]
    assert joined["distance"] == pytest.approx(1.4 + 1.4 + 1.4)
    assert joined["shortest_path"] == [v[0], v[1], v[2]] and joined["shortest_path_distance"] == pytest.approx(1.4)
