"""The agent skeleton shared by every backbone: rollout, feedback, losses, per-step records.

A backbone (Seq2Seq, Self-Monitoring, ...) is an ``nn.Module`` implementing :class:`Backbone`:
it encodes the instruction, turns an environment observation into tensors, and takes one
decoder step with a given word mask. The skeleton owns everything else: choosing actions
(``teacher | sample | argmax``), the imitation loss, the backbone's auxiliary losses, and the
sub-instruction module when there is one (the word mask comes from the current
sub-instruction; the shifting module reads the backbone's state after each step). So a new
backbone is one new file, and the module is never copied into it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

from fgr2r.agents.batch import Batch
from fgr2r.data.features import FeatureTable
from fgr2r.models.subinstr import (
    SubInstructionConfig,
    SubInstructionModule,
    balanced_shift_loss,
    shift_targets,
)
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
    """Advantage actor-critic on a sampled rollout (EnvDrop, ``shared/docs/agents.md`` §4.5).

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
    """A backbone, with the sub-instruction module plugged in when ``subinstr`` is on."""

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
        argmax. ``teacher_forced_shift`` (default: when training without ``a2c``) advances the
        sub-instruction pointer on the ground-truth shift signal; otherwise on the predicted one.

        Losses: by default imitation (the teacher's action, whatever is executed), the
        backbone's auxiliary losses and the shift loss. With ``a2c`` the rollout is a
        reinforcement pass instead: only the A2C losses (``a2c_policy``, ``a2c_value``,
        ``a2c_entropy``), no imitation and no shift loss (the paper trains shifting on the
        teacher-forced branch only), and the pointer follows the predicted shifts.

        ``generator`` (on the model's device) samples actions; ``host_generator`` (a CPU one) draws
        what is drawn on the host: the balanced shift sample and scheduled sampling's episodes.
        It defaults to ``generator`` when that is a CPU generator, else torch's default one.
        """
        if feedback not in FEEDBACKS:
            raise ValueError(f"unknown feedback '{feedback}'; known: {', '.join(FEEDBACKS)}")
        if a2c is not None and feedback == "teacher":
            raise ValueError("A2C needs the policy's own actions: feedback=sample (or argmax)")
        bb, mod = self.backbone, self.subinstr
        if teacher_forced_shift is None:
            teacher_forced_shift = self.training and a2c is None
        imitation = a2c is None and (self.training or feedback == "teacher")
        device = batch.ids.device
        if host_generator is None and generator is not None and generator.device.type == "cpu":
            host_generator = generator
        obs = env.reset_arrays(batch.start, batch.goal, batch.heading)
        first_obs = obs
        text, state = bb.encode(batch)
        b = len(batch)
        losses: dict[str, torch.Tensor] = {}
        records: list[dict[str, np.ndarray]] = []
        if mod is not None:
            if batch.spans is None:
                raise ValueError("subinstr=true needs a batch with sub-instruction spans")
            count = batch.sub_count
            # the pointer lives on the host (its bookkeeping runs there) and is copied to the device
            ptr_np, cnt_np = np.zeros(b, dtype=np.int64), count.cpu().numpy()
            pointer = to_device(ptr_np, device)
            positions = env.graph.positions
            boundary_prev = np.full((b, batch.spans.shape[1]), -1, dtype=np.int64)  # for re-reading
            steps_under = np.zeros(b, dtype=np.int64)  # actions taken under the current sub-instruction
            # scheduled sampling: these episodes' pointers follow their own predictions in training
            own_pointer = np.zeros(b, dtype=bool)
            if teacher_forced_shift and self.training and mod.cfg.shift_sampling > 0:
                own_pointer = (torch.rand(b, generator=host_generator) < mod.cfg.shift_sampling).numpy()
        if a2c is not None:
            log_probs, entropies, values, rewards, masks = [], [], [], [], []
            stopped = np.zeros(b, dtype=bool)
        for t in range(bb.max_steps):
            active_np = ~obs.ended
            active = to_device(active_np, device)
            # the (global, under DDP) number of agents still going: every rank stops together
            denom = self.counts.reduce(active.sum().float())
            if not self.counts.anyone_going(active_np, denom):
                break
            inp = bb.observe(obs, features)
            word_mask = text.mask if mod is None else mod.word_mask(batch.spans, pointer, count, batch.eos)
            out = bb.step(text, word_mask, inp, state)
            if imitation:
                # rows of the active agents, from the host's mask: a boolean index would read back
                rows = to_device(np.flatnonzero(active_np), device)
                ce = F.cross_entropy(out.logits[rows], inp.teacher[rows], reduction="sum") / denom
                losses["action"] = losses.get("action", 0.0) + ce
                for name, value in bb.auxiliary_losses(out, obs, first_obs, rows, denom, t).items():
                    losses[name] = losses.get(name, 0.0) + value
            stop = bb.stop_action(inp)
            action = self._choose(out.logits, inp.teacher, feedback, generator)
            action = torch.where(active, action, stop)
            before = obs.viewpoint
            if a2c is not None:
                logp = torch.log_softmax(out.logits, -1)  # (B, A), -inf on invalid actions
                log_probs.append(logp.gather(1, action[:, None]).squeeze(1))
                # zeros, not -inf, on invalid actions: p log p there would make NaN gradients
                safe = logp.masked_fill(~inp.valid, 0.0)
                entropies.append(-(safe.exp() * safe * inp.valid).sum(1))
                values.append(bb.value(out))
                masks.append(active.float())
                distance_before = obs.distance_to_goal
            if mod is not None:
                shift_logit = mod(out.h, out.c, bb.chosen_visual(out, inp, action), out.attended, pointer, count)
            env_action = bb.env_actions(action, inp, obs)
            if a2c is not None:  # from the host's actions: no second read-back of the device's
                now_stopped = env.is_stop(env_action) & active_np
            state = bb.commit(out, inp, action)
            obs = env.step(env_action)
            rec = {"viewpoint": before, "action": action.cpu().numpy(), "active": active_np} if record else None
            if a2c is not None:
                stopped |= now_stopped
                reward = a2c_rewards(distance_before, obs.distance_to_goal, now_stopped, active_np, a2c)
                rewards.append(to_device(reward, device))
                if record:
                    rec["reward"] = reward
            if mod is not None:
                gt = shift_targets(positions, before, obs.viewpoint, batch.sub_ends, ptr_np, cnt_np,
                                   mod.cfg.radius, mod.cfg.max_shift_per_step)
                # the pointer can move while a later sub-instruction remains; the ground truth
                # (loss, teacher forcing, statistics) exists only where the sub-path end is known —
                # predicted shifting must not depend on it (the test split has no sub-paths)
                can_move = active_np & (ptr_np < cnt_np - 1)
                can_shift = can_move & (batch.sub_ends[np.arange(b), ptr_np] >= 0)
                if self.training and a2c is None:
                    # labels and valid steps stay on the host: the balanced sample is drawn there
                    gt_host, valid_host = torch.from_numpy((gt > 0).astype(np.float32)), torch.from_numpy(can_shift)
                    mod.record_labels(gt_host, valid_host.float())
                    bce = balanced_shift_loss(shift_logit, gt_host, valid_host, generator=host_generator)
                    if bce is not None:
                        losses["shift"] = losses.get("shift", 0.0) + mod.cfg.loss_weight * bce
                shift_logit = shift_logit.detach()
                prob = mod.shift_probability(shift_logit)
                steps_under += active_np
                predicted = mod.decide(prob, to_device(can_move, device),
                                       to_device(steps_under, device)).cpu().numpy()
                # the pointer's bookkeeping runs on the host (the one read-back a step is `predicted`)
                step_shift = np.where(own_pointer, predicted, gt * can_shift) if teacher_forced_shift \
                    else predicted.astype(np.int64)
                new_pointer = np.minimum(ptr_np + step_shift, cnt_np - 1)
                moved = new_pointer > ptr_np
                steps_under[moved] = 0
                boundary_prev[np.arange(b)[moved], new_pointer[moved]] = before[moved]
                if mod.cfg.reread_on_backtrack and not teacher_forced_shift:
                    back = (~moved) & (ptr_np > 0) & (obs.viewpoint == boundary_prev[np.arange(b), ptr_np]) & active_np
                    new_pointer = new_pointer - back.astype(np.int64)
                    steps_under[back] = 0
                if record:
                    rec.update(pointer=ptr_np, shift_prob=prob.cpu().numpy(), shift_pred=predicted,
                               shift_gt=gt, shift_valid=can_shift)
                ptr_np = new_pointer
                pointer = to_device(ptr_np, device)
            if record:
                rec["text_attention"] = out.text_attention.detach().cpu().numpy()
                records.append(rec)
        if a2c is not None and rewards:
            last_value = torch.zeros(b, device=device)
            if not stopped.all():  # ran out of steps: bootstrap from the critic of one more step
                with torch.no_grad():
                    word_mask = text.mask if mod is None else mod.word_mask(batch.spans, pointer, count, batch.eos)
                    extra = bb.step(text, word_mask, bb.observe(obs, features), state)
                    last_value = bb.value(extra) * to_device(~stopped, device)
            losses.update(a2c_losses(log_probs, entropies, values, rewards, masks, last_value, a2c,
                                     self.counts.reduce))
        return Rollout(losses, env.trajectories(), env.trajectory_indices(), records)

    @staticmethod
    def _choose(logits: torch.Tensor, teacher: torch.Tensor, feedback: str,
                generator: torch.Generator | None) -> torch.Tensor:
        if feedback == "teacher":
            return teacher
        if feedback == "argmax":
            return logits.argmax(-1)
        probs = torch.softmax(logits.detach(), -1)
        return torch.multinomial(probs, 1, generator=generator).squeeze(1)
