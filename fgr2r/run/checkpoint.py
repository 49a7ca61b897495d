"""Checkpoints: one file with model, optimiser, iteration, RNG states and the config as plain
types; written atomically; read with ``torch.load(weights_only=True)``. :func:`export_checkpoint`
writes the weights-plus-config bundle of one, for release."""

from __future__ import annotations

import os
import pickle
import random
from pathlib import Path
from typing import Any

import numpy as np
import torch
from omegaconf import OmegaConf

from fgr2r.atomic import atomic_path, check_not_input
from fgr2r.errors import DataError, read_json
from fgr2r.run.logger import read_metrics

FORMAT = 1


def rng_state(np_rng: np.random.Generator, sample_gen: torch.Generator,
              host_gen: torch.Generator | None = None) -> dict[str, Any]:
    """Python, numpy (the run's Generator), torch CPU (and CUDA), the sampling generator and the
    host generator when it is another one than the sampling generator."""
    state = {"python": _py_state(random.getstate()), "numpy": np_rng.bit_generator.state,
             "torch": torch.get_rng_state(), "sample": sample_gen.get_state()}
    if host_gen is not None and host_gen is not sample_gen:
        state["host"] = host_gen.get_state()
    if torch.cuda.is_available():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def set_rng_state(state: dict[str, Any], np_rng: np.random.Generator, sample_gen: torch.Generator,
                  host_gen: torch.Generator | None = None) -> None:
    version, internal, gauss = state["python"]
    random.setstate((version, tuple(internal), gauss))
    np_rng.bit_generator.state = state["numpy"]
    torch.set_rng_state(state["torch"])
    sample_gen.set_state(state["sample"])
    if "host" in state and host_gen is not None and host_gen is not sample_gen:
        host_gen.set_state(state["host"])
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])


def _py_state(state):
    version, internal, gauss = state
    return [version, list(internal), gauss]


def save_checkpoint(path: str | os.PathLike, **payload) -> Path:
    """Write ``payload`` (plain types and tensors) to ``path`` atomically."""
    with atomic_path(path) as tmp:
        torch.save({"format": FORMAT, **payload}, tmp)
    return Path(path)


def load_checkpoint(path: str | os.PathLike, map_location: str | torch.device = "cpu") -> dict[str, Any]:
    """Read a checkpoint (``weights_only=True``); a missing, truncated or foreign file is one clear error."""
    path = Path(path)
    if not path.exists():
        raise DataError("no such checkpoint", file=str(path))
    if path.is_dir():
        raise DataError("is a directory, not a checkpoint file", file=str(path))
    if path.stat().st_size == 0:
        raise DataError("is empty (0 bytes), not a checkpoint", file=str(path))
    try:
        ckpt = torch.load(path, map_location=map_location, weights_only=True)
    except Exception as exc:  # torch raises many types for a damaged file
        # torch's own message can suggest the unsafe load (weights_only=False): never shown
        if isinstance(exc, pickle.UnpicklingError) and "global" in str(exc).lower():
            raise DataError("holds Python objects beyond tensors and plain types, so it is not an fgr2r "
                            "checkpoint; only safe loads (weights_only=True) are done", file=str(path)) from None
        raise DataError(f"not a readable checkpoint: truncated or not a torch file ({type(exc).__name__})",
                        file=str(path)) from None
    for key in ("format", "model", "config"):
        if not isinstance(ckpt, dict) or key not in ckpt:
            raise DataError("not an fgr2r checkpoint", file=str(path), field=key)
    if isinstance(ckpt["model"], dict):
        check_finite_weights(ckpt["model"], path)
    return ckpt


def check_finite_weights(state: dict, path: str | os.PathLike) -> None:
    """Refuse weights with a NaN or infinite value (a diverged run's): one :class:`DataError`
    naming the file, the key and the first bad index, so that no evaluation of them is written."""
    for key, value in state.items():
        if not isinstance(value, torch.Tensor) or not value.is_floating_point():
            continue
        bad = ~torch.isfinite(value)
        if bool(bad.any()):
            at = tuple(int(i) for i in torch.nonzero(bad)[0].tolist())
            raise DataError(f"holds {value[at].item()} at {at} (weights must be finite; the run diverged?)",
                            file=str(path), field=f"model.{key}")


def load_weights(module: torch.nn.Module, state: Any, path: str | os.PathLike) -> None:
    """``module.load_state_dict(state)``; weights that do not fit (another agent, a run with or
    without the sub-instruction module, other sizes) or that are not finite are one
    :class:`DataError` saying which (nothing is loaded then)."""
    if not isinstance(state, dict):
        raise DataError("expected the model's weights as a mapping", file=str(path), field="model")
    own = module.state_dict()
    # buffers added after checkpoints were written (a module's ``optional_buffers``) load with their defaults
    optional = {f"{name}.{b}" if name else b for name, m in module.named_modules()
                for b in getattr(m, "optional_buffers", ())}
    missing, unexpected = sorted(set(own) - set(state) - optional), sorted(set(state) - set(own))
    if missing or unexpected:
        if all(".subinstr." in f".{k}" for k in missing + unexpected):
            message = ("the checkpoint has the sub-instruction module (subinstr=true), this model has not"
                       if unexpected else "the checkpoint has no sub-instruction module (subinstr=false), this model has")
        else:
            def some(keys):
                return ", ".join(keys[:3]) + (" ..." if len(keys) > 3 else "")
            message = "the weights are not this model's (another agent?): " + "; ".join(
                [f"missing {some(missing)}"] * bool(missing) + [f"unexpected {some(unexpected)}"] * bool(unexpected))
        raise DataError(message, file=str(path), field="model")
    for key, value in own.items():
        if key not in state:
            continue  # an optional buffer: its module's _load_from_state_dict fills it
        theirs = state[key]
        if not isinstance(theirs, torch.Tensor) or theirs.shape != value.shape:
            shape = tuple(theirs.shape) if isinstance(theirs, torch.Tensor) else type(theirs).__name__
            raise DataError(f"the weights have other sizes than this model ({key}: {shape} in the checkpoint, "
                            f"{tuple(value.shape)} here)", file=str(path), field="model")
    check_finite_weights(state, path)
    module.load_state_dict(state)


def check_same_run(ckpt: dict[str, Any], cfg, path: str | os.PathLike) -> None:
    """A checkpoint to resume must be of the same agent, with the same ``subinstr``, as the run."""
    saved = ckpt.get("config") if isinstance(ckpt.get("config"), dict) else {}
    agent = (saved.get("agent") or {}).get("name") if isinstance(saved.get("agent"), dict) else None
    if agent != cfg.agent.name or saved.get("subinstr") != cfg.subinstr:
        raise DataError(f"is a checkpoint of agent={agent} subinstr={saved.get('subinstr')}, this run is "
                        f"agent={cfg.agent.name} subinstr={cfg.subinstr}; resume with the run's own settings "
                        "or start in another run_dir", file=str(path), field="config")
    theirs, ours = _dataset_of(saved), _dataset_of(OmegaConf.to_container(cfg, resolve=False))
    if theirs != ours:
        show = lambda d: " ".join(f"dataset.{k}={v}" for k, v in d.items())  # noqa: E731
        raise DataError(f"is a checkpoint of {show(theirs)}, this run is {show(ours)}; resume with the run's "
                        "own dataset or start in another run_dir", file=str(path), field="config.dataset")


# What only places or shows a run, never what it computes: these may differ on resume
# (checkpoint_every only says when last.pt is kept). iterations may too (a run is continued for
# longer); data.train_subinstr is pinned by run.json's own file and sha256
# (fgr2r.run.config.pinned_train_subinstr), so "auto" and the pinned path are one.
RESUME_FREE = ("run_dir", "resume", "device", "threads", "data.root", "progress", "tensorboard", "tb_pictures",
               "log_every", "keep_freed_memory", "deterministic", "iterations", "data.train_subinstr", "_derived",
               "hydra", "checkpoint_every")


def _settings(tree, key: str = "") -> dict[str, Any]:
    """Dotted key -> value of a plain config tree (a list is one value)."""
    if not isinstance(tree, dict):
        return {key: tree}
    out: dict[str, Any] = {}
    for k, v in tree.items():
        out.update(_settings(v, f"{key}.{k}" if key else str(k)))
    return out


def config_differences(saved: dict, cfg) -> list[tuple[str, Any, Any]]:
    """(key, the run's value, this run's value) of every setting that differs between the run's
    saved config and ``cfg``, less :data:`RESUME_FREE`. A key one side lacks (a setting added or
    removed by another version of the library) is not a difference."""
    ours = _settings(cfg if isinstance(cfg, dict) else OmegaConf.to_container(cfg, resolve=False))
    theirs = _settings(saved)

    def free(key: str) -> bool:
        return any(key == k or key.startswith(k + ".") for k in RESUME_FREE)

    return [(k, theirs[k], ours[k]) for k in sorted(set(ours) & set(theirs)) if not free(k) and theirs[k] != ours[k]]


def check_same_config(saved: dict, cfg, path: str | os.PathLike) -> None:
    """``resume=true`` continues a run as it was configured: any setting that differs from the
    run's own config (``path``, its ``config.yaml``), less what only places a run
    (:data:`RESUME_FREE`), is one :class:`DataError` naming each key with both values."""
    diff = config_differences(saved, cfg)
    if diff:
        def show(v):
            return "null" if v is None else str(v).lower() if isinstance(v, bool) else str(v)
        listed = ", ".join(f"{k}={show(a)} (the run) vs {show(b)} (now)" for k, a, b in diff)
        raise DataError(f"resume continues the run as it was configured, and {len(diff)} setting(s) differ: {listed}; "
                        "resume without them, or start a new run (another run_dir; init_from=CHECKPOINT starts "
                        "from its weights)", file=str(path), field=diff[0][0])


def _dataset_of(config: dict) -> dict[str, str]:
    """The dataset a run trains on: its name (r2r for checkpoints from before the dataset group)
    and, for FGR4R, the connector rule."""
    group = config.get("dataset") if isinstance(config.get("dataset"), dict) else {}
    found = {"name": str(group.get("name", "r2r"))}
    if found["name"] == "r4r" and config.get("subinstr"):
        found["rule"] = str(group.get("rule", "paper"))
    return found


# What a checkpoint holds only to resume training; an exported model leaves it out.
TRAINING_STATE = ("optimizer", "sampler", "pretrain_sampler", "rng")


def export_checkpoint(src: str | os.PathLike, dst: str | os.PathLike) -> Path:
    """Write the weights-plus-config bundle of a follower or speaker checkpoint, for release.

    ``dst`` keeps everything evaluation and ``load_speaker`` read (weights, config, vocabulary,
    sizes) and drops the training state (:data:`TRAINING_STATE`: optimiser moments, sampler and
    RNG states, about two thirds of an Adam checkpoint). It adds ``exported``: the source file,
    its iteration, the selection it won (``best``), the run's evaluation at that iteration (from
    ``metrics.jsonl`` beside the checkpoints, when there) and the run's git SHA (``run.json``).
    An exported model evaluates as its source does; it cannot resume training.
    """
    src, dst = Path(src), Path(dst)
    check_not_input(dst, [src])  # the source itself, through a symlink or a hard link included
    ckpt = load_checkpoint(src)
    run_dir = src.resolve().parent.parent  # <run>/checkpoints/<name>.pt
    iteration = ckpt.get("iteration")
    evaluation: dict[str, Any] = {}
    metrics_file = run_dir / "metrics.jsonl"
    if metrics_file.is_file() and iteration is not None:
        for row in read_metrics(metrics_file):
            if row.get("iteration") == iteration and any("/" in k and not k.startswith(("train/", "perf/")) for k in row):
                evaluation = {k: v for k, v in row.items() if k != "iteration"}
    run_info = run_dir / "run.json"
    git_sha = None
    if run_info.is_file():
        meta = read_json(run_info)
        if not isinstance(meta, dict):
            raise DataError("expected a JSON object (the run's record)", file=str(run_info))
        git_sha = meta.get("git_sha")
    payload = {k: v for k, v in ckpt.items() if k not in TRAINING_STATE and k != "format"}
    payload["exported"] = {"source": str(src), "iteration": iteration, "selection": ckpt.get("best"),
                           "evaluation": evaluation, "git_sha": git_sha}
    return save_checkpoint(dst, **payload)
