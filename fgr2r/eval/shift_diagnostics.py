"""Where the predicted sub-instruction pointer goes wrong, from an evaluation's per-step records.

Each function reads the records that :func:`fgr2r.eval.evaluate.evaluate` writes
(``steps_<split>.json``: per instruction, per step, the viewpoint before the step, the pointer
before it, the predicted ``shift`` and the label) and the human sub-paths of the split.

- :func:`shift_timing`: every move of the pointer off a sub-instruction, by its offset in steps
  from the nearest step whose action completes that sub-instruction's human sub-path along the
  agent's own walk (negative: early, positive: late), and the sub-instructions the pointer
  never left although the walk completed them. A pile at -1 / +1 says timing or label noise; a
  spread says weak evidence.
- :func:`early_last_pointer`: failed episodes whose pointer reached the last sub-instruction
  before the walk reached the end of the second-to-last human sub-path (the agent reads "stop
  there" too early), and how many of those stopped within a step of it.
- :func:`paper_confusion`: the confusion counted as the paper's Table 3 must have been. Its
  totals (Self-Monitoring, val unseen: TP + FN = 5,816, all four = 16,798) fit every step the
  agent took (7.15 an episode) against labels on the **reference path's timeline**: step t is
  a shift when the reference path's viewpoint t ends a sub-path other than the last (val
  unseen has 5,860 such distinct (instruction, index) pairs; the 44 fewer fit episodes that
  ended before that index; labels "the action of step t reaches such an end" would give at
  most 5,760). The prediction at step t is then that the pointer moved on just before step
  t, i.e. this library's prediction of step t - 1 (the action that arrived there). Labels
  along the agent's own walk (:func:`fgr2r.eval.analysis.shift_confusion`, the library's
  counting, over the steps where a shift is possible) differ from these wherever the walk
  leaves the reference path or its pace, so the two F1s are not comparable.

A step's action "completes" sub-path k when its end viewpoint lies within ``radius`` of the
agent's position after the step, or already before it (the training label's rule,
:func:`fgr2r.models.subinstr.shift_targets`).
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from fgr2r.data.episodes import Episode
from fgr2r.data.graph import NavGraph
from fgr2r.errors import DataError
from fgr2r.eval.evaluate import ShiftStats

OFFSET_CLIP = 5  # offsets beyond +-5 steps are pooled at +-5


@dataclass
class EpisodeWalk:
    """One evaluated episode: global viewpoints ``before`` (T,) and ``after`` (T,) each step,
    the pointer ``before`` each step and after the last (T + 1,; the last from the last step's
    predicted shift), the predicted shift (T,)."""

    episode: Episode
    before: np.ndarray
    after: np.ndarray
    pointer: np.ndarray
    predicted: np.ndarray


def episode_walks(graph: NavGraph, episodes: Sequence[Episode], trajectories: Mapping[str, Sequence[str]],
                  steps: Mapping[str, Sequence[dict]]) -> list[EpisodeWalk]:
    """The walks of the evaluated episodes that have human sub-paths."""
    walks = []
    for ep in episodes:
        records = steps.get(ep.instr_id)
        if records is None or ep.sub_paths is None or not records:
            continue
        if "pointer" not in records[0]:
            raise DataError("no pointer in the step records (an agent without the sub-instruction module?)",
                            item=ep.instr_id, field="pointer")
        before = graph.indices(ep.scan, [r["viewpoint"] for r in records])
        final = trajectories[ep.instr_id][-1]
        after = np.append(before[1:], graph.index(ep.scan, final))
        pointer = np.array([int(r["pointer"]) for r in records], dtype=np.int64)
        predicted = np.array([bool(r["shift"]) for r in records])
        last = min(int(pointer[-1]) + int(predicted[-1]), len(ep.sub_paths) - 1)
        walks.append(EpisodeWalk(ep, before, after, np.append(pointer, last), predicted))
    return walks


def completing_steps(graph: NavGraph, walk: EpisodeWalk, k: int, radius: float) -> np.ndarray:
    """The steps (sorted) whose action completes human sub-path k along the agent's walk."""
    path = graph.indices(walk.episode.scan, walk.episode.path)
    end = graph.positions[path[walk.episode.sub_paths[k][1]]]
    near_after = np.linalg.norm(graph.positions[walk.after] - end, axis=1) <= radius
    near_before = np.linalg.norm(graph.positions[walk.before] - end, axis=1) <= radius
    return np.flatnonzero(near_after | near_before)


def shift_timing(graph: NavGraph, walks: Sequence[EpisodeWalk], radius: float = 0.5) -> dict:
    """Offsets of the pointer's moves from the nearest completing step (see the module doc).

    -> ``offsets`` {offset: count} (clipped to +-OFFSET_CLIP), ``shifted_never_completed`` (moves
    off a sub-instruction whose sub-path the walk never completed), ``completed_never_shifted``
    (sub-instructions the pointer reached, the walk completed, and the pointer never left),
    ``never_either``, ``moves``, and the shares of moves early (< 0), on time (0) and late (> 0).
    """
    offsets: Counter = Counter()
    shifted_never, completed_never, neither, moves = 0, 0, 0, 0
    for w in walks:
        count = len(w.episode.sub_paths)
        for k in range(count - 1):
            at = np.flatnonzero(w.pointer[:-1] == k)
            if len(at) == 0:
                continue  # the pointer never read k (passed in one step) or never got there
            left = [t for t in at if w.pointer[t + 1] > k]
            done = completing_steps(graph, w, k, radius)
            if left:
                moves += 1
                t = left[0]
                if len(done) == 0:
                    shifted_never += 1
                else:
                    nearest = done[np.argmin(np.abs(done - t))]
                    offsets[int(np.clip(t - nearest, -OFFSET_CLIP, OFFSET_CLIP))] += 1
            elif len(done):
                completed_never += 1
            else:
                neither += 1
    timed = sum(offsets.values())
    share = (lambda n: n / timed if timed else 0.0)
    return {"offsets": dict(sorted(offsets.items())), "moves": moves, "shifted_never_completed": shifted_never,
            "completed_never_shifted": completed_never, "never_either": neither,
            "early": share(sum(v for o, v in offsets.items() if o < 0)), "on_time": share(offsets.get(0, 0)),
            "late": share(sum(v for o, v in offsets.items() if o > 0))}


def early_last_pointer(graph: NavGraph, walks: Sequence[EpisodeWalk], radius: float = 0.5,
                       success_distance: float = 3.0) -> dict:
    """Failed episodes (final graph distance to the goal >= ``success_distance`` metres) whose
    pointer reached the last sub-instruction before the walk completed the second-to-last
    sub-path (or never completed it); of those, how many episodes ended within one step after
    the pointer got there."""
    failed = early = early_stop = eligible = 0
    for w in walks:
        count = len(w.episode.sub_paths)
        if count < 2:
            continue
        eligible += 1
        goal = graph.index(w.episode.scan, w.episode.path[-1])
        if float(graph.distance(int(w.after[-1]), goal)) < success_distance:
            continue
        failed += 1
        at_last = np.flatnonzero(w.pointer[:-1] == count - 1)
        if len(at_last) == 0:
            continue
        done = completing_steps(graph, w, count - 2, radius)
        first_last = int(at_last[0])
        if len(done) == 0 or first_last <= int(done[0]):
            early += 1
            # the episode's last step (its STOP, or the step limit) is first_last or the next
            early_stop += int(len(w.before) - 1 - first_last <= 1)
    return {"episodes": eligible, "failed": failed, "early_last_pointer": early,
            "early_last_pointer_share_of_failed": early / failed if failed else 0.0,
            "ended_within_one_step": early_stop}


def paper_confusion(walks: Sequence[EpisodeWalk]) -> dict:
    """TP, TN, FP, FN (and rates) over every step of every episode, the label of step t being
    whether the reference path's viewpoint t ends a sub-path other than the last, the prediction
    whether the pointer moved on just before step t (see the module doc); ``boundaries`` the
    number of labelled (episode, index) pairs, inside the episodes or beyond their end."""
    stats, boundaries, steps = ShiftStats(), 0, 0
    for w in walks:
        ends = {int(e) for _, e in w.episode.sub_paths[:-1]}
        boundaries += len(ends)
        t = np.arange(len(w.predicted))
        moved_before = np.concatenate([[False], w.pointer[1:-1] > w.pointer[:-2]])
        stats.add(moved_before, np.isin(t, sorted(ends)))
        steps += len(t)
    return {**stats.as_dict(), "steps": steps, "boundaries": boundaries}
