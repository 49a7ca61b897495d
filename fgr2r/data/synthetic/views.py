"""Object boxes in the 36 views of a panorama, as the REVERIE ``bbox2d`` annotations have them.

The 36 cameras of a viewpoint follow the Matterport3D convention: view ``ix`` looks at heading
``30 deg * (ix % 12)`` (clockwise from +y) and elevation ``30 deg * (ix // 12 - 1)``, through a
640 x 480 pinhole camera with a 60 degree vertical field of view (so neighbouring views overlap
and a nearby object appears in several). An object's box in a view is the bounding rectangle of
the projection of its 3-D box (clipped at a near plane, then to the image), in whole pixels
``[x, y, w, h]`` from the top-left corner. Objects are annotated at a viewpoint when some part of
them is within :data:`OBJECT_RADIUS` of the camera and they are in the viewpoint's room (or in
sight of it: no wall between the camera and the object's centre).
"""

from __future__ import annotations

import math

import numpy as np

from fgr2r.data.synthetic.house import House, crosses

IMAGE_W, IMAGE_H = 640, 480
VFOV = math.radians(60.0)
FOCAL = (IMAGE_H / 2) / math.tan(VFOV / 2)  # pixels (~415.7)
NEAR = 0.05  # metres
MIN_BOX = 2  # pixels: narrower or lower boxes are not annotated
OBJECT_RADIUS = 3.0  # metres from the camera to the nearest point of the object's box
NUM_VIEWS = 36

# corner k of a box has bits (x, y, z) = (k >> 2 & 1, k >> 1 & 1, k & 1); edges join corners one bit apart
_EDGES = np.array([(a, a ^ b) for a in range(8) for b in (1, 2, 4) if a < a ^ b])  # (12, 2)


def camera_axes() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(36, 3) forward, right and up unit vectors of the 36 views (world frame, z up)."""
    ix = np.arange(NUM_VIEWS)
    heading = (ix % 12) * math.pi / 6
    elevation = (ix // 12 - 1) * math.pi / 6
    sh, ch, se, ce = np.sin(heading), np.cos(heading), np.sin(elevation), np.cos(elevation)
    forward = np.stack([sh * ce, ch * ce, se], -1)
    right = np.stack([ch, -sh, np.zeros_like(sh)], -1)
    up = np.stack([-sh * se, -ch * se, ce], -1)
    return forward, right, up


_AXES = camera_axes()


def project_boxes(camera: np.ndarray, corners: np.ndarray) -> list[tuple[list[int], list[list[int]]]]:
    """For each box, the views in which it is seen from ``camera`` (3,) and its ``[x, y, w, h]``
    in each view.

    ``corners`` (O, 8, 3) world, ordered as :meth:`House.object_corners` gives them."""
    forward, right, up = _AXES
    rel = corners - camera  # (O, 8, 3)
    z = rel @ forward.T  # (O, 8, 36) depth along each view
    x = rel @ right.T
    y = rel @ up.T
    a, b = _EDGES[:, 0], _EDGES[:, 1]
    za, zb = z[:, a], z[:, b]  # (O, 12, 36)
    denom = np.where(za != zb, zb - za, 1.0)
    t = (NEAR - za) / denom
    cut = ((za - NEAR) * (zb - NEAR) < 0) & (t > 0) & (t < 1)
    xc = x[:, a] + t * (x[:, b] - x[:, a])
    yc = y[:, a] + t * (y[:, b] - y[:, a])
    # candidate points: the corners in front of the near plane and where edges cross it
    px = np.concatenate([x, xc], 1)  # (O, 20, 36)
    py = np.concatenate([y, yc], 1)
    pz = np.concatenate([z, np.full_like(xc, NEAR)], 1)
    ok = np.concatenate([z > NEAR, cut], 1)
    pz = np.where(ok, pz, 1.0)
    u = IMAGE_W / 2 + FOCAL * px / pz
    v = IMAGE_H / 2 - FOCAL * py / pz
    big = 1e9
    x0 = np.floor(np.clip(np.where(ok, u, big).min(1), 0, IMAGE_W))  # (O, 36)
    x1 = np.ceil(np.clip(np.where(ok, u, -big).max(1), 0, IMAGE_W))
    y0 = np.floor(np.clip(np.where(ok, v, big).min(1), 0, IMAGE_H))
    y1 = np.ceil(np.clip(np.where(ok, v, -big).max(1), 0, IMAGE_H))
    seen = ok.any(1) & (x1 - x0 >= MIN_BOX) & (y1 - y0 >= MIN_BOX)
    out = []
    for o in range(len(corners)):
        views = np.flatnonzero(seen[o])
        boxes = np.stack([x0[o, views], y0[o, views], x1[o, views] - x0[o, views], y1[o, views] - y0[o, views]], -1)
        out.append((views.tolist(), boxes.astype(np.int64).tolist()))
    return out


def project_box(camera: np.ndarray, corners: np.ndarray) -> tuple[list[int], list[list[int]]]:
    """:func:`project_boxes` of one box, ``corners`` (8, 3)."""
    return project_boxes(camera, corners[None])[0]


def viewpoint_objects(house: House) -> dict[str, dict[str, dict]]:
    """The ``<scan>_objects.json`` content: ``{viewpoint: {object_id: {bbox2d, name, visible_pos}}}``
    for every included viewpoint (an empty mapping where nothing is in view)."""
    out: dict[str, dict[str, dict]] = {}
    objects = house.objects
    boxes = np.array([o.box for o in objects], dtype=np.float64).reshape(-1, 6)  # local
    centres = 0.5 * (boxes[:, 0:2] + boxes[:, 3:5])  # (O, 2) local
    floors = np.array([o.floor for o in objects])
    corners = np.array([house.object_corners(o) for o in objects]).reshape(-1, 8, 3)  # world
    for v, vp in enumerate(house.viewpoints):
        if not vp.included:
            continue
        local = np.array([vp.xy[0], vp.xy[1], vp.z_floor + vp.height])
        gap = np.maximum(0.0, np.maximum(boxes[:, :3] - local, local - boxes[:, 3:]))
        dist = np.linalg.norm(gap, axis=1)  # (O,) metres to the nearest point of each box
        # dist == 0: standing in it (a doorway viewpoint in its doorway), not an object seen from here
        near = np.flatnonzero((dist > 0) & (dist <= OBJECT_RADIUS))
        rooms = set(house.vp_rooms(v))
        shared = np.array([bool(rooms.intersection(objects[k].rooms)) for k in near], dtype=bool)
        other = near[~shared] if len(near) else near
        other = other[floors[other] == vp.floor]
        in_sight = other[~crosses(np.repeat(local[None, :2], len(other), 0), centres[other], house.walls[vp.floor])]
        keep = sorted(set(near[shared].tolist()) | set(in_sight.tolist()))
        seen: dict[str, dict] = {}
        if keep:
            for k, (views, bb) in zip(keep, project_boxes(house.positions[v], corners[keep])):
                if views:
                    seen[str(objects[k].id)] = {"bbox2d": bb, "name": objects[k].name, "visible_pos": views}
        out[house.ids[v]] = seen
    return out
