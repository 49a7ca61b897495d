"""Tiny synthetic worlds written in the real file formats, for tests."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Sequence

import numpy as np


def pose(x: float, y: float, z: float = 0.0) -> list[float]:
    """A 4x4 row-major pose with translation (x, y, z) at indices 3, 7, 11."""
    return [1, 0, 0, x, 0, 1, 0, y, 0, 0, 1, z, 0, 0, 0, 1]


def write_connectivity(root: Path, scan: str, positions: Sequence[Sequence[float]],
                       edges: Sequence[tuple[int, int]], included: Sequence[bool] | None = None,
                       names: Sequence[str] | None = None) -> list[str]:
    """Write ``<root>/connectivity/<scan>_connectivity.json``; returns the viewpoint ids."""
    n = len(positions)
    names = list(names) if names is not None else [f"{scan}vp{i:02d}" for i in range(n)]
    included = list(included) if included is not None else [True] * n
    unob = np.zeros((n, n), dtype=bool)
    for i, j in edges:
        unob[i, j] = unob[j, i] = True
    items = [{"image_id": names[i], "pose": pose(*positions[i]), "included": included[i],
              "visible": unob[i].tolist(), "unobstructed": unob[i].tolist(), "height": 1.5}
             for i in range(n)]
    conn = root / "connectivity"
    conn.mkdir(parents=True, exist_ok=True)
    (conn / f"{scan}_connectivity.json").write_text(json.dumps(items))
    return names


def grid_world(root: Path, rows: int = 3, cols: int = 4, spacing: float = 1.0, scan: str = "grid"):
    """A rows x cols grid of viewpoints ``spacing`` metres apart, 4-connected (as networkx's
    ``grid_graph([cols, rows])``). Returns ``{(r, c): viewpoint_id}``."""
    cells = [(r, c) for r in range(rows) for c in range(cols)]
    index = {cell: k for k, cell in enumerate(cells)}
    edges = [(index[(r, c)], index[(r + dr, c + dc)]) for r, c in cells for dr, dc in ((1, 0), (0, 1))
             if (r + dr, c + dc) in index]
    names = write_connectivity(root, scan, [(r * spacing, c * spacing, 0.0) for r, c in cells], edges)
    return {cell: names[k] for cell, k in index.items()}


def r4r_line_world(root: Path) -> tuple[list[dict], list[str]]:
    """Scan "s": a line of viewpoints 0..5, 2 m apart, and a spur 6 off viewpoint 3 (2.5 m), with an
    R2R val_unseen of three paths (0-1-2, 3-4-5, 6-3) for R4R to join end to start. Returns (the
    R2R items, the viewpoint ids)."""
    positions = [(2 * k, 0, 0) for k in range(6)] + [(6, 2.5, 0)]
    vps = write_connectivity(root, "s", positions, [(k, k + 1) for k in range(5)] + [(3, 6)])
    items = [
        {"scan": "s", "path_id": 10, "path": vps[0:3], "heading": 0.1, "distance": 4.0, "instructions": ["a", "b", "c"]},
        {"scan": "s", "path_id": 11, "path": vps[3:6], "heading": 0.2, "distance": 4.0, "instructions": ["d", "e", "f"]},
        {"scan": "s", "path_id": 12, "path": [vps[6], vps[3]], "heading": 0.3, "distance": 2.5,
         "instructions": ["g", "h", "i"]},
    ]
    (root / "R2R").mkdir(parents=True, exist_ok=True)
    (root / "R2R" / "R2R_val_unseen.json").write_text(json.dumps(items))
    return items, vps
