"""Checkpoints: one file with model, optimiser, iteration, RNG states and the config as plain
types; written atomically; read with ``torch.load(weights_only=True)``."""

from __future__ import annotations

import os
import random
from pathlib import Path
from typing import Any

import numpy as np
import torch

from fgr2r.errors import DataError

FORMAT = 1


def rng_state(np_rng: np.random.Generator, sample_gen: torch.Generator) -> dict[str, Any]:
    """Python, numpy (the run's Generator), torch CPU (and CUDA) and the sampling generator."""
    state = {"python": _py_state(random.getstate()), "numpy": np_rng.bit_generator.state,
             "torch": torch.get_rng_state(), "sample": sample_gen.get_state()}
    if torch.cuda.is_available():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def set_rng_state(state: dict[str, Any], np_rng: np.random.Generator, sample_gen: torch.Generator) -> None:
    version, internal, gauss = state["python"]
    random.setstate((version, tuple(internal), gauss))
    np_rng.bit_generator.state = state["numpy"]
    torch.set_rng_state(state["torch"])
    sample_gen.set_state(state["sample"])
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])


def _py_state(state):
    version, internal, gauss = state
    return [version, list(internal), gauss]


def save_checkpoint(path: str | os.PathLike, **payload) -> Path:
    """Write ``payload`` (plain types and tensors) to ``path`` atomically."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(f".tmp{os.getpid()}")
    torch.save({"format": FORMAT, **payload}, tmp)
    os.replace(tmp, path)
    return path


def load_checkpoint(path: str | os.PathLike, map_location: str | torch.device = "cpu") -> dict[str, Any]:
    """Read a checkpoint (``weights_only=True``); a missing, truncated or foreign file is one clear error."""
    path = Path(path)
    if not path.exists():
        raise DataError("no such checkpoint", file=str(path))
    try:
        ckpt = torch.load(path, map_location=map_location, weights_only=True)
    except Exception as exc:  # torch raises many types for a damaged file
        raise DataError(f"not a readable checkpoint ({type(exc).__name__}: {str(exc).splitlines()[0][:200]})",
                        file=str(path)) from None
    for key in ("format", "model", "config"):
        if not isinstance(ckpt, dict) or key not in ckpt:
            raise DataError("not an fgr2r checkpoint", file=str(path), field=key)
    return ckpt
