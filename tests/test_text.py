"""Tokeniser, vocabulary, encodings and sub-instruction spans."""

import pytest

from fgr2r.data.episodes import load_fgr2r
from fgr2r.text.spans import align_words, sub_instruction_spans
from fgr2r.text.tokenizer import EOS, PAD, UNK, EncodingScheme, Vocab, tokenize


def test_tokenize_follows_the_r2r_convention():
    assert tokenize("Walk past the sofa, then stop!?") == ["walk", "past", "the", "sofa", ",", "then", "stop", "!", "?"]
    assert tokenize("Go up.. and don't stop") == ["go", "up", "..", "and", "don", "'", "t", "stop"]


def test_vocab_keeps_words_seen_at_least_min_count_times_most_frequent_first():
    vocab = Vocab.build(["a b b c", "b c a", "c c d"], min_count=2)
    assert vocab.words == [PAD, UNK, EOS, "c", "b", "a"]
    assert vocab.index("d") == vocab.id(UNK)


def test_vocab_round_trips_through_a_file(tmp_path):
    vocab = Vocab.build(["a a b b"], min_count=2, specials=(PAD, "<START>", EOS, UNK))
    vocab.save(tmp_path / "v.json")
    again = Vocab.load(tmp_path / "v.json")
    assert again.words == vocab.words and again.specials == vocab.specials


def test_reversed_encoding_with_start_and_eos_maps_each_token_to_its_position():
    vocab = Vocab([PAD, "<START>", EOS, UNK, "go", "left"], (PAD, "<START>", EOS, UNK))
    ids, where, length = EncodingScheme(reverse=True, start="<START>", eos=EOS, max_length=6).encode(
        ["go", "left", "now"], vocab)
    assert ids.tolist() == [1, 3, 5, 4, 2, 0]  # START now(UNK) left go EOS PAD
    assert where.tolist() == [3, 2, 1] and length == 5


def test_truncation_drops_positions_past_the_limit():
    vocab = Vocab([PAD, UNK, EOS, "a"])
    ids, where, length = EncodingScheme(reverse=False, eos=EOS, max_length=3).encode(["a"] * 5, vocab)
    assert length == 3 and where.tolist() == [0, 1, 2, -1, -1]


def test_lemmatised_words_align_to_their_inflected_tokens():
    tokens = tokenize("Exit the room using the door, then went up the stairs.")
    words = ["exit", "the", "room", "use", "the", "door", "then", "go", "up", "the", "stair"]
    pairs = align_words(words, tokens)
    assert [tokens[t] for _, t in pairs] == ["exit", "the", "room", "using", "the", "door", "then", "went", "up",
                                             "the", "stairs"]


def test_spans_cover_the_tokens_in_order():
    tokens = tokenize("Exit the bedroom, cross the room to the left and stop near the divider.")
    subs = [["exit", "the", "bedroom"], ["cross", "the", "room", "to", "the", "left"],
            ["and", "stop", "near", "the", "divider"]]
    spans = sub_instruction_spans(subs, tokens)
    assert [tokens[a:b] for a, b in spans] == [["exit", "the", "bedroom", ","],
                                               ["cross", "the", "room", "to", "the", "left"],
                                               ["and", "stop", "near", "the", "divider", "."]]


@pytest.mark.realdata
@pytest.mark.parametrize("split", ["val_seen", "val_unseen"])
def test_every_released_sub_instruction_gets_a_non_empty_ordered_disjoint_span(real_root, split):
    matched = total = 0
    for ep in load_fgr2r(split, real_root, require_fine_grained=True):
        tokens = tokenize(ep.instruction)
        spans = sub_instruction_spans(ep.sub_instructions, tokens)
        assert len(spans) == len(ep.sub_instructions)
        assert spans[0][0] == 0 and spans[-1][1] == len(tokens)
        assert all(a < b for a, b in spans) and all(p[1] == q[0] for p, q in zip(spans, spans[1:]))
        words = [w for s in ep.sub_instructions for w in s]
        matched += len(align_words(words, tokens))
        total += len(words)
    assert matched / total > 0.99  # nearly every released word finds its token
