"""Speaker-Follower's speaker (Fried et al., NeurIPS 2018): ``speaker.arch=speaker_follower``.

Facts from the official code (ronghanghu/speaker_follower ``tasks/R2R/model.py``:
``SpeakerEncoderLSTM``, ``SpeakerDecoderLSTM``; ``speaker.py``: ``Seq2SeqSpeaker``;
``train_speaker.py`` for the sizes):

- the path is read as the follower reads its steps: per step t (the final STOP included, its
  action feature all zeros) the action feature a_t of the move taken (the feature of the view
  toward the next viewpoint followed by the angles of its exact direction) and the 36 panorama
  views (features followed by the angles of their centres), angles in 4 blocks of 32
  (sin h, cos h, sin e, cos e), headings relative to the heading of the view the agent faces
  (the official simulator's views are discretised), elevations relative to the horizon;
- encoder: from a zero state, for t = 0 .. T-1 over the *longest* path of the batch (a shorter
  path reads zero inputs after its end, and the decoder starts from the state after step T-1,
  as the official manual unroll does): v_t = sum_j beta_j pano_tj with beta = softmax_j((W_v
  pano_tj) . (W_h h_{t-1})) (dot size 256, both with bias); (h_t, c_t) = LSTMCell(2 (D + 128)
  -> 512)(dropout([a_t; v_t])); context = dropout(h_1 .. h_T) masked past each path's length;
  the decoder's initial state is (tanh(W h_T), c_T);
- decoder: Embedding(V, 300) -> dropout -> LSTMCell(300 -> 512) -> dropout(h) -> soft dot
  attention over the context, h_tilde = tanh(W_o [attended; dropout(h)]) -> Linear(512 -> V);
  teacher forcing from the start token; the loss is, per position, the mean negative
  log-likelihood of the non-``<PAD>`` targets, summed over positions (``Seq2SeqSpeaker
  ._score_obs_actions_and_instructions``).

The official vocabulary file has no ``<BOS>``: the official decoder starts from index 3, the
file's fourth word. This speaker has a ``<BOS>`` of its own (fgr2r's speaker vocabulary), which
it never predicts (its logit is -inf: the official output layer has no such row); a converted
checkpoint's ``<BOS>`` embedding is the official row 3, so it computes what the official one
computes. Deliberate differences: a speaker trained here learns its ``<BOS>`` row apart from the
word's; the official GloVe embedding (frozen, no dropout) is not offered (learned embeddings,
with dropout, as the official decoder without GloVe); instructions longer than ``max_length``
keep their ``<EOS>`` (the official truncation drops it); greedy decoding (the official argmax,
``<UNK>`` allowed, at most 80 tokens under the converter's ``speaker.max_decode=80``) never
emits ``<PAD>`` nor an ``<EOS>`` before ``min_words`` words (an empty instruction is no R2R
item), and ends a capped instruction with ``<EOS>``.
"""

from __future__ import annotations

import torch
from torch import nn
from torch.nn import functional as F

from fgr2r.data.views import VIEW_STEP
from fgr2r.models.attention import SoftDotAttention
from fgr2r.models.dropout import Dropout, drop_visual_channels
from fgr2r.models.speaker import (
    SPECIALS,
    PathInputs,
    Speaker,
    SpeakerConfig,
    greedy_tokens,
)
from fgr2r.text.tokenizer import Vocab


def facing_view_heading(heading: torch.Tensor) -> torch.Tensor:
    """Exact headings (...) (radians) -> the heading of the nearest of the 12 views (...), where
    the official discretised simulator puts the agent (start heading snapped, a move ending
    facing the view it went through)."""
    return torch.remainder(torch.round(heading / VIEW_STEP), 12) * VIEW_STEP


class SpeakerFollowerSpeaker(Speaker):
    """Speaker-Follower's speaker (see the module docstring), with :class:`Speaker`'s interface
    (``logits``, ``loss``, ``log_prob``, ``decode``, ``generate``). Uses of ``cfg``:
    ``word_embedding``, ``hidden``, ``dropout``, ``feature_dropout`` (official 0),
    ``angle_repeat``, ``angle_layout`` (official ``blocks``), ``max_decode``; ``attention`` is
    the official dot size 256."""

    attention = 256

    def __init__(self, cfg: SpeakerConfig, vocab: Vocab, feature_dim: int):
        nn.Module.__init__(self)
        for special in SPECIALS:
            vocab.id(special)
        self.cfg, self.vocab, self.feature_dim = cfg, vocab, int(feature_dim)
        self.pad, self.unk, self.eos, self.bos = (vocab.id(s) for s in SPECIALS)
        h = cfg.hidden
        self.input_dim = self.feature_dim + 4 * cfg.angle_repeat
        self.drop = Dropout(cfg.dropout)
        self.view_query = nn.Linear(h, self.attention)
        self.view_key = nn.Linear(self.input_dim, self.attention)
        self.path_lstm = nn.LSTMCell(2 * self.input_dim, h)
        self.init_h = nn.Linear(h, h)
        self.embedding = nn.Embedding(len(vocab), cfg.word_embedding)
        self.decoder_lstm = nn.LSTMCell(cfg.word_embedding, h)
        self.word_attention = SoftDotAttention(h, h)
        self.attention_out = nn.Linear(2 * h, h, bias=False)
        self.projection = nn.Linear(h, len(vocab))

    # ------------------------------------------------------------------------------ encoder
    def path_features(self, inputs: PathInputs, features) -> tuple[torch.Tensor, torch.Tensor]:
        """As :meth:`Speaker.path_features`, the headings relative to the faced view's heading."""
        layout, repeat = self.cfg.angle_layout, self.cfg.angle_repeat
        facing = facing_view_heading(inputs.heading)
        actions = features.views_with_angles(inputs.viewpoint, inputs.action_view,
                                             inputs.action_heading + (inputs.heading - facing),
                                             inputs.action_elevation, layout, repeat)  # (B, T, D+4r)
        pano = features.panorama_with_angles(inputs.viewpoint, facing, None, layout, repeat)  # (B, T, 36, D+4r)
        return actions, pano

    def encode_state(self, inputs: PathInputs, features):
        """-> context (B, T, H), mask (B, T) bool, the decoder's initial (h, c) each (B, H)."""
        actions, pano = self.path_features(inputs, features)
        return self.encode_tensors(actions, pano, inputs.lengths.to(actions.device), features)

    def encode_tensors(self, actions: torch.Tensor, pano: torch.Tensor, lengths: torch.Tensor, features=None):
        """The encoder on model inputs: actions (B, T, D+4r), pano (B, T, 36, D+4r) (zeros past
        each path's ``lengths`` (B,)) -> as :meth:`encode_state`."""
        if self.cfg.feature_dropout:
            for x in (actions, pano):
                drop_visual_channels(x, self.feature_dim, self.cfg.feature_dropout, self.training, features)
        b, t = actions.shape[:2]
        h = actions.new_zeros(b, self.cfg.hidden)
        c = actions.new_zeros(b, self.cfg.hidden)
        states = []
        for step in range(t):  # every path runs T steps (see the module docstring)
            keys = self.view_key(pano[:, step])  # (B, 36, attention)
            beta = torch.softmax(torch.bmm(keys, self.view_query(h).unsqueeze(2)).squeeze(2), -1)  # (B, 36)
            seen = torch.bmm(beta.unsqueeze(1), pano[:, step]).squeeze(1)  # (B, D+4r)
            h, c = self.path_lstm(self.drop(torch.cat([actions[:, step], seen], -1)), (h, c))
            states.append(h)
        ctx = self.drop(torch.stack(states, 1))  # (B, T, H)
        mask = torch.arange(t, device=ctx.device)[None, :] < lengths[:, None]
        return ctx, mask, (torch.tanh(self.init_h(h)), c)

    def encode(self, inputs: PathInputs, features) -> tuple[torch.Tensor, torch.Tensor]:
        ctx, mask, _ = self.encode_state(inputs, features)
        return ctx, mask

    # ------------------------------------------------------------------------------ decoder
    def decode_steps(self, words: torch.Tensor, ctx: torch.Tensor, mask: torch.Tensor, state):
        """words (B, L) -> logits (B, L, V) for the token after each, path attention (B, L, T),
        the final (h, c). ``<BOS>``'s logit is -inf."""
        logits, alphas = [], []
        h, c = state
        emb = self.drop(self.embedding(words))  # (B, L, E)
        for i in range(words.shape[1]):
            h, c = self.decoder_lstm(emb[:, i], (h, c))
            h_drop = self.drop(h)
            attended, alpha = self.word_attention(h_drop, ctx, mask)  # (B, H), (B, T)
            h_tilde = torch.tanh(self.attention_out(torch.cat([attended, h_drop], -1)))
            logits.append(self.projection(h_tilde))
            alphas.append(alpha)
        logits = torch.stack(logits, 1)
        logits = logits.index_fill(2, torch.tensor([self.bos], device=logits.device), float("-inf"))
        return logits, torch.stack(alphas, 1), (h, c)

    def logits(self, inputs: PathInputs, features, ids: torch.Tensor) -> torch.Tensor:
        """Teacher forcing: ids (B, L) ``<BOS> words <EOS> <PAD>..`` -> logits (B, L - 1, V)."""
        ctx, mask, state = self.encode_state(inputs, features)
        return self.decode_steps(ids[:, :-1].to(ctx.device), ctx, mask, state)[0]

    def loss(self, inputs: PathInputs, features, ids: torch.Tensor) -> torch.Tensor:
        """The official loss: per position, the mean cross-entropy of its non-``<PAD>`` targets,
        summed over the positions that have one (a scalar)."""
        return self.loss_from_logits(self.logits(inputs, features, ids), ids[:, 1:])

    def loss_from_logits(self, logits: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
        """logits (B, N, V), target (B, N) -> the official summed per-position loss."""
        target = target.to(logits.device)
        nll = F.cross_entropy(logits.transpose(1, 2), target, ignore_index=self.pad, reduction="none")  # (B, N)
        real = (target != self.pad).float()
        counted = real.sum(0)  # (N,)
        return ((nll * real).sum(0)[counted > 0] / counted[counted > 0]).sum()

    @torch.no_grad()
    def decode(self, inputs: PathInputs, features, max_decode: int | None = None,
               min_words: int = 1) -> torch.Tensor:
        """Greedy decoding, as :meth:`Speaker.decode` (same output), with the official choice:
        the argmax over the official vocabulary, ``<UNK>`` included (``Seq2SeqSpeaker`` with
        ``feedback='argmax'``); only ``<PAD>`` (fgr2r's padding id) and ``<BOS>`` are never
        produced, nor ``<EOS>`` before ``min_words`` words."""
        n_max = int(max_decode or self.cfg.max_decode)
        was_training = self.training
        self.eval()
        try:
            ctx, mask, state = self.encode_state(inputs, features)
            b = ctx.shape[0]
            word = torch.full((b, 1), self.bos, dtype=torch.long, device=ctx.device)
            banned = torch.tensor([self.pad, self.bos], device=ctx.device)

            def step(word, state):
                logits, _, state = self.decode_steps(word, ctx, mask, state)
                return logits, state

            return greedy_tokens(step, word, state, banned, self.eos, self.pad, n_max, min_words)
        finally:
            self.train(was_training)
