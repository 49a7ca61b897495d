"""``python -m fgr2r.convert --from seq2seq``: official files in, an evaluable checkpoint out.

The official files are written as ``Seq2SeqAgent.save`` writes them (``torch.save`` of the
encoder's, then the decoder's ``state_dict``), from the fixture's seeded official weights with
the embedding sized to a vocabulary file in the official format (one word per line, the base
vocabulary first) built from R2R train's words seen at least 5 times, as the official
``build_vocab`` counts them. The evaluation reads the real val_unseen's first paths, in a data
root holding the connectivity of their scans only (symbolic links to the real files): random
2048-d features for the whole graph's 10,567 viewpoints would take 3.1 GB.
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import pytest
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from parity_io import load_fixture, seeded_tensor  # noqa: E402

from fgr2r.convert import main as convert_main  # noqa: E402
from fgr2r.data.episodes import load_r2r  # noqa: E402
from fgr2r.run.checkpoint import load_checkpoint  # noqa: E402
from fgr2r.text.tokenizer import Vocab  # noqa: E402

pytestmark = [pytest.mark.parity, pytest.mark.realdata]


@pytest.fixture(scope="module")
def official_run(real_root, tmp_path_factory):
    """(encoder file, decoder file, vocabulary file, the official state by '<part>.<key>')."""
    tmp = tmp_path_factory.mktemp("official_seq2seq")
    words = Vocab.build((e.instruction for e in load_r2r("train", real_root))).words
    vocab_file = tmp / "train_vocab.txt"
    vocab_file.write_text("".join(f"{w}\n" for w in words))  # as the official write_vocab
    fixture = load_fixture("seq2seq")
    state = dict(fixture["official_state"])
    key = "encoder.embedding.weight"
    state[key] = seeded_tensor(27, key, (len(words), state[key].shape[1]), torch.float32)
    files = []
    for part in ("encoder", "decoder"):
        files.append(tmp / f"seq2seq_sample_imagenet_train_{part[:3]}_iter_20000")
        torch.save({k[len(part) + 1:]: v for k, v in state.items() if k.startswith(part + ".")}, files[-1])
    return files[0], files[1], vocab_file, state


@pytest.fixture(scope="module")
def val_unseen_root(real_root, tmp_path_factory):
    """A data root with R2R train and val_unseen's first 3 paths (9 instructions), and the
    connectivity of their scans."""
    root = tmp_path_factory.mktemp("val_unseen_root")
    items = json.loads((real_root / "R2R" / "R2R_val_unseen.json").read_text())[:3]
    (root / "R2R").mkdir()
    (root / "R2R" / "R2R_val_unseen.json").write_text(json.dumps(items))
    (root / "R2R" / "R2R_train.json").symlink_to(real_root / "R2R" / "R2R_train.json")
    (root / "connectivity").mkdir()
    scans = sorted({it["scan"] for it in items})
    for scan in scans:
        name = f"{scan}_connectivity.json"
        (root / "connectivity" / name).symlink_to(real_root / "connectivity" / name)
    (root / "connectivity" / "scans.txt").write_text("\n".join(scans) + "\n")
    return root


def test_converted_checkpoint_holds_the_official_weights_and_evaluates(official_run, val_unseen_root, tmp_path):
    enc, dec, vocab_file, state = official_run
    ckpt = tmp_path / "seq2seq.pt"
    code = convert_main(["--from", "seq2seq", str(enc), str(dec), "--vocab", str(vocab_file), "-o", str(ckpt),
                         "features=random", f"data.root={val_unseen_root}"])
    assert code == 0
    saved = load_checkpoint(ckpt)
    words = vocab_file.read_text().split("\n")[:-1]
    assert saved["vocab"] == words  # the base vocabulary first: fgr2r's order is the official one
    model = saved["model"]
    assert torch.equal(model["backbone.encoder.embedding.weight"], state["encoder.embedding.weight"])
    assert torch.equal(model["backbone.action_embedding.weight"], state["decoder.embedding.weight"][:7])
    assert torch.equal(model["backbone.attention_out.weight"], state["decoder.attention_layer.linear_out.weight"])

    from fgr2r.eval.run import evaluate_checkpoint

    results = evaluate_checkpoint(ckpt, ["val_unseen"], data_root=str(val_unseen_root), max_episodes=8, device="cpu",
                                  progress=False, log=lambda *a: None, out_dir=tmp_path / "eval")
    metrics = results["val_unseen"].metrics
    assert len(results["val_unseen"].trajectories) == 8
    assert all(math.isfinite(metrics[m]) for m in ("pl", "ne", "sr", "spl"))


def test_the_files_in_the_wrong_order_are_refused_in_one_line(official_run, tmp_path, capsys):
    enc, dec, vocab_file, _ = official_run
    code = convert_main(["--from", "seq2seq", str(dec), str(enc), "--vocab", str(vocab_file),
                         "-o", str(tmp_path / "out.pt")])
    err = capsys.readouterr().err.strip()
    assert code == 2 and len(err.splitlines()) == 1
    assert "missing" in err and "encoder2decoder.weight" in err and "extra" in err and "decoder2action" in err
    assert not (tmp_path / "out.pt").exists()


def test_a_random_state_dict_is_refused_in_one_line(official_run, tmp_path, capsys):
    _, dec, vocab_file, _ = official_run
    other = tmp_path / "other.pt"
    torch.save({"fc.weight": torch.zeros(2, 2), "fc.bias": torch.zeros(2)}, other)
    code = convert_main(["--from", "seq2seq", str(other), str(dec), "--vocab", str(vocab_file),
                         "-o", str(tmp_path / "out.pt")])
    err = capsys.readouterr().err.strip()
    assert code == 2 and len(err.splitlines()) == 1
    assert str(other) in err and "missing embedding.weight" in err and "extra fc.bias, fc.weight" in err


def test_a_vocabulary_of_another_size_is_refused_in_one_line(official_run, tmp_path, capsys):
    enc, dec, vocab_file, state = official_run
    short = tmp_path / "vocab.txt"
    short.write_text("".join(f"{w}\n" for w in vocab_file.read_text().split("\n")[:-2]))  # one word fewer
    code = convert_main(["--from", "seq2seq", str(enc), str(dec), "--vocab", str(short), "-o", str(tmp_path / "out.pt")])
    err = capsys.readouterr().err.strip()
    rows = state["encoder.embedding.weight"].shape[0]
    assert code == 2 and len(err.splitlines()) == 1
    assert f"{rows} rows" in err and f"{rows - 1} words" in err
