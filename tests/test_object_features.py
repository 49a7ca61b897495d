"""Object + geometry view features (:mod:`fgr2r.data.object_features`).

Fixtures are tiny scans written in the real formats (``<scan>_connectivity.json`` with
``image_id``, 16-float ``pose`` with the translation at 3, 7, 11, ``included``,
``unobstructed``, ``visible``, ``height``; ``<scan>_objects.json`` with ``name`` using ``#``,
``visible_pos`` and ``bbox2d`` ``[x, y, w, h]`` in a 640 x 480 image). Expected values are
computed by hand from the geometry the test wrote.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import zlib
from pathlib import Path

import numpy as np
import pytest
import torch

from fgr2r.data.graph import NavGraph
from fgr2r.data.object_features import (
    DEFAULT_NUM_BUCKETS,
    GEOMETRY_CHANNELS,
    VOCAB_FILE,
    build_object_features,
    build_vocabulary,
    load_vocabulary,
    main,
    name_bucket,
    normalise_name,
    save_object_store,
)
from fgr2r.errors import DataError

SCAN = "testScan001"
IMG = 640 * 480
# viewpoint id -> (x, y, z, included)
A, B, C, E, X = "a" * 32, "b" * 32, "c" * 32, "e" * 32, "f" * 32
POSITIONS = {
    A: (0.0, 0.0, 1.5, True),
    B: (2.0, 0.0, 1.5, True),  # due east of A at the horizon: heading 90 deg -> view 3 + 12 = 15
    C: (0.0, 3.0, 1.5, True),  # due north of A (view 12), visible but not navigable
    E: (0.0, -2.0, 2.5, True),  # south, 1 m up: heading 180 deg, elevation 26.6 deg -> view 6 + 24 = 30
    X: (5.0, 5.0, 1.5, False),  # not included
}
EDGES = {(A, B), (A, E)}
VISIBLE = {(A, B), (A, C), (A, E), (B, A), (E, A), (C, A)}


def pose(x: float, y: float, z: float) -> list[float]:
    return [1, 0, 0, x, 0, 1, 0, y, 0, 0, 1, z, 0, 0, 0, 1]


def write_connectivity(root: Path, scan: str = SCAN) -> None:
    ids = list(POSITIONS)
    items = []
    for i in ids:
        x, y, z, inc = POSITIONS[i]
        items.append({
            "image_id": i, "pose": pose(x, y, z), "included": inc, "height": 1.5,
            "unobstructed": [(i, j) in EDGES or (j, i) in EDGES for j in ids],
            "visible": [(i, j) in VISIBLE for j in ids],
        })
    (root / "connectivity").mkdir(parents=True, exist_ok=True)
    (root / "connectivity" / f"{scan}_connectivity.json").write_text(json.dumps(items))


def obj(name: str, views: list[int], boxes: list[list[float]]) -> dict:
    return {"name": name, "visible_pos": views, "bbox2d": boxes}


def default_objects() -> dict:
    return {
        A: {
            "1": obj("Kitchen#Cabinet", [15, 3], [[0, 0, 320, 240], [600, 400, 100, 100]]),
            "2": obj("chair", [20], [[10, 10, 64, 48]]),
            "3": obj("chair", [20], [[100, 100, 64, 48]]),
            "4": obj("zebra#lamp", [7], [[0, 0, 640, 48]]),
        },
        B: {"5": obj("chair", [0, 1], [[0, 0, 640, 480], [0, 0, 10, 10]]),
            "6": obj("chair", [0], [[0, 0, 320, 480]])},  # 1 + 0.5 -> clipped to 1
        C: {},
        X: {"7": obj("chair", [0], [[0, 0, 640, 480]])},  # not included: ignored
    }  # E is absent from the file: zero object block


def write_objects(root: Path, data: dict, scan: str = SCAN) -> Path:
    (root / "objects").mkdir(parents=True, exist_ok=True)
    path = root / "objects" / f"{scan}_objects.json"
    path.write_text(json.dumps(data))
    return path


@pytest.fixture
def world(tmp_path, monkeypatch):
    monkeypatch.setenv("FGR2R_CACHE", str(tmp_path / "cache"))
    write_connectivity(tmp_path)
    write_objects(tmp_path, default_objects())
    graph = NavGraph.load(tmp_path, [SCAN], cache=False)
    return tmp_path, graph


VOCAB = ["kitchen cabinet", "chair"]


def build(world, **kw):
    root, graph = world
    kw.setdefault("vocab", VOCAB)
    keys, array, names = build_object_features(graph, root / "objects", **kw)
    return graph, keys, array, names


# ------------------------------------------------------------------------------- object block

def test_shape_names_and_keys(world):
    graph, keys, array, names = build(world)
    assert keys == graph.keys == [f"{SCAN}_{v}" for v in (A, B, C, E)]
    d = len(VOCAB) + DEFAULT_NUM_BUCKETS + len(GEOMETRY_CHANNELS)
    assert array.shape == (4, 36, d) and array.dtype == np.float32
    assert names[:2] == ["object:kitchen cabinet", "object:chair"]
    assert names[2:10] == [f"bucket:{k}" for k in range(8)]
    assert names[10:] == [f"geometry:{c}" for c in GEOMETRY_CHANNELS]


def test_box_area_lands_in_exactly_its_cell(world):
    graph, _, array, names = build(world)
    a, b = graph.index(SCAN, A), graph.index(SCAN, B)
    objects = array[:, :, : len(VOCAB) + DEFAULT_NUM_BUCKETS]
    expected = np.zeros_like(objects)
    cab, chair = 0, 1
    expected[a, 15, cab] = 320 * 240 / IMG  # a quarter of the image
    expected[a, 3, cab] = 40 * 80 / IMG  # [600, 400, 100, 100] clipped to the image: 40 x 80
    expected[a, 20, chair] = 2 * 64 * 48 / IMG  # two chairs, areas summed
    expected[a, 7, 2 + name_bucket("zebra lamp")] = 640 * 48 / IMG
    expected[b, 0, chair] = 1.0  # 1 + 0.5, clipped
    expected[b, 1, chair] = 100 / IMG
    np.testing.assert_allclose(objects, expected, rtol=1e-6, atol=0)


def test_rare_names_go_to_a_stable_bucket(world):
    # crc32, not Python's salted hash: the same in every process
    assert name_bucket("zebra lamp") == zlib.crc32(b"zebra lamp") % 8 == 1
    code = "from fgr2r.data.object_features import name_bucket as b; print([b('zebra lamp'), b('toilet paper', 5)])"
    outs = set()
    for seed in ("0", "1", "12345"):
        env = {**os.environ, "PYTHONHASHSEED": seed}
        outs.add(subprocess.run([sys.executable, "-c", code], env=env, capture_output=True,
                                text=True, check=True, cwd=Path(__file__).resolve().parents[1]).stdout)
    assert outs == {f"[1, {zlib.crc32(b'toilet paper') % 5}]\n"}
    graph, _, arr1, _ = build(world)
    _, _, arr2, _ = build(world)
    np.testing.assert_array_equal(arr1, arr2)
    # a name in the vocabulary is never bucketed; out of it, it goes to its bucket
    _, _, arr3, names3 = build(world, vocab=["kitchen cabinet"])
    a = graph.index(SCAN, A)
    chair_bucket = 1 + name_bucket("chair")
    assert arr3[a, 20, chair_bucket] == pytest.approx(2 * 64 * 48 / IMG)
    assert names3[chair_bucket] == f"bucket:{name_bucket('chair')}"


def test_vocabulary_normalises_counts_and_orders(world):
    root, _ = world
    assert normalise_name(" Kitchen#Cabinet ") == "kitchen cabinet"
    # chair: 2 at A + 2 at B (+1 at X, a non-included viewpoint still counts as an entry)
    assert build_vocabulary(root / "objects", [SCAN], min_count=1) == [
        "chair", "kitchen cabinet", "zebra lamp"]
    assert build_vocabulary(root / "objects", [SCAN], min_count=2) == ["chair"]
    with pytest.raises(DataError, match="min_count"):
        build_vocabulary(root / "objects", [SCAN], min_count=0)


def test_default_vocabulary_from_scans(world):
    root, graph = world
    _, _, names = build_object_features(graph, root / "objects", min_count=2)
    assert names[0] == "object:chair" and names[1].startswith("bucket:")


# ------------------------------------------------------------------------------- geometry

def channel(names, array, row, ch):
    return array[row, :, names.index(f"geometry:{ch}")]


def test_neighbour_due_east_is_in_view_15(world):
    graph, _, array, names = build(world)
    a = graph.index(SCAN, A)
    assert graph.heading(a, graph.index(SCAN, B)) == pytest.approx(math.pi / 2)
    count, flag = channel(names, array, a, "nav_count"), channel(names, array, a, "nav_flag")
    dist, dz = channel(names, array, a, "nav_dist"), channel(names, array, a, "nav_dz")
    assert set(np.flatnonzero(flag)) == {15, 30}
    assert count[15] == pytest.approx(0.5)  # one neighbour / 2
    assert dist[15] == pytest.approx(2.0 / 5)  # 2 m / 5
    assert dz[15] == 0.0
    # E: 2 m south, 1 m up -> heading index 6, elevation +26.6 deg -> top row
    assert dist[30] == pytest.approx(math.sqrt(5) / 5, rel=1e-6)
    assert dz[30] == pytest.approx(1.0)
    assert np.count_nonzero(count) == 2 and np.count_nonzero(dist) == 2
    # B sees A due west: heading 270 deg -> view 9 + 12 = 21
    b = graph.index(SCAN, B)
    assert set(np.flatnonzero(channel(names, array, b, "nav_flag"))) == {21}


def test_visible_openness(world):
    graph, _, array, names = build(world)
    a, c = graph.index(SCAN, A), graph.index(SCAN, C)
    vis_count = channel(names, array, a, "vis_count")
    frac = channel(names, array, a, "vis_frac")
    near, far = channel(names, array, a, "vis_near"), channel(names, array, a, "vis_far")
    assert set(np.flatnonzero(vis_count)) == {12, 15, 30}
    assert vis_count[12] == pytest.approx(np.log2(2) / 4)
    assert frac[12] == pytest.approx(1 / 3) and frac.sum() == pytest.approx(1.0)
    assert near[12] == pytest.approx(0.3) and far[12] == pytest.approx(0.3)  # 3 m / 10
    # C is not navigable from A: no nav channel in view 12
    assert channel(names, array, a, "nav_flag")[12] == 0
    # C has no objects at all, still a geometry feature: sees A due south (view 6 + 12 = 18)
    assert set(np.flatnonzero(channel(names, array, c, "vis_count"))) == {18}
    assert not array[c, :, : len(VOCAB) + DEFAULT_NUM_BUCKETS].any()


# ------------------------------------------------------------------------------- errors

@pytest.mark.parametrize("entry, field, message", [
    (obj("chair", [1, 2], [[0, 0, 1, 1]]), "bbox2d", "2 views in visible_pos but 1 boxes"),
    (obj("chair", [36], [[0, 0, 1, 1]]), "visible_pos", "not an integer in 0..35"),
    (obj("chair", [-1], [[0, 0, 1, 1]]), "visible_pos", "not an integer in 0..35"),
    (obj("chair", [1.5], [[0, 0, 1, 1]]), "visible_pos", "not an integer"),
    (obj("chair", [1], [[0, 0, -4, 1]]), "bbox2d", "w, h >= 0"),
    (obj("chair", [1], [[0, 0, 1]]), "bbox2d", "not \\[x, y, w, h\\]"),
    (obj("", [1], [[0, 0, 1, 1]]), "name", "non-empty string"),
    ({"name": "chair", "bbox2d": []}, "visible_pos", "missing key"),
    (obj("chair", 3, [[0, 0, 1, 1]]), "visible_pos", "list of view indices"),
])
def test_malformed_objects_name_file_viewpoint_object_field(world, entry, field, message):
    root, graph = world
    data = default_objects()
    data[B]["99"] = entry
    path = write_objects(root, data)
    with pytest.raises(DataError, match=message) as info:
        build_object_features(graph, root / "objects", vocab=VOCAB)
    err = info.value
    assert err.file == str(path) and err.field == field
    assert err.item == f"viewpoint {B}, object 99"
    text = str(err)
    assert str(path) in text and B in text and "object 99" in text and f"'{field}'" in text


def test_malformed_json_and_structure(world):
    root, graph = world
    path = root / "objects" / f"{SCAN}_objects.json"
    path.write_text("{not json")
    with pytest.raises(DataError, match="malformed JSON") as info:
        build_object_features(graph, root / "objects", vocab=VOCAB)
    assert info.value.file == str(path)
    path.write_text(json.dumps({A: ["chair"]}))
    with pytest.raises(DataError, match=A):
        build_object_features(graph, root / "objects", vocab=VOCAB)


def test_missing_objects_file(world):
    root, graph = world
    path = root / "objects" / f"{SCAN}_objects.json"
    path.unlink()
    with pytest.raises(DataError, match="no objects file") as info:
        build_object_features(graph, root / "objects", vocab=VOCAB)
    assert info.value.file == str(path)
    _, array, names = build_object_features(graph, root / "objects", vocab=VOCAB, allow_missing=True)
    n_obj = len(VOCAB) + DEFAULT_NUM_BUCKETS
    assert not array[:, :, :n_obj].any()
    assert array[:, :, n_obj:].any()  # geometry is still there


def test_duplicate_vocabulary_is_rejected(world):
    with pytest.raises(DataError, match="twice"):
        build(world, vocab=["chair", "Chair"])


# ------------------------------------------------------------------------------- saving, CLI

def test_save_object_store_round_trip(world, tmp_path):
    root, graph = world
    from fgr2r.data.features import MemmapFeatureStore

    out = tmp_path / "store"
    store = save_object_store(out, graph, root / "objects", vocab_scans=[SCAN], min_count=1)
    keys, array, names = build_object_features(graph, root / "objects", vocab_scans=[SCAN], min_count=1)
    opened = MemmapFeatureStore(out)
    assert opened.keys == keys and opened.dim == array.shape[2] == store.dim == 3 + 8 + 8
    np.testing.assert_array_equal(np.asarray(opened.array), array)
    assert "D=19" in opened.source and "geometry 8" in opened.source
    meta = load_vocabulary(out)
    assert meta == load_vocabulary(out / VOCAB_FILE)
    assert meta["vocab"] == ["chair", "kitchen cabinet", "zebra lamp"]
    assert meta["dim"] == 19 and meta["channels"] == names and meta["vocab_scans"] == [SCAN]
    assert [(b["name"], b["start"], b["stop"]) for b in meta["blocks"]] == [
        ("object", 0, 3), ("bucket", 3, 11), ("geometry", 11, 19)]
    # a saved vocabulary rebuilds the same features
    _, again, _ = build_object_features(graph, root / "objects", vocab=meta["vocab"])
    np.testing.assert_array_equal(again, array)
    with pytest.raises(DataError, match="already exists"):
        save_object_store(out, graph, root / "objects", vocab_scans=[SCAN], min_count=1)


def _objects_config(root):
    from omegaconf import OmegaConf

    return OmegaConf.create({"features": {"kind": "objects", "path": None, "min_count": 1, "num_buckets": 8},
                             "data": {"root": str(root)}, "device": "cpu"})


def test_training_uses_the_object_store_that_another_rank_built_first(world, monkeypatch):
    import fgr2r.data.object_features as object_features
    from fgr2r.run.features import load_features

    root, graph = world
    build = object_features.save_object_store

    def a_rival_finishes_first(path, *args, **kwargs):
        build(path, *args, **kwargs)  # the other rank's build lands first
        return build(path, *args, **kwargs)  # ours then finds it there

    monkeypatch.setattr(object_features, "save_object_store", a_rival_finishes_first)
    table = load_features(_objects_config(root), graph, [SCAN], log=lambda *_: None)
    keys, array, _ = build_object_features(graph, root / "objects", vocab_scans=[SCAN], min_count=1)
    assert len(table) == len(keys)
    np.testing.assert_array_equal(table.panorama(torch.tensor([0])).numpy()[0], array[0])


def test_a_failed_object_store_build_still_raises_when_no_other_process_built_it(world, monkeypatch):
    import fgr2r.data.object_features as object_features
    from fgr2r.run.features import load_features

    root, graph = world

    def broken(path, *args, **kwargs):
        raise DataError("cannot create the store (No space left on device)", file=str(path))

    monkeypatch.setattr(object_features, "save_object_store", broken)
    with pytest.raises(DataError, match="No space left"):
        load_features(_objects_config(root), graph, [SCAN], log=lambda *_: None)


def test_a_cached_object_store_recording_another_format_version_is_rebuilt(world):
    from fgr2r.data.object_features import FORMAT_VERSION
    from fgr2r.run.features import load_features

    root, graph = world
    load_features(_objects_config(root), graph, [SCAN], log=lambda *_: None)
    (store,) = (root / "cache" / "features").iterdir()
    meta = json.loads((store / VOCAB_FILE).read_text())
    (store / VOCAB_FILE).write_text(json.dumps({**meta, "version": FORMAT_VERSION - 1}))  # an older writer's
    lines = []
    load_features(_objects_config(root), graph, [SCAN], log=lines.append)
    assert any(f"version={FORMAT_VERSION - 1} (the run's {FORMAT_VERSION}); rebuilding" in line for line in lines)
    assert load_vocabulary(store)["version"] == FORMAT_VERSION


def test_a_cached_object_store_recording_this_run_s_settings_is_reused(world):
    from fgr2r.run.features import load_features

    root, graph = world
    load_features(_objects_config(root), graph, [SCAN], log=lambda *_: None)
    lines = []
    load_features(_objects_config(root), graph, [SCAN], log=lines.append)
    assert lines == []


@pytest.mark.parametrize("built, field", [({"min_count": 2}, "min_count"), ({"num_buckets": 4}, "num_buckets")])
def test_a_given_object_store_built_with_other_settings_is_refused_naming_the_setting(world, tmp_path, built, field):
    from fgr2r.run.features import load_features

    root, graph = world
    store = tmp_path / "store"
    save_object_store(store, graph, root / "objects", vocab_scans=[SCAN], **{"min_count": 1, **built})
    cfg = _objects_config(root)
    cfg.features.path = str(store)
    with pytest.raises(DataError) as err:
        load_features(cfg, graph, [SCAN], log=lambda *_: None)
    assert str(err.value).startswith(f"{store / VOCAB_FILE}: field 'features.{field}': the store was built with "
                                     f"{field}={built[field]} (the run's {cfg.features[field]})")


def test_a_given_object_store_built_with_the_run_s_settings_is_read(world, tmp_path):
    from fgr2r.run.features import load_features

    root, graph = world
    save_object_store(tmp_path / "store", graph, root / "objects", vocab_scans=[SCAN], min_count=1)
    cfg = _objects_config(root)
    cfg.features.path = str(tmp_path / "store")
    table = load_features(cfg, graph, [SCAN], log=lambda *_: None)
    _, array, _ = build_object_features(graph, root / "objects", vocab_scans=[SCAN], min_count=1)
    np.testing.assert_array_equal(table.panorama(torch.tensor([1])).numpy()[0], array[1])


def test_a_given_store_without_an_object_vocabulary_is_refused_under_features_kind_objects(world, tmp_path):
    from fgr2r.data.features import write_memmap_store
    from fgr2r.run.features import load_features

    root, graph = world
    write_memmap_store(tmp_path / "resnet", list(graph.keys), np.zeros((len(graph.keys), 36, 4), np.float32), 4)
    cfg = _objects_config(root)
    cfg.features.path = str(tmp_path / "resnet")
    with pytest.raises(DataError, match=r"resnet/vocabulary.json: field 'features.path': features.kind=objects needs"):
        load_features(cfg, graph, [SCAN], log=lambda *_: None)


def test_main_build_objects(world, tmp_path, capsys):
    root, _ = world
    (root / "R2R").mkdir()
    (root / "R2R" / "R2R_train.json").write_text(json.dumps([{"scan": SCAN, "path": [A, B]}]))
    out = tmp_path / "out"
    assert main(["--data-dir", str(root), "--out", str(out), "--min-count", "2"]) == 0
    assert "4 viewpoints x 36 views x 17" in capsys.readouterr().out
    assert load_vocabulary(out)["vocab"] == ["chair"]
    assert main(["--data-dir", str(root), "--out", str(tmp_path / "o2"),
                 "--vocab-scans-from", "val_seen"]) == 2
    assert "R2R_val_seen.json" in capsys.readouterr().err


# ------------------------------------------------------------------------------- real data

def real_data_root() -> Path:
    env = os.environ.get("FGR2R_DATA")
    return Path(env) if env else Path(__file__).resolve().parents[2] / "shared" / "data"


@pytest.mark.realdata
def test_real_scans(tmp_path, monkeypatch):
    root = real_data_root()
    if not (root / "objects").is_dir():
        if os.environ.get("CI"):
            pytest.fail(f"real data missing at {root} (set FGR2R_DATA)")
        pytest.skip(f"real data missing at {root}")
    monkeypatch.setenv("FGR2R_CACHE", str(tmp_path / "cache"))
    scans = ["17DRP5sb8fy", "2azQ1b91cZZ", "8194nk5LbLH"]
    graph = NavGraph.load(root, scans, cache=False)
    keys, array, names = build_object_features(graph, root / "objects", vocab_scans=scans, min_count=5)
    assert keys == graph.keys and len(keys) == len(graph)
    assert array.shape == (len(graph), 36, len(names)) and array.dtype == np.float32
    assert np.isfinite(array).all()
    n_obj = sum(not n.startswith("geometry:") for n in names)
    assert 0 < n_obj - DEFAULT_NUM_BUCKETS < 1325
    assert array[:, :, :n_obj].min() >= 0 and array[:, :, :n_obj].max() <= 1
    geo = {c: array[:, :, names.index(f"geometry:{c}")] for c in GEOMETRY_CHANNELS}
    assert all(np.abs(v).max() <= 2 for v in geo.values())
    for c in ("nav_count", "nav_flag", "nav_dist", "vis_count", "vis_frac", "vis_near", "vis_far"):
        assert geo[c].min() >= 0, c
    # every navigable neighbour is counted in exactly one view
    degree = (graph.neighbours >= 0).sum(axis=1)
    np.testing.assert_allclose(geo["nav_count"].sum(axis=1) * 2, degree)
    assert ((geo["nav_flag"] > 0) == (geo["nav_count"] > 0)).all()
    # a known object: the mirror (object 67) of viewpoint 00ebbf37... in 17DRP5sb8fy
    data = json.loads((root / "objects" / "17DRP5sb8fy_objects.json").read_text())
    vp, oid = "00ebbf3782c64d74aaf7dd39cd561175", "67"
    mirror = data[vp][oid]
    assert normalise_name(mirror["name"]) == "mirror"
    col = names.index("object:mirror")
    feats = array[graph.index("17DRP5sb8fy", vp), :, col]
    for view, (x, y, w, h) in zip(mirror["visible_pos"], mirror["bbox2d"]):
        own = (min(x + w, 640) - max(x, 0)) * (min(y + h, 480) - max(y, 0)) / IMG
        assert feats[view] >= min(own, 1.0) - 1e-6 > 0, view
    other_mirrors = [o for o in data[vp].values() if normalise_name(o["name"]) == "mirror"]
    seen = {v for o in other_mirrors for v in o["visible_pos"]}
    assert set(np.flatnonzero(feats)) == seen
