"""The same few updates and one evaluation on two devices, and the comparison of the two runs.

Two devices can agree only where nothing random differs between them: dropout draws its masks
from a different generator on each device, and so does sampling an action. So the runs compared
here have every dropout at 0 and deterministic actions (imitation: the teacher's; EnvDrop's A2C
pass: the argmax), start from the same weights (the reference run's, copied) and the same
batches (the sampler is numpy, seeded alike). The sub-instruction module's balanced shift loss
draws a permutation from the run's sampling generator on CPU and from torch's global generator
on other devices (``fgr2r/agents/base.py``); both are seeded alike before every update.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from agent_fixtures import tiny_overrides
from fgr2r.train.config import compose, derive
from fgr2r.train.trainer import Trainer

QUIET = lambda *a, **k: None  # noqa: E731
AGENTS = ("seq2seq", "selfmonitor", "speaker_follower", "envdrop")


def comparable_overrides(agent: str) -> list[str]:
    """Overrides under which two devices must give the same numbers (see the module docstring)."""
    extra = ["agent.params.dropout=0.0", "subinstr_module.dropout=0.0", "batch_size=8", "iterations=1000",
             "eval_every=1000"]
    if agent == "selfmonitor":
        extra.append("agent.params.positional_dropout=0.0")
    if agent == "envdrop":
        extra += ["agent.params.feature_dropout=0.0", "agent.feedback=argmax"]
    else:
        extra.append("agent.feedback=teacher")
    return extra


@dataclass
class DeviceRun:
    """``initial`` / ``final`` weights (on CPU), the logged losses of each update, and the
    evaluation of the final weights (argmax): leaderboard trajectories, metrics and shift statistics."""

    initial: dict[str, torch.Tensor]
    final: dict[str, torch.Tensor]
    losses: list[dict[str, float]]
    trajectories: list[dict]
    metrics: dict[str, float]
    shift: dict | None


def run_updates(root, agent: str, subinstr: bool, device: str, run_dir, updates: int = 3,
                initial: dict[str, torch.Tensor] | None = None, perturb: float = 0.0) -> DeviceRun:
    """``updates`` training updates on ``device`` from ``initial`` weights (default: the seeded
    initialisation), each weight first scaled by (1 + ``perturb`` N(0, 1)) when ``perturb`` > 0
    (a control for the comparison), then an evaluation on 16 val_seen episodes."""
    cfg = derive(compose(tiny_overrides(root, agent, subinstr, run_dir, episodes=16,
                                        extra=[*comparable_overrides(agent), f"device={device}"])), log=QUIET)
    trainer = Trainer(cfg, log=QUIET)
    agent_module = trainer.exp.agent
    if initial is not None:
        agent_module.load_state_dict(initial)
    if perturb:
        noise = torch.Generator().manual_seed(7)
        with torch.no_grad():
            for p in agent_module.parameters():
                p.mul_(1 + perturb * torch.randn(p.shape, generator=noise).to(p.device))
    start = {k: v.detach().cpu().clone() for k, v in agent_module.state_dict().items()}
    losses = []
    for k in range(updates):
        torch.manual_seed(100 + k)
        trainer.sample_gen.manual_seed(100 + k)
        losses.append(trainer.train_step())
    result = trainer.evaluate("val_seen")
    final = {k: v.detach().cpu().clone() for k, v in agent_module.state_dict().items()}
    return DeviceRun(start, final, losses, result.trajectories, result.metrics, result.shift)


def differences(a: DeviceRun, b: DeviceRun, rtol: float = 1e-4, atol: float = 1e-5) -> list[str]:
    """Where run ``b`` differs from run ``a``: a loss beyond ``atol + rtol |a|``, another set of
    losses, other trajectories, metrics or shift statistics. Empty when they agree."""
    out = []
    if len(a.losses) != len(b.losses):
        out.append(f"{len(a.losses)} updates against {len(b.losses)}")
    for k, (la, lb) in enumerate(zip(a.losses, b.losses), 1):
        if set(la) != set(lb):
            out.append(f"update {k}: losses {sorted(la)} against {sorted(lb)}")
            continue
        for name in la:
            if abs(la[name] - lb[name]) > atol + rtol * abs(la[name]):
                out.append(f"update {k}: loss {name} {la[name]:.8g} against {lb[name]:.8g}")
    if a.trajectories != b.trajectories:
        mismatched = [x["instr_id"] for x, y in zip(a.trajectories, b.trajectories) if x != y]
        out.append(f"trajectories differ ({len(mismatched)} episodes, first {mismatched[:3]})")
    if a.metrics != b.metrics:
        out.append(f"metrics {a.metrics} against {b.metrics}")
    if a.shift != b.shift:
        out.append(f"shift statistics {a.shift} against {b.shift}")
    return out
