"""The low-level action space of the Seq2Seq agent, with MatterSim's discretised semantics.

Actions: 0 left, 1 right, 2 up, 3 down, 4 forward, 5 stop (the Seq2Seq ``env_actions`` order).
Semantics, as verified against MatterSim (``src/lib/MatterSim.cpp``: ``setHeadingElevation``,
``makeAction``, ``populateNavigable``):

- heading snaps to multiples of 30 degrees (``k = round(h / 30)``, 12 -> 0), measured from +y,
  clockwise; elevation is one of -30, 0, +30 degrees (a turn past them is capped);
- ``forward`` moves to ``navigable[1]``, the nearest navigable location in view, and leaves the
  heading unchanged; with nothing in view it is a no-op (``can_forward`` says so);
- navigable locations: index 0 is the current viewpoint; the others are the neighbours whose
  horizontal direction lies inside the horizontal field of view of a 640x480 camera with a 60
  degree vertical FOV (|rel_heading| <= 40 degrees; elevation is not checked), sorted by
  sqrt(rel_heading^2 + rel_elevation^2);
- the teacher is the R2R ``_shortest_path_action``, recomputed from the current state.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from fgr2r.data.episodes import Episode
from fgr2r.data.graph import NavGraph
from fgr2r.sim.base import EpisodeStarts, TrajectoryRecorder

LEFT, RIGHT, UP, DOWN, FORWARD, STOP = range(6)
ACTION_NAMES = ("left", "right", "up", "down", "forward", "stop")
STEP = math.pi / 6  # 30 degrees
HALF_HFOV = math.radians(60) * 640 / 480 / 2  # 40 degrees


@dataclass
class LowLevelObservation:
    """One step's observation for B agents; K = the graph's largest degree.

    ``navigable`` lists, per agent, the neighbours in view in MatterSim order (index 0 of
    MatterSim's list, the current viewpoint, is left out: ``navigable[:, 0]`` is MatterSim's
    index 1, the target of ``forward``). Angles in radians, distances in metres.
    """

    viewpoint: np.ndarray  # (B,) int64 global index
    heading: np.ndarray  # (B,) float64, a multiple of 30 degrees in [0, 2pi)
    elevation: np.ndarray  # (B,) float64, one of -pi/6, 0, pi/6
    view_index: np.ndarray  # (B,) int64 = heading index + 12 * elevation level
    navigable: np.ndarray  # (B, K) int64 viewpoints in view, sorted, -1 padded
    navigable_heading: np.ndarray  # (B, K) float64 rel_heading
    navigable_elevation: np.ndarray  # (B, K) float64 rel_elevation
    navigable_distance: np.ndarray  # (B, K) float64 metres
    navigable_mask: np.ndarray  # (B, K) bool
    can_forward: np.ndarray  # (B,) bool
    teacher: np.ndarray  # (B,) int64 action id
    distance_to_goal: np.ndarray  # (B,) float64 metres (nan when the goal is unknown)
    ended: np.ndarray  # (B,) bool
    step: int


class LowLevelEnv:
    """Batched environment with MatterSim's discretised low-level actions (see module doc)."""

    def __init__(self, graph: NavGraph, max_steps: int | None = None):
        self.graph = graph
        self.max_steps = max_steps
        self._nb = graph.neighbours.astype(np.int64)
        self._valid = self._nb >= 0
        safe = np.where(self._valid, self._nb, 0)
        delta = graph.positions[safe] - graph.positions[:, None, :]  # (V, K, 3)
        self._dx, self._dy = delta[..., 0], delta[..., 1]
        self._nb_elevation = np.arctan2(delta[..., 2], np.hypot(delta[..., 0], delta[..., 1]))
        self._nb_distance = np.linalg.norm(delta, axis=-1)
        self.recorder = TrajectoryRecorder()

    def reset(self, episodes: Sequence[Episode]) -> LowLevelObservation:
        s = EpisodeStarts.from_episodes(self.graph, episodes)
        return self.reset_arrays(s.start, s.goal, s.heading)

    def reset_arrays(self, start, goal, heading, elevation=None) -> LowLevelObservation:
        self.viewpoint = np.asarray(start, dtype=np.int64).copy()
        self.goal = np.asarray(goal, dtype=np.int64).copy()
        self.heading_index = np.mod(np.rint(np.mod(np.asarray(heading, float), 2 * np.pi) / STEP), 12).astype(np.int64)
        e = np.zeros(len(self.viewpoint)) if elevation is None else np.asarray(elevation, float)
        self.level = np.where(e < -STEP / 2, 0, np.where(e > STEP / 2, 2, 1)).astype(np.int64)
        self.ended = np.zeros(len(self.viewpoint), dtype=bool)
        self._has_goal = self.goal >= 0
        self._goal_safe = np.where(self._has_goal, self.goal, self.viewpoint)
        self.steps = 0
        self._obs = self.observe()
        self.recorder.reset(self.viewpoint, self._obs.heading, self._obs.elevation)
        return self._obs

    @staticmethod
    def is_stop(actions: np.ndarray) -> np.ndarray:
        """(B,) bool: which of the (B,) action ids of :meth:`step` are STOP."""
        return np.asarray(actions) == STOP

    def step(self, actions: np.ndarray) -> LowLevelObservation:
        """Apply (B,) action ids; agents that already ended ignore theirs."""
        a = np.asarray(actions, dtype=np.int64)
        if np.any((a < 0) | (a > STOP)):
            raise ValueError(f"low-level actions are 0..5 ({', '.join(ACTION_NAMES)}); got {a.tolist()}")
        acting = ~self.ended
        obs = self._obs
        fwd = acting & (a == FORWARD) & obs.can_forward
        self.viewpoint = np.where(fwd, obs.navigable[:, 0], self.viewpoint)
        turn = np.where(acting & (a == RIGHT), 1, np.where(acting & (a == LEFT), -1, 0))
        self.heading_index = np.mod(self.heading_index + turn, 12)
        tilt = np.where(acting & (a == UP), 1, np.where(acting & (a == DOWN), -1, 0))
        self.level = np.clip(self.level + tilt, 0, 2)
        self.ended = self.ended | (acting & (a == STOP))
        self.steps += 1
        if self.max_steps is not None and self.steps >= self.max_steps:
            self.ended = np.ones_like(self.ended)
        self._obs = self.observe()
        self.recorder.record(self.viewpoint, self._obs.heading, self._obs.elevation, acting)
        return self._obs

    def observe(self) -> LowLevelObservation:
        cur = self.viewpoint
        heading = self.heading_index * STEP
        elevation = (self.level - 1) * STEP
        cx, cy = np.sin(heading)[:, None], np.cos(heading)[:, None]
        dx, dy = self._dx[cur], self._dy[cur]
        rel_h = np.arctan2(dx * cy - dy * cx, dx * cx + dy * cy)  # (B, K)
        rel_e = self._nb_elevation[cur] - elevation[:, None]
        in_view = self._valid[cur] & (np.cos(rel_h) >= math.cos(HALF_HFOV))
        key = np.where(in_view, np.sqrt(rel_h**2 + rel_e**2), np.inf)
        order = np.argsort(key, axis=1, kind="stable")  # (B, K)
        take = lambda x: np.take_along_axis(x, order, 1)  # noqa: E731
        mask = take(in_view)
        navigable = np.where(mask, take(self._nb[cur]), -1)
        nav_h, nav_e = take(rel_h), take(rel_e)

        pair = self.graph.pair_base[cur] + self.graph.local_of[self._goal_safe]
        dist = self.graph.dist_flat[pair]
        target = self.graph.next_hop(cur, self._goal_safe)  # (B,)
        teacher = self._teacher(cur, target, navigable, nav_h, nav_e, mask, heading)
        at_goal = target == cur
        teacher = np.where(at_goal | ~self._has_goal | self.ended, STOP, teacher)
        if not self._has_goal.all():
            dist = np.where(self._has_goal, dist, np.nan)
        return LowLevelObservation(
            viewpoint=cur, heading=heading, elevation=elevation,
            view_index=self.heading_index + 12 * self.level,
            navigable=navigable, navigable_heading=np.where(mask, nav_h, 0.0),
            navigable_elevation=np.where(mask, nav_e, 0.0),
            navigable_distance=np.where(mask, take(self._nb_distance[cur]), 0.0),
            navigable_mask=mask, can_forward=mask[:, 0], teacher=teacher,
            distance_to_goal=dist, ended=self.ended, step=self.steps,
        )

    def _teacher(self, cur, target, navigable, nav_h, nav_e, mask, heading) -> np.ndarray:
        """R2R's shortest-path action toward ``target`` (the next viewpoint), vectorised."""
        hit = mask & (navigable == target[:, None])  # (B, K)
        visible = hit.any(axis=1)
        col = hit.argmax(axis=1)
        rh = nav_h[np.arange(len(cur)), col]
        re = nav_e[np.arange(len(cur)), col]
        seen = np.select(
            [rh > STEP, rh < -STEP, (re > STEP) & (self.level < 2), (re < -STEP) & (self.level > 0)],
            [RIGHT, LEFT, UP, DOWN], FORWARD)
        # Not in view: level the camera first, then turn the shorter way toward the target.
        d = self.graph.positions[target] - self.graph.positions[cur]
        target_heading = np.mod(np.pi / 2 - np.arctan2(d[:, 1], d[:, 0]), 2 * np.pi)
        left = ((heading > target_heading) & (heading - target_heading < np.pi)) | \
               ((target_heading > heading) & (target_heading - heading > np.pi))
        unseen = np.where(self.level == 0, UP, np.where(self.level == 2, DOWN, np.where(left, LEFT, RIGHT)))
        return np.where(visible, seen, unseen).astype(np.int64)

    def trajectories(self) -> list[list[list]]:
        return self.recorder.leaderboard(self.graph)

    def trajectory_indices(self) -> list[list[int]]:
        return self.recorder.viewpoints()
