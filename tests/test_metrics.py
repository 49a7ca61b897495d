"""Metrics: the reference doctests on a 3x4 grid graph, the 3 m conventions, and the official
figures on R2R val unseen (from the official evaluator and the r4r reference code)."""

import math

import pytest

from fgr2r.data.graph import NavGraph
from fgr2r.eval import metrics as M
from worlds import grid_world


@pytest.fixture()
def grid(tmp_path):
    # networkx.grid_graph([3, 4]) nodes are (x, y) with x in 0..3 and y in 0..2.
    cells = grid_world(tmp_path, rows=4, cols=3)
    g = NavGraph.load(tmp_path, ["grid"])
    return g, (lambda nodes: [g.index("grid", cells[n]) for n in nodes])


def test_dtw_reference_doctest(grid):
    g, ix = grid
    pred, ref = ix([(0, 0), (1, 0), (2, 0), (3, 0)]), ix([(0, 0), (1, 0), (2, 1), (3, 2)])
    assert M.dtw(g, pred, ref) == pytest.approx(3.0)
    assert M.ndtw(g, pred, ref) == pytest.approx(0.77880078307140488, rel=1e-12)
    assert M.sdtw(g, pred, ref) == pytest.approx(0.77880078307140488, rel=1e-12)
    assert M.sdtw(g, pred[:2], ref) == 0.0


def test_cls_uses_prediction_and_reference_in_signature_order(grid):
    g, ix = grid
    ref = ix([(0, 0), (1, 0), (1, 1), (2, 1), (2, 2), (3, 2)])
    pred = ix([(0, 1), (1, 1), (2, 1), (3, 1)])
    assert M.cls(g, pred, ref) == pytest.approx(0.6435694620652272, rel=1e-12)
    # the reference doctest swaps the arguments, which gives its printed value
    assert M.cls(g, ref, pred) == pytest.approx(0.44197196102702557, rel=1e-12)


def test_turning_in_place_changes_neither_dtw_nor_cls(grid):
    g, ix = grid
    ref = ix([(0, 0), (1, 0), (2, 0)])
    pred = ix([(0, 0), (0, 0), (1, 0), (1, 0), (1, 1)])
    assert M.ndtw(g, pred, ref) == M.ndtw(g, M.dedup_consecutive(pred), ref)
    assert M.cls(g, pred, ref) == M.cls(g, M.dedup_consecutive(pred), ref)
    assert M.path_length(g, pred) == pytest.approx(2.0)


def test_success_is_strict_at_three_metres_and_sdtw_is_not(tmp_path):
    cells = grid_world(tmp_path, rows=1, cols=3, spacing=1.5)  # 0 -- 1.5 m -- 1 -- 1.5 m -- 2
    g = NavGraph.load(tmp_path, ["grid"])
    a, b, c = (g.index("grid", cells[(0, k)]) for k in range(3))
    m = M.episode_metrics(g, [a], [a, b, c])  # stops exactly 3.0 m from the goal
    assert m["ne"] == 3.0
    assert m["sr"] == 0.0 and m["osr"] == 0.0 and m["spl"] == 0.0
    assert m["sdtw"] == pytest.approx(m["ndtw"]) and m["sdtw"] > 0


def test_spl_uses_the_shortest_distance_not_the_reference_length(grid):
    g, ix = grid
    detour = ix([(0, 0), (0, 1), (1, 1), (1, 0), (2, 0)])  # 4 m to a goal 2 m away
    m = M.episode_metrics(g, detour, detour)
    assert m["sr"] == 1.0 and m["pl"] == pytest.approx(4.0)
    assert m["spl"] == pytest.approx(2.0 / 4.0)


def test_spl_of_a_goal_at_the_start_is_one_for_staying_and_zero_for_a_walk_back(grid):
    g, ix = grid
    start = ix([(0, 0)])
    loop = ix([(0, 0), (1, 0), (0, 0)])  # R4R: a path joined back to its start, l = 0
    stay = M.episode_metrics(g, start, loop)
    assert stay["sr"] == 1.0 and stay["pl"] == 0.0 and stay["spl"] == 1.0
    back = M.episode_metrics(g, loop, loop)
    assert back["sr"] == 1.0 and back["pl"] == pytest.approx(2.0) and back["spl"] == 0.0


def test_ndtw_of_staying_is_exp_of_summed_distances(grid):
    g, ix = grid
    ref = ix([(0, 0), (1, 0), (2, 0)])
    assert M.ndtw(g, ref[:1], ref) == pytest.approx(math.exp(-(0 + 1 + 2) / (3.0 * 3)))


@pytest.mark.realdata
def test_ground_truth_paths_on_val_unseen_score_the_official_figures(real_graph, val_unseen):
    per = [M.episode_metrics(real_graph, real_graph.indices(e.scan, e.path), real_graph.indices(e.scan, e.path))
           for e in val_unseen]
    s = M.summarize(per)
    assert s["n"] == 2349
    assert s["pl"] == pytest.approx(9.504576408359146, rel=1e-12)
    assert s["sr"] == 1.0 and s["osr"] == 1.0 and s["ne"] == 0.0
    assert s["spl"] == pytest.approx(0.9984364637644498, rel=1e-12)
    assert s["ndtw"] == 1.0 and s["sdtw"] == 1.0 and s["cls"] == pytest.approx(1.0, rel=1e-12)


@pytest.mark.realdata
def test_staying_at_the_start_on_val_unseen_scores_the_official_figures(real_graph, val_unseen):
    per = [M.episode_metrics(real_graph, real_graph.indices(e.scan, e.path[:1]), real_graph.indices(e.scan, e.path))
           for e in val_unseen]
    s = M.summarize(per)
    assert s["pl"] == 0.0 and s["sr"] == 0.0 and s["spl"] == 0.0 and s["sdtw"] == 0.0
    assert s["ne"] == pytest.approx(9.479686302659546, rel=1e-12)
    assert s["ndtw"] == pytest.approx(0.2254073399265655, rel=1e-12)
    assert s["cls"] == pytest.approx(0.1824569123854489, rel=1e-12)
