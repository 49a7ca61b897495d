"""Furnishing a floor plan: the objects of every room placed against walls, in corners, in the
middle, on or beside other objects (:class:`_Furnisher`), and the doorways and stairs as objects."""

from __future__ import annotations

from fgr2r.data.synthetic.catalog import (
    CEILING,
    DOORWAY,
    FLOOR_PLACEMENTS,
    RAILING,
    ROOM_KINDS,
    STAIR,
    ObjectSpec,
)
from fgr2r.data.synthetic.grammar import pick
from fgr2r.data.synthetic.house.geometry import _overlaps
from fgr2r.data.synthetic.house.parts import FLOOR_HEIGHT, Obj, Opening, Room
from fgr2r.data.synthetic.house.plan import _Plan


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
