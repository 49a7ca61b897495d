"""The batched panoramic environment (Speaker-Follower, Self-Monitoring, Back-Translation).

At each step an agent chooses STOP or one of its navigable neighbours. Everything is array
indexing over tables precomputed once from the graph; a step never touches a feature vector:
observations carry viewpoint and view indices, and the model gathers features where it runs
(:class:`fgr2r.data.features.FeatureTable`).

Views follow the Matterport3D order of the features file: view ``ix`` has heading index
``ix % 12`` (30 degree steps, clockwise from +y) and elevation index ``ix // 12`` (-30, 0, +30
degrees). A neighbour's view is the one whose centre is nearest its direction, which on this
separable grid is rounding heading and elevation independently.

Candidates are the neighbour slots of :class:`~fgr2r.data.graph.NavGraph` (padded to K, the
largest degree); where STOP goes (first or last) and how angles become features are per-agent
choices, made in :mod:`fgr2r.sim.actions`, not here. Moving to a neighbour turns the agent to
face it: the new heading is the exact direction of the move, the elevation 0 (as the
Self-Monitoring agent's teleporting does).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from fgr2r.data.episodes import Episode
from fgr2r.data.graph import NavGraph
from fgr2r.data.views import nearest_view
from fgr2r.sim.base import TWO_PI, EpisodeStarts, TrajectoryRecorder

STOP = -1  # the action that ends an episode, in neighbour-slot terms


@dataclass
class PanoramicObservation:
    """One step's observation for a batch of B agents; K = the graph's largest degree.

    Angles in radians, distances in metres, viewpoints as global graph indices.
    """

    viewpoint: np.ndarray  # (B,) int64
    heading: np.ndarray  # (B,) float64, absolute, [0, 2pi)
    elevation: np.ndarray  # (B,) float64
    view_index: np.ndarray  # (B,) int64, the view the agent faces
    candidate: np.ndarray  # (B, K) int64 neighbour viewpoint, -1 padded
    candidate_view: np.ndarray  # (B, K) int64 view index nearest the neighbour's direction
    candidate_heading: np.ndarray  # (B, K) float64 relative to the agent's heading, (-pi, pi]
    candidate_elevation: np.ndarray  # (B, K) float64 of the direction, relative to the horizon
    candidate_distance: np.ndarray  # (B, K) float64, metres
    candidate_mask: np.ndarray  # (B, K) bool, True for real candidates
    teacher: np.ndarray  # (B,) int64 neighbour slot of the next shortest-path viewpoint; -1 = STOP
    distance_to_goal: np.ndarray  # (B,) float64 metres (nan when the goal is unknown)
    ended: np.ndarray  # (B,) bool, the agent has stopped (or ran out of steps)
    step: int


class PanoramicEnv:
    """Batched graph environment with panoramic actions.

    >>> env = PanoramicEnv(graph)
    >>> obs = env.reset(episodes)            # or env.reset_arrays(start, goal, heading)
    >>> obs = env.step(actions)              # (B,) neighbour slots, -1 to stop
    >>> env.trajectories()                   # leaderboard format
    """

    def __init__(self, graph: NavGraph, max_steps: int | None = None):
        self.graph = graph
        self.max_steps = max_steps
        nb = graph.neighbours.astype(np.int64)  # (V, K)
        valid = nb >= 0
        safe = np.where(valid, nb, 0)
        src = np.arange(len(graph))[:, None]
        heading = np.where(valid, graph.heading(src, safe), 0.0)  # (V, K) absolute
        elevation = np.where(valid, graph.elevation(src, safe), 0.0)
        view = np.where(valid, nearest_view(heading, elevation), -1)
        # One table per dtype, so an observation is two gathers, laid out (V, field, K) so that
        # each field of the gathered (B, field, K) block has contiguous rows.
        self._ints = np.stack([nb, view], 1)  # (V, 2, K): neighbour, view
        self._valid = valid  # (V, K)
        self._floats = np.stack([heading, elevation, graph.neighbour_dist], 1)  # (V, 3, K)
        # What a move along (viewpoint, slot) leads to, flat by viewpoint * K + slot: 1-D takes
        # are the cheapest numpy gathers.
        self._move_to = nb.ravel()
        self._move_heading = heading.ravel()
        self._move_view = np.where(valid, nearest_view(heading, 0.0), -1).ravel()  # facing it, level
        self._move_valid = valid.ravel()
        self._num_candidates = nb.shape[1]
        self.recorder = TrajectoryRecorder()

    @property
    def num_candidates(self) -> int:
        return self._num_candidates

    # ------------------------------------------------------------------------------ episodes
    def reset(self, episodes: Sequence[Episode]) -> PanoramicObservation:
        s = EpisodeStarts.from_episodes(self.graph, episodes)
        return self.reset_arrays(s.start, s.goal, s.heading)

    def reset_arrays(self, start: np.ndarray, goal: np.ndarray, heading: np.ndarray,
                     elevation: np.ndarray | None = None) -> PanoramicObservation:
        """Start B episodes at global viewpoints ``start`` facing ``heading`` (radians);
        ``goal`` -1 where unknown (no teacher, no distance)."""
        self.viewpoint = np.asarray(start, dtype=np.int64).copy()
        self.goal = np.asarray(goal, dtype=np.int64).copy()
        self.heading = np.mod(np.asarray(heading, dtype=np.float64), TWO_PI)
        self.elevation = np.zeros(len(self.viewpoint)) if elevation is None else np.asarray(elevation, float).copy()
        self.view_index = nearest_view(self.heading, self.elevation)
        self.ended = np.zeros(len(self.viewpoint), dtype=bool)
        self._has_goal = self.goal >= 0
        self._goal_safe = np.where(self._has_goal, self.goal, self.viewpoint)
        self._goal_local = self.graph.local_of[self._goal_safe]
        self._all_have_goals = bool(self._has_goal.all())
        self.steps = 0
        self.recorder.reset(self.viewpoint, self.heading, self.elevation)
        return self.observe()

    @staticmethod
    def is_stop(actions: np.ndarray) -> np.ndarray:
        """(B,) bool: which of the (B,) actions of :meth:`step` are STOP."""
        return np.asarray(actions) < 0

    def step(self, actions: np.ndarray) -> PanoramicObservation:
        """Apply (B,) actions: a neighbour slot in [0, K), or -1 (STOP). Agents that already
        ended ignore their action."""
        actions = np.asarray(actions, dtype=np.int64)
        acting = ~self.ended
        move = acting & (actions >= 0)
        cur = self.viewpoint
        in_range = actions < self._num_candidates
        edge = cur * self._num_candidates + np.where(move & in_range, actions, 0)
        bad = move & ~(in_range & self._move_valid[edge])
        if bad.any():
            b = int(np.flatnonzero(bad)[0])
            raise ValueError(f"agent {b}: slot {actions[b]} is not a candidate at {self.graph.keys[cur[b]]} "
                             f"(it has {int(self._valid[cur[b]].sum())} neighbours)")
        self.heading = np.where(move, self._move_heading[edge], self.heading)
        self.elevation = np.where(move, 0.0, self.elevation)
        self.view_index = np.where(move, self._move_view[edge], self.view_index)
        self.viewpoint = np.where(move, self._move_to[edge], cur)
        self.ended = self.ended | (acting & (actions < 0))
        self.steps += 1
        if self.max_steps is not None and self.steps >= self.max_steps:
            self.ended = np.ones_like(self.ended)
        self.recorder.record(self.viewpoint, self.heading, self.elevation, acting)
        return self.observe()

    def observe(self) -> PanoramicObservation:
        cur = self.viewpoint
        pair = self.graph.pair_base[cur] + self._goal_local
        teacher = self.graph.next_slot_flat[pair]  # -1 at the goal
        dist = self.graph.dist_flat[pair]
        if not self._all_have_goals:
            teacher = np.where(self._has_goal, teacher, STOP)
            dist = np.where(self._has_goal, dist, np.nan)
        ints = self._ints[cur]  # (B, 2, K)
        floats = self._floats[cur]  # (B, 3, K)
        rel = floats[:, 0] - self.heading[:, None]  # both in [0, 2pi): into (-pi, pi] in two steps
        rel = np.where(rel > np.pi, rel - TWO_PI, rel)
        rel = np.where(rel <= -np.pi, rel + TWO_PI, rel)
        return PanoramicObservation(
            viewpoint=cur,
            heading=self.heading,
            elevation=self.elevation,
            view_index=self.view_index,
            candidate=ints[:, 0],
            candidate_view=ints[:, 1],
            candidate_heading=rel,
            candidate_elevation=floats[:, 1],
            candidate_distance=floats[:, 2],
            candidate_mask=self._valid[cur],
            teacher=np.where(self.ended, STOP, teacher).astype(np.int64),
            distance_to_goal=dist,
            ended=self.ended,
            step=self.steps,
        )

    # ------------------------------------------------------------------------------ results
    def trajectories(self) -> list[list[list]]:
        """Per agent, the leaderboard trajectory ``[[viewpoint_id, heading, elevation], ...]``."""
        return self.recorder.leaderboard(self.graph)

    def trajectory_indices(self) -> list[list[int]]:
        """Per agent, the global viewpoint indices visited (one per recorded step)."""
        return self.recorder.viewpoints()
