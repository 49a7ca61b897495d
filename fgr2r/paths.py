"""Where the data lives: one parameter, with the environment variable ``FGR2R_DATA`` as override.

Layout under the data root (see ``data/README.md``)::

    connectivity/<scan>_connectivity.json   Matterport3D navigation graphs (+ scans.txt)
    R2R/R2R_<split>.json                    Room-to-Room
    FGR2R/FGR2R_<split>.json                Fine-Grained R2R (sub-instructions, sub-paths)
    R4R/R4R_<split>.json                    written by ``python -m fgr2r.r4r``
    objects/<scan>_objects.json             per-view object annotations (REVERIE BBox)
    features/                               feature stores (``python -m fgr2r.features``)

Derived arrays (shortest paths) are cached under :func:`cache_dir`, outside the data root.
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

DATA_ENV = "FGR2R_DATA"
CACHE_ENV = "FGR2R_CACHE"
DEFAULT_DATA_ROOT = "data"


def data_root(path: str | os.PathLike | None = None) -> Path:
    """The data root: ``path`` if given, else ``$FGR2R_DATA``, else ``./data``."""
    if path is not None:
        return Path(path)
    return Path(os.environ.get(DATA_ENV, DEFAULT_DATA_ROOT))


def cache_dir(root: str | os.PathLike | None = None) -> Path:
    """Directory for derived, regenerable arrays (shortest paths, generated files).

    ``$FGR2R_CACHE`` if set, else ``$XDG_CACHE_HOME/fgr2r`` (``~/.cache/fgr2r``). It is never
    inside the data root: the data may be a shared, read-only copy (and root ignores the
    read-only bits, so "is it writable" is no test). ``root`` is accepted for symmetry with
    :func:`data_root` and is not used.
    """
    env = os.environ.get(CACHE_ENV)
    base = Path(env) if env else Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "fgr2r"
    base.mkdir(parents=True, exist_ok=True)
    return base


def file_sha256(path: str | os.PathLike) -> str:
    """The sha256 of a file's bytes (hex), read in 1 MiB blocks."""
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        while block := f.read(1 << 20):
            digest.update(block)
    return digest.hexdigest()


def shown_path(path: str | os.PathLike) -> str:
    """``path`` as a command prints it: relative to the working directory when inside it (what
    a user types next), else absolute."""
    path = Path(path).resolve()
    try:
        return str(path.relative_to(Path.cwd().resolve()))
    except ValueError:
        return str(path)
