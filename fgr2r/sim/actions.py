"""Per-agent choices on top of the panoramic observation: where STOP goes, and angle features.

The four official agents differ here (each one's ``env.py``): Speaker-Follower and
Self-Monitoring put STOP first, EnvDrop last; Speaker-Follower and Self-Monitoring lay angles out
as four blocks of 32 (sin h, cos h, sin e, cos e), EnvDrop interleaves them.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fgr2r.data.features import NUM_VIEWS, VIEW_ELEVATIONS, VIEW_HEADINGS  # noqa: F401 (re-exported)
from fgr2r.sim.panoramic import STOP, PanoramicObservation


def panorama_angles(heading: np.ndarray, elevation: np.ndarray | None = None):
    """Angles of the 36 view centres relative to the agent: heading (B, 36) in [0, 2pi) and
    elevation (B, 36), relative to the agent's elevation when given, else to the horizon."""
    rel_h = np.mod(VIEW_HEADINGS[None, :] - np.asarray(heading)[:, None], 2 * np.pi)
    rel_e = np.broadcast_to(VIEW_ELEVATIONS, rel_h.shape)
    if elevation is not None:
        rel_e = rel_e - np.asarray(elevation)[:, None]
    return rel_h, rel_e


def angle_features(heading, elevation, layout: str = "blocks", repeat: int = 32):
    """Angle features (..., 4 * repeat) from angles (...) in radians, numpy or torch alike.

    ``blocks``: [sin h] * repeat + [cos h] * repeat + [sin e] * repeat + [cos e] * repeat;
    ``interleaved``: [sin h, cos h, sin e, cos e] * repeat.
    """
    try:
        import torch

        is_torch = isinstance(heading, torch.Tensor)
    except ImportError:  # numpy-only use of the simulator
        is_torch = False
    xp = torch if is_torch else np
    parts = xp.stack([xp.sin(heading), xp.cos(heading), xp.sin(elevation), xp.cos(elevation)], -1)  # (..., 4)
    if layout == "blocks":
        # (..., 4, repeat) -> (..., 4 * repeat): each quantity repeated in its own block
        blocks = parts[..., None].expand(*parts.shape, repeat) if is_torch else \
            np.broadcast_to(parts[..., None], (*parts.shape, repeat))
        return blocks.reshape(*parts.shape[:-1], 4 * repeat)
    if layout == "interleaved":
        # (..., repeat, 4) -> (..., 4 * repeat): the four quantities side by side, repeated
        tiles = parts[..., None, :].expand(*parts.shape[:-1], repeat, 4) if is_torch else \
            np.broadcast_to(parts[..., None, :], (*parts.shape[:-1], repeat, 4))
        return tiles.reshape(*parts.shape[:-1], 4 * repeat)
    raise ValueError(f"unknown angle layout '{layout}'; known: blocks, interleaved")


@dataclass(frozen=True)
class Candidates:
    """Candidates with STOP inserted: K + 1 columns. STOP has viewpoint -1 and view -1 (a zero
    feature), angles 0, and is always valid."""

    viewpoint: np.ndarray  # (B, K+1) int64
    view: np.ndarray  # (B, K+1) int64
    heading: np.ndarray  # (B, K+1) float64, relative to the agent
    elevation: np.ndarray  # (B, K+1) float64
    mask: np.ndarray  # (B, K+1) bool
    teacher: np.ndarray  # (B,) int64 column of the teacher action
    stop_index: int  # the STOP column


@dataclass(frozen=True)
class StopLayout:
    """Where STOP goes among the candidates: ``first`` (column 0) or ``last`` (column K)."""

    stop: str = "first"

    def __post_init__(self):
        if self.stop not in ("first", "last"):
            raise ValueError(f"unknown STOP position '{self.stop}'; known: first, last")

    def arrange(self, obs: PanoramicObservation) -> Candidates:
        b, k = obs.candidate.shape
        col = np.zeros((b, 1))

        def put(stop_value, values):
            stop = np.broadcast_to(np.asarray(stop_value, dtype=values.dtype), (b, 1))
            return np.concatenate([stop, values] if self.stop == "first" else [values, stop], 1)

        stop_index = 0 if self.stop == "first" else k
        offset = 1 if self.stop == "first" else 0
        teacher = np.where(obs.teacher == STOP, stop_index, obs.teacher + offset)
        return Candidates(
            viewpoint=put(-1, obs.candidate),
            view=put(-1, obs.candidate_view),
            heading=put(col, obs.candidate_heading),
            elevation=put(col, obs.candidate_elevation),
            mask=put(True, obs.candidate_mask),
            teacher=teacher.astype(np.int64),
            stop_index=stop_index,
        )

    def to_env(self, choice: np.ndarray, num_candidates: int) -> np.ndarray:
        """A chosen column (B,) -> the environment's action: neighbour slot, or -1 for STOP."""
        choice = np.asarray(choice, dtype=np.int64)
        if self.stop == "first":
            return choice - 1
        return np.where(choice == num_candidates, STOP, choice)
