"""The sub-instruction pointer: which sub-instruction each agent of a batch reads, step by step.

One :class:`SubInstructionPointer` lives for one batch rollout beside the
:class:`~fgr2r.models.subinstr.SubInstructionModule`. Its state is on the host (numpy), because
its bookkeeping (labels from graph positions, re-reading, scheduled sampling's draws) runs there;
a device mirror of the current sub-instruction feeds the module's inputs. Per step the rollout
asks for the words to attend (:meth:`word_mask`) and the shift logit (:meth:`shift_logit`),
then, once the environment has moved, hands the logit to :meth:`advance`, which

1. computes the step's ground truth (:meth:`labels`: sub-instructions completed by the action,
   whether the pointer can move, whether the truth is known),
2. in imitation training, the balanced shift loss on it (:meth:`shift_loss`),
3. the predicted shifts (:meth:`decide`: p^s above the threshold, at least ``min_steps``
   actions under the current sub-instruction; the one read-back of a step),
4. how far each agent's pointer moves (:meth:`step_shift`: the ground truth under teacher
   forcing, except for scheduled sampling's episodes; the prediction otherwise),
5. and moves it (:meth:`move`: never past the last sub-instruction; with
   ``reread_on_backtrack`` and a predicted pointer, back one sub-instruction when the agent
   returns to the viewpoint it left when it entered the current one).

A new shifting rule is a subclass overriding :meth:`decide` or :meth:`step_shift` (or
:meth:`move`); the rollout does not change.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import torch

from fgr2r.models.subinstr import (
    SubInstructionModule,
    balanced_shift_loss,
    shift_targets,
)
from fgr2r.transfers import to_device

if TYPE_CHECKING:
    from fgr2r.agents.batch import Batch


def can_move(position: np.ndarray, count: np.ndarray) -> np.ndarray:
    """(N,) bool: a later sub-instruction remains after ``position`` (of ``count``); a pointer may
    shift only then, predicted or not (the rollout, and pragmatic inference's search)."""
    return position < count - 1


def moved_to(position: np.ndarray, shift: np.ndarray, count: np.ndarray) -> np.ndarray:
    """(N,) int64: the sub-instruction after passing ``shift`` of them from ``position``, never past
    the last of ``count``."""
    return np.minimum(position + shift, count - 1)


@dataclass
class ShiftLabels:
    """One step's ground truth, on the host. ``targets`` (B,) int64: sub-instructions the step's
    action completes (0..``max_shift_per_step``); ``can_move`` (B,) bool: the agent is going and a
    later sub-instruction remains; ``can_shift`` (B,) bool: also the current sub-path's end is
    known, so the truth exists (loss, teacher forcing, statistics). Predicted shifting depends
    on ``can_move`` only: the test split has no sub-paths."""

    targets: np.ndarray
    can_move: np.ndarray
    can_shift: np.ndarray


class SubInstructionPointer:
    """The pointer of one batch rollout (see the module docstring).

    ``module`` the sub-instruction module; ``batch`` with its sub-instruction ``spans``,
    ``sub_count``, ``sub_ends`` and ``eos``; ``positions`` (V, 3) metres, the graph's viewpoint
    positions; ``teacher_forced``: the pointer follows the ground-truth shifts (else the
    predicted ones); ``training``: the rollout trains (scheduled sampling draws its episodes);
    ``learn``: the rollout returns the shift loss (imitation training); ``generator`` (CPU) draws
    scheduled sampling's episodes and the balanced loss's samples.
    """

    def __init__(self, module: SubInstructionModule, batch: Batch, positions: np.ndarray, teacher_forced: bool,
                 training: bool, learn: bool, generator: torch.Generator | None = None):
        if batch.spans is None:
            raise ValueError("subinstr=true needs a batch with sub-instruction spans")
        self.module, self.cfg, self.batch, self.positions = module, module.cfg, batch, positions
        self.teacher_forced, self.learn, self.generator = teacher_forced, learn, generator
        b = len(batch)
        self.rows = np.arange(b)
        self.count = batch.sub_count  # (B,) long, on the device
        self.count_np = self.count.cpu().numpy()
        self.position = np.zeros(b, dtype=np.int64)  # (B,) the current sub-instruction; never changed in place
        self.on_device = to_device(self.position, batch.ids.device)
        # the viewpoint each agent left when it entered each sub-instruction (-1: not entered), for re-reading
        self.entered_from = np.full((b, batch.spans.shape[1]), -1, dtype=np.int64)
        self.steps_under = np.zeros(b, dtype=np.int64)  # actions taken under the current sub-instruction
        # scheduled sampling: these episodes' pointers follow their own predictions in training
        self.own = np.zeros(b, dtype=bool)
        if teacher_forced and training and self.cfg.shift_sampling > 0:
            self.own = (torch.rand(b, generator=generator) < self.cfg.shift_sampling).numpy()

    def word_mask(self) -> torch.Tensor:
        """(B, L) bool: the encoder positions each agent attends to now (``span``)."""
        return self.module.word_mask(self.batch.spans, self.on_device, self.count, self.batch.eos)

    def shift_logit(self, h: torch.Tensor, m: torch.Tensor, visual: torch.Tensor, attended: torch.Tensor) -> torch.Tensor:
        """The module's shift logits (B,) from the backbone's state and memory h, m (B, state_dim),
        v^a_t (B, visual_dim) and x_hat (B, text_dim) at the current sub-instruction."""
        return self.module(h, m, visual, attended, self.on_device, self.count)

    def labels(self, before: np.ndarray, after: np.ndarray, active: np.ndarray) -> ShiftLabels:
        """The ground truth of a step from the (B,) global viewpoints ``before`` and ``after`` its
        action; ``active`` (B,) bool the agents that acted."""
        targets = shift_targets(self.positions, before, after, self.batch.sub_ends, self.position, self.count_np,
                                self.cfg.radius, self.cfg.max_shift_per_step)
        going = active & can_move(self.position, self.count_np)
        can_shift = going & (self.batch.sub_ends[self.rows, self.position] >= 0)
        return ShiftLabels(targets, going, can_shift)

    def shift_loss(self, logit: torch.Tensor, labels: ShiftLabels) -> torch.Tensor | None:
        """``loss_weight`` times the balanced BCE of the shift ``logit`` (B,) on ``labels`` (None
        when a class is absent); the labels are counted for ``calibration=prior``. Labels and
        valid steps stay on the host: the balanced sample is drawn there."""
        targets, valid = torch.from_numpy((labels.targets > 0).astype(np.float32)), torch.from_numpy(labels.can_shift)
        self.module.record_labels(targets, valid.float())
        bce = balanced_shift_loss(logit, targets, valid, generator=self.generator)
        return None if bce is None else self.cfg.loss_weight * bce

    def decide(self, prob: torch.Tensor, labels: ShiftLabels) -> np.ndarray:
        """Predicted shifts (B,) bool on the host from p^s ``prob`` (B,) on the device (read back:
        the one host sync of a step). ``steps_under`` already counts this step's action."""
        device = self.on_device.device
        return self.module.decide(prob, to_device(labels.can_move, device), to_device(self.steps_under, device)).cpu().numpy()

    def step_shift(self, predicted: np.ndarray, labels: ShiftLabels) -> np.ndarray:
        """How many sub-instructions each pointer passes this step (B,) int64: under teacher
        forcing the ground truth where it is known (scheduled sampling's episodes: their
        prediction), else the prediction."""
        if not self.teacher_forced:
            return predicted.astype(np.int64)
        return np.where(self.own, predicted, labels.targets * labels.can_shift)

    def move(self, shift: np.ndarray, before: np.ndarray, after: np.ndarray, active: np.ndarray) -> None:
        """Pass ``shift`` (B,) sub-instructions (not beyond the last); with ``reread_on_backtrack``
        and a predicted pointer, an agent that did not shift and is back at the viewpoint it left
        on entering the current sub-instruction reads the previous one again."""
        new = moved_to(self.position, shift, self.count_np)
        moved = new > self.position
        self.steps_under[moved] = 0
        self.entered_from[self.rows[moved], new[moved]] = before[moved]
        if self.cfg.reread_on_backtrack and not self.teacher_forced:
            back = (~moved) & (self.position > 0) & (after == self.entered_from[self.rows, self.position]) & active
            new = new - back.astype(np.int64)
            self.steps_under[back] = 0
        self.position = new
        self.on_device = to_device(new, self.on_device.device)

    def advance(self, logit: torch.Tensor, before: np.ndarray, after: np.ndarray, active: np.ndarray,
                record: bool = False) -> tuple[torch.Tensor | None, dict[str, np.ndarray]]:
        """One step after the environment moved: ``logit`` (B,) the step's :meth:`shift_logit`,
        ``before``/``after`` (B,) global viewpoints, ``active`` (B,) bool. -> (the weighted shift
        loss when learning and both classes are present, else None; with ``record`` the step's
        records: ``pointer`` before the step, ``shift_prob``, ``shift_pred``, ``shift_gt``,
        ``shift_valid``)."""
        labels = self.labels(before, after, active)
        loss = self.shift_loss(logit, labels) if self.learn else None
        prob = self.module.shift_probability(logit.detach())
        self.steps_under += active
        predicted = self.decide(prob, labels)
        records = {}
        if record:
            records = {"pointer": self.position, "shift_prob": prob.cpu().numpy(), "shift_pred": predicted,
                       "shift_gt": labels.targets, "shift_valid": labels.can_shift}
        self.move(self.step_shift(predicted, labels), before, after, active)
        return loss, records
