"""The notebook API: everything the command line does, from Python, without Hydra's CLI.

>>> from fgr2r import api
>>> cfg = api.compose(["agent=selfmonitor", "subinstr=true", "iterations=200"])
>>> summary = api.train(cfg)                       # same as python -m fgr2r.train ...
>>> exp = api.build(cfg, ckpt=summary["best_checkpoint"])  # graph, features, the trained agent, episodes
>>> result = api.evaluate(exp, "val_unseen")       # metrics, trajectories, shift records
>>> result.metrics["sr"], result.shift["f1"]
>>> results = api.evaluate_checkpoint(summary["best_checkpoint"], ["val_unseen"])
>>> speaker = api.load_pragmatic_speaker("SPEAKER_RUN/checkpoints/best_val_unseen_bleu.pt", exp.vocab, exp.features)
>>> prag = api.evaluate_pragmatic(exp.agent, exp.make_env(), exp.eval_items["val_unseen"], exp.features,
...                               "val_unseen", speaker, api.PragmaticConfig(beam=40, weight=0.95))
>>> prag.result.metrics["sr"], prag.candidates["4332_0"][prag.chosen["4332_0"]]    # pragmatic inference
>>> ev = api.load_evaluation(summary["run_dir"], "val_unseen")                         # saved files
>>> api.shift_confusion(ev.steps)                  # Table 3's row
>>> fig = api.plot_episode(exp.graph, episode, trajectory, steps)                    # Figure 3
>>> speaker = api.load_speaker("SPEAKER_RUN/checkpoints/best_val_unseen_bleu.pt").speaker
>>> api.export_checkpoint(summary["best_checkpoint"], "model.pt")                       # weights + config, to share
"""

from __future__ import annotations

import os
from typing import Callable, Sequence

from omegaconf import DictConfig

from fgr2r.errors import DataError
from fgr2r.eval.analysis import (
    cluster_sub_instructions,
    load_evaluation,
    shift_confusion,
    trace,
)
from fgr2r.eval.evaluate import EvalResult
from fgr2r.eval.evaluate import evaluate as _evaluate
from fgr2r.eval.pragmatic import (
    PragmaticConfig,
    evaluate_pragmatic,
    load_pragmatic_speaker,
    search_routes,
)
from fgr2r.eval.run import evaluate_checkpoint, load_experiment
from fgr2r.run.checkpoint import export_checkpoint, load_checkpoint
from fgr2r.run.config import compose, derive
from fgr2r.run.experiment import Experiment, build_experiment
from fgr2r.run.speaker_io import load_speaker
from fgr2r.train.speaker import train_speaker
from fgr2r.train.trainer import train
from fgr2r.viz.trajectory import plot_episode

__all__ = ["compose", "derive", "build", "train", "evaluate", "evaluate_checkpoint", "load_experiment", "Experiment",
           "load_evaluation", "shift_confusion", "trace", "cluster_sub_instructions", "plot_episode",
           "load_speaker", "train_speaker", "PragmaticConfig", "evaluate_pragmatic", "load_pragmatic_speaker",
           "search_routes", "export_checkpoint"]


def build(cfg: DictConfig, log: Callable = print, ckpt: str | os.PathLike | None = None) -> Experiment:
    """Derive ``cfg`` (if not yet) and build its experiment. Its agent is untrained, or with
    ``ckpt`` (a checkpoint of a run of this config, e.g. ``api.train(cfg)["best_checkpoint"]``)
    has that checkpoint's weights."""
    exp = build_experiment(derive(cfg, log), log=log)
    if ckpt is not None:
        state = load_checkpoint(ckpt, exp.cfg.device)
        if list(state.get("vocab", [])) != list(exp.vocab.words):
            raise DataError("the checkpoint's vocabulary is not this config's (another data root or "
                            "split?); load it with api.load_experiment(ckpt, splits)", file=str(ckpt), field="vocab")
        try:
            exp.agent.load_state_dict(state["model"])
        except RuntimeError as exc:  # another agent, module or size
            raise DataError(f"the checkpoint's weights do not fit this config's agent ({str(exc).splitlines()[0]}); "
                            "load it with api.load_experiment(ckpt, splits)", file=str(ckpt), field="model") from None
    return exp


def evaluate(exp: Experiment, split: str, feedback: str = "argmax", batch_size: int = 64) -> EvalResult:
    """Evaluate the experiment's agent on one of its ``eval_splits``."""
    if split not in exp.eval_items:
        raise ValueError(f"split {split} was not built; the experiment has {', '.join(exp.eval_items)} "
                         "(set eval_splits in the config)")
    return _evaluate(exp.agent, exp.make_env(), exp.eval_items[split], exp.features, split, batch_size, feedback)


def splits_of(exp: Experiment) -> Sequence[str]:
    return list(exp.eval_items)
