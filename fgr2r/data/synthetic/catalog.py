"""What the synthetic houses are furnished with: room kinds, their sizes and their objects.

Every object ``name`` is a name of the real object vocabulary (``objects/*.json`` of the
REVERIE annotations, ``#`` for spaces), chosen among the frequent names of each kind of room,
so the object feature builder sees the same channels on synthetic and real data. ``words`` are
how an instruction names the object (synonyms, plural where the object comes in a set); only
``landmark`` objects are named in instructions.

Sizes are metres: ``w`` along the wall the object stands or hangs on (or along x for free
objects), ``d`` away from it, ``h`` up; ``z`` is the bottom's height above the floor.
"""

from __future__ import annotations

from dataclasses import dataclass

CEILING = 2.7  # metres, floor to ceiling

# How an object is placed. Free-standing: wall (back against a wall), corner, centre.
# Relative to its parent: beside (same wall, next to it), around (chairs around a table),
# on (on top of it), above (hung on the wall above it), cover (hung in front of it, a curtain
# over a window), over (hanging from the ceiling above it). On walls: hung, window (the wall
# farthest from the hallway). ceiling: hanging from the ceiling.
PLACEMENTS = ("wall", "corner", "centre", "beside", "around", "on", "above", "cover", "over",
              "hung", "window", "ceiling")
FLOOR_PLACEMENTS = ("wall", "corner", "centre", "beside", "around")


@dataclass(frozen=True)
class ObjectSpec:
    name: str  # real vocabulary name, '#' for spaces
    size: tuple[float, float, float]  # w, d, h in metres (see the module docstring)
    place: str
    z: float = 0.0  # bottom above the floor, metres (hung objects)
    prob: float = 1.0  # chance the room has it
    count: tuple[int, int] = (1, 1)  # how many, inclusive range
    landmark: bool = False  # named in instructions
    words: tuple[str, ...] = ()  # instruction words; default: the name with spaces
    obstacle: bool = True  # blocks walking (floor furniture); ignored for hung objects
    children: tuple[ObjectSpec, ...] = ()

    @property
    def phrases(self) -> tuple[str, ...]:
        return self.words or (self.name.replace("#", " "),)


@dataclass(frozen=True)
class RoomKind:
    name: str  # as instructions say it
    width: tuple[float, float]  # along the hallway, metres
    depth: tuple[float, float]  # away from the hallway, metres
    objects: tuple[ObjectSpec, ...]
    words: tuple[str, ...] = ()  # synonyms in instructions; default: the name
    open_plan: bool = False  # may join its neighbour through a wide opening
    ground: bool = False  # lives on the ground floor

    @property
    def phrases(self) -> tuple[str, ...]:
        return self.words or (self.name,)


def _o(name, size, place, **kw) -> ObjectSpec:
    return ObjectSpec(name, tuple(size), place, **kw)


LIGHT = _o("light", (0.4, 0.4, 0.15), "ceiling", z=CEILING - 0.15, obstacle=False)
PICTURE = _o("picture", (0.8, 0.04, 0.6), "hung", z=1.3, prob=0.7, count=(1, 2), obstacle=False)
WINDOW = _o("window", (1.2, 0.05, 1.3), "window", z=0.9, prob=0.85, obstacle=False, children=(
    _o("curtain", (1.7, 0.08, 2.3), "cover", z=0.2, prob=0.5, obstacle=False),))
RUG = _o("rug", (1.8, 1.3, 0.02), "centre", prob=0.35, obstacle=False)
LAMP = _o("lamp", (0.4, 0.4, 1.6), "corner", prob=0.5, landmark=True)
PLANT = _o("plant", (0.5, 0.5, 1.2), "corner", prob=0.5, landmark=True, words=("plant", "potted plant"))
BOOKSHELF = _o("bookshelf", (1.0, 0.4, 1.9), "wall", prob=0.3, landmark=True, words=("bookshelf", "bookcase"))
COUCH = _o("couch", (2.2, 0.9, 0.85), "wall", landmark=True, words=("couch", "sofa"), children=(
    _o("cushion", (0.45, 0.2, 0.45), "on", count=(2, 3), obstacle=False),
    _o("picture", (1.0, 0.04, 0.7), "above", prob=0.5, obstacle=False)))
TV = _o("tv", (1.3, 0.08, 0.75), "hung", z=1.0, prob=0.7, landmark=True, words=("tv", "television"),
        obstacle=False)

ROOM_KINDS: dict[str, RoomKind] = {k.name: k for k in (
    RoomKind("bedroom", (3.4, 4.8), (3.6, 5.0), (
        _o("bed", (1.6, 2.1, 0.6), "wall", landmark=True, children=(
            _o("pillow", (0.5, 0.35, 0.15), "on", count=(2, 3), obstacle=False),
            _o("nightstand", (0.5, 0.45, 0.55), "beside", count=(1, 2), landmark=True,
               words=("nightstand", "night stand")),
            _o("picture", (0.9, 0.04, 0.6), "above", prob=0.5, obstacle=False))),
        _o("dresser", (1.2, 0.5, 0.9), "wall", prob=0.6, landmark=True, children=(
            _o("mirror", (0.8, 0.04, 0.9), "above", prob=0.5, obstacle=False),)),
        _o("wardrobe", (1.2, 0.6, 2.0), "wall", prob=0.35, landmark=True, words=("wardrobe", "closet")),
        _o("desk", (1.1, 0.6, 0.75), "wall", prob=0.25, landmark=True, children=(
            _o("chair", (0.5, 0.5, 0.9), "around"),)),
        LAMP, WINDOW, PICTURE, LIGHT, RUG,
        _o("tv", (1.0, 0.08, 0.6), "hung", z=1.2, prob=0.2, landmark=True, words=("tv", "television"),
           obstacle=False),
    )),
    RoomKind("bathroom", (2.4, 3.2), (2.4, 3.4), (
        _o("toilet", (0.45, 0.7, 0.8), "wall", landmark=True, children=(
            _o("toilet#paper", (0.15, 0.12, 0.12), "beside", z=0.7, prob=0.6, obstacle=False),)),
        _o("sink", (0.6, 0.5, 0.9), "wall", landmark=True, children=(
            _o("mirror", (0.8, 0.04, 0.9), "above", prob=0.9, obstacle=False),)),
        _o("bathtub", (1.6, 0.75, 0.6), "wall", prob=0.6, landmark=True, words=("bathtub", "tub"), children=(
            _o("shower#curtain", (1.6, 0.05, 1.8), "cover", z=0.6, prob=0.5, obstacle=False),)),
        _o("towel", (0.5, 0.05, 0.8), "hung", z=0.9, prob=0.8, count=(1, 2), obstacle=False),
        _o("bath#cabinet", (0.6, 0.35, 0.8), "wall", prob=0.4),
        _o("trash#can", (0.3, 0.3, 0.4), "corner", prob=0.3),
        _o("window", (0.8, 0.05, 0.8), "window", z=1.3, prob=0.4, obstacle=False),
        LIGHT,
    )),
    RoomKind("kitchen", (3.4, 5.0), (3.4, 4.8), (
        _o("kitchen#cabinet", (2.4, 0.6, 0.9), "wall", landmark=True, words=("cabinets", "kitchen cabinets"),
           children=(_o("countertop", (2.4, 0.62, 0.04), "on", obstacle=False),
                     _o("kitchen#cabinet", (2.4, 0.35, 0.7), "above", prob=0.5, obstacle=False))),
        _o("refrigerator", (0.9, 0.75, 1.8), "wall", landmark=True, words=("refrigerator", "fridge")),
        _o("stove", (0.75, 0.65, 0.9), "wall", prob=0.8, landmark=True, children=(
            _o("microwave", (0.6, 0.4, 0.35), "above", prob=0.4, obstacle=False),)),
        _o("sink", (0.8, 0.6, 0.9), "wall", prob=0.7, landmark=True, words=("sink", "kitchen sink")),
        _o("kitchen#island", (1.8, 0.9, 0.9), "centre", prob=0.6, landmark=True,
           words=("kitchen island", "island"), children=(
               _o("stool", (0.4, 0.4, 0.75), "around", count=(2, 3), words=("stools",)),)),
        _o("dishwasher", (0.6, 0.6, 0.85), "wall", prob=0.3),
        _o("light", (0.4, 0.4, 0.15), "ceiling", z=CEILING - 0.15, count=(1, 2), obstacle=False),
        _o("window", (1.2, 0.05, 1.0), "window", z=1.1, prob=0.6, obstacle=False),
        _o("plant", (0.4, 0.4, 0.8), "corner", prob=0.2, landmark=True),
    ), ground=True, open_plan=True),
    RoomKind("living room", (4.5, 6.5), (4.0, 5.5), (
        COUCH,
        _o("coffee#table", (1.2, 0.6, 0.45), "centre", prob=0.8, landmark=True),
        _o("armchair", (0.85, 0.85, 0.9), "corner", prob=0.7, count=(1, 2), landmark=True),
        TV,
        _o("fireplace", (1.5, 0.5, 1.1), "wall", prob=0.4, landmark=True, children=(
            _o("picture", (1.0, 0.04, 0.7), "above", prob=0.6, obstacle=False),)),
        LAMP, PLANT, BOOKSHELF, RUG, WINDOW, PICTURE, LIGHT,
    ), words=("living room", "lounge"), ground=True, open_plan=True),
    RoomKind("dining room", (3.6, 5.0), (3.6, 5.0), (
        _o("dining#table", (1.8, 1.0, 0.75), "centre", landmark=True, words=("dining table", "table"), children=(
            _o("dining#chair", (0.45, 0.45, 0.9), "around", count=(4, 6), words=("chairs",)),
            _o("vase", (0.2, 0.2, 0.35), "on", prob=0.4, obstacle=False),
            _o("chandelier", (0.7, 0.7, 0.5), "over", prob=0.7, landmark=True, obstacle=False))),
        _o("cabinet", (1.4, 0.45, 0.9), "wall", prob=0.5, landmark=True),
        _o("plant", (0.5, 0.5, 1.2), "corner", prob=0.4, landmark=True, words=("plant", "potted plant")),
        WINDOW, PICTURE,
    ), words=("dining room", "dining area"), ground=True, open_plan=True),
    RoomKind("office", (3.0, 4.0), (3.0, 4.2), (
        _o("desk", (1.4, 0.7, 0.75), "wall", landmark=True, children=(
            _o("office#chair", (0.6, 0.6, 1.0), "around", landmark=True, words=("office chair", "desk chair")),
            _o("monitor", (0.55, 0.2, 0.4), "on", prob=0.8, obstacle=False))),
        _o("bookshelf", (1.0, 0.4, 1.9), "wall", prob=0.7, landmark=True, words=("bookshelf", "bookcase")),
        _o("shelf", (1.0, 0.3, 0.05), "hung", z=1.6, prob=0.4, obstacle=False),
        _o("printer", (0.5, 0.4, 0.4), "corner", prob=0.3),
        _o("lamp", (0.4, 0.4, 1.6), "corner", prob=0.3, landmark=True),
        WINDOW, PICTURE, LIGHT,
    ), words=("office", "study")),
    RoomKind("laundry room", (2.4, 3.2), (2.4, 3.4), (
        _o("washing#machine", (0.6, 0.6, 0.85), "wall", landmark=True, words=("washing machine", "washer")),
        _o("clothes#dryer", (0.6, 0.6, 0.85), "wall", landmark=True, words=("dryer",)),
        _o("basket", (0.5, 0.4, 0.5), "corner", prob=0.6),
        _o("cabinet", (1.2, 0.35, 0.7), "hung", z=1.4, prob=0.5, obstacle=False),
        _o("sink", (0.6, 0.5, 0.9), "wall", prob=0.4, landmark=True),
        LIGHT,
    ), ground=True),
    RoomKind("family room", (4.0, 6.0), (3.8, 5.0), (
        COUCH, TV,
        _o("pool#table", (2.4, 1.3, 0.8), "centre", prob=0.35, landmark=True, words=("pool table",)),
        _o("piano", (1.5, 0.6, 1.2), "wall", prob=0.3, landmark=True),
        _o("armchair", (0.85, 0.85, 0.9), "corner", prob=0.5, landmark=True),
        BOOKSHELF, LAMP, PLANT, RUG, WINDOW, LIGHT,
    ), words=("family room", "den"), open_plan=True),
    RoomKind("hallway", (0.0, 0.0), (1.6, 2.2), (
        _o("picture", (0.8, 0.04, 0.6), "hung", z=1.3, count=(1, 3), obstacle=False),
        _o("light", (0.4, 0.4, 0.15), "ceiling", z=CEILING - 0.15, count=(1, 3), obstacle=False),
        _o("plant", (0.5, 0.5, 1.2), "corner", prob=0.4, landmark=True, words=("plant", "potted plant")),
        _o("table", (0.9, 0.35, 0.8), "wall", prob=0.3, landmark=True, words=("table", "side table"),
           children=(_o("vase", (0.2, 0.2, 0.35), "on", obstacle=False),)),
        _o("bench", (1.2, 0.4, 0.45), "wall", prob=0.2, landmark=True),
    ), words=("hallway", "hall", "corridor")),
)}

# Stairs, doorways: placed with the floor plan, not by the room's furnishing.
STAIR = ObjectSpec("stair", (0.0, 0.0, 0.0), "hung", landmark=True, words=("stairs",), obstacle=False)
RAILING = ObjectSpec("railing", (0.0, 0.05, 0.9), "hung", obstacle=False)
DOORWAY = ObjectSpec("doorway", (0.0, 0.12, 2.1), "hung", obstacle=False)

GROUND_OPEN = ("living room", "dining room", "kitchen")
GROUND_OTHER = ("bathroom", "office", "laundry room", "bedroom", "family room")
UPPER = ("bedroom", "bathroom", "office", "family room", "laundry room")


def all_names() -> list[str]:
    """Every object name the generator can write (for checks against the real vocabulary)."""
    out: list[str] = []

    def walk(spec: ObjectSpec) -> None:
        if spec.name not in out:
            out.append(spec.name)
        for c in spec.children:
            walk(c)

    for kind in ROOM_KINDS.values():
        for s in kind.objects:
            walk(s)
    for s in (STAIR, RAILING, DOORWAY):
        walk(s)
    return out

