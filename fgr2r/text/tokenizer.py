"""Tokeniser and vocabulary in the R2R convention, and instruction encodings per backbone.

Tokenising (shared by every official codebase): split on ``(\\W+)``, strip, lower-case; a token
made only of punctuation is split into characters unless it is all dots (``..`` stays).
The vocabulary holds the train-split words with count >= 5, most frequent first
(``Counter.most_common``), after the backbone's special tokens.
"""

from __future__ import annotations

import os
import re
import string
from collections import Counter
from dataclasses import dataclass
from typing import Iterable, Sequence

import numpy as np

from fgr2r.atomic import write_json
from fgr2r.errors import DataError, read_json

PAD, UNK, EOS, BOS = "<PAD>", "<UNK>", "<EOS>", "<BOS>"
_SPLIT = re.compile(r"(\W+)")
_PUNCT = set(string.punctuation)


def tokenize(text: str) -> list[str]:
    """R2R tokens of ``text``: ``"Walk past the sofa, then stop."`` -> walk past the sofa , then stop ."""
    tokens: list[str] = []
    for piece in _SPLIT.split(text.strip()):
        word = piece.strip().lower()
        if not word:
            continue
        if all(c in _PUNCT for c in word) and not all(c == "." for c in word):
            tokens.extend(word)
        else:
            tokens.append(word)
    return tokens


@dataclass
class Vocab:
    """Words <-> indices. ``specials`` come first, in order (PAD must be index 0)."""

    words: list[str]
    specials: tuple[str, ...] = (PAD, UNK, EOS)

    def __post_init__(self):
        if self.words[: len(self.specials)] != list(self.specials):
            self.words = list(self.specials) + [w for w in self.words if w not in self.specials]
        if self.words[0] != PAD:
            raise ValueError("the vocabulary must start with <PAD> (index 0 is padding)")
        self._index = {w: i for i, w in enumerate(self.words)}

    @classmethod
    def build(cls, texts: Iterable[str], min_count: int = 5, specials: Sequence[str] = (PAD, UNK, EOS)) -> "Vocab":
        counts = Counter(t for text in texts for t in tokenize(text))
        words = [w for w, c in counts.most_common() if c >= min_count]
        return cls(list(specials) + words, tuple(specials))

    def __len__(self) -> int:
        return len(self.words)

    def __contains__(self, word: str) -> bool:
        return word in self._index

    def index(self, word: str) -> int:
        return self._index.get(word, self._index.get(UNK, 0))

    def id(self, special: str) -> int:
        if special not in self._index:
            raise KeyError(f"this vocabulary has no {special}; it has {', '.join(self.specials)}")
        return self._index[special]

    def save(self, path: str | os.PathLike) -> None:
        write_json(path, {"words": self.words, "specials": list(self.specials)})

    @classmethod
    def load(cls, path: str | os.PathLike) -> "Vocab":
        data = read_json(path, missing="no vocabulary file")
        try:
            return cls(list(data["words"]), tuple(data["specials"]))
        except (KeyError, TypeError) as exc:
            raise DataError(f"malformed vocabulary ({type(exc).__name__}: {exc})", file=str(path)) from None


@dataclass(frozen=True)
class EncodingScheme:
    """How a backbone lays out an instruction for its encoder.

    ``reverse``: words in reverse order (Seq2Seq, Speaker-Follower, Self-Monitoring);
    ``start``/``eos``: special tokens before / after the words; ``max_length``: pad and truncate to
    this many positions (the official code truncates the *encoded* sequence, so a reversed long
    instruction loses its first words).
    """

    reverse: bool = True
    start: str | None = None
    eos: str | None = EOS
    max_length: int = 80

    def encode(self, tokens: Sequence[str], vocab: Vocab) -> tuple[np.ndarray, np.ndarray, int]:
        """-> ids (max_length,) int64 padded with 0, ``position`` (len(tokens),) int64: the encoder
        position of each token (-1 if truncated away), and the number of real positions."""
        n = len(tokens)
        order = list(range(n - 1, -1, -1)) if self.reverse else list(range(n))
        seq: list[int] = []
        where = np.full(n, -1, dtype=np.int64)
        if self.start is not None:
            seq.append(vocab.id(self.start))
        for k in order:
            where[k] = len(seq)
            seq.append(vocab.index(tokens[k]))
        if self.eos is not None:
            seq.append(vocab.id(self.eos))
        seq = seq[: self.max_length]
        where[where >= self.max_length] = -1
        ids = np.zeros(self.max_length, dtype=np.int64)
        ids[: len(seq)] = seq
        return ids, where, len(seq)
