"""The synthetic world as the default: the main command trains on it, and its episodes need the
words (a random walker scores low where the shortest-path teacher scores 1)."""

import numpy as np

from fgr2r.data.episodes import load_r2r
from fgr2r.data.graph import NavGraph
from fgr2r.data.synthetic import synthetic_data_root
from fgr2r.eval.score import score
from fgr2r.run.config import compose
from fgr2r.sim.panoramic import PanoramicEnv
from fgr2r.train.trainer import train


def test_a_random_walker_rarely_succeeds_on_synthetic_val_unseen():
    root = synthetic_data_root(seed=0)
    graph = NavGraph.load(root)
    episodes = load_r2r("val_unseen", root, graph)
    env = PanoramicEnv(graph, max_steps=10)
    rng = np.random.default_rng(0)
    obs = env.reset(episodes)
    while not obs.ended.all():
        n = obs.candidate_mask.sum(1)
        choice = (rng.random(len(n)) * (n + 1)).astype(np.int64)  # uniform over STOP + neighbours
        obs = env.step(np.where(choice == n, -1, choice))
    result = score(graph, episodes, {e.instr_id: [s[0] for s in t] for e, t in zip(episodes, env.trajectories())})
    assert result.summary["sr"] < 0.08  # measured 0.019 over five seeds


def test_without_data_the_main_command_trains_on_the_synthetic_world(tmp_path, monkeypatch):
    monkeypatch.setenv("FGR2R_DATA", str(tmp_path / "no-data-here"))
    lines = []
    summary = train(compose(["agent=selfmonitor", "subinstr=true", "iterations=2", "batch_size=8",
                             "data.max_eval_episodes=8", f"run_dir={tmp_path / 'run'}", "progress=false",
                             "tensorboard=false", "agent.params.hidden=32", "agent.params.projection=32"]),
                    log=lines.append)
    assert any("synthetic world" in line and "python -m fgr2r.download" in line for line in lines)
    assert summary["iterations"] == 2
    assert set(summary["final"]) == {"val_seen", "val_unseen"} and "shift" in summary["final"]["val_unseen"]
