"""What one training update does, by name (``agent.recipe``).

A recipe is called once per update with :class:`UpdateInputs`, all it reads of the run (the
model, the environment, the features, the agent's settings, the generators and where the step's
batches come from). It draws its batches, runs its rollouts and calls ``backward`` on each
(gradients accumulate; under DDP every pass but the last skips the gradient all-reduce), and
returns the weighted losses it back-propagated, for logging. The trainer then clips and steps.

- ``imitation``: one rollout with ``agent.feedback`` (student forcing for most agents) and the
  imitation losses (action, shift, the backbone's auxiliary ones).
- ``il_a2c`` (EnvDrop): a teacher-forced imitation pass on one batch, weighted by
  ``agent.imitation_weight``, and a sampled A2C pass on a second batch
  (``r2r_src/agent.py::train``, ``rollout``). With the sub-instruction module, the shift loss comes from
  the teacher-forced pass only (the paper), on its own weight unless ``agent.shift_weight`` is
  ``imitation``, and the A2C pass follows the predicted shifts unless ``agent.a2c_pointer`` is
  ``teacher``.
- ``bt_envdrop`` (EnvDrop stage 2, §4.7): the ``il_a2c`` pair on a train batch, then the pair
  again on a batch of sampled paths whose instructions the speaker writes on the fly, both
  speaker and listener seeing the batch through one environmental-dropout channel mask; the
  gradients of both batches accumulate into one update (``--accumulateGrad``).

A recipe that keeps state (a speaker, a path sampler) is a class built once by
:func:`get_recipe` from the frozen config and the experiment; its state is rebuilt, not
checkpointed (the sampled-path order restarts on resume).
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
import torch
from omegaconf import DictConfig, OmegaConf

from fgr2r.agents.base import A2CConfig
from fgr2r.conf.schema import options
from fgr2r.options import check_value
from fgr2r.train.sampler import EpisodeSampler

if TYPE_CHECKING:
    from fgr2r.run.experiment import Experiment

SHIFT_WEIGHT, A2C_POINTER = (options()[f"agent.{k}"] for k in ("shift_weight", "a2c_pointer"))  # EnvDrop's


@dataclass(frozen=True)
class UpdateInputs:
    """What one update reads of the run, and nothing more.

    ``model(env, batch, features, feedback=..., generator=..., host_generator=..., **kw)`` runs a
    rollout (the agent, or its DDP wrapper); ``next_batch()`` gives the step's next training batch
    (this rank's shard); ``agent`` is the frozen ``cfg.agent`` (feedback, imitation_weight, a2c,
    shift_weight, a2c_pointer, bt); ``sample_gen`` draws the sampled actions on the model's device,
    ``host_gen`` what the rollout draws on the host (the same generator on the CPU).
    """

    model: Callable[..., Any]
    env: Any
    features: Any
    agent: DictConfig
    next_batch: Callable[[], Any]
    sample_gen: torch.Generator
    host_gen: torch.Generator

    def rollout(self, batch, features=None, **kwargs):
        """One rollout of ``batch`` through ``features`` (default: the run's) with the step's generators."""
        return self.model(self.env, batch, self.features if features is None else features,
                          generator=self.sample_gen, host_generator=self.host_gen, **kwargs)


def _backward(step: UpdateInputs, losses: dict[str, torch.Tensor], sync: bool) -> dict[str, float]:
    total = sum(losses.values())
    no_sync = getattr(step.model, "no_sync", None)
    with (no_sync() if (no_sync is not None and not sync) else contextlib.nullcontext()):
        total.backward()
    return {k: float(v.detach()) for k, v in losses.items()}


def imitation(step: UpdateInputs) -> dict[str, float]:
    roll = step.rollout(step.next_batch(), feedback=step.agent.feedback)
    return _backward(step, roll.losses, sync=True)


def imitation_pass_weights(losses: dict[str, torch.Tensor], weight: float, shift_weight: str) -> dict[str, torch.Tensor]:
    """The imitation pass's losses weighted: ``action`` by ``weight`` (EnvDrop's mlWeight); the
    ``shift`` loss by it too when ``shift_weight`` is ``imitation``, on its own weight when
    ``separate``; the backbone's other losses as they are. Another ``shift_weight`` is the
    schema's one-line error (a notebook may call this without a derived config)."""
    check_value("agent.shift_weight", shift_weight, SHIFT_WEIGHT.check)
    scaled = ("action", "shift") if shift_weight == "imitation" else ("action",)
    return {k: weight * v if k in scaled else v for k, v in losses.items()}


def merge_pass_losses(first: dict[str, float], second: dict[str, float]) -> dict[str, float]:
    """The logged losses of two passes of one update; a name in both is an error, not an overwrite."""
    both = sorted(set(first) & set(second))
    if both:
        raise RuntimeError(f"two passes of one update logged the same losses: {', '.join(both)}")
    return {**first, **second}


def _il_a2c_pair(step: UpdateInputs, batches: Callable[[], Any], features, weight: float, last: bool,
                 prefix: str = "") -> dict[str, float]:
    """The teacher-forced imitation pass on ``batches()`` then the sampled A2C pass on the next.
    With the module the shift loss comes from the imitation pass (``agent.shift_weight``), and
    the A2C pass's pointer follows its predicted shifts or the ground truth (``agent.a2c_pointer``)."""
    cfg = step.agent
    a2c = A2CConfig(**OmegaConf.to_container(cfg.a2c))
    # both checked with the config's other options (fgr2r.conf.schema.EnvDropModuleOptions)
    a2c_pointer = str(cfg.get("a2c_pointer", A2C_POINTER.default))
    teacher = step.rollout(batches(), features, feedback="teacher")
    losses = imitation_pass_weights(teacher.losses, weight, str(cfg.get("shift_weight", SHIFT_WEIGHT.default)))
    logged = _backward(step, losses, sync=False)
    sampled = step.rollout(batches(), features, feedback=cfg.feedback, a2c=a2c,
                           teacher_forced_shift=a2c_pointer == "teacher")
    logged = merge_pass_losses(logged, _backward(step, sampled.losses, sync=last))
    return {prefix + k: v for k, v in logged.items()}


def il_a2c(step: UpdateInputs) -> dict[str, float]:
    return _il_a2c_pair(step, step.next_batch, step.features, float(step.agent.imitation_weight), last=True)


class BackTranslation:
    """EnvDrop's stage 2 (``agent.recipe=bt_envdrop``, settings under ``agent.bt``).

    Built once from the frozen config and the experiment: loads the speaker (``bt.speaker``), the
    sampled paths (``bt.paths``) and, unless the run resumes, the stage-1 listener
    (``bt.listener``). Each update: the ``il_a2c`` pair on train batches, then on augmented
    batches: sampled paths, one channel mask m = Dropout_p(1) (p = ``bt.env_dropout``), the
    speaker's greedy instructions for the paths under m (with the module: chunked and aligned on
    the fly), and the listener's pair under m, its imitation weighted by ``bt.augmented_weight``.
    Losses of the augmented batches are logged with the prefix ``aug_``. ``shard`` is (rank,
    world): each rank takes its share of every sampled batch.
    """

    def __init__(self, cfg: DictConfig, exp: Experiment, *, resuming: bool, log: Callable = print,
                 shard: tuple[int, int] = (0, 1)):
        from fgr2r.data.episodes import read_items
        from fgr2r.errors import DataError
        from fgr2r.run.checkpoint import load_checkpoint, load_weights
        from fgr2r.run.speaker_io import load_speaker

        bt = cfg.agent.bt
        for key in ("speaker", "paths"):
            if bt[key] is None:
                raise ValueError(f"agent.recipe=bt_envdrop needs agent.bt.{key} (see fgr2r/conf/agent/envdrop.yaml)")
        self.exp, self.shard = exp, shard
        self.batch_size, self.batch_device, self.subinstr = int(cfg.batch_size), cfg.device, bool(cfg.subinstr)
        self.env_dropout, self.augmented_weight = float(bt.env_dropout), float(bt.augmented_weight)
        self.speaker = load_speaker(bt.speaker, cfg.device).speaker
        if self.speaker.feature_dim != exp.features.dim:
            raise DataError(f"the speaker reads {self.speaker.feature_dim}-dim features, the listener "
                            f"{exp.features.dim}-dim", file=str(bt.speaker), field="feature_dim")
        self.paths_file = str(bt.paths)
        self.items = read_items(bt.paths)
        if not self.items:
            raise DataError("no sampled paths", file=self.paths_file)
        for k, item in enumerate(self.items):  # validated once, not per batch
            for key in ("scan", "path", "heading"):
                if key not in item:
                    raise DataError("missing key", file=self.paths_file, item=str(item.get("path_id", k)), field=key)
        self.path_indices = [exp.graph.indices(item["scan"], item["path"]) for item in self.items]  # global viewpoints
        self.sampler = EpisodeSampler(len(self.items), np.random.default_rng(int(cfg.seed) + 2))
        self.mask_gen = torch.Generator(device="cpu").manual_seed(int(cfg.seed) + 3)
        self.chunk_fn = self.aligner = None
        if self.subinstr:
            from fgr2r.data.aligner import SubPathAligner
            from fgr2r.text.chunker import chunk_instructions
            from fgr2r.text.parsers import get_parser

            parser = get_parser(str(bt.parser))
            self.chunk_fn = lambda texts: chunk_instructions(texts, parser)
            self.aligner = SubPathAligner.from_data_root(cfg.data.root, exp.graph)
        if bt.listener is not None and not resuming:  # a resumed run has its own weights
            load_weights(exp.agent, load_checkpoint(bt.listener, cfg.device)["model"], bt.listener)
            log(f"back-translation: listener from {bt.listener}")

    def augmented_batch(self, step: UpdateInputs, features):
        """A batch of sampled paths with the speaker's instructions for them (seen through ``features``)."""
        from fgr2r.agents.batch import collate, encode_episodes
        from fgr2r.models.speaker import path_inputs
        from fgr2r.run.augment import episodes_from_items

        exp = self.exp
        rank, world = self.shard
        idx = self.sampler.next(self.batch_size)[rank::world]
        chosen = [self.items[i] for i in idx]
        inputs = path_inputs(step.env.graph, [self.path_indices[i] for i in idx],
                             [float(it["heading"]) for it in chosen], [it.get("path_id") for it in chosen])
        words = self.speaker.generate(inputs.to(exp.device), features)
        items = [{**it, "path_id": k, "instructions": [" ".join(w)]} for k, (it, w) in enumerate(zip(chosen, words))]
        episodes = episodes_from_items(items, self.paths_file, exp.graph, self.subinstr, self.chunk_fn, self.aligner)
        return collate(encode_episodes(episodes, exp.graph, exp.vocab, exp.agent.backbone.scheme, self.subinstr),
                       self.batch_device)

    def __call__(self, step: UpdateInputs) -> dict[str, float]:
        from fgr2r.data.feature_dropout import (
            ChannelMaskedFeatures,
            environment_dropout_mask,
        )

        features = step.features
        logged = _il_a2c_pair(step, step.next_batch, features, float(step.agent.imitation_weight), last=False)
        mask = environment_dropout_mask(features.dim, self.env_dropout, self.mask_gen, features.device)
        masked = ChannelMaskedFeatures(features, mask)  # one mask: speaker and listener, both batches
        augmented = _il_a2c_pair(step, lambda: self.augmented_batch(step, masked), masked, self.augmented_weight,
                                 last=True, prefix="aug_")
        return merge_pass_losses(logged, augmented)


RECIPES: dict[str, Callable] = {"imitation": imitation, "il_a2c": il_a2c, "bt_envdrop": BackTranslation}
STATEFUL = {"bt_envdrop"}


def get_recipe(name: str, cfg: DictConfig, exp: Experiment, *, resuming: bool = False, log: Callable = print,
               shard: tuple[int, int] = (0, 1)) -> Callable[[UpdateInputs], dict[str, float]]:
    """The update function of recipe ``name``; a stateful recipe is built here from the frozen
    ``cfg`` and the experiment ``exp`` (``resuming``: the run continues from its own checkpoint;
    ``shard``: this process's (rank, world))."""
    if name not in RECIPES:
        raise ValueError(f"agent.recipe={name}; known: {', '.join(sorted(RECIPES))}")
    if name in STATEFUL:
        return RECIPES[name](cfg, exp, resuming=resuming, log=log, shard=shard)
    return RECIPES[name]
