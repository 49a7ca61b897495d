"""Drawing a house (:func:`build_house`): the floor plan, its furniture, the viewpoints (a jittered
grid in every room, one per doorway, two per flight of stairs), a random yaw and offset, and the
graphs."""

from __future__ import annotations

import hashlib
import math

import numpy as np

from fgr2r.data.synthetic.grammar import pick
from fgr2r.data.synthetic.house.furniture import _fixtures, _furnish
from fgr2r.data.synthetic.house.geometry import _inside
from fgr2r.data.synthetic.house.graphs import _connect
from fgr2r.data.synthetic.house.parts import (
    FLOOR_HEIGHT,
    House,
    Obj,
    Room,
    Viewpoint,
    _Retry,
)
from fgr2r.data.synthetic.house.plan import _mark_exterior, _Plan, _plan_floor, _walls

CAMERA_HEIGHT = (1.45, 1.6)  # metres above the floor, uniform (Matterport3D's tripod: ~1.5)
VP_SPACING = 1.8  # metres between grid viewpoints of a room
WALL_MARGIN = 0.45  # metres from a viewpoint to a wall
OBSTACLE_MARGIN = 0.35  # metres from a viewpoint to furniture
MIN_VP_GAP = 1.2  # metres between two viewpoints of a room


ROUND = 4  # decimals of written coordinates (0.1 mm), so files are identical across platforms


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
