"""Object + geometry view features: a stand-in for ResNet-152 built from annotations and graphs.

For every viewpoint of a :class:`~fgr2r.data.graph.NavGraph` (every included viewpoint, object
annotations or not) this builds a (36, D) float32 array, row ``ix`` = the simulator's view
``ix`` (heading index ``ix % 12``, 30 degree steps clockwise from +y; elevation index
``ix // 12``: -30, 0, +30 degrees), the same layout as the official image features. Stores made
from it are ordinary memmap stores (:func:`fgr2r.data.features.write_memmap_store`), so every
agent can train on them unchanged.

``D = len(vocab) + num_buckets + 8``; with the defaults (vocabulary from the 61 R2R train
scans, ``min_count=15``, ``num_buckets=8``) that is ``180 + 8 + 8 = 196``. Channels, in order:

1. **Object block** (``len(vocab)`` channels, named ``object:<name>``). Names are normalised
   (``#`` -> space, lower case, runs of whitespace collapsed, stripped: ``kitchen#Cabinet`` ->
   ``kitchen cabinet``). The vocabulary (:func:`build_vocabulary`) keeps every name with at
   least ``min_count`` object-viewpoint entries over the vocabulary scans, ordered by count
   (descending), then name. Value of (view, name) = the fraction of the 640 x 480 image covered
   by the boxes of the objects of that name in that view: each ``bbox2d`` ``[x, y, w, h]`` is
   clipped to the image, the *areas are summed* over the objects of that name (overlaps are
   counted twice, not unioned), and the sum is clipped to [0, 1]. ``visible_pos[k]`` is the
   view of ``bbox2d[k]``.
2. **Bucket block** (``num_buckets`` channels, ``bucket:<k>``): the same value for names not in
   the vocabulary, summed into bucket ``zlib.crc32(name.encode("utf-8")) % num_buckets`` of the
   normalised name (stable across runs, machines and Python versions; never ``hash``).
3. **Geometry block** (8 channels, ``geometry:<channel>``), from the graph only, so it is set
   for the viewpoints without any annotated object too. A viewpoint *lies in* view ``ix`` when
   :func:`fgr2r.data.views.nearest_view` of its direction (heading, elevation from this
   viewpoint's position) is ``ix``, i.e. it is inside the view's 30 x 30 degree cell (above
   +45 / below -45 degrees counts as the top / bottom row).

   ============== ======================================================================
   ``nav_count``  navigable neighbours lying in the view, / 2 (0, 0.5, 1, ...; max 2 on R2R)
   ``nav_flag``   1 if at least one navigable neighbour lies in the view, else 0
   ``nav_dist``   euclidean distance to the nearest of them, metres / 5, clipped to [0, 2];
                  0 when there is none (see ``nav_flag``)
   ``nav_dz``     height change to that nearest neighbour (its z minus ours), metres,
                  clipped to [-2, 2]; 0 when there is none
   ``vis_count``  how open the view is: ``log2(1 + n) / 4`` for the n viewpoints of the scan
                  that are ``visible`` from here and lie in the view (n = 15 -> 1)
   ``vis_frac``   n / (all viewpoints visible from here), in [0, 1]; 0 when none is visible
   ``vis_near``   distance to the nearest of those n, metres / 10, clipped to [0, 2]; 0 if n = 0
   ``vis_far``    distance to the farthest of those n, metres / 10, clipped to [0, 2]; 0 if n = 0
   ============== ======================================================================

Object files (``objects/<scan>_objects.json``) are checked: every object needs a string
``name``, ``visible_pos`` (view indices 0..35) and ``bbox2d`` (``[x, y, w, h]`` with ``w, h >= 0``)
of the same length; errors are :class:`~fgr2r.errors.DataError` naming the file, the viewpoint
and object, and the field. Viewpoints of an objects file that the graph does not hold
(not ``included``) are ignored; graph viewpoints absent from it get a zero object block. A
missing objects file is an error unless ``allow_missing=True`` (zero object block for that scan).
On the real data (90 scans) 7,009 of the 10,567 viewpoints have at least one box: 8,182 have
object entries, but at 1,173 of them every object has an empty ``visible_pos``.

Entry points: :func:`build_vocabulary`, :func:`build_object_features` (returns ``keys``, the
array and the D channel names), :func:`save_object_store` (memmap store + ``vocabulary.json``
inside the store directory) and :func:`main`, the ``build-objects`` command.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time
import zlib
from collections import Counter
from pathlib import Path
from typing import Iterable, Sequence

import numpy as np

from fgr2r.atomic import check_not_input, write_json
from fgr2r.data.features import allocate_features
from fgr2r.data.graph import NavGraph
from fgr2r.data.views import nearest_view
from fgr2r.errors import ArgumentParser, DataError, count, read_json, run_command
from fgr2r.paths import data_root

NUM_VIEWS = 36
IMAGE_W, IMAGE_H = 640, 480
DEFAULT_MIN_COUNT = 15  # 180 names over the 61 train scans (89.3% of their entries)
DEFAULT_NUM_BUCKETS = 8
VOCAB_FILE = "vocabulary.json"
FORMAT_VERSION = 1

GEOMETRY_CHANNELS = ("nav_count", "nav_flag", "nav_dist", "nav_dz",
                     "vis_count", "vis_frac", "vis_near", "vis_far")
NAV_COUNT_SCALE = 2.0  # neighbours per view
NAV_DIST_SCALE, NAV_DIST_CLIP = 5.0, 2.0  # metres, then clip of the scaled value
NAV_DZ_CLIP = 2.0  # metres
VIS_DIST_SCALE, VIS_DIST_CLIP = 10.0, 2.0


# ---------------------------------------------------------------------------------- names
def normalise_name(name: str) -> str:
    """``kitchen#Cabinet `` -> ``kitchen cabinet`` (``#`` -> space, lower case, whitespace
    collapsed and stripped)."""
    return " ".join(name.replace("#", " ").lower().split())


def name_bucket(name: str, num_buckets: int = DEFAULT_NUM_BUCKETS) -> int:
    """The stable hash bucket (0..num_buckets-1) of a *normalised* name: crc32 of its UTF-8."""
    return zlib.crc32(name.encode("utf-8")) % num_buckets


def objects_file(objects_dir: str | os.PathLike, scan: str) -> Path:
    return Path(objects_dir) / f"{scan}_objects.json"


# ---------------------------------------------------------------------------------- parsing
class _ScanObjects:
    """Flat arrays of one objects file: one entry per (object, box)."""

    def __init__(self, viewpoints: list[str], names: list[str], box_vp: np.ndarray,
                 box_obj: np.ndarray, box_view: np.ndarray, box_area: np.ndarray):
        self.viewpoints = viewpoints  # per object entry: its viewpoint id
        self.names = names  # per object entry: normalised name
        self.box_vp = box_vp  # (B,) index into the file's viewpoint list
        self.box_obj = box_obj  # (B,) index into names
        self.box_view = box_view  # (B,) int64 0..35
        self.box_area = box_area  # (B,) float64 fraction of the image


def _is_int(x) -> bool:
    return isinstance(x, int) and not isinstance(x, bool)


def _is_number(x) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool)


def read_objects(path: str | os.PathLike, *, names_only: bool = False) -> _ScanObjects:
    """Parse and check one ``<scan>_objects.json``.

    Every error is a :class:`DataError` naming the file, ``viewpoint <id>, object <id>`` and
    the field. With ``names_only`` the boxes are not read (what the vocabulary needs).
    """
    path = Path(path)
    file = str(path)
    data = read_json(path, missing="no objects file for this scan (run `python -m fgr2r.download`, or "
                                   "pass allow_missing=True for a zero object block)")
    if not isinstance(data, dict):
        raise DataError("expected a JSON object {viewpoint: {object_id: {...}}}", file=file)
    vps: list[str] = []
    names: list[str] = []
    obj_vp: list[int] = []
    views: list[list] = []
    boxes: list[list] = []
    for vp, objs in data.items():
        if not isinstance(objs, dict):
            raise DataError("expected an object {object_id: {...}}", file=file, item=f"viewpoint {vp}")
        v = len(vps)
        vps.append(vp)
        for oid, obj in objs.items():
            item = f"viewpoint {vp}, object {oid}"
            if not isinstance(obj, dict):
                raise DataError("expected an object with name, visible_pos, bbox2d", file=file, item=item)
            for field in ("name", "visible_pos", "bbox2d"):
                if field not in obj:
                    raise DataError("missing key", file=file, item=item, field=field)
            name = obj["name"]
            if not isinstance(name, str) or not normalise_name(name):
                raise DataError(f"expected a non-empty string, got {name!r}", file=file, item=item,
                                field="name")
            pos, bb = obj["visible_pos"], obj["bbox2d"]
            if not isinstance(pos, list):
                raise DataError("expected a list of view indices", file=file, item=item, field="visible_pos")
            if not isinstance(bb, list):
                raise DataError("expected a list of [x, y, w, h] boxes", file=file, item=item, field="bbox2d")
            if len(pos) != len(bb):
                raise DataError(f"{len(pos)} views in visible_pos but {len(bb)} boxes in bbox2d",
                                file=file, item=item, field="bbox2d")
            names.append(normalise_name(name))
            obj_vp.append(v)
            if names_only:
                continue
            for ix in pos:
                if not _is_int(ix) or not 0 <= ix < NUM_VIEWS:
                    raise DataError(f"view index {ix!r} is not an integer in 0..{NUM_VIEWS - 1}",
                                    file=file, item=item, field="visible_pos")
            for box in bb:
                if (not isinstance(box, list) or len(box) != 4
                        or not all(_is_number(c) and math.isfinite(c) for c in box)
                        or box[2] < 0 or box[3] < 0):
                    raise DataError(f"box {box!r} is not [x, y, w, h] with w, h >= 0",
                                    file=file, item=item, field="bbox2d")
            views.append(pos)
            boxes.append(bb)
    per_obj = np.fromiter((len(p) for p in views), dtype=np.int64, count=len(views))
    box_obj = np.repeat(np.arange(len(views), dtype=np.int64), per_obj)
    box_vp = np.asarray(obj_vp, dtype=np.int64)[box_obj] if not names_only else np.zeros(0, np.int64)
    if len(box_obj):
        box_view = np.fromiter((ix for p in views for ix in p), dtype=np.int64, count=len(box_obj))
        b = np.asarray([c for bb in boxes for c in bb], dtype=np.float64).reshape(-1, 4)
        x0 = np.clip(b[:, 0], 0, IMAGE_W)
        y0 = np.clip(b[:, 1], 0, IMAGE_H)
        x1 = np.clip(b[:, 0] + b[:, 2], 0, IMAGE_W)
        y1 = np.clip(b[:, 1] + b[:, 3], 0, IMAGE_H)
        area = (x1 - x0) * (y1 - y0) / (IMAGE_W * IMAGE_H)
    else:
        box_view = np.zeros(0, np.int64)
        area = np.zeros(0, np.float64)
    return _ScanObjects(vps, names, box_vp, box_obj, box_view, area)


# ---------------------------------------------------------------------------------- vocabulary
def count_names(objects_dir: str | os.PathLike, scans: Iterable[str]) -> Counter:
    """Object-viewpoint entries per normalised name over ``scans``."""
    counts: Counter = Counter()
    for scan in scans:
        counts.update(read_objects(objects_file(objects_dir, scan), names_only=True).names)
    return counts


def build_vocabulary(objects_dir: str | os.PathLike, scans: Iterable[str],
                     min_count: int = DEFAULT_MIN_COUNT) -> list[str]:
    """Normalised names with at least ``min_count`` entries over ``scans``, most frequent first
    (ties by name), so the order is deterministic."""
    if min_count < 1:
        raise DataError(f"min_count must be >= 1, got {min_count}", field="min_count")
    counts = count_names(objects_dir, scans)
    kept = [(n, c) for n, c in counts.items() if c >= min_count]
    return [n for n, _ in sorted(kept, key=lambda nc: (-nc[1], nc[0]))]


def read_split_scans(path: str | os.PathLike) -> list[str]:
    """Sorted scans of an R2R-format split file (a list of items with a ``scan`` key)."""
    path = Path(path)
    items = read_json(path, missing="no such split file")
    if not isinstance(items, list):
        raise DataError("expected a list of items", file=str(path))
    scans = set()
    for k, item in enumerate(items):
        if not isinstance(item, dict) or not isinstance(item.get("scan"), str):
            raise DataError("missing key", file=str(path), item=str(k), field="scan")
        scans.add(item["scan"])
    return sorted(scans)


def split_file(root: str | os.PathLike, split: str) -> Path:
    """``train`` -> ``<root>/R2R/R2R_train.json``; an existing path is taken as it is."""
    p = Path(split)
    if p.suffix == ".json" or p.exists():
        return p
    return Path(root) / "R2R" / f"R2R_{split}.json"


# ---------------------------------------------------------------------------------- geometry
def _directions(src_pos: np.ndarray, dst_pos: np.ndarray):
    """Views (int64), distances and dz from src to dst positions (both (P, 3))."""
    d = dst_pos - src_pos
    horiz = np.hypot(d[:, 0], d[:, 1])
    heading = np.mod(np.arctan2(d[:, 0], d[:, 1]), 2 * np.pi)
    elevation = np.arctan2(d[:, 2], horiz)
    return nearest_view(heading, elevation), np.linalg.norm(d, axis=1), d[:, 2]


def _first_per_cell(cell: np.ndarray, dist: np.ndarray) -> np.ndarray:
    """Indices (into cell/dist) of the smallest distance of each distinct cell."""
    order = np.lexsort((dist, cell))
    _, first = np.unique(cell[order], return_index=True)
    return order[first]


def geometry_features(graph: NavGraph) -> np.ndarray:
    """The (V, 36, 8) float32 geometry block (see the module docstring for the channels)."""
    V = len(graph)
    out = np.zeros((V, NUM_VIEWS, len(GEOMETRY_CHANNELS)), dtype=np.float32)
    flat = out.reshape(V * NUM_VIEWS, -1)
    # navigable neighbours
    src, slot = np.nonzero(graph.neighbours >= 0)
    dst = graph.neighbours[src, slot].astype(np.int64)
    if len(src):
        view, dist, dz = _directions(graph.positions[src], graph.positions[dst])
        cell = src * NUM_VIEWS + view
        flat[:, 0] = np.bincount(cell, minlength=V * NUM_VIEWS) / NAV_COUNT_SCALE
        near = _first_per_cell(cell, dist)
        flat[cell[near], 1] = 1.0
        flat[cell[near], 2] = np.minimum(dist[near] / NAV_DIST_SCALE, NAV_DIST_CLIP)
        flat[cell[near], 3] = np.clip(dz[near], -NAV_DZ_CLIP, NAV_DZ_CLIP)
    # visible viewpoints, per scan (the visible matrix is in local order)
    for scan in graph.scans:
        sd = graph.scan_data[scan]
        vis = np.array(sd.visible, dtype=bool, copy=True)
        np.fill_diagonal(vis, False)
        i, j = np.nonzero(vis)
        if not len(i):
            continue
        base = int(graph.scan_viewpoints(scan)[0])
        view, dist, _ = _directions(sd.positions[i], sd.positions[j])
        cell = (base + i) * NUM_VIEWS + view
        n = np.bincount(cell, minlength=V * NUM_VIEWS)[base * NUM_VIEWS:(base + len(vis)) * NUM_VIEWS]
        total = np.repeat(vis.sum(axis=1), NUM_VIEWS)
        rows = slice(base * NUM_VIEWS, (base + len(vis)) * NUM_VIEWS)
        flat[rows, 4] = np.log2(1.0 + n) / 4.0
        flat[rows, 5] = np.divide(n, total, out=np.zeros(len(n)), where=total > 0)
        near = _first_per_cell(cell, dist)
        flat[cell[near], 6] = np.minimum(dist[near] / VIS_DIST_SCALE, VIS_DIST_CLIP)
        far = _first_per_cell(cell, -dist)
        flat[cell[far], 7] = np.minimum(dist[far] / VIS_DIST_SCALE, VIS_DIST_CLIP)
    return out


# ---------------------------------------------------------------------------------- building
def channel_names(vocab: Sequence[str], num_buckets: int = DEFAULT_NUM_BUCKETS) -> list[str]:
    """The D channel names: ``object:<name>``..., ``bucket:<k>``..., ``geometry:<channel>``..."""
    return ([f"object:{n}" for n in vocab] + [f"bucket:{k}" for k in range(num_buckets)]
            + [f"geometry:{c}" for c in GEOMETRY_CHANNELS])


def build_object_features(graph: NavGraph, objects_dir: str | os.PathLike,
                          vocab: Sequence[str] | None = None,
                          vocab_scans: Iterable[str] | None = None,
                          min_count: int = DEFAULT_MIN_COUNT,
                          num_buckets: int = DEFAULT_NUM_BUCKETS, *,
                          allow_missing: bool = False) -> tuple[list[str], np.ndarray, list[str]]:
    """Features of every viewpoint of ``graph``: ``(keys, array, block_names)``.

    ``keys`` = ``graph.keys`` (``"<scan>_<viewpoint>"``, global order), ``array`` (V, 36, D)
    float32, ``block_names`` the D channel names (:func:`channel_names`; the prefix before
    ``:`` is the block). ``vocab``: a ready vocabulary (normalised names; normalised again
    here); else it is built from ``vocab_scans`` (default: the graph's scans) with
    ``min_count``. Pass the train scans as ``vocab_scans`` to keep unseen scans out of it.
    """
    if num_buckets < 1:
        raise DataError(f"num_buckets must be >= 1, got {num_buckets}", field="num_buckets")
    if vocab is None:
        vocab = build_vocabulary(objects_dir, graph.scans if vocab_scans is None else vocab_scans,
                                 min_count)
    vocab = [normalise_name(n) for n in vocab]
    if len(set(vocab)) != len(vocab):
        dup = next(n for n, c in Counter(vocab).items() if c > 1)
        raise DataError(f"name '{dup}' appears twice in the vocabulary", field="vocab")
    column = {n: k for k, n in enumerate(vocab)}
    n_obj = len(vocab) + num_buckets
    names = channel_names(vocab, num_buckets)
    V = len(graph)
    array = allocate_features(V, len(names))  # zeros, with the padding row FeatureTable uses

    for scan in graph.scans:
        path = objects_file(objects_dir, scan)
        if allow_missing and not path.exists():
            continue
        so = read_objects(path)
        if not len(so.box_area):
            continue
        sd = graph.scan_data[scan]
        base, n = int(graph.scan_viewpoints(scan)[0]), len(sd.viewpoints)
        local = {vp: i for i, vp in enumerate(sd.viewpoints)}
        # local row of each file viewpoint (-1: not in the graph, e.g. not included)
        row_of_vp = np.fromiter((local.get(vp, -1) for vp in so.viewpoints), dtype=np.int64,
                                count=len(so.viewpoints))
        col_of_obj = np.fromiter((column[nm] if nm in column else len(vocab) + name_bucket(nm, num_buckets)
                                  for nm in so.names), dtype=np.int64, count=len(so.names))
        row = row_of_vp[so.box_vp]
        keep = row >= 0
        cell = (row[keep] * NUM_VIEWS + so.box_view[keep]) * n_obj + col_of_obj[so.box_obj[keep]]
        summed = np.bincount(cell, weights=so.box_area[keep], minlength=n * NUM_VIEWS * n_obj)
        array[base:base + n, :, :n_obj] = np.minimum(summed, 1.0).reshape(n, NUM_VIEWS, n_obj)
    array[:, :, n_obj:] = geometry_features(graph)
    return list(graph.keys), array, names


def describe(vocab: Sequence[str], num_buckets: int, **extra) -> dict:
    """The metadata written to ``vocabulary.json`` (and summarised in the store's ``source``)."""
    nv = len(vocab)
    blocks = [
        {"name": "object", "start": 0, "stop": nv,
         "value": "fraction of the 640x480 image covered by boxes of that name (areas summed, clipped to [0, 1])"},
        {"name": "bucket", "start": nv, "stop": nv + num_buckets,
         "value": "same, for names outside the vocabulary, by zlib.crc32(name) % num_buckets"},
        {"name": "geometry", "start": nv + num_buckets, "stop": nv + num_buckets + len(GEOMETRY_CHANNELS),
         "channels": list(GEOMETRY_CHANNELS)},
    ]
    return {"format": "fgr2r-object-features", "version": FORMAT_VERSION,
            "dim": nv + num_buckets + len(GEOMETRY_CHANNELS), "num_buckets": num_buckets,
            "blocks": blocks, "vocab": list(vocab), **extra}


def load_vocabulary(path: str | os.PathLike) -> dict:
    """Read a ``vocabulary.json`` (a file, or a store directory holding one)."""
    path = Path(path)
    if path.is_dir():
        path = path / VOCAB_FILE
    meta = read_json(path, missing="no such vocabulary file")
    if not isinstance(meta, dict) or not isinstance(meta.get("vocab"), list):
        raise DataError("expected an object with a 'vocab' list", file=str(path), field="vocab")
    return meta


def save_object_store(out_dir: str | os.PathLike, graph: NavGraph, objects_dir: str | os.PathLike,
                      vocab: Sequence[str] | None = None, vocab_scans: Iterable[str] | None = None,
                      min_count: int = DEFAULT_MIN_COUNT, num_buckets: int = DEFAULT_NUM_BUCKETS, *,
                      allow_missing: bool = False, overwrite: bool = False):
    """Build the features and write them as a memmap store at ``out_dir`` (``features.npy``,
    ``keys.json`` whose ``source`` names the dimension and blocks) plus ``vocabulary.json``
    (vocabulary, blocks, channel names, settings) in the same directory. Returns the opened
    :class:`~fgr2r.data.features.MemmapFeatureStore`."""
    from fgr2r.data.features import write_memmap_store

    vocab_scans = list(graph.scans if vocab_scans is None else vocab_scans)
    if vocab is None:
        vocab = build_vocabulary(objects_dir, vocab_scans, min_count)
        vocab_from = {"vocab_scans": vocab_scans, "min_count": min_count}
    else:
        vocab_from = {"vocab_scans": None, "min_count": None}
    keys, array, names = build_object_features(graph, objects_dir, vocab=vocab,
                                               num_buckets=num_buckets, allow_missing=allow_missing)
    meta = describe([normalise_name(n) for n in vocab], num_buckets, channels=names,
                    scans=list(graph.scans), **vocab_from)
    nv, d = len(vocab), array.shape[2]
    source = (f"fgr2r object features v{FORMAT_VERSION}: D={d} = object {nv} [0:{nv}] + "
              f"bucket {num_buckets} [{nv}:{nv + num_buckets}] + geometry {len(GEOMETRY_CHANNELS)} "
              f"[{nv + num_buckets}:{d}] ({', '.join(GEOMETRY_CHANNELS)}); vocabulary and "
              f"channel names in {VOCAB_FILE}; objects from {objects_dir}")
    store = write_memmap_store(out_dir, keys, array, d, source=source, overwrite=overwrite)
    write_json(Path(out_dir) / VOCAB_FILE, meta, indent=1)
    return store


# ---------------------------------------------------------------------------------- command line
def add_arguments(p: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """The ``build-objects`` options (for wiring into ``python -m fgr2r.features``)."""
    p.add_argument("--data-dir", default=None,
                   help="data root with connectivity/, objects/, R2R/ (default: $FGR2R_DATA or ./data)")
    p.add_argument("--out", required=True, help="output store directory (must not exist unless --force)")
    p.add_argument("--vocab-scans-from", default="train", metavar="SPLIT",
                   help="R2R split (train, val_seen, ...) or split JSON file whose scans build the "
                        "vocabulary (default: train)")
    p.add_argument("--scans", nargs="+", default=None, help="scans to build (default: all)")
    p.add_argument("--min-count", type=count(1), default=DEFAULT_MIN_COUNT,
                   help=f"keep names with at least this many entries (default {DEFAULT_MIN_COUNT})")
    p.add_argument("--num-buckets", type=count(1), default=DEFAULT_NUM_BUCKETS,
                   help=f"hash buckets for other names (default {DEFAULT_NUM_BUCKETS})")
    p.add_argument("--allow-missing", action="store_true",
                   help="zero object block for scans without an objects file")
    p.add_argument("--force", action="store_true", help="replace --out if it exists")
    return p


def run(args: argparse.Namespace) -> int:
    """Run ``build-objects`` from parsed :func:`add_arguments` options."""
    root = data_root(args.data_dir)
    check_not_input(args.out, [root, root / "objects", root / "connectivity"], folder=True)
    t0 = time.perf_counter()
    graph = NavGraph.load(root, args.scans)
    vocab_scans = read_split_scans(split_file(root, args.vocab_scans_from))
    store = save_object_store(args.out, graph, root / "objects", vocab_scans=vocab_scans,
                              min_count=args.min_count, num_buckets=args.num_buckets,
                              allow_missing=args.allow_missing, overwrite=args.force)
    print(f"wrote {args.out}: {len(store)} viewpoints x {store.num_views} views x {store.dim} "
          f"float32 ({store.dim - args.num_buckets - len(GEOMETRY_CHANNELS)} names from "
          f"{len(vocab_scans)} scans, {args.num_buckets} buckets, {len(GEOMETRY_CHANNELS)} "
          f"geometry channels) in {time.perf_counter() - t0:.1f}s")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """``build-objects --data-dir DIR --out DIR [--vocab-scans-from SPLIT]``; exit code."""
    parser = add_arguments(ArgumentParser(
        prog="build-objects",
        description="Build object + geometry view features (36 x D per viewpoint) as a memmap store."))
    args = parser.parse_args(argv)
    return run_command(lambda: run(args))


if __name__ == "__main__":
    sys.exit(main())
