"""Floor plans: the rooms of each floor along its hallway, their doors and open-plan openings,
the stairwells between floors, the walls left standing and the sides on the outside."""

from __future__ import annotations

import numpy as np

from fgr2r.data.synthetic.catalog import (
    GROUND_OPEN,
    GROUND_OTHER,
    ROOM_KINDS,
    UPPER,
)
from fgr2r.data.synthetic.grammar import pick
from fgr2r.data.synthetic.house.geometry import _cut, _rect_segments
from fgr2r.data.synthetic.house.parts import Opening, Room

DOOR_WIDTH = (0.85, 1.0)  # metres
HALL_WIDTH = (1.6, 2.2)  # metres
STAIR_RUN = (4.0, 4.8)  # metres, horizontal length of a flight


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
