"""``resume=true`` and ``resume=auto`` continue a run as it was configured: a changed setting
(less what only places a run), the sub-instruction module's options and EnvDrop's
``agent.a2c_pointer`` included, is refused in one line naming each key, the run's records stay
as they were and no new run starts instead; ``init_from=CKPT`` is the new run that starts from a
checkpoint's weights."""

from pathlib import Path

import pytest
import torch
from agent_fixtures import tiny_overrides
from omegaconf import OmegaConf

from fgr2r.errors import DataError
from fgr2r.run.checkpoint import load_checkpoint
from fgr2r.run.config import compose
from fgr2r.train.trainer import train

QUIET = lambda *a, **k: None  # noqa: E731


def test_the_differences_are_every_changed_setting_less_what_places_a_run():
    from fgr2r.run.checkpoint import check_same_config, config_differences

    saved = {"seed": 1, "device": "cuda", "threads": 8, "run_dir": "a", "data": {"root": "/x", "source": "real"},
             "subinstr_module": {"span": "current", "dropout": 0.5}, "eval_splits": ["val_seen"], "old_key": 3}
    now = {"seed": 7, "device": "cpu", "threads": 2, "run_dir": "b", "data": {"root": "/y", "source": "real"},
           "subinstr_module": {"span": "adjacent", "dropout": 0.5}, "eval_splits": ["val_seen", "val_unseen"],
           "new_key": 4}
    assert config_differences(saved, now) == [("eval_splits", ["val_seen"], ["val_seen", "val_unseen"]),
                                              ("seed", 1, 7), ("subinstr_module.span", "current", "adjacent")]
    with pytest.raises(DataError) as err:
        check_same_config(saved, now, "run/config.yaml")
    message = str(err.value)
    assert message.startswith("run/config.yaml: field 'eval_splits'") and "3 setting(s) differ" in message
    assert "seed=1 (the run) vs 7 (now)" in message and "subinstr_module.span=current (the run) vs adjacent (now)" in message
    check_same_config(saved, {**saved, "device": "cpu", "iterations": 99}, "run/config.yaml")  # placement only


def test_envdrop_s_a2c_pointer_is_part_of_the_run(tmp_path):
    from fgr2r.run.checkpoint import config_differences

    base = ["agent=envdrop", "subinstr=true", f"run_dir={tmp_path}"]
    saved = OmegaConf.to_container(compose(base))
    assert config_differences(saved, compose([*base, "agent.a2c_pointer=teacher"])) == \
        [("agent.a2c_pointer", "predicted", "teacher")]
    assert config_differences(saved, compose([*base, "agent.shift_weight=imitation"])) == \
        [("agent.shift_weight", "separate", "imitation")]


def _cfg_overrides(root, run_dir, iterations, extra=()):
    return tiny_overrides(root, "selfmonitor", True, run_dir, episodes=6,
                          extra=[f"iterations={iterations}", "batch_size=3", "eval_every=2", "log_every=1",
                                 "data.max_eval_episodes=3", *extra])


def _cfg(root, run_dir, iterations, extra=()):
    return compose(_cfg_overrides(root, run_dir, iterations, extra))


@pytest.fixture(scope="module")
def run(real_root, tmp_path_factory):
    """A two-update Self-Monitoring run with the paper's module."""
    folder = tmp_path_factory.mktemp("resume") / "run"
    train(_cfg(real_root, folder, 2), log=QUIET)
    return folder


def _records(folder):
    return {name: (folder / name).read_bytes() for name in ("config.yaml", "run.json", "metrics.jsonl")} | \
        {"last.pt": (folder / "checkpoints" / "last.pt").read_bytes()}


@pytest.mark.realdata
@pytest.mark.parametrize("resume", ["true", "auto"])
@pytest.mark.parametrize("change, key", [("seed=7", "seed"), ("subinstr_module.span=adjacent", "subinstr_module.span"),
                                         ("subinstr_module.shift_sampling=0.5", "subinstr_module.shift_sampling")])
def test_resume_with_a_changed_setting_is_refused_and_the_records_stay(real_root, run, change, key, resume):
    before = _records(run)
    with pytest.raises(DataError, match=f"config.yaml: field '{key}': resume continues the run as it was configured"):
        train(_cfg(real_root, run, 4, [f"resume={resume}", change]), log=QUIET)
    assert _records(run) == before


@pytest.mark.realdata
def test_resume_auto_of_the_latest_matching_run_with_a_changed_module_option_is_refused(real_root, tmp_path,
                                                                                        monkeypatch):
    # no run_dir: resume=auto continues the latest run of this agent, module and seed under ./runs
    monkeypatch.chdir(tmp_path)

    def unplaced(overrides):
        return compose([o for o in overrides if not o.startswith("run_dir=")])

    first = Path(train(unplaced(_cfg_overrides(real_root, None, 2)), log=QUIET)["run_dir"])
    assert tmp_path / "runs" in first.parents
    before = _records(first)
    with pytest.raises(DataError, match="field 'subinstr_module.span': resume continues the run"):
        train(unplaced(_cfg_overrides(real_root, None, 4, ["resume=auto", "subinstr_module.span=adjacent"])),
              log=QUIET)
    assert _records(first) == before
    assert [p.parent for p in (tmp_path / "runs").rglob("config.yaml")] == [first]  # no new run beside it


@pytest.mark.realdata
@pytest.mark.parametrize("resume", ["true", "auto"])
def test_resume_of_an_envdrop_module_run_with_another_a2c_pointer_is_refused(real_root, tmp_path, resume):
    def cfg(iterations, extra=()):
        return compose(tiny_overrides(real_root, "envdrop", True, tmp_path / "run", episodes=6,
                                      extra=[f"iterations={iterations}", "batch_size=3", "eval_every=2",
                                             "data.max_eval_episodes=3", *extra]))

    train(cfg(1), log=QUIET)
    before = _records(tmp_path / "run")
    with pytest.raises(DataError, match="field 'agent.a2c_pointer': resume continues the run as it was configured, "
                                        "and 1 setting"):
        train(cfg(2, [f"resume={resume}", "agent.a2c_pointer=teacher"]), log=QUIET)
    assert _records(tmp_path / "run") == before


@pytest.mark.realdata
def test_resume_with_other_placement_continues_and_init_from_starts_a_new_run_from_the_weights(real_root, run, tmp_path):
    summary = train(_cfg(real_root, tmp_path / "copy", 2), log=QUIET)  # a run of its own to continue
    copy = tmp_path / "copy"
    summary = train(_cfg(real_root, copy, 3, ["resume=true", "threads=1", "device=cpu", "progress=false"]), log=QUIET)
    assert summary["iterations"] == 3
    source = run / "checkpoints" / "last.pt"
    lines = []
    fine = tmp_path / "fine"
    train(_cfg(real_root, fine, 1, [f"init_from={source}", "agent.optimizer.lr=1e-12"]), log=lines.append)
    assert any(line.startswith(f"init_from: the weights of {source}") for line in lines)
    start, tuned = load_checkpoint(source)["model"], load_checkpoint(fine / "checkpoints" / "last.pt")
    assert tuned["iteration"] == 1 and OmegaConf.load(fine / "config.yaml").init_from == str(source)
    # one update at lr 1e-12 from the source's weights: the weights are the source's to float precision
    # (buffers such as batch-norm statistics and label counts move whatever the learning rate)
    for k, v in start.items():
        if k.endswith((".weight", ".bias")) and "running_" not in k:
            assert torch.allclose(tuned["model"][k], v, atol=1e-6), k


@pytest.mark.realdata
def test_resuming_a_checkpoint_without_its_sampler_state_names_the_file_and_field(real_root, run, tmp_path):
    import shutil

    from fgr2r.run.checkpoint import save_checkpoint

    copy = tmp_path / "copy"
    shutil.copytree(run, copy, ignore=shutil.ignore_patterns(".lock"))
    last = copy / "checkpoints" / "last.pt"
    ckpt = load_checkpoint(last)
    del ckpt["sampler"], ckpt["format"]
    save_checkpoint(last, **ckpt)
    with pytest.raises(DataError, match=f"^{last}: field 'sampler': lacks the training state resume needs"):
        train(_cfg(real_root, copy, 4, ["resume=true"]), log=QUIET)
