"""The one derivation step from a composed config to the frozen config a run uses.

Composition (Hydra, or :func:`compose` from a notebook) gives the raw tree; :func:`derive`
fills what depends on the machine and the data (device, data root and source, iteration and
batch defaults, run directory), checks the combinations, and returns a read-only copy. Nothing
reads a config before this step, and nothing writes one after it.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Sequence

from omegaconf import DictConfig, OmegaConf, open_dict

from fgr2r.errors import DataError
from fgr2r.paths import data_root, file_sha256
from fgr2r.train.datasets import derive_dataset

CONFIG_DIR = Path(__file__).resolve().parents[1] / "conf"


def compose(overrides: Sequence[str] = (), config_name: str = "train") -> DictConfig:
    """The composed (not yet derived) config, as ``python -m fgr2r.train OVERRIDES`` would see it."""
    from hydra import compose as hydra_compose
    from hydra import initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra

    if GlobalHydra.instance().is_initialized():
        GlobalHydra.instance().clear()
    with initialize_config_dir(config_dir=str(CONFIG_DIR), version_base="1.3"):
        return hydra_compose(config_name=config_name, overrides=list(overrides))


def real_data_present(root: Path) -> bool:
    return (root / "connectivity").is_dir() and (root / "R2R" / "R2R_train.json").exists()


def fused_adam(device: str) -> bool | None:
    """Fused Adam where torch has the kernel (CPU and CUDA); torch's default elsewhere."""
    import torch

    return True if torch.device(device).type in ("cpu", "cuda") else None


def resolve_device(name: str) -> str:
    import torch

    if name == "auto":
        return "cuda" if torch.cuda.is_available() else "cpu"
    if name.startswith("cuda") and not torch.cuda.is_available():
        raise ValueError(f"device={name} but no CUDA device is available; use device=cpu or device=auto")
    return name


def resolve_data(data: DictConfig, log=print) -> tuple[Path, str]:
    """``data.root`` / ``data.source`` (``auto | real | synthetic``) -> (data root, ``real`` or
    ``synthetic``); the synthetic world (``data.synthetic_seed``) is generated on first use.
    Shared by every derivation (the follower's, the speaker's)."""
    root = data_root(data.root).resolve()
    source = data.source
    if source not in ("auto", "real", "synthetic"):
        raise ValueError(f"data.source={source}; known: auto, real, synthetic")
    if source == "auto":
        source = "real" if real_data_present(root) else "synthetic"
    if source == "real":
        if not real_data_present(root):
            raise DataError("data.source=real but no R2R data here; get it with "
                            f"`python -m fgr2r.download --data-dir {root}`", file=str(root))
        log(f"data: the real R2R data in {root}")
        return root, source
    from fgr2r.data.synthetic import synthetic_data_root

    synthetic = synthetic_data_root(seed=int(data.synthetic_seed))
    log(f"data: the synthetic world in {synthetic} (no R2R data under {data_root(data.root)}; "
        "get it with `python -m fgr2r.download`)")
    return synthetic, source


def start_derivation(cfg: DictConfig, log=print) -> tuple[DictConfig, bool]:
    """The part every run's derivation shares -> (a copy of ``cfg``, fresh). Not derived yet
    (fresh): ``device``, ``data.root`` and ``data.source`` resolved, the rest still to fill.
    Derived already: the copy, read-only, to be returned as it is."""
    cfg = OmegaConf.create(OmegaConf.to_container(cfg, resolve=False))
    if OmegaConf.select(cfg, "_derived", default=False):
        OmegaConf.set_readonly(cfg, True)
        return cfg, False
    with open_dict(cfg):
        cfg.device = resolve_device(str(cfg.device))
        root, source = resolve_data(cfg.data, log)
        cfg.data.root, cfg.data.source = str(root), source
    return cfg, True


def finish_derivation(cfg: DictConfig) -> DictConfig:
    """Mark ``cfg`` derived and freeze it: configs are read-only after their one derivation."""
    with open_dict(cfg):
        cfg._derived = True
    OmegaConf.set_readonly(cfg, True)
    return cfg


def derive(cfg: DictConfig, log=print) -> DictConfig:
    """Fill the run-time values and freeze. ``log`` receives one line per decision worth knowing."""
    cfg, fresh = start_derivation(cfg, log)
    if not fresh:
        return cfg
    source = cfg.data.source
    with open_dict(cfg):
        derive_dataset(cfg, log)
        augment = OmegaConf.select(cfg, "augment.file", default=None)
        if augment is not None:
            cfg.augment.file = str(Path(augment).resolve())
        if cfg.iterations is None:
            cfg.iterations = int(cfg.agent.iterations if source == "real" else cfg.data.synthetic_iterations)
            if augment is not None:  # pre-training on train + augmented, then the agent's own schedule
                cfg.iterations += int(cfg.augment.pretrain_iterations)
        synthetic_lr = OmegaConf.select(cfg, "data.synthetic_lr", default=None)
        if source == "synthetic" and synthetic_lr is not None and "optimizer" in cfg.agent:
            log(f"synthetic world: agent.optimizer.lr={synthetic_lr} (data.synthetic_lr; null keeps the agent's "
                f"{cfg.agent.optimizer.lr})")
            cfg.agent.optimizer.lr = float(synthetic_lr)
        if cfg.batch_size is None:
            cfg.batch_size = int(cfg.agent.batch_size if source == "real" else cfg.data.synthetic_batch_size)
        if cfg.eval_every is None:
            cfg.eval_every = int(cfg.agent.eval_every) if source == "real" else max(1, cfg.iterations // 4)
        if cfg.run_dir is None:
            cfg.run_dir = str(Path("runs") / cfg.agent.name / f"subinstr_{cfg.subinstr}-seed{cfg.seed}")
        cfg.run_dir = str(Path(cfg.run_dir).resolve())
        if cfg.resume and cfg.subinstr and cfg.data.train_subinstr == "auto":
            pinned = pinned_train_subinstr(Path(cfg.run_dir))
            if pinned is not None:
                log(f"resume: training sub-instructions from the run's own file {pinned} (run.json; "
                    "data.train_subinstr=generated or a path overrides)")
                cfg.data.train_subinstr = pinned
        if cfg.select.split not in cfg.eval_splits:
            raise ValueError(f"select.split={cfg.select.split} is not among eval_splits={list(cfg.eval_splits)}")
        if cfg.select.metric not in ("pl", "ne", "osr", "sr", "spl", "ndtw", "sdtw", "cls"):
            raise ValueError(f"select.metric={cfg.select.metric}; known: sr, spl, ndtw, sdtw, cls, osr, ne, pl")
    return finish_derivation(cfg)


def pinned_train_subinstr(run_dir: Path) -> str | None:
    """The training sub-instruction file a run in ``run_dir`` trained on (its run.json), so that a
    resumed run keeps its data when the chunker, the aligner or the released files have changed
    since; None for a new run. The file must still be there, with the same content."""
    meta_path = run_dir / "run.json"
    if not meta_path.exists():
        return None
    try:
        meta = json.loads(meta_path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise DataError(f"is not valid JSON ({exc})", file=str(meta_path)) from None
    file = meta.get("train_subinstr_file")
    if file is None:
        return None
    if not Path(file).is_file():
        raise DataError(f"the run trained on {file}, which is gone; resume with data.train_subinstr=generated "
                        "(or a path) to continue on other sub-instructions", file=str(meta_path),
                        field="train_subinstr_file")
    expected = meta.get("train_subinstr_sha256")
    if expected is not None and file_sha256(file) != expected:
        raise DataError(f"{file} has changed since the run trained on it; resume with data.train_subinstr="
                        "generated (or a path) to continue on other sub-instructions", file=str(meta_path),
                        field="train_subinstr_sha256")
    return file


def world_info() -> tuple[int, int]:
    """(rank, world size) from torchrun's environment (0, 1 without it)."""
    return int(os.environ.get("RANK", 0)), int(os.environ.get("WORLD_SIZE", 1))
