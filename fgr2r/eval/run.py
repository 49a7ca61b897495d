"""Evaluating a checkpoint: rebuild its experiment, load its weights, roll out, write results."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path

from omegaconf import OmegaConf, open_dict
from omegaconf.errors import OmegaConfBaseException

from fgr2r.atomic import write_json
from fgr2r.devices import resolve_device
from fgr2r.errors import DataError
from fgr2r.eval.evaluate import EvalResult, evaluate
from fgr2r.eval.pragmatic import PragmaticOptions
from fgr2r.eval.score import write_submission
from fgr2r.eval.threshold import ThresholdSweepOptions, sweep_threshold
from fgr2r.run.checkpoint import load_checkpoint, load_weights
from fgr2r.run.experiment import Experiment, build_experiment
from fgr2r.text.tokenizer import Vocab


def load_experiment(ckpt_path: str | Path, splits: Sequence[str], data_root: str | None = None,
                    device: str = "auto", log: Callable = print, max_episodes: int | None = None,
                    eval_subinstr_dir: str | None = None, merge_single_viewpoint: bool = False) -> Experiment:
    """The experiment of a checkpoint, weights loaded, ready to evaluate ``splits`` (whole, or
    their first ``max_episodes``), with the sub-instructions of ``eval_subinstr_dir`` and the
    training rule's merge when asked (see :func:`fgr2r.run.experiment.load_eval_episodes`)."""
    if max_episodes is not None and (not isinstance(max_episodes, int) or max_episodes < 1):
        raise DataError(f"got {max_episodes}; expected an integer >= 1, or None for all", field="max_episodes")
    ckpt = load_checkpoint(ckpt_path, "cpu")
    words = ckpt.get("vocab")
    if not (isinstance(words, list) and words and all(isinstance(w, str) for w in words)):
        raise DataError("expected the vocabulary as a list of words", file=str(ckpt_path), field="vocab")
    if not isinstance(ckpt["config"], dict):
        raise DataError("expected the run's config as a mapping", file=str(ckpt_path), field="config")
    try:  # the run's config as saved: a key it lacks is the file's fault, not a bug
        cfg = OmegaConf.create(ckpt["config"])
        OmegaConf.set_readonly(cfg, False)
        with open_dict(cfg):
            cfg.device = resolve_device(device)
            cfg.eval_splits = list(splits)
            cfg.data.max_eval_episodes = max_episodes
            cfg.data.eval_subinstr_dir = None if eval_subinstr_dir is None else str(eval_subinstr_dir)
            cfg.data.merge_eval_single_viewpoint = bool(merge_single_viewpoint)
            if OmegaConf.select(cfg, "dataset.eval_subset", default=None) is not None:
                cfg.dataset.eval_subset = None  # R4R's training-time subset: a checkpoint is evaluated on the whole split
            if data_root is not None:
                cfg.data.root = str(data_root)
        OmegaConf.set_readonly(cfg, True)
        specials = tuple(w for w in words if w.startswith("<") and w.endswith(">"))
        exp = build_experiment(cfg, vocab=Vocab(list(words), specials), log=log, with_train=False)
    except OmegaConfBaseException as exc:
        key = getattr(exc, "full_key", None) or "?"
        raise DataError(f"the run's config lacks or mistypes {key} ({type(exc).__name__})", file=str(ckpt_path),
                        field=f"config.{key}") from None
    except DataError as exc:  # a setting of the saved config refused (e.g. another backbone's option): the file's fault
        if exc.file is not None or exc.field is None:
            raise
        raise DataError(str(exc).split(": ", 1)[1], file=str(ckpt_path), field=f"config.{exc.field}") from None
    load_weights(exp.agent, ckpt["model"], ckpt_path)
    iteration = ckpt.get("iteration")
    exp.checkpoint_iteration = iteration if isinstance(iteration, int) else None
    return exp


def evaluation_dir(ckpt_path: str | Path, out_dir: str | Path | None = None, oracle_shift: bool = False,
                   shift_threshold: float | None = None, pragmatic: PragmaticOptions | None = None,
                   module_options: dict | None = None, eval_subinstr_dir: str | None = None,
                   merge_single_viewpoint: bool = False,
                   threshold_sweep: ThresholdSweepOptions | None = None, *, feedback: str = "argmax",
                   max_episodes: int | None = None) -> Path:
    """Where :func:`evaluate_checkpoint` writes: ``out_dir``, else ``<run>/eval/<checkpoint name>``
    for a run's checkpoint (``<run>/checkpoints/<name>.pt``) and ``<folder>/eval/<file name>``
    for a file anywhere else (an exported model), so that two models of one file name in two
    folders never share an evaluation folder; with the settings that change the rollout in the
    name, and ``_first<N>`` for an evaluation of the first ``max_episodes`` only (so that a quick
    look never replaces the whole split's files)."""
    ckpt_path = Path(ckpt_path)
    if out_dir is not None:
        return Path(out_dir)
    options = {k: v for k, v in (module_options or {}).items() if v is not None and k != "threshold"}
    in_run = ckpt_path.parent.name == "checkpoints"
    base = ckpt_path.parent.parent if in_run else ckpt_path.parent
    # model.pt and model.pth of one folder are two files: only the usual suffix is left out
    stem = ckpt_path.stem if ckpt_path.suffix == ".pt" else ckpt_path.name.replace(".", "_")
    name = stem + ("_oracle_shift" if oracle_shift else "") + \
        (f"_threshold{shift_threshold:g}" if shift_threshold is not None else "") + \
        "".join(f"_{k}-{v}" for k, v in sorted(options.items())) + \
        (f"_subinstr-{Path(eval_subinstr_dir).name}" if eval_subinstr_dir else "") + \
        ("_merged" if merge_single_viewpoint else "") + \
        (threshold_sweep.folder_suffix() if threshold_sweep is not None else "") + \
        (pragmatic.folder_suffix() if pragmatic is not None else "") + \
        (f"_feedback-{feedback}" if feedback != "argmax" else "") + \
        (f"_first{max_episodes}" if max_episodes is not None else "")
    return base / "eval" / name


def evaluate_checkpoint(ckpt_path: str | Path, splits: Sequence[str], data_root: str | None = None,
                        device: str = "auto", out_dir: str | Path | None = None, batch_size: int = 64,
                        feedback: str = "argmax", progress: bool = False, log: Callable = print,
                        max_episodes: int | None = None, oracle_shift: bool = False,
                        shift_threshold: float | None = None,
                        pragmatic: PragmaticOptions | None = None, module_options: dict | None = None,
                        eval_subinstr_dir: str | None = None,
                        merge_single_viewpoint: bool = False,
                        threshold_sweep: ThresholdSweepOptions | None = None) -> dict[str, EvalResult]:
    """Evaluate and write, per split, ``trajectories_<split>.json`` (leaderboard format),
    ``metrics_<split>.json`` and ``steps_<split>.json``, and ``checkpoint.json`` (the checkpoint's
    path and training iteration); the test split writes
    ``submission_test.json`` instead of metrics. ``oracle_shift`` moves the pointer on the
    ground-truth shifts; ``shift_threshold`` replaces the trained p_shift threshold (both for
    agents with the module; the default output folder names them), as ``module_options`` replaces
    other ``subinstr_module`` options (``calibration``, ``min_steps``); ``eval_subinstr_dir`` and
    ``merge_single_viewpoint`` change the validation sub-instructions. ``threshold_sweep``
    (:class:`~fgr2r.eval.threshold.ThresholdSweepOptions`) first chooses the threshold on its own
    split and evaluates ``splits`` with it, writing ``threshold_sweep.json`` too. ``pragmatic``
    (:class:`~fgr2r.eval.pragmatic.PragmaticOptions`) replaces the rollout with pragmatic
    inference, writing ``pragmatic_<split>.json`` too."""
    ckpt_path = Path(ckpt_path)
    if pragmatic is not None and oracle_shift:
        raise ValueError("oracle_shift does not apply to pragmatic inference (its routes follow predicted shifts)")
    if threshold_sweep is not None and (oracle_shift or shift_threshold is not None or pragmatic is not None):
        raise ValueError("threshold_sweep chooses the threshold itself: not with shift_threshold, oracle_shift "
                         "or pragmatic inference")
    module_options = {k: v for k, v in (module_options or {}).items() if v is not None}
    if shift_threshold is not None:
        module_options["threshold"] = float(shift_threshold)
    loaded = list(splits) if threshold_sweep is None or threshold_sweep.split in splits \
        else [*splits, threshold_sweep.split]
    exp = load_experiment(ckpt_path, loaded, data_root, device, log, max_episodes, eval_subinstr_dir,
                          merge_single_viewpoint)
    if (oracle_shift or module_options or eval_subinstr_dir or merge_single_viewpoint or threshold_sweep) \
            and exp.agent.subinstr is None:
        raise ValueError("oracle_shift, shift_threshold, threshold_sweep, calibration, min_steps, eval_subinstr_dir "
                         "and merge_single_viewpoint need an agent with the sub-instruction module")
    if module_options:
        import dataclasses

        exp.agent.subinstr.cfg = dataclasses.replace(exp.agent.subinstr.cfg, **module_options)
    out = evaluation_dir(ckpt_path, out_dir, oracle_shift, shift_threshold, pragmatic, module_options,
                         eval_subinstr_dir, merge_single_viewpoint, threshold_sweep, feedback=feedback,
                         max_episodes=max_episodes)
    env = exp.make_env()
    if threshold_sweep is not None:
        sweep = sweep_threshold(exp.agent, env, exp.eval_items[threshold_sweep.split], exp.features, threshold_sweep,
                                batch_size, feedback, progress, log)
        out.mkdir(parents=True, exist_ok=True)
        write_json(out / "threshold_sweep.json", sweep.as_dict())
        log(f"threshold {sweep.chosen:g}: the best {sweep.metric} on {sweep.split}")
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
    if results:  # which checkpoint the folder's files evaluated, for the results table
        out.mkdir(parents=True, exist_ok=True)
        write_json(out / "checkpoint.json", {"checkpoint": str(ckpt_path), "iteration": exp.checkpoint_iteration})
    return results
