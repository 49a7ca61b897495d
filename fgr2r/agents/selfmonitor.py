"""Self-Monitoring agent (Ma et al., ICLR 2019): co-grounding and the progress monitor.

Facts from the official code (``shared/docs/agents.md`` §3):

- instruction: ``<START>`` + reversed words + ``<EOS>``, 80 positions; Embedding 256, LSTM 512;
  the decoder starts from the encoder's raw final (h, c);
- panoramic candidates with STOP first (a zero feature); a candidate's feature is the feature of
  the view nearest its direction followed by the angles of that view's centre relative to the
  agent (4 blocks of 32: sin h, cos h, sin e, cos e);
- g(u) = ReLU(Dropout(BN(Linear(BN(u))))) over candidate features (1024 wide);
- textual attention with h_{t-1} over ctx + positional encoding; visual attention with
  h_{t-1} over g(candidates); LSTMCell([g(u_{t-1}); v_hat; c_hat]); action logits
  g(u_k) . W_a [c_hat; dropout(h_t)];
- progress monitor: p_t = tanh(w [alpha_t; dropout(sigmoid(W [h_{t-1}; v_hat]) * tanh(c_t))]),
  target (d_0 - d_t) / d_0 (1 within 3 m), MSE, from the second step on (none at t = 0); on R4R,
  whose goal can be beside its start (d_0 < 1 m for 6 % of R4R train paths, 0 for 1,155), the
  target is bounded below by ``progress_floor`` = -1 (``dataset.progress_floor``), the tanh's
  own bound, where it would otherwise reach -1e7. The official loss is (1 - l) CE + l MSE with
  l = 0.5; here CE + ``progress_weight`` MSE with ``progress_weight = l / (1 - l) = 1``, the
  same up to a factor that Adam does not see.

Deviations, stated: candidates are not padded to 16 (the graph's largest degree is 13); the
official angle features are truncated to whole degrees, these are not. With ``subinstr`` the
progress monitor is removed, as in the paper (it attends over the whole instruction).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

from fgr2r.agents.base import Backbone, StepInput, StepOutput
from fgr2r.agents.batch import Batch
from fgr2r.data.features import FeatureTable
from fgr2r.models.attention import PositionalEncoding, SoftDotAttention, masked_softmax
from fgr2r.models.dropout import Dropout
from fgr2r.models.encoder import InstructionEncoder
from fgr2r.sim.actions import VIEW_ELEVATIONS, VIEW_HEADINGS, StopLayout
from fgr2r.text.tokenizer import EOS, PAD, UNK, EncodingScheme
from fgr2r.transfers import to_device

SPECIALS = (PAD, "<START>", EOS, UNK)


@dataclass(frozen=True)
class SelfMonitorConfig:
    """Hyperparameters (official values)."""

    word_embedding: int = 256
    hidden: int = 512  # LSTM size
    projection: int = 1024  # width of g(.)
    max_length: int = 80  # instruction positions
    max_steps: int = 10
    dropout: float = 0.5  # rnn and image dropout
    positional_dropout: float = 0.1
    angle_repeat: int = 32  # 4 x 32 = 128 angle features
    progress_monitor: bool = True  # removed automatically with subinstr=true
    progress_weight: float = 1.0
    success_distance: float = 3.0  # metres: progress target is 1 within it
    progress_floor: float | None = None  # lowest target; None: unbounded, as the official code


class SelfMonitor(Backbone):
    action_space = "panoramic"

    def __init__(self, cfg: SelfMonitorConfig, vocab_size: int, feature_dim: int, use_progress: bool = True):
        super().__init__()
        self.cfg = cfg
        self.scheme = EncodingScheme(reverse=True, start="<START>", eos=EOS, max_length=cfg.max_length)
        self.specials = SPECIALS
        self.max_steps = cfg.max_steps
        self.layout = StopLayout("first")
        h, p = cfg.hidden, cfg.projection
        self.state_dim, self.visual_dim, self.text_dim = h, p, h
        self.input_dim = feature_dim + 4 * cfg.angle_repeat
        self.encoder = InstructionEncoder(vocab_size, cfg.word_embedding, h, dropout=cfg.dropout, output_dropout=False)
        self.g = nn.Sequential(nn.BatchNorm1d(self.input_dim), nn.Linear(self.input_dim, p), nn.BatchNorm1d(p),
                               Dropout(cfg.dropout), nn.ReLU())
        self.positional = PositionalEncoding(h, cfg.max_length, cfg.positional_dropout)
        self.text_attention = SoftDotAttention(h, h, bias=True)
        self.visual_query = nn.Linear(h, p)
        self.lstm = nn.LSTMCell(p + p + h, h)
        self.action_query = nn.Linear(h + h, p)
        self.dropout = Dropout(cfg.dropout)
        self.use_progress = use_progress and cfg.progress_monitor
        if self.use_progress:
            self.progress_gate = nn.Linear(h + p, h)
            self.progress_out = nn.Linear(cfg.max_length + h, 1)

    # ---------------------------------------------------------------------------------- encoding
    def encode(self, batch: Batch):
        enc = self.encoder(batch.ids, batch.lengths)
        enc.context = self.positional(enc.context)  # ctx' = ctx + PE, once per episode
        prev = torch.zeros(len(batch), self.input_dim, device=batch.ids.device)
        return enc, (enc.h, enc.c, prev)

    # ---------------------------------------------------------------------------------- observing
    def observe(self, obs, features: FeatureTable) -> StepInput:
        cands = self.layout.arrange(obs)
        device = features.device
        # the angles of the view centre, relative to the agent (STOP: zeros, as its feature)
        view = np.maximum(cands.view, 0)
        rel_h = VIEW_HEADINGS[view] - obs.heading[:, None]  # no wrap needed: only sin, cos are used
        rel_e = VIEW_ELEVATIONS[view] - obs.elevation[:, None]
        u = features.views_with_angles(cands.viewpoint, cands.view, rel_h, rel_e, "blocks",
                                       self.cfg.angle_repeat)  # (B, A, D+128)
        return StepInput(valid=to_device(cands.mask, device),
                         teacher=to_device(cands.teacher, device),
                         # the real candidates' rows of the (B*A) grid, found on the host: no read-back
                         extra={"u": u, "cands": cands, "flat": to_device(np.flatnonzero(cands.mask), device)})

    # ---------------------------------------------------------------------------------- one step
    def step(self, text, word_mask, inp: StepInput, state) -> StepOutput:
        h0, c0, prev = state
        u = inp.extra["u"]
        b, a, d = u.shape
        # g over the real candidates only (a third of the padded grid), and the previous action in
        # the same pass; padding stays zero, and BatchNorm's statistics are not diluted by it
        flat = inp.extra["flat"]  # (n real candidates,) long rows of the B*A grid, in grid order
        g_all = self.g(torch.cat([u.reshape(b * a, d)[flat], prev], 0))
        g_u = g_all.new_zeros(b * a, g_all.shape[1])
        g_u[flat] = g_all[: len(g_all) - b]
        g_u = g_u.view(b, a, -1)  # (B, A, P)
        g_prev = g_all[len(g_all) - b:]  # (B, P)
        c_hat, alpha = self.text_attention(h0, text.context, word_mask)  # (B, H), (B, L)
        beta = masked_softmax(torch.bmm(g_u, self.visual_query(h0).unsqueeze(2)).squeeze(2), inp.valid)
        v_hat = torch.bmm(beta.unsqueeze(1), g_u).squeeze(1)  # (B, P)
        h1, c1 = self.lstm(torch.cat([g_prev, v_hat, c_hat], -1), (h0, c0))
        query = self.action_query(torch.cat([c_hat, self.dropout(h1)], -1))  # (B, P)
        logits = torch.bmm(g_u, query.unsqueeze(2)).squeeze(2).masked_fill(~inp.valid, float("-inf"))
        extra = {"g_u": g_u}
        if self.use_progress:
            gate = torch.sigmoid(self.progress_gate(torch.cat([h0, v_hat], -1))) * torch.tanh(c1)
            alpha_full = F.pad(alpha, (0, self.cfg.max_length - alpha.shape[1]))
            extra["progress"] = torch.tanh(self.progress_out(torch.cat([alpha_full, self.dropout(gate)], -1))).squeeze(-1)
        return StepOutput(logits, h1, c1, c_hat, alpha, (h1, c1), extra)

    def chosen_visual(self, out: StepOutput, inp: StepInput, action: torch.Tensor) -> torch.Tensor:
        return out.extra["g_u"][torch.arange(len(action), device=action.device), action]

    def commit(self, out: StepOutput, inp: StepInput, action: torch.Tensor):
        h, c = out.state
        prev = inp.extra["u"][torch.arange(len(action), device=action.device), action]  # raw u_{t}
        return h, c, prev

    def stop_action(self, inp: StepInput) -> torch.Tensor:
        return torch.zeros(len(inp.teacher), dtype=torch.long, device=inp.teacher.device)

    def env_actions(self, action: torch.Tensor, inp: StepInput, obs) -> np.ndarray:
        return self.layout.to_env(action.cpu().numpy(), obs.candidate.shape[1])

    def auxiliary_losses(self, out: StepOutput, obs, first_obs, active: torch.Tensor,
                         denom: torch.Tensor, t: int) -> dict[str, torch.Tensor]:
        # the official loss has no progress term at t = 0 (its target there is 0 or, within 3 m, 1)
        if not self.use_progress or not self.training or t == 0:
            return {}
        d0 = to_device(first_obs.distance_to_goal.astype(np.float32), active.device)
        dt = to_device(obs.distance_to_goal.astype(np.float32), active.device)
        target = torch.where(dt <= self.cfg.success_distance, torch.ones_like(dt), (d0 - dt) / d0.clamp_min(1e-6))
        if self.cfg.progress_floor is not None:  # R4R: a goal beside the start (d0 ~ 0) has no bound below
            target = target.clamp_min(self.cfg.progress_floor)
        mse = F.mse_loss(out.extra["progress"][active], target[active], reduction="sum") / denom
        return {"progress": self.cfg.progress_weight * mse}
