"""Shared fixtures: the real data (``../shared/data`` or ``$FGR2R_DATA``) and tiny synthetic worlds.

Tests marked ``realdata`` read the real data. Where it is missing they are skipped on a
developer's machine, and fail under CI (``CI=true``), where the data must be present. Tests
marked ``cuda`` need a CUDA device and are skipped without one.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


def pytest_collection_modifyitems(config, items):
    """Tests marked ``cuda`` are skipped, with the reason, where torch sees no CUDA device."""
    cuda_tests = [item for item in items if item.get_closest_marker("cuda") is not None]
    if not cuda_tests:
        return
    import torch

    if torch.cuda.is_available():
        return
    skip = pytest.mark.skip(reason="needs a CUDA device: torch.cuda.is_available() is False "
                                   "(scripts/gpu_check.sh runs these on a GPU machine)")
    for item in cuda_tests:
        item.add_marker(skip)


def real_data_root() -> Path:
    env = os.environ.get("FGR2R_DATA")
    return Path(env) if env else REPO.parent / "shared" / "data"


@pytest.fixture(scope="module", autouse=True)
def _module_cache(tmp_path_factory):
    """The same isolated cache for module-scoped fixtures, which run before the per-test one."""
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("FGR2R_CACHE", str(tmp_path_factory.getbasetemp() / "cache"))
        yield


@pytest.fixture(autouse=True)
def _isolated_cache(tmp_path_factory, monkeypatch):
    # Caches of one test never leak into another, nor into the user's ~/.cache.
    monkeypatch.setenv("FGR2R_CACHE", str(tmp_path_factory.getbasetemp() / "cache"))


@pytest.fixture(scope="session")
def real_root() -> Path:
    root = real_data_root()
    if not (root / "connectivity").is_dir():
        if os.environ.get("CI"):
            pytest.fail(f"real data missing at {root} (set FGR2R_DATA)")
        pytest.skip(f"real data missing at {root}")
    return root


@pytest.fixture(scope="session")
def real_graph(real_root, tmp_path_factory):
    from fgr2r.data.graph import NavGraph

    os.environ.setdefault("FGR2R_CACHE", str(tmp_path_factory.getbasetemp() / "cache"))
    return NavGraph.load(real_root)


@pytest.fixture(scope="session")
def val_unseen(real_root, real_graph):
    from fgr2r.data.episodes import load_r2r

    return load_r2r("val_unseen", real_root, real_graph)
