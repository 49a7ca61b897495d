"""Agreement of chunker output with reference sub-instructions (the released ``new_instructions``).

Pure functions over chunkings: per instruction, a list of chunks, each a list of words.

* **exact**: the chunkings are equal (same words, same boundaries).
* **same count**: the same number of chunks.
* **same boundaries**: the same chunk boundaries, whatever the words.
* **boundary precision / recall / F1**, micro-averaged over the corpus. A boundary is the position
  in the instruction's word sequence where a chunk (other than the first) starts. Hypothesis
  positions are carried onto the reference's word sequence through a ``difflib`` alignment of the
  two word sequences, so a differing lemma (``sit`` / ``sitting``) is no boundary error, and a word
  split differently (``mid-room`` / ``mid room``) shifts nothing after it.
* **BLEU-4**: NLTK's corpus BLEU (uniform 4-gram weights, one reference) of the instructions with
  their chunks joined by a ``<sep>`` token, so that boundaries count in the n-grams.
"""

from __future__ import annotations

import difflib
from collections.abc import Sequence
from dataclasses import asdict, dataclass

Chunking = Sequence[Sequence[str]]
SEP = "<sep>"


def boundaries(chunks: Chunking) -> list[int]:
    """Start positions, in the flat word sequence, of every chunk but the first."""
    out, pos = [], 0
    for chunk in chunks[:-1]:
        pos += len(chunk)
        out.append(pos)
    return out


def position_map(hyp_words: Sequence[str], ref_words: Sequence[str]) -> list[int]:
    """For each position 0..len(hyp) of the hypothesis, the matching position in the reference.

    Equal and same-length replaced stretches map one to one; inside a stretch of unequal length a
    position maps proportionally, and its ends map to the stretch's ends.
    """
    out = [0] * (len(hyp_words) + 1)
    ops = difflib.SequenceMatcher(a=hyp_words, b=ref_words, autojunk=False).get_opcodes()
    for tag, i1, i2, j1, j2 in ops:
        for i in range(i1, i2 + 1):
            if tag == "equal" or (i2 - i1) == (j2 - j1):
                out[i] = j1 + (i - i1)
            elif i2 == i1:
                out[i] = j1
            else:
                out[i] = j1 + round((i - i1) * (j2 - j1) / (i2 - i1))
    out[len(hyp_words)] = len(ref_words)
    return out


@dataclass(frozen=True)
class Agreement:
    """Agreement figures over ``n`` instructions; rates and scores are fractions in [0, 1]."""

    n: int
    exact: float
    same_count: float
    same_boundaries: float
    precision: float
    recall: float
    f1: float
    bleu4: float
    chunks_per_instruction: float  # hypothesis, mean
    ref_chunks_per_instruction: float

    def as_dict(self) -> dict:
        return asdict(self)

    def table(self, title: str = "") -> str:
        rows = [("instructions", f"{self.n}"),
                ("exact chunking match", f"{self.exact:.2%}"),
                ("same number of chunks", f"{self.same_count:.2%}"),
                ("same boundaries", f"{self.same_boundaries:.2%}"),
                ("boundary precision", f"{self.precision:.4f}"),
                ("boundary recall", f"{self.recall:.4f}"),
                ("boundary F1", f"{self.f1:.4f}"),
                ("corpus BLEU-4 (<sep>)", f"{self.bleu4:.4f}"),
                ("chunks / instruction",
                 f"{self.chunks_per_instruction:.3f} (reference {self.ref_chunks_per_instruction:.3f})")]
        width = max(len(k) for k, _ in rows)
        lines = [title] if title else []
        lines += [f"{k:<{width}}  {v}" for k, v in rows]
        return "\n".join(lines)


def instruction_agreement(hyp: Chunking, ref: Chunking) -> tuple[int, int, int]:
    """(true positive, hypothesis, reference) boundary counts of one instruction."""
    hyp_words = [w for c in hyp for w in c]
    ref_words = [w for c in ref for w in c]
    where = position_map(hyp_words, ref_words)
    mapped = {where[b] for b in boundaries(hyp)}
    ref_b = set(boundaries(ref))
    # a boundary mapped onto a reference end (0 or len) is no boundary there
    mapped.discard(0)
    mapped.discard(len(ref_words))
    return len(mapped & ref_b), len(boundaries(hyp)), len(ref_b)


def agreement(hyps: Sequence[Chunking], refs: Sequence[Chunking]) -> Agreement:
    """Agreement of ``hyps`` with ``refs`` (one chunking per instruction, in the same order)."""
    from nltk.translate.bleu_score import corpus_bleu

    if len(hyps) != len(refs):
        raise ValueError(f"{len(hyps)} hypotheses for {len(refs)} references")
    if not refs:
        raise ValueError("nothing to compare")
    n = len(refs)
    exact = same_count = same_b = tp = n_hyp = n_ref = 0
    for hyp, ref in zip(hyps, refs):
        hyp = [list(c) for c in hyp]
        ref = [list(c) for c in ref]
        exact += hyp == ref
        same_count += len(hyp) == len(ref)
        t, h, r = instruction_agreement(hyp, ref)
        same_b += t == h == r
        tp, n_hyp, n_ref = tp + t, n_hyp + h, n_ref + r
    precision = tp / n_hyp if n_hyp else 1.0
    recall = tp / n_ref if n_ref else 1.0
    f1 = 2 * precision * recall / (precision + recall) if precision + recall else 0.0

    def joined(chunks: Chunking) -> list[str]:
        out: list[str] = []
        for k, c in enumerate(chunks):
            out += ([SEP] if k else []) + list(c)
        return out

    bleu = corpus_bleu([[joined(r)] for r in refs], [joined(h) for h in hyps])
    return Agreement(n=n, exact=exact / n, same_count=same_count / n, same_boundaries=same_b / n,
                     precision=precision, recall=recall, f1=f1, bleu4=float(bleu),
                     chunks_per_instruction=sum(len(h) for h in hyps) / n,
                     ref_chunks_per_instruction=sum(len(r) for r in refs) / n)
