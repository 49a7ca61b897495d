"""The agent skeleton shared by every backbone: rollout, feedback, losses, per-step records.

A backbone (Seq2Seq, Self-Monitoring, ...) is an ``nn.Module`` implementing :class:`Backbone`:
it encodes the instruction, turns an environment observation into tensors, and takes one
decoder step with a given word mask. The skeleton owns everything else: choosing actions
(``teacher | sample | argmax``), the imitation loss, the backbone's auxiliary losses, and the
sub-instruction module when there is one (the word mask comes from the current
sub-instruction; the shifting module reads the backbone's state after each step). So a new
backbone is one new file, and the module is never copied into it.

The rollout is the official codes' loop (observe, step, loss, choose, move) with two helpers
beside it: the sub-instruction pointer (:class:`~fgr2r.models.pointer.SubInstructionPointer`,
one call before the environment's step and one after) and, in an A2C pass, :class:`A2CSteps`.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

from fgr2r.agents.batch import Batch
from fgr2r.data.features import FeatureTable
from fgr2r.models.pointer import SubInstructionPointer
from fgr2r.models.subinstr import SubInstructionConfig, SubInstructionModule
from fgr2r.transfers import to_device

FEEDBACKS = ("teacher", "sample", "argmax")


@dataclass
class StepInput:
    """A backbone's tensors for one step. ``valid`` (B, A) bool actions; ``teacher`` (B,) long
    the teacher's action; ``extra`` anything else the backbone keeps (features, angles)."""

    valid: torch.Tensor
    teacher: torch.Tensor
    extra: dict[str, Any] = field(default_factory=dict)


@dataclass
class StepOutput:
    """``logits`` (B, A) (-inf on invalid actions); ``h``/``c`` (B, H) the LSTM state and memory
    after the step; ``attended`` (B, C) the attended instruction vector; ``text_attention``
    (B, L); ``state`` whatever the backbone carries to the next step; ``extra`` e.g. the progress
    estimate."""

    logits: torch.Tensor
    h: torch.Tensor
    c: torch.Tensor
    attended: torch.Tensor
    text_attention: torch.Tensor
    state: Any
    extra: dict[str, Any] = field(default_factory=dict)


class Backbone(nn.Module):
    """The interface a backbone implements (see the module docstring).

    Class attributes: ``action_space`` ("panoramic" or "lowlevel"), ``state_dim`` (h_t, m_t),
    ``visual_dim`` (v^a_t), ``text_dim`` (x_hat); instance attributes ``scheme`` (the
    instruction encoding), ``specials`` (vocabulary special tokens) and ``max_steps``.
    """

    action_space: str = "panoramic"

    def encode(self, batch: Batch):
        """-> (text, state): encoded instruction (with ``.mask`` (B, L)) and the initial state."""
        raise NotImplementedError

    def observe(self, obs, features: FeatureTable) -> StepInput:
        raise NotImplementedError

    def step(self, text, word_mask: torch.Tensor, inp: StepInput, state) -> StepOutput:
        raise NotImplementedError

    def chosen_visual(self, out: StepOutput, inp: StepInput, action: torch.Tensor) -> torch.Tensor:
        """v^a_t (B, visual_dim): the visual feature in the direction of ``action``."""
        raise NotImplementedError

    def commit(self, out: StepOutput, inp: StepInput, action: torch.Tensor):
        """The state carried to the next step once ``action`` (B,) is chosen."""
        return out.state

    def env_actions(self, action: torch.Tensor, inp: StepInput, obs) -> np.ndarray:
        """Model actions (B,) -> the environment's actions."""
        raise NotImplementedError

    def stop_action(self, inp: StepInput) -> torch.Tensor:
        """The index of STOP for each agent (B,)."""
        raise NotImplementedError

    def value(self, out: StepOutput) -> torch.Tensor:
        """The critic's estimate (B,) of the discounted return from this step (A2C backbones)."""
        raise NotImplementedError(f"{type(self).__name__} has no critic: A2C (agent.recipe=il_a2c) needs one")

    def auxiliary_losses(self, out: StepOutput, obs, first_obs, active: torch.Tensor,
                         denom: torch.Tensor, t: int) -> dict[str, torch.Tensor]:
        """Extra losses of step ``t`` (0-based; e.g. the progress monitor), weighted, summed over
        the ``active`` agents (an index of the batch: (n,) long rows, as the rollout passes, or a
        (B,) bool mask) and divided by ``denom``."""
        return {}


@dataclass(frozen=True)
class A2CConfig:
    """Advantage actor-critic on a sampled rollout (EnvDrop's stage 1, ``r2r_src/agent.py`` ``rollout``).

    Rewards: a move earns +1 when it brings the agent closer to the goal (graph distance), -1
    when farther (0 when neither); STOP earns +``success_reward`` within ``success_distance``
    metres of the goal and -``success_reward`` otherwise; nothing after the episode ends. An agent
    still going after the last step is bootstrapped with the (detached) critic of one more step.
    Returns R_t = r_t + gamma R_{t+1}; the loss per live step is
    -log pi(a_t) (R_t - V_t).detach() + value_weight (R_t - V_t)^2 - entropy_weight H(pi_t),
    summed and divided by the number of live steps.
    """

    gamma: float = 0.9
    entropy_weight: float = 0.01
    value_weight: float = 0.5
    success_reward: float = 2.0
    success_distance: float = 3.0  # metres


def a2c_rewards(before: np.ndarray, after: np.ndarray, stopped: np.ndarray, active: np.ndarray,
                cfg: A2CConfig) -> np.ndarray:
    """One step's rewards (B,) float32 from the distances to the goal (metres) ``before`` and
    ``after`` the step; ``stopped`` (B,) bool the agent chose STOP; ``active`` (B,) bool it was
    still going."""
    move = np.sign(before - after)
    stop = np.where(before < cfg.success_distance, cfg.success_reward, -cfg.success_reward)
    return (np.where(stopped, stop, move) * active).astype(np.float32)


def a2c_losses(log_probs, entropies, values, rewards, masks, last_value, cfg: A2CConfig,
               count_reducer=lambda n: n) -> dict[str, torch.Tensor]:
    """The A2C losses from per-step lists of (B,) tensors: ``log_probs`` of the taken actions,
    policy ``entropies``, critic ``values``, ``rewards`` and live ``masks`` (float); ``last_value``
    (B,) the bootstrap (zeros for agents that stopped). -> policy, value and entropy terms."""
    ret = last_value.detach()
    policy = value = entropy = 0.0
    for t in range(len(rewards) - 1, -1, -1):
        ret = rewards[t] + cfg.gamma * ret
        advantage = ret - values[t]
        policy = policy + (-log_probs[t] * advantage.detach() * masks[t]).sum()
        value = value + (advantage.pow(2) * masks[t]).sum()
        entropy = entropy + (entropies[t] * masks[t]).sum()
    # the (global, under DDP) number of live steps
    total = count_reducer(torch.stack(masks).sum()).clamp(min=1.0)
    return {"a2c_policy": policy / total, "a2c_value": cfg.value_weight * value / total,
            "a2c_entropy": -cfg.entropy_weight * entropy / total}


class A2CSteps:
    """An A2C pass's per-step terms, gathered as the rollout goes (see :class:`A2CConfig`):
    :meth:`act` once the action is chosen, :meth:`reward` once the environment has moved, and
    :meth:`losses` at the end. ``b`` agents; ``device`` the model's."""

    def __init__(self, cfg: A2CConfig, b: int, device: torch.device):
        self.cfg, self.device = cfg, device
        self.log_probs, self.entropies, self.values, self.rewards, self.masks = [], [], [], [], []
        self.stopped = np.zeros(b, dtype=bool)  # agents that chose STOP
        self.distance = None  # metres to the goal before the step's action

    def act(self, logits: torch.Tensor, valid: torch.Tensor, action: torch.Tensor, active: torch.Tensor,
            value: torch.Tensor, distance: np.ndarray) -> None:
        """``logits`` (B, A) (-inf on invalid actions), ``valid`` (B, A) bool, the chosen ``action``
        (B,), ``active`` (B,) bool, the critic's ``value`` (B,) and the host's ``distance`` (B,)
        metres to the goal before the action."""
        logp = torch.log_softmax(logits, -1)  # (B, A), -inf on invalid actions
        self.log_probs.append(logp.gather(1, action[:, None]).squeeze(1))
        # zeros, not -inf, on invalid actions: p log p there would make NaN gradients
        safe = logp.masked_fill(~valid, 0.0)
        self.entropies.append(-(safe.exp() * safe * valid).sum(1))
        self.values.append(value)
        self.masks.append(active.float())
        self.distance = distance

    def reward(self, stopped: np.ndarray, distance: np.ndarray, active: np.ndarray) -> np.ndarray:
        """The step's rewards (B,) float32 (kept, and returned for the records): ``stopped`` (B,)
        bool the agents that chose STOP now, ``distance`` (B,) metres to the goal after the step,
        ``active`` (B,) bool the agents that acted."""
        self.stopped |= stopped
        reward = a2c_rewards(self.distance, distance, stopped, active, self.cfg)
        self.rewards.append(to_device(reward, self.device))
        return reward

    def losses(self, bootstrap: Callable[[], torch.Tensor], count_reducer=lambda n: n) -> dict[str, torch.Tensor]:
        """:func:`a2c_losses`; agents still going after the last step are bootstrapped with
        ``bootstrap()`` (B,), the critic of one more step (run without gradients)."""
        last_value = torch.zeros(len(self.stopped), device=self.device)
        if not self.stopped.all():
            with torch.no_grad():
                last_value = bootstrap() * to_device(~self.stopped, self.device)
        return a2c_losses(self.log_probs, self.entropies, self.values, self.rewards, self.masks, last_value,
                          self.cfg, count_reducer)


def _add(losses: dict[str, torch.Tensor], step: dict[str, torch.Tensor]) -> None:
    """Add one step's losses to the rollout's sums, in place."""
    for name, value in step.items():
        losses[name] = losses.get(name, 0.0) + value


@dataclass
class Rollout:
    """What one batch rollout produced. ``losses`` maps names (``action``, ``shift``,
    ``progress``...) to scalars summed over steps; ``trajectories`` are leaderboard lists;
    ``steps`` per-step records (numpy) when asked for."""

    losses: dict[str, torch.Tensor]
    trajectories: list[list[list]]
    paths: list[list[int]]
    steps: list[dict[str, np.ndarray]]

    @property
    def loss(self) -> torch.Tensor:
        return sum(self.losses.values())


class LocalCounts:
    """How many agents a per-step mean divides by, and whether any is still going, in one process."""

    def reduce(self, count: torch.Tensor) -> torch.Tensor:
        """The count itself."""
        return count

    def anyone_going(self, active: np.ndarray, count: torch.Tensor) -> bool:
        """From the host's (B,) ``active`` mask: no read-back of ``count``."""
        return bool(active.any())


class Agent(nn.Module):
    """A backbone, with the sub-instruction module plugged in when ``subinstr`` is on.

    ``pointer_type`` is the rule that moves the sub-instruction pointer in a rollout: a subclass
    of :class:`~fgr2r.models.pointer.SubInstructionPointer` changes it without touching the rollout."""

    pointer_type: type[SubInstructionPointer] = SubInstructionPointer

    def __init__(self, backbone: Backbone, subinstr: SubInstructionConfig | None = None):
        super().__init__()
        self.backbone = backbone
        # How many agents a per-step mean divides by. Under DistributedDataParallel this is the
        # global count over the world size, so that DDP's gradient average equals the
        # single-process mean over the global batch, and every rank stops together
        # (fgr2r.train.distributed.GlobalCounts).
        self.counts = LocalCounts()
        self.subinstr_cfg = subinstr
        self.subinstr = None
        if subinstr is not None:
            self.subinstr = SubInstructionModule(subinstr, backbone.state_dim, backbone.visual_dim, backbone.text_dim)

    def forward(self, *args, **kwargs) -> Rollout:
        """``rollout``: DistributedDataParallel synchronises gradients through ``forward``."""
        return self.rollout(*args, **kwargs)

    @property
    def uses_sub_instructions(self) -> bool:
        return self.subinstr is not None

    def rollout(self, env, batch: Batch, features: FeatureTable, feedback: str = "sample",
                generator: torch.Generator | None = None, teacher_forced_shift: bool | None = None,
                record: bool = False, a2c: A2CConfig | None = None,
                host_generator: torch.Generator | None = None) -> Rollout:
        """Run one batch of episodes to the end.

        ``feedback`` picks the executed action: the teacher's, a sample from the policy, or its
        argmax. Losses: imitation (the teacher's action, whatever is executed), the backbone's
        auxiliary losses and the shift loss; with ``a2c`` a reinforcement pass instead, with the
        A2C losses only (the paper trains shifting on the teacher-forced branch only). The
        sub-instruction pointer (:class:`~fgr2r.models.pointer.SubInstructionPointer`) follows
        the ground-truth shifts when ``teacher_forced_shift`` (default: training without
        ``a2c``), else the predicted ones. ``generator`` (on the model's device) samples actions;
        ``host_generator`` (CPU) draws what is drawn on the host (the balanced shift sample,
        scheduled sampling's episodes), by default ``generator`` when that is a CPU one.
        """
        if feedback not in FEEDBACKS:
            raise ValueError(f"unknown feedback '{feedback}'; known: {', '.join(FEEDBACKS)}")
        if a2c is not None and feedback == "teacher":
            raise ValueError("A2C needs the policy's own actions: feedback=sample (or argmax)")
        bb, device = self.backbone, batch.ids.device
        if teacher_forced_shift is None:
            teacher_forced_shift = self.training and a2c is None
        imitation = a2c is None and (self.training or feedback == "teacher")
        if host_generator is None and generator is not None and generator.device.type == "cpu":
            host_generator = generator
        obs = first_obs = env.reset_arrays(batch.start, batch.goal, batch.heading)
        text, state = bb.encode(batch)
        pointer = None if self.subinstr is None else self.pointer_type(
            self.subinstr, batch, env.graph.positions, teacher_forced_shift, self.training,
            learn=self.training and a2c is None, generator=host_generator)
        word_mask = (lambda: text.mask) if pointer is None else pointer.word_mask
        reinforce = None if a2c is None else A2CSteps(a2c, len(batch), device)
        losses: dict[str, torch.Tensor] = {}
        records: list[dict[str, np.ndarray]] = []
        for t in range(bb.max_steps):
            active_np = ~obs.ended
            active = to_device(active_np, device)
            # the (global, under DDP) number of agents still going: every rank stops together
            denom = self.counts.reduce(active.sum().float())
            if not self.counts.anyone_going(active_np, denom):
                break
            inp = bb.observe(obs, features)
            out = bb.step(text, word_mask(), inp, state)
            if imitation:
                _add(losses, self._imitation_losses(out, inp, obs, first_obs, active_np, denom, t))
            action = torch.where(active, self._choose(out.logits, inp.teacher, feedback, generator),
                                 bb.stop_action(inp))
            if reinforce is not None:
                reinforce.act(out.logits, inp.valid, action, active, bb.value(out), obs.distance_to_goal)
            if pointer is not None:
                shift_logit = pointer.shift_logit(out.h, out.c, bb.chosen_visual(out, inp, action), out.attended)
            before, env_action = obs.viewpoint, bb.env_actions(action, inp, obs)
            state = bb.commit(out, inp, action)
            obs = env.step(env_action)
            rec = {"viewpoint": before, "action": action.cpu().numpy(), "active": active_np} if record else {}
            if reinforce is not None:  # STOP from the host's actions: no second read-back of the device's
                rec["reward"] = reinforce.reward(env.is_stop(env_action) & active_np, obs.distance_to_goal, active_np)
            if pointer is not None:
                shift_loss, pointer_records = pointer.advance(shift_logit, before, obs.viewpoint, active_np, record)
                _add(losses, {} if shift_loss is None else {"shift": shift_loss})
                rec.update(pointer_records)
            if record:
                rec["text_attention"] = out.text_attention.detach().cpu().numpy()
                records.append(rec)
        if reinforce is not None and reinforce.rewards:  # bootstrap: the critic of one more step
            losses.update(reinforce.losses(lambda: bb.value(bb.step(text, word_mask(), bb.observe(obs, features), state)),
                                           self.counts.reduce))
        return Rollout(losses, env.trajectories(), env.trajectory_indices(), records)

    def _imitation_losses(self, out: StepOutput, inp: StepInput, obs, first_obs, active_np: np.ndarray,
                          denom: torch.Tensor, t: int) -> dict[str, torch.Tensor]:
        """Step ``t``'s imitation loss (the teacher's action, summed over the agents still going,
        over ``denom``) and the backbone's auxiliary losses."""
        # rows of the active agents, from the host's mask: a boolean index would read back
        rows = to_device(np.flatnonzero(active_np), out.logits.device)
        ce = F.cross_entropy(out.logits[rows], inp.teacher[rows], reduction="sum") / denom
        return {"action": ce, **self.backbone.auxiliary_losses(out, obs, first_obs, rows, denom, t)}

    @staticmethod
    def _choose(logits: torch.Tensor, teacher: torch.Tensor, feedback: str,
                generator: torch.Generator | None) -> torch.Tensor:
        if feedback == "teacher":
            return teacher
        if feedback == "argmax":
            return logits.argmax(-1)
        probs = torch.softmax(logits.detach(), -1)
        return torch.multinomial(probs, 1, generator=generator).squeeze(1)
