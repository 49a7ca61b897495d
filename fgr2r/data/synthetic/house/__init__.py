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

The modules, in the order a house is drawn: :mod:`~fgr2r.data.synthetic.house.plan` (floor
plans), :mod:`~fgr2r.data.synthetic.house.furniture` (objects),
:mod:`~fgr2r.data.synthetic.house.build` (viewpoints and :func:`build_house`) and
:mod:`~fgr2r.data.synthetic.house.graphs` (the two graphs), over
:mod:`~fgr2r.data.synthetic.house.parts` (the dataclasses) and
:mod:`~fgr2r.data.synthetic.house.geometry` (segments and rectangles). Every public name is
importable from ``fgr2r.data.synthetic.house`` itself.
"""

from fgr2r.data.synthetic.house.build import (
    CAMERA_HEIGHT,
    MIN_VP_GAP,
    OBSTACLE_MARGIN,
    ROUND,
    VP_SPACING,
    WALL_MARGIN,
    build_house,
    viewpoint_id,
)
from fgr2r.data.synthetic.house.geometry import crosses
from fgr2r.data.synthetic.house.graphs import EDGE_MAX, GABRIEL, REPAIR_MAX, VISIBLE_MAX
from fgr2r.data.synthetic.house.parts import (
    FLOOR_HEIGHT,
    House,
    Obj,
    Opening,
    Room,
    Viewpoint,
)
from fgr2r.data.synthetic.house.plan import DOOR_WIDTH, HALL_WIDTH, STAIR_RUN

__all__ = [
    "CAMERA_HEIGHT", "DOOR_WIDTH", "EDGE_MAX", "FLOOR_HEIGHT", "GABRIEL", "HALL_WIDTH", "MIN_VP_GAP",
    "OBSTACLE_MARGIN", "REPAIR_MAX", "ROUND", "STAIR_RUN", "VISIBLE_MAX", "VP_SPACING", "WALL_MARGIN",
    "House", "Obj", "Opening", "Room", "Viewpoint", "build_house", "crosses", "viewpoint_id",
]
