"""Back-Translation / EnvDrop listener (Tan et al., NAACL 2019): a panoramic backbone with a critic.

Facts from the official code (airsplay/R2R-EnvDrop ``r2r_src``: ``model.py``, ``agent.py``,
``env.py``, ``utils.py``; ``run/agent.bash``'s flags), checked numerically against it by
``tests/parity/test_parity_envdrop.py``:

- instruction: ``<BOS>`` + words (not reversed) + ``<EOS>``, 80 positions; Embedding 256 ->
  dropout -> bidirectional LSTM (256 per direction) -> dropout on the context (B, L, 512);
  ``subout max``: h_tilde_0 = tanh(W max_l ctx_l) on the context before its dropout, the max
  over the positions up to the batch's longest instruction with a shorter one's padding as zeros
  (``EncoderLSTM`` pools ``pad_packed_sequence``'s output; ``subout_pool: real`` pools each
  instruction's own positions); c_0 = the final cells, backward direction then forward;
- panoramic candidates with STOP **last** (a zero feature, so its logit is exactly 0); a
  candidate's feature is the feature of the agent's view nearest the neighbour followed by the
  angles of the neighbour's exact direction (heading relative to the agent, elevation absolute),
  **interleaved** [sin h, cos h, sin e, cos e] x 32; the panorama: the 36 views followed by the
  angles of their centres (heading relative to the agent, elevation absolute), same layout;
- feature dropout (0.3) on the visual channels (not the angles) of the panorama and the
  candidates; under environmental dropout (:mod:`fgr2r.data.feature_dropout`) it is skipped;
- step t, with the previous *attended* state h_tilde_{t-1} and cell c_{t-1}:
  a_emb = dropout(tanh(W_a angle(agent's absolute heading, elevation))) (128 -> 64);
  visual attention over the 36 views with W_v dropout(h_tilde_{t-1}) (no bias), f_hat the
  weighted sum of the raw views; (h_t, c_t) = LSTMCell([a_emb; f_hat], (h_tilde_{t-1}, c_{t-1}))
  -- the recurrence feeds the attended state, not h_{t-1}; text attention with dropout(h_t):
  h_tilde_t = tanh(W_o [ctx_t; dropout(h_t)]); logit_k = u_k . (W_c dropout(h_tilde_t)) (no bias);
- the critic V(h_t) = Linear(512, 512) -> ReLU -> Dropout(0.5) -> Linear(512, 1), on h_t;
- 35 steps; trained by imitation (teacher forcing, weight 0.2) + A2C on a second batch
  (``agent.recipe: il_a2c``), RMSprop 1e-4, gradient-norm clip 40.

With ``subinstr``: x_hat is the attended instruction vector ctx_t (``text_dim`` = 512) and v^a_t
the raw candidate feature u_a of the chosen action (view feature + angles; zeros for STOP).

Deviations, stated: the official agent's heading is MatterSim's discretised one (snapped to the
nearest 30 degrees at the start, the centre of the view it turned to after a move, elevation
that view's level), so its heading input and its panorama's headings are relative to a view
centre; here the agent faces the episode's exact heading at the start and, after a move, the
move's exact direction, level (elevation 0); the official code feeds the low-level turns to the
simulator one by one (no effect on the graph path or the metrics); candidates keep the graph's
order, not the sweep's first-seen order, and STOP is the last column of the padded candidates
rather than the column after each agent's own (the scoring is per candidate, so neither order
changes the model). The imitation loss is the skeleton's (per step, the mean over the agents
still going; the official divides each step's sum by the batch size), and one RMSprop covers
listener and critic with the norm clip over both (the official keeps three optimisers and clips
encoder and decoder only). With the module the encoder stays bidirectional, though the paper
describes the instruction passing a unidirectional LSTM: with and without the module the
listener is then the same network but for the module, so the comparison measures the module alone.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

from fgr2r.agents.base import Backbone, StepInput, StepOutput
from fgr2r.agents.batch import Batch
from fgr2r.agents.inputs import candidate_and_panorama_inputs
from fgr2r.data.features import FeatureTable
from fgr2r.models.attention import SoftDotAttention
from fgr2r.models.deferred import StepLSTMCell
from fgr2r.models.dropout import Dropout, drop_visual_channels
from fgr2r.models.encoder import EncodedInstruction
from fgr2r.models.recurrent import run_lstm
from fgr2r.options import COUNT, DROPOUT, Check, check_fields, one_of, option
from fgr2r.sim.actions import StopLayout, angle_features
from fgr2r.text.tokenizer import BOS, EOS, PAD, UNK, EncodingScheme
from fgr2r.transfers import to_device

SPECIALS = (PAD, UNK, EOS, BOS)
SUBOUT_POOLS = ("padded", "real")
# the bidirectional encoder gives hidden / 2 a direction
EVEN_COUNT = Check(lambda v: isinstance(v, int) and not isinstance(v, bool) and v >= 2 and v % 2 == 0,
                   "an even integer >= 2 (a bidirectional encoder: hidden / 2 a direction)")


@dataclass(frozen=True)
class EnvDropConfig:
    """``agent.params`` of ``agent=envdrop``: the official stage-1 values (airsplay/R2R-EnvDrop
    run/agent.bash, r2r_src/param.py), each with its help and accepted values (the schema of
    ``fgr2r.conf.schema``)."""

    word_embedding: int = option(256, "word embedding size", COUNT)
    hidden: int = option(512, "decoder LSTM size = the bidirectional encoder's 2 x 256", EVEN_COUNT)
    action_embedding: int = option(64, "a_emb from the 128 angle features of the agent's heading", COUNT)
    max_length: int = option(80, "[instruction positions] <BOS> + words + <EOS>, not reversed", COUNT)
    max_steps: int = option(35, "[decoding steps] panoramic moves", COUNT)
    dropout: float = option(0.5, "embeddings, context, a_emb, h_t, h_tilde, critic", DROPOUT)
    feature_dropout: float = option(0.3, "on the visual channels of the views and candidates (not the angles)",
                                    DROPOUT)
    angle_repeat: int = option(32, "repeats of the 4 angle features, interleaved [sin h, cos h, sin e, cos e]",
                               COUNT)
    subout_pool: str = option("padded", "h~_0 = tanh(W max ctx): padded (official: max over the positions up to "
                              "the batch's longest instruction, a shorter one's padding as zeros) | real (its own "
                              "positions only)", one_of(*SUBOUT_POOLS))

    def __post_init__(self):
        check_fields(self, "agent.params.")


class EnvDrop(Backbone):
    action_space = "panoramic"

    def __init__(self, cfg: EnvDropConfig, vocab_size: int, feature_dim: int):
        super().__init__()
        self.cfg = cfg
        self.scheme = EncodingScheme(reverse=False, start=BOS, eos=EOS, max_length=cfg.max_length)
        self.specials = SPECIALS
        self.max_steps = cfg.max_steps
        self.layout = StopLayout("last")
        h = cfg.hidden
        self.feature_dim = feature_dim  # the visual channels; the angles follow them
        self.input_dim = feature_dim + 4 * cfg.angle_repeat  # u_k and the 36 views
        self.state_dim, self.visual_dim, self.text_dim = h, self.input_dim, h
        self.embedding = nn.Embedding(vocab_size, cfg.word_embedding, padding_idx=0)
        self.encoder = nn.LSTM(cfg.word_embedding, h // 2, batch_first=True, bidirectional=True)
        self.init_h = nn.Linear(h, h)
        self.action_embedding = nn.Linear(4 * cfg.angle_repeat, cfg.action_embedding)
        self.visual_query = nn.Linear(h, self.input_dim, bias=False)
        self.lstm = StepLSTMCell(cfg.action_embedding + self.input_dim, h)
        self.text_attention = SoftDotAttention(h, h)
        self.attention_out = nn.Linear(2 * h, h, bias=False)
        self.candidate_query = nn.Linear(h, self.input_dim, bias=False)
        self.critic = nn.Sequential(nn.Linear(h, h), nn.ReLU(), Dropout(cfg.dropout), nn.Linear(h, 1))
        self.dropout = Dropout(cfg.dropout)

    # ---------------------------------------------------------------------------------- encoding
    def encode(self, batch: Batch):
        """ids (B, L), lengths (B,) -> the context (B, L, H) (dropout applied) and its mask, and
        the initial state (h_tilde_0, c_0), each (B, H)."""
        ids, lengths = batch.ids, batch.lengths
        emb = self.dropout(self.embedding(ids))  # (B, L, E)
        context, (_, c) = run_lstm(self.encoder, emb, lengths)  # (B, L, H), zeros past each length
        mask = torch.arange(ids.shape[1], device=ids.device)[None, :] < lengths.to(ids.device)[:, None]
        # subout max, on the context before its dropout (EncoderLSTM.forward pools, then drops)
        if self.cfg.subout_pool == "padded":
            # the official code pools pad_packed_sequence's output: every position up to the
            # batch's longest instruction, a shorter one's padding counting as zeros
            pooled = context[:, : int(lengths.max())].max(1).values  # (B, H)
        else:
            pooled = context.masked_fill(~mask.unsqueeze(2), float("-inf")).max(1).values  # (B, H)
        h0 = torch.tanh(self.init_h(pooled))
        # the final cells, backward direction first: EncoderLSTM concatenates enc_c_t[-1], enc_c_t[-2]
        c0 = torch.cat([c[1], c[0]], -1)  # (B, H)
        context = self.dropout(context)
        enc = EncodedInstruction(context, mask, h0, c0)
        return enc, (h0, c0)

    # ---------------------------------------------------------------------------------- observing
    def observe(self, obs, features: FeatureTable) -> StepInput:
        cands, u, pano = candidate_and_panorama_inputs(obs, features, self.layout, "interleaved",
                                                       self.cfg.angle_repeat)  # (B, A, D+128), (B, 36, D+128)
        device = features.device
        for x in (u, pano):
            drop_visual_channels(x, self.feature_dim, self.cfg.feature_dropout, self.training, features)
        heading = to_device(obs.heading.astype(np.float32), device)
        elevation = to_device(obs.elevation.astype(np.float32), device)
        return StepInput(valid=to_device(cands.mask, device),
                         teacher=to_device(cands.teacher, device),
                         extra={"u": u, "pano": pano, "cands": cands,
                                "heading_angles": angle_features(heading, elevation, "interleaved",
                                                                 self.cfg.angle_repeat)})

    # ---------------------------------------------------------------------------------- one step
    def step(self, text, word_mask, inp: StepInput, state) -> StepOutput:
        h_tilde0, c0 = state
        u, pano = inp.extra["u"], inp.extra["pano"]
        a_emb = self.dropout(torch.tanh(self.action_embedding(inp.extra["heading_angles"])))  # (B, 64)
        query = self.visual_query(self.dropout(h_tilde0))  # (B, D+128)
        beta = torch.softmax(torch.bmm(pano, query.unsqueeze(2)).squeeze(2), -1)  # (B, 36)
        f_hat = torch.bmm(beta.unsqueeze(1), pano).squeeze(1)  # (B, D+128), raw
        h1, c1 = self.lstm(torch.cat([a_emb, f_hat], -1), (h_tilde0, c0))  # the attended state recurs
        h1_drop = self.dropout(h1)
        ctx, alpha = self.text_attention(h1_drop, text.context, word_mask)  # (B, H), (B, L)
        h_tilde = torch.tanh(self.attention_out(torch.cat([ctx, h1_drop], -1)))  # (B, H)
        cand_query = self.candidate_query(self.dropout(h_tilde))  # (B, D+128)
        logits = torch.bmm(u, cand_query.unsqueeze(2)).squeeze(2).masked_fill(~inp.valid, float("-inf"))
        return StepOutput(logits, h1, c1, ctx, alpha, (h_tilde, c1), {"visual_attention": beta})

    def value(self, out: StepOutput) -> torch.Tensor:
        """The critic's estimate V(h_t) (B,) of the discounted return from this step."""
        return self.critic(out.h).squeeze(1)

    def chosen_visual(self, out: StepOutput, inp: StepInput, action: torch.Tensor) -> torch.Tensor:
        """The raw feature u_a (view feature + angles) of the chosen candidate (zeros for STOP)."""
        return inp.extra["u"][torch.arange(len(action), device=action.device), action]

    def stop_action(self, inp: StepInput) -> torch.Tensor:
        return torch.full((len(inp.teacher),), inp.valid.shape[1] - 1, dtype=torch.long, device=inp.teacher.device)

    def env_actions(self, action: torch.Tensor, inp: StepInput, obs) -> np.ndarray:
        return self.layout.to_env(action.cpu().numpy(), obs.candidate.shape[1])
