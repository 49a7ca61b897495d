"""Synthetic houses: floor plans, furniture, viewpoints, and the navigation and visibility graphs.

A house has two or three floors. Each floor is a straight hallway with rooms on both sides
(:data:`~fgr2r.data.synthetic.catalog.ROOM_KINDS`): every room opens onto the hallway through
a door, neighbouring living / dining / kitchen / family rooms also through wide openings (open
plan), and some upstairs bedrooms have an en-suite bathroom behind them. A straight flight of
stairs leaves the end of one floor's hallway and arrives at the start of the next one's.

Geometry is built in a *local* frame (metres, z up, each floor's hallway along +x) and then
rotated by a random yaw and shifted, so headings in the written files are arbitrary, as in
Matterport3D. Viewpoints (camera positions) stand about :data:`VP_SPACING` apart on a jittered
grid in the free floor space of every room and hallway, one in every doorway, and two on every
flight of stairs, :data:`CAMERA_HEIGHT` above the floor. Two viewpoints are navigable
neighbours (``unobstructed``) when they are on the same floor, at most :data:`EDGE_MAX` apart,
no wall or piece of furniture lies between them, and no third neighbour of both lies well inside the
circle on their segment (a relaxed Gabriel graph: it drops an edge that merely skips a viewpoint,
keeps the diagonals of a grid, and so keeps the degree near Matterport3D's ~4.4).
They are ``visible`` to each other when no wall lies between them and they are at most
:data:`VISIBLE_MAX` apart (plus the stairs and the landings at both ends).

Everything here is deterministic given the ``numpy.random.Generator`` passed in.
"""

from __future__ import annotations

import hashlib
import itertools
import math
from dataclasses import dataclass, field

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import connected_components

from fgr2r.data.synthetic.catalog import (
    CEILING,
    DOORWAY,
    FLOOR_PLACEMENTS,
    GROUND_OPEN,
    GROUND_OTHER,
    RAILING,
    ROOM_KINDS,
    STAIR,
    UPPER,
    ObjectSpec,
)
from fgr2r.data.synthetic.grammar import pick

FLOOR_HEIGHT = 3.0  # metres between floors
CAMERA_HEIGHT = (1.45, 1.6)  # metres above the floor, uniform (Matterport3D's tripod: ~1.5)
VP_SPACING = 1.8  # metres between grid viewpoints of a room
WALL_MARGIN = 0.45  # metres from a viewpoint to a wall
OBSTACLE_MARGIN = 0.35  # metres from a viewpoint to furniture
MIN_VP_GAP = 1.2  # metres between two viewpoints of a room
EDGE_MAX = 3.3  # metres, longest navigable edge
REPAIR_MAX = 3.5  # metres, longest edge added to reconnect a room cut off by furniture
VISIBLE_MAX = 12.0  # metres, farthest visible viewpoint
GABRIEL = 0.8  # an edge is dropped when a common neighbour k has d_ik^2 + d_kj^2 < GABRIEL * d_ij^2
DOOR_WIDTH = (0.85, 1.0)  # metres
HALL_WIDTH = (1.6, 2.2)  # metres
STAIR_RUN = (4.0, 4.8)  # metres, horizontal length of a flight
ROUND = 4  # decimals of written coordinates (0.1 mm), so files are identical across platforms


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


# ----------------------------------------------------------------------------- segments
def _orient(ax, ay, bx, by, cx, cy):
    return (bx - ax) * (cy - ay) - (by - ay) * (cx - ax)


def crosses(p: np.ndarray, q: np.ndarray, segs: np.ndarray) -> np.ndarray:
    """(N,) bool: segment p[i] -> q[i] properly crosses one of ``segs`` (M, 4) [x0, y0, x1, y1].

    Touching (an end on a wall line, as a doorway viewpoint is) is not crossing."""
    if len(segs) == 0 or len(p) == 0:
        return np.zeros(len(p), dtype=bool)
    px, py = p[:, 0:1], p[:, 1:2]
    qx, qy = q[:, 0:1], q[:, 1:2]
    ax, ay, bx, by = (segs[None, :, k] for k in range(4))
    d1 = _orient(ax, ay, bx, by, px, py)
    d2 = _orient(ax, ay, bx, by, qx, qy)
    d3 = _orient(px, py, qx, qy, ax, ay)
    d4 = _orient(px, py, qx, qy, bx, by)
    eps = 1e-9
    return ((d1 * d2 < -eps) & (d3 * d4 < -eps)).any(axis=1)


def _rect_segments(r, shrink: float = 0.0) -> list[tuple[float, float, float, float]]:
    x0, y0, x1, y1 = r[0] + shrink, r[1] + shrink, r[2] - shrink, r[3] - shrink
    return [(x0, y0, x1, y0), (x1, y0, x1, y1), (x1, y1, x0, y1), (x0, y1, x0, y0)]


def _cut(seg, axis: str, at: float, lo: float, hi: float):
    """Remove the gap [lo, hi] of a wall line from ``seg`` if ``seg`` lies on that line."""
    x0, y0, x1, y1 = seg
    if axis == "x" and abs(y0 - at) < 1e-6 and abs(y1 - at) < 1e-6:
        a, b = sorted((x0, x1))
        make = lambda u, v: (u, at, v, at)
    elif axis == "y" and abs(x0 - at) < 1e-6 and abs(x1 - at) < 1e-6:
        a, b = sorted((y0, y1))
        make = lambda u, v: (at, u, at, v)
    else:
        return [seg]
    if hi <= a or lo >= b:
        return [seg]
    out = []
    if lo > a + 1e-6:
        out.append(make(a, lo))
    if hi < b - 1e-6:
        out.append(make(hi, b))
    return out


def _overlaps(r, others, gap: float = 0.0) -> bool:
    for o in others:
        if r[0] < o[2] + gap and o[0] < r[2] + gap and r[1] < o[3] + gap and o[1] < r[3] + gap:
            return True
    return False


def _inside(pt, r) -> bool:
    return r[0] <= pt[0] <= r[2] and r[1] <= pt[1] <= r[3]


# ----------------------------------------------------------------------------- floor plans
def _floor_kinds(rng: np.random.Generator, floor: int) -> tuple[list[str], list[str]]:
    """Room kinds of one floor, (one side of the hallway, the other side), in order along it."""
    if floor == 0:
        group = list(GROUND_OPEN)
        if rng.random() < 0.5:
            group.reverse()
        if rng.random() < 0.25:
            group.append("family room")
        others = ["bathroom"] if rng.random() < 0.85 else []
        extra = [k for k in GROUND_OTHER if k not in ("bathroom", "family room")]
        rng.shuffle(extra)
        others += extra[: int(rng.integers(1, 4))]
        rng.shuffle(others)
        sides = [group, others]
    else:
        kinds = ["bedroom"] * int(rng.integers(2, 5)) + ["bathroom"] * int(rng.integers(1, 3))
        for k in UPPER[2:]:
            if rng.random() < 0.25:
                kinds.append(k)
        rng.shuffle(kinds)
        sides = [kinds[0::2], kinds[1::2]]
    if rng.random() < 0.5:
        sides.reverse()
    return sides[0], sides[1]


def _widths(rng, kinds):
    return [float(rng.uniform(*ROOM_KINDS[k].width)) for k in kinds]


class _Plan:
    """Accumulates rooms and openings of all floors."""

    def __init__(self) -> None:
        self.rooms: list[Room] = []
        self.openings: list[Opening] = []

    def room(self, kind, floor, rect) -> Room:
        r = Room(len(self.rooms), kind, floor, tuple(float(v) for v in rect))
        self.rooms.append(r)
        return r

    def opening(self, a, b, floor, axis, at, lo, hi, door) -> Opening:
        o = Opening(len(self.openings), (a, b), floor, axis, float(at), float(lo), float(hi), door)
        self.openings.append(o)
        return o


def _door_on(rng, plan, room: Room, other: Room, axis: str, at: float, lo: float, hi: float) -> None:
    width = float(rng.uniform(*DOOR_WIDTH))
    a, b = lo + 0.4 + width / 2, hi - 0.4 - width / 2
    if b < a:
        a = b = (lo + hi) / 2
    c = float(rng.uniform(a, b))
    plan.opening(room.id, other.id, room.floor, axis, at, c - width / 2, c + width / 2, True)


def _plan_floor(rng, plan: _Plan, floor: int, x0: float, stairs_down: Room | None,
                stairs_up: bool) -> tuple[Room, Room | None, float]:
    """Rooms and openings of one floor; returns (hallway, stairwell up or None, end x)."""
    north, south = _floor_kinds(rng, floor)
    filler = ["bathroom", "office", "laundry room"] if floor == 0 else ["bedroom", "office", "bathroom"]
    for _ in range(3):  # balance the two sides so that neither is stretched much
        wn, ws = _widths(rng, north), _widths(rng, south)
        if min(sum(wn), sum(ws)) >= 0.72 * max(sum(wn), sum(ws)):
            break
        (north if sum(wn) < sum(ws) else south).append(pick(rng, filler))
    length = max(sum(wn), sum(ws), 8.0)
    wn = [w * length / sum(wn) for w in wn]
    ws = [w * length / sum(ws) for w in ws]
    half = float(rng.uniform(*HALL_WIDTH)) / 2
    hall = plan.room("hallway", floor, (x0, -half, x0 + length, half))
    for kinds, widths, sign in ((north, wn, 1.0), (south, ws, -1.0)):
        x = x0
        prev: Room | None = None
        for kind, w in zip(kinds, widths):
            depth = float(rng.uniform(*ROOM_KINDS[kind].depth))
            wall = sign * half
            far = wall + sign * depth
            ensuite = kind == "bedroom" and floor > 0 and depth >= 4.4 and rng.random() < 0.4
            split = wall + sign * (depth - 2.2) if ensuite else far
            rect = (x, min(wall, split), x + w, max(wall, split))
            room = plan.room(kind, floor, rect)
            joined = False
            if prev is not None and ROOM_KINDS[kind].open_plan and ROOM_KINDS[prev.kind].open_plan \
                    and rng.random() < 0.85:
                pd = abs(prev.rect[3] - prev.rect[1]) if sign > 0 else abs(prev.rect[1] - prev.rect[3])
                span = min(depth, pd) - 0.6
                if span >= 1.4:
                    length_open = span * float(rng.uniform(0.6, 1.0))
                    start = float(rng.uniform(0.3, 0.3 + span - length_open))
                    a, b = sorted((wall + sign * start, wall + sign * (start + length_open)))
                    plan.opening(prev.id, room.id, floor, "y", x, a, b, False)
                    joined = True
            if not joined or rng.random() < 0.6:
                _door_on(rng, plan, room, hall, "x", wall, x, x + w)
            if ensuite:
                bath = plan.room("bathroom", floor, (x, min(split, far), x + w, max(split, far)))
                _door_on(rng, plan, bath, room, "x", split, x, x + w)
            prev = room
            x += w
    stairwell = None
    if stairs_up:
        run = float(rng.uniform(*STAIR_RUN))
        stairwell = plan.room("stairs", floor, (x0 + length, -half, x0 + length + run, half))
        plan.opening(hall.id, stairwell.id, floor, "y", x0 + length, -half, half, False)
    if stairs_down is not None:
        plan.opening(hall.id, stairs_down.id, floor, "y", x0, -half, half, False)
    return hall, stairwell, x0 + length + (stairwell.rect[2] - stairwell.rect[0] if stairwell else 0.0)


def _walls(plan: _Plan, floor: int) -> np.ndarray:
    segs = []
    for r in plan.rooms:
        if r.floor == floor:
            segs += _rect_segments(r.rect)
    for o in plan.openings:
        if o.floor != floor:
            continue
        segs = [piece for s in segs for piece in _cut(s, o.axis, o.at, o.lo, o.hi)]
    return np.array(segs, dtype=np.float64).reshape(-1, 4)


def _mark_exterior(plan: _Plan) -> None:
    for r in plan.rooms:
        x0, y0, x1, y1 = r.rect
        sides = {"s": ("x", y0, x0, x1), "n": ("x", y1, x0, x1), "w": ("y", x0, y0, y1), "e": ("y", x1, y0, y1)}
        ext = []
        for name, (axis, at, lo, hi) in sides.items():
            shared = False
            for o in plan.rooms:
                if o.id == r.id or o.floor != r.floor:
                    continue
                ox0, oy0, ox1, oy1 = o.rect
                if axis == "x" and (abs(oy0 - at) < 1e-6 or abs(oy1 - at) < 1e-6):
                    shared |= min(hi, ox1) - max(lo, ox0) > 0.3
                if axis == "y" and (abs(ox0 - at) < 1e-6 or abs(ox1 - at) < 1e-6):
                    shared |= min(hi, oy1) - max(lo, oy0) > 0.3
            if not shared:
                ext.append(name)
        r.exterior = tuple(ext)


# ----------------------------------------------------------------------------- furniture
def _side_line(rect, side):
    """(axis, at, lo, hi, inward sign) of a room side."""
    x0, y0, x1, y1 = rect
    return {"s": ("x", y0, x0, x1, 1.0), "n": ("x", y1, x0, x1, -1.0),
            "w": ("y", x0, y0, y1, 1.0), "e": ("y", x1, y0, y1, -1.0)}[side]


def _footprint(rect, side, along, w, d, inset=0.0):
    axis, at, _, _, inward = _side_line(rect, side)
    a0, a1 = along - w / 2, along + w / 2
    b0, b1 = sorted((at + inward * inset, at + inward * (inset + d)))
    return (a0, b0, a1, b1) if axis == "x" else (b0, a0, b1, a1)


class _Furnisher:
    """Places the objects of one room; tracks floor footprints and what hangs on each wall."""

    def __init__(self, rng, room: Room, openings: list[Opening], fz: float, objects: list[Obj]):
        self.rng, self.room, self.fz, self.objects = rng, room, fz, objects
        self.floor_taken: list[tuple] = []  # footprints of floor objects and door clearances
        self.wall_taken: dict[str, list[tuple[float, float]]] = {s: [] for s in "nsew"}
        for o in openings:
            for side in "nsew":
                axis, at, lo, hi, _inward = _side_line(room.rect, side)
                if axis == o.axis and abs(at - o.at) < 1e-6 and o.lo < hi and o.hi > lo:
                    self.wall_taken[side].append((o.lo - 0.3, o.hi + 0.3))
                    self.floor_taken.append(_footprint(room.rect, side, (o.lo + o.hi) / 2,
                                                       o.hi - o.lo + 0.6, 1.0))

    def _add(self, spec: ObjectSpec, box, side=None, along=None, blocks_wall: bool = False) -> Obj:
        obj = Obj(len(self.objects), spec.name, spec.phrases, spec.landmark, (self.room.id,),
                  self.room.floor, tuple(float(v) for v in box), spec.obstacle and spec.place in FLOOR_PLACEMENTS)
        self.objects.append(obj)
        if obj.obstacle:
            self.floor_taken.append(box[0:2] + box[3:5])
        if blocks_wall:
            w = box[3] - box[0] if side in "ns" else box[4] - box[1]
            self.wall_taken[side].append((along - w / 2, along + w / 2))
        for child in spec.children:
            if self.rng.random() < child.prob:
                for _ in range(int(self.rng.integers(child.count[0], child.count[1] + 1))):
                    self.place(child, parent=(obj, side, along))
        return obj

    def _free_on_wall(self, side, along, w) -> bool:
        _, _, lo, hi, _ = _side_line(self.room.rect, side)
        if along - w / 2 < lo + 0.05 or along + w / 2 > hi - 0.05:
            return False
        return all(along + w / 2 <= a or along - w / 2 >= b for a, b in self.wall_taken[side])

    def _box(self, foot, z0, h):
        return (foot[0], foot[1], self.fz + z0, foot[2], foot[3], self.fz + z0 + h)

    def place(self, spec: ObjectSpec, parent=None) -> None:
        rng, rect = self.rng, self.room.rect
        w, d, h = spec.size
        for _ in range(30):
            if spec.place in ("wall", "hung", "window"):
                sides = list(self.room.exterior) if spec.place == "window" else list("nsew")
                if self.room.kind == "hallway" and spec.place == "wall":
                    sides = ["n", "s"]
                if not sides:
                    return
                side = pick(rng, sides)
                _, _, lo, hi, _ = _side_line(rect, side)
                if hi - lo < w + 0.2:
                    continue
                along = float(rng.uniform(lo + w / 2 + 0.1, hi - w / 2 - 0.1))
                foot = _footprint(rect, side, along, w, d)
                if spec.place == "wall":
                    if _overlaps(foot, self.floor_taken):
                        continue
                    # tall furniture leaves no room for a picture or window behind it
                    self._add(spec, self._box(foot, spec.z, h), side, along, blocks_wall=h > 1.2)
                    return
                if not self._free_on_wall(side, along, w):
                    continue
                self._add(spec, self._box(foot, spec.z, h), side, along, blocks_wall=True)
                return
            if spec.place == "corner":
                cx = pick(rng, (0, 1))
                cy = pick(rng, (0, 1))
                x = rect[0] + 0.05 if cx == 0 else rect[2] - 0.05 - w
                y = rect[1] + 0.05 if cy == 0 else rect[3] - 0.05 - d
                foot = (x, y, x + w, y + d)
                if _overlaps(foot, self.floor_taken):
                    continue
                self._add(spec, self._box(foot, spec.z, h))
                return
            if spec.place == "centre":  # long side along the room's long side
                mx, my = (rect[0] + rect[2]) / 2, (rect[1] + rect[3]) / 2
                sx, sy = (w, d) if rect[2] - rect[0] >= rect[3] - rect[1] else (d, w)
                x = mx + float(rng.uniform(-0.4, 0.4))
                y = my + float(rng.uniform(-0.4, 0.4))
                foot = (x - sx / 2, y - sy / 2, x + sx / 2, y + sy / 2)
                if foot[0] < rect[0] + 0.3 or foot[2] > rect[2] - 0.3 or foot[1] < rect[1] + 0.3 \
                        or foot[3] > rect[3] - 0.3 or (spec.obstacle and _overlaps(foot, self.floor_taken)):
                    continue
                self._add(spec, self._box(foot, spec.z, h))
                return
            if spec.place == "ceiling":
                x = float(rng.uniform(0.3, 0.7)) * (rect[2] - rect[0]) + rect[0]
                y = float(rng.uniform(0.3, 0.7)) * (rect[3] - rect[1]) + rect[1]
                self._add(spec, self._box((x - w / 2, y - d / 2, x + w / 2, y + d / 2), spec.z, h))
                return
            if parent is not None:
                if self._place_child(spec, *parent):
                    return
                if spec.place in ("on", "above", "cover", "over"):
                    return  # deterministic placements: a second try would be the same
            else:
                return

    def _place_child(self, spec: ObjectSpec, parent: Obj, side, along) -> bool:
        rng, rect = self.rng, self.room.rect
        w, d, h = spec.size
        px0, py0, _pz0, px1, py1, pz1 = parent.box
        ptop = pz1 - self.fz
        if spec.place == "on":
            cx = float(rng.uniform(px0 + w / 2, max(px0 + w / 2, px1 - w / 2)))
            cy = float(rng.uniform(py0 + d / 2, max(py0 + d / 2, py1 - d / 2)))
            self._add(spec, self._box((cx - w / 2, cy - d / 2, cx + w / 2, cy + d / 2), ptop, h))
            return True
        if spec.place == "over":
            cx, cy = (px0 + px1) / 2, (py0 + py1) / 2
            self._add(spec, self._box((cx - w / 2, cy - d / 2, cx + w / 2, cy + d / 2), CEILING - 0.1 - h, h))
            return True
        wall_side = side or self._wall_of(parent)
        if spec.place in ("above", "cover", "beside") and wall_side is None:
            return False
        if spec.place == "above":
            z0 = min(ptop + 0.25, CEILING - h - 0.05)
            a = along if along is not None else self._along(parent, wall_side)
            self._add(spec, self._box(_footprint(rect, wall_side, a, w, d), z0, h))
            return True
        if spec.place == "cover":
            a = along if along is not None else self._along(parent, wall_side)
            self._add(spec, self._box(_footprint(rect, wall_side, a, w, d, inset=0.06), spec.z, h))
            return True
        if spec.place == "beside":
            a = self._along(parent, wall_side)
            pw = (px1 - px0) if wall_side in "ns" else (py1 - py0)
            for sgn in rng.permutation([-1.0, 1.0]):
                c = a + sgn * (pw / 2 + w / 2 + 0.05)
                foot = _footprint(rect, wall_side, c, w, d)
                _, _, lo, hi, _ = _side_line(rect, wall_side)
                if c - w / 2 < lo + 0.05 or c + w / 2 > hi - 0.05:
                    continue
                if spec.obstacle and _overlaps(foot, self.floor_taken):
                    continue
                self._add(spec, self._box(foot, spec.z, h))
                return True
            return False
        if spec.place == "around":
            slots = []
            against = self._wall_of(parent)
            for s in "nsew":
                if s == against:
                    continue
                if s in "ns":
                    n = max(1, int((px1 - px0) // 0.65))
                    y = py1 + 0.1 + d / 2 if s == "n" else py0 - 0.1 - d / 2
                    slots += [(px0 + (k + 0.5) * (px1 - px0) / n, y) for k in range(n)]
                else:
                    n = max(1, int((py1 - py0) // 0.65))
                    x = px1 + 0.1 + w / 2 if s == "e" else px0 - 0.1 - w / 2
                    slots += [(x, py0 + (k + 0.5) * (py1 - py0) / n) for k in range(n)]
            for k in rng.permutation(len(slots)):
                cx, cy = slots[int(k)]
                foot = (cx - w / 2, cy - d / 2, cx + w / 2, cy + d / 2)
                if foot[0] < rect[0] or foot[2] > rect[2] or foot[1] < rect[1] or foot[3] > rect[3]:
                    continue
                if _overlaps(foot, self.floor_taken):
                    continue
                self._add(spec, self._box(foot, spec.z, h))
                return True
            return False
        return False

    def _wall_of(self, obj: Obj):
        x0, y0, _, x1, y1, _ = obj.box
        rect = self.room.rect
        for side, hit in (("s", abs(y0 - rect[1]) < 1e-6), ("n", abs(y1 - rect[3]) < 1e-6),
                          ("w", abs(x0 - rect[0]) < 1e-6), ("e", abs(x1 - rect[2]) < 1e-6)):
            if hit:
                return side
        return None

    def _along(self, obj: Obj, side) -> float:
        x0, y0, _, x1, y1, _ = obj.box
        return (x0 + x1) / 2 if side in "ns" else (y0 + y1) / 2


def _furnish(rng, plan: _Plan, objects: list[Obj]) -> None:
    for room in plan.rooms:
        if room.kind == "stairs":
            continue
        ops = [o for o in plan.openings if room.id in o.rooms]
        f = _Furnisher(rng, room, ops, room.floor * FLOOR_HEIGHT, objects)
        for spec in ROOM_KINDS[room.kind].objects:
            if rng.random() >= spec.prob:
                continue
            for _ in range(int(rng.integers(spec.count[0], spec.count[1] + 1))):
                f.place(spec)


def _fixtures(plan: _Plan, objects: list[Obj], stairs: list[tuple[Room, Room, Room]]) -> None:
    """Doorways and stairs: objects of the floor plan itself."""
    for o in plan.openings:
        if not o.door:
            continue
        fz = o.floor * FLOOR_HEIGHT
        t = DOORWAY.size[1] / 2
        if o.axis == "x":
            box = (o.lo, o.at - t, fz, o.hi, o.at + t, fz + DOORWAY.size[2])
        else:
            box = (o.at - t, o.lo, fz, o.at + t, o.hi, fz + DOORWAY.size[2])
        objects.append(Obj(len(objects), DOORWAY.name, DOORWAY.phrases, False, o.rooms, o.floor, box, False))
    for well, below, above in stairs:
        x0, y0, x1, y1 = well.rect
        fz = well.floor * FLOOR_HEIGHT
        rooms = (well.id, below.id, above.id)
        for k in range(3):  # three flights' worth of steps, each as high as its top step
            box = (x0 + k * (x1 - x0) / 3, y0 + 0.05, fz, x0 + (k + 1) * (x1 - x0) / 3, y1 - 0.05,
                   fz + (k + 1) * FLOOR_HEIGHT / 3)
            objects.append(Obj(len(objects), STAIR.name, STAIR.phrases, True, rooms, well.floor, box, False))
        box = (x0, y1 - 0.1, fz + RAILING.size[2], x1, y1 - 0.05, fz + FLOOR_HEIGHT + RAILING.size[2])
        objects.append(Obj(len(objects), RAILING.name, RAILING.phrases, False, rooms, well.floor, box, False))


# ----------------------------------------------------------------------------- viewpoints
def _room_viewpoints(rng, room: Room, obstacles: list[tuple], doors: list[tuple[float, float]]) -> list[tuple]:
    x0, y0, x1, y1 = room.rect
    inner = (x0 + WALL_MARGIN, y0 + WALL_MARGIN, x1 - WALL_MARGIN, y1 - WALL_MARGIN)
    grown = [(o[0] - OBSTACLE_MARGIN, o[1] - OBSTACLE_MARGIN, o[2] + OBSTACLE_MARGIN, o[3] + OBSTACLE_MARGIN)
             for o in obstacles]
    placed: list[tuple] = []

    def free(p) -> bool:
        if not _inside(p, inner) or any(_inside(p, g) for g in grown):
            return False
        if any(math.dist(p, q) < MIN_VP_GAP for q in placed):
            return False
        return all(math.dist(p, q) >= 1.0 for q in doors)

    nx = max(1, round((x1 - x0 - 0.4) / VP_SPACING))
    ny = max(1, round((y1 - y0 - 0.4) / VP_SPACING))
    for i in range(nx):
        for j in range(ny):
            c = (x0 + (i + 0.5) * (x1 - x0) / nx + float(rng.uniform(-0.2, 0.2)),
                 y0 + (j + 0.5) * (y1 - y0) / ny + float(rng.uniform(-0.2, 0.2)))
            if free(c):
                placed.append(c)
                continue
            options = [(c[0] + r * math.cos(a), c[1] + r * math.sin(a))
                       for r in (0.3, 0.6, 0.9) for a in np.linspace(0, 2 * math.pi, 8, endpoint=False)]
            for p in options:
                if free(p):
                    placed.append(p)
                    break
    if not placed:  # a small room full of furniture: the free point nearest its middle
        mx, my = (x0 + x1) / 2, (y0 + y1) / 2
        grid = [(x, y) for x in np.arange(inner[0], inner[2] + 1e-9, 0.2) for y in np.arange(inner[1], inner[3] + 1e-9, 0.2)]
        grid.sort(key=lambda p: (p[0] - mx) ** 2 + (p[1] - my) ** 2)
        for p in grid:
            if free(p):
                placed.append((float(p[0]), float(p[1])))
                break
    if not placed:
        raise _Retry(f"no free floor in {room.kind} {room.id}")
    return placed


# ----------------------------------------------------------------------------- graphs
def _floor_edges(xy: np.ndarray, walls: np.ndarray, blocks: np.ndarray) -> np.ndarray:
    """Navigable edges among one floor's viewpoints: (N, N) bool (see the module docstring)."""
    n = len(xy)
    d2 = ((xy[:, None] - xy[None]) ** 2).sum(-1)
    ii, jj = np.triu_indices(n, 1)
    near = d2[ii, jj] <= EDGE_MAX ** 2
    ii, jj = ii[near], jj[near]
    ok = ~crosses(xy[ii], xy[jj], np.concatenate([walls, blocks]))
    cand = np.zeros((n, n), dtype=bool)
    cand[ii[ok], jj[ok]] = True
    cand |= cand.T
    inside = cand[:, None, :] & cand[None, :, :] & (d2[:, None, :] + d2[None, :, :] < GABRIEL * d2[:, :, None])
    return cand & ~inside.any(-1)


def _visible_pairs(xy: np.ndarray, walls: np.ndarray) -> np.ndarray:
    n = len(xy)
    ii, jj = np.triu_indices(n, 1)
    near = ((xy[ii] - xy[jj]) ** 2).sum(-1) <= VISIBLE_MAX ** 2
    ii, jj = ii[near], jj[near]
    ok = ~crosses(xy[ii], xy[jj], walls)
    vis = np.zeros((n, n), dtype=bool)
    vis[ii[ok], jj[ok]] = True
    return vis | vis.T


def _reconnect(adj: np.ndarray, xy: np.ndarray, floor_of: np.ndarray, walls: dict[int, np.ndarray]) -> None:
    """Join components cut off by furniture with the shortest wall-free edge (<= REPAIR_MAX)."""
    while True:
        ncomp, label = connected_components(csr_matrix(adj), directed=False)
        if ncomp == 1:
            return
        main = np.bincount(label).argmax()
        a = np.flatnonzero(label == main)
        b = np.flatnonzero(label != main)
        d = np.linalg.norm(xy[a][:, None] - xy[b][None], axis=-1)
        d[floor_of[a][:, None] != floor_of[b][None]] = np.inf
        for flat in np.argsort(d, axis=None):
            i, j = np.unravel_index(flat, d.shape)
            if d[i, j] > REPAIR_MAX:
                raise _Retry("a part of the house cannot be reached")
            p, q = a[i], b[j]
            if not crosses(xy[[p]], xy[[q]], walls[int(floor_of[p])])[0]:
                adj[p, q] = adj[q, p] = True
                break


def viewpoint_id(scan: str, k: int) -> str:
    """32 hex digits, like Matterport3D's, unique per (scan, viewpoint)."""
    return hashlib.sha1(f"{scan}:{k}".encode()).hexdigest()[:32]


def build_house(scan: str, rng: np.random.Generator, num_floors: int | None = None) -> House:
    """Draw one house from ``rng`` (2 floors, or 3 with probability 0.4, unless given)."""
    for _ in range(50):
        try:
            return _build(scan, rng, num_floors)
        except _Retry:
            continue
    raise RuntimeError(f"could not draw a connected house for {scan}")


def _build(scan: str, rng: np.random.Generator, num_floors: int | None) -> House:
    floors = num_floors or (3 if rng.random() < 0.4 else 2)
    plan = _Plan()
    halls: list[Room] = []
    stairs: list[tuple[Room, Room, Room]] = []
    x0, well = 0.0, None
    for f in range(floors):
        hall, new_well, x_end = _plan_floor(rng, plan, f, x0, well, f < floors - 1)
        if well is not None:
            stairs.append((well, halls[-1], hall))
        halls.append(hall)
        well, x0 = new_well, x_end
    _mark_exterior(plan)
    objects: list[Obj] = []
    _furnish(rng, plan, objects)
    _fixtures(plan, objects, stairs)
    walls = {f: _walls(plan, f) for f in range(floors)}

    vps: list[Viewpoint] = []
    for o in plan.openings:
        if o.door:
            vps.append(Viewpoint("door", o.rooms[0], o.floor, o.centre, o.floor * FLOOR_HEIGHT, 0.0, o.id))
    for room in plan.rooms:
        if room.kind == "stairs":
            continue
        obstacles = [ob.box[0:2] + ob.box[3:5] for ob in objects if ob.obstacle and room.id in ob.rooms]
        doors = [v.xy for v in vps if v.kind == "door" and room.id in plan.openings[v.opening].rooms]
        for p in _room_viewpoints(rng, room, obstacles, doors):
            vps.append(Viewpoint("room", room.id, room.floor, (float(p[0]), float(p[1])), room.floor * FLOOR_HEIGHT, 0.0))
    for well_room, below, above in stairs:
        # two viewpoints on the flight, evenly spaced between the hallway ends it joins
        x0w, y0w, x1w, y1w = well_room.rect
        bottom = max(v.xy[0] for v in vps if v.kind == "room" and v.room == below.id)
        top = min(v.xy[0] for v in vps if v.kind == "room" and v.room == above.id)
        for k in (1, 2):
            x = bottom + k * (top - bottom) / 3 + float(rng.uniform(-0.1, 0.1))
            x = min(max(x, x0w + 0.3), x1w - 0.3)
            y = (y0w + y1w) / 2 + float(rng.uniform(-0.1, 0.1))
            vps.append(Viewpoint("stair", well_room.id, well_room.floor, (x, y),
                                 well_room.floor * FLOOR_HEIGHT + FLOOR_HEIGHT * (x - x0w) / (x1w - x0w), 0.0))
    for v in vps:
        v.height = round(float(rng.uniform(*CAMERA_HEIGHT)), ROUND)
    # one viewpoint that is not included (Matterport3D has a few): no edges, no objects
    if rng.random() < 0.5:
        host = pick(rng, [k for k, v in enumerate(vps) if v.kind == "room"])
        v = vps[host]
        vps.insert(int(rng.integers(len(vps) + 1)),
                   Viewpoint("room", v.room, v.floor, (v.xy[0] + 0.6, v.xy[1]), v.z_floor, v.height, included=False))

    yaw = float(rng.uniform(0, 2 * math.pi))
    offset = (float(rng.uniform(-10, 10)), float(rng.uniform(-10, 10)), float(rng.uniform(-0.5, 0.5)))
    house = House(scan, plan.rooms, plan.openings, objects, vps, [viewpoint_id(scan, k) for k in range(len(vps))],
                  np.zeros((len(vps), 3)), np.zeros((len(vps), len(vps)), bool), np.zeros((len(vps), len(vps)), bool),
                  yaw, offset, walls)
    local = np.array([[v.xy[0], v.xy[1], v.z_floor + v.height] for v in vps])
    house.positions = np.round(house.to_world(local), ROUND)
    _connect(house)
    return house


def _connect(house: House) -> None:
    """Fill ``adjacency`` and ``visible`` from the local geometry (see the module docstring)."""
    vps = house.viewpoints
    n = len(vps)
    xy = np.array([v.xy for v in vps], dtype=np.float64)
    inc = house.included
    floor_of = np.array([v.floor for v in vps])
    flat = np.array([v.kind != "stair" for v in vps]) & inc
    adj = np.zeros((n, n), dtype=bool)
    vis = np.zeros((n, n), dtype=bool)
    for f, walls in house.walls.items():
        idx = np.flatnonzero(flat & (floor_of == f))
        blocks = np.array([s for o in house.objects if o.obstacle and o.floor == f
                           for s in _rect_segments(o.box[0:2] + o.box[3:5], shrink=0.05)]).reshape(-1, 4)
        adj[np.ix_(idx, idx)] = _floor_edges(xy[idx], walls, blocks)
        vis[np.ix_(idx, idx)] = _visible_pairs(xy[idx], walls)
    # stairs: bottom landing - steps - top landing, seen from the hallway ends around them
    rooms = house.rooms
    for well in (r for r in rooms if r.kind == "stairs"):
        steps = sorted((k for k, v in enumerate(vps) if v.kind == "stair" and v.room == well.id),
                       key=lambda k: vps[k].xy[0])
        below = [k for k, v in enumerate(vps) if v.included and v.kind == "room" and rooms[v.room].kind == "hallway"
                 and v.floor == well.floor]
        above = [k for k, v in enumerate(vps) if v.included and v.kind == "room" and rooms[v.room].kind == "hallway"
                 and v.floor == well.floor + 1]
        bottom = max(below, key=lambda k: vps[k].xy[0])
        top = min(above, key=lambda k: vps[k].xy[0])
        chain = [bottom] + steps + [top]
        for a, b in itertools.pairwise(chain):
            adj[a, b] = adj[b, a] = True
        near = [k for k in below if math.dist(vps[k].xy, vps[bottom].xy) < 6.0] + \
               [k for k in above if math.dist(vps[k].xy, vps[top].xy) < 6.0]
        group = sorted(set(near) | set(steps))
        vis[np.ix_(group, group)] = True
    idx = np.flatnonzero(inc)
    sub = adj[np.ix_(idx, idx)]
    _reconnect(sub, xy[idx], floor_of[idx], house.walls)
    adj[np.ix_(idx, idx)] = sub
    vis |= adj
    np.fill_diagonal(vis, False)
    np.fill_diagonal(adj, False)
    house.adjacency, house.visible = adj, vis

