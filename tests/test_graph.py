"""The navigation graph: edges, weights and shortest paths as the official ``load_nav_graphs``."""

import json

import networkx as nx
import numpy as np
import pytest

from fgr2r.data.graph import NavGraph
from fgr2r.errors import DataError
from worlds import grid_world, write_connectivity


@pytest.mark.realdata
def test_real_graph_has_every_included_viewpoint_and_the_official_edge_count(real_graph):
    assert len(real_graph.scans) == 90
    assert len(real_graph) == 10567
    assert int((real_graph.neighbours >= 0).sum()) // 2 == 21468


@pytest.mark.realdata
def test_edge_weight_is_the_euclidean_distance_of_the_pose_translations(real_root, real_graph):
    scan = "2azQ1b91cZZ"
    items = {it["image_id"]: it for it in json.loads((real_root / "connectivity" / f"{scan}_connectivity.json").read_text())}
    for i in real_graph.scan_viewpoints(scan)[:40]:
        for j in real_graph.neighbours[i][real_graph.neighbours[i] >= 0]:
            p, q = items[real_graph.viewpoints[i]]["pose"], items[real_graph.viewpoints[j]]["pose"]
            expected = ((p[3] - q[3]) ** 2 + (p[7] - q[7]) ** 2 + (p[11] - q[11]) ** 2) ** 0.5
            assert real_graph.edge_length(i, j) == pytest.approx(expected, rel=1e-12)


@pytest.mark.realdata
def test_all_pairs_distances_equal_networkx_dijkstra(real_graph):
    scan = "2azQ1b91cZZ"
    g = real_graph.to_networkx(scan)
    reference = dict(nx.all_pairs_dijkstra_path_length(g))
    ids = real_graph.scan_viewpoints(scan)
    for a in ids[::7]:
        for b in ids[::5]:
            va, vb = real_graph.viewpoints[a], real_graph.viewpoints[b]
            assert real_graph.distance(a, b) == pytest.approx(reference[va][vb], rel=1e-12, abs=1e-12)


@pytest.mark.realdata
def test_next_hop_starts_a_shortest_path(real_graph):
    ids = real_graph.scan_viewpoints("QUCTc6BB5sX")
    a = np.repeat(ids, len(ids))
    b = np.tile(ids, len(ids))
    reachable = np.isfinite(real_graph.distance(a, b)) & (a != b)
    a, b = a[reachable], b[reachable]
    nxt = real_graph.next_hop(a, b)
    assert real_graph.are_adjacent(a, nxt).all()
    via = real_graph.edge_length(a, nxt) + real_graph.distance(nxt, b)
    np.testing.assert_allclose(via, real_graph.distance(a, b), rtol=1e-9)


def test_grid_distances_and_shortest_path(tmp_path):
    cells = grid_world(tmp_path, rows=3, cols=4, spacing=1.5)
    g = NavGraph.load(tmp_path, ["grid"])
    a, b = g.index("grid", cells[(0, 0)]), g.index("grid", cells[(2, 3)])
    assert g.distance(a, b) == pytest.approx(1.5 * 5)
    path = g.shortest_path(a, b)
    assert len(path) == 6 and path[0] == a and path[-1] == b
    assert g.are_adjacent(path[:-1], path[1:]).all()


def test_excluded_viewpoints_and_their_edges_are_dropped(tmp_path):
    write_connectivity(tmp_path, "s", [(0, 0, 0), (1, 0, 0), (2, 0, 0)], [(0, 1), (1, 2)],
                       included=[True, False, True])
    g = NavGraph.load(tmp_path, ["s"])
    assert g.viewpoints == ["svp00", "svp02"]
    assert np.isinf(g.distance(0, 1)) and (g.neighbours < 0).all()


def test_heading_is_clockwise_from_plus_y(tmp_path):
    write_connectivity(tmp_path, "s", [(0, 0, 0), (1, 0, 0), (0, 1, 0), (0, 0, 1)], [(0, 1), (0, 2)])
    g = NavGraph.load(tmp_path, ["s"])
    assert g.heading(0, 1) == pytest.approx(np.pi / 2)  # +x is east: 90 degrees clockwise
    assert g.heading(0, 2) == pytest.approx(0.0)
    assert g.elevation(0, 3) == pytest.approx(np.pi / 2)


def test_cached_all_pairs_are_reused_and_identical(tmp_path, monkeypatch):
    monkeypatch.setenv("FGR2R_CACHE", str(tmp_path / "cache"))
    grid_world(tmp_path)
    first = NavGraph.load(tmp_path, ["grid"])
    cached = list((tmp_path / "cache").glob("navgraph_*.npz"))
    assert len(cached) == 1
    second = NavGraph.load(tmp_path, ["grid"])
    np.testing.assert_array_equal(first.dist_flat, second.dist_flat)
    np.testing.assert_array_equal(first.next_slot_flat, second.next_slot_flat)


def test_unknown_scan_and_viewpoint_are_clear_errors(tmp_path):
    grid_world(tmp_path)
    with pytest.raises(DataError, match="unknown scan 'nope'.*no connectivity file"):
        NavGraph.load(tmp_path, ["nope"])
    g = NavGraph.load(tmp_path, ["grid"])
    with pytest.raises(DataError, match="unknown viewpoint 'xyz' in scan 'grid'"):
        g.index("grid", "xyz")
    with pytest.raises(DataError, match="unknown scan 'other'"):
        g.index("other", "xyz")


def test_malformed_connectivity_names_the_file_and_field(tmp_path):
    conn = tmp_path / "connectivity"
    conn.mkdir()
    (conn / "bad_connectivity.json").write_text("[{\"image_id\": \"a\",")
    with pytest.raises(DataError, match="bad_connectivity.json: malformed JSON"):
        NavGraph.load(tmp_path, ["bad"])
    (conn / "bad_connectivity.json").write_text(json.dumps([{"image_id": "a", "pose": [0] * 16, "included": True}]))
    with pytest.raises(DataError, match="bad_connectivity.json: item 0: field 'unobstructed': missing key"):
        NavGraph.load(tmp_path, ["bad"])


def test_asymmetric_unobstructed_is_refused(tmp_path):
    names = write_connectivity(tmp_path, "s", [(0, 0, 0), (1, 0, 0)], [(0, 1)])
    path = tmp_path / "connectivity" / "s_connectivity.json"
    items = json.loads(path.read_text())
    items[1]["unobstructed"] = [False, False]
    path.write_text(json.dumps(items))
    with pytest.raises(DataError, match=f"item {names[0]}: field 'unobstructed': not symmetric"):
        NavGraph.load(tmp_path, ["s"])


def test_a_file_parsed_before_in_this_process_is_parsed_again_only_once_it_is_written(tmp_path, monkeypatch):
    import fgr2r.data.graph as graph_module

    grid_world(tmp_path, rows=1, cols=2)
    file = tmp_path / "connectivity" / "grid_connectivity.json"
    parsed = []
    real = graph_module.read_json
    monkeypatch.setattr(graph_module, "read_json", lambda path, **k: parsed.append(path) or real(path, **k))
    first = graph_module.read_connectivity(file, "grid")
    again = graph_module.read_connectivity(file, "grid")
    assert len(parsed) == 1 and again.viewpoints == first.viewpoints and again.viewpoints is not first.viewpoints
    with pytest.raises(ValueError, match="read-only"):
        again.adjacency[0, 1] = False  # shared arrays: nobody changes another's graph
    file.write_text(file.read_text())  # the same content, written again
    graph_module.read_connectivity(file, "grid")
    assert len(parsed) == 2
