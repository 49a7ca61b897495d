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


def test_the_legend_names_the_reference_the_agent_the_shift_diamonds_start_and_goal(tmp_path):
    from fgr2r.data.episodes import Episode
    from fgr2r.data.graph import NavGraph
    from fgr2r.viz.trajectory import LEGEND
    from worlds import write_connectivity

    vps = write_connectivity(tmp_path, "s", [(0, 0, 0), (2, 0, 0), (4, 0, 0)], [(0, 1), (1, 2)])
    graph = NavGraph.load(tmp_path, ["s"])
    ep = Episode(instr_id="1_0", path_id=1, scan="s", path=tuple(vps), heading=0.0, instruction="walk ahead then stop",
                 sub_instructions=(("walk", "ahead"), ("then", "stop")), sub_paths=((0, 1), (1, 2)))
    fig = plot_episode(graph, ep, vps, [{"pointer": 0, "shift": True}, {"pointer": 1, "shift": False}])
    legend = fig.axes[0].get_legend()
    assert [t.get_text() for t in legend.get_texts()] == list(LEGEND)
    assert LEGEND[0].startswith("reference path") and LEGEND[1].startswith("agent's path")
    assert "shift" in LEGEND[2]


def test_episode_scores_put_the_ranking_score_first():
    from fgr2r.plot import episode_scores

    assert episode_scores({"ndtw": 0.4123, "ne": 5.3}, "ndtw") == "nDTW 0.412, NE 5.30 m"
    assert episode_scores({"ndtw": 0.4123, "ne": 5.3}, "ne") == "NE 5.30 m, nDTW 0.412"
