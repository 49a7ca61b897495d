"""``--from envdrop [--speaker]``: the checkpoints of the official EnvDrop (airsplay/R2R-EnvDrop ``r2r_src``).

Both official agents save one file holding a dict per network, each ``{"epoch", "state_dict",
"optimizer"}``: ``Seq2SeqAgent.save`` (``agent.py``) the listener's ``encoder`` (``EncoderLSTM``:
``embedding``, bidirectional ``lstm``, ``encoder2decoder``), ``decoder`` (``AttnDecoderLSTM``:
``embedding.0`` the action-angle layer, ``lstm`` an LSTMCell, the soft-dot attentions
``feat_att_layer``, ``attention_layer``, ``candidate_att_layer``) and ``critic``
(``state2value.0`` and ``.3``); ``Speaker.save`` (``speaker.py``) the speaker's ``encoder``
(``SpeakerEncoder``: ``lstm``, ``attention_layer``, ``post_lstm``) and ``decoder``
(``SpeakerDecoder``: ``embedding``, ``lstm``, ``attention_layer``, ``projection``,
``baseline_projection``). The file is one part, ``listener`` or ``speaker``; its networks'
keys are read as ``<network>.<key>``.

The weights map one to one onto :class:`fgr2r.agents.envdrop.EnvDrop` and
:class:`fgr2r.models.speaker.Speaker`, but for:

- the vocabulary: the official Tokenizer appends ``<BOS>`` to the vocabulary file's words
  (``utils.py``), so ``<BOS>`` is the last official index; the word embeddings (and the
  speaker's output layer) are reordered into fgr2r's order, ``<PAD> <UNK> <EOS> <BOS>`` first;
- weights the official forward passes never read are dropped: the ``linear_out`` of the
  listener's ``feat_att_layer`` (called with ``output_tilde=False``) and ``candidate_att_layer``
  (only its attention logits are used), and the speaker decoder's ``baseline_projection``
  (no official loss or inference calls it).

No overrides: fgr2r's defaults (``agent=envdrop subinstr=false``, the speaker config) are the
official values of ``run/agent.bash`` and ``run/speaker.bash``.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import torch

from fgr2r.official import OfficialLayout, VocabOrder, register_layout
from fgr2r.text.tokenizer import BOS, EOS, PAD, UNK

SPECIALS = (PAD, UNK, EOS, BOS)  # fgr2r's EnvDrop listener and speaker vocabulary specials
ANGLE_FEATURES = 128  # --angleFeatSize 128: [sin h, cos h, sin e, cos e] x 32
SOURCE = "https://github.com/airsplay/R2R-EnvDrop @6f938ab"


def _lstm(prefix: str, bidirectional: bool) -> set[str]:
    suffixes = ("", "_reverse") if bidirectional else ("",)
    return {f"{prefix}.{w}_l0{s}" for w in ("weight_ih", "weight_hh", "bias_ih", "bias_hh") for s in suffixes}


LISTENER_KEYS = frozenset({
    "encoder.embedding.weight", *_lstm("encoder.lstm", True), "encoder.encoder2decoder.weight",
    "encoder.encoder2decoder.bias",
    "decoder.embedding.0.weight", "decoder.embedding.0.bias",
    *(f"decoder.lstm.{w}" for w in ("weight_ih", "weight_hh", "bias_ih", "bias_hh")),
    *(f"decoder.{layer}.{lin}.weight" for layer in ("feat_att_layer", "attention_layer", "candidate_att_layer")
      for lin in ("linear_in", "linear_out")),
    *(f"critic.state2value.{i}.{p}" for i in (0, 3) for p in ("weight", "bias")),
})
SPEAKER_KEYS = frozenset({
    *_lstm("encoder.lstm", True), "encoder.attention_layer.linear_in.weight",
    "encoder.attention_layer.linear_out.weight", *_lstm("encoder.post_lstm", True),
    "decoder.embedding.weight", *_lstm("decoder.lstm", False), "decoder.attention_layer.linear_in.weight",
    "decoder.attention_layer.linear_out.weight", "decoder.projection.weight", "decoder.projection.bias",
    *(f"decoder.baseline_projection.{i}.{p}" for i in (0, 3) for p in ("weight", "bias")),
})

# official listener key (without the part's prefix) -> fgr2r EnvDrop key; the LSTMs map by prefix
_LISTENER = {
    "encoder.encoder2decoder.weight": "init_h.weight", "encoder.encoder2decoder.bias": "init_h.bias",
    "decoder.embedding.0.weight": "action_embedding.weight", "decoder.embedding.0.bias": "action_embedding.bias",
    "decoder.feat_att_layer.linear_in.weight": "visual_query.weight",
    "decoder.attention_layer.linear_in.weight": "text_attention.linear_in.weight",
    "decoder.attention_layer.linear_out.weight": "attention_out.weight",
    "decoder.candidate_att_layer.linear_in.weight": "candidate_query.weight",
    "critic.state2value.0.weight": "critic.0.weight", "critic.state2value.0.bias": "critic.0.bias",
    "critic.state2value.3.weight": "critic.3.weight", "critic.state2value.3.bias": "critic.3.bias",
}
_LISTENER_PREFIXES = {"encoder.lstm.": "encoder.", "decoder.lstm.": "lstm."}

_SPEAKER = {
    "encoder.attention_layer.linear_in.weight": "view_attention.linear_in.weight",
    "encoder.attention_layer.linear_out.weight": "view_attention.linear_out.weight",
    "decoder.attention_layer.linear_in.weight": "word_attention.linear_in.weight",
    "decoder.attention_layer.linear_out.weight": "word_attention.linear_out.weight",
}
_SPEAKER_PREFIXES = {"encoder.lstm.": "action_lstm.", "encoder.post_lstm.": "post_lstm.",
                     "decoder.lstm.": "decoder_lstm."}
_SPEAKER_VOCAB = {"decoder.embedding.weight": "embedding.weight", "decoder.projection.weight": "projection.weight",
                  "decoder.projection.bias": "projection.bias"}


def unwrap(obj: Any, part: str) -> Any:
    """The saved dict of networks (``{"encoder": {"state_dict": ...}, ...}``) -> one state_dict
    with keys ``<network>.<key>``; anything else is returned as it is, for the key check to name."""
    if isinstance(obj, Mapping) and obj and all(isinstance(v, Mapping) and "state_dict" in v for v in obj.values()):
        return {f"{net}.{k}": v for net, entry in obj.items() if isinstance(entry["state_dict"], Mapping)
                for k, v in entry["state_dict"].items()}
    return obj


def official_words(lines: list[str]) -> list[str]:
    """The vocabulary file's words by index, then ``<BOS>``, as ``utils.Tokenizer`` appends it."""
    return [*lines, BOS]


def _rename(official: dict[str, torch.Tensor], part: str, names: Mapping[str, str],
            prefixes: Mapping[str, str]) -> dict[str, torch.Tensor]:
    state = {}
    for key, value in official.items():
        key = key[len(part) + 1:]
        if key in names:
            state[names[key]] = value
        for theirs, ours in prefixes.items():
            if key.startswith(theirs):  # nn.LSTM / nn.LSTMCell in both: the same gate order (i, f, g, o)
                state[ours + key[len(theirs):]] = value
    return state


def listener_to_fgr2r(official: dict[str, torch.Tensor], order: VocabOrder) -> dict[str, torch.Tensor]:
    """The official listener (keys ``listener.<network>.*``) -> fgr2r EnvDrop's ``state_dict``."""
    state = _rename(official, "listener", _LISTENER, _LISTENER_PREFIXES)
    state["embedding.weight"] = order.reorder(official["listener.encoder.embedding.weight"])
    return {k: v.clone() for k, v in state.items()}


def speaker_to_fgr2r(official: dict[str, torch.Tensor], order: VocabOrder) -> dict[str, torch.Tensor]:
    """The official speaker (keys ``speaker.<network>.*``) -> fgr2r Speaker's ``state_dict``."""
    state = _rename(official, "speaker", _SPEAKER, _SPEAKER_PREFIXES)
    state.update({ours: order.reorder(official[f"speaker.{theirs}"]) for theirs, ours in _SPEAKER_VOCAB.items()})
    return {k: v.clone() for k, v in state.items()}


def feature_dim(state: dict[str, torch.Tensor], speaker: bool) -> int:
    """The visual feature size D, read off the converted weights: the listener's LSTMCell reads
    [a_emb; D + 128 features], the speaker's first bi-LSTM D + 128 features."""
    if speaker:
        return state["action_lstm.weight_ih_l0"].shape[1] - ANGLE_FEATURES
    return state["lstm.weight_ih"].shape[1] - state["action_embedding.weight"].shape[0] - ANGLE_FEATURES


LISTENER = register_layout(OfficialLayout(
    name="envdrop", speaker=False, agent="envdrop", parts=("listener",), keys={"listener": LISTENER_KEYS},
    to_fgr2r=listener_to_fgr2r, specials=SPECIALS, official_words=official_words, unwrap=unwrap,
    source=f"{SOURCE}: r2r_src/model.py (EncoderLSTM, AttnDecoderLSTM, Critic), r2r_src/agent.py "
           "(Seq2SeqAgent.save: one file, a dict per network)"))
SPEAKER = register_layout(OfficialLayout(
    name="envdrop", speaker=True, agent="envdrop", parts=("speaker",), keys={"speaker": SPEAKER_KEYS},
    to_fgr2r=speaker_to_fgr2r, specials=SPECIALS, official_words=official_words, unwrap=unwrap,
    source=f"{SOURCE}: r2r_src/model.py (SpeakerEncoder, SpeakerDecoder), r2r_src/speaker.py "
           "(Speaker.save: one file, a dict per network)"))
