"""R4R (Jain et al. 2019): longer paths made by joining two R2R paths of the same scan.

The published rule (google-research ``r4r_generate_data.py`` with ``--distance_threshold=3.0``):
for every ordered pair (first, second) of items of one scan, the pair itself included, join them
when the shortest-path distance from first's goal to second's start is at most 3.0 m:

- ``path = first.path[:-1] + shortest_path(first.goal, second.start) + second.path[1:]``
  (the connector holds both ends; when they coincide it is that one viewpoint);
- ``instructions = [a + b for a in first.instructions for b in second.instructions]``
  (plain concatenation, no separator: 3 x 3 = 9, index 3i + j);
- ``distance = first.distance + d(connector) + second.distance``; ``heading = first.heading``;
- ``path_id`` = running index of the output; extra fields ``shortest_path_distance``,
  ``shortest_path`` (first.start -> second.goal), ``first_path_id``, ``second_path_id``.

The reference's optional heading filter is off by default there and not offered here.
"""

from __future__ import annotations

import os
from collections import defaultdict
from pathlib import Path
from typing import Sequence

from fgr2r.atomic import write_json
from fgr2r.data.graph import NavGraph

R4R_DISTANCE_THRESHOLD = 3.0  # metres, inclusive


def generate_r4r(items: Sequence[dict], graph: NavGraph,
                 distance_threshold: float = R4R_DISTANCE_THRESHOLD) -> list[dict]:
    """Join R2R items into R4R items (see the module docstring). Output order: by scan in order
    of first appearance, then first item, then second item, as in the reference."""
    by_scan: dict[str, list[dict]] = defaultdict(list)
    for item in items:
        by_scan[item["scan"]].append(item)
    out: list[dict] = []
    for scan, group in by_scan.items():
        for first in group:
            end = graph.index(scan, first["path"][-1])
            for second in group:
                start = graph.index(scan, second["path"][0])
                d_connect = graph.distance(end, start)
                if d_connect > distance_threshold:
                    continue
                connector = [graph.viewpoints[i] for i in graph.shortest_path(end, start)]
                s0 = graph.index(scan, first["path"][0])
                s1 = graph.index(scan, second["path"][-1])
                out.append({
                    "path_id": len(out),
                    "scan": scan,
                    "path": list(first["path"][:-1]) + connector + list(second["path"][1:]),
                    "heading": first["heading"],
                    "distance": first["distance"] + d_connect + second["distance"],
                    "instructions": [a + b for a in first["instructions"] for b in second["instructions"]],
                    "shortest_path_distance": graph.distance(s0, s1),
                    "shortest_path": [graph.viewpoints[i] for i in graph.shortest_path(s0, s1)],
                    "first_path_id": first["path_id"],
                    "second_path_id": second["path_id"],
                })
    return out


def write_r4r(items: Sequence[dict], path: str | os.PathLike) -> Path:
    """Write R4R JSON the way the reference does (indent 2, sorted keys)."""
    write_json(path, list(items), indent=2, sort_keys=True, separators=(",", ": "))
    return Path(path)
