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

Spans (``span``): a sub-instruction's span holds its words' encoder positions only, as in the
public definition; the baseline's attention also sees the special positions (``<START>``,
``<EOS>``). ``span=current_eos`` adds the ``<EOS>`` position (the encoder's summary of the whole
instruction) to every span; ``span=current_next`` adds the next sub-instruction's words, so a
pointer one sub-instruction late still sees them; ``span=adjacent`` adds the previous one's too.

Variants the paper leaves open, each off by default (:class:`SubInstructionConfig`): scheduled
sampling of the shift in training (``shift_sampling``), prior calibration of the logit
(``calibration``), a minimum number of actions per sub-instruction (``min_steps``).

Loss (:func:`balanced_shift_loss`): at each step, binary cross-entropy over an equal number of
randomly drawn shift and no-shift samples (the paper's guard against the all-zero minimum).

Which sub-instruction each agent reads during a rollout, and how that moves (teacher forcing,
prediction, scheduled sampling, ``min_steps``, re-reading), is :mod:`fgr2r.models.pointer`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

from fgr2r.models.dropout import Dropout
from fgr2r.options import (
    BOOL,
    COUNT,
    DROPOUT,
    FRACTION,
    NONNEG,
    check_fields,
    one_of,
    option,
)
from fgr2r.transfers import to_device

SPANS = ("current", "current_eos", "current_next", "adjacent")
CALIBRATIONS = ("none", "prior")


@dataclass(frozen=True)
class SubInstructionConfig:
    """Options of the module (``subinstr_module`` in the configs), each declared here once with
    its help and range (the schema :mod:`fgr2r.conf.schema` reads them; a bad value is one
    :class:`fgr2r.errors.DataError` naming ``subinstr_module.KEY``). The defaults are the paper's
    module; the options after ``dropout`` are variants it leaves open (each off by default)."""

    threshold: float = option(0.5, "shift when p_shift > threshold (evaluation); above 1 the pointer never moves "
                              "(a control)", NONNEG)
    max_sub_instructions: int = option(10, "size of the one-hot count e_t of sub-instructions left (capped)", COUNT)
    hidden: int = option(512, "width of W_c0 h_t", COUNT)
    count_embedding: int = option(32, "width of W_c3 e_t", COUNT)
    radius: float = option(0.5, "[m] \"at the end of the sub-path\", for the shift label", NONNEG)
    max_shift_per_step: int = option(1, ">1: pass several single-viewpoint sub-paths in one step", COUNT)
    reread_on_backtrack: bool = option(False, "evaluation: back to the previous sub-instruction when the agent "
                                       "returns to its start", BOOL)
    loss_weight: float = option(1.0, "weight of the shift BCE beside the action loss", NONNEG)
    dropout: float = option(0.5, "on h_t and h^c_t, as in the public definition", DROPOUT)
    # the variants the paper leaves open, each off by default
    span: str = option("current", "words attended: current | current_eos (+ the <EOS> position, the encoder's "
                       "summary) | current_next (+ the next sub-instruction: a late pointer still sees it) | "
                       "adjacent (+ the previous and the next)", one_of(*SPANS))
    shift_sampling: float = option(0.0, "share of training episodes whose pointer follows its own predicted shifts "
                                   "(scheduled sampling; the label follows the pointer)", FRACTION)
    calibration: str = option("none", "prior: add the training shift rate's log-odds to the shift logit (the "
                              "balanced loss trains p_shift for a 50 % prior; in training, the rate counted so far)",
                              one_of(*CALIBRATIONS))
    min_steps: int = option(1, "the predicted pointer leaves a sub-instruction after at least this many actions "
                            "under it (1: the paper)", COUNT)

    def __post_init__(self):
        check_fields(self, "subinstr_module.")

    @property
    def is_paper(self) -> bool:
        """The paper's module: none of the variants switched on."""
        return (self.span == "current" and self.shift_sampling == 0.0 and self.calibration == "none"
                and self.min_steps == 1)


class SubInstructionModule(nn.Module):
    """Sub-instruction attention masks and the shifting module (see the module docstring).

    state_dim: size of h_t and m_t; visual_dim: size of v^a_t; text_dim: size of x_hat_i.
    """

    optional_buffers = ("label_counts",)  # checkpoints written before it existed load with none recorded

    def __init__(self, cfg: SubInstructionConfig, state_dim: int, visual_dim: int, text_dim: int):
        super().__init__()
        self.cfg = cfg
        self.w_c0 = nn.Linear(state_dim, cfg.hidden, bias=False)
        self.w_c1 = nn.Linear(cfg.hidden + visual_dim + text_dim, state_dim, bias=False)
        self.w_c3 = nn.Linear(cfg.max_sub_instructions, cfg.count_embedding, bias=False)
        self.w_c2 = nn.Linear(cfg.count_embedding + state_dim, 1, bias=False)
        self.dropout = Dropout(cfg.dropout)
        # (shift labels, valid steps) seen in training: the prior of calibration=prior
        self.register_buffer("label_counts", torch.zeros(2, dtype=torch.float64))

    def _load_from_state_dict(self, state_dict, prefix, *args, **kwargs):
        # checkpoints from before the counts existed load with none recorded
        state_dict.setdefault(prefix + "label_counts", torch.zeros(2, dtype=torch.float64))
        super()._load_from_state_dict(state_dict, prefix, *args, **kwargs)

    def word_mask(self, spans: torch.Tensor, pointer: torch.Tensor, count: torch.Tensor,
                  eos: torch.Tensor) -> torch.Tensor:
        """spans (B, S, L) bool (sub-instruction s covers encoder position l), pointer (B,) long,
        count (B,) long sub-instructions, eos (B,) long the <EOS> position (-1: none) -> (B, L)
        bool: the positions each agent attends to (``span``)."""
        rows = torch.arange(len(pointer), device=spans.device)
        mask = spans[rows, pointer]
        if self.cfg.span in ("current_next", "adjacent"):
            mask = mask | spans[rows, torch.minimum(pointer + 1, count - 1)]
        if self.cfg.span == "adjacent":
            mask = mask | spans[rows, (pointer - 1).clamp(min=0)]
        elif self.cfg.span == "current_eos":
            has = eos >= 0
            mask = mask.clone()
            mask[rows[has], eos[has]] = True
        return mask

    def record_labels(self, targets: torch.Tensor, valid: torch.Tensor) -> None:
        """Count training shift labels (B,) among the ``valid`` (B,) steps, for ``calibration``
        (``targets``, ``valid`` on the host, as the rollout has them: no host sync)."""
        counts = torch.stack([(targets * valid).sum(), valid.sum()]).to(torch.float64)
        self.label_counts += to_device(counts, self.label_counts.device)

    def calibrated(self, logits: torch.Tensor) -> torch.Tensor:
        """The shift logits with ``calibration`` applied (B,). In training the prior is the one
        counted so far: none (the logits as they are) until both labels have been seen."""
        if self.cfg.calibration == "none":
            return logits
        positive, total = (float(x) for x in self.label_counts)
        if positive <= 0 or positive >= total:
            if self.training:
                return logits
            raise ValueError("subinstr_module.calibration=prior: this module has no recorded training shift "
                             "labels (train it with this version, or use calibration=none)")
        return logits + float(np.log(positive / (total - positive)))

    def shift_probability(self, logits: torch.Tensor) -> torch.Tensor:
        """p^s (B,) from shift ``logits`` (B,), with ``calibration`` applied."""
        return torch.sigmoid(self.calibrated(logits))

    def decide(self, prob: torch.Tensor, can_move: torch.Tensor, steps_under: torch.Tensor) -> torch.Tensor:
        """Predicted shifts (B,) bool from p^s ``prob`` (B,) (:meth:`shift_probability`): above
        ``threshold``, where the pointer ``can_move`` (B,) bool, after ``steps_under`` (B,) long
        actions under the current sub-instruction (this one included) of at least ``min_steps``."""
        return (prob > self.cfg.threshold) & can_move & (steps_under >= self.cfg.min_steps)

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
    n = min(#shift, #no-shift); None when either class is absent. logits (B,) float on the
    model's device; targets (B,) float and valid (B,) bool, best on the host (the rollout's
    labels are there): the sample is drawn where they are, and only the chosen rows move."""
    pos = torch.nonzero(valid & (targets > 0.5)).squeeze(1)
    neg = torch.nonzero(valid & (targets <= 0.5)).squeeze(1)
    n = min(len(pos), len(neg))
    if n == 0:
        return None
    pick = lambda idx: idx[torch.randperm(len(idx), generator=generator, device="cpu")[:n].to(idx.device)]
    chosen = torch.cat([pick(pos), pick(neg)])
    return F.binary_cross_entropy_with_logits(logits[to_device(chosen, logits.device)],
                                              to_device(targets[chosen], logits.device))
