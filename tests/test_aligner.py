"""The sub-path aligner: valid alignments, geometry it must follow, the baseline, the CLI, errors,
the generated train file, and its agreement with the human val_seen annotations."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from worlds import write_connectivity

from fgr2r.data import aligner as al
from fgr2r.data.aligner import (
    ObjectIndex,
    SubPathAligner,
    end_agreement,
    make_generated_train,
    proportional_sub_paths,
    training_fgr2r_file,
)
from fgr2r.data.episodes import check_sub_paths, load_fgr2r, to_chunk_view
from fgr2r.data.graph import NavGraph
from fgr2r.errors import DataError

# North for 3 edges (+y, heading 0), then a 90 degree right turn at viewpoint 3, east for 3.
TURN_POSITIONS = [(0, 0, 0), (0, 2, 0), (0, 4, 0), (0, 6, 0), (2, 6, 0), (4, 6, 0), (6, 6, 0)]
# Flat for 2 edges, up 2 m over edges 2 and 3 (viewpoints 2 -> 4), flat for 2.
STAIR_POSITIONS = [(0, 0, 0), (0, 2, 0), (0, 4, 0), (0, 5, 1.0), (0, 6, 2.0), (0, 8, 2.0), (0, 10, 2.0)]


def _chain(n):
    return [(i, i + 1) for i in range(n - 1)]


@pytest.fixture()
def world(tmp_path):
    """A data root with two straight-ish scans (no objects) and the aligner over them."""
    turn = write_connectivity(tmp_path, "turn", TURN_POSITIONS, _chain(7))
    stairs = write_connectivity(tmp_path, "stairs", STAIR_POSITIONS, _chain(7))
    graph = NavGraph.load(tmp_path, cache=False)
    return tmp_path, {"turn": turn, "stairs": stairs}, SubPathAligner(graph, ObjectIndex(tmp_path / "objects"))


def _valid(sub_paths, path_len):
    check_sub_paths(to_chunk_view(sub_paths), path_len, "test", "0")  # raises if not
    return True


@pytest.mark.parametrize("decode", ["marginal", "viterbi"])
def test_every_alignment_covers_the_path_in_order_with_shared_boundaries(world, decode):
    _, vps, aligner = world
    aligner.decode = decode
    rng = np.random.default_rng(0)
    words = ["walk", "turn", "left", "right", "stop", "up", "the", "stair", "door", "and", "wait"]
    for _ in range(60):
        p = int(rng.integers(1, 8))
        n = int(rng.integers(1, 11))  # sometimes more sub-instructions than viewpoints
        subs = [list(rng.choice(words, int(rng.integers(1, 8)))) for _ in range(n)]
        sub_paths = aligner.align(subs, "turn", vps["turn"][:p], float(rng.uniform(0, 6.28)))
        assert len(sub_paths) == n
        assert _valid(sub_paths, p)


def test_turn_right_sub_instruction_starts_at_the_turn(world):
    _, vps, aligner = world
    subs = [["go", "straight"], ["turn", "right"], ["walk", "to", "the", "door", "and", "stop"]]
    sub_paths = aligner.align(subs, "turn", vps["turn"], heading=0.0)
    assert sub_paths[1][0] == 3  # the boundary before "turn right" is the turning viewpoint
    assert proportional_sub_paths([2, 2, 6], 7)[1][0] != 3  # which word counts alone miss


def test_stairs_sub_instruction_holds_the_climb(world):
    _, vps, aligner = world
    subs = [["walk", "straight", "past", "the", "long", "table"], ["go", "up", "the", "stair"], ["wait"]]
    (_, e0), (s1, e1), (s2, _) = aligner.align(subs, "stairs", vps["stairs"], heading=0.0)
    assert s1 <= 2 and e1 >= 4  # the climbing edges 2->3 and 3->4 lie inside the stairs sub-path
    assert e0 <= 2 and s2 >= 4  # and in no other


def test_proportional_baseline_by_hand():
    # 4 edges; word shares 2/8, 4/8, 8/8 -> ends 1, 2, 4
    assert proportional_sub_paths([2, 2, 4], 5) == ((0, 1), (1, 2), (2, 4))
    # 5 edges; shares 1/3, 2/3, 1 -> 1.67, 3.33, 5 -> ends 2, 3, 5
    assert proportional_sub_paths([1, 1, 1], 6) == ((0, 2), (2, 3), (3, 5))
    # 6 edges; shares 1/4, 3/4 -> 1.5 rounds up to 2, 4.5 up to 5
    assert proportional_sub_paths([1, 2, 1], 7) == ((0, 2), (2, 5), (5, 6))


def test_end_agreement_ignores_the_last_end():
    pred = [((0, 1), (1, 4)), ((0, 2), (2, 3), (3, 4))]
    ref = [((0, 2), (2, 4)), ((0, 2), (2, 2), (2, 4))]
    m = end_agreement(pred, ref)
    assert m["ends"] == 3 and m["exact"] == pytest.approx(1 / 3) and m["mae"] == pytest.approx(2 / 3)


def _items(vps):
    return [{"path_id": 7, "scan": "turn", "path": vps["turn"], "heading": 0.0, "distance": 12.0,
             "instructions": ["Go straight, turn right. Walk to the door and stop.", "Walk to the door."],
             "new_instructions": str([[["go", "straight"], ["turn", "right"], ["walk", "to", "the", "door"]],
                                      [["walk", "to", "the", "door"]]])}]


def test_cli_writes_chunk_view_for_every_instruction(world, tmp_path):
    from fgr2r.align import main

    root, vps, _ = world
    src, out = tmp_path / "in.json", tmp_path / "out" / "aligned.json"
    src.write_text(json.dumps(_items(vps)))
    assert main([str(src), "-o", str(out), "--data-dir", str(root)]) == 0
    (item,) = json.loads(out.read_text())
    assert item["instructions"] == _items(vps)[0]["instructions"]  # other keys kept
    assert [len(v) for v in item["chunk_view"]] == [3, 1]
    assert item["chunk_view"][1] == [[1, 7]]
    for view in item["chunk_view"]:
        check_sub_paths(view, 7, str(out), "7")


@pytest.mark.parametrize("change, field, words", [
    (lambda it: it.pop("new_instructions"), "new_instructions", "missing key"),
    (lambda it: it.update(scan="nowhere"), "scan", "nowhere"),
    (lambda it: it["path"].__setitem__(2, "nosuchviewpoint"), "path", "nosuchviewpoint"),
    (lambda it: it.update(new_instructions="[[['go'], []]]"), "new_instructions", "empty"),
])
def test_bad_input_names_file_item_and_field(world, tmp_path, capsys, change, field, words):
    from fgr2r.align import main

    root, vps, aligner = world
    items = _items(vps)
    change(items[0])
    with pytest.raises(DataError) as err:
        aligner.align_items(items, "in.json")
    assert (err.value.file, err.value.field) == ("in.json", field)
    assert err.value.item.startswith("7") and words in str(err.value)
    src = tmp_path / "bad.json"
    src.write_text(json.dumps(items))
    assert main([str(src), "-o", str(tmp_path / "o.json"), "--data-dir", str(root)]) == 2
    msg = capsys.readouterr().err
    assert str(src) in msg and "item 7" in msg and f"field '{field}'" in msg


def _fake_chunks(texts):
    """Split on '.' and ',' and lower-case: a stand-in for the chunker."""
    out = []
    for t in texts:
        parts = [p.strip() for p in t.replace(",", ".").split(".")]
        out.append([p.lower().split() for p in parts if p])
    return out


def test_a_root_without_objects_keys_its_generated_file_as_made_without_them(world):
    root, vps, _ = world  # no objects/ folder
    (root / "R2R").mkdir()
    # path ids of this test's own: the cache is shared, and its key is the file's content
    items = [{**{k: v for k, v in it.items() if k != "new_instructions"}, "path_id": 500 + k}
             for k, it in enumerate(_items(vps))]
    (root / "R2R" / "R2R_train.json").write_text(json.dumps(items))
    path = make_generated_train(root, _fake_chunks)
    assert path == al.generated_train_path(root)  # where training looks for it
    assert json.loads(path.read_text())[0][al.SETTINGS_KEY]["aligner"].endswith("-no-objects")
    (root / "objects").mkdir()  # objects now: another alignment, another file
    assert al.generated_train_path(root) != path
    assert SubPathAligner.from_data_root(root).fingerprint() == al.default_aligner_fingerprint(root)


def test_generated_train_file_is_cached_and_resolved(world):
    root, vps, aligner = world
    (root / "R2R").mkdir()
    items = [{k: v for k, v in it.items() if k != "new_instructions"} for it in _items(vps)]
    (root / "R2R" / "R2R_train.json").write_text(json.dumps(items))
    with pytest.raises(DataError, match="python -m fgr2r.align --make-train"):
        training_fgr2r_file(root, "generated")
    path = make_generated_train(root, _fake_chunks)
    assert path.parent.parent == al.cache_dir() and path.exists()
    assert training_fgr2r_file(root, "generated") == path == training_fgr2r_file(root, "auto")
    episodes = load_fgr2r("train", root, aligner.graph, file=path)
    assert [e.sub_instructions for e in episodes] == [
        (("go", "straight"), ("turn", "right"), ("walk", "to", "the", "door", "and", "stop")),
        (("walk", "to", "the", "door"),)]
    assert all(len(e.sub_paths) == len(e.sub_instructions) for e in episodes)
    # cached: a second call does not chunk again
    assert make_generated_train(root, lambda texts: pytest.fail("chunked again")) == path
    # a different input is a different cache entry
    (root / "R2R" / "R2R_train.json").write_text(json.dumps(items * 1 + [{**items[0], "path_id": 8}]))
    assert al.generated_train_path(root) != path


def test_the_pipeline_fingerprint_reads_every_source_of_the_package_and_refuses_a_missing_one(tmp_path):
    import fgr2r

    package = Path(fgr2r.__file__).parent
    assert all((package / name).is_file() for name in al.PIPELINE_SOURCES)
    assert al.text_pipeline_fingerprint("stanza") == al.text_pipeline_fingerprint("stanza", package)
    with pytest.raises(FileNotFoundError):
        al.text_pipeline_fingerprint("stanza", tmp_path)


def test_generated_train_key_changes_with_the_chunker_and_aligner_code(world, tmp_path, monkeypatch):
    root, vps, _ = world
    (root / "R2R").mkdir()
    (root / "R2R" / "R2R_train.json").write_text(json.dumps(_items(vps)))
    src = tmp_path / "src"
    src.mkdir()
    for name in al.PIPELINE_SOURCES:
        (src / name).parent.mkdir(exist_ok=True)
        (src / name).write_text(f"# {name}\n")
    before = al.text_pipeline_fingerprint("spacy", src)
    assert al.text_pipeline_fingerprint("spacy", src) == before
    (src / "text" / "spacy_ud.py").write_text("# spacy_ud.py, a new adapter rule\n")
    assert al.text_pipeline_fingerprint("spacy", src) != before
    # and the cache path follows the fingerprint
    path = al.generated_train_path(root)
    monkeypatch.setattr(al, "text_pipeline_fingerprint", lambda parser="spacy", directory=None: "edited")
    assert al.generated_train_path(root) != path


def test_released_train_file_wins_under_auto(tmp_path):
    with pytest.raises(DataError, match="download"):
        training_fgr2r_file(tmp_path, "released")
    (tmp_path / "FGR2R").mkdir()
    (tmp_path / "FGR2R" / "FGR2R_train.json").write_text("[]")
    assert training_fgr2r_file(tmp_path, "auto") == tmp_path / "FGR2R" / "FGR2R_train.json"
    assert training_fgr2r_file(tmp_path, "released") == tmp_path / "FGR2R" / "FGR2R_train.json"
    with pytest.raises(ValueError, match="auto, released, generated"):
        training_fgr2r_file(tmp_path, "human")


# Measured 58.0% exact ends on val_seen (the weights were fitted there; 55.7% in 5-fold by-scan
# cross-validation) and 56.0% on val_unseen, against 40.9% / 42.4% for the proportional baseline.
VAL_SEEN_EXACT_FLOOR = 0.56


@pytest.mark.realdata
def test_agreement_with_human_val_seen_sub_paths(real_root, real_graph):
    episodes = load_fgr2r("val_seen", real_root, real_graph, require_fine_grained=True)
    aligner = SubPathAligner(real_graph, ObjectIndex(Path(real_root) / "objects"))
    got = end_agreement(aligner.align_episodes(episodes), [e.sub_paths for e in episodes])
    base = end_agreement([proportional_sub_paths([len(w) for w in e.sub_instructions], len(e.path))
                          for e in episodes], [e.sub_paths for e in episodes])
    assert got["exact"] >= VAL_SEEN_EXACT_FLOOR
    assert got["exact"] > base["exact"] + 0.1 and got["mae"] < base["mae"]


def test_the_full_output_on_a_hand_built_walk_with_two_turns(tmp_path):
    # A 4 x 4 grid, 1 m apart (x = row, y = column; headings from +y, clockwise). The path goes
    # (0,0) -> (0,2) along +y, turns right at (0,2) (index 2) to run along +x to (2,2), turns left
    # there (index 4) and ends one step on at (2,3). Read as a person would: "walk forward" to the
    # first corner, "turn right" there (one viewpoint), "walk forward" to the second corner, "turn
    # left" onto the last edge, "stop" at the goal (one viewpoint).
    from worlds import grid_world

    cells = grid_world(tmp_path, rows=4, cols=4)
    graph = NavGraph.load(tmp_path, cache=False)
    path = [cells[c] for c in [(0, 0), (0, 1), (0, 2), (1, 2), (2, 2), (2, 3)]]
    subs = [["walk", "forward"], ["turn", "right"], ["walk", "forward"], ["turn", "left"], ["stop"]]
    aligner = al.SubPathAligner(graph)
    assert aligner.align(subs, "grid", path, 0.0) == ((0, 2), (2, 2), (2, 4), (4, 5), (5, 5))
    item = {"scan": "grid", "path_id": 1, "path": path, "heading": 0.0, "new_instructions": repr([subs])}
    (out,) = aligner.align_items([item], "hand.json")
    assert out["chunk_view"] == [[[1, 3], [3, 3], [3, 5], [5, 6], [6, 6]]]  # 1-based, as released
    assert {k: out[k] for k in item} == item  # every other key kept


def test_with_a_progress_bar_the_chunker_runs_in_batches_and_gives_the_same_items(world):
    from fgr2r.data.aligner import CHUNK_BATCH, chunk_and_align

    _, vps, aligner = world
    items = [{k: v for k, v in it.items() if k != "new_instructions"} for it in _items(vps)]
    items = [{**items[k % len(items)], "path_id": k} for k in range(CHUNK_BATCH)]  # > CHUNK_BATCH instructions
    calls = []

    def chunks(texts):
        calls.append(len(texts))
        return _fake_chunks(texts)

    with_bar = chunk_and_align(items, "train.json", chunks, aligner, progress=True)
    n = sum(len(it["instructions"]) for it in items)
    assert calls == [CHUNK_BATCH] * (n // CHUNK_BATCH) + ([n % CHUNK_BATCH] if n % CHUNK_BATCH else [])
    assert with_bar == chunk_and_align(items, "train.json", _fake_chunks, aligner)


def test_generating_train_sub_instructions_without_the_parser_is_one_line_with_both_ways_out(world, monkeypatch):
    from fgr2r.run.prepare import generate_train_subinstr
    from fgr2r.text import parsers

    root, vps, _ = world
    (root / "R2R").mkdir()
    (root / "R2R" / "R2R_train.json").write_text(json.dumps(_items(vps)))

    def no_spacy(name, **options):
        raise parsers.ParserUnavailableError(f"the spaCy backend needs spaCy: {parsers._spacy_install_hint()}")

    monkeypatch.setattr(parsers, "get_parser", no_spacy)
    released = root / "FGR2R" / "FGR2R_train.json"
    with pytest.raises(DataError) as err:
        generate_train_subinstr(root, released, lambda *a: None, progress=False)
    message = str(err.value)
    assert message.startswith(f"{released}: is not here, and generating the training sub-instructions needs")
    assert "pip install 'fgr2r[spacy]'" in message and f"python -m fgr2r.download --only FGR2R --data-dir {root}" in message
    assert "\n" not in message


# ------------------------------------------------------------ the settings a generated file records
def _train_source(root, vps):
    (root / "R2R").mkdir(exist_ok=True)
    items = [{k: v for k, v in it.items() if k != "new_instructions"} for it in _items(vps)]
    src = root / "R2R" / "R2R_train.json"
    src.write_text(json.dumps(items))
    return src


def test_a_generated_file_records_the_aligner_version_and_the_source_it_was_made_from(world):
    import hashlib

    root, vps, aligner = world
    src = _train_source(root, vps)
    items = json.loads(make_generated_train(root, _fake_chunks, aligner=aligner).read_text())
    (settings,) = {json.dumps(it[al.SETTINGS_KEY], sort_keys=True) for it in items}
    settings = json.loads(settings)
    assert settings["version"] == al.ALIGNER_VERSION
    assert settings["source_sha256"] == hashlib.sha256(src.read_bytes()).hexdigest()
    assert (settings["parser"], settings["aligner"]) == ("spacy", aligner.fingerprint())


@pytest.mark.parametrize("recorded, made_again", [({"version": al.ALIGNER_VERSION + 1}, True),
                                                  ({"source_sha256": "0" * 64}, True),
                                                  (None, False)])  # from before settings were recorded
def test_a_cached_generated_file_recording_other_settings_is_made_again(world, recorded, made_again):
    root, vps, aligner = world
    _train_source(root, vps)
    path = make_generated_train(root, _fake_chunks, aligner=aligner)
    items = json.loads(path.read_text())
    for it in items:  # another writer's file at the same path
        if recorded is None:
            del it[al.SETTINGS_KEY]
        else:
            it[al.SETTINGS_KEY] = {**it[al.SETTINGS_KEY], **recorded}
    path.write_text(json.dumps(items))
    calls, lines = [], []
    again = make_generated_train(root, lambda texts: calls.append(texts) or _fake_chunks(texts), aligner=aligner,
                                 log=lines.append)
    assert again == path and len(calls) == int(made_again)
    assert any("generating it again" in line for line in lines) == made_again
    if made_again:
        assert json.loads(path.read_text())[0][al.SETTINGS_KEY] == al.generated_settings(
            root / "R2R" / "R2R_train.json", aligner_fingerprint=aligner.fingerprint())


def _run_config(root, choice):
    from omegaconf import OmegaConf

    return OmegaConf.create({"subinstr": True, "progress": False,
                             "data": {"root": str(root), "train_split": "train", "train_subinstr": choice}})


def _generated_file(path, vps, settings):
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps([{**it, al.SETTINGS_KEY: settings} for it in _items(vps)]))
    return path


@pytest.mark.parametrize("recorded, stale", [("the run's", False), ("an older version", True), ("none", False)])
def test_training_regenerates_a_cached_train_file_only_when_it_records_other_settings(world, monkeypatch, recorded,
                                                                                      stale):
    from fgr2r.run import prepare

    root, vps, _ = world
    src = _train_source(root, vps)
    settings = al.generated_settings(src, aligner_fingerprint=al.default_aligner_fingerprint(root))  # no objects
    cached = _generated_file(al.generated_train_path(root), vps, {
        "the run's": settings, "an older version": {**settings, "version": settings["version"] - 1},
        "none": None}[recorded])
    made = []
    monkeypatch.setattr(prepare, "generate_train_subinstr", lambda *a, **k: made.append(a) or cached)
    assert prepare.train_subinstr_file(_run_config(root, "auto"), log=lambda *a: None) == cached
    assert len(made) == int(stale)


@pytest.mark.parametrize("change, field", [({"version": al.ALIGNER_VERSION + 1}, "version"),
                                           ({"source_sha256": "0" * 64}, "source_sha256")])
def test_a_given_generated_train_file_of_other_settings_is_refused_naming_the_setting(world, tmp_path, change, field):
    from fgr2r.run.prepare import train_subinstr_file

    root, vps, _ = world
    src = _train_source(root, vps)
    given = _generated_file(tmp_path / "mine.json", vps, {**al.generated_settings(src), **change})
    with pytest.raises(DataError) as err:
        train_subinstr_file(_run_config(root, str(given)), log=lambda *a: None)
    assert str(err.value).startswith(f"{given}: field 'subinstr_settings.{field}': ")
    assert "\n" not in str(err.value)


def test_a_given_train_file_generated_from_the_run_s_split_or_recording_nothing_is_taken(world, tmp_path):
    from fgr2r.run.prepare import train_subinstr_file

    root, vps, _ = world
    src = _train_source(root, vps)
    generated = _generated_file(tmp_path / "generated.json", vps, al.generated_settings(src))
    released = tmp_path / "released.json"
    released.write_text(json.dumps(_items(vps)))
    for file in (generated, released):
        assert train_subinstr_file(_run_config(root, str(file)), log=lambda *a: None) == file
