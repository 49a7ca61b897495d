"""Helpers shared by the benchmarks: the data root, the machine description, the JSON line."""

from __future__ import annotations

import json
import os
import platform
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def real_data_root(arg: str | None = None) -> Path:
    if arg:
        return Path(arg)
    env = os.environ.get("FGR2R_DATA")
    return Path(env) if env else REPO.parent / "shared" / "data"


def machine() -> str:
    return f"{platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}"


def emit(figures: dict) -> None:
    """The last line of every benchmark: one JSON object."""
    figures.setdefault("machine", machine())
    print(json.dumps(figures))
