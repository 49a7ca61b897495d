"""``python -m fgr2r.chunk`` and ``python -m fgr2r.chunk_agreement`` on tiny files, and clear
errors on bad input."""

import ast
import importlib.util
import json
import subprocess
import sys
from pathlib import Path

import pytest

from fgr2r.chunk import chunk_items, main
from fgr2r.chunk_agreement import main as agreement_main
from fgr2r.data.episodes import parse_new_instructions
from fgr2r.errors import DataError
from fgr2r.text.parsers import ConllUParser

FIXTURES = Path(__file__).parent / "data" / "conllu"
ITEM = {"path_id": 7, "scan": "s", "heading": 0.0, "path": ["a", "b"], "distance": 1.0,
        "instructions": ["Walk past the table and turn left at the door.",
                         "Exit the room, walk down the hall and stop at the door."]}


def recorded(tmp_path) -> Path:
    conllu = tmp_path / "parses.conllu"
    conllu.write_text((FIXTURES / "conj_split.conllu").read_text() + (FIXTURES / "conj_chain.conllu").read_text())
    return conllu


def test_chunk_cli_writes_the_released_format(tmp_path, capsys):
    src, out = tmp_path / "R2R_tiny.json", tmp_path / "out" / "FGR2R_tiny.json"
    src.write_text(json.dumps([ITEM]))
    assert main([str(src), "-o", str(out), "--conllu", str(recorded(tmp_path)), "--quiet"]) == 0
    assert "wrote 1 items (2 instructions)" in capsys.readouterr().out
    (item,) = json.loads(out.read_text())
    assert {k: v for k, v in item.items() if k != "new_instructions"} == ITEM
    assert isinstance(item["new_instructions"], str)  # a Python literal, as released
    assert ast.literal_eval(item["new_instructions"]) == [
        [["walk", "past", "the", "table"], ["and", "turn", "left", "at", "the", "door"]],
        [["exit", "the", "room"], ["walk", "down", "the", "hall"], ["and", "stop", "at", "the", "door"]]]
    # and the project's loader reads it back
    assert parse_new_instructions(item["new_instructions"], str(out), "7")[1][2][0] == "and"


def test_chunk_cli_runs_as_a_module(tmp_path):
    src, out = tmp_path / "in.json", tmp_path / "out.json"
    src.write_text(json.dumps([ITEM]))
    done = subprocess.run([sys.executable, "-m", "fgr2r.chunk", str(src), "-o", str(out), "--parser", "conllu",
                           "--conllu", str(recorded(tmp_path))], capture_output=True, text=True, timeout=120, check=False)
    assert done.returncode == 0, done.stderr
    assert "chunking" in done.stderr  # the progress bar
    assert len(ast.literal_eval(json.loads(out.read_text())[0]["new_instructions"])) == 2


def test_empty_instruction_is_a_data_error_naming_file_item_and_field(tmp_path, capsys):
    src = tmp_path / "bad.json"
    src.write_text(json.dumps([{**ITEM, "instructions": ["Walk forward.", "  "]}]))
    assert main([str(src), "-o", str(tmp_path / "o.json"), "--conllu", str(recorded(tmp_path))]) == 2
    err = capsys.readouterr().err
    assert "bad.json: item 7: field 'instructions': instruction 1 is empty" in err


def test_instruction_of_punctuation_only_is_a_data_error():
    parser = ConllUParser(text="# newdoc id = p\n1\t...\t...\tPUNCT\t_\t_\t0\tpunct\t_\t_\n\n")
    with pytest.raises(DataError, match="f.json: item 7: field 'instructions': instruction 0 has no words"):
        chunk_items([{**ITEM, "instructions": ["..."]}], parser, "f.json", progress=False)


def test_malformed_json_is_a_data_error_naming_the_file(tmp_path, capsys):
    src = tmp_path / "broken.json"
    src.write_text('[{"instructions": ["Go."]')
    assert main([str(src), "-o", str(tmp_path / "o.json"), "--conllu", str(recorded(tmp_path))]) == 2
    assert "broken.json: malformed JSON" in capsys.readouterr().err


def test_missing_instructions_field_is_named(tmp_path, capsys):
    src = tmp_path / "noinstr.json"
    src.write_text(json.dumps([{"path_id": 3}]))
    assert main([str(src), "-o", str(tmp_path / "o.json"), "--conllu", str(recorded(tmp_path))]) == 2
    assert "noinstr.json: item 3: field 'instructions': missing key" in capsys.readouterr().err


def test_chunk_cli_with_spacy(tmp_path):
    if importlib.util.find_spec("spacy") is None:
        pytest.skip("spaCy is not installed (pip install 'fgr2r[spacy]')")
    src, out = tmp_path / "in.json", tmp_path / "out.json"
    src.write_text(json.dumps([ITEM]))
    assert main([str(src), "-o", str(out), "--quiet"]) == 0
    subs = ast.literal_eval(json.loads(out.read_text())[0]["new_instructions"])
    assert subs[0] == [["walk", "past", "the", "table"], ["and", "turn", "left", "at", "the", "door"]]


@pytest.mark.realdata
def test_agreement_cli_compares_a_chunked_file(real_root, capsys):
    released = str(real_root / "FGR2R" / "FGR2R_val_unseen.json")
    assert agreement_main(["--split", "val_unseen", "--data-dir", str(real_root), "--hyp", released, "--json"]) == 0
    out = capsys.readouterr().out
    assert "exact chunking match   100.00%" in out and "boundary F1" in out
    assert json.loads(out.strip().splitlines()[-1])["n"] == 2349
