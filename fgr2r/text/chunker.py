"""The sub-instruction chunking function of FGR2R (Hong et al., EMNLP 2020, Algorithm 1 and §3.2).

Parser-agnostic: it works on sentences of :class:`Word` (text, lemma, UD relation, head), so any
backend that yields UD relations and UD attachment can feed it (``fgr2r.text.parsers``). The
released FGR2R validation files are its reference output over StanfordNLP 0.1.2 parses.

The rules, one sentence at a time:

* **Main-clause conjuncts.** Collect, in word order, the words whose relation is ``conj`` and whose
  head is the first word, a ``root`` seen so far, or a conj word already collected (so chains
  ``A and B and C`` are followed).
* **Walk** the words; before adding a word to the gathered words, check, in this order:

  1. a word whose relation is ``root`` *opens* a chunk when the gathered relations include
     ``root`` or ``parataxis``;
  2. otherwise, while collected conj words remain unused, only this rule applies: the word opens a
     chunk when its head is the next unused conj word (which is then used, whether or not a chunk
     is actually emitted). In UD the first word governed by a conjunct is usually its ``cc``
     (``and``) or the comma before it, so the chunk starts there;
  3. only once every collected conj word is used: a word whose relation is ``parataxis`` opens a
     chunk when the gathered relations include ``root`` or ``parataxis``.

* **Opening a chunk.** Fewer than two gathered words never form a chunk (they stay). Two or more
  that are only a *lone action phrase* (their relations include ``advmod`` or ``xcomp`` and none of
  ``obj``, ``obl``, ``nmod``; under rule 2 also fewer than four words) are appended to the previous
  chunk when it ends with, or they begin with, ``and`` or ``then``, and otherwise stay and flow
  into the next chunk. Any other gathered words become a chunk, and the opening word starts the
  next one.
* **Sentence end.** The leftover words form a chunk if there are at least two, otherwise they join
  the previous chunk.
* **Words.** ``punct`` words are dropped; a chunk whose words are all punctuation anyway (no
  letter or digit: ``--``, ``...`` that a parser tags otherwise) is no chunk: it joins the
  previous one, and an instruction of punctuation alone has no chunks; a word is written as its lemma, except the words
  ``left`` and ``your``, which keep their text; everything is lower-cased (as the released
  ``data/`` files are).

Relations are compared as exact strings, as the released function does: ``obl:tmod`` is not
``obl`` and ``nmod:poss`` is not ``nmod``.

One deliberate difference from the released code: it appends to a sentinel chunk that it discards
at the end, so words that have *no previous chunk* to join (a one-word first sentence such as
``Stop.``; a lone action phrase at the very start that begins with "and"/"then") are silently lost
there. Here they are kept: they are carried into the first chunk produced after them (or form the
only chunk when nothing follows). No released validation instruction hits this case, so agreement
with the release is unaffected.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence

from fgr2r.text.parsers import get_parser
from fgr2r.text.words import Word

KEEP_TEXT = frozenset({"left", "your"})  # written as they appear, not as their lemma
JOINERS = frozenset({"and", "then"})
ACTION = frozenset({"advmod", "xcomp"})
ARGUMENT = frozenset({"obj", "obl", "nmod"})
CLAUSE = frozenset({"root", "parataxis"})

Chunk = list[str]


def word_token(word: Word) -> str:
    """How a word is written in a sub-instruction: its lemma, but ``left``/``your`` as written.

    The exception is case-sensitive, as in the released function (``Left`` at the start of a
    sentence is written as its lemma); the result is lower-cased.
    """
    token = word.text if word.text in KEEP_TEXT else (word.lemma or word.text)
    return token.lower()


def main_clause_conjuncts(sentence: Sequence[Word]) -> list[int]:
    """1-based indices, in word order, of the ``conj`` words that hang off the main clause."""
    roots: set[int] = set()
    conjs: list[int] = []
    for index, word in enumerate(sentence, start=1):
        if word.deprel == "root":
            roots.add(index)
        elif word.deprel == "conj" and (word.head == 1 or word.head in roots or word.head in conjs):
            conjs.append(index)
    return conjs


class _Chunks:
    """The chunks of one instruction as they are built, with the carry for words that have no
    previous chunk to join (see the module docstring)."""

    def __init__(self) -> None:
        self.chunks: list[Chunk] = []
        self.carry: Chunk = []

    def ends_with_joiner(self) -> bool:
        return bool(self.chunks) and self.chunks[-1][-1] in JOINERS

    def emit(self, words: Chunk) -> None:
        if not has_word(self.carry + words):  # punctuation the parser did not tag punct is no chunk
            self.join_previous(words)
            return
        self.chunks.append(self.carry + words)
        self.carry = []

    def join_previous(self, words: Chunk) -> None:
        if self.chunks:
            self.chunks[-1].extend(words)
        else:
            self.carry.extend(words)

    def finish(self) -> list[Chunk]:
        if has_word(self.carry):
            self.emit([])
        return self.chunks  # [] when the instruction has no word, only punctuation


def has_word(tokens: Sequence[str]) -> bool:
    """Whether some token has a letter or a digit (a sub-instruction needs one)."""
    return any(any(c.isalnum() for c in t) for t in tokens)


def _is_lone_action(deprels: list[str], n_words: int, short_only: bool) -> bool:
    rels = set(deprels)
    if short_only and n_words >= 4:
        return False
    return bool(rels & ACTION) and not rels & ARGUMENT


def _chunk_sentence(sentence: Sequence[Word], out: _Chunks) -> None:
    conjs = main_clause_conjuncts(sentence)
    used = 0  # collected conj words used so far
    tokens: Chunk = []  # the gathered words ...
    deprels: list[str] = []  # ... and their relations

    for word in sentence:
        opens = False
        short_only = False
        if word.deprel == "root" and CLAUSE & set(deprels):  # rule 1
            opens = True
        elif used < len(conjs):  # rule 2, the only one while conj words remain
            if word.head == conjs[used]:
                used += 1
                opens, short_only = True, True
        elif word.deprel == "parataxis" and CLAUSE & set(deprels):  # rule 3
            opens = True

        if opens and len(tokens) >= 2:
            if not _is_lone_action(deprels, len(tokens), short_only):
                out.emit(tokens)
                tokens, deprels = [], []
            elif out.ends_with_joiner() or tokens[0] in JOINERS:
                out.join_previous(tokens)
                tokens, deprels = [], []
            # else: a lone action phrase with no "and"/"then" flows into the next chunk

        if word.deprel != "punct":
            tokens.append(word_token(word))
            deprels.append(word.deprel)

    if len(tokens) >= 2:
        out.emit(tokens)
    else:
        out.join_previous(tokens)


def chunk(sentences: Iterable[Sequence[Word]]) -> list[Chunk]:
    """The sub-instructions of one instruction, given its parsed sentences.

    >>> chunk([[Word("Exit", "exit", "root", 0), Word("the", "the", "det", 3), Word("room", "room", "obj", 1),
    ...         Word("and", "and", "cc", 5), Word("stop", "stop", "conj", 1), Word(".", ".", "punct", 1)]])
    [['exit', 'the', 'room'], ['and', 'stop']]
    """
    out = _Chunks()
    for sentence in sentences:
        _chunk_sentence(sentence, out)
    return out.finish()


def chunk_instructions(texts: Sequence[str], parser="spacy", **parser_options) -> list[list[Chunk]]:
    """Sub-instructions of each text: per text, a list of chunks, each a list of lower-cased words.

    ``parser`` is a parser object (anything with ``parse(texts) -> per text, sentences of Word``)
    or a backend name (``"spacy"``, ``"stanza"``, ``"conllu"``; ``parser_options`` go to its
    constructor, e.g. ``conllu="parses.conllu"``). An instruction with no words gives ``[]``.
    """
    if isinstance(parser, str):
        parser = get_parser(parser, **parser_options)
    elif parser_options:
        raise TypeError("parser options are only accepted with a backend name")
    return [chunk(sentences) for sentences in parser.parse(list(texts))]
