"""Seq2Seq (Anderson et al., CVPR 2018): the low-level action space, attention with h_t.

What the official code computes (Matterport3DSimulator ``tasks/R2R``: ``model.py``
``EncoderLSTM``, ``AttnDecoderLSTM``, ``SoftDotAttention``; ``agent.py`` ``Seq2SeqAgent``), and
this module too (``tests/parity/test_parity_seq2seq.py`` checks it step by step, to 1e-5):

- instruction: reversed words + ``<EOS>``, 80 positions; Embedding 256 -> dropout -> LSTM 512
  -> dropout; decoder starts from h_0 = tanh(W h_T), c_0 = c_T (bidirectional: two 256-d
  directions, h_T and c_T as [backward; forward], the context as [forward; backward]);
- step t: x_t = dropout([Emb_a(a_{t-1}) (32); f_t]), f_t the feature of the view the agent
  faces; (h_t, c_t) = LSTMCell(x_t); attention with dropout(h_t) over the context;
  h_tilde = tanh(W_out [c_t; dropout(h_t)]) (the same dropped h_t as the attention's query);
  logits = Linear(h_tilde) over left, right, up, down, forward, stop; ``forward`` is masked when
  nothing is in view;
- a_0 = ``<start>``; 20 steps; student forcing (sampling) in training; the imitation loss is,
  per step, the cross entropy mean over the agents not yet ended, summed over the steps.

One difference, without effect on any output that is read: officially the action embedding
has an eighth row, ``<ignore>``, which teacher feedback feeds to agents that have ended; here
an ended agent is fed STOP, and the converter (``fgr2r.official.seq2seq``) drops that row.

With ``subinstr``, v^a_t is f_t (the low-level agent acts in the direction it faces) and
x_hat is the attended context c_t.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

from fgr2r.agents.base import Backbone, StepInput, StepOutput
from fgr2r.agents.batch import Batch
from fgr2r.data.features import FeatureTable
from fgr2r.models.attention import SoftDotAttention
from fgr2r.models.deferred import StepLSTMCell
from fgr2r.models.dropout import Dropout
from fgr2r.models.encoder import InstructionEncoder
from fgr2r.options import BOOL, COUNT, DROPOUT, check_fields, option
from fgr2r.sim.lowlevel import FORWARD, STOP
from fgr2r.text.tokenizer import EOS, PAD, UNK, EncodingScheme
from fgr2r.transfers import to_device

NUM_ACTIONS = 6  # left, right, up, down, forward, stop
START_ACTION = 6  # the input token <start> of the action embedding
SPECIALS = (PAD, UNK, EOS)


@dataclass(frozen=True)
class Seq2SeqConfig:
    """``agent.params`` of ``agent=seq2seq``: the official values (Matterport3DSimulator tasks/R2R/train.py),
    each with its help and accepted values (the schema of ``fgr2r.conf.schema``)."""

    word_embedding: int = option(256, "word embedding size", COUNT)
    action_embedding: int = option(32, "action embedding size", COUNT)
    hidden: int = option(512, "LSTM size", COUNT)
    max_length: int = option(80, "[instruction positions]", COUNT)
    max_steps: int = option(20, "[decoding steps] low-level actions", COUNT)
    dropout: float = option(0.5, "dropout of the embeddings and the LSTM outputs", DROPOUT)
    bidirectional: bool = option(False, "a bidirectional instruction encoder (official: false)", BOOL)

    def __post_init__(self):
        check_fields(self, "agent.params.")


def _backward_first(x: torch.Tensor) -> torch.Tensor:
    """(B, H) [forward; backward] halves -> [backward; forward]."""
    forward, backward = x.chunk(2, dim=-1)
    return torch.cat([backward, forward], -1)


class Seq2Seq(Backbone):
    action_space = "lowlevel"

    def __init__(self, cfg: Seq2SeqConfig, vocab_size: int, feature_dim: int):
        super().__init__()
        self.cfg = cfg
        self.scheme = EncodingScheme(reverse=True, start=None, eos=EOS, max_length=cfg.max_length)
        self.specials = SPECIALS
        self.max_steps = cfg.max_steps
        h = cfg.hidden
        self.state_dim, self.visual_dim, self.text_dim = h, feature_dim, h
        self.encoder = InstructionEncoder(vocab_size, cfg.word_embedding, h, cfg.bidirectional, cfg.dropout)
        self.init_h = nn.Linear(h, h)
        self.action_embedding = nn.Embedding(NUM_ACTIONS + 1, cfg.action_embedding)
        self.dropout = Dropout(cfg.dropout)
        self.lstm = StepLSTMCell(cfg.action_embedding + feature_dim, h)
        self.attention = SoftDotAttention(h, h)
        self.attention_out = nn.Linear(2 * h, h, bias=False)
        self.decoder = nn.Linear(h, NUM_ACTIONS)

    def encode(self, batch: Batch):
        enc = self.encoder(batch.ids, batch.lengths)
        h, c = enc.h, enc.c
        if self.cfg.bidirectional:
            # the official EncoderLSTM puts the backward direction's final state first
            # ([h_bwd; h_fwd], model.py), the context's directions stay [fwd; bwd]
            h, c = _backward_first(h), _backward_first(c)
        prev = torch.full((len(batch),), START_ACTION, dtype=torch.long, device=batch.ids.device)
        return enc, (torch.tanh(self.init_h(h)), c, prev)

    def observe(self, obs, features: FeatureTable) -> StepInput:
        device = features.device
        valid = torch.ones((len(obs.viewpoint), NUM_ACTIONS), dtype=torch.bool, device=device)
        valid[:, FORWARD] = to_device(obs.can_forward, device)
        f = features.views(to_device(obs.viewpoint, device), to_device(obs.view_index, device))
        return StepInput(valid=valid, teacher=to_device(obs.teacher, device), extra={"f": f})

    def step(self, text, word_mask, inp: StepInput, state) -> StepOutput:
        h0, c0, prev = state
        x = self.dropout(torch.cat([self.action_embedding(prev), inp.extra["f"]], -1))
        h1, c1 = self.lstm(x, (h0, c0))
        h1_drop = self.dropout(h1)  # the official code attends with, and concatenates, the dropped h_t
        context, alpha = self.attention(h1_drop, text.context, word_mask)
        h_tilde = torch.tanh(self.attention_out(torch.cat([context, h1_drop], -1)))
        logits = self.decoder(h_tilde).masked_fill(~inp.valid, float("-inf"))
        return StepOutput(logits, h1, c1, context, alpha, (h1, c1))

    def chosen_visual(self, out: StepOutput, inp: StepInput, action: torch.Tensor) -> torch.Tensor:
        return inp.extra["f"]

    def commit(self, out: StepOutput, inp: StepInput, action: torch.Tensor):
        h, c = out.state
        return h, c, action

    def stop_action(self, inp: StepInput) -> torch.Tensor:
        return torch.full((len(inp.teacher),), STOP, dtype=torch.long, device=inp.teacher.device)

    def env_actions(self, action: torch.Tensor, inp: StepInput, obs) -> np.ndarray:
        return action.cpu().numpy()
