"""Instructions from a grammar over the path: sub-instructions with their sub-paths, exact by
construction.

A path is cut at its *boundaries*: every doorway it passes (or the viewpoint just before or
after it), the foot and the head of every flight of stairs, every step from one room into an
open-plan neighbour, and (sometimes) a sharp turn or the middle of a long stretch. Each piece
between two boundaries becomes one clause, chosen by what happens on it:

======== =========================================================================
EXIT     it starts in a room and leaves it ("exit the bedroom", "walk out of the
         kitchen into the hallway")
ENTER    it ends in a room it did not start in ("enter the bathroom on your left",
         "take the second door on the right", "continue into the dining room")
STAIRS   it climbs or descends a flight ("go up the stairs", "head downstairs")
HALL     it stays in a hallway ("walk down the hall past the plant")
THROUGH  it stays in one room ("walk past the couch on your left", "cross the kitchen")
======== =========================================================================

Turns of 60 degrees or more where a piece starts (from the start heading for the first one)
become "turn left" / "turn around" clauses, either as a sub-instruction of their own on the
single viewpoint where the agent turns (``[k, k]``) or as the head of the next one ("turn right
and walk down the hallway"); the stop is a single-viewpoint sub-instruction ("stop next to the
sink"), the tail of the last one ("... and wait by the bed"), or the last one itself ("stop in
front of the fridge"). Neighbouring pieces are then merged until the instruction has the number
of sub-instructions drawn for it (none, one or two merges; 2 to 7 sub-instructions, mean ~3.6,
as in FGR2R's human annotations). Sub-paths
are 0-based inclusive ``(start, end)`` pairs into the path; consecutive ones share a viewpoint.

Objects named are the ``landmark`` objects of :mod:`~fgr2r.data.synthetic.catalog` in the rooms
the piece passes through; sides (left / right) are computed from the geometry, and door ordinals
("the second door on your left") from the doors of the hallway the agent walks along.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field

import numpy as np

from fgr2r.data.synthetic.catalog import ROOM_KINDS
from fgr2r.data.synthetic.grammar import lemmatize, pick, render_one
from fgr2r.data.synthetic.house import House

SLIGHT = math.radians(30)  # smaller turns are not mentioned
SHARP = math.radians(60)  # "turn left" from here
AROUND = math.radians(150)  # "turn around" from here
PAST_DISTANCE = 2.0  # metres from the path to an object passed
STOP_DISTANCE = 1.6  # metres from the goal to the nearest point of the object it stops at
TOWARD_DISTANCE = 2.5  # metres from a piece's end to the object it walks towards
ORDINALS = ("first", "second", "third")
AHEAD = ["ahead", "in front of you", "straight ahead"]
MERGES = ((0, 0.85), (1, 0.13), (2, 0.02))  # neighbouring pieces merged into one sub-instruction
MAX_SUBS = 7  # more pieces than this are always merged

# ---------------------------------------------------------------------------------- templates
TURN = {
    "lr": ["turn {dir}", "turn to (your|the) {dir}", "make a {dir}", "take a {dir}", "make a {dir} turn",
           "turn {dir} (here|now)", "make a (|sharp )({dir}) turn"],
    "slight": ["turn slightly (|to the |to your ){dir}", "veer (|to the ){dir}", "bear {dir}", "go slightly {dir}"],
    "around": ["turn around", "turn all the way around", "turn back", "turn to face the other way"],
}
EXIT = [
    "(exit|leave) the {room}",
    "(walk|go|head|step) out of the {room}",
    "(walk|go) out (the|through the) {door}[ of the {room}]",
    "(exit|leave) the {room} (through|via) the {door}",
    "(exit|leave) the {room} into the {next}",
    "(walk|go) out of the {room} into the {next}",
    "(exit|leave) the {room} (past|by) the {obj}",
    "walk past the {obj} and (exit|leave) the {room}",
]
HALL = [
    "(walk|go|head) (down|along) the {hall}",
    "continue (down|along) the {hall}",
    "(walk|go) (straight|forward)[ down the {hall}]",
    "(walk|go|head) (down|along) the {hall} past the {obj}",
    "(walk|go|head) (down|along) the {hall} (towards|toward) the {toward}",
    "(walk|go) (straight|forward) (towards|toward) the {toward}",
    "walk past the {obj}[ on your {side}]",
    "(walk|go) to the {door} (on|to) (your|the) {dside}",
]
ENTER = [
    "(enter|go into|walk into|step into) the {room}",
    "(enter|go into|walk into) the {room} (on|to) (your|the) {side}",
    "(enter|go into|walk into) the {room} {ahead}",
    "go through the {door} (on|to) (your|the) {side}[ into the {room}]",
    "(walk|go) through the {door} into the {room}",
    "(enter|take|go through) the {ord} {door} on (your|the) {side}",
    "(go|walk) into the {room} with the {robj}",
    "enter the {room} with the {robj}[ (on|to) your {side}]",
]
ENTER_OPEN = [
    "(walk|go|continue) into the {room}",
    "enter the {room}[ (on|to) your {side}]",
    "(walk|go) (through|across) the {from} into the {room}",
    "(walk|go) into the {room} {ahead}",
]
ENTER_TURN = ["turn {dir} into the {room}", "turn {dir} and (enter|go into) the {room}",
              "turn {dir} through the {door} into the {room}"]
THROUGH = [
    "(walk|go) (through|across) the {room}",
    "cross the {room}",
    "(walk|go) past the {obj}[ (on|to) (your|the) {side}]",
    "(walk|go|head) (towards|toward|to) the {toward}",
    "(walk|go) (straight|forward)[ past the {obj}]",
    "(walk|go) around the {obj}",
    "(walk|go) (through|across) the {room} (towards|toward) the {toward}",
    "continue (straight|forward)[ (towards|toward) the {toward}]",
]
STAIRS = [
    "(go|walk|head) {ud} the (stairs|steps|staircase)",
    "take the stairs {ud}",
    "climb the stairs",
    "(go|walk|head) {udstairs}",
    "(go|walk) {ud} (one flight of|the) stairs[ to the {end}]",
    "(walk|go) {ud} the stairs until you reach the {end}",
]
STOP_SINGLE = [
    "stop", "wait there", "stop there", "wait", "stop and wait", "wait here",
    "stop {rel} the {obj}", "wait {rel} the {obj}", "(stop|wait) (in|inside) the {room}",
    "(stop|wait) at the {place}",
]
STOP_SUFFIX = ["(stop|wait)", "(stop|wait) {rel} the {obj}", "(stop|wait) (there|here)",
               "(stop|wait) at the {place}", "stop (in|inside) the {room}"]
STOP_AT = [
    "(stop|wait) {rel} the {obj}",
    "(walk|go) to the {obj} and (stop|wait)",
    "(walk|go) (up to|towards) the {obj} and stop",
    "stop (once|when) you reach the {obj}",
    "(stop|wait) at the {place}",
    "(walk|go) to the {place} and (stop|wait)",
    "(stop|wait) (in|inside) the {room}",
]
STOP_MODES = (("single", 0.28), ("suffix", 0.25), ("replace", 0.32), ("none", 0.15))
CONNECTORS = ((". ", 0.42), (", ", 0.2), (", then ", 0.08), (" then ", 0.04), (" and ", 0.16), (", and ", 0.1))


@dataclass
class Instruction:
    """One generated instruction: raw ``text`` (R2R style), per sub-instruction the FGR2R
    lemma words, and the 0-based inclusive sub-paths."""

    text: str
    sub_words: list[list[str]]
    sub_paths: list[tuple[int, int]]


@dataclass
class _Piece:
    start: int
    end: int
    clauses: list[str] = field(default_factory=list)
    kind: str = ""


def _wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


def _heading(d: np.ndarray) -> float:
    return math.atan2(float(d[0]), float(d[1]))


def _side(direction: np.ndarray, offset: np.ndarray) -> str:
    """'left' or 'right' of ``offset`` seen walking along ``direction`` (z up)."""
    return "left" if direction[0] * offset[1] - direction[1] * offset[0] > 0 else "right"


def _weighted(rng: np.random.Generator, table):
    r = rng.random() * sum(w for _, w in table)
    for value, w in table:
        r -= w
        if r < 0:
            return value
    return table[-1][0]


class PathDescriber:
    """Describes one path of one house; call :meth:`instruction` once per instruction."""

    def __init__(self, house: House, path: list[int], heading: float):
        self.house, self.path, self.heading = house, list(path), float(heading)
        self.n = len(path)
        vps = [house.viewpoints[v] for v in path]
        self.kind = [vp.kind for vp in vps]
        self.pos = house.positions[path]  # (n, 3) world
        self.room = [vp.room if vp.kind != "door" else -1 for vp in vps]
        for k in range(1, self.n - 1):
            if self.kind[k] == "door" and self.room[k - 1] >= 0 and self.room[k - 1] == self.room[k + 1]:
                # a doorway passed along the wall, not gone through: part of the room it is in
                self.kind[k], self.room[k] = "room", self.room[k - 1]
        self.before, self.after = self._door_sides(vps)
        moves = self.pos[1:, :2] - self.pos[:-1, :2]
        self.move_heading = [_heading(m) for m in moves]
        self.turn = [0.0] * self.n
        self.turn[0] = _wrap(self.move_heading[0] - self.heading)
        for k in range(1, self.n - 1):
            self.turn[k] = _wrap(self.move_heading[k] - self.move_heading[k - 1])
        self.landmarks = [o for o in house.objects if o.landmark and o.name != "stair"]
        centres = house.object_centres
        self.centre = {o.id: centres[o.id] for o in self.landmarks}
        self._names: dict = {}  # one synonym per room and object within an instruction

    # ------------------------------------------------------------------------- geometry
    def _door_sides(self, vps):
        """For each doorway viewpoint on the path: the room before it and the room after it."""
        before, after = [-1] * self.n, [-1] * self.n
        for k, vp in enumerate(vps):
            if self.kind[k] != "door":
                continue
            a, b = self.house.openings[vp.opening].rooms
            prev = next((self.room[j] for j in range(k - 1, -1, -1) if self.room[j] >= 0), None)
            nxt = next((self.room[j] for j in range(k + 1, self.n) if self.room[j] >= 0), None)
            if prev in (a, b):
                before[k], after[k] = prev, b if prev == a else a
            elif nxt in (a, b):
                after[k], before[k] = nxt, b if nxt == a else a
            else:
                before[k], after[k] = a, b
        return before, after

    def kind_of(self, room: int) -> str:
        return self.house.rooms[room].kind

    def is_room(self, room: int) -> bool:
        return room >= 0 and self.kind_of(room) not in ("hallway", "stairs")

    def room_words(self, room: int) -> str:
        """The room's name in this instruction (one synonym, kept for the whole instruction)."""
        if ("room", room) not in self._names:
            self._names[("room", room)] = pick(self._rng, ROOM_KINDS[self.kind_of(room)].phrases)
        return self._names[("room", room)]

    def object_words(self, obj) -> str:
        if ("obj", obj.id) not in self._names:
            self._names[("obj", obj.id)] = pick(self._rng, obj.words)
        return self._names[("obj", obj.id)]

    def _objects_in(self, rooms) -> list:
        rooms = set(rooms)
        return [o for o in self.landmarks if rooms.intersection(o.rooms)]

    def distinctive(self, room: int):
        """A landmark of ``room`` that no other room of its kind has ("the bedroom with the desk")."""
        kind = self.kind_of(room)
        elsewhere = {o.name for o in self.landmarks
                     if any(r != room and self.kind_of(r) == kind for r in o.rooms)}
        return next((o for o in self._objects_in([room]) if o.name not in elsewhere), None)

    def passed(self, a: int, b: int, rooms) -> tuple[object, str] | None:
        """The landmark nearest the piece's path (not at its very start or end), and its side."""
        best = None
        pts = self.pos[a:b + 1, :2]
        seglen = np.linalg.norm(pts[1:] - pts[:-1], axis=1)
        total = float(seglen.sum())
        if total < 1e-6:
            return None
        for o in self._objects_in(rooms):
            c = self.centre[o.id][:2]
            along = 0.0
            for k in range(len(pts) - 1):
                d = pts[k + 1] - pts[k]
                t = float(np.clip(np.dot(c - pts[k], d) / max(np.dot(d, d), 1e-12), 0, 1))
                q = pts[k] + t * d
                dist = float(np.linalg.norm(c - q))
                frac = (along + t * seglen[k]) / total
                if dist <= PAST_DISTANCE and 0.15 < frac < 0.85 and (best is None or dist < best[0]):
                    best = (dist, o, _side(d, c - q))
                along += seglen[k]
        return None if best is None else (best[1], best[2])

    def toward(self, a: int, b: int, rooms):
        """A landmark roughly ahead that the piece ends near."""
        start, end = self.pos[a, :2], self.pos[b, :2]
        want = _heading(end - start)
        best = None
        for o in self._objects_in(rooms):
            c = self.centre[o.id][:2]
            d_end = float(np.linalg.norm(c - end))
            if d_end > TOWARD_DISTANCE or np.linalg.norm(c - start) < 1.0:
                continue
            if abs(_wrap(_heading(c - start) - want)) < math.radians(30) and (best is None or d_end < best[0]):
                best = (d_end, o)
        return None if best is None else best[1]

    def stop_object(self):
        """The landmark the goal stands next to, and how to say where it is."""
        goal = len(self.path) - 1
        local = self.house.to_local(self.pos[goal])
        best = None
        for o in self._objects_in(self.house.vp_rooms(self.path[goal])):
            x0, y0, _, x1, y1, _ = o.box
            d = math.hypot(max(x0 - local[0], 0, local[0] - x1), max(y0 - local[1], 0, local[1] - y1))
            if d <= STOP_DISTANCE and (best is None or d < best[0]):
                best = (d, o)
        if best is None:
            return None, None
        o = best[1]
        rel = ["next to", "by", "near", "beside"]
        bearing = _heading(self.centre[o.id][:2] - self.pos[goal, :2])
        if abs(_wrap(bearing - self.move_heading[-1])) < math.radians(45):
            rel = rel + ["in front of", "in front of"]
        return o, rel

    def stop_place(self) -> list[str] | None:
        goal = self.n - 1
        if self.kind[goal - 1] == "stair":
            return ["top of the stairs"] if self.pos[goal, 2] > self.pos[goal - 1, 2] else ["bottom of the stairs"]
        if self.kind[goal] == "room" and self.kind_of(self.room[goal]) == "hallway":
            hall = self.room[goal]
            xs = [self.house.viewpoints[v].xy[0] for v, vp in enumerate(self.house.viewpoints)
                  if vp.included and vp.kind == "room" and vp.room == hall]
            x = self.house.viewpoints[self.path[goal]].xy[0]
            if x in (min(xs), max(xs)):
                return ["end of the hallway", "end of the hall"]
        return None

    def door_approach(self, door: int):
        """(side or None, ahead flag, ordinal word or None) of the door at path index ``door``,
        seen from the viewpoint before it."""
        k = door - 1
        if k < 0:
            return None, False, None
        here, target = self.pos[k, :2], self.pos[door, :2]
        direction = (self.pos[k, :2] - self.pos[k - 1, :2]) if k > 0 else \
            np.array([math.sin(self.heading), math.cos(self.heading)])
        angle = abs(_wrap(_heading(target - here) - _heading(direction)))
        if angle < SLIGHT:
            return None, True, None
        side = _side(direction, target - here)
        ordinal = None
        hall = self.room[k]
        vp_door = self.house.viewpoints[self.path[door]]
        if hall >= 0 and self.kind_of(hall) == "hallway" and vp_door.kind == "door":
            origin = k
            while origin > 0 and (self.room[origin - 1] == hall or (self.kind[origin - 1] == "door"
                                                                    and self.after[origin - 1] == hall)):
                origin -= 1
            ox = self.house.viewpoints[self.path[origin]].xy[0]
            tx, ty = self.house.openings[vp_door.opening].centre
            walk = tx - ox
            if abs(walk) >= 1.0:
                side = "left" if walk * ty > 0 else "right"
                count = 0
                for o in self.house.openings:
                    if not o.door or hall not in o.rooms or o.id == vp_door.opening:
                        continue
                    x, y = o.centre
                    if y * ty > 0 and -0.3 < (x - ox) * math.copysign(1, walk) < abs(walk):
                        count += 1
                ordinal = ORDINALS[count] if count < len(ORDINALS) else None
        return side, False, ordinal

    # ------------------------------------------------------------------------- pieces
    def boundaries(self, rng: np.random.Generator) -> list[int]:
        n, kind = self.n, self.kind
        cuts = {0, n - 1}
        for k in range(1, n - 1):
            if kind[k] != "door":
                continue
            entering, exiting = self.is_room(self.after[k]), self.is_room(self.before[k])
            if entering and not exiting and k - 1 > 0 and kind[k - 1] != "door" and rng.random() < 0.35:
                cuts.add(k - 1)
            elif exiting and not entering and k + 1 < n - 1 and kind[k + 1] != "door" and rng.random() < 0.3:
                cuts.add(k + 1)
            else:
                cuts.add(k)
        k = 0
        while k < n:
            if kind[k] == "stair":
                j = k
                while j + 1 < n and kind[j + 1] == "stair":
                    j += 1
                cuts.update({max(k - 1, 0), min(j + 1, n - 1)})
                k = j + 1
            else:
                k += 1
        for k in range(1, n):
            if "door" in (kind[k], kind[k - 1]) or "stair" in (kind[k], kind[k - 1]):
                continue
            if self.room[k] != self.room[k - 1]:
                cuts.add(k)  # into an open-plan neighbour
        for k in range(1, n - 1):
            if k not in cuts and abs(self.turn[k]) >= SHARP and rng.random() < 0.75:
                cuts.add(k)
        ordered = sorted(cuts)
        for a, b in itertools.pairwise(ordered):
            if b - a >= 4 and rng.random() < 0.7:
                cuts.add(a + (b - a) // 2)
        return sorted(cuts)

    def classify(self, a: int, b: int) -> tuple[str, dict]:
        """What happens on the piece [a, b], and the slots to say it."""
        kind, room = self.kind, self.room
        slots: dict = {}
        if any(kind[k] == "stair" for k in range(a, b + 1)):
            up = self.pos[b, 2] > self.pos[a, 2]
            slots.update(ud="up" if up else "down", udstairs="upstairs" if up else "downstairs",
                         end="top" if up else "bottom", climb="climb" if up else None)
            return "STAIRS", slots
        src = room[a] if room[a] >= 0 else self.after[a]
        dst = room[b]
        doors = [k for k in range(a, b + 1) if kind[k] == "door"]
        rooms = {room[k] for k in range(a, b + 1) if room[k] >= 0} | {src}
        if dst >= 0 and self.is_room(dst) and (dst != src or (room[a] < 0 and self.after[a] == dst)):
            slots.update(room=self.room_words(dst))
            robj = self.distinctive(dst)
            if robj is not None:
                slots["robj"] = self.object_words(robj)
            door = next((k for k in doors if self.after[k] == dst), None)
            if door is None and not doors:  # open plan
                side, ahead, _ = self.door_approach(next(k for k in range(a + 1, b + 1) if room[k] == dst))
                slots.update(side=side, ahead=AHEAD if ahead else None)
                if self.is_room(src) and src != dst:
                    slots["from"] = self.room_words(src)
                return "ENTER_OPEN", slots
            slots["door"] = ["door", "doorway"]
            if door is not None and door > a:
                side, ahead, ordinal = self.door_approach(door)
                slots.update(side=side, ahead=AHEAD if ahead else None, ord=ordinal if side else None)
            return "ENTER", slots
        if self.is_room(src) and dst != src:
            slots["room"] = self.room_words(src)
            if doors:
                slots["door"] = ["door", "doorway"]
            if dst >= 0:
                slots["next"] = self.room_words(dst)
            p = self.passed(a, b, [src])
            if p:
                slots["obj"] = self.object_words(p[0])
            return "EXIT", slots
        hall_rooms = [r for r in rooms if r >= 0]
        if all(self.kind_of(r) == "hallway" for r in hall_rooms):
            slots["hall"] = self.room_words(hall_rooms[0]) if hall_rooms else ["hallway"]
            p = self.passed(a, b, hall_rooms)
            if p:
                slots.update(obj=self.object_words(p[0]), side=p[1])
            if kind[b] == "door" and self.is_room(self.after[b]):
                slots["toward"] = self.room_words(self.after[b])
                side, _, _ = self.door_approach(b)
                if side:
                    slots.update(door=["door", "doorway"], dside=side)
            return "HALL", slots
        slots["room"] = self.room_words(src)
        p = self.passed(a, b, [src])
        if p:
            slots.update(obj=self.object_words(p[0]), side=p[1])
        t = self.toward(a, b, [src])
        if t is not None and (p is None or t is not p[0]):
            slots["toward"] = self.object_words(t)
        return "THROUGH", slots

    # ------------------------------------------------------------------------- text
    def _turn_phrase(self, k: int, rng) -> str | None:
        t = self.turn[k]
        if abs(t) >= AROUND:
            return render_one(TURN["around"], {}, rng)
        if abs(t) >= SHARP:
            return render_one(TURN["lr"], {"dir": "right" if t > 0 else "left"}, rng)
        if abs(t) >= SLIGHT:
            return render_one(TURN["slight"], {"dir": "right" if t > 0 else "left"}, rng)
        return None

    def _turn_mode(self, a: int, kind: str, rng) -> str:
        """How the turn where a piece starts is said: 'single', 'prefix' or 'omit'."""
        strength = abs(self.turn[a])
        if strength < SLIGHT or kind == "STAIRS":
            return "omit"
        if strength < SHARP:
            return "prefix" if rng.random() < 0.3 else "omit"
        return _weighted(rng, (("single", 0.2), ("prefix", 0.45), ("omit", 0.35)) if a == 0 else
                         (("single", 0.25), ("prefix", 0.5), ("omit", 0.25)))

    def instruction(self, rng: np.random.Generator) -> Instruction:
        self._rng, self._names = rng, {}
        cuts = self.boundaries(rng)
        plan: list[tuple[int, int, str, str]] = []  # (start, end, kind, turn mode)
        for a, b in itertools.pairwise(cuts):
            kind, _ = self.classify(a, b)
            mode = self._turn_mode(a, kind, rng)
            if plan and mode == "omit" and kind == plan[-1][2] and kind in ("HALL", "THROUGH"):
                plan[-1] = (plan[-1][0], b, kind, plan[-1][3])  # nothing to say at the cut: one piece
            else:
                plan.append((a, b, kind, mode))
        pieces: list[_Piece] = []
        for a, b, _, mode in plan:
            kind, slots = self.classify(a, b)
            strength = abs(self.turn[a])
            turn = self._turn_phrase(a, rng) if mode != "omit" else None
            table = {"EXIT": EXIT, "ENTER": ENTER, "ENTER_OPEN": ENTER_OPEN, "HALL": HALL,
                     "THROUGH": THROUGH, "STAIRS": STAIRS}[kind]
            if mode == "prefix" and kind in ("ENTER", "ENTER_OPEN") and strength >= SHARP and rng.random() < 0.5 \
                    and abs(self.turn[a]) < AROUND:
                dir_ = "right" if self.turn[a] > 0 else "left"
                clause = render_one(ENTER_TURN, {**slots, "dir": dir_, "door": slots.get("door")}, rng)
                pieces.append(_Piece(a, b, [clause], kind))
                continue
            clause = render_one(table, slots, rng)
            if mode == "single":
                pieces.append(_Piece(a, a, [turn], "TURN"))
                pieces.append(_Piece(a, b, [clause], kind))
            elif mode == "prefix":
                pieces.append(_Piece(a, b, [turn, clause], kind))
            else:
                pieces.append(_Piece(a, b, [clause], kind))
        self._stop(pieces, rng)
        target = min(MAX_SUBS, max(2, len(pieces) - _weighted(rng, MERGES)))
        while len(pieces) > target:
            i = int(rng.integers(len(pieces) - 1))
            p, q = pieces[i], pieces[i + 1]
            pieces[i:i + 2] = [_Piece(p.start, q.end, p.clauses + q.clauses, q.kind)]
        return self._join(pieces, rng)

    def _stop(self, pieces: list[_Piece], rng) -> None:
        goal = self.n - 1
        obj, rel = self.stop_object()
        goal_room = self.room[goal]
        last = pieces[-1]
        entered = last.kind in ("ENTER", "ENTER_OPEN")  # "enter the kitchen, stop in the kitchen": no
        slots = {"obj": self.object_words(obj) if obj is not None else None, "rel": rel,
                 "room": self.room_words(goal_room) if self.is_room(goal_room) and not entered else None,
                 "place": self.stop_place()}
        mode = _weighted(rng, STOP_MODES)
        located = slots["obj"] or slots["place"] or slots["room"]
        if mode == "replace" and not (last.kind in ("THROUGH", "HALL") and len(last.clauses) == 1 and located):
            mode = "suffix"
        if mode == "single":
            pieces.append(_Piece(goal, goal, [render_one(STOP_SINGLE, slots, rng)], "STOP"))
        elif mode == "suffix":
            last.clauses.append(render_one(STOP_SUFFIX, slots, rng))
        elif mode == "replace":
            last.clauses = [render_one(STOP_AT, slots, rng)]
            last.kind = "STOP"

    def _join(self, pieces: list[_Piece], rng) -> Instruction:
        """Sub-instructions -> one raw instruction. A connecting "and" / "then" belongs to the
        sub-instruction it introduces, as in FGR2R (``['and', 'stop', 'near', ...]``)."""
        text, words, spans = "", [], []
        for i, p in enumerate(pieces):
            body = " and ".join(p.clauses)
            punct, lead = "", ""
            if i:
                sep = _weighted(rng, CONNECTORS)
                lead = sep.strip(", .")
                if lead and body.startswith(("and ", "then ")):
                    sep, lead = ", ", ""
                punct = sep[:sep.index(lead)] if lead else sep
            phrase = f"{lead} {body}" if lead else body
            if i == 0 or punct == ". ":
                phrase = phrase[0].upper() + phrase[1:]
            text += punct + phrase
            words.append(lemmatize(phrase))
            spans.append((p.start, p.end))
        if rng.random() < 0.05:  # R2R has a few instructions that start in lower case
            text = text[0].lower() + text[1:]
        return Instruction(text + ".", words, spans)
