"""The backbones by name: a new agent is a new file, one line here, and a yaml in configs/agent/."""

from __future__ import annotations

import re
from collections.abc import Callable
from typing import Any

from fgr2r.agents.base import Backbone

# name -> builder(config dict, vocab_size, feature_dim, subinstr) -> Backbone
_BUILDERS: dict[str, Callable[..., Backbone]] = {}
_SPECIALS: dict[str, tuple[str, ...]] = {}


def register(name: str, specials: tuple[str, ...]):
    """Register ``builder`` under ``name``; ``specials`` are the vocabulary's special tokens."""
    def wrap(builder):
        _BUILDERS[name] = builder
        _SPECIALS[name] = specials
        return builder
    return wrap


def backbone_specials(name: str) -> tuple[str, ...]:
    _load_builtin()
    if name not in _SPECIALS:
        raise ValueError(f"unknown agent '{name}'; known: {', '.join(sorted(_BUILDERS))}")
    return _SPECIALS[name]


def known_backbones() -> list[str]:
    _load_builtin()
    return sorted(_BUILDERS)


def build_backbone(name: str, params: dict[str, Any], vocab_size: int, feature_dim: int, subinstr: bool) -> Backbone:
    _load_builtin()
    if name not in _BUILDERS:
        raise ValueError(f"unknown agent '{name}'; known: {', '.join(sorted(_BUILDERS))}")
    try:
        return _BUILDERS[name](params, vocab_size, feature_dim, subinstr)
    except TypeError as exc:  # the backbone's config dataclass refused a key: another backbone's option
        unknown = re.search(r"__init__\(\) got an unexpected keyword argument '([^']+)'", str(exc))
        if unknown is None:
            raise
        from fgr2r.errors import DataError

        raise DataError(f"agent {name} has no option '{unknown[1]}' (another backbone's?)",
                        field=f"agent.params.{unknown[1]}") from None


def _load_builtin() -> None:
    if _BUILDERS:
        return
    from fgr2r.agents import selfmonitor, seq2seq
    from fgr2r.agents.selfmonitor import SelfMonitor, SelfMonitorConfig
    from fgr2r.agents.seq2seq import Seq2Seq, Seq2SeqConfig

    @register("seq2seq", seq2seq.SPECIALS)
    def _seq2seq(params, vocab_size, feature_dim, subinstr):
        return Seq2Seq(Seq2SeqConfig(**params), vocab_size, feature_dim)

    @register("selfmonitor", selfmonitor.SPECIALS)
    def _selfmonitor(params, vocab_size, feature_dim, subinstr):
        # the paper removes the progress monitor with the module: it needs the whole instruction
        return SelfMonitor(SelfMonitorConfig(**params), vocab_size, feature_dim, use_progress=not subinstr)

    from fgr2r.agents import speaker_follower
    from fgr2r.agents.speaker_follower import SpeakerFollower, SpeakerFollowerConfig

    @register("speaker_follower", speaker_follower.SPECIALS)
    def _speaker_follower(params, vocab_size, feature_dim, subinstr):
        # glove_path needs the vocabulary: the caller runs backbone.load_glove(vocab)
        return SpeakerFollower(SpeakerFollowerConfig(**params), vocab_size, feature_dim)

    from fgr2r.agents import envdrop
    from fgr2r.agents.envdrop import EnvDrop, EnvDropConfig

    @register("envdrop", envdrop.SPECIALS)
    def _envdrop(params, vocab_size, feature_dim, subinstr):
        return EnvDrop(EnvDropConfig(**params), vocab_size, feature_dim)
