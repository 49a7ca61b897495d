"""Host syncs of a real training update, counted per decoding step: each backbone's update (its
recipe, rollout, losses and optimiser step) makes no host sync beyond the ones it needs, so one
more ``.item()`` anywhere in it fails here.

The update runs with the device emulated as ``cpu:0`` under :class:`fgr2r.transfers.TrafficCounter`
(the counter itself is checked on toy code in test_transfers.py). The decoding steps and rollouts
of the update are counted at the simulator (its ``step`` and ``reset_arrays`` calls), the logged
losses from what the update returns; the budget is what each of them needs:

- per decoding step, the action is read back for the host simulator, and with the module the
  shift decision too (the pointer's bookkeeping runs on the host);
- per rollout, the instruction encoder's packing plan (the lengths read back, four blocking
  copies of the plan into the fused CPU LSTM that the ``cpu:0`` emulation takes), and with the
  module the sub-instruction counts read once at the start; Self-Monitoring copies its
  positional table once more, EnvDrop reads the longest instruction for its padded pooling;
- per update, one read-back per logged loss, and with ``agent.optimizer.grad_clip`` the one the
  emulation sees in torch's clip (it moves the norm to the gradients' real device).

A change that removes a sync passes; the budget is a ceiling, tight today.
"""

import pytest
import torch
from agent_fixtures import tiny_overrides

from fgr2r.run.config import compose, derive
from fgr2r.train.trainer import Trainer
from fgr2r.transfers import EMULATED_DEVICE, TrafficCounter

QUIET = lambda *a, **k: None

PER_STEP = {False: 1, True: 2}
PER_ROLLOUT = {"seq2seq": 5, "speaker_follower": 5, "selfmonitor": 6, "envdrop": 6}
PER_ROLLOUT_MODULE = 1


def device_tensors(trainer: Trainer) -> list[torch.Tensor]:
    """What lives on the device before an update: weights, buffers, optimiser state, features."""
    agent = trainer.exp.agent
    tensors = list(agent.state_dict(keep_vars=True).values()) + list(agent.parameters())
    for state in trainer.optimizer.state.values():
        tensors += [v for v in state.values() if isinstance(v, torch.Tensor)]
    return tensors + [v for v in vars(trainer.exp.features).values() if isinstance(v, torch.Tensor)]


def count_calls(obj, name: str, counts: dict) -> None:
    method = getattr(obj, name)

    def counted(*args, **kwargs):
        counts[name] += 1
        return method(*args, **kwargs)

    setattr(obj, name, counted)


def counted_updates(root, run_dir, agent: str, subinstr: bool, updates: int = 2) -> list[dict]:
    """``updates`` updates after one warm-up (the optimiser state then exists): per update, its
    syncs, their sites, its simulator steps and rollouts, and its logged losses."""
    cfg = derive(compose(tiny_overrides(root, agent, subinstr, run_dir, episodes=6,
                                        extra=["iterations=4", "batch_size=3", "seed=3",
                                               f"device={EMULATED_DEVICE}"])), log=QUIET)
    trainer = Trainer(cfg, log=QUIET)
    try:
        trainer.train_step()
        counts = {"step": 0, "reset_arrays": 0}
        count_calls(trainer.env, "step", counts)
        count_calls(trainer.env, "reset_arrays", counts)
        out = []
        for _ in range(updates):
            counts.update(step=0, reset_arrays=0)
            with TrafficCounter(device_tensors(trainer)) as counter:
                losses = trainer.train_step()
            out.append({"syncs": counter.traffic.total_syncs, "sites": dict(counter.traffic.sites),
                        "steps": counts["step"], "rollouts": counts["reset_arrays"], "losses": len(losses),
                        "clip": bool(cfg.agent.optimizer.grad_clip)})
        return out
    finally:
        trainer.close()


def budget(agent: str, subinstr: bool, update: dict) -> int:
    per_rollout = PER_ROLLOUT[agent] + (PER_ROLLOUT_MODULE if subinstr else 0)
    return (PER_STEP[subinstr] * update["steps"] + per_rollout * update["rollouts"] + update["losses"]
            + update["clip"])


@pytest.mark.realdata
@pytest.mark.parametrize("agent, subinstr", [("selfmonitor", True), ("seq2seq", True), ("speaker_follower", True),
                                             ("envdrop", True), ("seq2seq", False)])
def test_a_training_update_syncs_once_a_step_per_read_back_it_needs(real_root, tmp_path, agent, subinstr):
    updates = counted_updates(real_root, tmp_path / "run", agent, subinstr)
    assert all(u["steps"] > 0 and u["rollouts"] > 0 for u in updates)
    for u in updates:
        assert u["syncs"] <= budget(agent, subinstr, u), (
            f"{u['syncs']} host syncs in an update of {u['steps']} steps, {u['rollouts']} rollouts, "
            f"{u['losses']} losses; at most {budget(agent, subinstr, u)}: {u['sites']}")
