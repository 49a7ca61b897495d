"""Scoring trajectory files in the leaderboard format, and writing test-split submissions.

The leaderboard format: ``[{"instr_id": "4332_0", "trajectory": [[viewpoint, heading, elevation],
...]}, ...]`` (radians). Only the viewpoints are scored. A file is refused, naming the
``instr_id``, when it lacks an instruction of the split, repeats an ``instr_id``, starts
elsewhere than the episode's start, visits an unknown viewpoint, or moves between viewpoints
that are not adjacent (the official evaluator silently keeps the first of repeated ids; here
that is an error, since it hides a bug in the writer). Ids that are not in the split are
ignored, as officially, and counted in the result.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable, Mapping, Sequence

from fgr2r.atomic import write_json
from fgr2r.data.episodes import Episode
from fgr2r.data.graph import NavGraph
from fgr2r.errors import DataError, read_json
from fgr2r.eval.metrics import episode_metrics, summarize

Trajectory = Sequence[Sequence]  # [[viewpoint, heading, elevation], ...]


@dataclass
class ScoreResult:
    """Mean metrics (``summary``), per-episode metrics by ``instr_id``, and ignored ids."""

    summary: dict[str, float]
    per_episode: dict[str, dict[str, float]]
    ignored_ids: list[str] = field(default_factory=list)


def read_trajectories(path: str | os.PathLike) -> dict[str, list[str]]:
    """A leaderboard-format file -> ``{instr_id: [viewpoint, ...]}``, refusing repeats."""
    return parse_trajectories(read_json(path), str(path))


def parse_trajectories(entries, file: str = "<trajectories>") -> dict[str, list[str]]:
    if not isinstance(entries, list):
        raise DataError("expected a list of {instr_id, trajectory} entries", file=file)
    out: dict[str, list[str]] = {}
    for k, entry in enumerate(entries):
        for key in ("instr_id", "trajectory"):
            if not isinstance(entry, dict) or key not in entry:
                raise DataError("missing key", file=file, item=f"entry {k}", field=key)
        iid = str(entry["instr_id"])
        if iid in out:
            raise DataError("instr_id appears more than once", file=file, item=iid, field="instr_id")
        traj = entry["trajectory"]
        if not isinstance(traj, list) or not traj:
            raise DataError("expected a non-empty list of [viewpoint, heading, elevation]", file=file,
                            item=iid, field="trajectory")
        vps = []
        for k_step, step in enumerate(traj):
            vp = step[0] if isinstance(step, (list, tuple)) and step else step
            if not isinstance(vp, str):
                raise DataError(f"bad step {step!r}: expected [viewpoint, heading, elevation]", file=file,
                                item=iid, field="trajectory")
            if isinstance(step, (list, tuple)):  # the angles are not scored, but a NaN one is a writer's bug
                for name, angle in zip(("heading", "elevation"), step[1:3]):
                    if isinstance(angle, bool) or not isinstance(angle, (int, float)) or not math.isfinite(angle):
                        raise DataError(f"step {k_step} has a {name} that is not a finite number ({angle!r}); expected radians",
                                        file=file, item=iid, field="trajectory")
            vps.append(vp)
        out[iid] = vps
    return out


def trajectory_indices(graph: NavGraph, ep: Episode, viewpoints: Sequence[str], file: str) -> list[int]:
    """Validate one trajectory against its episode and the graph -> global viewpoint indices."""
    if viewpoints[0] != ep.start:
        raise DataError(f"starts at {viewpoints[0]}, not at the episode's start {ep.start}", file=file,
                        item=ep.instr_id, field="trajectory")
    idx = []
    for vp in viewpoints:
        try:
            idx.append(graph.index(ep.scan, vp))
        except DataError:
            raise DataError(f"viewpoint {vp} is not in scan {ep.scan}", file=file, item=ep.instr_id,
                            field="trajectory") from None
    for k in range(1, len(idx)):
        if idx[k] != idx[k - 1] and not graph.are_adjacent(idx[k - 1], idx[k]):
            raise DataError(f"moves from {viewpoints[k - 1]} to {viewpoints[k]} (steps {k - 1}, {k}), "
                            "which are not adjacent", file=file, item=ep.instr_id, field="trajectory")
    return idx


def _check_complete(episodes: Sequence[Episode], trajectories: Mapping[str, Sequence[str]], file: str) -> None:
    missing = [ep.instr_id for ep in episodes if ep.instr_id not in trajectories]
    if missing:
        more = f" and {len(missing) - 5} more" if len(missing) > 5 else ""
        raise DataError(f"lacks {len(missing)} instruction(s) of the split: {', '.join(missing[:5])}{more}",
                        file=file, item=missing[0], field="instr_id")


def score(graph: NavGraph, episodes: Sequence[Episode], trajectories: Mapping[str, Sequence[str]],
          file: str = "<trajectories>") -> ScoreResult:
    """Score ``{instr_id: [viewpoint, ...]}`` against every episode of a split."""
    _check_complete(episodes, trajectories, file)
    per = {}
    for ep in episodes:
        if ep.goal is None:
            raise DataError("has no ground-truth path (test split): write a submission instead", file=file,
                            item=ep.instr_id)
        traj = trajectory_indices(graph, ep, trajectories[ep.instr_id], file)
        per[ep.instr_id] = episode_metrics(graph, traj, graph.indices(ep.scan, ep.path))
    known = {ep.instr_id for ep in episodes}
    ignored = [iid for iid in trajectories if iid not in known]
    return ScoreResult(summarize([per[ep.instr_id] for ep in episodes]), per, ignored)


def score_file(graph: NavGraph, episodes: Sequence[Episode], path: str | os.PathLike) -> ScoreResult:
    return score(graph, episodes, read_trajectories(path), str(path))


def validate_submission(graph: NavGraph, episodes: Sequence[Episode], entries: Iterable[dict],
                        file: str = "<submission>") -> None:
    """Check a test-split submission: every instruction present once, starts right, moves on edges."""
    trajectories = parse_trajectories(list(entries), file)
    _check_complete(episodes, trajectories, file)
    for ep in episodes:
        trajectory_indices(graph, ep, trajectories[ep.instr_id], file)


def write_submission(path: str | os.PathLike, graph: NavGraph, episodes: Sequence[Episode],
                     entries: Sequence[dict]) -> Path:
    """Validate and write a leaderboard submission (``instr_id`` + full ``trajectory`` triples)."""
    path = Path(path)
    validate_submission(graph, episodes, entries, str(path))
    write_json(path, [{"instr_id": e["instr_id"], "trajectory": e["trajectory"]} for e in entries])
    return path
