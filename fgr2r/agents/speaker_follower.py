"""Speaker-Follower (Fried et al., NeurIPS 2018): the follower, a panoramic backbone.

Facts from the official code (ronghanghu/speaker_follower ``tasks/R2R``: ``model.py`` ``EncoderLSTM``,
``AttnDecoderLSTM``; ``env.py``; ``follower.py``; ``train.py``), checked against it by
``tests/parity/test_parity_speaker_follower.py``:

- instruction: reversed words + ``<EOS>``, 80 positions; Embedding 300 (GloVe, frozen, in the
  official runs) -> LSTM 512; context dropout 0.5; the decoder starts from h_0 = tanh(W h_T),
  c_0 = c_T;
- panoramic candidates with STOP first (a zero feature); a candidate's feature u_k is the feature
  of the view nearest the neighbour, in the panorama of the agent's own viewpoint, followed by the angles of the neighbour's *exact* direction
  (heading relative to the agent, elevation relative to the horizon), 4 blocks of 32:
  sin h, cos h, sin e, cos e;
- the panorama: the 36 view features, each followed by the angles of its centre relative to the
  agent's heading (elevation absolute), same layout;
- step t: visual attention over the 36 views with h_{t-1}: beta = softmax_j((W_v v_j) . (W_h
  h_{t-1})), v_hat = sum_j beta_j v_j (raw); (h_t, c_t) = LSTMCell(dropout([u_{t-1}; v_hat]));
  textual attention with dropout(h_t): h_tilde = tanh(W_out [ctx_t; dropout(h_t)]);
  logit_k = w_o . ((A h_tilde) * (U u_k)) + b (the official ``EltwiseProdScoring``);
- u_{-1} = 0; 10 steps; student forcing; Adam 1e-4 with weight decay 5e-4, batch 100.

Word embeddings are learned by default (with dropout on them, as the official encoder does
without GloVe). With ``glove_path`` the embedding rows of the vocabulary's words are loaded from a
GloVe text file and the whole embedding is frozen (no dropout on it, as officially); rows of
words the file lacks keep their random initialisation (``<PAD>`` stays zero). Loading needs the
vocabulary, which the backbone builder does not see: call :meth:`SpeakerFollower.load_glove`
with it once built (an encoder with ``glove_path`` set and nothing loaded refuses to run).

With ``subinstr``: x_hat is the attended instruction vector ctx_t (``text_dim`` = hidden) and
v^a_t is the *raw* candidate feature u_a of the chosen action, view feature + angles
(``visual_dim`` = feature_dim + 4 * angle_repeat; zeros for STOP).

Headings (``heading``): the official simulator runs with discretised views
(``setDiscretizedViewingAngles(True)`` in ``tasks/R2R/env.py``), so the agent's heading is always
that of a view: the start heading is snapped to the nearest 30 degrees, and a move leaves the
agent facing the view it moved through (the view nearest the neighbour). The panorama's heading
angles (``build_viewpoint_loc_embedding``) and the candidates' (``_build_action_embedding``) are
relative to that view heading. ``heading: view`` (the default) does the same: the angles are
taken relative to the heading of the view the agent faces (``obs.view_index``), which is the
official heading after a start or a move; ``heading: exact`` takes them relative to the
environment's exact heading (the move's exact direction), as fgr2r's environment keeps it.

Deviations, stated: after a move the agent is level (elevation 0), not at the view's elevation
(no model input depends on it: every elevation the model reads is relative to the horizon);
candidates are not sorted by |heading| (the order does not change the model: scoring is per
candidate); a neighbour's view is the nearest heading and the nearest elevation level rounded
separately, which is the official minimum angular distance except on exact ties.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch import nn

from fgr2r.agents.base import Backbone, StepInput, StepOutput
from fgr2r.agents.batch import Batch
from fgr2r.data.features import FeatureTable
from fgr2r.data.views import VIEW_STEP
from fgr2r.errors import DataError
from fgr2r.models.attention import SoftDotAttention
from fgr2r.models.deferred import StepLSTMCell
from fgr2r.models.dropout import Dropout
from fgr2r.models.encoder import EncodedInstruction, InstructionEncoder
from fgr2r.models.recurrent import run_lstm
from fgr2r.options import COUNT, DROPOUT, TEXT, check_fields, nullable, one_of, option
from fgr2r.sim.actions import StopLayout
from fgr2r.text.tokenizer import EOS, PAD, UNK, EncodingScheme
from fgr2r.transfers import to_device

SPECIALS = (PAD, UNK, EOS)
HEADINGS = ("view", "exact")  # what the angle features' headings are relative to (see the module docstring)


def facing_view_heading(obs):
    """The observation with the agent's heading replaced by that of the view it faces
    (``view_index % 12`` x 30 degrees) and the candidates' headings made relative to it (the
    official discretised simulator's headings). -> a new observation; ``obs`` is unchanged."""
    snapped = (obs.view_index % 12) * VIEW_STEP  # (B,) radians
    return dataclasses.replace(obs, heading=snapped,
                               candidate_heading=obs.candidate_heading + (obs.heading - snapped)[:, None])


@dataclass(frozen=True)
class SpeakerFollowerConfig:
    """``agent.params`` of ``agent=speaker_follower``: the official follower's values
    (ronghanghu/speaker_follower tasks/R2R train.py, model.py), each with its help and accepted values
    (the schema of ``fgr2r.conf.schema``)."""

    word_embedding: int = option(300, "word embedding size (the GloVe size)", COUNT)
    hidden: int = option(512, "LSTM size (encoder and decoder)", COUNT)
    attention: int = option(256, "common size of the visual attention's query (h_{t-1}) and keys (36 views)", COUNT)
    scoring: int = option(256, "common size of h_tilde and the candidates in the element-wise-product scoring",
                          COUNT)
    max_length: int = option(80, "[instruction positions] reversed words + <EOS>", COUNT)
    max_steps: int = option(10, "[decoding steps] panoramic moves", COUNT)
    dropout: float = option(0.5, "on the context, the LSTM input and h_t (and learned word embeddings)", DROPOUT)
    angle_repeat: int = option(32, "repeats of the 4 angle features (sin h, cos h, sin e, cos e blocks)", COUNT)
    glove_path: str | None = option(None, "GloVe text file (word v_1 .. v_300 a line): loads the vocabulary's "
                                    "rows, frozen; null: learned", nullable(TEXT))
    heading: str = option("view", "angles relative to the heading of the view the agent faces (official: "
                          "discretised views) | exact (the environment's exact heading)", one_of(*HEADINGS))

    def __post_init__(self):
        check_fields(self, "agent.params.")


def load_glove(path: str | Path, words: Sequence[str], dim: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Read a GloVe text file (``word v_1 ... v_dim`` per line) for ``words``.

    -> (vectors (V, dim) float32, zeros where unknown; known (V,) bool). A missing file, a line
    with a wrong number of values or a non-number is a :class:`DataError` naming the file and
    line; so is a file that knows none of the words.
    """
    path = Path(path)
    if not path.is_file():
        raise DataError("no such GloVe file (agent.params.glove_path)", file=str(path))
    index = {w: i for i, w in enumerate(words)}
    vectors = torch.zeros(len(words), dim)
    known = torch.zeros(len(words), dtype=torch.bool)
    with open(path, encoding="utf-8") as f:
        for n, line in enumerate(f, 1):
            parts = line.rstrip("\n").rstrip().split(" ")
            if parts == [""]:
                continue
            if len(parts) != dim + 1:
                raise DataError(f"expected a word and {dim} numbers (agent.params.word_embedding), "
                                f"found {len(parts) - 1} values", file=str(path), item=f"line {n}")
            i = index.get(parts[0])
            if i is None:
                continue
            try:
                vectors[i] = torch.tensor([float(x) for x in parts[1:]])
            except ValueError:
                raise DataError("a value is not a number", file=str(path), item=f"line {n}") from None
            known[i] = True
    if not known.any():
        raise DataError("the file has none of the vocabulary's words", file=str(path))
    return vectors, known


class SpeakerFollower(Backbone):
    action_space = "panoramic"

    def __init__(self, cfg: SpeakerFollowerConfig, vocab_size: int, feature_dim: int):
        super().__init__()
        self.cfg = cfg
        self.scheme = EncodingScheme(reverse=True, start=None, eos=EOS, max_length=cfg.max_length)
        self.specials = SPECIALS
        self.max_steps = cfg.max_steps
        self.layout = StopLayout("first")
        h = cfg.hidden
        self.input_dim = feature_dim + 4 * cfg.angle_repeat  # u_k and v_j
        self.state_dim, self.visual_dim, self.text_dim = h, self.input_dim, h
        # only its embedding and LSTM are used: encode() leaves dropout off a frozen embedding
        self.encoder = InstructionEncoder(vocab_size, cfg.word_embedding, h, dropout=cfg.dropout)
        self.init_h = nn.Linear(h, h)
        self.visual_query = nn.Linear(h, cfg.attention)
        self.visual_key = nn.Linear(self.input_dim, cfg.attention)
        self.lstm = StepLSTMCell(2 * self.input_dim, h)
        self.text_attention = SoftDotAttention(h, h)
        self.attention_out = nn.Linear(2 * h, h, bias=False)
        self.score_h = nn.Linear(h, cfg.scoring)
        self.score_u = nn.Linear(self.input_dim, cfg.scoring)
        self.score_out = nn.Linear(cfg.scoring, 1)
        self.dropout = Dropout(cfg.dropout)
        self.glove_loaded = False

    # ---------------------------------------------------------------------------------- GloVe
    def load_glove(self, vocab) -> torch.Tensor:
        """Load ``cfg.glove_path`` into the embedding rows of ``vocab``'s words (a
        :class:`~fgr2r.text.tokenizer.Vocab` or a list of words) and freeze the embedding.
        -> known (V,) bool, the rows that were set. A no-op (all False) without ``glove_path``."""
        words = list(getattr(vocab, "words", vocab))
        emb = self.encoder.embedding
        if len(words) != emb.num_embeddings:
            raise ValueError(f"the vocabulary has {len(words)} words, the embedding {emb.num_embeddings} rows")
        if self.cfg.glove_path is None:
            return torch.zeros(len(words), dtype=torch.bool)
        vectors, known = load_glove(self.cfg.glove_path, words, emb.embedding_dim)
        with torch.no_grad():
            emb.weight[known] = vectors[known].to(emb.weight.device)
        emb.weight.requires_grad_(False)
        self.glove_loaded = True
        return known

    # ---------------------------------------------------------------------------------- encoding
    def encode(self, batch: Batch):
        if self.cfg.glove_path is not None and not self.glove_loaded:
            raise RuntimeError("agent.params.glove_path is set but not loaded: call backbone.load_glove(vocab)")
        ids, lengths = batch.ids, batch.lengths
        emb = self.encoder.embedding(ids)  # (B, L, E)
        if not self.glove_loaded:
            emb = self.dropout(emb)
        context, (h, c) = run_lstm(self.encoder.lstm, emb, lengths)  # (B, L, H)
        mask = torch.arange(ids.shape[1], device=ids.device)[None, :] < lengths.to(ids.device)[:, None]
        enc = EncodedInstruction(self.dropout(context), mask, h[-1], c[-1])
        prev = torch.zeros(len(batch), self.input_dim, device=ids.device)  # u_begin
        return enc, (torch.tanh(self.init_h(enc.h)), enc.c, prev)

    # ---------------------------------------------------------------------------------- observing
    def observe(self, obs, features: FeatureTable) -> StepInput:
        if self.cfg.heading == "view":
            obs = facing_view_heading(obs)
        r = self.cfg.angle_repeat
        cands = self.layout.arrange(obs)
        # u_k: the view toward neighbour k in the panorama of the agent's own viewpoint (official
        # _build_action_embedding reads the current viewpoint's features); STOP and padding -1
        here = np.where(cands.viewpoint >= 0, obs.viewpoint[:, None], -1)  # (B, A)
        u = features.views_with_angles(here, cands.view, cands.heading, cands.elevation, "blocks", r)
        pano = features.panorama_with_angles(obs.viewpoint, obs.heading, None, "blocks", r)
        device = features.device
        return StepInput(valid=to_device(cands.mask, device),
                         teacher=to_device(cands.teacher, device),
                         extra={"u": u, "pano": pano, "cands": cands})

    # ---------------------------------------------------------------------------------- one step
    def step(self, text, word_mask, inp: StepInput, state) -> StepOutput:
        h0, c0, prev = state
        u, pano = inp.extra["u"], inp.extra["pano"]
        keys = self.visual_key(pano)  # (B, 36, attention)
        beta = torch.softmax(torch.bmm(keys, self.visual_query(h0).unsqueeze(2)).squeeze(2), -1)  # (B, 36)
        v_hat = torch.bmm(beta.unsqueeze(1), pano).squeeze(1)  # (B, D+128), raw
        h1, c1 = self.lstm(self.dropout(torch.cat([prev, v_hat], -1)), (h0, c0))
        h1_drop = self.dropout(h1)
        ctx, alpha = self.text_attention(h1_drop, text.context, word_mask)  # (B, H), (B, L)
        h_tilde = torch.tanh(self.attention_out(torch.cat([ctx, h1_drop], -1)))  # (B, H)
        prod = self.score_h(h_tilde).unsqueeze(1) * self.score_u(u)  # (B, A, scoring)
        logits = self.score_out(prod).squeeze(2).masked_fill(~inp.valid, float("-inf"))  # (B, A)
        return StepOutput(logits, h1, c1, ctx, alpha, (h1, c1), {"visual_attention": beta})

    def chosen_visual(self, out: StepOutput, inp: StepInput, action: torch.Tensor) -> torch.Tensor:
        """The raw feature u_a (view feature + angles) of the chosen candidate (zeros for STOP)."""
        return inp.extra["u"][torch.arange(len(action), device=action.device), action]

    def commit(self, out: StepOutput, inp: StepInput, action: torch.Tensor):
        h, c = out.state
        return h, c, self.chosen_visual(out, inp, action)  # u_t, the next step's LSTM input

    def stop_action(self, inp: StepInput) -> torch.Tensor:
        return torch.zeros(len(inp.teacher), dtype=torch.long, device=inp.teacher.device)

    def env_actions(self, action: torch.Tensor, inp: StepInput, obs) -> np.ndarray:
        return self.layout.to_env(action.cpu().numpy(), obs.candidate.shape[1])
