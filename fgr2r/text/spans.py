"""Map each sub-instruction to its span of the instruction's tokens.

The paper encodes the whole instruction once and chunks the encoder's hidden states, so every
sub-instruction needs its span of token positions. The released sub-instructions are lemmatised
and drop punctuation ("using the door" -> ``use the door``), so the words are aligned to the
tokens by a monotone alignment (weighted longest common subsequence: exact match 1, a
lemma-like match 0.9, nothing else). Sub-instruction i then starts at its first aligned token,
and its span runs to the token before the next one starts: spans are contiguous, ordered,
disjoint, non-empty, and together cover the tokens (punctuation between two sub-instructions
goes with the first).
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

# Irregular forms whose lemma is not a prefix of them (as the released lemmatiser wrote them).
_IRREGULAR = {
    "went": "go", "gone": "go", "goes": "go", "took": "take", "taken": "take", "came": "come",
    "saw": "see", "seen": "see", "stood": "stand", "an": "a", "is": "be", "are": "be", "was": "be",
    "were": "be", "am": "be", "'s": "be", "ran": "run", "found": "find", "made": "make", "led": "lead",
    "felt": "feel", "kept": "keep", "began": "begin", "got": "get", "gotten": "get", "sat": "sit",
    "has": "have", "had": "have", "did": "do", "does": "do", "better": "good", "best": "good",
    "leaving": "leave", "lying": "lie", "lay": "lie", "men": "man", "women": "woman", "feet": "foot",
    "shelves": "shelf", "n't": "not", "ca": "can", "wo": "will", "going": "go", "doing": "do",
}


def word_similarity(word: str, token: str) -> float:
    """1 for the same word, 0.9 for a lemma and an inflection of it, else 0."""
    if word == token:
        return 1.0
    if _IRREGULAR.get(token) == word:
        return 0.9
    short, long_ = sorted((word, token), key=len)
    if len(short) >= 3 and len(long_) - len(short) <= 4:
        # walk/walked, stair/stairs, stop/stopped; and a dropped final e: use/using, leave/leaving
        stem = short[:-1] if short.endswith("e") else short
        if long_.startswith(stem) and len(stem) >= 2:
            return 0.9
    return 0.0


def _similarity_matrix(words: Sequence[str], tokens: Sequence[str]) -> np.ndarray:
    """``word_similarity`` for every pair, testing only pairs that can score (same first two
    letters, or an irregular form) instead of all m x n."""
    w = np.asarray(words, dtype=object)
    t = np.asarray(tokens, dtype=object)
    sim = (w[:, None] == t[None, :]).astype(np.float64)
    w3 = np.asarray([x[:2] for x in words], dtype=object)
    t3 = np.asarray([x[:2] for x in tokens], dtype=object)
    maybe = (w3[:, None] == t3[None, :]) & (sim == 0)
    for j, tok in enumerate(tokens):
        lemma = _IRREGULAR.get(tok)
        if lemma is not None:
            maybe[:, j] |= w == lemma
    for i, j in zip(*np.nonzero(maybe)):
        sim[i, j] = word_similarity(words[i], tokens[j])
    return sim


def align_words(words: Sequence[str], tokens: Sequence[str]) -> list[tuple[int, int]]:
    """Monotone alignment maximising the summed similarity: pairs (word index, token index)."""
    m, n = len(words), len(tokens)
    if m == 0 or n == 0:
        return []
    sim = _similarity_matrix(words, tokens)  # (m, n)
    score = np.zeros((m + 1, n + 1))
    for i in range(1, m + 1):
        # M[i][j] = max(M[i-1][j], M[i-1][j-1] + s, M[i][j-1]); the last term is a running max.
        candidate = np.maximum(score[i - 1, 1:], score[i - 1, :-1] + sim[i - 1])
        score[i, 1:] = np.maximum.accumulate(candidate)
    pairs = []
    i, j = m, n
    while i > 0 and j > 0:
        if score[i, j] == score[i, j - 1]:
            j -= 1
        elif score[i, j] == score[i - 1, j]:
            i -= 1
        else:
            pairs.append((i - 1, j - 1))
            i, j = i - 1, j - 1
    return pairs[::-1]


def sub_instruction_spans(sub_instructions: Sequence[Sequence[str]], tokens: Sequence[str]) -> list[tuple[int, int]]:
    """Half-open token spans ``[start, end)``, one per sub-instruction, covering ``tokens``.

    Needs at least as many tokens as sub-instructions; a sub-instruction none of whose words
    align starts halfway between its neighbours' starts.
    """
    k, n = len(sub_instructions), len(tokens)
    if k == 0:
        return []
    if n < k:
        raise ValueError(f"{k} sub-instructions but only {n} tokens")
    words = [w for sub in sub_instructions for w in sub]
    owner = [i for i, sub in enumerate(sub_instructions) for _ in sub]
    first = [None] * k
    for w, t in align_words(words, tokens):
        i = owner[w]
        if first[i] is None:
            first[i] = t
    starts = _fill_gaps(first, n)
    starts[0] = 0
    for i in range(1, k):  # strictly increasing and leaving room for the rest
        starts[i] = min(max(starts[i], starts[i - 1] + 1), n - (k - i))
    return [(starts[i], starts[i + 1] if i + 1 < k else n) for i in range(k)]


def _fill_gaps(first: list[int | None], n: int) -> list[int]:
    known = [(i, s) for i, s in enumerate(first) if s is not None]
    if not known:
        return [round(i * n / len(first)) for i in range(len(first))]
    out = []
    for i, s in enumerate(first):
        if s is not None:
            out.append(s)
            continue
        left = max(((j, t) for j, t in known if j < i), default=(-1, 0))
        right = min(((j, t) for j, t in known if j > i), default=(len(first), n))
        out.append(int(round(left[1] + (right[1] - left[1]) * (i - left[0]) / (right[0] - left[0]))))
    return out
