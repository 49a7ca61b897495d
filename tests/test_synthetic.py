"""The synthetic world (:mod:`fgr2r.data.synthetic`): the real loaders, simulator, metrics and
feature builder read it unchanged, and what it says is true of its geometry.

Most tests share one world of the default size, generated once through
:func:`synthetic_data_root` into a temporary cache. Expected values are recomputed here from the
written files (and, for objects, from the 3-D boxes in ``layout/``), not taken from the
generator's own bookkeeping.
"""

from __future__ import annotations

import ast
import json
import math
import re
from pathlib import Path

import numpy as np
import pytest

from fgr2r.data.episodes import load_fgr2r, load_r2r
from fgr2r.data.graph import NavGraph
from fgr2r.data.object_features import build_object_features
from fgr2r.data.synthetic import (
    GENERATOR_VERSION,
    WorldSizes,
    generate_world,
    synthetic_data_root,
)
from fgr2r.data.synthetic.catalog import ROOM_KINDS, all_names
from fgr2r.data.views import nearest_view
from fgr2r.eval.score import score
from fgr2r.sim.panoramic import PanoramicEnv
from fgr2r.synthetic import main

SPLITS = ("train", "val_seen", "val_unseen")
SMALL = {"num_train_houses": 2, "num_unseen_houses": 1, "train_paths_per_house": 6,
             "val_seen_paths_per_house": 2, "val_unseen_paths_per_house": 4}
FOCAL = 240 / math.tan(math.radians(30))  # 640 x 480 pinhole, 60 degree vertical field of view


@pytest.fixture(scope="module")
def root(tmp_path_factory) -> Path:
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("FGR2R_CACHE", str(tmp_path_factory.mktemp("synthetic-cache")))
        yield synthetic_data_root(seed=0)


@pytest.fixture(scope="module")
def graph(root) -> NavGraph:
    return NavGraph.load(root)


@pytest.fixture(scope="module")
def fgr2r(root, graph) -> dict:
    return {split: load_fgr2r(split, root, graph) for split in SPLITS}


def read(root: Path, rel: str):
    return json.loads((root / rel).read_text())


def all_files(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


# ------------------------------------------------------------------------------ determinism
def test_same_seed_same_bytes_other_seed_other_world(tmp_path):
    a = all_files(generate_world(tmp_path / "a", seed=5, **SMALL))
    b = all_files(generate_world(tmp_path / "b", seed=5, **SMALL))
    c = all_files(generate_world(tmp_path / "c", seed=6, **SMALL))
    assert a == b
    assert set(a) == set(b)
    assert a["R2R/R2R_train.json"] != c["R2R/R2R_train.json"]
    conn_a = [v for k, v in a.items() if k.startswith("connectivity/") and k.endswith(".json")]
    conn_c = [v for k, v in c.items() if k.startswith("connectivity/") and k.endswith(".json")]
    assert not set(conn_a) & set(conn_c)


def test_data_root_is_cached_by_seed_and_sizes(tmp_path, monkeypatch):
    monkeypatch.setenv("FGR2R_CACHE", str(tmp_path))
    first = synthetic_data_root(seed=3, **SMALL)
    assert first.parent == tmp_path / "synthetic"
    assert first.name == f"v{GENERATOR_VERSION}-3-{WorldSizes(**SMALL).key()}"
    stamp = (first / "world.json").stat().st_mtime_ns
    assert synthetic_data_root(seed=3, **SMALL) == first
    assert (first / "world.json").stat().st_mtime_ns == stamp  # not generated again
    assert synthetic_data_root(seed=4, **SMALL) != first
    assert not [p for p in (tmp_path / "synthetic").iterdir() if p.name.endswith(".tmp")]
    world = read(first, "world.json")
    assert world["seed"] == 3 and world["version"] == GENERATOR_VERSION and world["sizes"] == WorldSizes(**SMALL).__dict__


def test_unknown_size_is_refused_with_the_known_ones(tmp_path):
    with pytest.raises(TypeError, match="known: num_train_houses"):
        generate_world(tmp_path, seed=0, num_houses=3)


def test_command_line_writes_a_root_and_refuses_to_overwrite(tmp_path, capsys):
    out = tmp_path / "world"
    args = ["--out", str(out), "--seed", "2", "--train-houses", "1", "--unseen-houses", "1",
            "--train-paths", "4", "--val-seen-paths", "1", "--val-unseen-paths", "2"]
    assert main(args) == 0
    printed = capsys.readouterr().out
    assert printed.strip().splitlines()[-1] == str(out)
    assert "val_unseen" in printed
    for rel in ("connectivity/scans.txt", "objects", "R2R/R2R_val_seen.json", "FGR2R/FGR2R_train.json",
                "world.json", "README"):
        assert (out / rel).exists(), rel
    assert main(args) == 2  # not empty
    assert "--force" in capsys.readouterr().err
    assert main(args + ["--force"]) == 0


# ------------------------------------------------------------------------------ loaders
def test_real_loaders_accept_every_split(root, graph, fgr2r):
    scans = (root / "connectivity" / "scans.txt").read_text().split()
    assert graph.scans == scans and len(scans) == 10
    sizes = WorldSizes()
    expected = {"train": sizes.num_train_houses * sizes.train_paths_per_house,
                "val_seen": sizes.num_train_houses * sizes.val_seen_paths_per_house,
                "val_unseen": sizes.num_unseen_houses * sizes.val_unseen_paths_per_house}
    for split in SPLITS:
        r2r = load_r2r(split, root, graph)
        assert len(r2r) == 3 * expected[split]
        assert [e.instr_id for e in r2r] == [e.instr_id for e in fgr2r[split]]
        assert all(e.has_sub_instructions and e.sub_paths is not None for e in fgr2r[split])
    # some houses have a viewpoint that is not included, as Matterport3D's do
    written = sum(len(read(root, f"connectivity/{s}_connectivity.json")) for s in scans)
    assert written > len(graph)
    for s in scans:
        sd = graph.scan_data[s]
        assert (sd.visible | ~sd.adjacency).all()  # a navigable neighbour is visible
        assert (sd.visible == sd.visible.T).all()


def test_val_seen_houses_are_train_houses_and_val_unseen_are_not(fgr2r):
    scans = {split: {e.scan for e in eps} for split, eps in fgr2r.items()}
    assert scans["val_seen"] <= scans["train"]
    assert not scans["val_unseen"] & scans["train"]
    paths = {split: {e.path for e in eps} for split, eps in fgr2r.items()}
    assert not paths["train"] & paths["val_seen"]


def test_paths_are_shortest_four_to_seven_viewpoints_two_metres_apart(root, graph, fgr2r):
    steps = []
    for split in SPLITS:
        items = {it["path_id"]: it for it in read(root, f"R2R/R2R_{split}.json")}
        for ep in fgr2r[split]:
            idx = graph.indices(ep.scan, ep.path)
            length = float(np.sum(graph.edge_length(idx[:-1], idx[1:])))
            assert 4 <= len(ep.path) <= 7
            assert len(set(ep.path)) == len(ep.path)
            assert length == pytest.approx(graph.distance(idx[0], idx[-1]), abs=1e-6)
            assert ep.distance == pytest.approx(length, abs=0.006)
            assert 0.0 <= ep.heading < 2 * math.pi
            assert len(items[ep.path_id]["instructions"]) == 3
            steps += graph.edge_length(idx[:-1], idx[1:]).tolist()
    assert 1.5 < np.mean(steps) < 2.5 and max(steps) < 3.6
    headings = {ep.heading for eps in fgr2r.values() for ep in eps}
    assert len(headings) > 300  # continuous, not a few canned values


def test_houses_have_rooms_of_many_kinds_and_a_few_hundred_viewpoints_at_most(root, graph):
    kinds = set()
    for scan in graph.scans:
        layout = read(root, f"layout/{scan}_layout.json")
        kinds |= {r["kind"] for r in layout["rooms"]}
        assert 40 <= len(graph.scan_viewpoints(scan)) <= 300
        assert {r["kind"] for r in layout["rooms"]} >= {"hallway", "stairs", "kitchen", "bedroom"}
    assert kinds >= {"bedroom", "kitchen", "bathroom", "living room", "hallway", "dining room", "stairs"}
    degree = (graph.neighbours >= 0).sum(1)
    assert 2.5 < degree.mean() < 6 and degree.min() >= 1


def test_stairs_join_floors_and_some_paths_take_them(graph, fgr2r):
    for scan in graph.scans:
        z = graph.positions[graph.scan_viewpoints(scan), 2]
        assert z.max() - z.min() > 2.5  # at least two floors
    nb = graph.neighbours
    valid = nb >= 0
    dz = np.abs(graph.positions[np.where(valid, nb, 0), 2] - graph.positions[:, None, 2])
    climbing = valid & (dz > 0.5)
    assert set(graph.scan_of[np.flatnonzero(climbing.any(1))]) == set(range(len(graph.scans)))
    for split in SPLITS:
        on_stairs = 0
        for ep in fgr2r[split]:
            z = graph.positions[graph.indices(ep.scan, ep.path), 2]
            on_stairs += bool(np.any(np.abs(np.diff(z)) > 0.5))
        assert on_stairs > 0, split


# ------------------------------------------------------------------------------ simulator, metrics, features
def test_shortest_path_teacher_scores_success_one(graph, fgr2r):
    for split in ("val_seen", "val_unseen"):
        episodes = fgr2r[split]
        env = PanoramicEnv(graph, max_steps=12)
        obs = env.reset(episodes)
        while not obs.ended.all():
            obs = env.step(obs.teacher)
        trajectories = {ep.instr_id: [step[0] for step in t] for ep, t in zip(episodes, env.trajectories())}
        summary = score(graph, episodes, trajectories).summary
        assert summary["sr"] == 1.0 and summary["spl"] == pytest.approx(1.0) and summary["ndtw"] == pytest.approx(1.0)


def test_object_feature_builder_runs_and_sees_objects_everywhere(root, graph):
    keys, array, names = build_object_features(graph, root / "objects")
    assert keys == graph.keys and array.shape == (len(graph), 36, len(names))
    objects = [k for k, n in enumerate(names) if n.startswith("object:")]
    assert {"object:bed", "object:toilet", "object:refrigerator", "object:stair"} <= set(names)
    seen = array[:, :, objects].sum(axis=(1, 2)) > 0
    assert seen.mean() > 0.9


def test_object_names_come_from_the_generator_catalogue(root, graph):
    names = set(all_names())
    for scan in graph.scans:
        for objs in read(root, f"objects/{scan}_objects.json").values():
            assert {o["name"] for o in objs.values()} <= names


@pytest.mark.realdata
def test_object_names_are_in_the_real_vocabulary(real_root):
    real = set()
    for path in (real_root / "objects").glob("*_objects.json"):
        for objs in json.loads(path.read_text()).values():
            real |= {o["name"] for o in objs.values()}
    assert set(all_names()) <= real


def test_visible_pos_and_boxes_follow_the_objects_direction(root, graph):
    checked = 0
    for scan in graph.scans:
        layout = read(root, f"layout/{scan}_layout.json")["objects"]
        for vp, objs in read(root, f"objects/{scan}_objects.json").items():
            cam = graph.positions[graph.index(scan, vp)]
            for oid, o in objs.items():
                assert len(o["visible_pos"]) == len(o["bbox2d"]) > 0
                assert o["visible_pos"] == sorted(set(o["visible_pos"]))
                for x, y, w, h in o["bbox2d"]:
                    assert 0 <= x and 0 <= y and w >= 2 and h >= 2 and x + w <= 640 and y + h <= 480
                d = np.array(layout[oid]["centre"]) - cam
                horiz = math.hypot(d[0], d[1])
                heading = math.atan2(d[0], d[1]) % (2 * math.pi)
                elevation = math.atan2(d[2], horiz)
                if horiz < 0.3 or abs(elevation) > math.radians(45):
                    continue
                view = int(nearest_view(np.array(heading), np.array(elevation)))
                assert view in o["visible_pos"], (scan, vp, oid)
                # the centre projects inside the object's box in that view
                vh, ve = (view % 12) * math.pi / 6, (view // 12 - 1) * math.pi / 6
                fwd = np.array([math.sin(vh) * math.cos(ve), math.cos(vh) * math.cos(ve), math.sin(ve)])
                right = np.array([math.cos(vh), -math.sin(vh), 0.0])
                up = np.cross(right, fwd)
                u = 320 + FOCAL * (d @ right) / (d @ fwd)
                v = 240 - FOCAL * (d @ up) / (d @ fwd)
                x, y, w, h = o["bbox2d"][o["visible_pos"].index(view)]
                assert x - 1 <= u <= x + w + 1 and y - 1 <= v <= y + h + 1, (scan, vp, oid)
                # and every view that lists the object has part of its box in front of it
                corners = np.array(layout[oid]["corners"]) - cam  # (8, 3)
                for ix in o["visible_pos"]:
                    h_, e_ = (ix % 12) * math.pi / 6, (ix // 12 - 1) * math.pi / 6
                    ahead = np.array([math.sin(h_) * math.cos(e_), math.cos(h_) * math.cos(e_), math.sin(e_)])
                    assert (corners @ ahead).max() > 0, (scan, vp, oid, ix)
                checked += 1
    assert checked > 1000


# ------------------------------------------------------------------------------ language
def test_sub_instruction_statistics_are_like_fgr2r(fgr2r):
    for split, episodes in fgr2r.items():
        lengths = np.array([e - s + 1 for ep in episodes for s, e in ep.sub_paths])
        counts = np.array([len(ep.sub_paths) for ep in episodes])
        assert 2.0 <= lengths.mean() <= 3.0, split
        assert 0.05 <= (lengths == 1).mean() <= 0.25, split
        assert 3.0 <= counts.mean() <= 4.0, split
        assert lengths.max() <= 7 and counts.min() >= 1


def test_sub_instruction_words_align_with_the_raw_text(fgr2r):
    capitals = 0
    for episodes in fgr2r.values():
        for ep in episodes:
            text = ep.instruction
            tokens = re.findall(r"[a-z]+", text.lower())
            words = [w for sub in ep.sub_instructions for w in sub]
            assert len(words) == len(tokens), text
            for w, t in zip(words, tokens):  # lemma = the token or a prefix of it (stairs -> stair)
                assert w == w.lower() and w.isalpha() and t.startswith(w), (w, t, text)
            assert text.endswith(".") and "  " not in text
            capitals += text[0].isupper()
    assert capitals > 0.9 * sum(len(e) for e in fgr2r.values())


def test_the_span_aligner_places_every_sub_instruction_word(fgr2r):
    from fgr2r.text import (  # the library's own modules: a broken import fails, never skips
        spans,
        tokenizer,
    )

    for ep in fgr2r["val_unseen"]:
        tokens = tokenizer.tokenize(ep.instruction)
        words = [w for sub in ep.sub_instructions for w in sub]
        assert len(spans.align_words(words, tokens)) == len(words), ep.instruction
        starts = [s for s, _ in spans.sub_instruction_spans(ep.sub_instructions, tokens)]
        for sub, start in zip(ep.sub_instructions, starts):
            assert tokens[start].startswith(sub[0]), (ep.instruction, sub)


def _turn(graph, ep, k) -> float:
    """Heading change (radians, right positive) at path index k, from the start heading at k = 0."""
    idx = graph.indices(ep.scan, ep.path)
    out = float(graph.heading(idx[k], idx[k + 1]))
    before = ep.heading if k == 0 else float(graph.heading(idx[k - 1], idx[k]))
    return (out - before + math.pi) % (2 * math.pi) - math.pi


def test_what_sub_instructions_say_happens_on_their_sub_paths(root, graph, fgr2r):
    room_of_word = {w: kind for kind, rk in ROOM_KINDS.items() for w in rk.phrases}
    layouts = {s: read(root, f"layout/{s}_layout.json") for s in graph.scans}
    checked = {"turn": 0, "stairs": 0, "enter": 0, "ahead": 0}
    for episodes in fgr2r.values():
        for ep in episodes:
            z = graph.positions[graph.indices(ep.scan, ep.path), 2]
            for words, (s, e) in zip(ep.sub_instructions, ep.sub_paths):
                text = " ".join(words)
                if s == e and re.fullmatch(r"(and |then )*(turn|make a|take a) (to your |to the )?(left|right)( turn)?", text):
                    t = _turn(graph, ep, s)
                    assert (t < 0) == text.endswith(("left", "left turn")), (text, ep.instr_id)
                    assert abs(t) >= math.radians(60)
                    checked["turn"] += 1
                if re.search(r"\b(up|down) the stair\b", text):
                    rise = z[e] - z[s]
                    assert abs(rise) > 1.0 and (rise > 0) == (" up the stair" in text), (text, ep.instr_id)
                    checked["stairs"] += 1
                m = re.match(r"(and |then )*(enter|walk into|go into|step into) the (\w+( room| area)?)\b", text)
                one_clause = " and " not in text[4:]  # a merged sub-instruction goes on after entering
                if m and m.group(3) in room_of_word and one_clause:
                    rooms = layouts[ep.scan]["viewpoints"][ep.path[e]]["rooms"]
                    kinds = {layouts[ep.scan]["rooms"][r]["kind"] for r in rooms}
                    assert room_of_word[m.group(3)] in kinds, (text, ep.instr_id)
                    checked["enter"] += 1
                    if text.endswith((" ahead", " in front of you")):  # the way in is straight on
                        rooms_on = [layouts[ep.scan]["viewpoints"][ep.path[j]]["rooms"] for j in range(s, e + 1)]
                        first = next(j for j, r in enumerate(rooms_on, start=s)
                                     if room_of_word[m.group(3)] in {layouts[ep.scan]["rooms"][x]["kind"] for x in r})
                        if first > s:
                            assert abs(_turn(graph, ep, first - 1)) < math.radians(30), (text, ep.instr_id)
                            checked["ahead"] += 1
    assert min(checked.values()) > 10, checked


def test_new_instructions_are_a_python_literal_of_lemma_lists(root):
    for split in SPLITS:
        for item in read(root, f"FGR2R/FGR2R_{split}.json"):
            subs = ast.literal_eval(item["new_instructions"])
            assert len(subs) == len(item["instructions"]) == len(item["chunk_view"])
            for words, views in zip(subs, item["chunk_view"]):
                assert len(words) == len(views)
                assert views[0][0] == 1 and views[-1][1] == len(item["path"])
