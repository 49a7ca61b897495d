"""The speaker: an instruction generator from a path (EnvDrop's, Tan et al. NAACL 2019).

Facts from the official code (airsplay/R2R-EnvDrop ``r2r_src/model.py``: ``SpeakerEncoder``,
``SpeakerDecoder``; ``speaker.py``), checked numerically against it by
``tests/parity/test_parity_envdrop_speaker.py``:

- the path is the teacher's rollout: per viewpoint t of the path, the action feature a_t of the
  move taken there (the feature of the view nearest the next viewpoint, followed by the angles
  of the move's exact direction: heading relative to the agent, elevation absolute; the last
  step is STOP, all zeros) and the 36 panorama views (features followed by the angles of their
  centres, heading relative to the agent, elevation absolute); angles interleaved
  ``[sin h, cos h, sin e, cos e] x 32`` as EnvDrop lays them out;
- encoder: feature dropout (0.3) on the visual channels -> bi-LSTM (2 x 256) over a_t ->
  dropout -> per step soft attention of that output over the step's 36 views,
  tanh(W_o [view context; h]) -> dropout -> second bi-LSTM (2 x 256) -> dropout: the path
  context (B, T, 512), masked by path length;
- decoder: Embedding(V, 256, pad 0) -> dropout -> LSTM(256 -> 512) from a zero state ->
  dropout -> soft dot attention over the path context -> dropout -> Linear(512 -> V); teacher
  forcing, cross-entropy ignoring ``<PAD>``, predicting tokens 1.. of ``<BOS> words <EOS>``;
- inference: greedy argmax with ``<UNK>`` banned, at most 120 tokens, ``<EOS>`` forced at the
  end of an unterminated instruction.

Features are read only through the ``features`` argument's ``views_with_angles`` and
``panorama_with_angles`` (and its ``dim`` and ``device``), so a wrapper that masks channels (environmental dropout: one channel mask
per batch, shared by every view and step;
:class:`~fgr2r.data.feature_dropout.ChannelMaskedFeatures`) can stand in for a
:class:`~fgr2r.data.features.FeatureTable`; on a wrapper with ``replaces_feature_dropout`` the
speaker's own feature dropout is skipped, as the listener's is.

The path inputs come from stepping :class:`~fgr2r.sim.panoramic.PanoramicEnv` along the path
(:func:`path_inputs`), so the speaker sees exactly the candidates, views and angles the
panoramic followers see. The bi-LSTMs read the padding of shorter paths as the official ones
do (``padding: read``: the backward direction of a shorter path starts in its padding, zero
actions and its last viewpoint's panorama repeated, so a path's encoding depends on the longest
path of its batch); ``padding: packed`` runs each path over its own steps. Deviations, stated:
after a move the agent faces the move's exact direction, level (the environment's convention),
not a discretised view, and the panorama's headings are relative to that heading (officially to
the heading of the view the agent faces); greedy decoding also bans ``<PAD>`` and ``<BOS>``
(officially only ``<UNK>``).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

from fgr2r.data.graph import NavGraph
from fgr2r.errors import DataError
from fgr2r.models.attention import masked_softmax
from fgr2r.models.dropout import Dropout, drop_visual_channels
from fgr2r.models.recurrent import run_lstm
from fgr2r.sim.actions import NUM_VIEWS
from fgr2r.sim.panoramic import STOP, PanoramicEnv
from fgr2r.text.tokenizer import BOS, EOS, PAD, UNK, EncodingScheme, Vocab, tokenize

SPECIALS = (PAD, UNK, EOS, BOS)  # the speaker's vocabulary: EnvDrop's train vocabulary + <BOS>
ANGLE_LAYOUTS = ("interleaved", "blocks")
ARCHS = ("envdrop", "speaker_follower")  # speaker.arch: this module's network | fgr2r.models.speaker_follower_speaker
PADDINGS = ("read", "packed")


@dataclass(frozen=True)
class SpeakerConfig:
    """Hyperparameters (official EnvDrop values)."""

    word_embedding: int = 256  # word embedding size
    hidden: int = 512  # decoder LSTM and path context size (each bi-LSTM: hidden / 2 per direction)
    dropout: float = 0.6  # on the encoder's LSTM outputs, the word embeddings and the decoder's outputs
    feature_dropout: float = 0.3  # element-wise, on the visual channels of every view (not the angles)
    angle_repeat: int = 32  # 4 x 32 = 128 angle features
    angle_layout: str = "interleaved"  # interleaved (EnvDrop) | blocks (Speaker-Follower)
    max_length: int = 80  # training instruction positions, <BOS> and <EOS> included
    max_decode: int = 120  # greedy decoding: at most this many tokens, the final <EOS> included
    arch: str = "envdrop"  # the network: envdrop (this module) | speaker_follower (Fried et al.)
    padding: str = "read"  # read: the bi-LSTMs run over every step of the batch, a shorter path's padding (zero
    #                        actions, its last panorama repeated) included, as officially | packed: each path alone

    def __post_init__(self):
        if self.arch not in ARCHS:
            raise ValueError(f"unknown speaker arch '{self.arch}'; known: {', '.join(ARCHS)}")
        if self.hidden % 2:
            raise ValueError(f"speaker hidden={self.hidden} must be even (two directions of hidden/2)")
        if self.angle_layout not in ANGLE_LAYOUTS:
            raise ValueError(f"unknown angle layout '{self.angle_layout}'; known: {', '.join(ANGLE_LAYOUTS)}")
        if self.padding not in PADDINGS:
            raise ValueError(f"unknown speaker padding '{self.padding}'; known: {', '.join(PADDINGS)}")
        if self.max_decode < 1 or self.max_length < 2:
            raise ValueError("speaker max_decode must be >= 1 and max_length >= 2")


# ---------------------------------------------------------------------------------- inputs
@dataclass
class PathInputs:
    """What the speaker reads of B paths of at most T viewpoints (T steps: the moves and STOP).

    Indices, not features: the features are gathered when the speaker encodes, through the
    feature object it is given. Angles in radians; padding after a path's end has viewpoint -1.
    """

    viewpoint: torch.Tensor  # (B, T) long, global viewpoint of each step, -1 padded
    heading: torch.Tensor  # (B, T) float32, the agent's absolute heading there, [0, 2pi)
    action_view: torch.Tensor  # (B, T) long, view index nearest the move (-1: STOP and padding)
    action_heading: torch.Tensor  # (B, T) float32, the move's direction relative to the agent's heading
    action_elevation: torch.Tensor  # (B, T) float32, the move's elevation relative to the horizon
    lengths: torch.Tensor  # (B,) long, viewpoints per path (= steps, STOP included)

    def __len__(self) -> int:
        return int(self.viewpoint.shape[0])

    @property
    def mask(self) -> torch.Tensor:
        """(B, T) bool, True on the steps of each path."""
        t = self.viewpoint.shape[1]
        return torch.arange(t, device=self.lengths.device)[None, :] < self.lengths[:, None]

    def to(self, device: torch.device | str) -> PathInputs:
        return PathInputs(*(getattr(self, f).to(device) for f in
                            ("viewpoint", "heading", "action_view", "action_heading", "action_elevation",
                             "lengths")))


def path_inputs(env: PanoramicEnv | NavGraph, paths: Sequence[Sequence[int]],
                headings: Sequence[float], names: Sequence[str] | None = None) -> PathInputs:
    """Follow B paths through the panoramic environment and record what the speaker reads.

    ``paths``: per path, its global viewpoint indices (a :class:`NavGraph`'s, same scan),
    start first; ``headings`` (B,) the start headings in radians. At viewpoint t the move to
    viewpoint t + 1 is the candidate leading there (for a shortest path: the teacher's action);
    at the last viewpoint, STOP. ``names`` (e.g. path ids) name a path in errors: a path whose
    consecutive viewpoints are not neighbours is a :class:`DataError`.
    """
    if isinstance(env, NavGraph):
        env = PanoramicEnv(env)
    b = len(paths)
    if b == 0 or len(headings) != b:
        raise ValueError(f"path_inputs needs B >= 1 paths and B headings, got {b} and {len(headings)}")
    lengths = np.array([len(p) for p in paths], dtype=np.int64)
    if (lengths == 0).any():
        k = int(np.flatnonzero(lengths == 0)[0])
        raise DataError("empty path", item=None if names is None else str(names[k]), field="path")
    t_max = int(lengths.max())
    padded = np.full((b, t_max), -1, dtype=np.int64)
    for k, p in enumerate(paths):
        padded[k, : len(p)] = p
    viewpoint = np.full((b, t_max), -1, dtype=np.int64)
    heading = np.zeros((b, t_max))
    view = np.full((b, t_max), -1, dtype=np.int64)
    act_h = np.zeros((b, t_max))
    act_e = np.zeros((b, t_max))
    goal = padded[np.arange(b), lengths - 1]
    obs = env.reset_arrays(padded[:, 0], goal, np.asarray(headings, dtype=np.float64))
    rows = np.arange(b)
    for t in range(t_max):
        here = t < lengths
        viewpoint[here, t] = obs.viewpoint[here]
        heading[here, t] = obs.heading[here]
        moving = t < lengths - 1
        nxt = padded[:, t + 1] if t + 1 < t_max else np.full(b, -1)
        hit = (obs.candidate == nxt[:, None]) & obs.candidate_mask  # (B, K)
        lost = moving & ~hit.any(1)
        if lost.any():
            k = int(np.flatnonzero(lost)[0])
            keys = env.graph.keys
            raise DataError(f"viewpoints {keys[padded[k, t]]} and {keys[padded[k, t + 1]]} (positions {t}, "
                            f"{t + 1}) are not neighbours", item=None if names is None else str(names[k]),
                            field="path")
        slot = np.where(moving, hit.argmax(1), STOP)
        m = rows[moving]
        view[m, t] = obs.candidate_view[m, slot[m]]
        act_h[m, t] = obs.candidate_heading[m, slot[m]]
        act_e[m, t] = obs.candidate_elevation[m, slot[m]]
        obs = env.step(slot)
    as_f = lambda a: torch.from_numpy(a).float()
    return PathInputs(torch.from_numpy(viewpoint), as_f(heading), torch.from_numpy(view), as_f(act_h), as_f(act_e),
                      torch.from_numpy(lengths))


def encode_instructions(texts: Sequence[str | Sequence[str]], vocab: Vocab, max_length: int = 80) -> torch.Tensor:
    """Instructions (strings, or token lists) -> ids (B, L) long: ``<BOS> words <EOS>``, padded
    with ``<PAD>`` (0) to the longest, at most ``max_length`` positions (a longer one keeps its
    ``<EOS>`` in the last position, as EnvDrop's tokenizer does)."""
    scheme = EncodingScheme(reverse=False, start=BOS, eos=EOS, max_length=max_length)
    eos = vocab.id(EOS)
    rows, longest = [], 1
    for text in texts:
        tokens = tokenize(text) if isinstance(text, str) else list(text)
        ids, _, n = scheme.encode(tokens, vocab)
        if len(tokens) + 2 > max_length:
            ids[max_length - 1] = eos
        rows.append(ids)
        longest = max(longest, n)
    return torch.from_numpy(np.stack(rows)[:, :longest])


# ---------------------------------------------------------------------------------- the model
class _Attention(nn.Module):
    """Soft dot attention of several queries at once, with EnvDrop's output layer.

    query (N, Q, H), keys (N, K, C), mask (N, K) bool or None -> tanh(W_o [sum_k a_k keys_k;
    query]) (N, Q, H) and the weights a (N, Q, K), where a = softmax_k(keys_k . W_i query).
    """

    def __init__(self, query_dim: int, key_dim: int):
        super().__init__()
        self.linear_in = nn.Linear(query_dim, key_dim, bias=False)
        self.linear_out = nn.Linear(query_dim + key_dim, query_dim, bias=False)

    def forward(self, query, keys, mask=None):
        logits = torch.bmm(self.linear_in(query), keys.transpose(1, 2))  # (N, Q, K)
        weights = masked_softmax(logits, None if mask is None else mask[:, None, :])
        attended = torch.bmm(weights, keys)  # (N, Q, C)
        return torch.tanh(self.linear_out(torch.cat([attended, query], -1))), weights


class Speaker(nn.Module):
    """EnvDrop's speaker (see the module docstring). ``vocab`` must hold ``SPECIALS``;
    ``feature_dim`` D is the visual size of one view (without the angles)."""

    def __init__(self, cfg: SpeakerConfig, vocab: Vocab, feature_dim: int):
        super().__init__()
        for special in SPECIALS:
            vocab.id(special)  # a clear KeyError for a vocabulary without <BOS>
        self.cfg, self.vocab, self.feature_dim = cfg, vocab, int(feature_dim)
        self.pad, self.unk, self.eos, self.bos = (vocab.id(s) for s in SPECIALS)
        h = cfg.hidden
        self.input_dim = self.feature_dim + 4 * cfg.angle_repeat  # a_t and the 36 views
        self.drop = Dropout(cfg.dropout)
        self.action_lstm = nn.LSTM(self.input_dim, h // 2, batch_first=True, bidirectional=True)
        self.view_attention = _Attention(h, self.input_dim)
        self.post_lstm = nn.LSTM(h, h // 2, batch_first=True, bidirectional=True)
        self.embedding = nn.Embedding(len(vocab), cfg.word_embedding, padding_idx=self.pad)
        self.decoder_lstm = nn.LSTM(cfg.word_embedding, h, batch_first=True)
        self.word_attention = _Attention(h, h)
        self.projection = nn.Linear(h, len(vocab))

    # ------------------------------------------------------------------------------ encoder
    def path_features(self, inputs: PathInputs, features) -> tuple[torch.Tensor, torch.Tensor]:
        """-> action features (B, T, D + 4r) (zeros on STOP's and padding's visual channels and
        angles) and the panorama (B, T, 36, D + 4r) (zeros at padded steps), read through
        ``features.views_with_angles`` and ``features.panorama_with_angles`` (the indices and
        angles stay on the host: the feature table does their arithmetic there)."""
        layout, repeat = self.cfg.angle_layout, self.cfg.angle_repeat
        actions = features.views_with_angles(inputs.viewpoint, inputs.action_view, inputs.action_heading,
                                             inputs.action_elevation, layout, repeat)  # (B, T, D+4r)
        pano = features.panorama_with_angles(inputs.viewpoint, inputs.heading, None, layout,
                                             repeat)  # (B, T, 36, D+4r)
        return actions, pano

    def _bilstm(self, lstm: nn.LSTM, x: torch.Tensor, lengths: torch.Tensor) -> torch.Tensor:
        if self.cfg.padding == "read":
            return lstm(x)[0]  # (B, T, H): every step, a shorter path's padding included
        return run_lstm(lstm, x, lengths)[0]  # (B, T, H), each path over its own steps

    def encode(self, inputs: PathInputs, features) -> tuple[torch.Tensor, torch.Tensor]:
        """-> the path context (B, T, H) and its mask (B, T) bool."""
        actions, pano = self.path_features(inputs, features)
        return self.encode_features(actions, pano, inputs.lengths, features)

    def encode_features(self, actions: torch.Tensor, pano: torch.Tensor, lengths: torch.Tensor,
                        features=None) -> tuple[torch.Tensor, torch.Tensor]:
        """The encoder on model inputs: actions (B, T, D + 4r), panorama (B, T, 36, D + 4r) (as
        :meth:`path_features` gives them: zeros past each path's ``lengths`` (B,)) -> the path
        context (B, T, H) and its mask (B, T) bool. Feature dropout is in place, skipped on
        ``features`` that replace it (environmental dropout)."""
        lengths = lengths.to(actions.device)
        b, t = actions.shape[:2]
        if self.cfg.padding == "read" and t > 1:
            # the official agent stays at its goal after STOP, so a padded step reads the panorama
            # of the path's last viewpoint again (Speaker.from_shortest_path); actions stay zeros
            last = torch.minimum(torch.arange(t, device=pano.device)[None, :], (lengths - 1)[:, None])  # (B, T)
            pano = pano[torch.arange(b, device=pano.device)[:, None], last]
        for x in (actions, pano):  # the visual channels; not under an environmental-dropout mask
            drop_visual_channels(x, self.feature_dim, self.cfg.feature_dropout, self.training, features)
        x = self.drop(self._bilstm(self.action_lstm, actions, lengths))  # (B, T, H)
        x, _ = self.view_attention(x.reshape(b * t, 1, -1), pano.reshape(b * t, NUM_VIEWS, -1))  # (B*T, 1, H)
        x = self.drop(x.view(b, t, -1))
        ctx = self.drop(self._bilstm(self.post_lstm, x, lengths))  # (B, T, H)
        mask = torch.arange(t, device=ctx.device)[None, :] < lengths[:, None]
        return ctx, mask

    # ------------------------------------------------------------------------------ decoder
    def _decode(self, words: torch.Tensor, ctx: torch.Tensor, mask: torch.Tensor, state=None):
        """words (B, L) -> logits (B, L, V) for the next token at each position, LSTM state."""
        x = self.drop(self.embedding(words))  # (B, L, E)
        x, state = self.decoder_lstm(x, state)  # (B, L, H)
        x, _ = self.word_attention(self.drop(x), ctx, mask)  # (B, L, H)
        return self.projection(self.drop(x)), state

    def logits(self, inputs: PathInputs, features, ids: torch.Tensor) -> torch.Tensor:
        """Teacher forcing: ids (B, L) ``<BOS> words <EOS> <PAD>..`` -> logits (B, L - 1, V)
        predicting ids[:, 1:] from ids[:, :-1]."""
        ctx, mask = self.encode(inputs, features)
        logits, _ = self._decode(ids[:, :-1].to(ctx.device), ctx, mask)
        return logits

    def loss(self, inputs: PathInputs, features, ids: torch.Tensor) -> torch.Tensor:
        """Mean cross-entropy over the non-``<PAD>`` target tokens of ids (B, L) (a scalar)."""
        logits = self.logits(inputs, features, ids)
        target = ids[:, 1:].to(logits.device)
        return F.cross_entropy(logits.transpose(1, 2), target, ignore_index=self.pad)

    def log_prob(self, inputs: PathInputs, features, ids: torch.Tensor) -> torch.Tensor:
        """log p(instruction | path) (B,): the summed log-probabilities of ids[:, 1:] up to the
        padding (to rescore routes, as Speaker-Follower's pragmatic inference does)."""
        logits = self.logits(inputs, features, ids)
        target = ids[:, 1:].to(logits.device)
        lp = torch.log_softmax(logits, -1).gather(2, target.unsqueeze(2)).squeeze(2)  # (B, L-1)
        return (lp * (target != self.pad)).sum(1)

    @torch.no_grad()
    def decode(self, inputs: PathInputs, features, max_decode: int | None = None,
               min_words: int = 1) -> torch.Tensor:
        """Greedy decoding with dropout off (the module's training flag is restored after).

        -> ids (B, N) long, N <= ``max_decode`` (default ``cfg.max_decode``): each row is words
        then ``<EOS>`` (forced at position N - 1 if the speaker has not ended), ``<PAD>`` after.
        ``<UNK>``, ``<PAD>`` and ``<BOS>`` are never produced, nor ``<EOS>`` before
        ``min_words`` words (an empty instruction is no R2R item; ``max_decode`` still wins).
        """
        n_max = int(max_decode or self.cfg.max_decode)
        was_training = self.training
        self.eval()
        try:
            ctx, mask = self.encode(inputs, features)
            b = ctx.shape[0]
            word = torch.full((b, 1), self.bos, dtype=torch.long, device=ctx.device)
            banned = torch.tensor([self.unk, self.pad, self.bos], device=ctx.device)

            def step(word, state):
                logits, state = self._decode(word, ctx, mask, state)  # (B, 1, V)
                return logits, state

            return greedy_tokens(step, word, None, banned, self.eos, self.pad, n_max, min_words)
        finally:
            self.train(was_training)

    def words(self, ids: torch.Tensor) -> list[list[str]]:
        """ids (B, N) -> per row its words before the first ``<EOS>`` (specials dropped)."""
        specials = {self.pad, self.unk, self.eos, self.bos}
        out = []
        for row in ids.tolist():
            row = row[: row.index(self.eos)] if self.eos in row else row
            out.append([self.vocab.words[i] for i in row if i not in specials])
        return out

    def generate(self, inputs: PathInputs, features, max_decode: int | None = None,
                 min_words: int = 1) -> list[list[str]]:
        """Greedy instructions for B paths: per path its words (no specials, no ``<EOS>``)."""
        return self.words(self.decode(inputs, features, max_decode, min_words))


def greedy_tokens(step, word: torch.Tensor, state, banned: torch.Tensor, eos: int, pad: int, n_max: int,
                  min_words: int) -> torch.Tensor:
    """Greedy decoding shared by the speakers: ``step(word (B, 1), state) -> (logits (B, 1, V),
    state)`` from the start ``word``; ``banned`` ids never produced, nor ``eos`` before
    ``min_words`` words; ``eos`` forced at position ``n_max - 1``; ``pad`` after a row's end.
    -> ids (B, N) long, N <= n_max."""
    ended = torch.zeros(word.shape[0], dtype=torch.bool, device=word.device)
    out = []
    for t in range(n_max):
        logits, state = step(word, state)
        logits = logits[:, 0].index_fill(1, banned, float("-inf"))
        if t < min_words:
            logits[:, eos] = float("-inf")
        nxt = logits.argmax(-1)
        if t == n_max - 1:
            nxt = torch.full_like(nxt, eos)
        nxt = torch.where(ended, torch.full_like(nxt, pad), nxt)
        out.append(nxt)
        ended = ended | (nxt == eos)
        if bool(ended.all()):
            break
        word = nxt[:, None]
    return torch.stack(out, 1)
