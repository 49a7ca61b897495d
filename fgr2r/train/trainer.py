"""``train(cfg) -> dict``: the training loop. Logging, evaluation and checkpoint selection are
callbacks; the entry point (``python -m fgr2r.train``) only parses and calls this."""

from __future__ import annotations

import dataclasses
import math
import random
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np
import torch
from omegaconf import DictConfig, OmegaConf

from fgr2r.agents.batch import Batch, collate
from fgr2r.atomic import remove_stale_temps, write_json, write_text
from fgr2r.devices import fused_adam
from fgr2r.errors import DataError
from fgr2r.eval.evaluate import EvalResult, evaluate
from fgr2r.eval.metrics import METRIC_KEYS, format_metrics
from fgr2r.paths import file_sha256, shown_path
from fgr2r.perf import keep_freed_memory
from fgr2r.run.checkpoint import (
    check_same_run,
    load_checkpoint,
    load_weights,
    rng_state,
    save_checkpoint,
    set_rng_state,
)
from fgr2r.run.config import derive, evaluates_at
from fgr2r.run.experiment import Experiment, build_experiment
from fgr2r.run.folders import LAST, claim_run_dir, truncate_history
from fgr2r.run.info import describe_run
from fgr2r.run.logger import NullLogger, RunLogger
from fgr2r.train import distributed
from fgr2r.train.callbacks_viz import tensorboard_pictures
from fgr2r.train.recipes import UpdateInputs, get_recipe
from fgr2r.train.sampler import EpisodeSampler
from fgr2r.transfers import to_device


def batch_to_device(batch: Batch, device: torch.device | str) -> Batch:
    """``batch`` (collated on the host) with its tensors on ``device``, copied without a host sync
    (:func:`fgr2r.transfers.to_device`); the same batch on the host."""
    moved = {f.name: to_device(getattr(batch, f.name), device) for f in dataclasses.fields(batch)
             if isinstance(getattr(batch, f.name), torch.Tensor)}
    return dataclasses.replace(batch, **moved)


@dataclass
class TrainState:
    iteration: int = 0
    best: dict[str, float] = field(default_factory=dict)  # "<split>/<metric>" -> best value
    last_eval: dict[str, dict] = field(default_factory=dict)


def make_optimizer(cfg: DictConfig, params) -> torch.optim.Optimizer:
    """The agent's optimiser. Adam runs fused (one kernel per parameter, CPU and CUDA: 5x faster
    than the per-operation update on CPU, the same values to float rounding); RMSprop over
    foreach kernels."""
    oc = cfg.agent.optimizer
    if oc.name == "adam":
        return torch.optim.Adam(params, lr=oc.lr, weight_decay=oc.weight_decay, fused=fused_adam(cfg.device))
    if oc.name == "rmsprop":
        return torch.optim.RMSprop(params, lr=oc.lr, weight_decay=oc.weight_decay, foreach=True)
    raise ValueError(f"agent.optimizer.name={oc.name}; known: adam, rmsprop")


class Trainer:
    """The loop and its callbacks. ``callbacks`` are called as ``cb(trainer, losses)`` after each
    update; the defaults log, evaluate every ``eval_every`` and checkpoint."""

    def __init__(self, cfg: DictConfig, overrides: list[str] | None = None, log: Callable = print):
        self.rank, self.world = distributed.setup(cfg)
        self.is_main = self.rank == 0
        self.log = log if self.is_main else (lambda *a, **k: None)
        self.cfg = cfg
        self.run_dir = Path(cfg.run_dir)
        # before the experiment is built: a second writer or a foreign folder is refused at once
        self._lock = claim_run_dir(self.run_dir, bool(cfg.resume)) if self.is_main else None
        if cfg.deterministic:
            torch.use_deterministic_algorithms(True)
        if cfg.threads is not None:
            torch.set_num_threads(int(cfg.threads))
        if cfg.keep_freed_memory:
            keep_freed_memory()
        random.seed(cfg.seed)
        torch.manual_seed(cfg.seed)
        self.np_rng = np.random.default_rng(cfg.seed)
        self.sample_gen = torch.Generator(device=cfg.device).manual_seed(cfg.seed + 1)
        # what the rollout draws on the host (the balanced shift sample, scheduled sampling's
        # episodes): the sampling generator itself on the CPU, a CPU one of its own beside a CUDA one
        self.host_gen = self.sample_gen if self.sample_gen.device.type == "cpu" \
            else torch.Generator(device="cpu").manual_seed(cfg.seed + 4)
        self.exp: Experiment = build_experiment(cfg, log=self.log)
        self.env = self.exp.make_env()
        self.model = distributed.wrap(self.exp.agent, cfg)
        self.optimizer = make_optimizer(cfg, [p for p in self.exp.agent.parameters() if p.requires_grad])
        self.sampler = EpisodeSampler(len(self.exp.train_items), self.np_rng)
        # pre-training on train + augmented episodes (augment.file), then train alone
        self.pretrain_pool = self.exp.train_items + self.exp.augment_items if self.exp.augment_items else None
        self.pretrain_sampler = EpisodeSampler(len(self.pretrain_pool), self.np_rng) if self.pretrain_pool else None
        resuming = bool(cfg.resume) and (self.run_dir / LAST).exists()
        self.recipe = get_recipe(str(cfg.agent.get("recipe", "imitation")), cfg, self.exp, resuming=resuming,
                                 log=self.log, shard=(self.rank, self.world))
        self.state = TrainState()
        self.logger = NullLogger()  # the main rank's RunLogger opens with the run folder
        # pictures read the evaluation files evaluate_and_select has just written
        self.callbacks: list[Callable] = [log_losses, evaluate_and_select, keep_last, tensorboard_pictures]
        if OmegaConf.select(cfg, "init_from", default=None) is not None and not cfg.resume:
            try:  # every rank reads the same file: the replicas stay equal
                self.init_weights(Path(cfg.init_from))
            except BaseException:
                if self._lock is not None:
                    self._lock.release()
                raise
        if self.is_main:
            self._open_run_dir(overrides or [])
        elif cfg.resume:
            self.restore(self.run_dir / LAST)

    # ------------------------------------------------------------------------------ the run folder
    def _open_run_dir(self, overrides: list[str]) -> None:
        """In the locked folder (:func:`claim_run_dir`): a resumed run restores its last
        checkpoint and drops the history logged after it (fgr2r.run.folders); then the run files
        and the logger. The lock is held until :meth:`run` ends."""
        try:
            if self.cfg.resume:
                self.restore(self.run_dir / LAST)
                truncate_history(self.run_dir / "metrics.jsonl", self.state.iteration)
            self._write_run_files(overrides)
            self.logger = RunLogger(self.run_dir, self.cfg.tensorboard,
                                    purge_step=self.state.iteration + 1 if self.cfg.resume else None)
        except BaseException:
            self._lock.release()
            raise

    def _check_run_config(self, ckpt: dict, path: Path) -> None:
        """A resumed run's settings are the run's own (its ``config.yaml``, else those of its
        checkpoint ``ckpt`` read from ``path``): a changed seed or module option would continue
        the run under a record that misstates it."""
        from fgr2r.run.checkpoint import check_same_config
        from fgr2r.run.config import read_run_config

        saved_file = self.run_dir / "config.yaml"
        if saved_file.is_file():
            saved = OmegaConf.to_container(read_run_config(saved_file), resolve=False)
        else:
            saved_file, saved = path, ckpt["config"]
        if not isinstance(saved, dict):
            raise DataError("expected the run's config as a mapping", file=str(saved_file))
        check_same_config(saved, self.cfg, saved_file)

    def close(self) -> None:
        """Close the run's logs and release its run directory, so another trainer (a resume in
        the same process, a notebook cell) may open it; ``run`` does this at its end."""
        self.logger.close()
        if self._lock is not None:
            self._lock.release()

    # ------------------------------------------------------------------------------ run files
    def _write_run_files(self, overrides: list[str]) -> None:
        remove_stale_temps(self.run_dir, recursive=True)  # what a killed run left
        write_text(self.run_dir / "config.yaml", OmegaConf.to_yaml(self.cfg))
        info = describe_run(self.cfg, overrides)
        if self.exp.train_subinstr_file is not None:  # a resumed run is pinned to it (fgr2r.run.config)
            info["train_subinstr_file"] = self.exp.train_subinstr_file
            info["train_subinstr_sha256"] = file_sha256(self.exp.train_subinstr_file)
        write_json(self.run_dir / "run.json", info, indent=2)
        self.exp.vocab.save(self.run_dir / "vocab.json")

    # ------------------------------------------------------------------------------ checkpoints
    def checkpoint(self, name: str) -> Path | None:
        if not self.is_main:
            return None
        return save_checkpoint(
            self.run_dir / "checkpoints" / f"{name}.pt",
            model=self.exp.agent.state_dict(), optimizer=self.optimizer.state_dict(),
            iteration=self.state.iteration, best=self.state.best, sampler=self.sampler.state_dict(),
            **({"pretrain_sampler": self.pretrain_sampler.state_dict()} if self.pretrain_sampler else {}),
            rng=rng_state(self.np_rng, self.sample_gen, self.host_gen),
            config=OmegaConf.to_container(self.cfg), vocab=self.exp.vocab.words)

    def init_weights(self, path: Path) -> None:
        """A new run from another run's weights (``init_from``, fine-tuning): the weights only;
        the optimiser, the samplers and the generators start fresh from this run's seed."""
        ckpt = load_checkpoint(path, self.cfg.device)
        saved = ckpt.get("config") if isinstance(ckpt.get("config"), dict) else {}
        agent = (saved.get("agent") or {}).get("name") if isinstance(saved.get("agent"), dict) else None
        if agent != self.cfg.agent.name:
            raise DataError(f"is a checkpoint of agent={agent}, this run is agent={self.cfg.agent.name}",
                            file=str(path), field="init_from")
        load_weights(self.exp.agent, ckpt["model"], path)
        self.log(f"init_from: the weights of {path} (iteration {ckpt.get('iteration')}); a new run from iteration 0")

    def restore(self, path: Path) -> None:
        ckpt = load_checkpoint(path, self.cfg.device)
        if "exported" in ckpt or "optimizer" not in ckpt:
            raise DataError("an exported model (weights only) cannot resume training; resume from the run's "
                            "own checkpoints/last.pt", file=str(path), field="optimizer")
        check_same_run(ckpt, self.cfg, path)  # another agent, module or dataset: said as such first
        self._check_run_config(ckpt, path)
        for key in ("optimizer", "sampler", "rng", "iteration", "best"):
            if key not in ckpt:
                raise DataError("lacks the training state resume needs (written by another tool, or damaged); "
                                "resume from a checkpoint the run wrote, or init_from=CKPT for a new run from its weights",
                                file=str(path), field=key)
        load_weights(self.exp.agent, ckpt["model"], path)
        self.optimizer.load_state_dict(ckpt["optimizer"])
        self.sampler.load_state_dict(ckpt["sampler"])
        if self.pretrain_sampler is not None and "pretrain_sampler" in ckpt:
            self.pretrain_sampler.load_state_dict(ckpt["pretrain_sampler"])
        rng = dict(ckpt["rng"])
        if rng["sample"].numel() != self.sample_gen.get_state().numel():
            # written on another kind of device (a CUDA generator's state is 16 bytes, a CPU one's
            # 5,056): the weights and the optimiser move with map_location, this state cannot
            rng["sample"] = self.sample_gen.get_state()
            self.log(f"resume: {path} was written on another kind of device; action sampling continues "
                     f"from this run's seed ({self.cfg.seed} + 1), not from the checkpoint's generator")
        set_rng_state(rng, self.np_rng, self.sample_gen, self.host_gen)
        self.state.iteration = int(ckpt["iteration"])
        self.state.best = dict(ckpt["best"])
        self.log(f"resumed {path} at iteration {self.state.iteration}")

    # ------------------------------------------------------------------------------ the loop
    def next_batch(self):
        """The next training batch: this rank's shard of the next ``batch_size`` episodes (from
        train + augmented during the first ``augment.pretrain_iterations`` updates)."""
        pool, sampler = self.exp.train_items, self.sampler
        if self.pretrain_sampler is not None and self.state.iteration < int(self.cfg.augment.pretrain_iterations):
            pool, sampler = self.pretrain_pool, self.pretrain_sampler
        idx = sampler.next(self.cfg.batch_size)
        idx = idx[self.rank::self.world]
        return batch_to_device(collate([pool[i] for i in idx]), self.cfg.device)

    def update_inputs(self) -> UpdateInputs:
        """What the recipe reads of this run for one update (built per update: a notebook or a
        test may replace ``next_batch`` on the trainer)."""
        return UpdateInputs(model=self.model, env=self.env, features=self.exp.features, agent=self.cfg.agent,
                            next_batch=self.next_batch, sample_gen=self.sample_gen, host_gen=self.host_gen)

    def train_step(self) -> dict[str, float]:
        """One update: the agent's recipe runs its rollouts and backward passes, then one step."""
        cfg = self.cfg
        self.exp.agent.train()
        self.optimizer.zero_grad(set_to_none=True)
        losses = self.recipe(self.update_inputs())
        check_losses(losses, self.state.iteration + 1)  # before the step: the weights stay finite
        if cfg.agent.optimizer.grad_clip:
            torch.nn.utils.clip_grad_norm_(self.exp.agent.parameters(), cfg.agent.optimizer.grad_clip)
        self.optimizer.step()
        self.state.iteration += 1
        return losses

    def run(self) -> dict:
        cfg = self.cfg
        bar = None
        if cfg.progress and self.is_main:
            from tqdm import tqdm

            bar = tqdm(total=cfg.iterations, initial=self.state.iteration, desc="train", dynamic_ncols=True)
        self._t0, self._it0 = time.perf_counter(), self.state.iteration
        try:
            while self.state.iteration < cfg.iterations:
                losses = self.train_step()
                for cb in self.callbacks:
                    cb(self, losses)
                if bar is not None:
                    bar.update(1)
                    bar.set_postfix({k: f"{v:.3f}" for k, v in losses.items()})
        except BaseException:  # a refused loss, Ctrl-C: the folder is released, its files as last written
            self.close()
            raise
        finally:
            if bar is not None:
                bar.close()
        last = self.checkpoint("last")
        self.close()
        self.leave_process_group()
        best = self.run_dir / "checkpoints" / f"best_{cfg.select.split}_{cfg.select.metric}.pt"
        summary = {"iterations": self.state.iteration, "best": self.state.best, "final": self.state.last_eval,
                   "run_dir": str(self.run_dir), "last_checkpoint": str(last) if last else None,
                   "best_checkpoint": str(best) if self.is_main and best.is_file() else None}
        if self.is_main:
            summary.update(full_evaluation(self))
        return summary

    def leave_process_group(self) -> None:
        """Drop the DDP wrapper (its reducer holds the group) and leave the process group;
        a no-op in one process. The agent itself stays usable for evaluation."""
        self.model = self.exp.agent
        distributed.teardown()

    def evaluate(self, split: str) -> EvalResult:
        return evaluate(self.exp.agent, self.env, self.exp.eval_items[split], self.exp.features, split,
                        batch_size=max(self.cfg.batch_size, 64), feedback=self.cfg.agent.eval_feedback,
                        progress=self.cfg.progress)


def check_losses(losses: dict[str, float], iteration: int) -> None:
    """Refuse a NaN or infinite loss (NaN features, a diverged run): one :class:`DataError`
    naming the iteration and the loss, raised before the optimiser steps, so that the last
    checkpoint and the weights stay finite. The losses are host floats already: no sync."""
    for name, value in losses.items():
        if not math.isfinite(value):
            raise DataError(f"the loss is {value}; training stops before this update (NaN features or "
                            "weights, or a learning rate that diverges?)", item=f"iteration {iteration}",
                            field=f"train/loss/{name}")


# ---------------------------------------------------------------------------------- callbacks
def log_losses(trainer: Trainer, losses: dict[str, float]) -> None:
    it = trainer.state.iteration
    if it % trainer.cfg.log_every and it != trainer.cfg.iterations:
        return
    rate = (it - trainer._it0) / max(time.perf_counter() - trainer._t0, 1e-9)
    trainer.logger.scalars(it, {**{f"train/loss/{k}": v for k, v in losses.items()},
                                "train/loss/total": sum(losses.values()), "perf/iters_per_s": rate})


def evaluate_and_select(trainer: Trainer, losses: dict[str, float]) -> None:
    """Every ``eval_every`` iterations and at the end: evaluate, log, keep ``last`` and the best
    checkpoint by ``select.split`` / ``select.metric``."""
    cfg, it = trainer.cfg, trainer.state.iteration
    if not evaluates_at(cfg, it):
        return
    if not trainer.is_main:
        return
    values = {}
    for split in cfg.eval_splits:
        result = trainer.evaluate(split)
        trainer.state.last_eval[split] = {**result.metrics, **({"shift": result.shift} if result.shift else {})}
        values.update({f"{split}/{k}": result.metrics[k] for k in METRIC_KEYS})
        if result.shift:
            values.update({f"{split}/shift_{k}": v for k, v in result.shift.items()})
        result.save(trainer.run_dir / "eval" / f"iter{it:06d}")
    trainer.logger.scalars(it, values)
    trainer.log(format_metrics(f"iteration {it}", trainer.state.last_eval))
    key = f"{cfg.select.split}/{cfg.select.metric}"
    better = (lambda a, b: a < b) if cfg.select.metric in ("ne", "pl") else (lambda a, b: a > b)
    if key not in trainer.state.best or better(values[key], trainer.state.best[key]):
        trainer.state.best[key] = values[key]
        trainer.state.best["iteration"] = it
        trainer.checkpoint(f"best_{cfg.select.split}_{cfg.select.metric}")
    trainer.checkpoint("last")


def keep_last(trainer: Trainer, losses: dict[str, float]) -> None:
    """Every ``checkpoint_every`` iterations that :func:`evaluate_and_select` does not evaluate:
    ``last`` alone (every generator's state with it, so a resume continues exactly)."""
    cfg, it = trainer.cfg, trainer.state.iteration
    if not cfg.get("checkpoint_every") or it % cfg.checkpoint_every or not trainer.is_main:
        return
    if evaluates_at(cfg, it):
        return  # evaluate_and_select kept it
    trainer.checkpoint("last")


def full_evaluation(trainer: Trainer) -> dict:
    """R4R evaluated on a subset while training (``dataset.eval_subset``): with
    ``dataset.final_full_eval``, the best checkpoint on the whole evaluation splits, written to
    ``eval/<checkpoint>_full/`` (``python -m fgr2r.results ... --evaluation full`` tables it)
    -> ``{"full": {split: metrics}}`` (nothing otherwise)."""
    cfg = trainer.cfg
    if OmegaConf.select(cfg, "dataset.eval_subset", default=None) is None or not cfg.dataset.final_full_eval:
        return {}
    from fgr2r.eval.run import evaluate_checkpoint

    ckpt = trainer.run_dir / "checkpoints" / f"best_{cfg.select.split}_{cfg.select.metric}.pt"
    results = evaluate_checkpoint(ckpt, list(cfg.eval_splits), cfg.data.root, cfg.device,
                                  trainer.run_dir / "eval" / f"{ckpt.stem}_full", max(cfg.batch_size, 64),
                                  cfg.agent.eval_feedback, cfg.progress, trainer.log)
    full = {split: {**r.metrics, **({"shift": r.shift} if r.shift else {})} for split, r in results.items()}
    trainer.log(format_metrics(f"{ckpt.name} on the whole splits", full))
    return {"full": full}


def train(cfg: DictConfig, overrides: list[str] | None = None, log: Callable = print) -> dict:
    """Train from a composed config (derived and frozen here); returns the run's summary."""
    cfg = derive(cfg, log)
    trainer = Trainer(cfg, overrides, log)
    summary = trainer.run()
    trainer.log(format_outputs(summary, cfg))
    return summary


def format_outputs(summary: dict, cfg: DictConfig) -> str:
    """The lines that end a training run: where it wrote (the run folder, the best and the last
    checkpoint), so the next command can be typed without searching."""
    lines = [f"run folder: {shown_path(summary['run_dir'])}"]
    if summary.get("best_checkpoint"):
        key = f"{cfg.select.split}/{cfg.select.metric}"
        lines.append(f"best checkpoint ({cfg.select.split} {cfg.select.metric.upper()} {summary['best'][key]:.3f} "
                     f"at iteration {summary['best']['iteration']}): {shown_path(summary['best_checkpoint'])}")
    if summary.get("last_checkpoint"):
        lines.append(f"last checkpoint (iteration {summary['iterations']}): {shown_path(summary['last_checkpoint'])}")
    return "\n".join(lines)
