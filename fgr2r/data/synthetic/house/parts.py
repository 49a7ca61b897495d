"""A synthetic house and its parts: :class:`Room`, :class:`Opening`, :class:`Obj` (furniture and
fixtures), :class:`Viewpoint` and the :class:`House` that holds them with its graphs and its
local -> world transform."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

FLOOR_HEIGHT = 3.0  # metres between floors


class _Retry(Exception):
    """This draw of a house is unusable (a room cut off): draw again from the same stream."""


@dataclass
class Room:
    id: int
    kind: str  # a key of ROOM_KINDS, or "stairs"
    floor: int
    rect: tuple[float, float, float, float]  # x0, y0, x1, y1, local frame, metres
    exterior: tuple[str, ...] = ()  # sides ('n', 's', 'e', 'w') on the outside of the house


@dataclass
class Opening:
    """A door (with a viewpoint in it) or a wide opening in the wall between two rooms."""

    id: int
    rooms: tuple[int, int]
    floor: int
    axis: str  # 'x': the wall runs along x at y = at; 'y': along y at x = at
    at: float
    lo: float  # the gap along the wall, metres
    hi: float
    door: bool

    @property
    def centre(self) -> tuple[float, float]:
        mid = 0.5 * (self.lo + self.hi)
        return (mid, self.at) if self.axis == "x" else (self.at, mid)


@dataclass
class Obj:
    """A piece of furniture or fixture: an axis-aligned box in the local frame."""

    id: int
    name: str  # real vocabulary name
    words: tuple[str, ...]  # how instructions name it
    landmark: bool
    rooms: tuple[int, ...]  # rooms it belongs to (a doorway: both; stairs: stairwell + landings)
    floor: int
    box: tuple[float, float, float, float, float, float]  # x0, y0, z0, x1, y1, z1 local, metres
    obstacle: bool


@dataclass
class Viewpoint:
    kind: str  # 'room' (also hallways), 'door', 'stair'
    room: int  # the room it stands in (a door: the opening's first room)
    floor: int
    xy: tuple[float, float]  # local frame
    z_floor: float  # local height of the floor under it (a stair: the step), metres
    height: float  # camera above that floor, metres
    opening: int = -1  # the opening of a door viewpoint
    included: bool = True


@dataclass
class House:
    """One synthetic scan. ``positions`` etc. are over *all* viewpoints (file order), world frame."""

    scan: str
    rooms: list[Room]
    openings: list[Opening]
    objects: list[Obj]
    viewpoints: list[Viewpoint]
    ids: list[str]  # viewpoint ids (32 hex digits)
    positions: np.ndarray  # (V, 3) world camera positions, rounded to ROUND decimals
    adjacency: np.ndarray  # (V, V) bool, symmetric, False for excluded viewpoints
    visible: np.ndarray  # (V, V) bool, symmetric
    yaw: float  # radians, local -> world rotation about z (counter-clockwise)
    offset: tuple[float, float, float]  # local -> world translation, metres
    walls: dict[int, np.ndarray] = field(default_factory=dict)  # floor -> (M, 4) local segments

    def to_world(self, xyz: np.ndarray) -> np.ndarray:
        """Local (..., 3) points -> world (..., 3), metres."""
        xyz = np.asarray(xyz, dtype=np.float64)
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        out = np.empty_like(xyz)
        out[..., 0] = c * xyz[..., 0] - s * xyz[..., 1] + self.offset[0]
        out[..., 1] = s * xyz[..., 0] + c * xyz[..., 1] + self.offset[1]
        out[..., 2] = xyz[..., 2] + self.offset[2]
        return out

    def to_local(self, xyz: np.ndarray) -> np.ndarray:
        """World (..., 3) points -> local (..., 3), metres (the inverse of :meth:`to_world`)."""
        xyz = np.asarray(xyz, dtype=np.float64)
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        dx, dy = xyz[..., 0] - self.offset[0], xyz[..., 1] - self.offset[1]
        out = np.empty_like(xyz)
        out[..., 0] = c * dx + s * dy
        out[..., 1] = -s * dx + c * dy
        out[..., 2] = xyz[..., 2] - self.offset[2]
        return out

    def object_corners(self, obj: Obj) -> np.ndarray:
        """(8, 3) world corners of an object's box."""
        x0, y0, z0, x1, y1, z1 = obj.box
        local = np.array([[x, y, z] for x in (x0, x1) for y in (y0, y1) for z in (z0, z1)])
        return self.to_world(local)

    def object_centre(self, obj: Obj) -> np.ndarray:
        """(3,) world centre of an object's box."""
        x0, y0, z0, x1, y1, z1 = obj.box
        return self.to_world(np.array([(x0 + x1) / 2, (y0 + y1) / 2, (z0 + z1) / 2]))

    @property
    def object_centres(self) -> np.ndarray:
        """(O, 3) world centres of all objects (cached)."""
        if getattr(self, "_centres", None) is None or len(self._centres) != len(self.objects):
            boxes = np.array([o.box for o in self.objects], dtype=np.float64).reshape(-1, 6)
            self._centres = self.to_world(0.5 * (boxes[:, :3] + boxes[:, 3:]))
        return self._centres

    def room_kind(self, room: int) -> str:
        return self.rooms[room].kind

    def vp_rooms(self, v: int) -> tuple[int, ...]:
        """The rooms a viewpoint stands in (two for a doorway)."""
        vp = self.viewpoints[v]
        if vp.kind == "door":
            return self.openings[vp.opening].rooms
        return (vp.room,)

    @property
    def included(self) -> np.ndarray:
        return np.array([vp.included for vp in self.viewpoints], dtype=bool)
