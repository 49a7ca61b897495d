"""The Speaker-Follower follower: it learns, with and without the sub-instruction module; its
candidate angles are the neighbours' exact directions; GloVe rows load and stay frozen."""

import math

import numpy as np
import pytest
import torch
from agent_fixtures import tiny_experiment
from agent_fixtures import every_goal_reached_under_argmax
from agent_fixtures import train_agent as _train

from fgr2r.agents.batch import collate
from fgr2r.agents.registry import build_backbone
from fgr2r.errors import DataError


def _experiment(root, subinstr, run_dir, episodes, extra=()):
    _, exp = tiny_experiment(root, "speaker_follower", subinstr, run_dir, episodes=episodes, extra=extra)
    return exp


@pytest.mark.realdata
@pytest.mark.parametrize("subinstr", [False, True])
def test_loss_falls_in_a_few_iterations(real_root, tmp_path, subinstr):
    exp = _experiment(real_root, subinstr, tmp_path / "run", episodes=12)
    bb = exp.agent.backbone
    assert (bb.state_dim, bb.text_dim, bb.visual_dim) == (32, 32, exp.features.dim + 128)
    losses = _train(exp, 40, lr=5e-3)
    assert "shift" in losses[0] if subinstr else "shift" not in losses[0]
    first = np.mean([l["action"] for l in losses[:3]])
    last = np.mean([l["action"] for l in losses[-3:]])
    assert last < 0.7 * first


@pytest.mark.realdata
@pytest.mark.parametrize("subinstr", [True, False])
def test_overfits_a_handful_of_episodes_to_success_under_argmax(real_root, tmp_path, subinstr):
    exp = _experiment(real_root, subinstr, tmp_path / "run", episodes=6,
                      extra=["agent.params.dropout=0.0", "subinstr_module.dropout=0.0"])
    _train(exp, 100, until=every_goal_reached_under_argmax)  # stops at the first check that passes
    assert every_goal_reached_under_argmax(exp)


def _blocks(h, e, repeat=32):
    return [math.sin(h)] * repeat + [math.cos(h)] * repeat + [math.sin(e)] * repeat + [math.cos(e)] * repeat


@pytest.mark.realdata
@pytest.mark.parametrize("heading", ["view", "exact"])
def test_candidate_angles_are_the_exact_neighbour_direction(real_root, tmp_path, heading):
    """Angles relative to the faced view's heading (official, ``heading=view``) or to the exact
    heading; candidate features are the current viewpoint's view toward the neighbour."""
    exp = _experiment(real_root, False, tmp_path / "run", episodes=8, extra=[f"agent.params.heading={heading}"])
    bb, graph, d = exp.agent.backbone, exp.graph, exp.features.dim
    env = exp.make_env()
    batch = collate(exp.train_items)
    obs = env.reset_arrays(batch.start, batch.goal, batch.heading)
    obs = env.step(obs.teacher)  # one move: the agent now faces a non-grid heading
    inp = bb.observe(obs, exp.features)
    u, pano = inp.extra["u"].numpy(), inp.extra["pano"].numpy()
    view_heading = (obs.view_index % 12) * math.pi / 6
    assert not np.allclose(view_heading, obs.heading)  # the two options read different angles here
    facing = view_heading if heading == "view" else obs.heading
    checked = 0
    for b in range(len(obs.viewpoint)):
        src = graph.positions[obs.viewpoint[b]]
        here = exp.features.panorama(torch.tensor([obs.viewpoint[b]]))[0].numpy()  # (36, D)
        assert not u[b, 0].any()  # STOP first, all zeros
        for k, n in enumerate(obs.candidate[b]):
            if n < 0:
                assert not u[b, k + 1].any()
                continue
            dx, dy, dz = (graph.positions[n] - src).tolist()
            rel_h = math.atan2(dx, dy) - facing[b]
            elev = math.atan2(dz, math.hypot(dx, dy))
            np.testing.assert_allclose(u[b, k + 1, d:], _blocks(rel_h, elev), atol=1e-5)
            np.testing.assert_array_equal(u[b, k + 1, :d], here[obs.candidate_view[b, k]])
            checked += 1
        for j in range(36):  # the panorama: view centres relative to the agent, elevation absolute
            rel_h = (j % 12) * math.pi / 6 - facing[b]
            np.testing.assert_allclose(pano[b, j, d:], _blocks(rel_h, (j // 12 - 1) * math.pi / 6), atol=1e-5)
        np.testing.assert_allclose(pano[b, :, :d], here)
    assert checked > 10


def _glove_backbone(words, path, dim=8):
    params = {"hidden": 16, "word_embedding": dim, "attention": 8, "scoring": 8, "glove_path": str(path)}
    return build_backbone("speaker_follower", params, len(words), 12, False)


def test_glove_sets_and_freezes_the_rows_of_known_words(tmp_path):
    words = ["<PAD>", "<UNK>", "<EOS>", "walk", "left", "stairs"]
    path = tmp_path / "glove.txt"
    vectors = {"left": [0.5 * i for i in range(8)], "walk": [-1.0 + i for i in range(8)], "sofa": [9.0] * 8}
    path.write_text("".join(f"{w} {' '.join(map(str, v))}\n" for w, v in vectors.items()))
    bb = _glove_backbone(words, path)
    before = bb.encoder.embedding.weight.detach().clone()
    with pytest.raises(RuntimeError, match="load_glove"):
        bb.encode(None)  # set but not loaded: refuses rather than training random frozen rows
    known = bb.load_glove(words)
    weight = bb.encoder.embedding.weight
    assert known.tolist() == [False, False, False, True, True, False]
    assert torch.equal(weight[3], torch.tensor(vectors["walk"])) and torch.equal(weight[4], torch.tensor(vectors["left"]))
    assert torch.equal(weight[[0, 1, 2, 5]], before[[0, 1, 2, 5]])  # unknown words keep their rows
    assert not weight.requires_grad
    assert not bb.encoder.embedding(torch.tensor([[3, 4, 5]])).requires_grad  # Adam never sees it
    assert all(p.requires_grad for n, p in bb.named_parameters() if not n.startswith("encoder.embedding"))


def test_glove_file_problems_are_data_errors(tmp_path):
    words = ["<PAD>", "<UNK>", "<EOS>", "walk"]
    with pytest.raises(DataError, match="no such GloVe file"):
        _glove_backbone(words, tmp_path / "missing.txt").load_glove(words)
    short = tmp_path / "short.txt"
    short.write_text("walk 1 2 3\n")
    with pytest.raises(DataError, match=r"short.txt: item line 1: expected a word and 8 numbers"):
        _glove_backbone(words, short).load_glove(words)
    bad = tmp_path / "bad.txt"
    bad.write_text("left 1 2 3 4 5 6 7 8\nwalk 1 2 x 4 5 6 7 8\n")
    with pytest.raises(DataError, match="line 2: a value is not a number"):
        _glove_backbone(words, bad).load_glove(words)
    none = tmp_path / "none.txt"
    none.write_text("sofa 1 2 3 4 5 6 7 8\n")
    with pytest.raises(DataError, match="none of the vocabulary's words"):
        _glove_backbone(words, none).load_glove(words)


def test_speaker_follower_speaker_trains_and_loads_back_as_its_own_network(tmp_path):
    """``speaker.arch=speaker_follower``: training builds Speaker-Follower's speaker, and its
    checkpoint loads back as that network with the same weights."""
    from fgr2r.models.speaker_follower_speaker import SpeakerFollowerSpeaker
    from fgr2r.run.config import compose
    from fgr2r.run.speaker_io import load_speaker
    from fgr2r.train.speaker import train_speaker

    overrides = ["data.source=synthetic", f"run_dir={tmp_path}", "iterations=2", "batch_size=8", "eval_every=2",
                 "progress=false", "tensorboard=false", "features=random", "features.dim=8", "max_eval_paths=4",
                 "speaker.arch=speaker_follower", "speaker.hidden=16", "speaker.word_embedding=8",
                 "speaker.angle_repeat=2", "speaker.max_decode=6", "speaker.feature_dropout=0.0"]
    summary = train_speaker(compose(overrides, config_name="speaker"), overrides, log=lambda *a: None)
    assert summary["iterations"] == 2
    loaded = load_speaker(tmp_path / "checkpoints" / "last.pt")
    assert type(loaded.speaker) is SpeakerFollowerSpeaker
    assert loaded.speaker.path_lstm.weight_ih.shape == (4 * 16, 2 * (8 + 8))  # LSTMCell over [a_t; v_t]
