"""Safe writes (fgr2r.atomic): the final path holds the old content or the whole new content,
never a part; a failed or interrupted writer leaves nothing behind; what a killed writer left is
removed later; a target that is not a regular file is never replaced."""

from __future__ import annotations

import errno
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from fgr2r import atomic
from fgr2r.errors import DataError


def leftovers(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir() if ".partial" in p.name)


def dead_pid() -> int:
    """The id of a process that has exited."""
    child = subprocess.Popen([sys.executable, "-c", "pass"])
    child.wait()
    return child.pid


def test_a_complete_write_replaces_the_target_and_leaves_no_temporary(tmp_path):
    out = tmp_path / "a.json"
    out.write_text("old")
    atomic.write_json(out, {"x": 1})
    assert json.loads(out.read_text()) == {"x": 1} and leftovers(tmp_path) == []


@pytest.mark.parametrize("failure", [KeyboardInterrupt, RuntimeError])
def test_a_failed_or_interrupted_writer_leaves_the_old_file_and_no_temporary(failure, tmp_path):
    out = tmp_path / "a.json"
    out.write_text("old")
    with pytest.raises(failure):
        with atomic.atomic_path(out) as tmp:
            tmp.write_text("half of the new")
            raise failure()
    assert out.read_text() == "old" and leftovers(tmp_path) == []


def test_an_object_json_cannot_hold_writes_nothing_not_an_empty_file(tmp_path):
    out = tmp_path / "new.json"
    with pytest.raises(TypeError):
        atomic.write_json(out, {"x": object()})
    assert not out.exists() and leftovers(tmp_path) == []


def test_a_full_disk_is_one_error_naming_the_target_and_leaves_nothing(tmp_path, monkeypatch, capsys):
    """torch.save fails half-way with ENOSPC: the export command says so in one line; no
    temporary file, and no file at all at the final path."""
    from fgr2r import export
    from fgr2r.run import checkpoint

    src = tmp_path / "run" / "checkpoints" / "last.pt"
    src.parent.mkdir(parents=True)
    torch.save({"format": 1, "model": {"w": torch.zeros(2)}, "config": {}}, src)
    real_save = torch.save

    def full_disk(obj, f, *a, **k):
        real_save(obj, f, *a, **k)
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(checkpoint.torch, "save", full_disk)
    out = tmp_path / "model.pt"
    assert export.main([str(src), "-o", str(out)]) == 2
    err = capsys.readouterr().err
    assert err == f"error: {out}: No space left on device\n"
    assert not out.exists() and leftovers(tmp_path) == []


def test_a_read_only_folder_is_one_error(tmp_path, monkeypatch):
    """As root the permission bits are no test, so the refusal the kernel would give is simulated
    at the rename."""
    def refuse(src, dst):
        raise OSError(errno.EROFS, os.strerror(errno.EROFS), str(dst))

    monkeypatch.setattr(atomic.os, "replace", refuse)
    with pytest.raises(DataError, match=r"a\.txt: Read-only file system$"):
        atomic.write_text(tmp_path / "a.txt", "x")
    assert leftovers(tmp_path) == []


def test_a_parent_that_is_a_file_is_refused(tmp_path):
    (tmp_path / "plain").write_text("x")
    with pytest.raises(DataError, match=r"cannot write here: .*plain is a file, not a folder"):
        atomic.write_text(tmp_path / "plain" / "sub" / "a.txt", "x")


@pytest.mark.parametrize("make, expected", [
    (lambda p: p.mkdir(), "is a directory"),
    (lambda p: p.symlink_to("/dev/null"), "is not a regular file"),
    (lambda p: p.symlink_to(p.parent), "is a directory"),
    (lambda p: p.symlink_to(p.parent / "nowhere"), "is a symlink to nothing"),
    (lambda p: os.mkfifo(p), "is not a regular file"),
])
def test_a_target_that_is_not_a_regular_file_is_never_replaced(make, expected, tmp_path):
    target = tmp_path / "out.json"
    make(target)
    kind = os.lstat(target).st_mode
    with pytest.raises(DataError, match=expected):
        atomic.write_text(target, "x")
    assert os.lstat(target).st_mode == kind and leftovers(tmp_path) == []


def test_dev_null_itself_is_refused():
    with pytest.raises(DataError, match="/dev/null: is not a regular file"):
        atomic.write_text("/dev/null", "x")
    assert Path("/dev/null").is_char_device()


def test_a_symlink_to_a_file_is_written_through(tmp_path):
    real = tmp_path / "real.txt"
    real.write_text("old")
    link = tmp_path / "link.txt"
    link.symlink_to(real)
    atomic.write_text(link, "new")
    assert link.is_symlink() and real.read_text() == "new"


def test_a_killed_writers_temporary_is_removed_by_the_next_write(tmp_path):
    out = tmp_path / "a.json"
    stale = tmp_path / f".a.json.{atomic.HOST}.{dead_pid()}-abcdef.partial.json"
    stale.write_text("half")
    mine = tmp_path / f".a.json.{atomic.HOST}.{os.getpid()}-abcdef.partial.json"  # a live writer's: kept
    mine.write_text("writing")
    other = tmp_path / f".b.json.{atomic.HOST}.{dead_pid()}-abcdef.partial.json"  # another target's: not this write's
    other.write_text("half")
    elsewhere = tmp_path / f".a.json.another-machine.{dead_pid()}-abcdef.partial.json"  # its pid means nothing here
    elsewhere.write_text("writing")
    atomic.write_json(out, [1])
    assert not stale.exists() and mine.exists() and other.exists() and elsewhere.exists()


def test_a_training_start_removes_what_killed_runs_left(tmp_path):
    """The run directory's leftovers, in every subfolder, old temporary names included."""
    pid = dead_pid()
    run = tmp_path / "run"
    (run / "checkpoints").mkdir(parents=True)
    (run / "eval" / "iter000010").mkdir(parents=True)
    stale = [run / "checkpoints" / f"last.tmp{pid}", run / "checkpoints" / f".last.pt.{atomic.HOST}.{pid}-0a0b0c.partial.pt",
             run / "eval" / "iter000010" / f".metrics_val_seen.json.{atomic.HOST}.{pid}-123456.partial.json"]
    for f in stale:
        f.write_bytes(b"x" * 10)
    kept = [run / "checkpoints" / "last.pt", run / "metrics.jsonl"]
    for f in kept:
        f.write_bytes(b"x")
    removed = atomic.remove_stale_temps(run, recursive=True)
    assert sorted(removed) == sorted(stale)
    assert all(f.exists() for f in kept) and not any(f.exists() for f in stale)


def test_a_figure_is_saved_atomically_in_the_format_of_its_suffix(tmp_path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig = plt.figure()
    atomic.save_figure(fig, tmp_path / "a.svg")
    atomic.save_figure(fig, tmp_path / "b")
    plt.close(fig)
    assert (tmp_path / "a.svg").read_text().lstrip().startswith("<?xml")
    assert (tmp_path / "b").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert leftovers(tmp_path) == []
