"""Bad input, per command: every case ends with exit code 2 and one line ``error: ...`` naming
the file or the field, never a traceback, and never a silent result. The commands run in this
process (their ``main(argv)``), except the two Hydra entry points, run once each as a user would."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from omegaconf import OmegaConf

from fgr2r.errors import DataError, read_json
from fgr2r.run.config import (
    EVAL_RULES,
    SPEAKER_RULES,
    TRAIN_RULES,
    check_overrides,
    compose,
    derive,
)

REPO = Path(__file__).resolve().parents[1]


def assert_one_line(code: int, err: str, *names: str) -> str:
    """Exit code 2, one stderr line starting ``error:`` that contains each of ``names``."""
    lines = err.strip().splitlines()
    assert code == 2, err
    assert "Traceback" not in err
    assert len(lines) == 1 and lines[0].startswith("error: "), err
    for name in names:
        assert name in lines[0], (name, lines[0])
    return lines[0]


# ---------------------------------------------------------------------------------- overrides
TRAIN_CASES = [
    (["subinstr=flase"], "field 'subinstr': got flase; expected true or false"),
    (["subinstr=maybe"], "field 'subinstr'"),
    (["subinstr=no"], "field 'subinstr'"),
    (["subinstr=off"], "field 'subinstr'"),
    (["subinstr=1"], "field 'subinstr'"),
    (["resume=yes"], "field 'resume'"),
    (["iterations=-5"], "field 'iterations': got -5; expected an integer >= 1"),
    (["iterations=0"], "field 'iterations'"),
    (["iterations=abc"], "field 'iterations': got abc"),
    (["iterations=2.5"], "field 'iterations'"),
    (["batch_size=0"], "field 'batch_size'"),
    (["eval_every=0"], "field 'eval_every'"),
    (["log_every=0"], "field 'log_every'"),
    (["threads=0"], "field 'threads'"),
    (["seed=abc"], "field 'seed'"),
    (["seed=-1"], "field 'seed'"),
    (["device=tpu"], "field 'device': got tpu; expected auto, cpu, cpu:0, cuda, cuda:N or mps"),
    (["data.max_train_episodes=0"], "field 'data.max_train_episodes'"),
    (["agent.optimizer.lr=nan"], "field 'agent.optimizer.lr'"),
    (["agent.params.dropout=inf"], "field 'agent.params.dropout': got inf; expected a number in [0, 1)"),
    (["subinstr_module.threshold=-0.5"], "field 'subinstr_module.threshold'"),
    (["agent=unknown"], "field 'agent': unknown choice agent=unknown; known: envdrop, selfmonitor, seq2seq, "
                        "speaker_follower"),
    (["features=nope"], "known: objects, random, resnet152"),
    (["iteratons=5"], "iteratons"),
    (["seed=[1"], "bad override"),
]


@pytest.mark.parametrize("overrides, expected", TRAIN_CASES, ids=[" ".join(c[0]) for c in TRAIN_CASES])
def test_a_bad_training_override_is_one_line(overrides, expected, capsys):
    assert_one_line(check_overrides(overrides, "train", TRAIN_RULES), capsys.readouterr().err, expected)


@pytest.mark.parametrize("overrides", [["subinstr=true"], ["subinstr=False"], ["iterations=3", "batch_size=2"],
                                       ["device=cpu"], ["device=cuda:1"], ["threads=2"], ["seed=0"],
                                       ["seed=1,2,3"], ["-m", "seed=1,2"]])
def test_good_overrides_and_sweeps_pass_the_check(overrides, capsys):
    assert check_overrides(overrides, "train", TRAIN_RULES) == 0
    assert capsys.readouterr().err == ""


def test_the_derivation_itself_refuses_a_bad_value():
    """The notebook API (compose + derive) meets the same check as the command line."""
    with pytest.raises(DataError, match="^field 'data.max_eval_episodes': got -1"):
        derive(compose(["data.max_eval_episodes=-1"]), log=lambda *a: None)


EVAL_CASES = [
    (["ckpt=x.pt", "max_episodes=-1"], "field 'max_episodes'"),
    (["ckpt=x.pt", "max_episodes=0"], "field 'max_episodes'"),
    (["ckpt=x.pt", "batch_size=0"], "field 'batch_size'"),
    (["ckpt=x.pt", "device=tpu"], "field 'device'"),
    (["ckpt=x.pt", "shift_threshold=nan"], "field 'shift_threshold'"),
    (["ckpt=x.pt", "oracle_shift=maybe"], "field 'oracle_shift'"),
    (["ckpt=x.pt", "threshold_sweep=[0.3,1.5]"], "field 'threshold_sweep'"),
    (["ckpt=x.pt", "threshold_sweep=[]"], "field 'threshold_sweep'"),
    (["ckpt=x.pt", "threshold_sweep=[0.5]", "sweep_metric=ne"], "field 'sweep_metric'"),
    (["ckpt=x.pt", "threshold_sweep=[0.5]", "sweep_split=test"], "field 'sweep_split'"),
    (["ckpt=x.pt", "pragmatic.beam=0"], "field 'pragmatic.beam'"),
    (["ckpt=x.pt", "pragmatic.weight=2"], "field 'pragmatic.weight'"),
]


@pytest.mark.parametrize("overrides, expected", EVAL_CASES, ids=[c[0][1] for c in EVAL_CASES])
def test_a_bad_evaluation_override_is_one_line(overrides, expected, capsys):
    assert_one_line(check_overrides(overrides, "eval", EVAL_RULES), capsys.readouterr().err, expected)


@pytest.mark.parametrize("overrides, expected", [
    (["iterations=0"], "field 'iterations'"), (["speaker.dropout=1.0"], "field 'speaker.dropout'"),
    (["seed=x"], "field 'seed'"), (["features=nope"], "known: objects, random, resnet152"),
])
def test_a_bad_speaker_override_is_one_line(overrides, expected, capsys):
    from fgr2r import speak

    assert_one_line(speak.main(["train", *overrides]), capsys.readouterr().err, expected)
    assert check_overrides(overrides, "speaker", SPEAKER_RULES) == 2


@pytest.mark.parametrize("module, overrides, expected", [
    ("fgr2r.train", ["agent=unknown"], "known: envdrop, selfmonitor, seq2seq, speaker_follower"),
    ("fgr2r.eval", ["ckpt=x.pt", "max_episodes=-1"], "field 'max_episodes'"),
])
def test_the_hydra_entry_points_answer_before_hydra(module, overrides, expected, tmp_path):
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    done = subprocess.run([sys.executable, "-m", module, *overrides], capture_output=True, text=True,
                          cwd=tmp_path, env=env, timeout=120)
    assert_one_line(done.returncode, done.stderr, expected)


# ---------------------------------------------------------------------------------- argparse options
ARGPARSE_CASES = [
    ("fgr2r.r4r", ["--split", "val_seen", "--distance-threshold", "nan"], "--distance-threshold: 'nan' is not a finite"),
    ("fgr2r.r4r", ["--split", "val_seen", "--distance-threshold", "-1"], "--distance-threshold"),
    ("fgr2r.r4r", ["--split", "val_seen", "--distance-threshold", "inf"], "--distance-threshold"),
    ("fgr2r.r4r", [], "--split"),
    ("fgr2r.speak", ["sample-paths", "-o", "x.json", "--num-paths", "0"], "--num-paths"),
    ("fgr2r.speak", ["sample-paths", "-o", "x.json", "--min-distance", "nan"], "--min-distance"),
    ("fgr2r.speak", ["generate", "--speaker", "s.pt", "--paths", "p.json", "-o", "o.json", "--batch-size", "0"],
     "--batch-size"),
    ("fgr2r.speak", ["bleu", "--speaker", "s.pt", "--max-paths", "-3"], "--max-paths"),
    ("fgr2r.download", ["--workers", "0"], "--workers"),
    ("fgr2r.download", ["--timeout", "nan"], "--timeout"),
    ("fgr2r.results", ["run", "--max-iteration", "-1"], "--max-iteration"),
    ("fgr2r.curves", ["run", "--last", "0"], "--last"),
    ("fgr2r.plot", ["run", "--best", "-1"], "--best"),
    ("fgr2r.plot", ["run", "--seed", "abc"], "--seed: 'abc' is not an integer"),
    ("fgr2r.analyze", ["clusters", "run", "--clusters", "0"], "--clusters"),
    ("fgr2r.synthetic", ["--seed", "-1"], "--seed"),
    ("fgr2r.synthetic", ["--train-houses", "0"], "--train-houses"),
    ("fgr2r.features", ["build-objects", "--out", "x", "--min-count", "0"], "--min-count"),
    ("fgr2r.score", ["t.json"], "--split"),
]


@pytest.mark.parametrize("module, argv, expected", ARGPARSE_CASES,
                         ids=[f"{m.split('.')[1]} {' '.join(a[-2:])}" for m, a, _ in ARGPARSE_CASES])
def test_a_bad_command_line_option_is_one_line(module, argv, expected, capsys):
    import importlib

    main = importlib.import_module(module).main
    with pytest.raises(SystemExit) as stop:
        main(argv)
    assert_one_line(stop.value.code, capsys.readouterr().err, expected)


def test_r4r_of_the_test_split_says_it_has_no_paths(real_root, tmp_path, capsys):
    from fgr2r import r4r

    out = tmp_path / "r4r_test.json"
    line = assert_one_line(r4r.main(["--split", "test", "--data-dir", str(real_root), "-o", str(out)]),
                           capsys.readouterr().err, "R2R_test.json", "field 'path'", "no paths to join")
    assert "item " in line and not out.exists()


# ---------------------------------------------------------------------------------- checkpoints
def _checkpoint_cases(tmp: Path):
    (tmp / "empty.pt").write_bytes(b"")
    (tmp / "folder.pt").mkdir()
    (tmp / "garbage.pt").write_bytes(b"not a checkpoint at all")
    torch.save({"format": 1, "model": {}, "config": {}, "extra": _Foreign()}, tmp / "objects.pt")
    torch.save({"format": 1, "model": {}}, tmp / "no_config.pt")
    return [("empty.pt", "is empty (0 bytes)"), ("folder.pt", "is a directory"),
            ("garbage.pt", "not a readable checkpoint"), ("objects.pt", "holds Python objects"),
            ("no_config.pt", "field 'config': not an fgr2r checkpoint"), ("missing.pt", "no such checkpoint")]


class _Foreign:
    """An object a safe load refuses."""


def test_a_bad_checkpoint_is_one_line_and_never_advises_the_unsafe_load(tmp_path, capsys):
    from fgr2r import export

    for name, expected in _checkpoint_cases(tmp_path):
        line = assert_one_line(export.main([str(tmp_path / name), "-o", str(tmp_path / "out.pt")]),
                               capsys.readouterr().err, name, expected)
        assert "weights_only=False" not in line and "trust" not in line
    assert not (tmp_path / "out.pt").exists()


def _agent(name: str, subinstr: bool):
    from fgr2r.agents.base import Agent
    from fgr2r.agents.registry import build_backbone
    from fgr2r.models.subinstr import SubInstructionConfig

    params = {"hidden": 16, "word_embedding": 8, "action_embedding": 4} if name == "seq2seq" else {}
    backbone = build_backbone(name, params, 10, 8, subinstr)
    return Agent(backbone, SubInstructionConfig(hidden=8, count_embedding=4) if subinstr else None)


@pytest.mark.parametrize("saved, loaded, expected", [
    (("seq2seq", False), ("seq2seq", True), "the checkpoint has no sub-instruction module (subinstr=false), "
                                            "this model has"),
    (("seq2seq", True), ("seq2seq", False), "the checkpoint has the sub-instruction module (subinstr=true), "
                                            "this model has not"),
    (("seq2seq", False), ("selfmonitor", False), "the weights are not this model's (another agent?): missing"),
])
def test_weights_of_another_model_are_one_clear_error(saved, loaded, expected):
    from fgr2r.run.checkpoint import load_weights

    with pytest.raises(DataError, match="^" + re.escape(f"x.pt: field 'model': {expected}")):
        load_weights(_agent(*loaded), _agent(*saved).state_dict(), "x.pt")


def test_resuming_from_another_agents_checkpoint_is_refused():
    from fgr2r.run.checkpoint import check_same_run

    cfg = OmegaConf.create({"agent": {"name": "selfmonitor"}, "subinstr": True})
    check_same_run({"config": {"agent": {"name": "selfmonitor"}, "subinstr": True}}, cfg, "last.pt")
    for saved in ({"agent": {"name": "seq2seq"}, "subinstr": True}, {"agent": {"name": "selfmonitor"}, "subinstr": False}):
        with pytest.raises(DataError, match="last.pt: field 'config': is a checkpoint of agent="):
            check_same_run({"config": saved}, cfg, "last.pt")


def test_resuming_a_checkpoint_of_another_dataset_or_fgr4r_rule_is_refused():
    from fgr2r.run.checkpoint import check_same_run

    def run(name, rule="paper"):
        return {"agent": {"name": "selfmonitor"}, "subinstr": True, "dataset": {"name": name, "rule": rule}}

    check_same_run({"config": run("r4r")}, OmegaConf.create(run("r4r")), "last.pt")
    old = {"agent": {"name": "selfmonitor"}, "subinstr": True}  # from before the dataset group: R2R
    check_same_run({"config": old}, OmegaConf.create(run("r2r")), "last.pt")
    for saved, now in ((run("r2r"), run("r4r")), (old, run("r4r")), (run("r4r", "proposed"), run("r4r"))):
        with pytest.raises(DataError, match="last.pt: field 'config.dataset': is a checkpoint of dataset.name="):
            check_same_run({"config": saved}, OmegaConf.create(now), "last.pt")


def test_a_checkpoint_whose_config_lacks_keys_is_one_clear_error(tmp_path):
    from fgr2r.eval.run import load_experiment

    path = tmp_path / "old.pt"
    torch.save({"format": 1, "model": {}, "vocab": ["<PAD>", "go"], "config": {"subinstr": False}}, path)
    with pytest.raises(DataError, match=r"old\.pt: field 'config\.\w+': the run's config lacks"):
        load_experiment(path, ["val_seen"], device="cpu", log=lambda *a: None)


# ---------------------------------------------------------------------------------- data files
def _connectivity(root: Path, **change) -> Path:
    from worlds import grid_world

    grid_world(root, rows=1, cols=2)
    file = root / "connectivity" / "grid_connectivity.json"
    items = json.loads(file.read_text())
    items[0].update(change)
    file.write_text(json.dumps(items))
    return file


@pytest.mark.parametrize("change, field", [
    ({"pose": "abc"}, "pose"), ({"pose": 5}, "pose"), ({"pose": ["1"] * 16}, "pose"), ({"pose": [0] * 15}, "pose"),
    ({"included": "yes"}, "included"), ({"unobstructed": 3}, "unobstructed"), ({"visible": [1, 0]}, "visible"),
    ({"height": "tall"}, "height"), ({"image_id": 7}, "image_id"), ({"unobstructed": [False, None]}, "unobstructed"),
    ({"pose": [True] + [0] * 15}, "pose"), ({"pose": [[0, 1]] + [0] * 15}, "pose"),
])
def test_a_malformed_connectivity_item_names_its_field(change, field, tmp_path):
    from fgr2r.data.graph import NavGraph

    file = _connectivity(tmp_path, **change)
    with pytest.raises(DataError, match=rf"^{file}: item \w+: field '{field}': "):
        NavGraph.load(tmp_path, ["grid"], cache=False)


def test_deep_nesting_and_a_directory_are_one_clear_error(tmp_path):
    deep = tmp_path / "deep.json"
    deep.write_text("[" * 200_000 + "]" * 200_000)
    with pytest.raises(DataError, match=r"deep\.json: JSON nested too deeply"):
        read_json(deep)
    (tmp_path / "dir.json").mkdir()
    with pytest.raises(DataError, match=r"dir\.json: is a directory, not a file"):
        read_json(tmp_path / "dir.json")


def test_a_data_path_that_is_a_directory_is_one_line_from_a_command(tmp_path, capsys):
    from fgr2r import chunk

    (tmp_path / "items.json").mkdir()
    code = chunk.main([str(tmp_path / "items.json"), "-o", str(tmp_path / "out.json")])
    assert_one_line(code, capsys.readouterr().err, "items.json", "is a directory")


def _fgr2r_file(path: Path, new_instructions: str) -> Path:
    path.write_text(json.dumps([{"path_id": 7, "scan": "s", "path": ["a", "b"], "heading": 0.0,
                                 "instructions": ["Go to the door."], "new_instructions": new_instructions}]))
    return path


@pytest.mark.parametrize("new_instructions, expected", [
    ("[[['go', 'to', 'the', 'door'], []]]", "instruction 0: sub-instruction 1 is empty"),
    ("[[['.', '--']]]", "instruction 0: sub-instruction 0 has no word, only '. --'"),
    ("[[]]", "instruction 0 has no sub-instructions"),
])
def test_the_agreement_report_refuses_what_training_refuses(new_instructions, expected, tmp_path, capsys):
    """One check of the FGR2R format: the agreement report (the reference and --hyp) and the
    training loader give the same error for the same file."""
    from fgr2r import chunk_agreement
    from fgr2r.data.episodes import Episode, attach_fine_grained

    good = _fgr2r_file(tmp_path / "good.json", "[[['go', 'to', 'the', 'door']]]")
    bad = _fgr2r_file(tmp_path / "bad.json", new_instructions)
    for hyp, released in ((bad, good), (good, bad)):
        code = chunk_agreement.main(["--split", "val_seen", "--hyp", str(hyp), "--released", str(released)])
        assert_one_line(code, capsys.readouterr().err, "bad.json", "item 7", "field 'new_instructions'", expected)
    episode = Episode(instr_id="7_0", path_id=7, scan="s", path=("a", "b"), heading=0.0, instruction="Go to the door.")
    with pytest.raises(DataError, match=f"bad.json: item 7: field 'new_instructions': {expected}"):
        attach_fine_grained([episode], json.loads(bad.read_text()), str(bad))


def test_an_overlong_instruction_is_refused_before_any_parser_loads(tmp_path, capsys):
    from fgr2r import chunk
    from fgr2r.text.parsers import MAX_TEXT_CHARS

    src = tmp_path / "r2r.json"
    src.write_text(json.dumps([{"path_id": 3, "instructions": ["Go. " * (MAX_TEXT_CHARS // 4 + 1)]}]))
    code = chunk.main([str(src), "-o", str(tmp_path / "out.json"), "--parser", "stanza"])
    assert_one_line(code, capsys.readouterr().err, "r2r.json", "item 3", "field 'instructions'",
                    f"the chunker takes at most {MAX_TEXT_CHARS}")
    assert not (tmp_path / "out.json").exists()


def test_a_parser_backend_refuses_an_overlong_text_itself():
    from fgr2r.text.parsers import MAX_TEXT_CHARS, check_lengths

    check_lengths(["x" * MAX_TEXT_CHARS])
    with pytest.raises(DataError, match=f"text 1 has {MAX_TEXT_CHARS + 1} characters"):
        check_lengths(["go", "x" * (MAX_TEXT_CHARS + 1)])


# ---------------------------------------------------------------------------------- run histories
def _run(tmp: Path, metrics: str) -> Path:
    run = tmp / "run"
    run.mkdir()
    (run / "config.yaml").write_text("agent: {name: seq2seq}\nsubinstr: false\nseed: 1\nfeatures: {kind: random}\n"
                                     "select: {split: val_unseen, metric: sr}\n")
    (run / "metrics.jsonl").write_text(metrics)
    return run


def test_a_half_written_last_metrics_line_is_left_out(tmp_path, capsys):
    """A run killed mid-write leaves a last line without its newline: the readers use the rows
    before it (iteration 20's SR 0.5 stays the best; 0.9 was never logged whole)."""
    from fgr2r import curves

    run = _run(tmp_path, '{"iteration": 10, "val_unseen/sr": 0.25}\n{"iteration": 20, "val_unseen/sr": 0.5}\n'
                         '{"iteration": 30, "val_unseen/sr": 0.9')
    assert curves.main([str(run)]) == 0
    out = capsys.readouterr().out
    assert "| 10 | 25.0 |" in out and "| 20 | 50.0 |" in out and "| 30 |" not in out
    from fgr2r.run.logger import read_metrics

    assert [r["iteration"] for r in read_metrics(run / "metrics.jsonl")] == [10, 20]


@pytest.mark.parametrize("module", ["fgr2r.curves", "fgr2r.results"])
def test_a_damaged_metrics_line_inside_the_history_is_one_line(module, tmp_path, capsys):
    import importlib

    run = _run(tmp_path, '{"iteration": 10, "val_unseen/sr": 0.25}\n{"iteration": 2\n{"iteration": 30}\n')
    code = importlib.import_module(module).main([str(run)])
    assert_one_line(code, capsys.readouterr().err, "metrics.jsonl", "line 2 is not JSON")


def test_a_malformed_run_config_is_one_line(tmp_path, capsys):
    from fgr2r import curves

    run = _run(tmp_path, '{"iteration": 10, "val_unseen/sr": 0.25}\n')
    (run / "config.yaml").write_text("agent: [unclosed\n")
    assert_one_line(curves.main([str(run)]), capsys.readouterr().err, "config.yaml", "not a readable YAML")
    (run / "config.yaml").write_text("seed: 1\n")
    assert_one_line(curves.main([str(run)]), capsys.readouterr().err, "config.yaml", "field 'agent.name'")


# ---------------------------------------------------------------------------------- caches
def test_a_connectivity_file_edited_in_place_is_not_scored_on_the_stale_graph(tmp_path):
    """The graph cache is keyed on content: an edit that keeps the file's size and modification
    time (vp01 moved from 1 m to 4 m away) still gives the new distance."""
    from worlds import grid_world

    from fgr2r.data.graph import NavGraph

    names = grid_world(tmp_path, rows=1, cols=2)
    file = tmp_path / "connectivity" / "grid_connectivity.json"
    a, b = names[(0, 0)], names[(0, 1)]
    graph = NavGraph.load(tmp_path, ["grid"])
    assert graph.distance(graph.index("grid", a), graph.index("grid", b)) == pytest.approx(1.0)
    before = file.stat()
    text = file.read_text()
    assert text.count("0, 1, 0, 1.0,") == 1
    file.write_text(text.replace("0, 1, 0, 1.0,", "0, 1, 0, 4.0,"))
    os.utime(file, ns=(before.st_atime_ns, before.st_mtime_ns))
    assert (file.stat().st_size, file.stat().st_mtime_ns) == (before.st_size, before.st_mtime_ns)
    graph = NavGraph.load(tmp_path, ["grid"])
    assert graph.distance(graph.index("grid", a), graph.index("grid", b)) == pytest.approx(4.0)


# ---------------------------------------------------------------------------------- the chunker
def test_a_chunk_of_punctuation_alone_is_no_sub_instruction():
    """Punctuation the parser did not tag ``punct`` ("--", "...") joins the previous chunk; an
    instruction of punctuation alone has no chunks (the chunk command then refuses it)."""
    from fgr2r.text.chunker import Word, chunk

    dashes = [Word("--", "--", "dep", 0), Word("...", "...", "dep", 1)]
    assert chunk([dashes]) == []
    walk = [Word("Walk", "walk", "root", 0), Word("forward", "forward", "advmod", 1), Word("now", "now", "advmod", 1)]
    assert chunk([walk, dashes]) == [["walk", "forward", "now", "--", "..."]]


# ---------------------------------------------------------------------------------- outputs
@pytest.mark.parametrize("output, expected", [("folder", "is a directory"), ("plain/x.json", "plain is a file"),
                                              ("/dev/null", "is not a regular file")])
def test_a_bad_output_path_fails_before_the_work(output, expected, tmp_path, capsys):
    """No parser is loaded and no progress bar is drawn: the one line is all."""
    from fgr2r import chunk

    (tmp_path / "folder").mkdir()
    (tmp_path / "plain").write_text("x")
    src = tmp_path / "r2r.json"
    src.write_text(json.dumps([{"path_id": 3, "instructions": ["Go to the door."]}]))
    out = output if output.startswith("/") else str(tmp_path / output)
    code = chunk.main([str(src), "-o", out, "--parser", "stanza", "--stanza-dir", str(tmp_path / "none")])
    assert_one_line(code, capsys.readouterr().err, expected)
    assert Path("/dev/null").is_char_device()
