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

Files written here carry their settings in every item (``r4r_settings``: the distance threshold,
the generator's version and, for FGR4R, the rule and the speaker), so that a loader can tell a
file of other settings from the one a run asks for (:func:`settings_of`).
"""

from __future__ import annotations

import os
from collections import defaultdict
from pathlib import Path
from typing import Sequence

from fgr2r.atomic import write_json
from fgr2r.data.graph import NavGraph

R4R_DISTANCE_THRESHOLD = 3.0  # metres, inclusive
R4R_VERSION = 1  # bump when the joining rule changes
FGR4R_VERSION = 2  # bump when FGR4R's joining rules (fgr2r.data.fgr4r) change: cached files are keyed by it


def r4r_settings(distance_threshold: float, fine_grained: bool = False, rule: str | None = None,
                 speaker_sha256: str | None = None) -> dict:
    """What a generated R4R (FGR4R) file depends on besides its source: the threshold (metres),
    the version of the rule and, for FGR4R, the connector rule and the speaker's sha256 (None:
    the geometric description)."""
    if not fine_grained:
        return {"kind": "r4r", "distance_threshold": float(distance_threshold), "version": R4R_VERSION}
    return {"kind": "fgr4r", "distance_threshold": float(distance_threshold), "version": FGR4R_VERSION,
            "rule": rule, "speaker_sha256": speaker_sha256}


def settings_of(items: Sequence) -> dict | None:
    """The ``r4r_settings`` of a file's items (None for a file without them: the released R4R, or
    one written before they were recorded; "mixed" when its items disagree)."""
    found = [it.get("r4r_settings") if isinstance(it, dict) else None for it in items]
    if not found or all(f is None for f in found):
        return None
    return found[0] if all(f == found[0] for f in found) else {"kind": "mixed"}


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


def write_r4r(items: Sequence[dict], path: str | os.PathLike, settings: dict | None = None) -> Path:
    """Write R4R JSON the way the reference does (indent 2, sorted keys), each item with
    ``settings`` (:func:`r4r_settings`) when given."""
    if settings is not None:
        items = [{**item, "r4r_settings": settings} for item in items]
    write_json(path, list(items), indent=2, sort_keys=True, separators=(",", ": "))
    return Path(path)
