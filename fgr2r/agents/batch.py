"""Episodes encoded once for a backbone, and collated into batches of tensors.

Each episode's instruction is tokenised and encoded with the backbone's
:class:`~fgr2r.text.tokenizer.EncodingScheme`; with sub-instructions, each one gets the set of
encoder positions of its token span (:mod:`fgr2r.text.spans`), so a reversed encoding simply
maps the same span to reversed positions.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch

from fgr2r.data.episodes import Episode
from fgr2r.data.graph import NavGraph
from fgr2r.errors import DataError
from fgr2r.text.spans import sub_instruction_spans
from fgr2r.text.tokenizer import EncodingScheme, Vocab, tokenize


@dataclass
class EncodedEpisode:
    """One episode ready for batching. ``positions`` lists, per sub-instruction, its encoder
    positions; ``sub_ends`` the global viewpoint where each sub-path ends (-1 unknown)."""

    episode: Episode
    ids: np.ndarray  # (L,) int64
    length: int
    start: int
    goal: int  # -1 on the test split
    positions: list[np.ndarray] | None = None
    sub_ends: np.ndarray | None = None
    eos_position: int = -1  # the encoder position of <EOS> (-1: the scheme has none, or it was truncated)


def encode_episode(ep: Episode, graph: NavGraph, vocab: Vocab, scheme: EncodingScheme,
                   sub_instructions: bool) -> EncodedEpisode:
    tokens = tokenize(ep.instruction)
    if not tokens:
        raise DataError("instruction has no words", item=ep.instr_id, field="instructions")
    ids, where, length = scheme.encode(tokens, vocab)
    start = graph.index(ep.scan, ep.start)
    goal = graph.index(ep.scan, ep.goal) if ep.goal is not None else -1
    enc = EncodedEpisode(ep, ids, length, start, goal)
    if scheme.eos is not None and ids[length - 1] == vocab.id(scheme.eos):
        enc.eos_position = length - 1
    if not sub_instructions:
        return enc
    if not ep.has_sub_instructions:
        raise DataError("has no sub-instructions (subinstr=true needs FGR2R data)", item=ep.instr_id,
                        field="new_instructions")
    if len(tokens) < len(ep.sub_instructions):
        raise DataError(f"{len(ep.sub_instructions)} sub-instructions for {len(tokens)} tokens",
                        item=ep.instr_id, field="new_instructions")
    positions = []
    for a, b in sub_instruction_spans(ep.sub_instructions, tokens):
        pos = where[a:b]
        pos = pos[pos >= 0]
        # a sub-instruction truncated away reads the last encoded position instead of nothing
        positions.append(np.sort(pos) if len(pos) else np.array([length - 1]))
    enc.positions = positions
    if ep.sub_paths is not None:
        path = graph.indices(ep.scan, ep.path)
        enc.sub_ends = np.array([path[e] for _, e in ep.sub_paths], dtype=np.int64)
    else:
        enc.sub_ends = np.full(len(positions), -1, dtype=np.int64)
    return enc


def encode_episodes(episodes: Sequence[Episode], graph: NavGraph, vocab: Vocab, scheme: EncodingScheme,
                    sub_instructions: bool) -> list[EncodedEpisode]:
    return [encode_episode(ep, graph, vocab, scheme, sub_instructions) for ep in episodes]


@dataclass
class Batch:
    """B encoded episodes as tensors on ``device``."""

    items: list[EncodedEpisode]
    ids: torch.Tensor  # (B, L) long
    lengths: torch.Tensor  # (B,) long
    start: np.ndarray  # (B,) global viewpoints
    goal: np.ndarray  # (B,)
    heading: np.ndarray  # (B,) radians
    spans: torch.Tensor | None = None  # (B, S, L) bool: sub-instruction s covers position l
    sub_count: torch.Tensor | None = None  # (B,) long
    sub_ends: np.ndarray | None = None  # (B, S) global viewpoints, -1 padded
    eos: torch.Tensor | None = None  # (B,) long the <EOS> position (-1: none)

    @property
    def episodes(self) -> list[Episode]:
        return [it.episode for it in self.items]

    def __len__(self) -> int:
        return len(self.items)


def collate(items: Sequence[EncodedEpisode], device: torch.device | str = "cpu") -> Batch:
    ids = torch.from_numpy(np.stack([it.ids for it in items])).to(device)
    lengths = torch.tensor([it.length for it in items], dtype=torch.long, device=device)
    batch = Batch(list(items), ids, lengths, np.array([it.start for it in items]),
                  np.array([it.goal for it in items]), np.array([it.episode.heading for it in items]))
    if items and items[0].positions is not None:
        s = max(len(it.positions) for it in items)
        spans = torch.zeros((len(items), s, ids.shape[1]), dtype=torch.bool)
        ends = np.full((len(items), s), -1, dtype=np.int64)
        for b, it in enumerate(items):
            for k, pos in enumerate(it.positions):
                spans[b, k, torch.from_numpy(pos)] = True
            ends[b, : len(it.sub_ends)] = it.sub_ends
        batch.spans = spans.to(device)
        batch.sub_count = torch.tensor([len(it.positions) for it in items], dtype=torch.long, device=device)
        batch.sub_ends = ends
        batch.eos = torch.tensor([it.eos_position for it in items], dtype=torch.long, device=device)
    return batch
