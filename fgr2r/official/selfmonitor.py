"""``--from selfmonitor``: a checkpoint of the official Self-Monitoring agent as an fgr2r
``agent=selfmonitor subinstr=false`` backbone.

The official run (chihyaoma/selfmonitoring-agent @28174ef, tasks/R2R-pano: main.py with
utils.py ``save_checkpoint``) writes one file, ``<exp_name>.pth.tar`` (and a copy
``<exp_name>_model_best.pth.tar``), holding ``{"opts": argparse.Namespace, "epoch",
"state_dict": the policy (models/policy_model.py SelfMonitoring), "encoder_state_dict": the
instruction encoder (models/encoder.py EncoderRNN), "best_success_rate", "optimizer",
"max_episode_len"}``. The weights map one to one onto fgr2r's modules (same shapes, the LSTM's
gates in the same i, f, g, o order); the policy's ``lang_position.pe`` is the fixed sinusoid
table, checked and dropped. The saved options are checked too: a model fgr2r does not build (a
sigmoid progress monitor, a bidirectional encoder, no angle features, another architecture) is
refused rather than converted into something that computes otherwise. The official vocabulary
file (``tasks/R2R-pano/data/train_vocab.txt``: ``<PAD> <START> <EOS> <UNK>`` then the words)
already has fgr2r's special tokens first, in fgr2r's order.
"""

from __future__ import annotations

import argparse
from collections.abc import Mapping
from typing import Any

import torch

from fgr2r.agents.selfmonitor import SPECIALS
from fgr2r.errors import DataError
from fgr2r.official import OfficialLayout, VocabOrder, register_layout

PART = "checkpoint"
ANGLE_FEATURES = 4 * 32  # the official angle block: sin h, cos h, sin e, cos e, 32 copies each

_LINEAR = ("weight", "bias")
_NORM = ("weight", "bias", "running_mean", "running_var", "num_batches_tracked")
_CELL = ("weight_ih", "weight_hh", "bias_ih", "bias_hh")

# official key (without the part) -> fgr2r backbone key
_RENAME: dict[str, str] = {"encoder.embedding.weight": "encoder.embedding.weight"}
_RENAME.update({f"encoder.rnn.cell_0.{k}": f"encoder.lstm.{k}_l0" for k in _CELL})
_RENAME.update({f"policy.proj_navigable_mlp.{i}.{k}": f"g.{i}.{k}" for i in (0, 2) for k in _NORM})
_RENAME.update({f"policy.proj_navigable_mlp.1.{k}": f"g.1.{k}" for k in _LINEAR})
for official, ours in (("h0_fc", "visual_query"), ("h1_fc", "text_attention.linear_in"),
                       ("logit_fc", "action_query"), ("h2_fc_lstm", "progress_gate"), ("critic.0", "progress_out")):
    _RENAME.update({f"policy.{official}.{k}": f"{ours}.{k}" for k in _LINEAR})
_RENAME.update({f"policy.lstm.{k}": f"lstm.{k}" for k in _CELL})
_POSITIONAL = "policy.lang_position.pe"
KEYS = frozenset(_RENAME) | {_POSITIONAL}

# saved options under which the official model is the one fgr2r builds: (name, required value)
_OPTIONS = (("arch", "self-monitoring"), ("monitor_sigmoid", 0), ("bidirectional", 0), ("rnn_num_layers", 1),
            ("img_fc_use_angle", 1), ("img_fc_use_batchnorm", 1), ("mlp_relu", 1), ("max_cap_length", 80),
            ("reversed", 1), ("remove_punctuation", 0))


def unwrap(obj: Any, part: str) -> Any:
    """The loaded checkpoint -> one state: the encoder's keys prefixed ``encoder.``, the policy's
    ``policy.``; anything else (a bare state_dict, another code's file) is returned as it is, for
    :func:`fgr2r.official.check_keys` to refuse by its keys."""
    if not isinstance(obj, Mapping) or "state_dict" not in obj or "encoder_state_dict" not in obj:
        return obj
    opts = obj.get("opts")
    if opts is not None:
        for name, want in _OPTIONS:
            have = getattr(opts, name, want)
            if have != want:
                raise DataError(f"saved with --{name} {have}; fgr2r's selfmonitor is the official model "
                                f"with --{name} {want}", field="opts")
        dims = tuple(getattr(opts, "img_fc_dim", (1024,)))
        if len(dims) != 1:
            raise DataError(f"saved with --img_fc_dim {' '.join(map(str, dims))}; fgr2r's g(.) has one layer",
                            field="opts")
    policy, encoder = obj["state_dict"], obj["encoder_state_dict"]
    if not isinstance(policy, Mapping) or not isinstance(encoder, Mapping):
        return obj
    return {**{f"encoder.{k}": v for k, v in encoder.items()}, **{f"policy.{k}": v for k, v in policy.items()}}


def sinusoid_table(length: int, dim: int) -> torch.Tensor:
    """The positional-encoding table (length, dim) both codes compute (models/modules.py)."""
    from fgr2r.models.attention import PositionalEncoding

    return PositionalEncoding(dim, length, 0.0).table


def to_fgr2r(state: dict[str, torch.Tensor], order: VocabOrder) -> dict[str, torch.Tensor]:
    """The official state (keys ``checkpoint.<encoder|policy>.<key>``) -> fgr2r's SelfMonitor
    ``state_dict``; the embedding's rows in fgr2r's vocabulary order."""
    own = {k[len(PART) + 1:]: v for k, v in state.items()}
    pe = own[_POSITIONAL]
    table = sinusoid_table(pe.shape[-2], pe.shape[-1])
    if pe.dim() != 3 or pe.shape[0] != 1 or not torch.allclose(pe[0].float(), table, atol=1e-5):
        raise DataError(f"{_POSITIONAL} is not the sinusoidal table of models/modules.py", field=_POSITIONAL)
    out = {ours: own[official] for official, ours in _RENAME.items()}
    out["encoder.embedding.weight"] = order.reorder(out["encoder.embedding.weight"])
    return out


def feature_dim(state: Mapping[str, torch.Tensor], speaker: bool) -> int:
    """The visual feature size without the angle block, from g's first linear layer."""
    return int(state["g.1.weight"].shape[1]) - ANGLE_FEATURES


LAYOUT = register_layout(OfficialLayout(
    name="selfmonitor",
    speaker=False,
    agent="selfmonitor",
    parts=(PART,),
    keys={PART: KEYS},
    to_fgr2r=to_fgr2r,
    specials=SPECIALS,
    source="https://github.com/chihyaoma/selfmonitoring-agent @28174ef, tasks/R2R-pano: models/encoder.py "
           "(EncoderRNN), models/policy_model.py (SelfMonitoring), main.py + utils.py (save_checkpoint)",
    unwrap=unwrap,
    safe_globals=(argparse.Namespace,),
))
