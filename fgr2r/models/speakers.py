"""The speaker network by name (``speaker.arch``): EnvDrop's or Speaker-Follower's, one interface."""

from __future__ import annotations

from fgr2r.models.speaker import Speaker, SpeakerConfig
from fgr2r.models.speaker_follower_speaker import SpeakerFollowerSpeaker
from fgr2r.text.tokenizer import Vocab


def build_speaker(cfg: SpeakerConfig, vocab: Vocab, feature_dim: int) -> Speaker:
    """The speaker network ``cfg.arch`` names: :class:`~fgr2r.models.speaker.Speaker` (EnvDrop's)
    or :class:`~fgr2r.models.speaker_follower_speaker.SpeakerFollowerSpeaker`, the same interface."""
    if cfg.arch == "speaker_follower":
        return SpeakerFollowerSpeaker(cfg, vocab, feature_dim)
    return Speaker(cfg, vocab, feature_dim)
