"""``python -m fgr2r.convert --from speaker_follower [--speaker]``: official files, saved as the
official code saves them (``<prefix>_enc`` and ``<prefix>_dec``, each a module's
``state_dict``), become fgr2r checkpoints that evaluate (the follower) or load and compute the
official outputs (the speaker); files of another layout are refused in one line."""

from __future__ import annotations

import json
import math
import os
from collections import OrderedDict

import pytest
import torch
from parity_io import assert_close, load_fixture, seeded_tensor
from test_parity_speaker_follower_speaker import (
    OFFICIAL_WORDS,
    in_official_order,
    instruction_ids,
    path_inputs,
    table,
)

from fgr2r.convert import main as convert_main
from fgr2r.data.episodes import load_r2r
from fgr2r.official import get_layout, to_fgr2r_state
from fgr2r.run.speaker_io import load_speaker
from fgr2r.text.tokenizer import BOS, EOS, PAD, UNK, Vocab

pytestmark = pytest.mark.parity


def save_official(prefix, state, parts=("encoder", "decoder")):
    """What ``Seq2SeqAgent.save`` / ``Seq2SeqSpeaker.save`` write: two state_dict files."""
    files = []
    for part, suffix in zip(parts, ("_enc", "_dec")):
        own = OrderedDict((k[len(part) + 1:], v) for k, v in state.items() if k.startswith(part + "."))
        torch.save(own, f"{prefix}{suffix}")
        files.append(f"{prefix}{suffix}")
    return files


def write_vocab(path, words):
    path.write_text("".join(w + "\n" for w in words))
    return str(path)


def small_root(real_root, tmp_path, paths=3):
    """A data root of the first ``paths`` paths of the real val_unseen and their scans' graphs
    (linked): random 2048-d features for 3 scans, not for all 90."""
    items = json.loads((real_root / "R2R" / "R2R_val_unseen.json").read_text())[:paths]
    scans = sorted({it["scan"] for it in items})
    root = tmp_path / "data"
    (root / "connectivity").mkdir(parents=True)
    (root / "R2R").mkdir()
    for s in scans:
        name = f"{s}_connectivity.json"
        os.symlink(real_root / "connectivity" / name, root / "connectivity" / name)
    (root / "connectivity" / "scans.txt").write_text("".join(s + "\n" for s in scans))
    (root / "R2R" / "R2R_val_unseen.json").write_text(json.dumps(items))
    os.symlink(real_root / "R2R" / "R2R_train.json", root / "R2R" / "R2R_train.json")  # read for its scans
    return root


@pytest.mark.realdata
def test_an_official_follower_converts_and_evaluates_on_val_unseen(real_root, tmp_path):
    from fgr2r.eval.run import evaluate_checkpoint

    # the official vocabulary file's format: <PAD> <UNK> <EOS>, then R2R train words by count
    vocab = Vocab.build([e.instruction for e in load_r2r("train", real_root)], min_count=5, specials=(PAD, UNK, EOS))
    fx = load_fixture("speaker_follower")
    state = dict(fx["official_state"])
    seed = 20180611
    state["encoder.embedding.weight"] = seeded_tensor(seed, "encoder.embedding.weight", (len(vocab.words), 300),
                                                      torch.float32)
    files = save_official(tmp_path / "follower_sample_imagenet_mean_pooled_train_iter_20000", state)
    ckpt = tmp_path / "converted.pt"
    root = small_root(real_root, tmp_path)
    code = convert_main(["--from", "speaker_follower", *files, "--vocab", write_vocab(tmp_path / "train_vocab.txt",
                         vocab.words), "-o", str(ckpt), "features=random", f"data.root={root}"])
    assert code == 0 and ckpt.is_file()
    results = evaluate_checkpoint(ckpt, ["val_unseen"], data_root=root, max_episodes=8, device="cpu",
                                  progress=False, out_dir=tmp_path / "eval", log=lambda *a: None)
    metrics = results["val_unseen"].metrics
    assert {"pl", "ne", "sr", "spl"} <= set(metrics) and not any(math.isnan(v) for v in metrics.values())
    saved = torch.load(ckpt, map_location="cpu", weights_only=True)["model"]
    assert torch.equal(saved["backbone.score_u.weight"], state["decoder.decoder2action.linear_in_a.weight"])
    assert len(results["val_unseen"].trajectories) == 8


def test_an_official_speaker_converts_into_a_speaker_that_computes_the_official_logits(tmp_path):
    fx = load_fixture("speaker_follower_speaker")
    files = save_official(tmp_path / "speaker_teacher_imagenet_mean_pooled_train_iter_20000", fx["official_state"])
    ckpt = tmp_path / "speaker.pt"
    code = convert_main(["--from", "speaker_follower", "--speaker", *files, "--vocab",
                         write_vocab(tmp_path / "train_vocab.txt", OFFICIAL_WORDS), "-o", str(ckpt),
                         f"data.root={tmp_path / 'no data'}"])
    assert code == 0
    speaker = load_speaker(ckpt).speaker.eval()
    assert speaker.vocab.words[3] == BOS and speaker.vocab.words[4] == OFFICIAL_WORDS[3]
    _, order = to_fgr2r_state(get_layout("speaker_follower", speaker=True), fx["official_state"], OFFICIAL_WORDS)
    with torch.no_grad():
        logits = speaker.logits(path_inputs(fx), table(fx), instruction_ids(fx, speaker))
    assert_close("logits after the round trip", in_official_order(logits, order), fx["outputs"]["logits"])


@pytest.mark.parametrize("wrong", ["swapped", "random", "speaker"])
def test_files_of_another_layout_are_refused_in_one_line_naming_keys(tmp_path, capsys, wrong):
    fx = load_fixture("speaker_follower")
    files = save_official(tmp_path / "run", fx["official_state"])
    if wrong == "swapped":  # the decoder's file where the encoder's goes
        files = files[::-1]
    elif wrong == "random":
        torch.save({"weight": torch.zeros(3, 3), "lstm.weight_ih": torch.zeros(4, 2)}, files[0])
    else:  # the speaker's files given to the follower's layout
        files = save_official(tmp_path / "speaker", load_fixture("speaker_follower_speaker")["official_state"])
    vocab = write_vocab(tmp_path / "vocab.txt", OFFICIAL_WORDS)
    out = tmp_path / "out.pt"
    capsys.readouterr()
    code = convert_main(["--from", "speaker_follower", *files, "--vocab", vocab, "-o", str(out)])
    err = capsys.readouterr().err.strip()
    assert code == 2 and not out.exists()
    assert len(err.splitlines()) == 1 and "not the encoder of speaker_follower" in err
    assert "missing" in err and "extra" in err
    assert files[0] in err
