"""Run folders: different runs never share one, resume finds the right one, one writer at a time,
and a resumed run's history has every iteration once."""

import hashlib
import json
import os
import signal
import subprocess
import sys
from datetime import datetime

import pytest
from agent_fixtures import tiny_overrides
from omegaconf import OmegaConf

from fgr2r.errors import DataError
from fgr2r.run.config import compose
from fgr2r.run.folders import (
    RunDirLock,
    choose_run_dir,
    claim_run_dir,
    truncate_history,
)
from fgr2r.train.trainer import train

QUIET = lambda *a, **k: None  # noqa: E731
START = datetime(2026, 12, 17, 9, 30, 5)


def _cfg(root, source="real", resume=False, run_dir=None, features="objects", seed=1):
    return OmegaConf.create({"agent": {"name": "selfmonitor"}, "subinstr": True, "seed": seed,
                             "features": {"kind": features}, "data": {"root": str(root), "source": source},
                             "resume": resume, "run_dir": None if run_dir is None else str(run_dir)})


def _fake_run(folder, cfg, checkpoint=True):
    """A run folder as training leaves it, as far as resume looks: config.yaml and last.pt."""
    (folder / "checkpoints").mkdir(parents=True)
    OmegaConf.save(cfg, folder / "config.yaml")
    if checkpoint:
        (folder / "checkpoints" / "last.pt").write_bytes(b"")
    return folder


def test_a_new_run_s_folder_names_the_data_world_the_settings_and_the_start_time(tmp_path):
    root = tmp_path / "mydata"
    world = f"real-mydata-{hashlib.sha1(str(root.resolve()).encode()).hexdigest()[:8]}"
    folder, resume = choose_run_dir(_cfg(root), QUIET, START, tmp_path / "runs")
    assert folder == str(tmp_path / "runs" / world / "selfmonitor-subinstr_true-seed1-20261217-093005")
    assert resume is False
    synthetic, _ = choose_run_dir(_cfg(tmp_path / "cache" / "v1-0-abc", "synthetic"), QUIET, START, tmp_path / "runs")
    assert synthetic == str(tmp_path / "runs" / "synthetic-v1-0-abc" / "selfmonitor-subinstr_true-seed1-20261217-093005")


def test_the_same_settings_on_two_data_roots_never_share_a_folder(tmp_path):
    a, _ = choose_run_dir(_cfg(tmp_path / "one" / "data"), QUIET, START, tmp_path / "runs")
    b, _ = choose_run_dir(_cfg(tmp_path / "two" / "data"), QUIET, START, tmp_path / "runs")
    assert a != b


def test_two_runs_started_in_the_same_second_get_two_folders(tmp_path):
    first, _ = choose_run_dir(_cfg(tmp_path / "data"), QUIET, START, tmp_path / "runs")
    os.makedirs(first)
    second, _ = choose_run_dir(_cfg(tmp_path / "data"), QUIET, START, tmp_path / "runs")
    assert second == first + "-2"


def test_resume_true_continues_the_latest_run_with_the_same_settings(tmp_path):
    runs, root = tmp_path / "runs", tmp_path / "data"
    world = runs / choose_run_dir(_cfg(root), QUIET, START, runs)[0].split("/")[-2]
    older = _fake_run(world / "selfmonitor-subinstr_true-seed1-20261201-080000", _cfg(root))
    _fake_run(world / "selfmonitor-subinstr_true-seed1-20261202-080000", _cfg(root, features="random"))
    _fake_run(world / "selfmonitor-subinstr_true-seed1-20261203-080000", _cfg(root), checkpoint=False)
    _fake_run(world / "selfmonitor-subinstr_true-seed2-20261204-080000", _cfg(root, seed=2))
    assert choose_run_dir(_cfg(root, resume=True), QUIET, START, runs) == (str(older), True)
    newer = _fake_run(world / "selfmonitor-subinstr_true-seed1-20261205-080000", _cfg(root))
    assert choose_run_dir(_cfg(root, resume=True), QUIET, START, runs) == (str(newer), True)
    named = _fake_run(tmp_path / "elsewhere", _cfg(root))
    assert choose_run_dir(_cfg(root, resume=True, run_dir=named), QUIET, START, runs) == (str(named), True)


def test_resume_true_without_a_checkpoint_is_a_clear_error_and_auto_starts_a_new_run(tmp_path):
    runs, root = tmp_path / "runs", tmp_path / "data"
    with pytest.raises(DataError, match="no run to resume: no selfmonitor-subinstr_true-seed1-\\* folder"):
        choose_run_dir(_cfg(root, resume=True), QUIET, START, runs)
    with pytest.raises(DataError, match="empty: no checkpoint to resume"):
        choose_run_dir(_cfg(root, resume=True, run_dir=tmp_path / "empty"), QUIET, START, runs)
    lines = []
    folder, resume = choose_run_dir(_cfg(root, resume="auto"), lines.append, START, runs)
    assert resume is False and folder.endswith("selfmonitor-subinstr_true-seed1-20261217-093005")
    assert lines == ["resume=auto: no checkpoint to resume; starting a new run"]
    with pytest.raises(ValueError, match="resume=maybe; known: true"):
        choose_run_dir(_cfg(root, resume="maybe"), QUIET, START, runs)


def test_a_new_run_is_refused_in_a_folder_with_another_run_s_records(tmp_path):
    (tmp_path / "run").mkdir()
    (tmp_path / "run" / "metrics.jsonl").write_text('{"iteration": 1}\n')
    with pytest.raises(DataError, match="run: holds another run's records \\(metrics.jsonl\\) but no checkpoint "
                                        "to continue .*remove the folder"):
        claim_run_dir(tmp_path / "run", resume=False)
    claim_run_dir(tmp_path / "run", resume=True).release()  # resuming it is what the records are for
    (tmp_path / "run" / "checkpoints").mkdir()
    (tmp_path / "run" / "checkpoints" / "last.pt").write_bytes(b"")
    with pytest.raises(DataError, match="\\(metrics.jsonl, checkpoints\\); continue it with resume=true run_dir="):
        claim_run_dir(tmp_path / "run", resume=False)


def test_a_second_writer_is_refused_while_the_first_holds_the_folder(tmp_path):
    first = RunDirLock(tmp_path / "run")
    with pytest.raises(DataError, match=f"another training run \\(pid {os.getpid()}\\) is writing"):
        RunDirLock(tmp_path / "run")
    first.release()
    RunDirLock(tmp_path / "run").release()  # free again once the first let go


def test_a_killed_writer_s_lock_does_not_block_the_next_run(tmp_path):
    holder = subprocess.Popen([sys.executable, "-c", "import sys, time; from fgr2r.run.folders import RunDirLock; "
                               f"lock = RunDirLock({str(tmp_path / 'run')!r}); print('locked', flush=True); "
                               "time.sleep(60)"], stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "locked"
        with pytest.raises(DataError, match=f"pid {holder.pid}"):
            RunDirLock(tmp_path / "run")
    finally:
        holder.send_signal(signal.SIGKILL)
        holder.wait()
    RunDirLock(tmp_path / "run").release()  # the kernel dropped the dead process's lock


def test_the_history_keeps_the_rows_up_to_the_checkpoint_and_drops_a_cut_line(tmp_path):
    path = tmp_path / "metrics.jsonl"
    rows = [{"iteration": 1, "a": 1.0}, {"iteration": 2, "a": 2.0}, {"iteration": 2, "val/sr": 0.5},
            {"iteration": 3, "a": 3.0}]
    path.write_text("".join(json.dumps(r) + "\n" for r in rows) + '{"iteration": 4, "a"')
    assert truncate_history(path, 2) == 2
    assert [json.loads(line) for line in path.read_text().splitlines()] == rows[:3]
    assert truncate_history(path, 2) == 0  # nothing after the checkpoint: the file is left as it is


def _train_cfg(root, run_dir, iterations, extra=()):
    return compose(tiny_overrides(root, "selfmonitor", True, run_dir, episodes=12,
                                  extra=[f"iterations={iterations}", "batch_size=6", "eval_every=2", "log_every=1",
                                         "deterministic=true", "data.max_eval_episodes=6", *extra]))


def _rows(run_dir):
    return [json.loads(line) for line in open(run_dir / "metrics.jsonl")]


@pytest.mark.realdata
def test_a_run_resumed_after_a_kill_logs_each_iteration_once_with_the_uninterrupted_values(real_root, tmp_path):
    train(_train_cfg(real_root, tmp_path / "straight", 4), log=QUIET)
    broken = tmp_path / "broken"
    train(_train_cfg(real_root, broken, 2), log=QUIET)
    at_two = (broken / "checkpoints" / "last.pt").read_bytes()
    train(_train_cfg(real_root, broken, 4, ["resume=true"]), log=QUIET)
    # a kill after iterations 3 and 4 were logged, before last.pt moved past iteration 2
    (broken / "checkpoints" / "last.pt").write_bytes(at_two)
    train(_train_cfg(real_root, broken, 4, ["resume=true"]), log=QUIET)
    straight, resumed = _rows(tmp_path / "straight"), _rows(broken)
    assert [r["iteration"] for r in resumed] == [r["iteration"] for r in straight] == [1, 2, 2, 3, 4, 4]
    for a, b in zip(straight, resumed):
        assert {k: v for k, v in a.items() if k != "perf/iters_per_s"} == \
               {k: v for k, v in b.items() if k != "perf/iters_per_s"}


@pytest.mark.realdata
def test_checkpoint_every_keeps_last_between_evaluations_and_a_run_killed_after_it_resumes_exactly(
        real_root, tmp_path, monkeypatch):
    import fgr2r.train.trainer as trainer_module
    from fgr2r.run.checkpoint import load_checkpoint

    every = ["eval_every=4", "checkpoint_every=2"]
    train(_train_cfg(real_root, tmp_path / "straight", 4, every), log=QUIET)
    shown = trainer_module.tensorboard_pictures  # the last callback of an update

    def killed_at_three(trainer, losses):
        if trainer.state.iteration == 3:
            raise KeyboardInterrupt
        shown(trainer, losses)

    monkeypatch.setattr(trainer_module, "tensorboard_pictures", killed_at_three)
    broken = tmp_path / "broken"
    with pytest.raises(KeyboardInterrupt):
        train(_train_cfg(real_root, broken, 4, every), log=QUIET)
    monkeypatch.undo()
    assert load_checkpoint(broken / "checkpoints" / "last.pt")["iteration"] == 2
    assert not (broken / "eval").exists() or not any((broken / "eval").iterdir())  # kept, not evaluated
    train(_train_cfg(real_root, broken, 4, [*every, "resume=true"]), log=QUIET)
    straight, resumed = _rows(tmp_path / "straight"), _rows(broken)
    assert [r["iteration"] for r in resumed] == [r["iteration"] for r in straight] == [1, 2, 3, 4, 4]
    for a, b in zip(straight, resumed):
        assert {k: v for k, v in a.items() if k != "perf/iters_per_s"} == \
               {k: v for k, v in b.items() if k != "perf/iters_per_s"}


@pytest.mark.realdata
def test_training_ends_by_printing_the_run_folder_and_its_checkpoints(real_root, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    lines = []
    summary = train(_train_cfg(real_root, tmp_path / "run", 2), log=lines.append)
    best = summary["best"]
    assert lines[-1].splitlines() == [
        "run folder: run",
        f"best checkpoint (val_seen SR {best['val_seen/sr']:.3f} at iteration 2): run/checkpoints/best_val_seen_sr.pt",
        "last checkpoint (iteration 2): run/checkpoints/last.pt"]
    assert (tmp_path / "run" / "checkpoints" / "best_val_seen_sr.pt").is_file()


def test_a_training_start_resolves_the_data_root_once(tmp_path, monkeypatch):
    """After the derivation, building the experiment (graph, episodes, sub-instructions,
    features) reads the root the config names: no function falls back to $FGR2R_DATA or ./data."""
    import importlib
    import pkgutil

    import fgr2r
    import fgr2r.paths
    from fgr2r.data.synthetic import synthetic_data_root
    from fgr2r.run.config import derive
    from fgr2r.run.experiment import build_experiment

    defaulted = []
    original = fgr2r.paths.data_root

    def watched(path=None):
        if path is None:
            defaulted.append(path)
        return original(path)

    for info in pkgutil.walk_packages(fgr2r.__path__, "fgr2r."):
        module = importlib.import_module(info.name)
        if getattr(module, "data_root", None) is original:
            monkeypatch.setattr(module, "data_root", watched)
    root = synthetic_data_root(seed=0)
    cfg = derive(compose(["agent=selfmonitor", "subinstr=true", f"data.root={root}", "data.source=synthetic",
                          "data.max_eval_episodes=8", f"run_dir={tmp_path / 'run'}", "tensorboard=false"]),
                 log=lambda *a: None)
    defaulted.clear()  # the derivation itself may read the default; nothing after it
    build_experiment(cfg, log=lambda *a: None)
    assert len(defaulted) == 0
    assert importlib.import_module("fgr2r.data.graph").data_root is watched  # the watch is in place
