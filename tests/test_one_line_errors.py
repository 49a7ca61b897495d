"""The cases that ended in a traceback (or a message naming neither file nor field) are one line
``error: <file>: ... field '<key>': ...`` with exit code 2, and nothing a user had is lost."""

import errno
import os
import shutil
import subprocess
import sys

import pytest
import torch

from fgr2r import export as export_cli
from fgr2r import r4r as r4r_cli
from fgr2r import score as score_cli
from fgr2r.errors import DataError
from fgr2r.run.checkpoint import save_checkpoint

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _one_line(capsys, code, *needles):
    err = capsys.readouterr().err.strip()
    assert code == 2 and len(err.splitlines()) == 1 and err.startswith("error: ") and "Traceback" not in err, err
    for needle in needles:
        assert needle in err, err
    return err


def _checkpoint(folder):
    return save_checkpoint(folder / "checkpoints" / "last.pt", model={"w": torch.ones(2)}, config={}, iteration=3,
                           optimizer={}, sampler={}, rng={})


@pytest.mark.parametrize("content, why", [(b"\xff\xfe{}", "not UTF-8"), (b"[1, 2]", "expected a JSON object")])
def test_export_names_a_run_json_that_is_not_utf8_or_not_an_object(tmp_path, capsys, content, why):
    src = _checkpoint(tmp_path / "run")
    (tmp_path / "run" / "run.json").write_bytes(content)
    code = export_cli.main([str(src), "-o", str(tmp_path / "model.pt")])
    _one_line(capsys, code, str(tmp_path / "run" / "run.json"), why)
    assert not (tmp_path / "model.pt").exists()


@pytest.mark.parametrize("failure", [
    lambda: RuntimeError("PytorchStreamWriter failed writing file data/0: file write failed"),
    lambda: RuntimeError("[enforce fail at inline_container.cc:595] . unexpected pos 64 vs 0"),
    lambda: _wrapped(OSError(errno.ENOSPC, os.strerror(errno.ENOSPC)))])
def test_a_full_disk_during_torch_save_is_one_error_and_the_earlier_checkpoint_survives(tmp_path, monkeypatch, failure):
    path = _checkpoint(tmp_path / "run")
    before = path.read_bytes()

    def full(obj, f, *a, **k):
        with open(f, "wb") as fh:
            fh.write(b"half")
        raise failure()

    monkeypatch.setattr(torch, "save", full)
    with pytest.raises(DataError) as err:
        save_checkpoint(path, model={"w": torch.zeros(2)}, config={})
    assert str(err.value).startswith(f"{path}: ") and ("No space left on device" in str(err.value)
                                                       or "is the disk full?" in str(err.value))
    assert path.read_bytes() == before and os.listdir(path.parent) == ["last.pt"]


def _wrapped(cause):
    try:
        raise cause
    except OSError:
        try:
            raise RuntimeError("torch could not write")
        except RuntimeError as exc:
            return exc


def test_an_unrelated_runtime_error_of_a_writer_is_not_called_a_full_disk(tmp_path):
    from fgr2r.atomic import atomic_path

    with pytest.raises(RuntimeError, match="a bug"):
        with atomic_path(tmp_path / "x.bin"):
            raise RuntimeError("a bug")
    assert os.listdir(tmp_path) == []


@pytest.fixture()
def root(tmp_path):
    from fgr2r.data.synthetic import synthetic_data_root

    copy = tmp_path / "data"
    shutil.copytree(synthetic_data_root(seed=0), copy)
    return copy


def test_r4r_of_an_empty_split_names_the_file(root, capsys):
    (root / "R2R" / "R2R_val_seen.json").write_text("[]")
    code = r4r_cli.main(["--split", "val_seen", "--data-dir", str(root), "-o", str(root / "out.json")])
    _one_line(capsys, code, str(root / "R2R" / "R2R_val_seen.json"), "holds no items")


def test_score_against_an_empty_split_names_the_file(root, tmp_path, capsys):
    (root / "R2R" / "R2R_val_seen.json").write_text("[]")
    traj = tmp_path / "t.json"
    traj.write_text("[]")
    code = score_cli.main([str(traj), "--split", "val_seen", "--data-dir", str(root)])
    _one_line(capsys, code, str(root / "R2R" / "R2R_val_seen.json"), "holds no items")


def test_eval_with_no_split_is_one_line_naming_the_field(tmp_path):
    done = subprocess.run([sys.executable, "-m", "fgr2r.eval", f"ckpt={tmp_path / 'x.pt'}", "splits=[]"],
                          capture_output=True, text=True, cwd=REPO, env={**os.environ, "PYTHONPATH": REPO})
    assert done.returncode == 2
    assert done.stderr.strip().splitlines() == [
        "error: field 'splits': names no split to evaluate; give split=val_unseen or splits=[val_seen,val_unseen]"]


def test_eval_of_a_checkpoint_with_another_backbone_s_option_names_the_checkpoint_and_field(tmp_path):
    from omegaconf import OmegaConf

    from fgr2r.data.synthetic import synthetic_data_root
    from fgr2r.eval.run import load_experiment
    from fgr2r.run.config import compose, derive

    cfg = derive(compose(["agent=selfmonitor", f"data.root={synthetic_data_root(seed=0)}", "data.source=synthetic",
                          f"run_dir={tmp_path / 'run'}", "threads=1"]), log=lambda *a: None)
    config = OmegaConf.to_container(cfg)
    config["agent"]["params"]["action_embedding"] = 64  # EnvDrop's option in Self-Monitoring's block
    ckpt = save_checkpoint(tmp_path / "m.pt", model={}, config=config, vocab=["<PAD>", "<UNK>", "<EOS>", "go"])
    with pytest.raises(DataError) as err:
        load_experiment(ckpt, ["val_seen"], device="cpu", log=lambda *a: None)
    assert str(err.value) == (f"{ckpt}: field 'config.agent.params.action_embedding': agent selfmonitor has no "
                              "option 'action_embedding' (another backbone's?)")


# --- doctor -------------------------------------------------------------------------------------


def test_doctor_reports_a_cache_it_cannot_write_and_still_exits_zero(tmp_path, monkeypatch, capsys):
    from fgr2r.doctor import main

    (tmp_path / "file").write_text("")
    monkeypatch.setenv("FGR2R_CACHE", str(tmp_path / "file" / "cache"))  # a folder under a file: no mkdir
    assert main(["--data-dir", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    line = next(ln for ln in out.splitlines() if ln.split()[1:2] == ["cache"])
    assert line.startswith("bad") and str(tmp_path / "file" / "cache") in line


def test_doctor_reports_empty_and_garbage_data_files_as_bad(root):
    from fgr2r.doctor import data_checks

    assert {c.name: c.status for c in data_checks(root)}["R2R"] == "missing"  # no test split in the world
    (root / "R2R" / "R2R_val_seen.json").write_bytes(b"")
    graph = sorted((root / "connectivity").glob("*_connectivity.json"))[0]
    graph.write_text("garbage, not JSON")
    checks = {c.name: c for c in data_checks(root)}
    assert checks["R2R"].status == "bad" and "R2R_val_seen.json: empty (0 bytes)" in checks["R2R"].detail
    assert checks["navigation graphs"].status == "bad" and f"{graph}: malformed JSON" in checks["navigation graphs"].detail
    assert checks["navigation graphs"].hint.startswith("python -m fgr2r.download")
