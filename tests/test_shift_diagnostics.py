"""Where the predicted pointer goes wrong (fgr2r.eval.shift_diagnostics), on the hand-built
evaluation of tests/test_analysis.py (a 3 x 4 grid, 1 m between neighbours):

1_0: path (0,0)..(0,3),(1,3), sub-paths end at (0,3) and (1,3); the walk follows it and the
     pointer moves off sub-instruction 0 at step 2, whose action reaches (0,3).
2_0: the same path and walk; the pointer moves at step 1, one step before (0,3).
3_0: path (1,0),(1,1),(1,2),(2,2), sub-paths end at (1,1), (1,2), (2,2); the walk stops at
     (1,2), and the pointer never moves.
"""

import json
from types import SimpleNamespace

import numpy as np
import pytest
from test_analysis import SPLIT, tiny_world, write_run

from fgr2r import analyze
from fgr2r.data.episodes import load_fgr2r
from fgr2r.data.graph import NavGraph
from fgr2r.eval import shift_diagnostics as sd


@pytest.fixture
def world(tmp_path):
    root = tmp_path / "data"
    cells, steps, walks = tiny_world(root)
    graph = NavGraph.load(root, cache=False)
    episodes = load_fgr2r(SPLIT, root, graph)
    return SimpleNamespace(root=root, cells=cells, steps=steps, walks=walks, graph=graph, episodes=episodes,
                           walked=sd.episode_walks(graph, episodes, walks, steps))


def test_a_walk_holds_the_viewpoints_before_and_after_each_step_and_the_final_pointer(world):
    one = {w.episode.instr_id: w for w in world.walked}["1_0"]
    ids = [world.graph.viewpoints[i] for i in one.after]
    c = world.cells
    assert ids == [c[(0, 1)], c[(0, 2)], c[(0, 3)], c[(1, 3)], c[(1, 3)]]
    assert one.pointer.tolist() == [0, 0, 0, 1, 1, 1]


def test_pointer_moves_are_timed_against_the_nearest_step_completing_the_sub_path(world):
    # 1_0: sub-path 0 (end (0,3)) is completed by steps 2 (arriving) and 3 (leaving); the move at 2: offset 0
    # 2_0: the move at step 1: offset -1 (early)
    # 3_0: sub-path 0 (end (1,1)) completed by steps 0 and 1; the pointer never leaves it
    got = sd.shift_timing(world.graph, world.walked)
    assert got["offsets"] == {-1: 1, 0: 1}
    assert (got["moves"], got["shifted_never_completed"], got["completed_never_shifted"], got["never_either"]) == \
        (2, 0, 1, 0)
    assert (got["early"], got["on_time"], got["late"]) == (0.5, 0.5, 0.0)


def test_a_move_off_a_sub_path_the_walk_never_completes_is_counted_apart(world):
    # 2_0 cut after step 1: the walk ends at (0,2) and never reaches (0,3)
    two = {w.episode.instr_id: w for w in world.walked}["2_0"]
    cut = sd.EpisodeWalk(two.episode, two.before[:2], two.after[:2], np.array([0, 0, 1]), two.predicted[:2])
    got = sd.shift_timing(world.graph, [cut])
    assert got["offsets"] == {} and got["shifted_never_completed"] == 1 and got["moves"] == 1


def test_failed_episodes_whose_pointer_reached_the_last_sub_instruction_too_early(world):
    # with success within 0.5 m only 3_0 fails (it stops 1 m from the goal); its pointer never
    # reaches the last sub-instruction
    got = sd.early_last_pointer(world.graph, world.walked, success_distance=0.5)
    assert (got["episodes"], got["failed"], got["early_last_pointer"]) == (3, 1, 0)
    # 2_0 cut after step 2: it ends at (0,2), 2 m from the goal (1,3); its pointer is at the last
    # sub-instruction from step 2 on, and the walk never completed sub-path 0 (end (0,3)); it ended there
    two = {w.episode.instr_id: w for w in world.walked}["2_0"]
    cut = sd.EpisodeWalk(two.episode, two.before[:3], np.append(two.after[:2], two.after[1]),
                         np.array([0, 0, 1, 1]), two.predicted[:3])
    got = sd.early_last_pointer(world.graph, [cut], success_distance=1.0)
    assert (got["failed"], got["early_last_pointer"], got["ended_within_one_step"]) == (1, 1, 1)
    assert got["early_last_pointer_share_of_failed"] == 1.0


def test_the_paper_counting_labels_the_reference_timeline_over_every_step(world):
    # labels: 1_0 and 2_0 at t = 3 (sub-path 0 ends at index 3), 3_0 at t = 1 and 2
    # "moved just before step t": 1_0 at t = 3 (TP), 2_0 at t = 2 (FP; its t = 3 a FN), 3_0 never (2 FN)
    got = sd.paper_confusion(world.walked)
    assert {k: got[k] for k in ("tp", "tn", "fp", "fn", "steps", "boundaries")} == \
        {"tp": 1, "tn": 8, "fp": 1, "fn": 3, "steps": 13, "boundaries": 4}
    assert got["f1"] == pytest.approx(2 * 0.5 * 0.25 / 0.75)


def test_the_pointer_command_writes_its_figures_next_to_the_evaluation(world, tmp_path, capsys):
    run = write_run(tmp_path, world.steps, world.walks, root=world.root)
    assert analyze.main(["pointer", str(run), "--split", SPLIT, "--eval-dir", "iter000300"]) == 0
    saved = json.loads((run / "eval" / "iter000300" / f"pointer_{SPLIT}.json").read_text())
    assert saved["timing"]["offsets"] == {"-1": 1, "0": 1}
    assert "-1: 1" in capsys.readouterr().out


def test_the_shifts_command_prints_the_paper_counting_beside_the_library_s(world, tmp_path, capsys):
    run = write_run(tmp_path, world.steps, world.walks, root=world.root)
    assert analyze.main(["shifts", str(run), "--split", SPLIT, "--eval-dir", "iter000300"]) == 0
    assert "as the paper counts" in capsys.readouterr().out
    saved = json.loads((run / "eval" / "iter000300" / f"shifts_{SPLIT}.json").read_text())
    assert (saved["tp"], saved["paper_counting"]["tp"], saved["paper_counting"]["fn"]) == (1, 1, 3)
