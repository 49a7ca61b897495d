"""The chunking rules (paper Algorithm 1, §3.2), one behaviour per test, on hand-written CoNLL-U.

Each fixture in ``tests/data/conllu/`` is a UD parse written by hand; the expected chunks beside
each test are derived by hand from the rules (the derivation is in the test's docstring). These
are golden values: if a rule changes on purpose, re-derive them, do not regenerate them.
"""

from pathlib import Path

import pytest

from fgr2r.text.chunker import Word, chunk, main_clause_conjuncts, word_token
from fgr2r.text.parsers import ConllUParser

FIXTURES = Path(__file__).parent / "data" / "conllu"


def chunks_of(name: str) -> list[str]:
    """The fixture's chunks, each written as one string."""
    parser = ConllUParser(FIXTURES / f"{name}.conllu")
    (doc_id, sentences), = parser.documents
    assert doc_id == name
    return [" ".join(c) for c in chunk(sentences)]


def test_a_main_clause_conjunct_opens_a_chunk_at_its_first_dependent():
    """conj_sub = [turn]; "and" is governed by "turn", so it opens a chunk; the gathered
    "walk past the table" has an obl, so it is a chunk of its own."""
    assert chunks_of("conj_split") == ["walk past the table", "and turn left at the door"]


def test_a_conjunct_of_a_noun_is_not_a_main_clause_conjunct():
    """"chairs" is a conj of "table" (neither the first word, a root nor a collected conj)."""
    assert chunks_of("noun_conj") == ["walk past the table and chair"]


def test_chained_conjuncts_are_followed():
    """"stop" is a conj of "walk", itself a conj of the root: both are collected, in order; the
    comma (governed by "walk") and "and" (by "stop") open chunks; the comma is dropped."""
    assert chunks_of("conj_chain") == ["exit the room", "walk down the hall", "and stop at the door"]


def test_main_clause_conjuncts_are_collected_in_word_order():
    words = [Word("a", "a", "root", 0), Word("b", "b", "conj", 1), Word("c", "c", "conj", 2),
             Word("d", "d", "obj", 1), Word("e", "e", "conj", 4)]
    assert main_clause_conjuncts(words) == [2, 3]  # "e" hangs off an object


def test_parataxis_opens_a_chunk_once_a_root_is_gathered():
    """No conj words; "turn" is a parataxis and the gathered words hold the root."""
    assert chunks_of("parataxis") == ["walk into the hall", "turn left at the door"]


def test_root_opens_a_chunk_when_a_parataxis_is_gathered():
    """The root "turn" comes after the parataxis "walk": rule (1)."""
    assert chunks_of("root_after_parataxis") == ["walk into the hall", "turn left at the door"]


def test_while_conjuncts_remain_only_the_conjunct_rule_applies():
    """conj_sub = [stop] is still unused at the parataxis "turn", so "turn" opens nothing; "and"
    (governed by "stop") does."""
    assert chunks_of("conj_before_parataxis") == ["walk into the hall turn left", "and stop"]


def test_lone_action_beginning_with_and_joins_the_previous_chunk():
    """At the comma (governed by the conj "walk") the gathered "and turn left" has an advmod, no
    obj/obl/nmod and three words: a lone action phrase beginning with "and"."""
    assert chunks_of("lone_and") == ["walk to the door and turn left", "walk down the hall"]


def test_lone_action_beginning_with_then_joins_the_previous_chunk():
    assert chunks_of("lone_then") == ["walk to the door then turn left", "walk down the hall"]


def test_lone_action_joins_a_previous_chunk_that_ends_with_and():
    assert chunks_of("lone_after_and") == ["go up the stair and turn left", "walk down the hall"]


def test_lone_action_otherwise_flows_into_the_next_chunk():
    """"turn left" neither begins with nor follows "and"/"then": it stays and starts the next chunk."""
    assert chunks_of("lone_flows") == ["exit the room", "turn left walk down the hall"]


def test_under_the_conjunct_rule_a_lone_action_has_fewer_than_four_words():
    """"go straight ahead slowly" has only advmods but four words: a chunk of its own."""
    assert chunks_of("long_action") == ["exit the room", "go straight ahead slowly", "and stop"]


def test_a_one_word_sentence_joins_the_previous_chunk():
    assert chunks_of("leftover_one") == ["walk down the hall stop", "wait there"]


def test_fewer_than_two_gathered_words_never_form_a_chunk():
    """"and" opens a chunk but only "stop" is gathered: it stays."""
    assert chunks_of("one_word_gathered") == ["stop and turn left"]


def test_a_leading_one_word_sentence_is_kept():
    """The released code would drop "stop" (it joins a sentinel chunk); here it is carried into
    the first chunk (see the chunker's module docstring)."""
    assert chunks_of("first_word_alone") == ["stop turn around"]


def test_punctuation_is_dropped():
    assert chunks_of("punct") == ["walk past the table the chair two and the sofa"]


def test_words_are_lemmas_except_left_and_your():
    """"your" and "left" keep their text; "Left" (capitalised, as in the released function)
    is written as its lemma; all lower-cased."""
    assert chunks_of("lemmas") == ["walk past your chair on the left", "leave the room"]


def test_word_token_lowercases_and_falls_back_to_the_text():
    assert word_token(Word("Walk", "Walk", "root", 0)) == "walk"
    assert word_token(Word("Kitchen", "", "obl", 1)) == "kitchen"


def test_no_words_no_chunks():
    assert chunk([]) == []
    assert chunk([[Word(".", ".", "punct", 0)]]) == []


@pytest.mark.parametrize("name", sorted(p.stem for p in FIXTURES.glob("*.conllu")))
def test_every_fixture_keeps_every_non_punctuation_word(name):
    (_, sentences), = ConllUParser(FIXTURES / f"{name}.conllu").documents
    words = [word_token(w) for s in sentences for w in s if w.deprel != "punct"]
    assert [w for c in chunk(sentences) for w in c] == words


def test_the_docstring_example_holds():
    import doctest

    import fgr2r.text.chunker

    assert doctest.testmod(fgr2r.text.chunker).failed == 0
