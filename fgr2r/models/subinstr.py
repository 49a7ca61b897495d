"""The sub-instruction module (Hong et al., EMNLP 2020): written once, plugged into every backbone.

Two parts:

- **Sub-instruction attention**: the backbone's own textual attention, restricted to the words of
  the current sub-instruction: :meth:`SubInstructionModule.word_mask` gives the (B, L) mask the
  backbone attends with, so its usual query and attended vector x_hat_i are unchanged otherwise.
- **Shifting module**: h^c_t = sigmoid(W_c1 [W_c0 h_t ; v^a_t ; x_hat_i]) * tanh(m_t) and
  p^s_t = sigmoid(W_c2 [W_c3 e_t ; h^c_t]), with h_t, m_t the backbone's LSTM state and memory,
  v^a_t the visual feature in the direction of the action chosen at step t, and e_t a one-hot of
  the number of sub-instructions left after the current one (capped). All linear maps are
  bias-free, as in the only public definition of the module.

Ground truth (:func:`shift_targets`): y^s_t = 1 when the end viewpoint of the current sub-path
lies within ``radius`` (0.5 m) of the agent's position **after** step t's action -- or already
before it. "After" because the module sees v^a_t, the direction of the action just chosen: it
predicts whether that action completes the current sub-instruction, so that step t + 1 reads
the next one. "Or before" because a sub-instruction can end where the agent stands (a single
viewpoint sub-path such as "turn right", kept in validation data, or the start): this step's
action is the one that carries it out. At the last sub-instruction there is nothing to shift
to: y^s = 0 and the step is left out of the loss and of the statistics. With
``max_shift_per_step > 1`` the pointer also passes the following sub-paths that end at the
position after the action.

Loss (:func:`balanced_shift_loss`): at each step, binary cross-entropy over an equal number of
randomly drawn shift and no-shift samples (the paper's guard against the all-zero minimum).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

from fgr2r.models.dropout import Dropout


@dataclass(frozen=True)
class SubInstructionConfig:
    """Options of the module (``subinstr_module`` in the configs)."""

    threshold: float = 0.5  # shift when p^s_t exceeds this (evaluation)
    max_sub_instructions: int = 10  # size of the one-hot e_t (counts above are capped)
    hidden: int = 512  # width of W_c0 h_t
    count_embedding: int = 32  # width of W_c3 e_t
    radius: float = 0.5  # metres: "at the end of the sub-path"
    max_shift_per_step: int = 1  # 1: the paper's single step; >1 passes single-viewpoint sub-paths
    reread_on_backtrack: bool = False  # go back one sub-instruction when the agent returns to its start
    loss_weight: float = 1.0  # weight of the shift BCE beside the action loss
    dropout: float = 0.5  # on h_t and h^c_t, as in the public definition


class SubInstructionModule(nn.Module):
    """Sub-instruction attention masks and the shifting module (see the module docstring).

    state_dim: size of h_t and m_t; visual_dim: size of v^a_t; text_dim: size of x_hat_i.
    """

    def __init__(self, cfg: SubInstructionConfig, state_dim: int, visual_dim: int, text_dim: int):
        super().__init__()
        self.cfg = cfg
        self.w_c0 = nn.Linear(state_dim, cfg.hidden, bias=False)
        self.w_c1 = nn.Linear(cfg.hidden + visual_dim + text_dim, state_dim, bias=False)
        self.w_c3 = nn.Linear(cfg.max_sub_instructions, cfg.count_embedding, bias=False)
        self.w_c2 = nn.Linear(cfg.count_embedding + state_dim, 1, bias=False)
        self.dropout = Dropout(cfg.dropout)

    @staticmethod
    def word_mask(spans: torch.Tensor, pointer: torch.Tensor) -> torch.Tensor:
        """spans (B, S, L) bool (sub-instruction s covers encoder position l), pointer (B,) long
        -> (B, L) bool: the words of each agent's current sub-instruction."""
        return spans[torch.arange(len(pointer), device=spans.device), pointer]

    def remaining_one_hot(self, pointer: torch.Tensor, count: torch.Tensor) -> torch.Tensor:
        """e_t (B, max_sub_instructions): one-hot of count - pointer - 1, capped."""
        left = (count - pointer - 1).clamp(0, self.cfg.max_sub_instructions - 1)
        return F.one_hot(left, self.cfg.max_sub_instructions).float()

    def forward(self, h: torch.Tensor, m: torch.Tensor, visual: torch.Tensor, attended: torch.Tensor,
                pointer: torch.Tensor, count: torch.Tensor) -> torch.Tensor:
        """Shift logits (B,): h, m (B, state_dim); visual (B, visual_dim); attended (B, text_dim)."""
        gate = torch.sigmoid(self.w_c1(torch.cat([self.w_c0(self.dropout(h)), visual, attended], -1)))
        h_c = gate * torch.tanh(m)  # (B, state_dim)
        e = self.w_c3(self.remaining_one_hot(pointer, count))
        return self.w_c2(torch.cat([e, self.dropout(h_c)], -1)).squeeze(-1)


def shift_targets(positions: np.ndarray, before: np.ndarray, after: np.ndarray, ends: np.ndarray,
                  pointer: np.ndarray, count: np.ndarray, radius: float, max_steps: int = 1) -> np.ndarray:
    """How many sub-instructions each agent completes with this step's action (0..max_steps).

    positions (V, 3) metres; before / after (B,) global viewpoints before and after the action;
    ends (B, S) end viewpoint of each sub-path (-1 padded); pointer (B,) current
    sub-instruction; count (B,) sub-instructions per agent. A shift past the last
    sub-instruction never happens.
    """
    b = np.arange(len(after))
    shifts = np.zeros(len(after), dtype=np.int64)
    going = np.ones(len(after), dtype=bool)
    for k in range(max_steps):
        idx = pointer + k
        end = ends[b, np.minimum(idx, ends.shape[1] - 1)]
        target = positions[np.maximum(end, 0)]
        near = np.linalg.norm(positions[after] - target, axis=1) <= radius
        if k == 0:
            near |= np.linalg.norm(positions[before] - target, axis=1) <= radius
        going &= (idx < count - 1) & near & (end >= 0)
        shifts += going
    return shifts


def balanced_shift_loss(logits: torch.Tensor, targets: torch.Tensor, valid: torch.Tensor,
                        generator: torch.Generator | None = None) -> torch.Tensor | None:
    """BCE over n shift and n no-shift samples drawn at random among ``valid`` agents, with
    n = min(#shift, #no-shift); None when either class is absent. logits, targets (B,) float,
    valid (B,) bool."""
    pos = torch.nonzero(valid & (targets > 0.5)).squeeze(1)
    neg = torch.nonzero(valid & (targets <= 0.5)).squeeze(1)
    n = min(len(pos), len(neg))
    if n == 0:
        return None
    pick = lambda idx: idx[torch.randperm(len(idx), generator=generator, device="cpu")[:n].to(idx.device)]  # noqa: E731
    chosen = torch.cat([pick(pos), pick(neg)])
    return F.binary_cross_entropy_with_logits(logits[chosen], targets[chosen])
