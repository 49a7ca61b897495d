"""What a run records about itself in ``run.json``: overrides, git commit, library versions, seed
and command line."""

from __future__ import annotations

import platform
import subprocess
import sys
from pathlib import Path

import numpy as np
import torch
from omegaconf import DictConfig


def git_sha() -> str | None:
    """The library's git commit (None outside a git checkout)."""
    try:
        return subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True,
                              cwd=Path(__file__).parent, timeout=5).stdout.strip() or None
    except (OSError, subprocess.TimeoutExpired):
        return None


def describe_run(cfg: DictConfig, overrides: list[str]) -> dict:
    """What a reader needs to trust a run: config, overrides, git SHA, library versions, seed."""
    sha = git_sha()
    import hydra
    import networkx

    return {"overrides": overrides, "git_sha": sha, "seed": cfg.seed, "python": platform.python_version(),
            "torch": torch.__version__, "numpy": np.__version__, "hydra": hydra.__version__,
            "networkx": networkx.__version__, "command": " ".join(sys.argv)}
