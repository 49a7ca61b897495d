"""Self-Monitoring agent (Ma et al., ICLR 2019): co-grounding and the progress monitor.

Facts from the official code (chihyaoma/selfmonitoring-agent, tasks/R2R-pano; ``tests/parity``
checks this module against it step by step):

- instruction: ``<START>`` + reversed words + ``<EOS>``, 80 positions; Embedding 256, LSTM 512;
  the decoder starts from the encoder's raw final (h, c) (models/encoder.py);
- panoramic candidates with STOP first (a zero feature, angles included); a candidate's feature
  is the feature of the view, *at the agent's viewpoint*, nearest its direction, followed by the
  angles of that view's centre relative to the agent (4 blocks of 32: sin h, cos h, sin e, cos e)
  (agents/pano_agent.py ``pano_navigable_feat``). The angles are whole degrees, truncated toward
  zero, of the view centre minus the agent's heading, which the simulator (discretised views)
  keeps at a multiple of 30 degrees: so the view straight ahead reads 0, and a view 30 degrees
  left of a 30-degree heading reads -29 degrees where float rounding puts 29.999...
  (env.py ``heading_elevation_feat``; ``angle_degrees``, ``snap_heading``);
- g(u) = ReLU(Dropout(BN(Linear(BN(u))))) over candidate features (1024 wide); in training its
  BatchNorms see the official grid of 16 candidate slots per agent, padding zero, and the
  previous action's features in a pass of their own (``bn_statistics``);
- textual attention with h_{t-1} over ctx + positional encoding; visual attention with
  h_{t-1} over g(candidates); LSTMCell([g(u_{t-1}); v_hat; c_hat]); action logits
  g(u_k) . W_a [c_hat; dropout(h_t)] (models/policy_model.py ``SelfMonitoring``);
- progress monitor: p_t = tanh(w [alpha_t; dropout(sigmoid(W [h_{t-1}; v_hat]) * tanh(c_t))]),
  target (d_0 - d_t) / d_0 (1 within 3 m), MSE averaged over the whole batch (an ended agent
  adds 0: ``progress_mean``), from the second step on (none at t = 0); on R4R, whose goal can be
  beside its start (d_0 < 1 m for 6 % of R4R train paths, 0 for 1,155), the target is bounded
  below by ``progress_floor`` = -1 (``dataset.progress_floor``), the tanh's own bound, where it
  would otherwise reach -1e7.
- the loss (pano_agent.py ``rollout_monitor``): CE_0 + sum_{t>=1} (1 - l) CE_t + l MSE_t with
  l = 0.5. Here CE_t + ``progress_weight`` MSE_t from t = 1 on with ``progress_weight = l / (1 - l)
  = 1``, and the first step's CE weighted ``first_step_action_weight = 1 / (1 - l) = 2``: the
  official loss times 1 / (1 - l) = 2, a factor that Adam does not see.

Deviations, stated: candidates are not padded to 16 columns (the graph's largest degree is 13;
padding changes nothing in eval mode, and in training the BatchNorms still see a 16-slot grid
under the default ``bn_statistics``). With ``subinstr`` the progress monitor is removed, as in the
paper (it attends over the whole instruction), and with it the first step's extra weight.
The non-default values of ``candidate_views``, ``angle_degrees``, ``snap_heading``,
``bn_statistics``, ``first_step_action_weight = 1`` and ``progress_mean`` give what this module
computed before it was checked against the official code (the records made then).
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
from fgr2r.models.deferred import StepLSTMCell
from fgr2r.models.dropout import Dropout
from fgr2r.models.encoder import InstructionEncoder
from fgr2r.models.padded_grid import zero_padded_grid_forward
from fgr2r.options import (
    BELOW_ONE,
    BOOL,
    COUNT,
    DROPOUT,
    NONNEG,
    check_fields,
    nullable,
    one_of,
    option,
)
from fgr2r.sim.actions import StopLayout
from fgr2r.text.tokenizer import EOS, PAD, UNK, EncodingScheme
from fgr2r.transfers import to_device

SPECIALS = (PAD, "<START>", EOS, UNK)


@dataclass(frozen=True)
class SelfMonitorConfig:
    """``agent.params`` of ``agent=selfmonitor``: the official values (chihyaoma/selfmonitoring-agent,
    tasks/R2R-pano), each with its help and accepted values (the schema of ``fgr2r.conf.schema``)."""

    word_embedding: int = option(256, "word embedding size", COUNT)
    hidden: int = option(512, "LSTM size (encoder and decoder)", COUNT)
    projection: int = option(1024, "width of the candidate MLP g(.)", COUNT)
    max_length: int = option(80, "[instruction positions]", COUNT)
    max_steps: int = option(10, "[decoding steps] panoramic moves", COUNT)
    dropout: float = option(0.5, "rnn and image dropout", DROPOUT)
    positional_dropout: float = option(0.1, "dropout of the positional encoding", DROPOUT)
    angle_repeat: int = option(32, "repeats of the 4 angle features (4 x 32 = 128)", COUNT)
    progress_monitor: bool = option(True, "the progress monitor (removed automatically with subinstr=true, as in "
                                    "the paper)", BOOL)
    progress_weight: float = option(1.0, "the progress loss's weight: l / (1 - l) for the official l = 0.5", NONNEG)
    success_distance: float = option(3.0, "[m] the progress target is 1 within it", NONNEG)
    progress_floor: float | None = option(None, "the lowest progress target; null: unbounded, as the official "
                                          "(d_0 - d_t) / d_0 (dataset=r4r sets dataset.progress_floor)",
                                          nullable(BELOW_ONE))
    progress_mean: str = option("batch", "the MSE's divisor: batch (official nn.MSELoss mean; an ended agent adds "
                                "0) | active", one_of("batch", "active"))
    first_step_action_weight: float = option(2.0, "step 0's CE against later steps': official CE_0 + sum (1-l) CE_t "
                                             "+ l MSE_t, l = 0.5", NONNEG)
    candidate_views: str = option("here", "a candidate's feature: the agent's own view towards it (official) | "
                                  "neighbour (the same view index at the neighbour's viewpoint)",
                                  one_of("here", "neighbour"))
    angle_degrees: str = option("truncated", "angle features in whole degrees, toward zero (official) | exact",
                                one_of("truncated", "exact"))
    snap_heading: bool = option(True, "angles from the heading snapped to 30 degrees, as the simulator keeps it "
                                "(official)", BOOL)
    bn_statistics: str = option("padded", "training BatchNorm batches: padded (official 16-slot grid, then the "
                                "previous action alone) | real (real candidates and the previous action together)",
                                one_of("padded", "real"))
    max_navigable: int = option(16, "candidate slots of the official grid (STOP + 15 neighbours)", COUNT)

    def __post_init__(self):
        check_fields(self, "agent.params.")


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
        self.lstm = StepLSTMCell(p + p + h, h)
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
        heading = snap_heading(obs.heading) if self.cfg.snap_heading else obs.heading
        rel_h, rel_e = view_angles(view, heading, obs.elevation, self.cfg.angle_degrees == "truncated")
        # officially the agent's own panorama, looked at towards the neighbour
        vp = cands.viewpoint if self.cfg.candidate_views == "neighbour" else \
            np.where(cands.viewpoint >= 0, obs.viewpoint[:, None], -1)
        u = features.views_with_angles(vp, cands.view, rel_h, rel_e, "blocks", self.cfg.angle_repeat)  # (B, A, D+128)
        return StepInput(valid=to_device(cands.mask, device),
                         teacher=to_device(cands.teacher, device),
                         # the real candidates' rows of the (B*A) grid, found on the host: no read-back
                         extra={"u": u, "cands": cands, "flat": to_device(np.flatnonzero(cands.mask), device)})

    # ---------------------------------------------------------------------------------- one step
    def step(self, text, word_mask, inp: StepInput, state) -> StepOutput:
        h0, c0, prev = state
        u = inp.extra["u"]
        if self.training and self.cfg.bn_statistics == "padded":
            g_u, g_prev = self._g_on_official_grid(u, inp.valid, prev, inp.extra["flat"])
        else:
            # g over the real candidates only (a third of the padded grid), and the previous action
            # in the same pass: per element the same as the official grid in eval mode
            b, a, d = u.shape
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
        extra = {"g_u": g_u, "teacher": inp.teacher, "visual_attention": beta}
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

    def _g_on_official_grid(self, u: torch.Tensor, valid: torch.Tensor, prev: torch.Tensor,
                            flat: torch.Tensor | None = None):
        """g as the official model runs it in training: over the (B * 16, D) grid of candidate
        slots, padding zero (so BatchNorm's batch statistics and running averages include the
        zero rows), masked afterwards; then over the previous action's features (B, D) alone.
        ``flat``: the real candidates' rows of the (B * A) grid (``observe``'s); given, on the CPU,
        the grid is computed on its real rows and one counted zero row
        (:func:`fgr2r.models.padded_grid.zero_padded_grid_forward`: a third of the matrix
        products, the same values up to the order of float sums), which needs the padded
        entries of ``u`` to be zero (``FeatureTable.views_with_angles`` writes them so).
        -> g(u) (B, A, P) zero on invalid columns, g(u_{t-1}) (B, P)."""
        b, a, d = u.shape
        slots = self.cfg.max_navigable
        if a > slots:
            raise ValueError(f"{a} candidate columns, more than max_navigable = {slots} slots")
        if flat is not None and u.device.type == "cpu":
            positions = flat // a * slots + flat % a  # the real rows' places in the (B * slots) grid
            g_real = zero_padded_grid_forward(self.g, u.reshape(b * a, d)[flat], positions, b * slots)
            g_u = g_real.new_zeros(b * a, g_real.shape[1])
            g_u[flat] = g_real
            return g_u.view(b, a, -1), self.g(prev)
        grid = u.new_zeros(b, slots, d)
        grid[:, :a] = u
        g_grid = self.g(grid.view(b * slots, d)).view(b, slots, -1)
        return g_grid[:, :a] * valid.unsqueeze(2).to(g_grid.dtype), self.g(prev)

    def auxiliary_losses(self, out: StepOutput, obs, first_obs, active: torch.Tensor,
                         denom: torch.Tensor, t: int) -> dict[str, torch.Tensor]:
        if not self.use_progress or not self.training:
            return {}
        if t == 0:
            # the official loss takes the first step's CE unweighted, the later ones times (1 - l)
            w = self.cfg.first_step_action_weight - 1.0
            if w == 0 or "teacher" not in out.extra:
                return {}
            ce = F.cross_entropy(out.logits[active], out.extra["teacher"][active], reduction="sum") / denom
            return {"action_first": w * ce}
        d0 = to_device(first_obs.distance_to_goal.astype(np.float32), active.device)
        dt = to_device(obs.distance_to_goal.astype(np.float32), active.device)
        target = torch.where(dt <= self.cfg.success_distance, torch.ones_like(dt), (d0 - dt) / d0.clamp_min(1e-6))
        if self.cfg.progress_floor is not None:  # R4R: a goal beside the start (d0 ~ 0) has no bound below
            target = target.clamp_min(self.cfg.progress_floor)
        squared = F.mse_loss(out.extra["progress"][active], target[active], reduction="sum")
        # officially nn.MSELoss's mean over the whole batch, an ended agent's target its own estimate
        mse = squared / (len(dt) if self.cfg.progress_mean == "batch" else denom)
        return {"progress": self.cfg.progress_weight * mse}


def snap_heading(heading: np.ndarray) -> np.ndarray:
    """Headings (radians) as MatterSim keeps them with discretised views (MatterSim.cpp
    ``setHeadingElevation``): in [0, 2pi), rounded (half up) to a multiple of 30 degrees, in the
    same float arithmetic (step * (2pi / 12))."""
    two_pi = np.pi * 2.0
    h = np.fmod(np.asarray(heading, dtype=np.float64), two_pi)
    h = np.where(h < 0.0, h + two_pi, h)
    inc = two_pi / 12
    step = np.floor(h / inc + 0.5)
    return np.where(step == 12, 0.0, step) * inc


def view_angles(view: np.ndarray, heading: np.ndarray, elevation: np.ndarray, truncate: bool):
    """The angles (radians) of view centres ``view`` (B, A) relative to an agent at ``heading``,
    ``elevation`` (B,) radians -> (rel heading, rel elevation) (B, A).

    ``truncate``: as the official env.py ``heading_elevation_feat``, each difference taken in
    degrees (view centre 30 k minus the agent's angle * 180 / pi) and stored in an integer array,
    i.e. truncated toward zero; a negative heading difference gets + 360 (no effect on sin, cos)."""
    view = np.asarray(view)
    view_h = (view % 12) * 30.0
    view_e = (view // 12 - 1) * 30.0
    deg_h = view_h - np.asarray(heading, dtype=np.float64)[:, None] * 180 / np.pi
    deg_e = view_e - np.asarray(elevation, dtype=np.float64)[:, None] * 180 / np.pi
    if not truncate:
        return deg_h / 180 * np.pi, deg_e / 180 * np.pi
    deg_h, deg_e = np.trunc(deg_h), np.trunc(deg_e)
    deg_h = np.where(deg_h < 0, deg_h + 360, deg_h)
    return deg_h / 180 * np.pi, deg_e / 180 * np.pi
