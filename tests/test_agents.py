"""The agent skeleton and its backbones, with and without the sub-instruction module."""

import numpy as np
import pytest
import torch

from agent_fixtures import tiny_experiment
from agent_fixtures import every_goal_reached_under_argmax
from agent_fixtures import train_agent as _train
from fgr2r.agents.batch import collate
from fgr2r.eval.evaluate import evaluate
from fgr2r.models.subinstr import balanced_shift_loss, shift_targets

BACKBONES = [("selfmonitor", False), ("selfmonitor", True), ("seq2seq", False), ("seq2seq", True)]


@pytest.mark.realdata
@pytest.mark.parametrize("agent,subinstr", BACKBONES)
def test_loss_falls_in_a_few_iterations(real_root, tmp_path, agent, subinstr):
    _, exp = tiny_experiment(real_root, agent, subinstr, tmp_path / "run", episodes=12)
    losses = _train(exp, 25)
    assert "shift" in losses[0] if subinstr else "shift" not in losses[0]
    first = np.mean([l["action"] for l in losses[:3]])
    last = np.mean([l["action"] for l in losses[-3:]])
    assert last < 0.7 * first


@pytest.mark.realdata
@pytest.mark.parametrize("agent,subinstr", [("selfmonitor", True), ("selfmonitor", False), ("seq2seq", False),
                                            ("seq2seq", True)])
def test_overfits_a_handful_of_episodes_to_success_under_argmax(real_root, tmp_path, agent, subinstr):
    # Two official Self-Monitoring choices keep six episodes from being learned by heart: two
    # neighbours in one 30-degree view are the same input (the view's feature and centre angles;
    # 11.5 % of val unseen teacher steps), and g's BatchNorm keeps running statistics of the
    # padded grid and of the previous action alike, which evaluation then uses for both. This
    # test is of learning: each candidate reads its own neighbour's view, BatchNorm one batch.
    own = ["agent.params.candidate_views=neighbour", "agent.params.bn_statistics=real"] if agent == "selfmonitor" else []
    _, exp = tiny_experiment(real_root, agent, subinstr, tmp_path / "run", episodes=6,
                             extra=["agent.params.dropout=0.0", "subinstr_module.dropout=0.0", *own])
    # every goal is reached after 20 (Self-Monitoring) and 80-90 (Seq2Seq) updates at seed 0
    _train(exp, 300, until=every_goal_reached_under_argmax)  # stops at the first check that passes
    assert every_goal_reached_under_argmax(exp)


@pytest.mark.realdata
def test_shifting_module_learns_the_sub_path_ends_of_its_training_episodes(real_root, tmp_path):
    # as in the overfit test above: each candidate its own view, BatchNorm one batch
    _, exp = tiny_experiment(real_root, "selfmonitor", True, tmp_path / "run", episodes=16,
                             extra=["agent.params.dropout=0.0", "subinstr_module.dropout=0.0",
                                    "agent.params.candidate_views=neighbour", "agent.params.bn_statistics=real"])
    before = _shift_f1(exp)
    _train(exp, 200, until=lambda e: _shift_f1(e) > 0.85, every=20)  # stops at the first check that passes
    after = _shift_f1(exp)
    assert after > 0.85 and after > before


def _shift_f1(exp):
    from fgr2r.eval.evaluate import ShiftStats

    exp.agent.eval()
    roll = exp.agent.rollout(exp.make_env(), collate(exp.train_items), exp.features, feedback="teacher",
                             teacher_forced_shift=True, record=True)
    stats = ShiftStats()
    for rec in roll.steps:
        v = rec["shift_valid"]
        stats.add(rec["shift_pred"][v], rec["shift_gt"][v] > 0)
    return stats.as_dict()["f1"]


@pytest.mark.realdata
def test_self_monitoring_drops_its_progress_monitor_with_the_module(real_root, tmp_path):
    _, with_module = tiny_experiment(real_root, "selfmonitor", True, tmp_path / "a", episodes=4)
    _, without = tiny_experiment(real_root, "selfmonitor", False, tmp_path / "b", episodes=4)
    assert not with_module.agent.backbone.use_progress and with_module.agent.subinstr is not None
    assert without.agent.backbone.use_progress and without.agent.subinstr is None
    assert "progress" in _train(without, 1)[0] and "progress" not in _train(with_module, 1)[0]



@pytest.mark.realdata
def test_predicted_shifting_needs_no_sub_paths(real_root, tmp_path):
    """On the test split (sub-instructions, no sub-paths) the pointer still follows the
    shifting module: the same pointers as with the sub-paths known, and no ground truth used."""
    import dataclasses

    _, exp = tiny_experiment(real_root, "selfmonitor", True, tmp_path / "run", episodes=8)
    exp.agent.eval()
    # a threshold at the median p_shift of this untrained module: it shifts on about half the steps
    probe = exp.agent.rollout(exp.make_env(), collate(exp.train_items), exp.features, feedback="argmax", record=True)
    probs = np.concatenate([rec["shift_prob"][rec["active"]] for rec in probe.steps])
    exp.agent.subinstr.cfg = dataclasses.replace(exp.agent.subinstr.cfg, threshold=float(np.median(probs)))
    known = collate(exp.train_items)
    unknown = collate(exp.train_items)
    unknown.sub_ends = np.full_like(unknown.sub_ends, -1)
    runs = [exp.agent.rollout(exp.make_env(), batch, exp.features, feedback="argmax", record=True)
            for batch in (known, unknown)]
    pointers = [np.stack([rec["pointer"] for rec in roll.steps]) for roll in runs]
    assert pointers[1].max() > 0  # it shifted without any sub-path
    np.testing.assert_array_equal(pointers[0], pointers[1])
    assert not any(rec["shift_valid"].any() for rec in runs[1].steps)  # nothing to score it against

def _expected_pointers(sub_paths, steps):
    """The sub-instruction read at each path index, from the sub-paths alone: at index t every
    sub-path that ended before t is done, and so is one that ends at t and has length (a
    single-viewpoint sub-path at t is being read there); never past the last; and the pointer
    moves at most one sub-instruction a step (max_shift_per_step=1), catching up later."""
    def done(t):
        return min(sum(1 for s, e in sub_paths[:-1] if e < t or (e == t and s < e)), len(sub_paths) - 1)
    out = [0]
    for t in range(1, steps):
        out.append(min(out[-1] + 1, done(t)))
    return out


@pytest.mark.realdata
@pytest.mark.parametrize("agent,merge", [("selfmonitor", True), ("selfmonitor", False),
                                         ("speaker_follower", True), ("envdrop", False)])
def test_teacher_forced_pointer_follows_the_human_sub_paths(real_root, real_graph, tmp_path, agent, merge):
    # every panoramic backbone: the pointer is the skeleton's, whatever reads it
    _, exp = tiny_experiment(real_root, agent, True, tmp_path / "run", episodes=200)
    items = exp.train_items if merge else exp.eval_items["val_seen"]
    # the teacher walks shortest paths: keep the episodes whose human path is one, with at most
    # one single-viewpoint sub-path per viewpoint and no two viewpoints within the 0.5 m radius
    def keep(it):
        ep = it.episode
        path = real_graph.indices(ep.scan, ep.path)
        singles = [s for s, e in ep.sub_paths if s == e]
        shortest = abs(sum(real_graph.edge_length(path[:-1], path[1:])) - real_graph.distance(path[0], path[-1])) < 1e-9
        gaps = real_graph.edge_length(path[:, None], path[None, :]) + 10 * np.eye(len(path))
        return shortest and len(singles) == len(set(singles)) and gaps.min() > 0.5
    items = [it for it in items if keep(it)][:48]
    assert len(items) > 20
    exp.agent.eval()
    roll = exp.agent.rollout(exp.make_env(), collate(items), exp.features, feedback="teacher",
                             teacher_forced_shift=True, record=True)
    for b, it in enumerate(items):
        pointers = [int(rec["pointer"][b]) for rec in roll.steps if rec["active"][b]]
        assert len(pointers) == len(it.episode.path)  # one step per viewpoint, STOP at the goal
        assert pointers == _expected_pointers(it.episode.sub_paths, len(pointers)), it.episode.instr_id


def test_shift_target_is_about_the_position_after_the_action_or_before_it():
    positions = np.array([[0, 0, 0], [2, 0, 0], [4, 0, 0], [4, 0.3, 0]], dtype=float)
    ends = np.array([[1, 2, 3]] * 4)
    count = np.array([3, 3, 3, 3])
    before = np.array([0, 1, 0, 1])
    after = np.array([1, 2, 0, 1])
    pointer = np.array([0, 1, 0, 2])
    gt = shift_targets(positions, before, after, ends, pointer, count, radius=0.5)
    # arrives at sub-path 0's end; arrives at sub-path 1's end; stays away; already last
    assert gt.tolist() == [1, 1, 0, 0]
    # standing at the end of the current sub-path (a single-viewpoint one) counts too
    assert shift_targets(positions, np.array([1]), np.array([2]), np.array([[1, 1, 3]]), np.array([1]),
                         np.array([3]), 0.5).tolist() == [1]
    # with several shifts a step, sub-paths ending at the same place are passed together
    assert shift_targets(positions, np.array([0]), np.array([2]), np.array([[2, 3, 3]]), np.array([0]),
                         np.array([3]), 0.5, max_steps=3).tolist() == [2]  # 3 is 0.3 m from 2


def test_balanced_shift_loss_draws_equal_counts_of_each_class():
    logits = torch.zeros(10, requires_grad=True)
    targets = torch.tensor([1, 1, 0, 0, 0, 0, 0, 1, 0, 0], dtype=torch.float)
    valid = torch.tensor([True] * 9 + [False])
    loss = balanced_shift_loss(logits, targets, valid, torch.Generator().manual_seed(0))
    loss.backward()
    used = logits.grad != 0
    assert int((used & (targets > 0.5)).sum()) == 3 and int((used & (targets < 0.5)).sum()) == 3
    assert not used[9]
    assert balanced_shift_loss(logits, torch.zeros(10), valid) is None


@pytest.mark.realdata
def test_evaluation_reports_shift_confusion_counts(real_root, tmp_path):
    _, exp = tiny_experiment(real_root, "selfmonitor", True, tmp_path / "run", episodes=8)
    result = evaluate(exp.agent, exp.make_env(), exp.eval_items["val_seen"], exp.features, "val_seen")
    s = result.shift
    steps = [st for rec in result.steps.values() for st in rec if st["shift_valid"]]
    assert s["tp"] + s["tn"] + s["fp"] + s["fn"] == len(steps)
    assert s["tp"] == sum(1 for st in steps if st["shift"] and st["shift_gt"] > 0)
    assert set(result.metrics) >= {"pl", "ne", "osr", "sr", "spl", "ndtw", "sdtw", "cls"}
