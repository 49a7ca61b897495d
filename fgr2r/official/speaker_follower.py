"""Speaker-Follower (ronghanghu/speaker_follower, ``tasks/R2R``): ``--from speaker_follower``.

An official run saves each network as two files, ``<prefix>_enc`` and ``<prefix>_dec``, each
the module's ``state_dict`` (``Seq2SeqAgent.save`` in ``follower.py``, ``Seq2SeqSpeaker.save``
in ``speaker.py``). The follower's are ``EncoderLSTM`` and ``AttnDecoderLSTM`` (``model.py``),
the speaker's ``SpeakerEncoderLSTM`` and ``SpeakerDecoderLSTM``. The vocabulary file
(``tasks/R2R/data/train_vocab.txt``) starts ``<PAD> <UNK> <EOS>``, the follower's specials in
fgr2r's order, so the follower's embedding rows keep their order. The speaker starts decoding
from index 3 (``vocab_bos_idx`` in ``utils.py``), which in that file is an ordinary word
(``the``): fgr2r's speaker has a ``<BOS>`` of its own, whose embedding row becomes the
official row 3 and whose output is never predicted (no output row officially).
"""

from __future__ import annotations

import torch

from fgr2r.official import OfficialLayout, VocabOrder, register_layout
from fgr2r.text.tokenizer import BOS, EOS, PAD, UNK

SOURCE = ("ronghanghu/speaker_follower@e4dcdf9 tasks/R2R/model.py (EncoderLSTM, AttnDecoderLSTM, "
          "SpeakerEncoderLSTM, SpeakerDecoderLSTM), follower.py and speaker.py (save: <prefix>_enc, <prefix>_dec)")

_LSTM = ("weight_ih", "weight_hh", "bias_ih", "bias_hh")
_ATTENTION_V = ("linear_in_h.weight", "linear_in_h.bias", "linear_in_v.weight", "linear_in_v.bias")

# official key -> fgr2r key, per file; the vocabulary-sized tensors are marked by a separate list
FOLLOWER_ENCODER = {"embedding.weight": "encoder.embedding.weight",
                    **{f"lstm.{n}_l0": f"encoder.lstm.{n}_l0" for n in _LSTM},
                    "encoder2decoder.weight": "init_h.weight", "encoder2decoder.bias": "init_h.bias"}
FOLLOWER_DECODER = {**{f"lstm.{n}": f"lstm.{n}" for n in _LSTM},
                    "visual_attention_layer.linear_in_h.weight": "visual_query.weight",
                    "visual_attention_layer.linear_in_h.bias": "visual_query.bias",
                    "visual_attention_layer.linear_in_v.weight": "visual_key.weight",
                    "visual_attention_layer.linear_in_v.bias": "visual_key.bias",
                    "text_attention_layer.linear_in.weight": "text_attention.linear_in.weight",
                    "text_attention_layer.linear_out.weight": "attention_out.weight",
                    "decoder2action.linear_in_h.weight": "score_h.weight",
                    "decoder2action.linear_in_h.bias": "score_h.bias",
                    "decoder2action.linear_in_a.weight": "score_u.weight",
                    "decoder2action.linear_in_a.bias": "score_u.bias",
                    "decoder2action.linear_out.weight": "score_out.weight",
                    "decoder2action.linear_out.bias": "score_out.bias"}
SPEAKER_ENCODER = {"visual_attention_layer.linear_in_h.weight": "view_query.weight",
                   "visual_attention_layer.linear_in_h.bias": "view_query.bias",
                   "visual_attention_layer.linear_in_v.weight": "view_key.weight",
                   "visual_attention_layer.linear_in_v.bias": "view_key.bias",
                   **{f"lstm.{n}": f"path_lstm.{n}" for n in _LSTM},
                   "encoder2decoder.weight": "init_h.weight", "encoder2decoder.bias": "init_h.bias"}
SPEAKER_DECODER = {"embedding.weight": "embedding.weight",
                   **{f"lstm.{n}": f"decoder_lstm.{n}" for n in _LSTM},
                   "attention_layer.linear_in.weight": "word_attention.linear_in.weight",
                   "attention_layer.linear_out.weight": "attention_out.weight",
                   "decoder2action.weight": "projection.weight", "decoder2action.bias": "projection.bias"}

OFFICIAL_BOS = 3  # utils.py: base_vocab = [<PAD>, <UNK>, <EOS>, <BOS>], but the vocabulary file has no <BOS>


def _rename(official: dict[str, torch.Tensor], part: str, names: dict[str, str]) -> dict[str, torch.Tensor]:
    return {ours: official[f"{part}.{theirs}"] for theirs, ours in names.items()}


def follower_to_fgr2r(official: dict[str, torch.Tensor], order: VocabOrder) -> dict[str, torch.Tensor]:
    """The official encoder and decoder -> the fgr2r :class:`SpeakerFollower` backbone's state."""
    state = _rename(official, "encoder", FOLLOWER_ENCODER)
    state.update(_rename(official, "decoder", FOLLOWER_DECODER))
    state["encoder.embedding.weight"] = order.reorder(state["encoder.embedding.weight"])
    return state


def speaker_words(lines: list[str]) -> list[str]:
    """The official vocabulary file's words, plus fgr2r's ``<BOS>`` after them (index len(lines))."""
    return list(lines) + ([BOS] if BOS not in lines else [])


def speaker_to_fgr2r(official: dict[str, torch.Tensor], order: VocabOrder) -> dict[str, torch.Tensor]:
    """The official speaker's encoder and decoder -> fgr2r's :class:`SpeakerFollowerSpeaker` state.

    The official networks have one row per vocabulary-file word; ``<BOS>`` (appended by
    :func:`speaker_words`) gets the embedding of official row 3, the start token the official
    decoder reads, and a zero output row (the speaker masks the ``<BOS>`` output)."""
    state = _rename(official, "encoder", SPEAKER_ENCODER)
    state.update(_rename(official, "decoder", SPEAKER_DECODER))
    n = len(order.official)
    emb, weight, bias = state["embedding.weight"], state["projection.weight"], state["projection.bias"]
    if emb.shape[0] == n - 1:  # the file had no <BOS>: add its rows
        emb = torch.cat([emb, emb[OFFICIAL_BOS: OFFICIAL_BOS + 1]])
        weight = torch.cat([weight, weight.new_zeros(1, weight.shape[1])])
        bias = torch.cat([bias, bias.new_zeros(1)])
    state["embedding.weight"] = order.reorder(emb)
    state["projection.weight"] = order.reorder(weight)
    state["projection.bias"] = order.reorder(bias)
    return state


def feature_dim(state: dict[str, torch.Tensor], speaker: bool) -> int:
    """The visual feature size D (without the 128 angle features), read off the weights."""
    key = "view_key.weight" if speaker else "visual_key.weight"
    return int(state[key].shape[1]) - 128


def _keys(names: dict[str, str]) -> frozenset[str]:
    return frozenset(names)


FOLLOWER = register_layout(OfficialLayout(
    name="speaker_follower", speaker=False, agent="speaker_follower", parts=("encoder", "decoder"),
    keys={"encoder": _keys(FOLLOWER_ENCODER), "decoder": _keys(FOLLOWER_DECODER)},
    to_fgr2r=follower_to_fgr2r, specials=(PAD, UNK, EOS), source=SOURCE))

SPEAKER = register_layout(OfficialLayout(
    name="speaker_follower", speaker=True, agent="speaker_follower", parts=("encoder", "decoder"),
    keys={"encoder": _keys(SPEAKER_ENCODER), "decoder": _keys(SPEAKER_DECODER)},
    to_fgr2r=speaker_to_fgr2r, specials=(PAD, UNK, EOS, BOS), official_words=speaker_words,
    # the speaker's config is EnvDrop's by default: these select Speaker-Follower's network and sizes
    overrides=("speaker.arch=speaker_follower", "speaker.word_embedding=300", "speaker.dropout=0.5",
               "speaker.feature_dropout=0.0", "speaker.angle_layout=blocks",
               # Seq2SeqSpeaker decodes at most MAX_INSTRUCTION_LENGTH = 80 tokens (train_speaker.py)
               "speaker.max_decode=80"),
    source=SOURCE))
