"""Feature stores: the official TSV format, the memmap store and its converter, the torch table.

Every fixture is a tiny TSV written here in the exact official format (no header, tab-separated,
``scanId, viewpointId, image_w, image_h, vfov, base64(float32 (36, D))``, csv.writer's CRLF line
ends); expected values are the arrays the test wrote, not the parser's output.
"""

from __future__ import annotations

import base64
import json
import os
from pathlib import Path

import numpy as np
import pytest
import torch

from fgr2r.data.features import (
    NUM_VIEWS,
    VIEW_ELEVATIONS,
    VIEW_HEADINGS,
    FeatureTable,
    InMemoryFeatureStore,
    MemmapFeatureStore,
    RandomFeatureStore,
    allocate_features,
    convert_tsv,
    count_lines,
    load_tsv,
    open_store,
    read_tsv,
    viewpoint_key,
    write_memmap_store,
)
from fgr2r.errors import DataError
from fgr2r.features import main

DIM = 8


def make_rows(n: int = 5, dim: int = DIM, seed: int = 0) -> list[tuple[str, str, np.ndarray]]:
    """(scan, viewpoint, features (36, dim) float32) with ids shaped like the real ones."""
    rng = np.random.default_rng(seed)
    rows = []
    for i in range(n):
        scan = ["17DRP5sb8fy", "2azQ1b91cZZ"][i % 2]
        viewpoint = rng.bytes(16).hex()  # 32 hex characters, like Matterport viewpoint ids
        rows.append((scan, viewpoint, rng.standard_normal((NUM_VIEWS, dim)).astype(np.float32)))
    return rows


def tsv_line(scan: str, viewpoint: str, features: np.ndarray) -> str:
    b64 = base64.b64encode(np.ascontiguousarray(features, dtype=np.float32).tobytes()).decode()
    return "\t".join([scan, viewpoint, "640", "480", "60", b64])


def write_tsv(path: Path, rows, lines_override: dict[int, str] | None = None) -> Path:
    """Write rows in the official format; ``lines_override`` replaces line i (1-based)."""
    lines = [tsv_line(*row) for row in rows]
    for line_no, text in (lines_override or {}).items():
        lines[line_no - 1] = text
    path.write_bytes("".join(line + "\r\n" for line in lines).encode())
    return path


@pytest.fixture
def rows():
    return make_rows()


@pytest.fixture
def tsv(tmp_path, rows):
    return write_tsv(tmp_path / "feats.tsv", rows)


def keys_of(rows) -> list[str]:
    return [viewpoint_key(scan, vp) for scan, vp, _ in rows]


# --- TSV ---------------------------------------------------------------------------------------


def test_viewpoint_key_joins_scan_and_viewpoint():
    assert viewpoint_key("17DRP5sb8fy", "abc") == "17DRP5sb8fy_abc"


def test_read_tsv_round_trip(tsv, rows):
    got = list(read_tsv(tsv))
    assert [(s, v) for s, v, _ in got] == [(s, v) for s, v, _ in rows]
    for (_, _, features), (_, _, expected) in zip(got, rows):
        assert features.dtype == np.float32 and features.shape == (NUM_VIEWS, DIM)
        np.testing.assert_array_equal(features, expected)


def test_load_tsv_keeps_file_order_and_values(tsv, rows):
    store = load_tsv(tsv)
    assert isinstance(store, InMemoryFeatureStore)
    assert store.keys == keys_of(rows)
    assert (len(store), store.dim, store.num_views) == (len(rows), DIM, NUM_VIEWS)
    np.testing.assert_array_equal(store.array, np.stack([f for _, _, f in rows]))
    scan, vp, features = rows[3]
    np.testing.assert_array_equal(store.get(scan, vp), features)
    assert (scan, vp) in store and viewpoint_key(scan, vp) in store and "x_y" not in store


def test_read_tsv_accepts_lf_line_ends_and_trailing_blank_line(tmp_path, rows):
    text = "".join(tsv_line(*r) + "\n" for r in rows) + "\n"
    path = tmp_path / "lf.tsv"
    path.write_text(text)
    assert [s + v for s, v, _ in read_tsv(path)] == [s + v for s, v, _ in rows]


def _bad_b64():
    return "\t".join(["scanA", "vpA", "640", "480", "60", "!!!notbase64"])


def _bad_bytes():
    odd = base64.b64encode(np.zeros(NUM_VIEWS * DIM + 1, np.float32).tobytes()).decode()
    return "\t".join(["scanA", "vpA", "640", "480", "60", odd])


@pytest.mark.parametrize("line_no, text, field", [
    (2, "scanA\tvpA\t640\t480\t60", "columns"),                       # 5 columns
    (3, "scanA\tvpA\t640\t480\t60\tAAAA\textra", "columns"),           # 7 columns
    (3, _bad_b64(), "features"),
    (4, _bad_bytes(), "features"),                                    # 36*D*4 + 4 bytes
    (2, "scanA\tvpA\twide\t480\t60\tAAAA", "image_w"),
    (5, "scanA\tvpA\t640\t480\tsixty\tAAAA", "vfov"),
    (2, "\tvpA\t640\t480\t60\tAAAA", "scanId"),
])
def test_malformed_tsv_names_file_line_and_field(tmp_path, rows, line_no, text, field):
    path = write_tsv(tmp_path / "bad.tsv", rows, {line_no: text})
    with pytest.raises(DataError) as info:
        list(read_tsv(path))
    message = str(info.value)
    assert str(path) in message
    assert f"line {line_no}" in message
    assert f"'{field}'" in message


def test_tsv_with_mixed_feature_sizes_is_an_error(tmp_path, rows):
    other = make_rows(1, dim=DIM * 2, seed=5)[0]
    path = write_tsv(tmp_path / "mixed.tsv", rows, {4: tsv_line(*other)})
    with pytest.raises(DataError, match=r"line 4.*'features'.*differs"):
        list(read_tsv(path))


def test_repeated_viewpoint_in_tsv_is_an_error(tmp_path, rows):
    path = write_tsv(tmp_path / "dup.tsv", rows + [rows[1]])
    with pytest.raises(DataError, match=r"line 6.*first on line 2"):
        load_tsv(path)


def test_header_row_gets_a_hint(tmp_path, rows):
    path = write_tsv(tmp_path / "header.tsv", rows, {1: "\t".join(
        ["scanId", "viewpointId", "image_w", "image_h", "vfov", "features"])})
    with pytest.raises(DataError, match="header"):
        list(read_tsv(path))


def test_missing_tsv_is_a_data_error(tmp_path):
    with pytest.raises(DataError, match="no such file"):
        list(read_tsv(tmp_path / "nope.tsv"))


def test_count_lines_counts_a_last_line_without_newline(tmp_path):
    (tmp_path / "a").write_bytes(b"x\ny\nz")
    (tmp_path / "b").write_bytes(b"x\ny\n")
    assert count_lines(tmp_path / "a", chunk_bytes=2) == 3
    assert count_lines(tmp_path / "b", chunk_bytes=3) == 2


# --- memmap store and converter ----------------------------------------------------------------


def test_convert_equals_load_tsv_and_reopens(tmp_path, tsv):
    out = tmp_path / "store"
    converted = convert_tsv(tsv, out, progress=False)
    expected = load_tsv(tsv)
    for store in (converted, MemmapFeatureStore(out)):  # the returned store and a fresh open
        assert store.keys == expected.keys
        np.testing.assert_array_equal(np.asarray(store.array), expected.array)
    meta = json.loads((out / "keys.json").read_text())
    assert meta["keys"] == expected.keys and meta["dim"] == DIM
    assert meta["source"].endswith("feats.tsv")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["feats.tsv", "store"]  # no temp dirs


def test_convert_with_blank_lines_writes_the_exact_row_count(tmp_path, rows):
    path = tmp_path / "blank.tsv"
    path.write_text("".join(tsv_line(*r) + "\r\n\r\n" for r in rows))
    store = convert_tsv(path, tmp_path / "store", progress=False)
    assert store.array.shape == (len(rows), NUM_VIEWS, DIM)
    np.testing.assert_array_equal(np.asarray(store.array), np.stack([f for _, _, f in rows]))
    flat = store.flat_with_padding_row()  # the exact-size rewrite keeps the trailing zero row
    assert flat.shape == (len(rows) * NUM_VIEWS + 1, DIM) and not flat[-1].any()


def test_convert_refuses_an_existing_out_dir_unless_overwrite(tmp_path, tsv, rows):
    out = tmp_path / "store"
    out.mkdir()
    with pytest.raises(DataError, match="already exists"):
        convert_tsv(tsv, out, progress=False)
    (out / "stale").write_text("old")
    store = convert_tsv(tsv, out, overwrite=True, progress=False)
    assert store.keys == keys_of(rows) and not (out / "stale").exists()


def test_failed_conversion_leaves_nothing_behind(tmp_path, rows):
    path = write_tsv(tmp_path / "bad.tsv", rows, {4: _bad_b64()})
    with pytest.raises(DataError, match="line 4"):
        convert_tsv(path, tmp_path / "store", progress=False)
    assert [p.name for p in tmp_path.iterdir()] == ["bad.tsv"]


def test_memmap_store_maps_instead_of_reading(tmp_path, tsv):
    convert_tsv(tsv, tmp_path / "store", progress=False)
    store = MemmapFeatureStore(tmp_path / "store")
    assert isinstance(store.array, np.memmap)
    assert store.array.mode == "r" and not store.array.flags.writeable
    assert store.array.shape == (5, NUM_VIEWS, DIM)


def test_write_memmap_store_from_array_and_from_rows(tmp_path, rows):
    keys, array = keys_of(rows), np.stack([f for _, _, f in rows])
    a = write_memmap_store(tmp_path / "a", keys, array, DIM, source="test")
    b = write_memmap_store(tmp_path / "b", keys, (f for _, _, f in rows), DIM)
    for store in (a, b):
        assert store.keys == keys
        np.testing.assert_array_equal(np.asarray(store.array), array)
    assert a.source == "test"
    with pytest.raises(DataError, match="4 feature rows for 5 keys"):
        write_memmap_store(tmp_path / "c", keys, (f for _, _, f in rows[:4]), DIM)
    assert not (tmp_path / "c").exists()


def _store_dir(tmp_path, rows) -> Path:
    write_memmap_store(tmp_path / "s", keys_of(rows), np.stack([f for _, _, f in rows]), DIM)
    return tmp_path / "s"


@pytest.mark.parametrize("damage, message", [
    (lambda d: (d / "keys.json").unlink(), "keys.json: missing"),
    (lambda d: (d / "features.npy").unlink(), "features.npy: missing"),
    (lambda d: (d / "keys.json").write_text("{not json"), "malformed JSON"),
    (lambda d: (d / "keys.json").write_text(json.dumps({"keys": ["a"], "dim": DIM})),
     "does not match"),
    (lambda d: (d / "keys.json").write_text(json.dumps({"keys": ["a"] * 5, "dim": DIM + 1})),
     "does not match"),
    (lambda d: (d / "keys.json").write_text(json.dumps({"keys": "abc", "dim": DIM})), "'keys'"),
    (lambda d: (d / "features.npy").write_bytes(b"garbage"), "not a readable .npy"),
])
def test_malformed_store_directory_is_a_clear_error(tmp_path, rows, damage, message):
    store_dir = _store_dir(tmp_path, rows)
    damage(store_dir)
    with pytest.raises(DataError, match=message) as info:
        MemmapFeatureStore(store_dir)
    assert str(store_dir) in str(info.value)


def test_store_path_that_is_not_a_directory(tmp_path):
    with pytest.raises(DataError, match="does not exist.*convert-tsv"):
        MemmapFeatureStore(tmp_path / "missing")


# --- lookups -----------------------------------------------------------------------------------


def test_missing_key_error_names_store_scan_and_viewpoint(tmp_path, rows):
    store = MemmapFeatureStore(_store_dir(tmp_path, rows))
    with pytest.raises(DataError) as info:
        store.row_of("17DRP5sb8fy", "deadbeef")
    message = str(info.value)
    assert "17DRP5sb8fy" in message and "deadbeef" in message and str(tmp_path / "s") in message


def test_rows_for_reports_all_missing_keys_at_once(rows):
    store = InMemoryFeatureStore(keys_of(rows), np.stack([f for _, _, f in rows]))
    keys = keys_of(rows)
    np.testing.assert_array_equal(store.rows_for([keys[2], keys[0]]), [2, 0])
    assert store.rows_for([keys[1]]).dtype == np.int64
    wanted = [keys[0]] + [f"s_missing{i}" for i in range(7)]
    with pytest.raises(DataError, match=r"7 of 8 viewpoints.*'s_missing0'.*and 2 more"):
        store.rows_for(wanted)


def test_duplicate_keys_in_a_store_are_an_error():
    with pytest.raises(DataError, match="twice"):
        InMemoryFeatureStore(["a_b", "a_b"], np.zeros((2, NUM_VIEWS, 4), np.float32))


def test_random_store_is_deterministic_per_seed(rows):
    keys = keys_of(rows)
    a, b, c = (RandomFeatureStore(keys, dim=16, seed=s) for s in (3, 3, 4))
    assert a.array.dtype == np.float32 and a.array.shape == (len(keys), NUM_VIEWS, 16)
    np.testing.assert_array_equal(a.array, b.array)
    assert not np.array_equal(a.array, c.array)
    assert abs(float(a.array.mean())) < 0.2 and 0.8 < float(a.array.std()) < 1.2  # ~N(0, 1)


def test_open_store_dispatches_on_path_or_spec(tmp_path, tsv, rows):
    convert_tsv(tsv, tmp_path / "store", progress=False)
    assert isinstance(open_store(tmp_path / "store"), MemmapFeatureStore)
    assert isinstance(open_store(tsv), InMemoryFeatureStore)
    with pytest.raises(DataError, match="convert-tsv"):
        open_store(tsv, max_tsv_bytes=10)
    random = open_store("random:7:4", keys=keys_of(rows))
    assert isinstance(random, RandomFeatureStore) and random.dim == 4 and random.seed == 7
    with pytest.raises(DataError, match="keys"):
        open_store("random")
    with pytest.raises(DataError, match="no such"):
        open_store(tmp_path / "nothing")


# --- FeatureTable ------------------------------------------------------------------------------


def drop_padding_row(store: MemmapFeatureStore) -> MemmapFeatureStore:
    """The same store as written before features.npy carried its trailing zero view row."""
    file = store.path / "features.npy"
    with open(file, "rb+") as fh:
        fh.truncate(file.stat().st_size - store.dim * 4)
    return MemmapFeatureStore(store.path)


@pytest.fixture(params=["in-memory", "in-memory padding row", "memmap", "memmap without padding row",
                        "read-only"])
def store(request, tmp_path, rows):
    """Every FeatureTable path: a shared array or file mapping, each with and without a spare
    zero row to gather padding from (without: zero-filled after the gather), and a copy with a
    trailing zero row (taken for a read-only array on CPU, as for every store on a GPU)."""
    keys, array = keys_of(rows), np.stack([f for _, _, f in rows])
    if request.param.startswith("memmap"):
        written = write_memmap_store(tmp_path / "s", keys, array, DIM)
        return drop_padding_row(written) if request.param.endswith("without padding row") else written
    if request.param == "in-memory padding row":
        spare = allocate_features(len(keys), DIM)
        spare[:] = array
        return InMemoryFeatureStore(keys, spare)
    if request.param == "read-only":
        array.flags.writeable = False
    return InMemoryFeatureStore(keys, array)


def test_memmap_store_file_ends_with_one_zero_view_row_that_numpy_ignores(tmp_path, rows):
    keys, array = keys_of(rows), np.stack([f for _, _, f in rows])
    store = write_memmap_store(tmp_path / "s", keys, array, DIM)
    file = tmp_path / "s" / "features.npy"
    assert file.stat().st_size == store.array.offset + (len(keys) * NUM_VIEWS + 1) * DIM * 4
    np.testing.assert_array_equal(np.load(file), array)  # a plain load reads the array alone
    flat = store.flat_with_padding_row()
    assert flat.shape == (len(keys) * NUM_VIEWS + 1, DIM) and not flat[-1].any()
    np.testing.assert_array_equal(flat[:-1], array.reshape(-1, DIM))


def test_a_store_finished_meanwhile_by_another_process_is_a_clear_error_and_stays_whole(tmp_path, rows):
    keys, array, out = keys_of(rows), np.stack([f for _, _, f in rows]), tmp_path / "s"

    def rows_then_a_rival():
        for i, row in enumerate(array):
            if i == 2:  # another process (another DDP rank) renames its finished store into place
                write_memmap_store(out, keys, array, DIM)
            yield row

    with pytest.raises(DataError, match="s: already exists .written meanwhile by another process"):
        write_memmap_store(out, keys, rows_then_a_rival(), DIM)
    np.testing.assert_array_equal(MemmapFeatureStore(out).array, array)
    assert [p.name for p in tmp_path.iterdir()] == ["s"]  # our temp directory is gone


def test_stores_without_a_zero_spare_row_offer_none(tmp_path, rows):
    keys, array = keys_of(rows), np.stack([f for _, _, f in rows])
    assert InMemoryFeatureStore(keys, array).flat_with_padding_row() is None  # np.stack: no spare
    written = write_memmap_store(tmp_path / "old", keys, array, DIM)
    assert drop_padding_row(written).flat_with_padding_row() is None
    write_memmap_store(tmp_path / "tampered", keys, array, DIM)
    with open(tmp_path / "tampered" / "features.npy", "rb+") as fh:
        fh.seek(-4, os.SEEK_END)
        fh.write(np.float32(7.0).tobytes())  # the trailing row is not zeros: never gathered
    assert MemmapFeatureStore(tmp_path / "tampered").flat_with_padding_row() is None
    spare = allocate_features(len(keys), DIM)
    spare.base[-1, 0] = 1.0
    assert InMemoryFeatureStore(keys, spare).flat_with_padding_row() is None


def test_padding_is_zero_whatever_follows_the_store_file(tmp_path, rows):
    keys, array = keys_of(rows), np.stack([f for _, _, f in rows])
    write_memmap_store(tmp_path / "s", keys, array, DIM)
    with open(tmp_path / "s" / "features.npy", "rb+") as fh:
        fh.seek(-DIM * 4, os.SEEK_END)
        fh.write(np.ones(DIM, np.float32).tobytes())
    table = FeatureTable(MemmapFeatureStore(tmp_path / "s"), keys, "cpu")
    got = table.views_with_angles(np.array([[0, -1, 1]]), np.array([[-1, 3, 2]]), np.zeros(3), np.zeros(3))
    assert not got[0, :2].any()
    np.testing.assert_array_equal(got[0, 2, :DIM].numpy(), array[1, 2])


def test_random_store_keeps_a_padding_row_and_its_values(rows):
    keys = keys_of(rows)
    store = RandomFeatureStore(keys, dim=8, seed=5)
    drawn = np.random.default_rng(5).standard_normal((len(keys), NUM_VIEWS, 8), dtype=np.float32)
    np.testing.assert_array_equal(store.array, drawn)
    assert store.flat_with_padding_row() is not None


def test_feature_table_follows_simulator_order(store, rows):
    by_key = {viewpoint_key(s, v): f for s, v, f in rows}
    sim_keys = [store.keys[i] for i in (4, 0, 2, 1)]  # a subset, in another order
    table = FeatureTable(store, sim_keys, "cpu")
    assert len(table) == 4
    assert table.zero_copy == (isinstance(store, MemmapFeatureStore) or store.array.flags.writeable)

    vp = torch.tensor([2, -1, 0, 3, 2])
    pano = table.panorama(vp)
    assert pano.shape == (5, NUM_VIEWS, DIM) and pano.dtype == torch.float32
    expected = np.stack([by_key[sim_keys[i]] if i >= 0 else np.zeros((NUM_VIEWS, DIM), np.float32)
                         for i in vp.tolist()])
    np.testing.assert_array_equal(pano.numpy(), expected)

    # (B, K) candidates: -1 viewpoints (padding) and -1 views (STOP) are zeros.
    cand_vp = torch.tensor([[0, 1, -1], [3, 3, 2]])
    cand_ix = torch.tensor([[5, 35, 7], [0, -1, 12]])
    got = table.views(cand_vp, cand_ix)
    assert got.shape == (2, 3, DIM)
    for b in range(2):
        for k in range(3):
            v, ix = int(cand_vp[b, k]), int(cand_ix[b, k])
            want = by_key[sim_keys[v]][ix] if v >= 0 and ix >= 0 else np.zeros(DIM, np.float32)
            np.testing.assert_array_equal(got[b, k].numpy(), want)


@pytest.mark.parametrize("layout", ["blocks", "interleaved"])
def test_views_with_angles_writes_features_then_angle_features_zero_on_padding(store, rows, layout):
    by_key = {viewpoint_key(s, v): f for s, v, f in rows}
    sim_keys = [store.keys[i] for i in (3, 1, 0)]
    table = FeatureTable(store, sim_keys, "cpu")
    vp = torch.tensor([[0, -1, 2], [1, 1, 0]])
    view = torch.tensor([[4, 0, -1], [35, 2, 9]])
    heading = np.array([[0.3, 1.0, 2.0], [-1.2, 4.0, 6.1]])  # radians
    elevation = np.array([[0.5, 0.0, -0.5], [0.1, -0.52, 0.52]])
    got = table.views_with_angles(vp, view, torch.from_numpy(heading), torch.from_numpy(elevation), layout, repeat=3)
    assert got.shape == (2, 3, DIM + 12)
    for b in range(2):
        for k in range(3):
            v, ix = int(vp[b, k]), int(view[b, k])
            four = [np.sin(heading[b, k]), np.cos(heading[b, k]), np.sin(elevation[b, k]), np.cos(elevation[b, k])]
            angles = np.repeat(four, 3) if layout == "blocks" else np.tile(four, 3)
            if v < 0 or ix < 0:
                np.testing.assert_array_equal(got[b, k].numpy(), np.zeros(DIM + 12, np.float32))
            else:
                np.testing.assert_array_equal(got[b, k, :DIM].numpy(), by_key[sim_keys[v]][ix])
                np.testing.assert_allclose(got[b, k, DIM:].numpy(), angles, rtol=0, atol=1e-6)


def test_views_with_angles_takes_numpy_angles_even_read_only_broadcast_views(store):
    table = FeatureTable(store, store.keys, "cpu")
    vp, view = torch.tensor([[0, 1, 2]]), torch.tensor([[3, 4, 5]])
    heading = np.array([[0.1, 0.2, 0.3]])
    elevation = np.broadcast_to(np.array([0.5]), (1, 3))  # read-only, as panorama_angles returns it
    got = table.views_with_angles(vp, view, heading, elevation, repeat=1)
    ref = table.views_with_angles(vp, view, torch.from_numpy(heading), torch.from_numpy(elevation.copy()), repeat=1)
    torch.testing.assert_close(got, ref, rtol=0, atol=0)
    assert np.array_equal(elevation, np.full((1, 3), 0.5))  # the caller's array is not written


@pytest.mark.parametrize("layout", ["blocks", "interleaved"])
@pytest.mark.parametrize("agent_elevation", [None, np.array([[0.2, -0.4, 0.0]])])
def test_panorama_with_angles_equals_views_with_angles_over_the_36_views(store, layout, agent_elevation):
    # the reference takes sin and cos of each view's relative angle directly; the method takes
    # them from the agent's angles by the difference identities
    table = FeatureTable(store, store.keys, "cpu")
    vp = np.array([[0, -1, 2]])  # (1, 3), one padded entry
    heading = np.array([[0.3, 5.0, -2.2]])  # radians
    got = table.panorama_with_angles(vp, heading, agent_elevation, layout, repeat=2)
    assert got.shape == (1, 3, NUM_VIEWS, DIM + 8)
    views = np.arange(NUM_VIEWS)
    rel_h = VIEW_HEADINGS - heading[..., None]  # (1, 3, 36)
    rel_e = VIEW_ELEVATIONS - (0.0 if agent_elevation is None else agent_elevation[..., None])
    ref = table.views_with_angles(vp[..., None], views, rel_h, rel_e, layout, repeat=2)
    torch.testing.assert_close(got, ref, rtol=0, atol=1e-6)
    assert not got[0, 1].any()  # the padded viewpoint: features and angles zero


def test_panorama_with_angles_of_the_agent_facing_view_3_puts_view_3_straight_ahead(store):
    table = FeatureTable(store, store.keys, "cpu")
    got = table.panorama_with_angles(torch.tensor([1]), torch.tensor([VIEW_HEADINGS[3]]), repeat=1)
    sin_h, cos_h, sin_e, cos_e = got[0, 3 + 12, DIM:].tolist()  # view 15: heading index 3, horizon
    assert (sin_h, cos_h, sin_e, cos_e) == pytest.approx((0.0, 1.0, 0.0, 1.0), abs=1e-6)
    assert got[0, 3, DIM + 2].item() == pytest.approx(-0.5, abs=1e-6)  # view 3 looks 30 deg down


def test_views_with_angles_takes_indices_as_numpy_or_tensors_alike(store):
    table = FeatureTable(store, store.keys, "cpu")
    vp, view = np.array([[0, -1, 2]]), np.array([[3, 4, -1]])
    heading, elevation = np.array([0.1]), np.array([[0.2, 0.3, 0.4]])
    from_numpy = table.views_with_angles(vp, view, heading, elevation)
    from_tensors = table.views_with_angles(torch.from_numpy(vp), torch.from_numpy(view),
                                           torch.from_numpy(heading), torch.from_numpy(elevation))
    torch.testing.assert_close(from_numpy, from_tensors, rtol=0, atol=0)


def test_views_with_angles_rejects_an_unknown_layout(store):
    table = FeatureTable(store, store.keys, "cpu")
    with pytest.raises(ValueError, match="unknown angle layout 'spiral'"):
        table.views_with_angles(torch.tensor([0]), torch.tensor([1]), torch.zeros(1), torch.zeros(1), "spiral")


def test_feature_table_on_cpu_shares_an_in_memory_array(rows):
    store = InMemoryFeatureStore(keys_of(rows), np.stack([f for _, _, f in rows]))
    table = FeatureTable(store, store.keys, torch.device("cpu"))
    assert table.zero_copy and np.shares_memory(table._data.numpy(), store.array)


def test_feature_table_results_do_not_alias_the_store(store):
    table = FeatureTable(store, store.keys, "cpu")
    before = np.array(store.array[0])
    table.panorama(torch.tensor([0])).fill_(123.0)
    np.testing.assert_array_equal(np.asarray(store.array[0]), before)
    assert table.views(torch.tensor([0]), torch.tensor([1])).shape == (1, DIM)


def test_feature_table_reports_missing_viewpoints_once(store):
    with pytest.raises(DataError, match=r"2 of 3 viewpoints.*'scanX_a'.*'scanX_b'"):
        FeatureTable(store, [store.keys[0], "scanX_a", "scanX_b"], "cpu")


# --- CLI ---------------------------------------------------------------------------------------


def test_cli_convert_tsv(tmp_path, tsv, rows, capsys):
    out = tmp_path / "store"
    assert main(["convert-tsv", str(tsv), str(out), "--no-progress"]) == 0
    assert MemmapFeatureStore(out).keys == keys_of(rows)
    assert str(out) in capsys.readouterr().out


def test_cli_reports_data_errors_in_one_line(tmp_path, rows, capsys):
    bad = write_tsv(tmp_path / "bad.tsv", rows, {2: "only\tthree\tcolumns"})
    assert main(["convert-tsv", str(bad), str(tmp_path / "store"), "--no-progress"]) == 2
    err = capsys.readouterr().err.strip()
    assert "Traceback" not in err and len(err.splitlines()) == 1
    assert str(bad) in err and "line 2" in err and "'columns'" in err
