"""Evaluating a checkpoint: rebuild its experiment, load its weights, roll out, write results."""

from __future__ import annotations

from pathlib import Path
from typing import Callable, Sequence

from omegaconf import OmegaConf, open_dict

from fgr2r.eval.evaluate import EvalResult, evaluate
from fgr2r.eval.pragmatic import PragmaticOptions
from fgr2r.eval.score import write_submission
from fgr2r.text.tokenizer import Vocab
from fgr2r.train.checkpoint import load_checkpoint
from fgr2r.train.config import resolve_device
from fgr2r.train.experiment import Experiment, build_experiment


def load_experiment(ckpt_path: str | Path, splits: Sequence[str], data_root: str | None = None,
                    device: str = "auto", log: Callable = print, max_episodes: int | None = None) -> Experiment:
    """The experiment of a checkpoint, weights loaded, ready to evaluate ``splits`` (whole, or
    their first ``max_episodes``)."""
    ckpt = load_checkpoint(ckpt_path, "cpu")
    cfg = OmegaConf.create(ckpt["config"])
    OmegaConf.set_readonly(cfg, False)
    with open_dict(cfg):
        cfg.device = resolve_device(device)
        cfg.eval_splits = list(splits)
        cfg.data.max_eval_episodes = max_episodes
        if OmegaConf.select(cfg, "dataset.eval_subset", default=None) is not None:
            cfg.dataset.eval_subset = None  # R4R's training-time subset: a checkpoint is evaluated on the whole split
        if data_root is not None:
            cfg.data.root = str(data_root)
    OmegaConf.set_readonly(cfg, True)
    specials = tuple(w for w in ckpt["vocab"] if w.startswith("<") and w.endswith(">"))
    exp = build_experiment(cfg, vocab=Vocab(list(ckpt["vocab"]), specials), log=log, with_train=False)
    exp.agent.load_state_dict(ckpt["model"])
    return exp


def evaluate_checkpoint(ckpt_path: str | Path, splits: Sequence[str], data_root: str | None = None,
                        device: str = "auto", out_dir: str | Path | None = None, batch_size: int = 64,
                        feedback: str = "argmax", progress: bool = False, log: Callable = print,
                        max_episodes: int | None = None, oracle_shift: bool = False,
                        shift_threshold: float | None = None,
                        pragmatic: PragmaticOptions | None = None) -> dict[str, EvalResult]:
    """Evaluate and write, per split, ``trajectories_<split>.json`` (leaderboard format),
    ``metrics_<split>.json`` and ``steps_<split>.json``; the test split writes
    ``submission_test.json`` instead of metrics. ``oracle_shift`` moves the pointer on the
    ground-truth shifts; ``shift_threshold`` replaces the trained p_shift threshold (both for
    agents with the module; the default output folder names them). ``pragmatic``
    (:class:`~fgr2r.eval.pragmatic.PragmaticOptions`) replaces the rollout with pragmatic
    inference, writing ``pragmatic_<split>.json`` too."""
    ckpt_path = Path(ckpt_path)
    if pragmatic is not None and oracle_shift:
        raise ValueError("oracle_shift does not apply to pragmatic inference (its routes follow predicted shifts)")
    exp = load_experiment(ckpt_path, splits, data_root, device, log, max_episodes)
    if (oracle_shift or shift_threshold is not None) and exp.agent.subinstr is None:
        raise ValueError("oracle_shift and shift_threshold need an agent with the sub-instruction module")
    if shift_threshold is not None:
        import dataclasses

        exp.agent.subinstr.cfg = dataclasses.replace(exp.agent.subinstr.cfg, threshold=float(shift_threshold))
    name = ckpt_path.stem + ("_oracle_shift" if oracle_shift else "") + \
        (f"_threshold{shift_threshold:g}" if shift_threshold is not None else "") + \
        (pragmatic.folder_suffix() if pragmatic is not None else "")
    out = Path(out_dir) if out_dir is not None else ckpt_path.parent.parent / "eval" / name
    env = exp.make_env()
    speaker = pragmatic.load(exp) if pragmatic is not None else None
    results = {}
    for split in splits:
        if pragmatic is not None:
            result = pragmatic.run(exp, env, split, speaker, out, progress)
        else:
            result = evaluate(exp.agent, env, exp.eval_items[split], exp.features, split, batch_size, feedback,
                              progress=progress, oracle_shift=oracle_shift)
            result.save(out)
        if split == "test":
            episodes = [it.episode for it in exp.eval_items[split]]
            write_submission(out / "submission_test.json", exp.graph, episodes, result.trajectories)
        results[split] = result
    return results
