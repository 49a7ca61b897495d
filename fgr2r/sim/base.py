"""What both action spaces share: episode starts as arrays, and the trajectory recorder."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from fgr2r.data.episodes import Episode
from fgr2r.data.graph import NavGraph
from fgr2r.errors import DataError

TWO_PI = 2 * np.pi


def wrap_angle(x: np.ndarray) -> np.ndarray:
    """Radians into (-pi, pi]."""
    out = np.pi - np.mod(np.pi - x, TWO_PI)
    return np.where(out <= -np.pi, out + TWO_PI, out)  # rounding can land exactly on -pi


@dataclass(frozen=True)
class EpisodeStarts:
    """A batch of episodes as arrays: ``start``/``goal`` global viewpoint indices (B,), ``goal``
    -1 when unknown (test split), ``heading`` (B,) radians."""

    start: np.ndarray
    goal: np.ndarray
    heading: np.ndarray

    @classmethod
    def from_episodes(cls, graph: NavGraph, episodes: Sequence[Episode]) -> "EpisodeStarts":
        start = np.empty(len(episodes), dtype=np.int64)
        goal = np.empty(len(episodes), dtype=np.int64)
        for b, ep in enumerate(episodes):
            try:
                start[b] = graph.index(ep.scan, ep.start)
                goal[b] = graph.index(ep.scan, ep.goal) if ep.goal is not None else -1
            except DataError as exc:
                raise DataError(str(exc), item=ep.instr_id, field="path") from None
        return cls(start, goal, np.array([ep.heading for ep in episodes], dtype=np.float64))


class TrajectoryRecorder:
    """Keeps each step's (viewpoint, heading, elevation) arrays for the whole batch; the
    leaderboard lists are built once at the end, so a step costs three small copies."""

    def __init__(self) -> None:
        self._steps: list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = []

    def reset(self, viewpoint: np.ndarray, heading: np.ndarray, elevation: np.ndarray) -> None:
        self._steps = [(viewpoint.copy(), heading.copy(), elevation.copy(), np.ones(len(viewpoint), bool))]

    def record(self, viewpoint: np.ndarray, heading: np.ndarray, elevation: np.ndarray, acting: np.ndarray) -> None:
        """``acting`` (B,) bool: which agents took this step (the others had already stopped).
        The environments pass arrays they have just created and never modify, so no copies."""
        self._steps.append((viewpoint, heading, elevation, acting))

    def viewpoints(self) -> list[list[int]]:
        """Per agent, the global viewpoint index of every recorded step."""
        vps = np.stack([s[0] for s in self._steps], 1)  # (B, T)
        acting = np.stack([s[3] for s in self._steps], 1)
        return [vps[b][acting[b]].tolist() for b in range(len(vps))]

    def leaderboard(self, graph: NavGraph) -> list[list[list]]:
        """Per agent, ``[[viewpoint_id, heading, elevation], ...]`` (radians)."""
        vps = np.stack([s[0] for s in self._steps], 1)
        hs = np.stack([s[1] for s in self._steps], 1)
        es = np.stack([s[2] for s in self._steps], 1)
        acting = np.stack([s[3] for s in self._steps], 1)
        out = []
        for b in range(len(vps)):
            keep = acting[b]
            out.append([[graph.viewpoints[v], float(h), float(e)]
                        for v, h, e in zip(vps[b][keep], hs[b][keep], es[b][keep])])
        return out
