"""The paper's analyses (fgr2r.eval.analysis, python -m fgr2r.analyze) on hand-built evaluations.

The world is a 3 x 4 grid with 1 m between neighbours (tests/worlds.py), cell (r, c) at
(r, c) metres, so every distance and nDTW below is worked out by hand.
"""

import json
import math
from types import SimpleNamespace

import numpy as np
import pytest
from scipy.spatial.distance import squareform
from worlds import grid_world

from fgr2r import analyze
from fgr2r.data.episodes import load_fgr2r
from fgr2r.data.graph import NavGraph
from fgr2r.eval import analysis as an
from fgr2r.eval.evaluate import ShiftStats

SPLIT = "val_unseen"


def step(cells, cell, pointer, shift=False, gt=0, valid=True, action=1):
    return {"viewpoint": cells[cell], "action": action, "pointer": pointer, "shift_prob": 0.9 if shift else 0.1,
            "shift": shift, "shift_gt": gt, "shift_valid": valid}


def tiny_world(root):
    """Three episodes on the grid and an evaluation of them, hand-built.

    1: path (0,0)..(0,3),(1,3); sub-paths [0..3], [3..4]. The agent walks it and shifts on
       arriving at (0,3), the end of sub-path 0: exact sub-trajectories.
    2: the same path; the agent shifts one viewpoint early, on arriving at (0,2).
    3: path (1,0),(1,1),(1,2),(2,2); three sub-paths of two viewpoints. The agent walks to
       (1,2) and stops, never shifting: the last two sub-instructions are never read.
    """
    cells = grid_world(root)
    v = lambda *cs: [cells[c] for c in cs]
    hall = v((0, 0), (0, 1), (0, 2), (0, 3), (1, 3))
    items = [
        {"scan": "grid", "path_id": 1, "path": hall, "heading": 0.0, "distance": 4.0,
         "instructions": ["Walk down the hall. Turn right and stop."],
         "new_instructions": repr([[["walk", "down", "the", "hall"], ["turn", "right", "and", "stop"]]]),
         "chunk_view": [[[1, 4], [4, 5]]]},
        {"scan": "grid", "path_id": 2, "path": hall, "heading": 0.0, "distance": 4.0,
         "instructions": ["Walk down the hall. Turn right and stop."],
         "new_instructions": repr([[["walk", "down", "the", "hall"], ["turn", "right", "and", "stop"]]]),
         "chunk_view": [[[1, 4], [4, 5]]]},
        {"scan": "grid", "path_id": 3, "path": v((1, 0), (1, 1), (1, 2), (2, 2)), "heading": 0.0, "distance": 3.0,
         "instructions": ["Go ahead. Go on. Turn left."],
         "new_instructions": repr([[["go", "ahead"], ["go", "on"], ["turn", "right", "and", "stop"]]]),
         "chunk_view": [[[1, 2], [2, 3], [3, 4]]]},
    ]
    (root / "FGR2R").mkdir()
    (root / "FGR2R" / f"FGR2R_{SPLIT}.json").write_text(json.dumps(items))
    steps = {
        "1_0": [step(cells, (0, 0), 0), step(cells, (0, 1), 0), step(cells, (0, 2), 0, shift=True, gt=1),
                step(cells, (0, 3), 1, valid=False), step(cells, (1, 3), 1, valid=False, action=0)],
        "2_0": [step(cells, (0, 0), 0), step(cells, (0, 1), 0, shift=True),
                step(cells, (0, 2), 1, gt=1, valid=False), step(cells, (0, 3), 1, valid=False),
                step(cells, (1, 3), 1, valid=False, action=0)],
        "3_0": [step(cells, (1, 0), 0, gt=1), step(cells, (1, 1), 0, gt=1), step(cells, (1, 2), 0, action=0)],
    }
    walks = {"1_0": hall + hall[-1:], "2_0": hall + hall[-1:], "3_0": v((1, 0), (1, 1), (1, 2), (1, 2))}
    return cells, steps, walks


# TP: 1_0 step 2. FP: 2_0 step 1. FN: 3_0 steps 0, 1. TN: 1_0 steps 0, 1; 2_0 step 0; 3_0 step 2.
# 2_0 step 2 has a ground-truth shift but no shift was possible there (invalid): not counted.
CONFUSION = {"tp": 1, "tn": 4, "fp": 1, "fn": 2, "accuracy": 5 / 8, "precision": 1 / 2, "recall": 1 / 3,
             "f1": 0.4, "steps": 8}


def write_run(tmp_path, steps, walks, shift_summary=None, root=None):
    """A run directory as training writes it: config.yaml, metrics.jsonl, eval/iterNNNNNN/."""
    run = tmp_path / "run"
    (run / "eval").mkdir(parents=True)
    (run / "config.yaml").write_text(f"data: {{root: {root or tmp_path / 'data'}}}\nagent: {{name: selfmonitor}}\n"
                                     "subinstr: true\nselect: {split: val_unseen, metric: sr}\n")
    history = [{"iteration": 100, "val_unseen/sr": 0.5}, {"iteration": 200, "val_unseen/sr": 0.7},
               {"iteration": 300, "val_unseen/sr": 0.6}]
    (run / "metrics.jsonl").write_text("".join(json.dumps(h) + "\n" for h in history))
    for it in (100, 200, 300):
        folder = run / "eval" / f"iter{it:06d}"
        folder.mkdir()
        board = [{"instr_id": i, "trajectory": [[vp, 0.0, 0.0] for vp in w]} for i, w in walks.items()]
        (folder / f"trajectories_{SPLIT}.json").write_text(json.dumps(board))
        (folder / f"steps_{SPLIT}.json").write_text(json.dumps(steps))
        (folder / f"metrics_{SPLIT}.json").write_text(json.dumps({"sr": 0.0, "shift": shift_summary or {}}))
    return run


@pytest.fixture
def world(tmp_path):
    root = tmp_path / "data"
    cells, steps, walks = tiny_world(root)
    graph = NavGraph.load(root, cache=False)
    return SimpleNamespace(root=root, cells=cells, steps=steps, walks=walks, graph=graph,
                           episodes=load_fgr2r(SPLIT, root, graph))


# ------------------------------------------------------------------------------ shift confusion
def test_shift_confusion_counts_the_hand_built_steps(world):
    got = an.shift_confusion(world.steps)
    assert {k: got[k] for k in ("tp", "tn", "fp", "fn", "steps")} == \
        {k: CONFUSION[k] for k in ("tp", "tn", "fp", "fn", "steps")}
    for k in ("accuracy", "precision", "recall", "f1"):
        assert got[k] == pytest.approx(CONFUSION[k])


def test_records_without_shift_fields_are_a_clear_error():
    with pytest.raises(ValueError, match="no shift records"):
        an.shift_confusion({"1_0": [{"viewpoint": "a", "action": 0}]})


@pytest.mark.realdata
def test_shift_confusion_of_a_real_evaluation_agrees_with_its_summary(real_root, tmp_path):
    from agent_fixtures import tiny_experiment

    from fgr2r.eval.evaluate import evaluate

    _, exp = tiny_experiment(real_root, "selfmonitor", True, tmp_path / "run", episodes=16)
    result = evaluate(exp.agent, exp.make_env(), exp.eval_items["val_seen"], exp.features, "val_seen")
    got = an.shift_confusion(result.steps)
    assert {k: got[k] for k in ("tp", "tn", "fp", "fn")} == {k: result.shift[k] for k in ("tp", "tn", "fp", "fn")}


# ------------------------------------------------------------------------------ traceability
def test_pointer_spans_follow_the_hand_built_pointer_sequence():
    # read 0 at steps 0-2, 1 at 3, skip 2, 3 from step 4 to the end; 4 is never read
    assert an.pointer_spans([0, 0, 0, 1, 3, 3], 5) == [(0, 2), (3, 3), None, (4, 5), None]


def test_sub_trajectories_share_their_boundary_viewpoint():
    # the trajectory has one viewpoint more than there are steps: a shift at step t happens on
    # arriving at trajectory[t + 1], which ends one sub-trajectory and starts the next
    walks = an.sub_trajectories(list("abcdefg"), [0, 0, 1, 1, 1, 2], 4)
    assert walks == [list("abc"), list("cdef"), list("fg"), None]


def test_sub_trajectories_refuse_a_trajectory_that_does_not_fit_the_steps():
    with pytest.raises(ValueError, match="needs 2 step records"):
        an.sub_trajectories(list("abc"), [0], 2)


def test_trace_gives_hand_computed_ndtw_and_distances(world):
    rows = {(r.instr_id, r.k): r for r in an.trace(world.graph, world.episodes, world.walks, world.steps)}
    assert len(rows) == 7
    c = world.cells
    # 1: exact; the second sub-trajectory ends by stopping, not by a shift
    assert rows["1_0", 0].walked == [c[0, 0], c[0, 1], c[0, 2], c[0, 3]]
    assert (rows["1_0", 0].ndtw, rows["1_0", 0].distance, rows["1_0", 0].shifted) == (1.0, 0.0, True)
    assert (rows["1_0", 1].ndtw, rows["1_0", 1].distance, rows["1_0", 1].shifted) == (1.0, 0.0, False)
    # 2: shifted at (0,2), 1 m short of (0,3). DTW [a b c] vs [a b c d] = 1 m, |R| = 4
    assert rows["2_0", 0].ndtw == pytest.approx(math.exp(-1 / 12))
    assert rows["2_0", 0].distance == pytest.approx(1.0)
    # then [(0,2) (0,3) (1,3)] vs [(0,3) (1,3)]: DTW 1 m, |R| = 2
    assert rows["2_0", 1].ndtw == pytest.approx(math.exp(-1 / 6))
    assert rows["2_0", 1].distance == pytest.approx(0.0)
    # 3: read sub-instruction 0 all the way to (1,2): [a b c] vs [a b] costs 1 m; 1 and 2 never read
    assert rows["3_0", 0].ndtw == pytest.approx(math.exp(-1 / 6))
    assert rows["3_0", 0].distance == pytest.approx(1.0)
    assert not rows["3_0", 1].reached and math.isnan(rows["3_0", 2].distance)
    assert [r.path_viewpoints for r in rows.values()] == [4, 2, 4, 2, 2, 2, 2]


# ------------------------------------------------------------------------------ BLEU and clusters
SENTENCES = [s.split() for s in [
    "walk down the hall", "walk down the hallway", "turn right", "turn left", "and stop",
    "go up the stair and turn left at the top", "walk past the kitchen table", "stop",
    "wait by the door", "walk down the hall and turn right"]]


def test_vectorised_bleu_matches_nltk():
    from nltk.translate.bleu_score import SmoothingFunction, sentence_bleu

    smooth = SmoothingFunction(epsilon=an.BLEU_EPSILON).method1
    got = squareform(an.bleu_similarity(SENTENCES, block=3).astype(np.float64))
    for i in range(len(SENTENCES)):
        for j in range(i + 1, len(SENTENCES)):
            want = 0.5 * (sentence_bleu([SENTENCES[j]], SENTENCES[i], smoothing_function=smooth)
                          + sentence_bleu([SENTENCES[i]], SENTENCES[j], smoothing_function=smooth))
            assert got[i, j] == pytest.approx(want, abs=1e-6), (SENTENCES[i], SENTENCES[j])


def test_the_bleu_matrix_is_cached_by_content(tmp_path):
    sim = an.cached_bleu_similarity(SENTENCES, tmp_path, log=lambda *a: None)
    files = list(tmp_path.glob("bleu4_*.npy"))
    assert len(files) == 1 and files[0].name == f"bleu4_{an.sentence_key(SENTENCES)}.npy"
    np.save(files[0], sim * 0 + 0.25)  # a cached matrix is read, not recomputed
    assert np.all(an.cached_bleu_similarity(SENTENCES, tmp_path, log=lambda *a: None) == 0.25)
    assert an.sentence_key(SENTENCES[:-1]) != an.sentence_key(SENTENCES)


def trace_rows(texts, distances):
    return [an.SubTrace(f"{i}_0", 0, t, (0, 1), 2, True, True, distance=d, ndtw=1.0 - d / 10)
            for i, (t, d) in enumerate(zip(texts, distances))]


def test_identical_sub_instructions_share_a_cluster_and_the_medoid_is_a_member(tmp_path):
    texts = ["turn left", "walk down the hall", "turn left", "walk down the hallway", "turn left",
             "go up the stair", "go up the stairs", "stop", "walk down the hall"]
    rows = trace_rows(texts, [1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 9.0])
    clusters = an.cluster_sub_instructions(rows, n_clusters=4, log=lambda *a: None)
    assert sum(c.frequency for c in clusters) == len(texts)
    # the four groups a reader sees, and their mean distances worked out from the list above
    want = {frozenset({"turn left"}): (3, 3.0), frozenset({"walk down the hall", "walk down the hallway"}): (3, 5.0),
            frozenset({"go up the stair", "go up the stairs"}): (2, 6.5), frozenset({"stop"}): (1, 8.0)}
    got = {}
    for c in clusters:
        members = frozenset(c.members)
        got[members] = (c.frequency, c.mean_distance)
        assert c.representative in members
    assert got.keys() == want.keys()
    for members, (frequency, distance) in want.items():
        assert got[members][0] == frequency and got[members][1] == pytest.approx(distance)
    assert {c.representative for c in clusters} >= {"turn left", "walk down the hall", "stop"}


def test_the_medoid_has_the_largest_summed_similarity_counting_repeats():
    # "walk down the hall" twice outweighs the single "walk down the hall way" it resembles
    texts = ["walk down the hall", "walk down the hall", "walk down the hall way", "walk down the hall way now"]
    c = an.cluster_sub_instructions(trace_rows(texts, [1.0] * 4), n_clusters=1, log=lambda *a: None)
    assert len(c) == 1 and c[0].representative == "walk down the hall" and c[0].distinct == 3


def test_clusters_the_agent_never_reached_rank_last():
    rows = trace_rows(["turn left", "walk down the long hall now"], [2.0, math.nan])
    clusters = an.cluster_sub_instructions(rows, n_clusters=2, log=lambda *a: None)
    assert clusters[0].representative == "turn left" and math.isnan(clusters[-1].mean_distance)


# ------------------------------------------------------------------------------ the command line
def test_the_cli_runs_end_to_end_on_a_tiny_run_directory(world, tmp_path, capsys):
    stats = ShiftStats(tp=1, tn=4, fp=1, fn=2)
    run = write_run(tmp_path, world.steps, world.walks, stats.as_dict(), world.root)
    assert analyze.main(["shifts", str(run), "--split", SPLIT]) == 0
    out = capsys.readouterr().out
    best = run / "eval" / "iter000200"  # the best val_unseen/sr of metrics.jsonl
    assert "best checkpoint (iteration 200)" in out and "agrees with the summary" in out
    saved = json.loads((best / f"shifts_{SPLIT}.json").read_text())
    assert saved["matches_summary"] is True and saved["fn"] == 2

    assert analyze.main(["trace", str(run), "--split", SPLIT, "--eval-dir", "iter000300"]) == 0
    lines = (run / "eval" / "iter000300" / f"trace_{SPLIT}.csv").read_text().splitlines()
    assert len(lines) == 1 + 7 and lines[0].startswith("instr_id,k,text")

    out_dir = tmp_path / "elsewhere"
    assert analyze.main(["clusters", str(run), "--clusters", "3", "--out", str(out_dir), "--quiet"]) == 0
    table = json.loads((out_dir / f"clusters_{SPLIT}.json").read_text())["clusters"]
    assert len(table) == 3 and sum(c["frequency"] for c in table) == 7
    assert (out_dir / f"clusters_{SPLIT}.csv").exists() and list(out_dir.glob("bleu4_*.npy"))
    assert not list(best.glob("clusters_*"))  # --out keeps the run directory untouched


def test_the_cli_warns_when_the_summary_disagrees(world, tmp_path, capsys):
    run = write_run(tmp_path, world.steps, world.walks, ShiftStats(tp=5).as_dict(), world.root)
    assert analyze.main(["shifts", str(run), "--out", str(tmp_path / "o")]) == 0
    assert "differs from the summary" in capsys.readouterr().err


def test_without_a_best_iteration_the_latest_evaluation_is_read(world, tmp_path):
    run = write_run(tmp_path, world.steps, world.walks)
    (run / "metrics.jsonl").unlink()
    folder, why = an.find_evaluation(run, SPLIT)
    assert folder.name == "iter000300" and why == "latest"


def test_a_missing_run_directory_is_a_clear_error(tmp_path, capsys):
    missing = tmp_path / "no_such_run"
    assert analyze.main(["shifts", str(missing)]) == 2
    err = capsys.readouterr().err
    assert str(missing) in err and "no such run directory" in err


def test_a_missing_split_is_a_clear_error_naming_the_path(world, tmp_path, capsys):
    run = write_run(tmp_path, world.steps, world.walks)
    assert analyze.main(["trace", str(run), "--split", "val_seen"]) == 2
    err = capsys.readouterr().err
    assert str(run / "eval") in err and "no evaluation of val_seen" in err
    assert analyze.main(["shifts", str(run), "--eval-dir", "iter000999"]) == 2
    assert str(run / "eval" / "iter000999") in capsys.readouterr().err


# ------------------------------------------------------------------------------ pictures
def test_the_plot_command_draws_best_worst_and_random_episodes(world, tmp_path):
    from fgr2r import plot as plot_cli

    run = write_run(tmp_path, world.steps, world.walks, root=world.root)
    out = tmp_path / "pics"
    assert plot_cli.main([str(run), "--best", "1", "--worst", "1", "--by", "ne", "--out", str(out)]) == 0
    # by navigation error: 1_0 and 2_0 stop on the goal (0 m), 3_0 1 m from it
    assert sorted(p.name for p in out.glob("*.png")) == [f"{SPLIT}_1_0.png", f"{SPLIT}_3_0.png"]


def test_rank_episodes_puts_the_best_first():
    from fgr2r.plot import rank_episodes

    per = {"a": {"ndtw": 0.2, "ne": 5.0}, "b": {"ndtw": 0.9, "ne": 1.0}, "c": {"ndtw": 0.5, "ne": 0.5}}
    assert rank_episodes(per, "ndtw") == ["b", "c", "a"]
    assert rank_episodes(per, "ne") == ["c", "b", "a"]


def test_layout_words_wraps_lines_and_keeps_sub_instruction_runs():
    from fgr2r.viz.trajectory import layout_words

    lines = layout_words([["walk", "down"], ["the", "hall", "now"]], columns=13)  # "walk down the" fits
    assert lines == [[(0, 0, "walk down"), (10, 1, "the")], [(0, 1, "hall now")]]


def test_the_tensorboard_callback_draws_the_chosen_episodes_after_an_evaluation(world, tmp_path):
    from omegaconf import OmegaConf

    from fgr2r.train.callbacks_viz import tensorboard_pictures

    run = write_run(tmp_path, world.steps, world.walks, root=world.root)
    drawn = []
    logger = SimpleNamespace(figure=lambda tag, fig, step: drawn.append((tag, step)))
    cfg = OmegaConf.create({"tb_pictures": 2, "tensorboard": True, "eval_every": 100, "iterations": 300,
                            "eval_splits": [SPLIT], "select": {"split": SPLIT}})
    items = [SimpleNamespace(episode=e) for e in world.episodes]
    trainer = SimpleNamespace(cfg=cfg, state=SimpleNamespace(iteration=150), is_main=True, run_dir=run, logger=logger,
                              exp=SimpleNamespace(graph=world.graph, eval_items={SPLIT: items}), log=print)
    tensorboard_pictures(trainer, {})
    assert drawn == []  # not an evaluation iteration
    trainer.state.iteration = 200
    tensorboard_pictures(trainer, {})
    assert len(drawn) == 2 and all(step == 200 and tag.startswith(f"pictures/{SPLIT}/") for tag, step in drawn)
    first = sorted(drawn)
    drawn.clear()
    trainer.state.iteration = 300
    tensorboard_pictures(trainer, {})
    assert sorted(t for t, _ in drawn) == [t for t, _ in first]  # the same episodes every evaluation
