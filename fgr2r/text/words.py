"""The parsed word every dependency parser backend produces and the chunker reads.

It lives below both (``parsers``, ``spacy_ud`` and ``chunker`` import it) so that imports among
them run one way: chunker -> parsers -> spacy_ud -> words.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Word:
    """One syntactic word of a parsed sentence.

    ``deprel`` is the full UD relation (``obl:tmod``, ``root``); ``head`` is the 1-based index of
    the head word in the same sentence, 0 for the root.
    """

    text: str
    lemma: str
    deprel: str
    head: int
