"""No command writes over what it read: an output that is one of its inputs (the same path, a
symlink to it, a hard link to it) is refused in one line before any work, and the input keeps
its bytes."""

import os
import shutil

import pytest

from fgr2r import align as align_cli
from fgr2r import chunk as chunk_cli
from fgr2r import export as export_cli
from fgr2r import features as features_cli
from fgr2r import r4r as r4r_cli
from fgr2r.errors import DataError


@pytest.fixture()
def root(tmp_path):
    """A copy of the synthetic world (R2R, FGR2R and connectivity files): the commands may try to
    write into it."""
    from fgr2r.data.synthetic import synthetic_data_root

    copy = tmp_path / "data"
    shutil.copytree(synthetic_data_root(seed=0), copy)
    return copy


def _refused(capsys, code, path):
    err = capsys.readouterr().err.strip()
    assert code == 2
    assert len(err.splitlines()) == 1 and err.startswith(f"error: {path}") and "is an input of this command" in err


def test_r4r_refuses_to_write_over_the_r2r_split_it_reads(root, capsys):
    split = root / "R2R" / "R2R_val_seen.json"
    before = split.read_bytes()
    code = r4r_cli.main(["--split", "val_seen", "--data-dir", str(root), "-o", str(split)])
    _refused(capsys, code, split)
    assert split.read_bytes() == before


def test_r4r_refuses_another_released_split_as_its_output(root, capsys):
    """val_unseen joined over R2R_val_seen.json: not this run's input, but a loader reads it as R2R."""
    split = root / "R2R" / "R2R_val_seen.json"
    before = split.read_bytes()
    code = r4r_cli.main(["--split", "val_unseen", "--data-dir", str(root), "-o", str(split)])
    _refused(capsys, code, split)
    assert split.read_bytes() == before


def test_fgr4r_refuses_a_symlink_onto_the_fgr2r_split_it_reads(root, tmp_path, capsys):
    split = root / "FGR2R" / "FGR2R_val_seen.json"
    before = split.read_bytes()
    link = tmp_path / "out.json"
    link.symlink_to(split)
    code = r4r_cli.main(["--split", "val_seen", "--data-dir", str(root), "--fine-grained", "-o", str(link)])
    _refused(capsys, code, link)
    assert split.read_bytes() == before and link.is_symlink()


def test_a_hard_link_to_the_input_is_refused_by_inode(root, tmp_path, capsys):
    split = root / "FGR2R" / "FGR2R_val_seen.json"
    other = tmp_path / "mine.json"
    shutil.copy(split, other)
    twin = tmp_path / "twin.json"
    os.link(other, twin)  # another name, the same file
    before = other.read_bytes()
    code = r4r_cli.main(["--split", "val_seen", "--data-dir", str(root), "--fine-grained",
                         "--fgr2r-file", str(other), "-o", str(twin)])
    _refused(capsys, code, twin)
    assert other.read_bytes() == before


def test_chunk_refuses_its_input_as_its_output(root, capsys):
    split = root / "R2R" / "R2R_val_seen.json"
    before = split.read_bytes()
    code = chunk_cli.main([str(split), "-o", str(split), "--parser", "conllu", "--conllu", str(root / "README")])
    _refused(capsys, code, split)
    assert split.read_bytes() == before


def test_align_refuses_a_symlink_onto_its_input(root, tmp_path, capsys):
    split = root / "FGR2R" / "FGR2R_val_seen.json"
    before = split.read_bytes()
    link = tmp_path / "aligned.json"
    link.symlink_to(split)
    code = align_cli.main([str(split), "-o", str(link), "--data-dir", str(root)])
    _refused(capsys, code, link)
    assert split.read_bytes() == before


def test_export_refuses_a_hard_link_to_its_source(tmp_path, capsys):
    src = tmp_path / "run" / "checkpoints" / "last.pt"
    src.parent.mkdir(parents=True)
    src.write_bytes(b"weights")
    twin = tmp_path / "model.pt"
    os.link(src, twin)
    code = export_cli.main([str(src), "-o", str(twin)])
    _refused(capsys, code, twin)
    assert src.read_bytes() == b"weights"


def test_convert_tsv_with_force_refuses_a_folder_that_holds_its_tsv(tmp_path, capsys):
    store = tmp_path / "store"
    store.mkdir()
    tsv = store / "features.tsv"
    tsv.write_text("not read\n")
    code = features_cli.main(["convert-tsv", str(tsv), str(store), "--force", "--no-progress"])
    err = capsys.readouterr().err.strip()
    assert code == 2 and len(err.splitlines()) == 1 and "holds an input of this command" in err
    assert tsv.read_text() == "not read\n"


def test_the_shared_writer_refuses_an_input_and_writes_another_path(tmp_path):
    from fgr2r.atomic import check_not_input, write_json

    src = tmp_path / "in.json"
    src.write_text("[1]")
    with pytest.raises(DataError, match="is an input of this command"):
        write_json(src, [2], inputs=[src])
    assert src.read_text() == "[1]"
    write_json(tmp_path / "out.json", [2], inputs=[src])
    assert (tmp_path / "out.json").read_text() == "[2]"
    check_not_input(tmp_path / "new.json", [src, None])  # a path not yet written is no input


def test_two_exported_models_of_one_name_in_two_folders_evaluate_into_two_folders(tmp_path):
    from fgr2r.eval.run import evaluation_dir

    first, second = tmp_path / "models" / "a" / "model.pt", tmp_path / "models" / "b" / "model.pt"
    assert evaluation_dir(first) != evaluation_dir(second)
    assert evaluation_dir(first) == tmp_path / "models" / "a" / "eval" / "model"
    # a run's checkpoint keeps the run's own eval/ folder
    assert evaluation_dir(tmp_path / "run" / "checkpoints" / "last.pt") == tmp_path / "run" / "eval" / "last"
    # two files of one stem in one folder: two folders
    assert evaluation_dir(tmp_path / "m" / "model.pt") != evaluation_dir(tmp_path / "m" / "model.pth")


def test_convert_refuses_an_official_file_it_reads_as_its_output(tmp_path, capsys, monkeypatch):
    from fgr2r import convert as convert_cli

    # the check comes before any layout is read: a stand-in layout registry is enough
    monkeypatch.setattr(convert_cli, "known_layouts", lambda: ["selfmonitor"])
    monkeypatch.setattr(convert_cli, "get_layout", lambda *a: None)
    monkeypatch.setattr(convert_cli, "convert", lambda *a: (tmp_path / "selfmonitor_best.pth").write_bytes(b"replaced"))

    official = tmp_path / "selfmonitor_best.pth"
    official.write_bytes(b"official weights")
    vocab = tmp_path / "vocab.txt"
    vocab.write_text("go\n")
    code = convert_cli.main(["--from", "selfmonitor", str(official), "--vocab", str(vocab), "-o", str(official)])
    _refused(capsys, code, official)
    assert official.read_bytes() == b"official weights"
