"""The prepared GPU check (scripts/gpu_check.py): its dry run on CPU takes every step."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SCRIPT = REPO / "scripts" / "gpu_check.py"


def _data_root(real_root: Path, root: Path, train_paths: int = 30) -> Path:
    """A data root as ``prepare`` lays it out: the real graphs, objects and FGR2R files, an R2R
    train split cut to its first paths (so the dry run loads quickly) and, as the generated train
    file, a released FGR2R file (same format, human sub-paths)."""
    (root / "R2R").mkdir(parents=True)
    for part in ("connectivity", "FGR2R", "objects"):
        (root / part).symlink_to(real_root / part)
    for split in ("val_seen", "val_unseen", "test"):
        (root / "R2R" / f"R2R_{split}.json").symlink_to(real_root / "R2R" / f"R2R_{split}.json")
    train = json.loads((real_root / "R2R" / "R2R_train.json").read_text())[:train_paths]
    (root / "R2R" / "R2R_train.json").write_text(json.dumps(train))
    (root / "generated").mkdir()
    (root / "generated" / "FGR2R_train_generated.json").symlink_to(real_root / "FGR2R" / "FGR2R_val_seen.json")
    return root


def _run(out: Path, data: Path, *extra: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(SCRIPT), "run", str(out), "--dry-run", "--data-dir", str(data), *extra],
                          cwd=REPO, capture_output=True, text=True, timeout=900)


@pytest.mark.realdata
def test_the_dry_run_takes_every_step_with_tiny_sizes_and_summarises_them(real_root, tmp_path):
    out = tmp_path / "out"
    done = _run(out, _data_root(real_root, tmp_path / "data"), "--agents", "seq2seq")
    assert done.returncode == 0, done.stdout + done.stderr
    summary = json.loads((out / "summary.json").read_text())
    steps = {s["name"]: s for s in summary["steps"]}
    assert list(steps) == ["environment", "pytest_cuda", "train_step:seq2seq:check", "train_step:seq2seq",
                           "train_loop"]
    assert summary["ok"] and summary["dry_run"] and all(s["status"] == "ok" for s in steps.values())
    assert steps["pytest_cuda"]["figures"]["collected"] >= 13  # every CUDA test, collected not run
    assert steps["train_step:seq2seq:check"]["figures"]["device"] == "cuda"  # the GPU's own arguments
    bench = steps["train_step:seq2seq"]["figures"]
    assert bench["batch"] == 2 and bench["device"] == "cpu"
    assert {"seq2seq_subinstr_true_it_per_s", "seq2seq_subinstr_true_gather_share"} <= set(bench)
    assert steps["train_loop"]["figures"]["loop_updates"] == 2
    assert len(Path(out / "loop_metrics.jsonl").read_text().splitlines()) >= 2
    files = {p.name for p in out.iterdir()}
    assert files == {"summary.json", "environment.txt", "pytest_cuda.log", "train_step.log", "train_loop.log",
                     "loop_metrics.jsonl"}  # within the 8 files a device run brings back


def test_a_dry_run_without_the_data_stops_at_the_environment_and_names_what_is_missing(tmp_path):
    out = tmp_path / "out"
    done = _run(out, tmp_path / "nothing")
    assert done.returncode == 1
    summary = json.loads((out / "summary.json").read_text())
    assert [s["name"] for s in summary["steps"]] == ["environment"] and not summary["ok"]
    note = summary["steps"][0]["note"]
    assert f"{tmp_path / 'nothing' / 'connectivity'}: missing" in note and "gpu_check.py prepare" in note


def test_the_shell_entry_point_needs_an_output_folder():
    done = subprocess.run(["bash", str(REPO / "scripts" / "gpu_check.sh")], capture_output=True, text=True, timeout=60)
    assert done.returncode == 2 and "usage: scripts/gpu_check.sh OUT" in done.stderr
