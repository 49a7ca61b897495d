"""A whole synthetic world: houses, paths, instructions and the data-root layout on disk."""

from __future__ import annotations

import hashlib
import json
import math
import os
import shutil
from dataclasses import asdict, dataclass, fields
from pathlib import Path

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

from fgr2r.atomic import remove_stale_temps, temp_path, write_json, write_text
from fgr2r.data.synthetic.house import FLOOR_HEIGHT, House, build_house
from fgr2r.data.synthetic.instructions import STOP_DISTANCE, PathDescriber
from fgr2r.data.synthetic.views import viewpoint_objects
from fgr2r.paths import cache_dir

GENERATOR_VERSION = 1  # bump whenever the output for a given seed changes
PATH_HOPS = {3: 0.05, 4: 0.9, 5: 1.0, 6: 1.1}  # edges per path (4..7 viewpoints) -> weight
STAIRS_SHARE = 0.12  # wanted fraction of paths that take a flight of stairs
MAX_PER_END = 3  # paths per start viewpoint and per goal viewpoint, at most
SPLITS = ("train", "val_seen", "val_unseen")


@dataclass(frozen=True)
class WorldSizes:
    """How big a synthetic world is. The defaults generate in a few seconds and train a small
    agent on two CPU cores in minutes."""

    num_train_houses: int = 8  # houses of train and val_seen
    num_unseen_houses: int = 2  # houses of val_unseen only
    train_paths_per_house: int = 36  # paths (3 instructions each) per train house
    val_seen_paths_per_house: int = 8  # further paths per train house, for val_seen
    val_unseen_paths_per_house: int = 32  # paths per unseen house
    instructions_per_path: int = 3

    @classmethod
    def from_kwargs(cls, **kwargs) -> WorldSizes:
        known = [f.name for f in fields(cls)]
        bad = [k for k in kwargs if k not in known]
        if bad:
            raise TypeError(f"unknown world size(s) {', '.join(bad)}; known: {', '.join(known)}")
        sizes = cls(**kwargs)
        for f in fields(cls):
            if getattr(sizes, f.name) < (1 if f.name != "val_seen_paths_per_house" else 0):
                raise ValueError(f"{f.name} must be positive, got {getattr(sizes, f.name)}")
        return sizes

    def key(self) -> str:
        """8 hex digits naming these sizes (part of the cache directory's name)."""
        return hashlib.sha1(json.dumps(asdict(self), sort_keys=True).encode()).hexdigest()[:8]


def _rng(seed: int, *stream: int) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence([seed, *stream]))


def scan_name(seed: int, index: int) -> str:
    """``syn<seed>x<index>``: readable, no underscore (keys are ``<scan>_<viewpoint>``)."""
    return f"syn{seed}x{index:02d}"


# ----------------------------------------------------------------------------------- paths
@dataclass
class PathCandidate:
    path: list[int]  # house viewpoint indices, start first
    stairs: bool
    weight: float


def _shortest_paths(house: House):
    inc = np.flatnonzero(house.included)
    pos = house.positions[inc]
    ii, jj = np.nonzero(house.adjacency[np.ix_(inc, inc)])
    w = np.linalg.norm(pos[ii] - pos[jj], axis=1)
    dist, pred = dijkstra(csr_matrix((w, (ii, jj)), shape=(len(inc), len(inc))), directed=False,
                          return_predecessors=True)
    return inc, dist, pred


def candidate_paths(house: House) -> list[PathCandidate]:
    """Every shortest path of 4-7 viewpoints between two room viewpoints, weighted so that the
    sample favours paths that change rooms, end in a room next to a landmark, and pass a
    branching point where another neighbour leads elsewhere (see :data:`PATH_HOPS`)."""
    inc, dist, pred = _shortest_paths(house)
    vps = house.viewpoints
    adj = house.adjacency
    ends = [k for k, v in enumerate(inc) if vps[v].kind == "room"]
    landmark_near = np.zeros(len(vps), dtype=bool)
    for v in inc:
        vp = vps[v]
        rooms = set(house.vp_rooms(int(v)))
        for o in house.objects:
            if o.landmark and o.name != "stair" and rooms.intersection(o.rooms):
                x0, y0, _, x1, y1, _ = o.box
                d = math.hypot(max(x0 - vp.xy[0], 0, vp.xy[0] - x1), max(y0 - vp.xy[1], 0, vp.xy[1] - y1))
                if d <= STOP_DISTANCE:
                    landmark_near[v] = True
                    break
    xy = house.positions[:, :2].tolist()
    nbrs = [np.flatnonzero(row).tolist() for row in adj]
    rooms_of = [house.vp_rooms(v) for v in range(len(vps))]
    memo: dict[tuple[int, int, int], bool] = {}

    def branches(prev: int, here: int, nxt: int) -> bool:
        """Another neighbour leads to another room, or off at 45 degrees or more."""
        key = (prev, here, nxt)
        if key not in memo:
            hx, hy = xy[nxt][0] - xy[here][0], xy[nxt][1] - xy[here][1]
            memo[key] = False
            for j in nbrs[here]:
                if j in (prev, nxt):
                    continue
                jx, jy = xy[j][0] - xy[here][0], xy[j][1] - xy[here][1]
                angle = abs(math.atan2(hx * jy - hy * jx, hx * jx + hy * jy))
                if rooms_of[j] != rooms_of[nxt] or angle > math.radians(45):
                    memo[key] = True
                    break
        return memo[key]

    out: list[PathCandidate] = []
    pred_l = pred.tolist()
    finite = np.isfinite(dist)
    for s in ends:
        row = pred_l[s]
        for g in ends:
            if s == g or not finite[s, g]:
                continue
            chain = [g]
            while chain[-1] != s and len(chain) <= 8:
                chain.append(row[chain[-1]])
            hops = len(chain) - 1
            if hops not in PATH_HOPS:
                continue
            path = [int(inc[k]) for k in reversed(chain)]
            rooms = {vps[v].room for v in path if vps[v].kind != "door"}
            stairs = any(vps[v].kind == "stair" for v in path)
            goal_kind = house.rooms[vps[path[-1]].room].kind
            branching = any(branches(path[k - 1], path[k], path[k + 1]) for k in range(1, len(path) - 1))
            weight = PATH_HOPS[hops]
            weight *= 1.0 if len(rooms) > 1 else 0.15
            weight *= 1.0 if goal_kind not in ("hallway", "stairs") else 0.4
            weight *= 1.3 if landmark_near[path[-1]] else 1.0
            weight *= 1.0 if branching else 0.3
            out.append(PathCandidate(path, stairs, weight))
    return out


def sample_paths(candidates: list[PathCandidate], count: int, rng: np.random.Generator) -> list[list[int]]:
    """``count`` distinct paths (no two with the same ends, either way round), drawn without
    replacement by weight, with about :data:`STAIRS_SHARE` of them on stairs."""
    if not candidates:
        return []
    w = np.array([c.weight for c in candidates])
    stairs = np.array([c.stairs for c in candidates])
    if stairs.any() and (~stairs).any():
        ws, wn = w[stairs].sum(), w[~stairs].sum()
        w = np.where(stairs, w * (STAIRS_SHARE / (1 - STAIRS_SHARE)) * wn / ws, w)
    keys = np.log(w) + rng.gumbel(size=len(w))  # Gumbel top-k: weighted sampling without replacement
    chosen: list[list[int]] = []
    pairs: set[tuple[int, int]] = set()
    starts: dict[int, int] = {}
    goals: dict[int, int] = {}
    for k in np.argsort(-keys, kind="stable"):
        path = candidates[int(k)].path
        s, g = path[0], path[-1]
        if (s, g) in pairs or (g, s) in pairs or starts.get(s, 0) >= MAX_PER_END or goals.get(g, 0) >= MAX_PER_END:
            continue
        chosen.append(path)
        pairs.add((s, g))
        starts[s] = starts.get(s, 0) + 1
        goals[g] = goals.get(g, 0) + 1
        if len(chosen) == count:
            break
    return chosen


def path_length(house: House, path: list[int]) -> float:
    p = house.positions[path]
    return float(np.linalg.norm(p[1:] - p[:-1], axis=1).sum())


def make_items(house: House, paths: list[list[int]], first_id: int, per_path: int,
               rng: np.random.Generator) -> tuple[list[dict], list[dict]]:
    """R2R items and FGR2R items (the same plus ``new_instructions`` and ``chunk_view``)."""
    r2r, fg = [], []
    for k, path in enumerate(paths):
        heading = round(float(rng.uniform(0, 2 * math.pi)), 3) % round(2 * math.pi, 3)
        describer = PathDescriber(house, path, heading)
        instructions = []
        for _ in range(per_path):
            for _attempt in range(5):  # three different instructions, like three annotators
                ins = describer.instruction(rng)
                if all(ins.text != other.text for other in instructions):
                    break
            instructions.append(ins)
        item = {
            "distance": round(path_length(house, path), 2),
            "scan": house.scan,
            "path_id": first_id + k,
            "path": [house.ids[v] for v in path],
            "heading": heading,
            "instructions": [ins.text for ins in instructions],
        }
        r2r.append(item)
        fg.append({**item,
                   "new_instructions": str([ins.sub_words for ins in instructions]),
                   "chunk_view": [[[s + 1, e + 1] for s, e in ins.sub_paths] for ins in instructions]})
    return r2r, fg


# ----------------------------------------------------------------------------------- files
def connectivity_items(house: House) -> list[dict]:
    """The ``<scan>_connectivity.json`` content (identity rotation; the world frame is z up)."""
    items = []
    for v, vp in enumerate(house.viewpoints):
        x, y, z = (float(c) for c in house.positions[v])
        items.append({
            "image_id": house.ids[v],
            "pose": [1, 0, 0, x, 0, 1, 0, y, 0, 0, 1, z, 0, 0, 0, 1],
            "included": vp.included,
            "visible": house.visible[v].tolist(),
            "unobstructed": house.adjacency[v].tolist(),
            "height": vp.height,
        })
    return items


def layout(house: House) -> dict:
    """What the files do not say, for tests, plots and debugging: rooms, doors, where every
    viewpoint stands and every object's 3-D box (world frame, metres)."""
    r = lambda a: [round(float(c), 4) for c in a]
    return {
        "scan": house.scan,
        "rooms": [{"id": rm.id, "kind": rm.kind, "floor": rm.floor,
                   "corners": [r(house.to_world(np.array([x, y, rm.floor * FLOOR_HEIGHT]))[:2])
                               for x, y in ((rm.rect[0], rm.rect[1]), (rm.rect[2], rm.rect[1]),
                                            (rm.rect[2], rm.rect[3]), (rm.rect[0], rm.rect[3]))]}
                  for rm in house.rooms],
        "openings": [{"id": o.id, "rooms": list(o.rooms), "door": o.door,
                      "centre": r(house.to_world(np.array([*o.centre, o.floor * FLOOR_HEIGHT]))[:2])}
                     for o in house.openings],
        "viewpoints": {house.ids[v]: {"kind": vp.kind, "rooms": list(house.vp_rooms(v)), "floor": vp.floor,
                                      "included": vp.included}
                       for v, vp in enumerate(house.viewpoints)},
        "objects": {str(o.id): {"name": o.name, "rooms": list(o.rooms), "landmark": o.landmark,
                                "centre": r(house.object_centre(o)),
                                "corners": [r(c) for c in house.object_corners(o)]}
                    for o in house.objects},
    }


def _write_json(path: Path, data, indent: int | None = None) -> None:
    write_json(path, data, indent=indent, separators=(",", ":") if indent is None else None)


def sub_instruction_stats(items: list[dict]) -> dict[str, float]:
    """Mean viewpoints per sub-instruction, share of single-viewpoint ones, mean per instruction."""
    lengths, counts = [], []
    for item in items:
        for views in item["chunk_view"]:
            counts.append(len(views))
            lengths += [e - s + 1 for s, e in views]
    lengths_a = np.array(lengths, dtype=float)
    return {"viewpoints_per_sub_instruction": round(float(lengths_a.mean()), 3),
            "single_viewpoint_share": round(float((lengths_a == 1).mean()), 3),
            "sub_instructions_per_instruction": round(float(np.mean(counts)), 3)}


def generate_world(out_dir: str | os.PathLike, seed: int = 0, *, overwrite: bool = False,
                   **sizes) -> Path:
    """Write a synthetic data root at ``out_dir`` and return its path.

    Layout (the real formats, as in ``data/README.md``): ``connectivity/`` (one
    ``<scan>_connectivity.json`` per house, ``scans.txt``), ``objects/<scan>_objects.json``,
    ``R2R/R2R_{train,val_seen,val_unseen}.json``, ``FGR2R/FGR2R_{...}.json``, plus
    ``world.json`` (seed, generator version, sizes, splits, statistics), ``layout/`` (rooms and
    3-D object boxes per house) and a ``README``. ``sizes`` are :class:`WorldSizes` fields.
    The same seed and sizes give byte-identical files. A house with fewer candidate paths than
    asked for (none of the default sizes comes close) gives what it has.
    """
    cfg = WorldSizes.from_kwargs(**sizes)
    out = Path(out_dir)
    if out.exists() and any(out.iterdir()) and not overwrite:
        raise FileExistsError(f"{out} is not empty (pass overwrite=True, or --force on the command line)")
    houses: list[tuple[str, House]] = []
    for k in range(cfg.num_train_houses):
        houses.append(("train", build_house(scan_name(seed, k), _rng(seed, 0, k))))
    for k in range(cfg.num_unseen_houses):
        houses.append(("unseen", build_house(scan_name(seed, cfg.num_train_houses + k), _rng(seed, 1, k))))

    paths: dict[str, list[tuple[House, list[list[int]]]]] = {s: [] for s in SPLITS}
    for k, (kind, house) in enumerate(houses):
        rng = _rng(seed, 2, k)
        cands = candidate_paths(house)
        if kind == "train":
            chosen = sample_paths(cands, cfg.train_paths_per_house + cfg.val_seen_paths_per_house, rng)
            order = rng.permutation(len(chosen))
            val = set(order[: cfg.val_seen_paths_per_house].tolist())
            paths["val_seen"].append((house, [chosen[i] for i in sorted(val)]))
            paths["train"].append((house, [chosen[i] for i in range(len(chosen)) if i not in val]))
        else:
            paths["val_unseen"].append((house, sample_paths(cands, cfg.val_unseen_paths_per_house, rng)))

    items: dict[str, tuple[list[dict], list[dict]]] = {}
    next_id = 0
    for s_index, split in enumerate(SPLITS):
        r2r, fg = [], []
        for h_index, (house, chosen) in enumerate(paths[split]):
            a, b = make_items(house, chosen, next_id, cfg.instructions_per_path, _rng(seed, 3, s_index, h_index))
            next_id += len(chosen)
            r2r += a
            fg += b
        items[split] = (r2r, fg)

    out.mkdir(parents=True, exist_ok=True)
    for _, house in houses:
        _write_json(out / "connectivity" / f"{house.scan}_connectivity.json", connectivity_items(house))
        _write_json(out / "objects" / f"{house.scan}_objects.json", viewpoint_objects(house))
        _write_json(out / "layout" / f"{house.scan}_layout.json", layout(house))
    write_text(out / "connectivity" / "scans.txt", "".join(f"{h.scan}\n" for _, h in houses))
    for split, (r2r, fg) in items.items():
        _write_json(out / "R2R" / f"R2R_{split}.json", r2r, indent=2)
        _write_json(out / "FGR2R" / f"FGR2R_{split}.json", fg, indent=4)

    stats = {}
    for split, (r2r, fg) in items.items():
        scans = sorted({it["scan"] for it in r2r})
        stats[split] = {
            "houses": len(scans),
            "paths": len(r2r),
            "instructions": sum(len(it["instructions"]) for it in r2r),
            "stairs_paths": sum(1 for it in r2r if _uses_stairs(it, houses)),
            "mean_path_length_m": round(float(np.mean([it["distance"] for it in r2r])), 2) if r2r else 0.0,
            **(sub_instruction_stats(fg) if fg else {}),
        }
    world = {
        "generator": "fgr2r.data.synthetic",
        "version": GENERATOR_VERSION,
        "seed": seed,
        "sizes": asdict(cfg),
        "splits": {split: sorted({it["scan"] for it in items[split][0]}) for split in SPLITS},
        "houses": [{"scan": h.scan, "split": kind, "floors": 1 + max(r.floor for r in h.rooms),
                    "rooms": len([r for r in h.rooms if r.kind != "stairs"]),
                    "viewpoints": int(h.included.sum()), "objects": len(h.objects)} for kind, h in houses],
        "statistics": stats,
    }
    write_text(out / "README", _README.format(seed=seed, version=GENERATOR_VERSION))
    _write_json(out / "world.json", world, indent=1)
    return out


def _uses_stairs(item: dict, houses) -> bool:
    house = next(h for _, h in houses if h.scan == item["scan"])
    index = {vid: k for k, vid in enumerate(house.ids)}
    return any(house.viewpoints[index[v]].kind == "stair" for v in item["path"])


_README = """A synthetic fgr2r world (generator version {version}, seed {seed}).

Written by fgr2r.data.synthetic in the formats of the real data: connectivity/ (Matterport3D
navigation graphs), objects/ (REVERIE-style per-view object boxes), R2R/ and FGR2R/ (instructions,
sub-instructions, sub-paths). The houses, paths and instructions are made up; nothing here comes
from Matterport3D. world.json has the settings and statistics; layout/ the rooms and 3-D object
boxes of each house. Regenerate with: python -m fgr2r.synthetic --out DIR --seed {seed}
"""


def synthetic_data_root(seed: int = 0, **sizes) -> Path:
    """The data root of the synthetic world ``(seed, sizes)``, generated on first use.

    It lives at ``cache_dir()/synthetic/v<version>-<seed>-<sizes key>``; generation writes a
    temporary directory next to it and renames it into place, so concurrent callers never see
    a half-written world (the loser of a race discards its copy).
    """
    cfg = WorldSizes.from_kwargs(**sizes)
    root = cache_dir() / "synthetic" / f"v{GENERATOR_VERSION}-{seed}-{cfg.key()}"
    if (root / "world.json").exists():
        return root
    root.parent.mkdir(parents=True, exist_ok=True)
    remove_stale_temps(root.parent, name=root.name)  # what a killed generation left
    tmp = temp_path(root)
    try:
        generate_world(tmp, seed, **asdict(cfg))
        try:
            os.rename(tmp, root)
        except OSError:
            if not (root / "world.json").exists():
                raise
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)
    return root
