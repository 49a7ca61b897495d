"""``python -m fgr2r.convert --from selfmonitor``: an official Self-Monitoring checkpoint, written
as the official main.py saves it, becomes an fgr2r checkpoint that evaluates; files of another
layout, or of an official model fgr2r does not build, are refused in one line (exit 2)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from fgr2r.agents.selfmonitor import SPECIALS
from fgr2r.convert import main as convert_main
from fgr2r.official.selfmonitor import sinusoid_table

sys.path.insert(0, str(Path(__file__).resolve().parent))
from parity_io import load_fixture  # noqa: E402

pytestmark = pytest.mark.parity


@pytest.fixture(scope="module")
def fixture():
    return load_fixture("selfmonitor")


def official_checkpoint(fix, path: Path, opts: dict | None = None, drop: tuple[str, ...] = ()) -> Path:
    """Save the fixture's official weights as main.py does (utils.save_checkpoint): one file with
    the options (an argparse.Namespace), the epoch, both state_dicts and the optimiser's state."""
    state = dict(fix["official_state"])
    state["policy.lang_position.pe"] = sinusoid_table(80, 512)[None]
    policy = {k[len("policy."):]: v for k, v in state.items() if k.startswith("policy.") and k not in drop}
    encoder = {k[len("encoder."):]: v for k, v in state.items() if k.startswith("encoder.") and k not in drop}
    options = {**fix["inputs"]["official_opts"], **(opts or {})}
    torch.save({"opts": argparse.Namespace(**options), "epoch": 301, "state_dict": policy,
                "encoder_state_dict": encoder, "best_success_rate": 0.42,
                "optimizer": {"state": {}, "param_groups": [{"lr": 1e-4, "params": list(range(31))}]},
                "max_episode_len": 10}, path)
    return path


def official_vocab_file(root, path: Path) -> Path:
    """The official train vocabulary's format (tasks/R2R-pano/data/train_vocab.txt: one word a
    line, <PAD> <START> <EOS> <UNK> first), built from R2R train's words seen 5 times or more."""
    from fgr2r.data.episodes import load_r2r
    from fgr2r.text.tokenizer import Vocab

    vocab = Vocab.build([e.instruction for e in load_r2r("train", root)], min_count=5, specials=SPECIALS)
    path.write_text("".join(w + "\n" for w in vocab.words))
    return path


def first_val_unseen_root(real_root: Path, tmp: Path, paths: int = 3) -> Path:
    """A data root holding the first ``paths`` paths of the real val_unseen (9 instructions) and
    the connectivity of their scans, R2R train and FGR2R as they are: the same first episodes
    as the whole root, without drawing random features for all 10,567 viewpoints (3 GB)."""
    import json

    root = tmp / "data"
    (root / "R2R").mkdir(parents=True)
    (root / "connectivity").mkdir()
    items = json.loads((real_root / "R2R" / "R2R_val_unseen.json").read_text())[:paths]
    (root / "R2R" / "R2R_val_unseen.json").write_text(json.dumps(items))
    (root / "R2R" / "R2R_train.json").symlink_to(real_root / "R2R" / "R2R_train.json")
    if (real_root / "FGR2R").is_dir():
        (root / "FGR2R").symlink_to(real_root / "FGR2R")
    scans = sorted({it["scan"] for it in items})
    for scan in scans:
        name = f"{scan}_connectivity.json"
        (root / "connectivity" / name).symlink_to(real_root / "connectivity" / name)
    (root / "connectivity" / "scans.txt").write_text("\n".join(scans) + "\n")
    return root


def convert(files, vocab, out, *extra) -> int:
    return convert_main(["--from", "selfmonitor", *map(str, files), "--vocab", str(vocab), "-o", str(out), *extra])


@pytest.mark.realdata
def test_an_official_checkpoint_converts_and_evaluates_on_val_unseen(fixture, real_root, tmp_path):
    from fgr2r.eval.run import evaluate_checkpoint

    vocab = official_vocab_file(real_root, tmp_path / "train_vocab.txt")
    assert len(vocab.read_text().splitlines()) == fixture["inputs"]["vocab_size"]  # 992, as the official file
    ckpt = official_checkpoint(fixture, tmp_path / "cogrounding-selfmonitoring-agent_model_best.pth.tar")
    out = tmp_path / "converted.pt"
    root = first_val_unseen_root(real_root, tmp_path)
    assert convert([ckpt], vocab, out, "features=random", f"data.root={root}") == 0
    results = evaluate_checkpoint(out, ["val_unseen"], data_root=str(root), max_episodes=8, device="cpu",
                                  progress=False, log=lambda *a: None)
    metrics = results["val_unseen"].metrics
    assert metrics["n"] == 8 and len(results["val_unseen"].trajectories) == 8
    for name in ("sr", "spl", "ne", "pl", "osr", "ndtw"):
        assert name in metrics and np.isfinite(metrics[name])
    assert 0.0 <= metrics["sr"] <= 1.0 and metrics["pl"] > 0


def test_a_random_state_dict_is_refused_naming_its_keys(fixture, tmp_path, capsys):
    bad = tmp_path / "random.pt"
    torch.save({"layer.weight": torch.zeros(3, 3), "layer.bias": torch.zeros(3)}, bad)
    vocab = tmp_path / "vocab.txt"
    vocab.write_text("<PAD>\n<START>\n<EOS>\n<UNK>\nwalk\n")
    assert convert([bad], vocab, tmp_path / "out.pt") == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "missing" in err and "extra layer.bias" in err
    assert not (tmp_path / "out.pt").exists()


def test_another_architectures_checkpoint_is_refused_naming_its_keys(fixture, tmp_path, capsys):
    # main.py --arch speaker-baseline saves the same file without the progress monitor's layers
    ckpt = official_checkpoint(fixture, tmp_path / "baseline.pth.tar", opts={"arch": "self-monitoring"},
                               drop=("policy.critic.0.weight", "policy.critic.0.bias"))
    vocab = tmp_path / "vocab.txt"
    vocab.write_text("<PAD>\n<START>\n<EOS>\n<UNK>\n")
    assert convert([ckpt], vocab, tmp_path / "out.pt") == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "missing policy.critic.0.bias, policy.critic.0.weight" in err


def test_a_sigmoid_progress_monitor_is_refused_by_its_saved_options(fixture, tmp_path, capsys):
    # same keys, another model: --monitor_sigmoid 1 ends the monitor in a sigmoid, not a tanh
    ckpt = official_checkpoint(fixture, tmp_path / "sigmoid.pth.tar", opts={"monitor_sigmoid": 1})
    vocab = tmp_path / "vocab.txt"
    vocab.write_text("<PAD>\n<START>\n<EOS>\n<UNK>\n")
    assert convert([ckpt], vocab, tmp_path / "out.pt") == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "--monitor_sigmoid 1" in err
