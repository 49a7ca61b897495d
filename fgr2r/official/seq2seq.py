"""``--from seq2seq``: the checkpoints of the official Seq2Seq (Matterport3DSimulator ``tasks/R2R``).

``Seq2SeqAgent.save`` (``agent.py``) writes two files, each a bare ``state_dict``: the encoder's
(``EncoderLSTM``: ``embedding``, ``lstm``, ``encoder2decoder``) then the decoder's
(``AttnDecoderLSTM``: ``embedding`` of the 8 action inputs, ``lstm`` (an LSTMCell),
``attention_layer.linear_in``, ``attention_layer.linear_out``, ``decoder2action``). They map onto
:class:`fgr2r.agents.seq2seq.Seq2Seq` one to one, but for two things:

- the word embedding's rows follow the official vocabulary (``<PAD>``, ``<UNK>``, ``<EOS>``, then
  train words by frequency), reordered into fgr2r's order (the same specials first, so the
  order is the official one);
- the action embedding has 8 rows officially (left, right, up, down, forward, ``<end>``,
  ``<start>``, ``<ignore>``) and 7 in fgr2r: ``<ignore>`` is only ever fed, under teacher
  feedback, to agents that have already ended, whose outputs nothing reads; fgr2r feeds STOP to
  those, so its row is dropped.

The layout is that of the official configuration (``train.py``: a unidirectional encoder).
``to_fgr2r`` also maps a bidirectional encoder's ``*_reverse`` weights (``bidirectional=True``),
which ``fgr2r.agents.seq2seq`` computes as officially; the command line reads the official
configuration's files only.
"""

from __future__ import annotations

import torch

from fgr2r.official import OfficialLayout, VocabOrder, register_layout
from fgr2r.text.tokenizer import EOS, PAD, UNK

SPECIALS = (PAD, UNK, EOS)  # the official base_vocab (utils.py), fgr2r's Seq2Seq specials
NUM_ACTION_INPUTS = 7  # fgr2r: the 6 actions and <start>; the official <ignore> row is dropped

_LSTM = ("weight_ih_l0", "weight_hh_l0", "bias_ih_l0", "bias_hh_l0")
ENCODER_KEYS = frozenset({"embedding.weight", *(f"lstm.{k}" for k in _LSTM),
                          "encoder2decoder.weight", "encoder2decoder.bias"})
DECODER_KEYS = frozenset({"embedding.weight", "lstm.weight_ih", "lstm.weight_hh", "lstm.bias_ih", "lstm.bias_hh",
                          "attention_layer.linear_in.weight", "attention_layer.linear_out.weight",
                          "decoder2action.weight", "decoder2action.bias"})

# official decoder key -> fgr2r Seq2Seq key
_DECODER = {"lstm.weight_ih": "lstm.weight_ih", "lstm.weight_hh": "lstm.weight_hh", "lstm.bias_ih": "lstm.bias_ih",
            "lstm.bias_hh": "lstm.bias_hh", "attention_layer.linear_in.weight": "attention.linear_in.weight",
            "attention_layer.linear_out.weight": "attention_out.weight",
            "decoder2action.weight": "decoder.weight", "decoder2action.bias": "decoder.bias"}


def to_fgr2r(official: dict[str, torch.Tensor], order: VocabOrder) -> dict[str, torch.Tensor]:
    """The official state (keys ``encoder.*``, ``decoder.*``) -> fgr2r Seq2Seq's ``state_dict``."""
    state = {"encoder.embedding.weight": order.reorder(official["encoder.embedding.weight"]),
             "init_h.weight": official["encoder.encoder2decoder.weight"],
             "init_h.bias": official["encoder.encoder2decoder.bias"],
             "action_embedding.weight": official["decoder.embedding.weight"][:NUM_ACTION_INPUTS]}
    for key, value in official.items():
        if key.startswith("encoder.lstm."):  # nn.LSTM in both, the same gate order (i, f, g, o)
            state[key] = value
    state.update({ours: official[f"decoder.{theirs}"] for theirs, ours in _DECODER.items()})
    return {k: v.clone() for k, v in state.items()}


def feature_dim(state: dict[str, torch.Tensor], speaker: bool) -> int:
    """The visual feature size: the decoder LSTM's input is [action embedding; feature]."""
    return state["lstm.weight_ih"].shape[1] - state["action_embedding.weight"].shape[1]


LAYOUT = register_layout(OfficialLayout(
    name="seq2seq", speaker=False, agent="seq2seq", parts=("encoder", "decoder"),
    keys={"encoder": ENCODER_KEYS, "decoder": DECODER_KEYS}, to_fgr2r=to_fgr2r, specials=SPECIALS,
    source="https://github.com/peteanderson80/Matterport3DSimulator @589d091: tasks/R2R/model.py "
           "(EncoderLSTM, AttnDecoderLSTM), tasks/R2R/agent.py (Seq2SeqAgent.save: the encoder's and the "
           "decoder's state_dict, one file each)"))
