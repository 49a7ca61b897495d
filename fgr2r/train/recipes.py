"""What one training update does, by name (``agent.recipe``).

A recipe draws its batches from the trainer, runs its rollouts and calls ``backward`` on each
(gradients accumulate; under DDP every pass but the last skips the gradient all-reduce), and
returns the weighted losses it back-propagated, for logging. The trainer then clips and steps.

- ``imitation``: one rollout with ``agent.feedback`` (student forcing for most agents) and the
  imitation losses (action, shift, the backbone's auxiliary ones).
- ``il_a2c`` (EnvDrop): a teacher-forced imitation pass on one batch, weighted by
  ``agent.imitation_weight``, and a sampled A2C pass on a second batch
  (``shared/docs/agents.md`` §4.5). With the sub-instruction module, the shift loss comes from
  the teacher-forced pass only, and the A2C pass follows the predicted shifts (the paper).
"""

from __future__ import annotations

import contextlib
from typing import TYPE_CHECKING, Callable

import torch
from omegaconf import OmegaConf

from fgr2r.agents.base import A2CConfig

if TYPE_CHECKING:
    from fgr2r.train.trainer import Trainer


def _backward(trainer: "Trainer", losses: dict[str, torch.Tensor], sync: bool) -> dict[str, float]:
    total = sum(losses.values())
    no_sync = getattr(trainer.model, "no_sync", None)
    with (no_sync() if (no_sync is not None and not sync) else contextlib.nullcontext()):
        total.backward()
    return {k: float(v.detach()) for k, v in losses.items()}


def imitation(trainer: "Trainer") -> dict[str, float]:
    batch = trainer.next_batch()
    roll = trainer.model(trainer.env, batch, trainer.exp.features, feedback=trainer.cfg.agent.feedback,
                         generator=trainer.sample_gen)
    return _backward(trainer, roll.losses, sync=True)


def il_a2c(trainer: "Trainer") -> dict[str, float]:
    cfg = trainer.cfg.agent
    a2c = A2CConfig(**OmegaConf.to_container(cfg.a2c))
    weight = float(cfg.imitation_weight)
    teacher = trainer.model(trainer.env, trainer.next_batch(), trainer.exp.features, feedback="teacher",
                            generator=trainer.sample_gen)
    losses = {k: weight * v if k == "action" else v for k, v in teacher.losses.items()}
    logged = _backward(trainer, losses, sync=False)
    sampled = trainer.model(trainer.env, trainer.next_batch(), trainer.exp.features, feedback=cfg.feedback,
                            generator=trainer.sample_gen, a2c=a2c)
    logged.update(_backward(trainer, sampled.losses, sync=True))
    return logged


RECIPES: dict[str, Callable[["Trainer"], dict[str, float]]] = {"imitation": imitation, "il_a2c": il_a2c}


def get_recipe(name: str) -> Callable[["Trainer"], dict[str, float]]:
    if name not in RECIPES:
        raise ValueError(f"agent.recipe={name}; known: {', '.join(sorted(RECIPES))}")
    return RECIPES[name]
