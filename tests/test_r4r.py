"""R4R generation: the published joining rule, checked against a brute force over pairs."""

import json

import networkx as nx
import pytest

from fgr2r import r4r as r4r_cli
from fgr2r import score as score_cli
from fgr2r.data.episodes import load_episodes
from fgr2r.data.graph import NavGraph
from fgr2r.data.r4r import generate_r4r
from worlds import write_connectivity


@pytest.fixture()
def world(tmp_path):
    # a line 0..5, 2 m apart, plus a spur 6 off node 3
    pos = [(2 * k, 0, 0) for k in range(6)] + [(6, 2.5, 0)]
    vps = write_connectivity(tmp_path, "s", pos, [(k, k + 1) for k in range(5)] + [(3, 6)])
    items = [
        {"scan": "s", "path_id": 10, "path": vps[0:3], "heading": 0.1, "distance": 4.0, "instructions": ["a", "b", "c"]},
        {"scan": "s", "path_id": 11, "path": vps[3:6], "heading": 0.2, "distance": 4.0, "instructions": ["d", "e", "f"]},
        {"scan": "s", "path_id": 12, "path": [vps[6], vps[3]], "heading": 0.3, "distance": 2.5, "instructions": ["g", "h", "i"]},
    ]
    (tmp_path / "R2R").mkdir()
    (tmp_path / "R2R" / "R2R_val_unseen.json").write_text(json.dumps(items))
    return tmp_path, NavGraph.load(tmp_path, ["s"]), items, vps


def test_joins_exactly_the_pairs_within_three_metres(world):
    _, g, items, vps = world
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


def test_cli_writes_r4r_that_loads_with_nine_instructions_and_scores(world, capsys):
    root, g, _, _ = world
    assert r4r_cli.main(["--split", "val_unseen", "--data-dir", str(root)]) == 0
    episodes = load_episodes("r4r", "val_unseen", root, g)
    assert {e.instr_id.split("_")[1] for e in episodes} == {str(k) for k in range(9)}
    traj = root / "t.json"
    traj.write_text(json.dumps([{"instr_id": e.instr_id, "trajectory": [[v, 0, 0] for v in e.path]} for e in episodes]))
    assert score_cli.main([str(traj), "--split", "val_unseen", "--data-dir", str(root), "--dataset", "r4r", "--json"]) == 0
    assert json.loads(capsys.readouterr().out.strip().splitlines()[-1])["ndtw"] == 1.0
