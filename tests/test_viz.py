"""Trajectory pictures."""

import numpy as np
import pytest

from fgr2r import plot as plot_cli
from fgr2r.viz.trajectory import floors, plot_episode


def test_floors_split_heights_at_large_gaps():
    heights = np.array([0.1, 3.2, 0.0, 0.4, 6.5, 3.0])
    assert floors(heights).tolist() == [0, 1, 0, 0, 2, 1]


@pytest.mark.realdata
def test_an_episode_picture_is_written(real_root, real_graph, tmp_path):
    from fgr2r.data.episodes import load_fgr2r

    ep = load_fgr2r("val_unseen", real_root, real_graph)[0]
    steps = [{"viewpoint": v, "pointer": min(k, len(ep.sub_paths) - 1), "shift": k == 1} for k, v in enumerate(ep.path)]
    out = tmp_path / "ep.png"
    fig = plot_episode(real_graph, ep, list(ep.path), steps, out)
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert len(fig.texts) >= len(ep.sub_instructions)  # every sub-instruction is written below


def test_plot_command_without_an_evaluation_is_a_clear_error(tmp_path, capsys):
    (tmp_path / "config.yaml").write_text("data: {root: nowhere}\nagent: {name: x}\nsubinstr: false\n")
    assert plot_cli.main([str(tmp_path), "--split", "val_unseen", "--random", "1"]) == 2
    assert "no evaluation of val_unseen" in capsys.readouterr().err
