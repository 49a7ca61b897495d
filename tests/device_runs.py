"""The same few updates and one evaluation on two devices, and the comparison of the two runs.

Two devices can agree only where nothing random differs between them: dropout draws its masks
from a different generator on each device, and so does sampling an action. So the runs compared
here have every dropout at 0 and deterministic actions (imitation: the teacher's; EnvDrop's A2C
pass: the argmax), start from the same weights (the reference run's, copied) and the same
batches (the sampler is numpy, seeded alike). The sub-instruction module's balanced shift loss
and its shift sampling (``subinstr_module.shift_sampling``) draw on the host, from the run's
host generator (``fgr2r/agents/base.py``), whatever the device: those draws are the same on
both, so a run with shift sampling compares number for number too.

Where the draws are the device's (sampled actions, ``feedback=sample``; dropout masks), two
devices agree in distribution only: :func:`first_moves` draws a policy's first move many times
on one device, :func:`same_distribution` tests two such samples for one distribution.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass

import numpy as np
import torch
from agent_fixtures import tiny_overrides

from fgr2r.run.config import compose, derive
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
                initial: dict[str, torch.Tensor] | None = None, perturb: float = 0.0, extra=()) -> DeviceRun:
    """``updates`` training updates on ``device`` from ``initial`` weights (default: the seeded
    initialisation), each weight first scaled by (1 + ``perturb`` N(0, 1)) when ``perturb`` > 0
    (a control for the comparison), then an evaluation on 16 val_seen episodes. ``extra``:
    overrides after :func:`comparable_overrides` (e.g. a sampled path whose draws are the host's)."""
    cfg = derive(compose(tiny_overrides(root, agent, subinstr, run_dir, episodes=16,
                                        extra=[*comparable_overrides(agent), f"device={device}", *extra])),
                 log=QUIET)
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


# ------------------------------------------------------------- sampled paths, compared by distribution
def first_moves(root, agent: str, subinstr: bool, device: str, run_dir, seed: int, copies: int = 256,
                episodes: int = 4, initial: dict[str, torch.Tensor] | None = None,
                perturb: float = 0.0) -> tuple[dict[str, torch.Tensor], list[Counter]]:
    """The policy's first executed move under ``feedback=sample``, drawn ``copies`` times per
    episode for the first ``episodes`` training episodes (each repeated ``copies`` times in one
    batch, actions drawn from a generator on ``device`` seeded with ``seed``; dropout off).
    -> (the weights used, on CPU; per episode a Counter of the first step's ``(viewpoint,
    heading, elevation)`` after the start, rounded to 1e-4 rad)."""
    from fgr2r.agents.batch import collate
    from fgr2r.train.trainer import batch_to_device

    cfg = derive(compose(tiny_overrides(root, agent, subinstr, run_dir, episodes=episodes,
                                        extra=[*comparable_overrides(agent), f"device={device}"])), log=QUIET)
    trainer = Trainer(cfg, log=QUIET)
    try:
        module = trainer.exp.agent
        if initial is not None:
            module.load_state_dict(initial)
        if perturb:
            noise = torch.Generator().manual_seed(7)
            with torch.no_grad():
                for p in module.parameters():
                    p.add_(perturb * torch.randn(p.shape, generator=noise).to(p.device))
        weights = {k: v.detach().cpu().clone() for k, v in module.state_dict().items()}
        items = [it for it in trainer.exp.train_items[:episodes] for _ in range(copies)]
        batch = batch_to_device(collate(items), device)
        module.eval()  # batch statistics and dropout out of the comparison: only the draws differ
        with torch.no_grad():
            roll = module.rollout(trainer.env, batch, trainer.exp.features, feedback="sample",
                                  generator=torch.Generator(device).manual_seed(seed),
                                  host_generator=torch.Generator().manual_seed(seed))
    finally:
        trainer.close()
    moves = [Counter() for _ in range(episodes)]
    for k, trajectory in enumerate(roll.trajectories):
        step = trajectory[1] if len(trajectory) > 1 else trajectory[0]
        moves[k // copies][(step[0], round(float(step[1]), 4), round(float(step[2]), 4))] += 1
    return weights, moves


def same_distribution(a: Counter, b: Counter, min_expected: float = 5.0) -> float:
    """The p-value of Pearson's chi-square test that two samples of categories come from one
    distribution (a 2 x C contingency table; categories with fewer than ``min_expected``
    expected counts are pooled into one). 1.0 when both samples fall in a single category."""
    from scipy.stats import chi2_contingency

    total_a, total_b = sum(a.values()), sum(b.values())
    share = total_a / (total_a + total_b)
    columns, pooled = [], [0, 0]
    for category in sorted(set(a) | set(b), key=str):
        n = a[category] + b[category]
        if min(n * share, n * (1 - share)) < min_expected:
            pooled[0] += a[category]
            pooled[1] += b[category]
        else:
            columns.append([a[category], b[category]])
    if sum(pooled):
        columns.append(pooled)
    if len(columns) < 2:
        return 1.0
    return float(chi2_contingency(np.array(columns).T, correction=False).pvalue)
