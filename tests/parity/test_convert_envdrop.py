"""``python -m fgr2r.convert --from envdrop [--speaker]``: official EnvDrop snapshots become fgr2r
checkpoints that evaluate (listener) and load (speaker); files of another layout are refused.

The official files are written here as ``Seq2SeqAgent.save`` and ``Speaker.save`` write them
(one ``torch.save`` of ``{network: {"epoch", "state_dict", "optimizer"}}``), with the seeded
weights of the parity fixtures resized to a vocabulary of R2R train (the official format: one
word per line, ``<PAD> <UNK> <EOS>`` then words with at least 5 occurrences by frequency).
"""

from __future__ import annotations

import pytest
import torch
from parity_io import load_fixture, seeded_state_dict

pytestmark = [pytest.mark.parity, pytest.mark.realdata]

VOCAB_SIZED = {"encoder.embedding.weight", "decoder.embedding.weight", "decoder.projection.weight",
               "decoder.projection.bias"}


@pytest.fixture(scope="module")
def small_root(real_root, tmp_path_factory):
    """The real data of two scans: the first eight val_unseen paths of its first scan, and R2R
    train's paths of one train scan (random 2048-d features of all 10,567 viewpoints are 3 GB)."""
    import json
    import shutil

    root = tmp_path_factory.mktemp("data")
    (root / "R2R").mkdir()
    (root / "connectivity").mkdir()
    unseen = json.loads((real_root / "R2R" / "R2R_val_unseen.json").read_text())
    unseen = [item for item in unseen if item["scan"] == unseen[0]["scan"]][:8]
    train = json.loads((real_root / "R2R" / "R2R_train.json").read_text())
    train = [item for item in train if item["scan"] == train[0]["scan"]]
    (root / "R2R" / "R2R_val_unseen.json").write_text(json.dumps(unseen))
    (root / "R2R" / "R2R_train.json").write_text(json.dumps(train))
    scans = [unseen[0]["scan"], train[0]["scan"]]
    for scan in scans:
        shutil.copy(real_root / "connectivity" / f"{scan}_connectivity.json", root / "connectivity")
    (root / "connectivity" / "scans.txt").write_text("".join(f"{s}\n" for s in scans))
    return root


@pytest.fixture(scope="module")
def vocab_file(real_root, tmp_path_factory):
    from fgr2r.data.episodes import load_r2r
    from fgr2r.text.tokenizer import Vocab

    vocab = Vocab.build([e.instruction for e in load_r2r("train", real_root)], min_count=5)
    path = tmp_path_factory.mktemp("vocab") / "train_vocab.txt"
    path.write_text("".join(f"{w}\n" for w in vocab.words))
    return path


def official_snapshot(fixture: str, vocab_file, path, seed: int = 3):
    """Write an official snapshot of the fixture's networks, sized for ``vocab_file`` (+ <BOS>);
    -> its state (keys ``<network>.<key>``)."""
    fx = load_fixture(fixture)
    words = len(vocab_file.read_text().splitlines()) + 1  # the Tokenizer appends <BOS>
    template = {k: torch.empty((words, *v.shape[1:]) if k in VOCAB_SIZED else v.shape, dtype=v.dtype)
                for k, v in fx["official_state"].items()}
    state = seeded_state_dict(template, seed)
    snapshot = {}
    for net in dict.fromkeys(k.split(".")[0] for k in state):
        own = {k[len(net) + 1:]: v for k, v in state.items() if k.startswith(net + ".")}
        params = [torch.nn.Parameter(v) for v in own.values() if v.is_floating_point()]
        snapshot[net] = {"epoch": 5, "state_dict": own, "optimizer": torch.optim.RMSprop(params, lr=1e-4).state_dict()}
    torch.save(snapshot, path)
    return state


def test_an_official_listener_converts_and_evaluates_on_val_unseen(small_root, vocab_file, tmp_path):
    from fgr2r.convert import main
    from fgr2r.eval.run import evaluate_checkpoint
    from fgr2r.run.checkpoint import load_checkpoint

    state = official_snapshot("envdrop", vocab_file, tmp_path / "best_val_unseen")
    out = tmp_path / "envdrop.pt"
    assert main(["--from", "envdrop", str(tmp_path / "best_val_unseen"), "--vocab", str(vocab_file), "-o", str(out),
                 "features=random", f"data.root={small_root}"]) == 0
    ckpt = load_checkpoint(out)
    words, model = ckpt["vocab"], ckpt["model"]
    official_words = vocab_file.read_text().splitlines() + ["<BOS>"]
    for word in ("<BOS>", "walk", official_words[-2]):  # a word's embedding row follows the word
        assert torch.equal(model["backbone.embedding.weight"][words.index(word)],
                           state["encoder.embedding.weight"][official_words.index(word)])
    assert torch.equal(model["backbone.candidate_query.weight"], state["decoder.candidate_att_layer.linear_in.weight"])
    results = evaluate_checkpoint(out, ["val_unseen"], data_root=str(small_root), max_episodes=8, device="cpu",
                                  progress=False, out_dir=tmp_path / "eval", log=lambda *a: None)
    result = results["val_unseen"]
    assert len(result.per_episode) == 8 and 0.0 <= result.metrics["sr"] <= 1.0


def test_an_official_speaker_converts_and_loads(small_root, vocab_file, tmp_path):
    from fgr2r.convert import main
    from fgr2r.run.speaker_io import load_speaker

    state = official_snapshot("envdrop_speaker", vocab_file, tmp_path / "best_val_unseen_bleu")
    out = tmp_path / "speaker.pt"
    assert main(["--from", "envdrop", "--speaker", str(tmp_path / "best_val_unseen_bleu"), "--vocab",
                 str(vocab_file), "-o", str(out), "features=random", f"data.root={small_root}"]) == 0
    loaded = load_speaker(out)
    official_words = vocab_file.read_text().splitlines() + ["<BOS>"]
    rows = torch.tensor([official_words.index(w) for w in loaded.vocab.words])
    assert torch.equal(loaded.speaker.projection.weight, state["decoder.projection.weight"][rows])
    assert torch.equal(loaded.speaker.projection.bias, state["decoder.projection.bias"][rows])
    assert loaded.speaker.cfg.padding == "read"


@pytest.mark.parametrize("wrong", ["random", "speaker"])
def test_a_file_of_another_layout_is_refused_in_one_line_naming_missing_and_extra_keys(
        wrong, vocab_file, tmp_path, capsys):
    from fgr2r.convert import main

    path = tmp_path / "wrong.pt"
    if wrong == "random":
        torch.save({"weight": torch.zeros(3, 3), "bias": torch.zeros(3)}, path)
    else:  # the speaker's snapshot given as the listener's
        official_snapshot("envdrop_speaker", vocab_file, path)
    assert main(["--from", "envdrop", str(path), "--vocab", str(vocab_file), "-o", str(tmp_path / "out.pt")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err
    assert "not the listener of envdrop: missing critic.state2value.0.bias" in err
    assert ("; extra bias, weight" if wrong == "random" else "; extra decoder.baseline_projection.0.bias") in err
    assert not (tmp_path / "out.pt").exists()
