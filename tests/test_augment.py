"""Training with speaker-generated episodes: the Speaker-Follower schedule (pre-train on train +
augmented, then train alone), and the sub-instructions of augmented instructions."""

import json

import pytest
from agent_fixtures import tiny_overrides

from fgr2r.data.aligner import chunk_and_align
from fgr2r.data.episodes import read_items
from fgr2r.errors import DataError
from fgr2r.run.augment import load_augmented_episodes
from fgr2r.run.config import compose, derive
from fgr2r.train.trainer import Trainer

QUIET = lambda *a, **k: None  # noqa: E731


def _augmented_file(root, tmp_path, n=6):
    """R2R-format augmentation: val_unseen paths (not among the tiny training episodes, which
    are val_seen's) with one instruction each, as the speaker writes them."""
    items = read_items(root / "R2R" / "R2R_val_unseen.json")[:n]
    out = [{"path_id": 900000 + k, "scan": it["scan"], "path": it["path"], "heading": it["heading"],
            "distance": it["distance"], "instructions": [it["instructions"][0]]} for k, it in enumerate(items)]
    file = tmp_path / "aug.json"
    file.write_text(json.dumps(out))
    return file, {it["scan"] for it in items}


@pytest.mark.realdata
def test_pretraining_draws_from_train_and_augmented_then_from_train_alone(real_root, tmp_path):
    file, aug_scans = _augmented_file(real_root, tmp_path)
    over = tiny_overrides(real_root, "speaker_follower", False, tmp_path / "run", episodes=6,
                          extra=[f"augment.file={file}", "augment.pretrain_iterations=3", "iterations=5",
                                 "batch_size=6", "eval_every=1000"])
    trainer = Trainer(derive(compose(over), log=QUIET), log=QUIET)
    assert len(trainer.exp.augment_items) == 6
    scans = []
    real_next = trainer.next_batch

    def spy():
        batch = real_next()
        g = trainer.exp.graph
        scans.append({g.scans[g.scan_of[int(v)]] for v in batch.start})
        return batch

    trainer.next_batch = spy
    for _ in range(5):
        trainer.train_step()
    train_scans = {it.episode.scan for it in trainer.exp.train_items}
    assert not (aug_scans & train_scans)
    assert any(s & aug_scans for s in scans[:3])  # 3 batches of 6 from a pool of 12: some augmented
    assert all(not (s & aug_scans) for s in scans[3:])


@pytest.mark.realdata
def test_augmented_instructions_get_chunked_sub_instructions_and_aligned_sub_paths(real_root, real_graph, tmp_path):
    file, _ = _augmented_file(real_root, tmp_path, n=3)
    episodes = load_augmented_episodes(file, real_root, real_graph, subinstr=True, log=QUIET)
    assert len(episodes) == 3
    for ep in episodes:
        words = [w for sub in ep.sub_instructions for w in sub]
        assert len(ep.sub_instructions) >= 1 and words
        # the sub-paths tile the path: first starts at 0, each starts where the previous ends, the last ends at the goal
        assert ep.sub_paths[0][0] == 0 and ep.sub_paths[-1][1] == len(ep.path) - 1
        assert all(a[1] == b[0] for a, b in zip(ep.sub_paths, ep.sub_paths[1:]))


def test_an_empty_augmented_instruction_is_a_data_error_naming_the_file():
    items = [{"path_id": 7, "scan": "s", "path": ["a", "b"], "instructions": ["  "]}]
    with pytest.raises(DataError, match=r"aug.json: item 7: field 'instructions': empty instruction"):
        chunk_and_align(items, "aug.json", lambda texts: [[["go"]]] * len(texts), aligner=None)
