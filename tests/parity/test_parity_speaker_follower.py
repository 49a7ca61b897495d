"""The Speaker-Follower follower computes what the official one computes.

The fixture (``generate_speaker_follower.py``) holds the official ``EncoderLSTM`` and
``AttnDecoderLSTM`` run on seeded weights, 4 instructions and 4 teacher-forced steps. Here the
weights go through the converter's layout into the backbone that ``agent=speaker_follower
subinstr=false`` builds, and every recorded output is reproduced to 1e-5: step by step from the
official model inputs, and end to end from a features file in the official TSV format through
``observe`` and the agent's own rollout.
"""

from __future__ import annotations

import base64
import dataclasses

import numpy as np
import pytest
import torch
from parity_io import assert_close, load_fixture

from fgr2r.agents.base import StepInput
from fgr2r.agents.batch import Batch
from fgr2r.data.features import FeatureTable, load_tsv
from fgr2r.official import build_follower, get_layout, to_fgr2r_state
from fgr2r.sim.panoramic import STOP, PanoramicObservation
from fgr2r.text.tokenizer import Vocab

pytestmark = pytest.mark.parity

D = 2048
OFFICIAL_WORDS = ["<PAD>", "<UNK>", "<EOS>"] + [f"w{i}" for i in range(3, 991)]  # the official ids' words
VIEW_STEP = np.pi / 6


@pytest.fixture(scope="module")
def fx():
    return load_fixture("speaker_follower")


@pytest.fixture(scope="module")
def model(fx):
    return converted(fx)


def converted(fx):
    """The fgr2r agent built as training builds it, with the official weights converted."""
    layout = get_layout("speaker_follower")
    state, order = to_fgr2r_state(layout, fx["official_state"], OFFICIAL_WORDS)
    agent = build_follower(layout, order.words, D)
    agent.backbone.load_state_dict(state)
    return agent.eval(), Vocab(list(order.words), layout.specials)


def keys(fx):
    return [f"scan_vp{v}" for v in range(len(fx["inputs"]["view_index"]))]


def table(fx) -> FeatureTable:
    from fgr2r.data.features import InMemoryFeatureStore

    return FeatureTable(InMemoryFeatureStore(keys(fx), fx["inputs"]["panoramas"].numpy()), keys(fx))


def batch(fx, agent, vocab: Vocab) -> Batch:
    """fgr2r's encoding of the instructions (reversed words, <EOS>, 80 positions)."""
    scheme = agent.backbone.scheme
    enc = [scheme.encode([OFFICIAL_WORDS[int(i)] for i in w], vocab) for w in fx["inputs"]["words"]]
    ids = torch.from_numpy(np.stack([e[0] for e in enc]))
    lengths = torch.tensor([e[2] for e in enc])
    b = len(enc)
    return Batch([None] * b, ids, lengths, np.zeros(b, np.int64), np.zeros(b, np.int64), np.zeros(b))


def steps_of(fx):
    """(agents' observation index per step (B, T), teacher per step (B, T), -1 once ended)."""
    inp = fx["inputs"]
    t_max = max(len(o) for o in inp["obs_of"])
    obs = np.array([[int(o[min(t, len(o) - 1)]) for t in range(t_max)] for o in inp["obs_of"]])
    teacher = np.array([[int(x[t]) if t < len(x) else -1 for t in range(t_max)] for x in inp["teacher"]])
    return obs, teacher


def official_step_inputs(fx, obs_ix):
    """The official model inputs of one step (rebuilt from the view features and the angle
    features the official env functions computed) -> u (B, K, D+128), pano (B, 36, D+128), valid."""
    inp, out = fx["inputs"], fx["outputs"]
    feats = inp["panoramas"]
    k = max(len(inp["cand_view"][o]) + 1 for o in obs_ix)
    u = torch.zeros(len(obs_ix), k, D + 128)
    valid = torch.zeros(len(obs_ix), k, dtype=torch.bool)
    for r, o in enumerate(obs_ix):
        n = len(inp["cand_view"][o])
        u[r, 1:n + 1, :D] = feats[o, inp["cand_view"][o]]
        u[r, : n + 1, D:] = out["cand_angles"][o]
        valid[r, : n + 1] = True
    pano = torch.cat([feats[obs_ix], out["pano_angles"][obs_ix]], -1)
    return u, pano, valid


def test_weights_convert_exactly_into_the_backbone(fx, model):
    agent, _ = model
    state = agent.backbone.state_dict()
    official = fx["official_state"]
    assert torch.equal(state["score_u.weight"], official["decoder.decoder2action.linear_in_a.weight"])
    assert torch.equal(state["encoder.embedding.weight"], official["encoder.embedding.weight"])  # same word order
    assert sum(v.numel() for v in state.values()) == sum(v.numel() for v in official.values())


def test_each_step_reproduces_the_official_outputs(fx, model):
    agent, vocab = model
    bb, out = agent.backbone, fx["outputs"]
    bt = batch(fx, agent, vocab)
    obs, teacher = steps_of(fx)
    lmax = int(fx["inputs"]["official_lengths"].max())
    with torch.no_grad():
        text, state = bb.encode(bt)
        assert_close("context", text.context[:, :lmax], out["context"])
        assert not text.context[:, lmax:].any()
        assert_close("h0", state[0], out["h0"])
        assert_close("c0", state[1], out["c0"])
        for t in range(obs.shape[1]):
            u, pano, valid = official_step_inputs(fx, obs[:, t])
            target = torch.from_numpy(teacher[:, t])
            inp = StepInput(valid, target.clamp(min=0), {"u": u, "pano": pano})
            step = bb.step(text, text.mask, inp, state)
            k = u.shape[1]
            assert_close(f"logits[{t}]", step.logits, out["logits"][:, t, :k])
            assert torch.isinf(out["logits"][:, t, k:]).all()
            assert_close(f"text attention[{t}]", step.text_attention[:, :lmax], out["text_attention"][:, t])
            assert_close(f"visual attention[{t}]", step.extra["visual_attention"], out["visual_attention"][:, t])
            assert_close(f"h[{t}]", step.h, out["h"][:, t])
            assert_close(f"c[{t}]", step.c, out["c"][:, t])
            state = bb.commit(step, inp, target.clamp(min=0))  # teacher forcing; STOP once ended


# ------------------------------------------------------------------------ through fgr2r's own path
def write_official_tsv(path, fx):
    """The panoramas as the official ResNet-152 TSV: scanId, viewpointId, 640, 480, 60, base64
    of the row-major float32 (36, 2048) array (row k = the simulator's viewIndex k)."""
    with open(path, "w") as f:
        for key, feats in zip(keys(fx), fx["inputs"]["panoramas"].numpy()):
            scan, vp = key.split("_", 1)
            f.write("\t".join([scan, vp, "640", "480", "60", base64.b64encode(feats.tobytes()).decode()]) + "\n")


def observation(fx, obs_ix, teacher, offsets) -> PanoramicObservation:
    """fgr2r's observation of one step, the agents facing heading view + ``offsets`` (radians,
    less than 15 degrees: the official simulator snaps these to the view's heading), the
    candidates' headings relative to that exact heading. Neighbour ids are other viewpoints of
    the table (a model that read their panoramas would read other features)."""
    inp = fx["inputs"]
    b, n_vp = len(obs_ix), len(inp["view_index"])
    k = max(len(inp["cand_view"][o]) for o in obs_ix)
    cand = np.full((b, k), -1, np.int64)
    view = np.full((b, k), -1, np.int64)
    head, elev = np.zeros((b, k)), np.zeros((b, k))
    view_index = inp["view_index"].numpy()[obs_ix]
    heading = (view_index % 12) * VIEW_STEP + offsets
    for r, o in enumerate(obs_ix):
        n = len(inp["cand_view"][o])
        cand[r, :n] = (o + 1 + np.arange(n)) % n_vp
        view[r, :n] = inp["cand_view"][o].numpy()
        head[r, :n] = inp["cand_heading"][o].numpy() - offsets[r]
        elev[r, :n] = inp["cand_elevation"][o].numpy()
    return PanoramicObservation(
        viewpoint=np.asarray(obs_ix, np.int64), heading=np.mod(heading, 2 * np.pi), elevation=np.zeros(b),
        view_index=view_index, candidate=cand, candidate_view=view, candidate_heading=head,
        candidate_elevation=elev, candidate_distance=np.ones((b, k)), candidate_mask=cand >= 0,
        teacher=np.where(teacher > 0, teacher - 1, STOP), distance_to_goal=np.zeros(b), ended=teacher < 0, step=0)


OFFSETS = np.array([0.2, -0.25, 0.1, -0.05])  # radians off the view heading


@pytest.fixture(scope="module")
def tsv_table(fx, tmp_path_factory):
    path = tmp_path_factory.mktemp("tsv") / "ResNet-152-imagenet.tsv"
    write_official_tsv(path, fx)
    return FeatureTable(load_tsv(path), keys(fx))


def test_observe_on_the_official_tsv_gives_the_official_model_inputs(fx, model, tsv_table):
    agent, _ = model
    obs, teacher = steps_of(fx)
    for t in range(obs.shape[1]):
        inp = agent.backbone.observe(observation(fx, obs[:, t], teacher[:, t], OFFSETS), tsv_table)
        u, pano, valid = official_step_inputs(fx, obs[:, t])
        assert_close(f"panorama[{t}] (view order, angles)", inp.extra["pano"], pano)
        assert_close(f"candidates[{t}] (STOP first, zeros; views; angles)", inp.extra["u"][:, : u.shape[1]], u)
        assert not inp.extra["u"][:, u.shape[1]:].any()
        assert torch.equal(inp.valid[:, : u.shape[1]], valid)
        assert torch.equal(inp.teacher, torch.from_numpy(teacher[:, t]).clamp(min=0))


def test_exact_heading_option_reads_angles_off_the_exact_heading(fx, model, tsv_table):
    bb = model[0].backbone
    official_cfg = bb.cfg
    obs, teacher = steps_of(fx)
    try:
        bb.cfg = dataclasses.replace(bb.cfg, heading="exact")
        inp = bb.observe(observation(fx, obs[:, 0], teacher[:, 0], OFFSETS), tsv_table)
    finally:
        bb.cfg = official_cfg
    view = fx["inputs"]["view_index"].numpy()[obs[:, 0]]
    # view j's heading relative to the agent's exact heading: the official one less the offset
    rel = ((np.arange(36)[None, :] - view[:, None]) % 12) * VIEW_STEP - OFFSETS[:, None]
    assert_close("sin of the views' headings", inp.extra["pano"][:, :, D], torch.from_numpy(np.sin(rel)))
    _, pano, _ = official_step_inputs(fx, obs[:, 0])
    assert not torch.allclose(inp.extra["pano"], pano, atol=1e-3)


class ReplayEnv:
    """The fixture's observations in the order the teacher visits them, for ``Agent.rollout``."""

    def __init__(self, fx):
        self.fx = fx
        self.obs, self.teacher = steps_of(fx)

    def reset_arrays(self, start, goal, heading, elevation=None):
        self.t = 0
        return observation(self.fx, self.obs[:, 0], self.teacher[:, 0], OFFSETS)

    def step(self, actions):
        expected = np.where(self.teacher[:, self.t] > 0, self.teacher[:, self.t] - 1, STOP)
        assert np.array_equal(actions, expected), "the rollout did not take the teacher's actions"
        self.t += 1
        t_max = self.obs.shape[1]  # every agent has stopped by then
        teacher = self.teacher[:, self.t] if self.t < t_max else np.full(len(actions), -1)
        return observation(self.fx, self.obs[:, min(self.t, t_max - 1)], teacher, OFFSETS)

    def trajectories(self):
        return []

    def trajectory_indices(self):
        return []


def test_rollout_under_teacher_forcing_has_the_official_loss(fx, model, tsv_table):
    agent, vocab = model
    roll = agent.rollout(ReplayEnv(fx), batch(fx, agent, vocab), tsv_table, feedback="teacher", record=True)
    assert list(roll.losses) == ["action"]
    assert_close("imitation loss", roll.losses["action"], fx["outputs"]["loss"])
    lmax = int(fx["inputs"]["official_lengths"].max())
    for t, rec in enumerate(roll.steps):
        assert_close(f"text attention[{t}]", torch.from_numpy(rec["text_attention"][:, :lmax]),
                     fx["outputs"]["text_attention"][:, t])
