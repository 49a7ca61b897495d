"""The speaker: path inputs, loss, overfitting, decoding rules, sampled paths, the command line.

Model tests run on a few real val_seen paths (one scan's graph, random features: fast and
distinct per viewpoint); the command-line test trains a tiny speaker on the synthetic world.
"""

from __future__ import annotations

import itertools
import json
import math
from dataclasses import replace

import networkx as nx
import numpy as np
import pytest
import torch

from fgr2r.data.episodes import load_r2r
from fgr2r.data.features import FeatureTable, RandomFeatureStore
from fgr2r.data.graph import NavGraph
from fgr2r.data.sample_paths import PathShape, read_paths, sample_paths, write_paths
from fgr2r.data.views import nearest_view
from fgr2r.errors import DataError
from fgr2r.models.speaker import (
    SPECIALS,
    Speaker,
    SpeakerConfig,
    encode_instructions,
    path_inputs,
)
from fgr2r.text.tokenizer import BOS, EOS, PAD, UNK, Vocab, tokenize
from fgr2r.train.speaker import corpus_bleu4, load_speaker

TINY = SpeakerConfig(word_embedding=32, hidden=64, dropout=0.0, feature_dropout=0.0, angle_repeat=4)


@pytest.fixture(scope="module")
def few(real_root):
    """Six val_seen paths with their first instruction, the graph of their scans, random features."""
    episodes = [e for e in load_r2r("val_seen", real_root) if e.instr_id.endswith("_0")][:6]
    graph = NavGraph.load(real_root, scans=sorted({e.scan for e in episodes}))
    features = FeatureTable(RandomFeatureStore(graph.keys, dim=16, seed=3), graph.keys)
    vocab = Vocab.build([e.instruction for e in episodes], min_count=1, specials=SPECIALS)
    inputs = path_inputs(graph, [graph.indices(e.scan, e.path) for e in episodes], [e.heading for e in episodes])
    ids = encode_instructions([e.instruction for e in episodes], vocab)
    return episodes, graph, features, vocab, inputs, ids


def fit(speaker, inputs, features, ids, steps, lr=1e-2):
    opt = torch.optim.Adam(speaker.parameters(), lr=lr)
    losses = []
    for _ in range(steps):
        loss = speaker.loss(inputs, features, ids)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(float(loss.detach()))
    return losses


@pytest.mark.realdata
def test_path_inputs_follow_the_path_geometry(few):
    episodes, graph, *_, inputs, _ = few
    for b, ep in enumerate(episodes):
        path = graph.indices(ep.scan, ep.path)
        assert int(inputs.lengths[b]) == len(path)
        assert inputs.viewpoint[b, : len(path)].tolist() == path.tolist()
        agent_heading = ep.heading  # the start heading, then the direction of each move
        for t in range(len(path) - 1):
            move = float(graph.heading(path[t], path[t + 1]))
            rel = (move - agent_heading + math.pi) % (2 * math.pi) - math.pi
            assert math.isclose(float(inputs.action_heading[b, t]), rel, abs_tol=1e-5) or \
                math.isclose(abs(rel), math.pi, abs_tol=1e-5)
            elev = float(graph.elevation(path[t], path[t + 1]))
            assert math.isclose(float(inputs.action_elevation[b, t]), elev, abs_tol=1e-5)
            assert int(inputs.action_view[b, t]) == int(nearest_view(np.array(move), np.array(elev)))
            agent_heading = move
        assert int(inputs.action_view[b, len(path) - 1]) == -1  # STOP at the goal
        assert (inputs.viewpoint[b, len(path):] == -1).all()


@pytest.mark.realdata
def test_stop_step_reads_zeros_and_missing_edge_is_a_clear_error(few):
    episodes, graph, features, vocab, inputs, _ = few
    speaker = Speaker(TINY, vocab, features.dim)
    actions, pano = speaker.path_features(inputs, features)
    last = inputs.lengths - 1
    stop = actions[torch.arange(len(inputs)), last]
    assert torch.count_nonzero(stop) == 0
    assert torch.equal(pano[0, 0, 5, : features.dim], features.views(inputs.viewpoint[0, :1], torch.tensor([5]))[0])
    path = graph.indices(episodes[0].scan, episodes[0].path)
    with pytest.raises(DataError, match="item 7: field 'path'.*not neighbours"):
        path_inputs(graph, [[path[0], path[-1]]], [0.0], names=[7])


@pytest.mark.realdata
def test_environmental_dropout_wrapper_masks_what_the_speaker_reads(few):
    from fgr2r.data.feature_dropout import ChannelMaskedFeatures

    _, _, features, vocab, inputs, _ = few
    mask = torch.zeros(features.dim)
    mask[3] = 2.0
    masked = ChannelMaskedFeatures(features, mask)
    speaker = Speaker(replace(TINY, feature_dropout=0.5), vocab, features.dim).train()
    plain_actions, plain_pano = speaker.path_features(inputs, features)
    actions, pano = speaker.path_features(inputs, masked)
    assert torch.equal(pano[..., : features.dim], plain_pano[..., : features.dim] * mask)
    assert torch.equal(actions[..., features.dim:], plain_actions[..., features.dim:])  # angles untouched
    # training mode, feature dropout 0.5, no other dropout: only the plain table is dropped out
    assert not torch.equal(speaker.encode(inputs, features)[0], speaker.encode(inputs, features)[0])
    assert torch.equal(speaker.encode(inputs, masked)[0], speaker.encode(inputs, masked)[0])


@pytest.mark.realdata
def test_loss_starts_near_log_vocabulary_and_falls(few):
    _, _, features, vocab, inputs, ids = few
    torch.manual_seed(0)
    speaker = Speaker(TINY, vocab, features.dim)
    losses = fit(speaker, inputs, features, ids, steps=30)
    assert abs(losses[0] - math.log(len(vocab))) < 0.3  # uniform predictions at initialisation
    assert losses[-1] < 0.5 * losses[0]


@pytest.mark.realdata
def test_overfits_a_handful_of_paths_to_bleu_one(few):
    episodes, _, features, vocab, inputs, ids = few
    torch.manual_seed(0)
    speaker = Speaker(TINY, vocab, features.dim)
    fit(speaker, inputs, features, ids, steps=150)
    words = speaker.generate(inputs, features)
    refs = [[tokenize(e.instruction)] for e in episodes]
    assert corpus_bleu4(refs, words) >= 0.9
    assert sum(w == r[0] for w, r in zip(words, refs)) >= 5  # word for word, nearly all
    # log p(instruction | path) is highest for the path's own instruction
    scores = torch.stack([speaker.log_prob(inputs, features, ids[[k] * len(episodes)]) for k in range(len(episodes))])
    assert torch.equal(scores.argmax(1), torch.arange(len(episodes)))


@pytest.mark.realdata
def test_greedy_decoding_bans_unk_and_ends_at_eos(few):
    _, _, features, vocab, inputs, _ = few
    torch.manual_seed(0)
    speaker = Speaker(TINY, vocab, features.dim)
    with torch.no_grad():  # an untrained speaker that would rather say <UNK>, <PAD> or <BOS>, never <EOS>
        speaker.projection.bias.zero_()
        speaker.projection.bias[[vocab.id(UNK), vocab.id(PAD), vocab.id(BOS)]] = 50.0
        speaker.projection.bias[vocab.id(EOS)] = -50.0
    speaker.train()
    ids = speaker.decode(inputs, features, max_decode=9)
    assert speaker.training  # the caller's mode is restored
    assert ids.shape == (len(inputs), 9)
    for row in ids.tolist():
        assert vocab.id(UNK) not in row and vocab.id(PAD) not in row and vocab.id(BOS) not in row
        assert row.index(vocab.id(EOS)) == 8  # forced at the end
    with torch.no_grad():  # one that would end at once still says a word first
        speaker.projection.bias[vocab.id(EOS)] = 100.0
    ids = speaker.decode(inputs, features, max_decode=9)
    assert ids.shape == (len(inputs), 2) and (ids[:, 1] == vocab.id(EOS)).all()
    assert all(len(w) == 1 and w[0] not in SPECIALS for w in speaker.generate(inputs, features))


def test_long_instructions_keep_their_eos():
    vocab = Vocab(["<PAD>", "<UNK>", "<EOS>", "<BOS>", "go"], SPECIALS)
    ids = encode_instructions(["go " * 10, "go"], vocab, max_length=6)
    assert ids.tolist() == [[3, 4, 4, 4, 4, 2], [3, 4, 2, 0, 0, 0]]


@pytest.mark.realdata
def test_sampled_paths_are_shortest_and_shaped_like_r2r(real_root):
    scans = ["8WUmhLawc2A", "1LXtFkjw3qL"]
    graph = NavGraph.load(real_root, scans=scans)
    shape = PathShape()
    items = sample_paths(real_root, 40, seed=5, scans=scans, graph=graph)
    assert len(items) == 40 and len({i["path_id"] for i in items}) == 40
    assert items == sample_paths(real_root, 40, seed=5, scans=scans, graph=graph)  # deterministic
    assert items != sample_paths(real_root, 40, seed=6, scans=scans, graph=graph)
    nets = {s: graph.to_networkx(s) for s in scans}
    val = {(i["scan"], i["path"][0], i["path"][-1]) for split in ("val_seen", "val_unseen")
           for i in json.loads((real_root / "R2R" / f"R2R_{split}.json").read_text())}
    for item in items:
        path, net = item["path"], nets[item["scan"]]
        assert shape.min_viewpoints <= len(path) <= shape.max_viewpoints
        length = sum(net[a][b]["weight"] for a, b in itertools.pairwise(path))  # it walks real edges
        best = nx.dijkstra_path_length(net, path[0], path[-1])
        assert math.isclose(length, best, rel_tol=1e-9) and math.isclose(item["distance"], best, abs_tol=0.005)
        assert shape.min_distance <= best <= shape.max_distance
        assert 0 <= item["heading"] < 2 * math.pi
        assert (item["scan"], path[0], path[-1]) not in val and (item["scan"], path[-1], path[0]) not in val


@pytest.mark.realdata
def test_sampling_excludes_validation_pairs(real_root):
    scan = "8WUmhLawc2A"  # a train scan with val_seen paths
    graph = NavGraph.load(real_root, scans=[scan])
    val = [i for i in json.loads((real_root / "R2R" / "R2R_val_seen.json").read_text()) if i["scan"] == scan]
    assert val
    every = sample_paths(real_root, None, scans=[scan], graph=graph)
    kept = {(i["path"][0], i["path"][-1]) for i in every}
    unfiltered = sample_paths(real_root, None, scans=[scan], graph=graph, exclude_splits=())
    dropped = {(i["path"][0], i["path"][-1]) for i in unfiltered} - kept
    expected = {(i["path"][0], i["path"][-1]) for i in val} | {(i["path"][-1], i["path"][0]) for i in val}
    assert dropped and dropped <= expected and not kept & expected


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    from fgr2r.run.config import compose
    from fgr2r.train.speaker import train_speaker

    run_dir = tmp_path_factory.mktemp("speaker_run")
    overrides = ["data.source=synthetic", f"run_dir={run_dir}", "iterations=4", "batch_size=8", "eval_every=2",
                 "progress=false", "tensorboard=false", "features=random", "features.dim=8", "max_eval_paths=6",
                 "speaker.hidden=16", "speaker.word_embedding=8", "speaker.angle_repeat=2", "speaker.max_decode=12"]
    summary = train_speaker(compose(overrides, config_name="speaker"), overrides, log=lambda *a: None)
    return run_dir, summary


def test_training_keeps_last_and_best_checkpoints(tiny_run):
    run_dir, summary = tiny_run
    assert summary["iterations"] == 4 and summary["best"]["iteration"] in (2, 4)
    rows = [json.loads(line) for line in (run_dir / "metrics.jsonl").read_text().splitlines()]
    assert [r["iteration"] for r in rows if "val_unseen/bleu4" in r] == [2, 4]
    for name in ("last", "best_val_unseen_bleu"):
        loaded = load_speaker(run_dir / "checkpoints" / f"{name}.pt")
        assert loaded.speaker.cfg.hidden == 16 and loaded.vocab.words[:4] == list(SPECIALS)
    assert load_speaker(run_dir / "checkpoints" / "last.pt").iteration == 4



def test_an_exported_speaker_loads_with_the_same_weights_and_its_bleu(tiny_run, tmp_path):
    from fgr2r.run.checkpoint import export_checkpoint, load_checkpoint

    run_dir, summary = tiny_run
    src = run_dir / "checkpoints" / "best_val_unseen_bleu.pt"
    out = export_checkpoint(src, tmp_path / "speaker.pt")
    a, b = load_speaker(src), load_speaker(out)
    assert a.vocab.words == b.vocab.words and a.speaker.cfg == b.speaker.cfg
    for (name, x), (_, y) in zip(a.speaker.state_dict().items(), b.speaker.state_dict().items()):
        assert torch.equal(x, y), name
    exported = load_checkpoint(out)["exported"]
    assert exported["evaluation"]["val_unseen/bleu4"] == summary["best"]["val_unseen/bleu4"]
    assert "optimizer" not in load_checkpoint(out)

def test_generated_file_round_trips_through_load_r2r(tiny_run, tmp_path, capsys):
    from fgr2r.speak import main

    run_dir, _ = tiny_run
    root = str(load_speaker(run_dir / "checkpoints" / "last.pt").config.data.root)
    paths_file, out = tmp_path / "paths.json", tmp_path / "aug.json"
    assert main(["sample-paths", "--data-root", root, "--num-paths", "12", "-o", str(paths_file)]) == 0
    assert main(["generate", "--speaker", str(run_dir / "checkpoints" / "last.pt"), "--paths", str(paths_file),
                 "-o", str(out)]) == 0
    sampled = json.loads(paths_file.read_text())
    episodes = load_r2r("aug", root, NavGraph.load(root), file=out)
    assert [e.instr_id for e in episodes] == [f"{i['path_id']}_0" for i in sampled]  # one instruction per path
    assert [list(e.path) for e in episodes] == [i["path"] for i in sampled]
    assert all(0 < len(tokenize(e.instruction)) < 12 and "<" not in e.instruction for e in episodes)
    import hashlib

    provenance = json.loads((tmp_path / "aug.json.provenance.json").read_text())
    ckpt = run_dir / "checkpoints" / "last.pt"
    assert provenance["speaker"]["sha256"] == hashlib.sha256(ckpt.read_bytes()).hexdigest()
    assert provenance["speaker"]["iteration"] == 4 and provenance["instructions"] == len(episodes)
    assert provenance["paths"]["sha256"] == hashlib.sha256(paths_file.read_bytes()).hexdigest()
    assert main(["bleu", "--speaker", str(run_dir / "checkpoints" / "last.pt"), "--split", "val_seen",
                 "--max-paths", "4"]) == 0
    assert "val_seen: BLEU-4" in capsys.readouterr().out


def test_corrupt_or_foreign_checkpoint_is_a_clear_error(tiny_run, tmp_path, capsys):
    from fgr2r.run.checkpoint import save_checkpoint
    from fgr2r.speak import main

    run_dir, _ = tiny_run
    good = (run_dir / "checkpoints" / "last.pt").read_bytes()
    cut = tmp_path / "cut.pt"
    cut.write_bytes(good[: len(good) // 2])
    with pytest.raises(DataError, match=f"{cut}: not a readable checkpoint"):
        load_speaker(cut)
    follower = save_checkpoint(tmp_path / "follower.pt", model={}, config={})
    with pytest.raises(DataError, match="follower.pt: field 'kind': not a speaker checkpoint"):
        load_speaker(follower)
    ckpt = torch.load(run_dir / "checkpoints" / "last.pt", weights_only=True)
    ckpt["model"]["projection.weight"] = torch.zeros(3, 3)
    save_checkpoint(tmp_path / "bad_weights.pt", **{k: v for k, v in ckpt.items() if k != "format"})
    with pytest.raises(DataError, match="bad_weights.pt: field 'model': weights do not fit"):
        load_speaker(tmp_path / "bad_weights.pt")
    assert main(["bleu", "--speaker", str(cut)]) == 2
    assert f"error: {cut}: not a readable checkpoint" in capsys.readouterr().err


def test_bad_paths_file_names_file_item_and_field(tiny_run, tmp_path):
    run_dir, _ = tiny_run
    loaded = load_speaker(run_dir / "checkpoints" / "last.pt")
    graph = NavGraph.load(loaded.config.data.root)
    scan = graph.scans[0]
    good = {"scan": scan, "path_id": 3, "path": [graph.viewpoints[graph.scan_viewpoints(scan)[0]]], "heading": 0.5}
    cases = [({**good, "path": ["nowhere"]}, "item 3: field 'path': viewpoint 'nowhere'"),
             ({**good, "scan": "noscan"}, "item 3: field 'scan': unknown scan 'noscan'"),
             ({k: v for k, v in good.items() if k != "heading"}, "item 3: field 'heading': missing key")]
    for item, message in cases:
        file = write_paths([item], tmp_path / "p.json")
        with pytest.raises(DataError, match=f"{file}: {message}"):
            read_paths(file, graph)
    with pytest.raises(DataError, match="missing.json: no such paths file"):
        read_paths(tmp_path / "missing.json", graph)


@pytest.mark.realdata
def test_real_data_gets_the_official_schedule_and_a_frozen_config(real_root, tmp_path):
    from dataclasses import fields

    from omegaconf.errors import ReadonlyConfigError

    from fgr2r.run.config import compose
    from fgr2r.train.speaker import derive_speaker

    cfg = derive_speaker(compose([f"data.root={real_root}", f"run_dir={tmp_path}"], config_name="speaker"),
                         log=lambda *a: None)
    assert (cfg.iterations, cfg.batch_size, cfg.optimizer.lr, cfg.optimizer.grad_clip) == (80000, 64, 1e-4, 40.0)
    assert set(cfg.speaker) == {f.name for f in fields(SpeakerConfig)}
    assert SpeakerConfig(**cfg.speaker) == SpeakerConfig()  # the yaml's values are the dataclass's
    with pytest.raises(ReadonlyConfigError):
        cfg.seed = 2
    with pytest.raises(ValueError, match="select_split=val_unseen is not among eval_splits"):
        derive_speaker(compose([f"data.root={real_root}", "eval_splits=[val_seen]", f"run_dir={tmp_path}"],
                               config_name="speaker"), log=lambda *a: None)
