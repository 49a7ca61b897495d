"""The sub-instruction pointer under the agent's own actions, on a hand-built corridor.

The corridor is seven viewpoints 1 m apart in a line (0 - 1 - ... - 6). A scripted backbone
walks a fixed route whatever the teacher says (its logits are -inf everywhere but the scripted
move, so sampling, argmax and the A2C pass all take it), and the shifting module is replaced by
a script of logits per step. Every expected pointer, label and loss below is worked out by hand
from the route, the sub-path ends and the script.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch
from torch import nn
from worlds import write_connectivity

from fgr2r.agents.base import A2CConfig, Agent, Backbone, StepInput, StepOutput
from fgr2r.agents.batch import Batch
from fgr2r.data.graph import NavGraph
from fgr2r.models.subinstr import SubInstructionConfig
from fgr2r.sim.panoramic import PanoramicEnv
from fgr2r.train.recipes import imitation_pass_weights, merge_pass_losses

LENGTH = 8  # encoder positions


class _Text:
    def __init__(self, mask: torch.Tensor):
        self.mask = mask
        self.context = torch.zeros(mask.shape[0], mask.shape[1], 4)


class ScriptedWalker(Backbone):
    """Moves along ``route`` (global viewpoints, one per step after the start), then stops.
    Actions: neighbour slots 0..K-1 and STOP = K."""

    action_space = "panoramic"
    state_dim = visual_dim = text_dim = 4

    def __init__(self, routes: list[list[int]], max_steps: int):
        super().__init__()
        self.routes = routes
        self.max_steps = max_steps
        self.bias = nn.Parameter(torch.zeros(()))  # something for the losses to depend on
        self.masks: list[torch.Tensor] = []  # the word mask of every step
        self.t = 0

    def encode(self, batch: Batch):
        self.t = 0
        self.masks = []
        return _Text(torch.ones(len(batch), LENGTH, dtype=torch.bool)), None

    def observe(self, obs, features) -> StepInput:
        k = obs.candidate.shape[1]
        valid = np.concatenate([obs.candidate_mask, np.ones((len(obs.viewpoint), 1), dtype=bool)], 1)
        teacher = np.where(obs.teacher < 0, k, obs.teacher)
        return StepInput(torch.from_numpy(valid), torch.from_numpy(teacher), {"obs": obs})

    def step(self, text, word_mask, inp: StepInput, state) -> StepOutput:
        obs = inp.extra["obs"]
        b, k = obs.candidate.shape
        logits = torch.full((b, k + 1), float("-inf"))
        for i, route in enumerate(self.routes):
            target = route[self.t] if self.t < len(route) else None
            slot = k if target is None else int(np.flatnonzero(obs.candidate[i] == target)[0])
            logits[i, slot] = 0.0
        logits = logits + self.bias
        self.masks.append(word_mask.clone())
        self.t += 1
        zeros = torch.zeros(b, 4) + self.bias
        return StepOutput(logits, zeros, zeros, zeros, word_mask.float(), None)

    def chosen_visual(self, out, inp, action):
        return torch.zeros(len(action), 4)

    def stop_action(self, inp: StepInput) -> torch.Tensor:
        return torch.full((len(inp.teacher),), inp.valid.shape[1] - 1, dtype=torch.long)

    def env_actions(self, action, inp, obs) -> np.ndarray:
        a = action.numpy()
        return np.where(a == inp.valid.shape[1] - 1, -1, a)

    def value(self, out: StepOutput) -> torch.Tensor:
        return out.h[:, 0]


@pytest.fixture(scope="module")
def corridor(tmp_path_factory) -> NavGraph:
    root = tmp_path_factory.mktemp("corridor")
    write_connectivity(root, "line", [(float(i), 0.0, 0.0) for i in range(7)], [(i, i + 1) for i in range(6)])
    return NavGraph.load(root, ["line"], cache=False)


def _batch(spans: list[list[list[int]]], sub_ends: list[list[int]], goal: int, eos: int = -1) -> Batch:
    """One agent per entry; ``spans[b][s]`` the encoder positions of sub-instruction s."""
    b, s = len(spans), max(len(x) for x in spans)
    mask = torch.zeros(b, s, LENGTH, dtype=torch.bool)
    ends = np.full((b, s), -1, dtype=np.int64)
    for i, agent_spans in enumerate(spans):
        for k, pos in enumerate(agent_spans):
            mask[i, k, pos] = True
        ends[i, : len(sub_ends[i])] = sub_ends[i]
    return Batch([None] * b, torch.zeros(b, LENGTH, dtype=torch.long), torch.full((b,), LENGTH),
                 np.zeros(b, dtype=np.int64), np.full(b, goal), np.zeros(b), mask,
                 torch.tensor([len(x) for x in spans]), ends, torch.full((b,), eos))


THREE_SUBS = [[0, 1], [2, 3], [4, 5]]  # three sub-instructions, two words each


def _agent(route, shift_logits, max_steps=6, **options) -> Agent:
    """An agent on ``route`` whose shifting module returns ``shift_logits[t]`` (one per agent) at step t."""
    agent = Agent(ScriptedWalker([route], max_steps), SubInstructionConfig(hidden=4, count_embedding=2, **options))
    calls = iter(shift_logits)
    agent.subinstr.forward = lambda *args: torch.tensor([next(calls)], dtype=torch.float32) + 0 * args[0].sum()
    return agent


def _pointers(roll) -> list[int]:
    return [int(r["pointer"][0]) for r in roll.steps]


def test_predicted_pointer_moves_where_the_shift_probability_passes_the_threshold(corridor):
    # route 0 -> 1 -> 2 -> 3 -> 4, stop; the goal (6) is elsewhere, so the teacher never agrees
    agent = _agent([1, 2, 3, 4], [3.0, -3.0, 3.0, 3.0, 3.0]).eval()
    roll = agent.rollout(PanoramicEnv(corridor), _batch([THREE_SUBS], [[2, 4, 6]], goal=6), None,
                         feedback="sample", record=True)
    assert roll.paths[0][:5] == [0, 1, 2, 3, 4]  # the scripted route, not the teacher's (who goes to 6)
    # shift after steps 0 and 2; the third sub-instruction is the last, so step 3's 0.95 moves nothing
    assert _pointers(roll) == [0, 1, 1, 2, 2]
    assert [bool(r["shift_pred"][0]) for r in roll.steps] == [True, False, True, False, False]


def test_the_attended_words_follow_the_predicted_pointer(corridor):
    agent = _agent([1, 2, 3, 4], [3.0, -3.0, 3.0, 3.0, 3.0]).eval()
    agent.rollout(PanoramicEnv(corridor), _batch([THREE_SUBS], [[2, 4, 6]], goal=6), None, feedback="argmax")
    words = [torch.nonzero(m[0]).flatten().tolist() for m in agent.backbone.masks]
    assert words == [[0, 1], [2, 3], [2, 3], [4, 5], [4, 5]]


def test_spans_add_the_next_or_the_neighbouring_sub_instructions_or_the_eos_position(corridor):
    script = [3.0, -3.0, 3.0, 3.0, 3.0]
    env, batch = PanoramicEnv(corridor), _batch([THREE_SUBS], [[2, 4, 6]], goal=6, eos=7)
    nxt = _agent([1, 2, 3, 4], script, span="current_next").eval()
    nxt.rollout(env, batch, None, feedback="argmax")
    assert [torch.nonzero(m[0]).flatten().tolist() for m in nxt.backbone.masks] == \
        [[0, 1, 2, 3], [2, 3, 4, 5], [2, 3, 4, 5], [4, 5], [4, 5]]
    both = _agent([1, 2, 3, 4], script, span="adjacent").eval()
    both.rollout(env, batch, None, feedback="argmax")
    assert [torch.nonzero(m[0]).flatten().tolist() for m in both.backbone.masks] == \
        [[0, 1, 2, 3], [0, 1, 2, 3, 4, 5], [0, 1, 2, 3, 4, 5], [2, 3, 4, 5], [2, 3, 4, 5]]
    eos = _agent([1, 2, 3, 4], script, span="current_eos").eval()
    eos.rollout(env, batch, None, feedback="argmax")
    assert [torch.nonzero(m[0]).flatten().tolist() for m in eos.backbone.masks] == \
        [[0, 1, 7], [2, 3, 7], [2, 3, 7], [4, 5, 7], [4, 5, 7]]


def test_min_steps_holds_the_predicted_pointer_until_enough_actions_under_a_sub_instruction(corridor):
    # every step wants to shift; with min_steps=2 the pointer moves after actions 2 and 4
    agent = _agent([1, 2, 3, 4, 5], [3.0] * 6, min_steps=2).eval()
    roll = agent.rollout(PanoramicEnv(corridor), _batch([THREE_SUBS], [[2, 4, 6]], goal=6), None,
                         feedback="argmax", record=True)
    assert _pointers(roll) == [0, 0, 1, 1, 2, 2]


def test_reread_on_backtrack_returns_the_predicted_pointer_when_the_agent_goes_back(corridor):
    # sub-paths end at 2, 4, 6; the walk goes 0 -> 1 -> 0 -> 1 -> 2 and the script shifts at steps 0 and 2
    # step 0 (0 -> 1): shift        pointer -> 1, entered from viewpoint 0
    # step 1 (1 -> 0): no shift, back at 0, where sub-instruction 1 was entered   pointer -> 0
    # step 2 (0 -> 1): shift        pointer -> 1 again
    # step 3 (1 -> 2): no shift, not back                                         pointer stays 1
    route, script, batch = [1, 0, 1, 2], [3.0, -3.0, 3.0, -3.0, -3.0, -3.0], _batch([THREE_SUBS], [[2, 4, 6]], goal=6)
    reread = _agent(route, script, reread_on_backtrack=True).eval()
    roll = reread.rollout(PanoramicEnv(corridor), batch, None, feedback="argmax", record=True)
    assert _pointers(roll) == [0, 1, 0, 1, 1]
    plain = _agent(route, script).eval()  # without it the pointer only goes forward
    assert _pointers(plain.rollout(PanoramicEnv(corridor), batch, None, feedback="argmax", record=True)) == \
        [0, 1, 1, 2, 2]


def test_a_new_shifting_rule_is_a_subclass_of_the_pointer(corridor):
    # a rule that never leaves the first sub-instruction, whatever the module predicts
    from fgr2r.models.pointer import SubInstructionPointer

    class Anchored(SubInstructionPointer):
        def step_shift(self, predicted, labels):
            return np.zeros_like(labels.targets)

    agent = _agent([1, 2, 3, 4], [3.0] * 6).eval()
    agent.pointer_type = Anchored
    roll = agent.rollout(PanoramicEnv(corridor), _batch([THREE_SUBS], [[2, 4, 6]], goal=6), None,
                         feedback="argmax", record=True)
    assert _pointers(roll) == [0] * 5
    assert all(bool(r["shift_pred"][0]) for r in roll.steps)  # every shift predicted, none taken


def test_prior_calibration_adds_the_log_odds_of_the_training_shift_rate(corridor):
    # 1 shift in 5 valid training steps: log(0.2 / 0.8) = -1.386; logit 1.0 -> -0.386 (no shift),
    # logit 2.0 -> 0.614 (shift)
    agent = _agent([1, 2, 3, 4], [1.0, 2.0, 1.0, 2.0, 0.0], calibration="prior").eval()
    agent.subinstr.label_counts.copy_(torch.tensor([1.0, 5.0], dtype=torch.float64))
    roll = agent.rollout(PanoramicEnv(corridor), _batch([THREE_SUBS], [[2, 4, 6]], goal=6), None,
                         feedback="argmax", record=True)
    assert _pointers(roll) == [0, 0, 1, 1, 2]
    assert float(roll.steps[0]["shift_prob"][0]) == pytest.approx(1 / (1 + np.exp(-(1.0 - np.log(4.0)))), abs=1e-6)


def test_calibration_without_recorded_labels_is_a_clear_error(corridor):
    agent = _agent([1], [1.0, 1.0], calibration="prior").eval()
    with pytest.raises(ValueError, match="no recorded training shift labels"):
        agent.rollout(PanoramicEnv(corridor), _batch([THREE_SUBS], [[2, 4, 6]], goal=6), None, feedback="argmax")


def test_calibration_in_training_starts_uncalibrated_and_uses_the_prior_counted_so_far(corridor):
    # a fresh module has counted no labels: training starts with the logits as they are (no error),
    # and evaluation then adds the log-odds of what training counted
    batch = _batch([THREE_SUBS], [[2, 4, 6]], goal=6)
    plain = _agent([1, 2, 3, 4], [1.0, 2.0, 1.0, 2.0, 0.0]).train()
    fresh = _agent([1, 2, 3, 4], [1.0, 2.0, 1.0, 2.0, 0.0], calibration="prior").train()
    rolls = [a.rollout(PanoramicEnv(corridor), batch, None, feedback="sample", record=True) for a in (plain, fresh)]
    assert float(rolls[1].steps[0]["shift_prob"][0]) == float(rolls[0].steps[0]["shift_prob"][0])
    positive, total = fresh.subinstr.label_counts.tolist()
    assert 0 < positive < total
    scored = _agent([1, 2, 3, 4], [1.0, 2.0, 1.0, 2.0, 0.0], calibration="prior").eval()  # a fresh script
    scored.subinstr.label_counts.copy_(fresh.subinstr.label_counts)  # as a checkpoint carries them
    roll = scored.rollout(PanoramicEnv(corridor), batch, None, feedback="argmax", record=True)
    expected = 1 / (1 + np.exp(-(1.0 + np.log(positive / (total - positive)))))
    assert float(roll.steps[0]["shift_prob"][0]) == pytest.approx(expected, abs=1e-6)


def test_teacher_forced_labels_under_a_route_off_the_reference(corridor):
    # sub-paths end at 2, 2 (a one-viewpoint "turn" there) and 6; the walk goes 0 -> 1 -> 2 -> 3 -> 2 -> 1
    # step 0 (0 -> 1): end 2 not reached                      label 0, pointer stays 0
    # step 1 (1 -> 2): reaches end 2                           label 1, pointer -> 1
    # step 2 (2 -> 3): sub-path 1 ends where the step begins   label 1, pointer -> 2 (the last)
    # steps 3, 4: at the last sub-instruction                  no label (not valid)
    agent = _agent([1, 2, 3, 2, 1], [-3.0] * 6).train()
    roll = agent.rollout(PanoramicEnv(corridor), _batch([THREE_SUBS], [[2, 2, 6]], goal=6), None,
                         feedback="sample", record=True)
    assert _pointers(roll) == [0, 0, 1, 2, 2, 2]
    assert [int(r["shift_gt"][0]) for r in roll.steps] == [0, 1, 1, 0, 0, 0]
    assert [bool(r["shift_valid"][0]) for r in roll.steps] == [True, True, True, False, False, False]
    # the labels seen in training are counted for calibration: 2 shifts in 3 valid steps
    assert agent.subinstr.label_counts.tolist() == [2.0, 3.0]


def test_shift_sampling_one_makes_the_training_pointer_follow_its_own_predictions(corridor):
    # the script never shifts: the ground truth would move the pointer after steps 1 and 2
    batch = _batch([THREE_SUBS], [[2, 2, 6]], goal=6)
    own = _agent([1, 2, 3, 2, 1], [-3.0] * 6, shift_sampling=1.0).train()
    roll = own.rollout(PanoramicEnv(corridor), batch, None, feedback="sample", record=True,
                       generator=torch.Generator().manual_seed(0))
    assert _pointers(roll) == [0, 0, 0, 0, 0, 0]
    # the label follows the pointer: sub-path 0 ends at 2, where steps 1 and 3 end and steps 2 and 4
    # begin; the STOP at 1 is neither
    assert [int(r["shift_gt"][0]) for r in roll.steps] == [0, 1, 1, 1, 1, 0]
    teacher = _agent([1, 2, 3, 2, 1], [-3.0] * 6, shift_sampling=0.0).train()
    assert _pointers(teacher.rollout(PanoramicEnv(corridor), batch, None, feedback="sample", record=True)) == \
        [0, 0, 1, 2, 2, 2]


def test_shift_sampling_draws_per_episode_from_the_generator(corridor):
    # 64 agents on the same route, p = 0.5: the episodes on their own predictions are the
    # generator's first 64 uniforms below 0.5
    b = 64
    agent = Agent(ScriptedWalker([[1, 2, 3]] * b, 4), SubInstructionConfig(hidden=4, count_embedding=2,
                                                                          shift_sampling=0.5)).train()
    agent.subinstr.forward = lambda *args: torch.full((b,), -3.0)
    batch = _batch([THREE_SUBS] * b, [[1, 2, 6]] * b, goal=6)
    roll = agent.rollout(PanoramicEnv(corridor), batch, None, feedback="sample", record=True,
                         generator=torch.Generator().manual_seed(7))
    own = (torch.rand(b, generator=torch.Generator().manual_seed(7)) < 0.5).numpy()
    assert 0 < own.sum() < b
    final = roll.steps[-1]["pointer"]
    assert np.array_equal(final == 0, own)  # own: never shifted; the others followed the truth to 2
    assert np.all(final[~own] == 2)
    # beside a device generator (CUDA in training), the host-side draws come from host_generator
    roll = agent.rollout(PanoramicEnv(corridor), batch, None, feedback="sample", record=True,
                         generator=torch.Generator().manual_seed(7), host_generator=torch.Generator().manual_seed(11))
    own_host = (torch.rand(b, generator=torch.Generator().manual_seed(11)) < 0.5).numpy()
    assert not np.array_equal(own_host, own)
    assert np.array_equal(roll.steps[-1]["pointer"] == 0, own_host)


def test_the_a2c_pass_follows_predicted_shifts_and_has_only_a2c_losses(corridor):
    batch = _batch([THREE_SUBS], [[2, 4, 6]], goal=6)
    agent = _agent([1, 2, 3, 4], [3.0, -3.0, -3.0, -3.0, -3.0]).train()
    roll = agent.rollout(PanoramicEnv(corridor), batch, None, feedback="sample", a2c=A2CConfig(), record=True)
    assert set(roll.losses) == {"a2c_policy", "a2c_value", "a2c_entropy"}
    assert _pointers(roll) == [0, 1, 1, 1, 1]  # the prediction at step 0, though the truth says step 1
    # teacher-forced in the A2C pass (agent.a2c_pointer=teacher): the truth, end 2 after step 1, end 4 after 3
    forced = _agent([1, 2, 3, 4], [3.0, -3.0, -3.0, -3.0, -3.0]).train()
    roll = forced.rollout(PanoramicEnv(corridor), batch, None, feedback="sample", a2c=A2CConfig(), record=True,
                          teacher_forced_shift=True)
    assert _pointers(roll) == [0, 0, 1, 1, 2]
    assert set(roll.losses) == {"a2c_policy", "a2c_value", "a2c_entropy"}


def test_the_imitation_pass_weights_the_shift_loss_as_asked():
    losses = {"action": torch.tensor(1.0), "shift": torch.tensor(2.0), "progress": torch.tensor(3.0)}
    separate = imitation_pass_weights(losses, 0.2, "separate")
    assert {k: float(v) for k, v in separate.items()} == pytest.approx({"action": 0.2, "shift": 2.0, "progress": 3.0})
    joint = imitation_pass_weights(losses, 0.2, "imitation")
    assert {k: float(v) for k, v in joint.items()} == pytest.approx({"action": 0.2, "shift": 0.4, "progress": 3.0})
    with pytest.raises(ValueError, match="agent.shift_weight"):
        imitation_pass_weights(losses, 0.2, "half")


def test_two_passes_logging_the_same_loss_is_an_error_not_an_overwrite():
    assert merge_pass_losses({"action": 1.0, "shift": 2.0}, {"a2c_policy": 3.0}) == \
        {"action": 1.0, "shift": 2.0, "a2c_policy": 3.0}
    with pytest.raises(RuntimeError, match="shift"):
        merge_pass_losses({"action": 1.0, "shift": 2.0}, {"a2c_policy": 3.0, "shift": 0.5})


@pytest.mark.parametrize("bad", [{"span": "all"}, {"calibration": "platt"}, {"shift_sampling": 1.5},
                                 {"min_steps": 0}, {"threshold": float("nan")}])
def test_an_unknown_module_option_is_refused_by_name(bad):
    name = next(iter(bad))
    with pytest.raises(ValueError, match=f"subinstr_module.{name}"):
        SubInstructionConfig(**bad)


def test_the_paper_module_is_the_default_and_any_variant_is_not():
    assert SubInstructionConfig().is_paper
    for variant in ({"span": "current_next"}, {"shift_sampling": 0.5}, {"calibration": "prior"}, {"min_steps": 2}):
        assert not dataclasses.replace(SubInstructionConfig(), **variant).is_paper


def test_a_checkpoint_written_before_the_label_counts_existed_loads_with_none_recorded(tmp_path):
    from fgr2r.errors import DataError
    from fgr2r.run.checkpoint import load_weights

    trained = _agent([1], [1.0])
    trained.subinstr.label_counts.copy_(torch.tensor([2.0, 9.0], dtype=torch.float64))
    old = {k: v for k, v in trained.state_dict().items() if not k.endswith("label_counts")}
    fresh = _agent([1], [1.0])
    fresh.subinstr.label_counts.fill_(7.0)
    load_weights(fresh, old, tmp_path / "old.pt")
    assert fresh.subinstr.label_counts.tolist() == [0.0, 0.0]
    assert all(torch.equal(fresh.state_dict()[k], v) for k, v in old.items())
    # a weight (not the optional buffer) missing is still refused
    with pytest.raises(DataError, match="no sub-instruction module"):
        load_weights(fresh, {k: v for k, v in old.items() if "w_c0" not in k}, tmp_path / "old.pt")
