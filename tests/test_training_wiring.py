"""What reaches the training loop from the config: the run folder stays locked while training
runs, and EnvDrop's ``agent.shift_weight`` and ``agent.a2c_pointer`` reach its imitation and A2C
passes (the functions they select are tested alone in test_envdrop.py and test_subinstr_pointer.py)."""

import pytest
from agent_fixtures import tiny_overrides

from fgr2r.errors import DataError
from fgr2r.run.config import compose, derive
from fgr2r.run.folders import claim_run_dir
from fgr2r.train.trainer import Trainer

QUIET = lambda *a, **k: None  # noqa: E731


def _trainer(root, run_dir, agent, extra=()):
    cfg = derive(compose(tiny_overrides(root, agent, True, run_dir, episodes=6,
                                        extra=["iterations=2", "batch_size=3", "eval_every=2", "log_every=1",
                                               "data.max_eval_episodes=3", "seed=3", *extra])), log=QUIET)
    return Trainer(cfg, log=QUIET)


@pytest.mark.realdata
def test_a_training_run_holds_its_folder_from_start_to_end(real_root, tmp_path):
    trainer = _trainer(real_root, tmp_path / "run", "selfmonitor")
    seen = []

    def second_writer(trainer, losses):  # another process's claim, made while training runs
        try:
            claim_run_dir(trainer.run_dir, resume=True).release()
            seen.append("free")
        except DataError:
            seen.append("held")

    trainer.callbacks.append(second_writer)
    trainer.run()
    assert seen == ["held", "held"]
    claim_run_dir(tmp_path / "run", resume=True).release()  # released at the end


def _first_update(root, run_dir, extra):
    trainer = _trainer(root, run_dir, "envdrop", extra)
    calls = []
    model = trainer.model

    def recorded(*args, **kwargs):
        calls.append(kwargs.get("teacher_forced_shift"))
        return model(*args, **kwargs)

    trainer.model = recorded
    try:
        losses = trainer.recipe(trainer.update_inputs())
    finally:
        trainer.close()
    return losses, calls


@pytest.mark.realdata
def test_envdrop_s_shift_weight_scales_the_shift_loss_by_the_imitation_weight(real_root, tmp_path):
    separate, _ = _first_update(real_root, tmp_path / "a", ["agent.shift_weight=separate"])
    imitation, _ = _first_update(real_root, tmp_path / "b", ["agent.shift_weight=imitation"])
    # the same seed, the same first batches and weights: only the shift loss's weight differs
    assert separate["shift"] > 0
    assert imitation["shift"] == pytest.approx(0.2 * separate["shift"], rel=1e-5)  # agent.imitation_weight
    assert {k: v for k, v in imitation.items() if k != "shift"} == \
        pytest.approx({k: v for k, v in separate.items() if k != "shift"}, rel=1e-5)


@pytest.mark.realdata
@pytest.mark.parametrize("pointer, teacher", [("predicted", False), ("teacher", True)])
def test_envdrop_s_a2c_pointer_reaches_the_a2c_pass(real_root, tmp_path, pointer, teacher):
    _, calls = _first_update(real_root, tmp_path / "run", [f"agent.a2c_pointer={pointer}"])
    assert calls == [None, teacher]  # the teacher-forced imitation pass, then the sampled A2C pass


@pytest.mark.realdata
def test_a_nan_loss_stops_the_run_before_the_update_and_releases_the_folder(real_root, tmp_path):
    import torch

    trainer = _trainer(real_root, tmp_path / "run", "selfmonitor")
    before = {k: v.detach().clone() for k, v in trainer.exp.agent.named_parameters()}
    recipe = trainer.recipe

    def poisoned(step):  # NaN features or weights would give this
        return {**recipe(step), "action": float("nan")}

    trainer.recipe = poisoned
    with pytest.raises(DataError, match="^item iteration 1: field 'train/loss/action': the loss is nan"):
        trainer.run()
    assert all(torch.equal(before[k], v) for k, v in trainer.exp.agent.named_parameters())  # no step taken
    assert not (tmp_path / "run" / "checkpoints").exists()
    claim_run_dir(tmp_path / "run", resume=True).release()  # the folder is free again
