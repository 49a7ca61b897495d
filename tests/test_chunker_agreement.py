"""Agreement with the released chunks: the metrics on hand-made chunkings, the released
``new_instructions`` loading with no parser, and the spaCy backend on a few released items."""

import importlib.util

import pytest

from fgr2r.chunk_agreement import evaluate, hypotheses_from_file
from fgr2r.data.episodes import load_released
from fgr2r.errors import DataError
from fgr2r.text.agreement import (
    agreement,
    boundaries,
    instruction_agreement,
    position_map,
)

REF = [["walk", "past", "the", "sofa"], ["and", "turn", "left"], ["stop"]]


def test_boundaries_are_start_positions_of_every_chunk_but_the_first():
    assert boundaries(REF) == [4, 7]
    assert boundaries([["a", "b"]]) == []


def test_identical_chunkings_agree_fully():
    other = [["go", "up", "the", "stair"]]
    a = agreement([REF, other], [REF, other])
    assert (a.exact, a.same_count, a.same_boundaries, a.precision, a.recall, a.f1) == (1, 1, 1, 1, 1, 1)
    assert a.bleu4 == pytest.approx(1.0)


def test_a_differing_lemma_is_no_boundary_error():
    hyp = [["walk", "past", "the", "sofas"], ["and", "turn", "left"], ["stop"]]
    assert instruction_agreement(hyp, REF) == (2, 2, 2)
    a = agreement([hyp], [REF])
    assert a.exact == 0 and a.same_boundaries == 1 and a.f1 == 1


def test_a_word_split_differently_shifts_no_later_boundary():
    hyp = [["walk", "past", "the", "so", "fa"], ["and", "turn", "left"], ["stop"]]
    assert position_map(hyp[0] + hyp[1] + hyp[2], REF[0] + REF[1] + REF[2])[5] == 4
    assert instruction_agreement(hyp, REF) == (2, 2, 2)


def test_missed_and_extra_boundaries_count_in_recall_and_precision():
    merged = [["walk", "past", "the", "sofa", "and", "turn", "left"], ["stop"]]  # finds 1 of 2
    split = [["walk", "past"], ["the", "sofa"], ["and", "turn", "left"], ["stop"]]  # 2 right, 1 extra
    a = agreement([merged, split], [REF, REF])
    assert a.precision == pytest.approx(3 / 4) and a.recall == pytest.approx(3 / 4)
    assert a.same_count == 0 and a.exact == 0
    assert a.chunks_per_instruction == 3 and a.ref_chunks_per_instruction == 3


def test_agreement_needs_one_hypothesis_per_reference():
    with pytest.raises(ValueError, match="1 hypotheses for 2 references"):
        agreement([REF], [REF, REF])


# ------------------------------------------------------------------------------- real data

@pytest.mark.realdata
def test_released_new_instructions_load_with_no_parser(real_root):
    released = load_released(real_root / "FGR2R" / "FGR2R_val_seen.json")
    assert len(released) == 1020  # path 757 has 4 instructions but 3 chunked ones
    first = released[0]
    assert first.instr_id == "5593_0" and first.text.startswith("Exit the bedroom, cross the room")
    assert first.chunks == [["exit", "the", "bedroom"], ["cross", "the", "room", "to", "the", "left"],
                            ["and", "stop", "near", "the", "room", "divider", "on", "the", "left"]]


@pytest.mark.realdata
def test_released_file_agrees_with_itself(real_root):
    path = real_root / "FGR2R" / "FGR2R_val_seen.json"
    result, _ = evaluate("val_seen", released_file=str(path), hyp_file=str(path))
    assert result.exact == 1 and result.f1 == 1 and result.n == 1020


@pytest.mark.realdata
def test_hypothesis_file_missing_an_instruction_is_a_data_error(real_root, tmp_path):
    import json

    items = json.loads((real_root / "FGR2R" / "FGR2R_val_seen.json").read_text())[:2]
    (tmp_path / "hyp.json").write_text(json.dumps(items))
    released = load_released(real_root / "FGR2R" / "FGR2R_val_seen.json")[:9]
    with pytest.raises(DataError, match="hyp.json.*no sub-instructions for 3 released"):
        hypotheses_from_file(tmp_path / "hyp.json", released)


@pytest.mark.realdata
def test_spacy_backend_agrees_with_released_val_seen_chunks(real_root):
    """The spaCy backend on the first 150 val_seen instructions (its tuning split): the full
    split gives 75.9 % exact and boundary F1 0.934; a few points either way on a small sample."""
    if importlib.util.find_spec("spacy") is None:
        pytest.skip("spaCy is not installed (pip install 'fgr2r[spacy]')")
    from fgr2r.text.chunker import chunk_instructions
    from fgr2r.text.parsers import ParserUnavailableError, get_parser

    try:
        parser = get_parser("spacy")
    except ParserUnavailableError as exc:
        pytest.skip(str(exc))
    released = load_released(real_root / "FGR2R" / "FGR2R_val_seen.json")[:150]
    hyps = chunk_instructions([r.text for r in released], parser)
    assert hyps[0] == released[0].chunks
    a = agreement(hyps, [r.chunks for r in released])
    assert a.f1 > 0.9 and a.exact > 0.65 and a.bleu4 > 0.94
