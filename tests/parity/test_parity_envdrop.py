"""The EnvDrop listener (``agent=envdrop subinstr=false``) computes what the official one computes.

The official ``EncoderLSTM``, ``AttnDecoderLSTM`` and ``Critic`` (airsplay/R2R-EnvDrop @6f938ab,
``r2r_src/model.py``) ran in eval mode on seeded weights and four teacher-forced steps of a batch
of four (``generate_envdrop.py``; the fixture records every output); the same weights, converted
by the ``--from envdrop`` layout, drive fgr2r's ``encode``, ``step`` and ``commit`` here.
"""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
import torch
from torch.nn import functional as F

from envdrop_case import EncodeBatch, listener, official_columns, point_angles, write_tsv
from parity_io import assert_close

pytestmark = pytest.mark.parity


@pytest.fixture(scope="module")
def case():
    return listener()


@pytest.fixture(scope="module")
def run(case):
    """fgr2r's outputs per step, the rows in the official (sorted) order."""
    bb = case.backbone
    with torch.no_grad():
        text, state = bb.encode(EncodeBatch(case.ids, case.lengths))
        enc = {"ctx": text.context, "h0": state[0], "c0": state[1]}
        steps = []
        for inp, n, stop in case.steps:
            out = bb.step(text, text.mask, inp, state)
            state = bb.commit(out, inp, inp.teacher)
            steps.append({"logits": out.logits, "h": out.h, "c": out.c, "h_tilde": out.state[0],
                          "text_attention": out.text_attention, "visual_attention": out.extra["visual_attention"],
                          "value": bb.value(out), "inp": inp, "n": n, "stop": stop})
    return enc, steps


def test_the_encoder_gives_the_official_context_and_initial_state(case, run):
    enc, _ = run
    theirs, perm = case.fixture["outputs"], case.perm
    longest = theirs["ctx"].shape[1]  # the official context stops at the batch's longest instruction
    assert_close("ctx", enc["ctx"][perm, :longest], theirs["ctx"])
    assert int(torch.count_nonzero(enc["ctx"][:, longest:])) == 0  # zeros past each instruction
    assert_close("h_tilde_0 (subout max)", enc["h0"][perm], theirs["h0"])
    assert_close("c_0 (backward cell, forward cell)", enc["c0"][perm], theirs["c0"])


@pytest.mark.parametrize("t", range(4))
def test_every_step_gives_the_official_logits_attention_state_and_value(case, run, t):
    s = run[1][t]
    theirs, perm = case.fixture["outputs"], case.perm
    longest = theirs["ctx"].shape[1]
    logits = official_columns(s["logits"], s["n"], s["stop"])
    assert_close(f"step {t} logits", logits[perm], theirs["logit"][t])
    assert_close(f"step {t} h", s["h"][perm], theirs["h"][t])
    assert_close(f"step {t} c", s["c"][perm], theirs["c"][t])
    assert_close(f"step {t} h_tilde", s["h_tilde"][perm], theirs["h_tilde"][t])
    assert_close(f"step {t} text attention", s["text_attention"][perm, :longest], theirs["text_attention"][t])
    assert_close(f"step {t} visual attention", s["visual_attention"][perm], theirs["visual_attention"][t])
    assert_close(f"step {t} critic value", s["value"][perm], theirs["value"][t])


def test_the_stop_logit_is_exactly_zero_as_officially(run):
    for s in run[1]:
        assert torch.equal(s["logits"][:, s["stop"]], torch.zeros(len(s["n"])))


def test_each_steps_summed_cross_entropy_is_the_official_criterion(case, run):
    stop_at = case.fixture["inputs"]["stop_at"]
    for t, s in enumerate(run[1]):
        live = t <= stop_at  # an agent that took STOP is ignored afterwards (the official ignoreid)
        ours = F.cross_entropy(s["logits"][live], s["inp"].teacher[live], reduction="sum")
        assert_close(f"step {t} criterion", ours, case.fixture["outputs"]["criterion"][t])


class _ScriptedEnv:
    """Just what ``Agent.rollout`` reads of an environment: agents end after their STOP step."""

    def __init__(self, stop_at: np.ndarray):
        self.stop_at, self.t = stop_at, 0

    def _obs(self):
        return SimpleNamespace(t=self.t, ended=self.t > self.stop_at, viewpoint=np.zeros(len(self.stop_at), int))

    def reset_arrays(self, start, goal, heading):
        self.t = 0
        return self._obs()

    def step(self, action):
        self.t += 1
        return self._obs()

    def trajectories(self):
        return []

    def trajectory_indices(self):
        return []


def test_the_imitation_loss_normalises_each_step_by_its_live_agents_where_officially_by_the_batch(case, monkeypatch):
    """fgr2r's rollout: sum_t CE_t / n_t (n_t agents still going at step t); the official agent:
    mlWeight * sum_t CE_t / B. The two agree on a step where every agent is going."""
    bb, inputs, theirs = case.backbone, case.fixture["inputs"], case.fixture["outputs"]
    stop_at = inputs["stop_at"].numpy()
    by_step = [inp for inp, _, _ in case.steps]
    monkeypatch.setattr(bb, "observe", lambda obs, features: by_step[obs.t])
    monkeypatch.setattr(bb, "env_actions", lambda action, inp, obs: action.numpy())
    monkeypatch.setattr(bb, "max_steps", len(by_step))
    batch = EncodeBatch(case.ids, case.lengths)
    with torch.no_grad():
        ours = case.agent.rollout(_ScriptedEnv(stop_at), batch, None, feedback="teacher").losses["action"]
    live = torch.tensor([(t <= stop_at).sum() for t in range(len(by_step))], dtype=torch.float32)
    b = len(stop_at)
    assert live.min() < b  # some steps have ended agents: the two normalisations differ there
    assert_close("fgr2r imitation loss", ours, (theirs["criterion"] / live).sum())
    assert_close("official teacher loss", theirs["criterion"].sum() / b, theirs["teacher_loss"])
    assert_close("official imitation loss (mlWeight 0.2)", 0.2 * theirs["criterion"].sum() / b,
                 theirs["imitation_loss"])


# ---------------------------------------------------------------------------------- features
@pytest.fixture(scope="module")
def table(case, tmp_path_factory):
    """fgr2r's feature table over an official-format TSV of the fixture's panoramas (one
    viewpoint per step and agent)."""
    from fgr2r.data.features import FeatureTable
    from fgr2r.data.features.store import viewpoint_key
    from fgr2r.data.features.tsv import load_tsv

    t, b = case.pano_visual.shape[:2]
    keys = [("scanA", f"vp{s}_{i}") for s in range(t) for i in range(b)]
    path = write_tsv(tmp_path_factory.mktemp("tsv") / "ResNet-152-imagenet.tsv", keys,
                     case.pano_visual.reshape(t * b, 36, -1).numpy())
    return FeatureTable(load_tsv(path), [viewpoint_key(*k) for k in keys])


def observation(case, t: int):
    """Step ``t`` of the fixture as fgr2r's environment reports it: agent i at table viewpoint
    t * B + i, facing its view's centre (MatterSim's discretised heading), its neighbours seen
    in the official candidates' views and directions (heading relative to the agent)."""
    from fgr2r.sim.panoramic import STOP, PanoramicObservation

    inputs = case.fixture["inputs"]
    n = inputs["num_candidates"][t].numpy()
    b, k = len(n), int(n.max())  # padded to the step's most neighbours, as the official batch is
    real = np.arange(k)[None, :] < n[:, None]
    teacher = inputs["teacher"][t].numpy()
    view = inputs["view_index"][t].numpy()
    return PanoramicObservation(
        viewpoint=t * b + np.arange(b), heading=(view % 12) * (np.pi / 6), elevation=(view // 12 - 1) * (np.pi / 6),
        view_index=view, candidate=np.where(real, 0, -1), candidate_view=np.where(real, inputs["candidate_view"][t, :, :k], -1),
        candidate_heading=np.where(real, inputs["candidate_heading"][t, :, :k], 0.0),
        candidate_elevation=np.where(real, inputs["candidate_elevation"][t, :, :k], 0.0),
        candidate_distance=np.where(real, 2.0, 0.0), candidate_mask=real, teacher=np.where(teacher < n, teacher, STOP),
        distance_to_goal=np.full(b, np.nan), ended=np.zeros(b, bool), step=t)


@pytest.mark.parametrize("t", range(4))
def test_observe_on_the_feature_table_gives_the_official_model_inputs(case, table, t):
    """``EnvDrop.observe`` over an official-format TSV -> the tensors the official agent feeds its
    decoder (``Seq2SeqAgent.get_input_feat``): ``f_t``, the 36 views in MatterSim's order followed
    by ``utils.get_point_angle_feature(viewIndex)``; ``candidate_feat``, the feature of the view
    nearest each neighbour followed by ``utils.angle_feature`` of its direction ([sin h, cos h,
    sin e, cos e] x 32), STOP a zero vector (here in the last column); ``input_a_t``,
    ``utils.angle_feature`` of the agent's heading and elevation."""
    official, _, _ = case.steps[t]  # the official tensors, in fgr2r's candidate layout
    inputs = case.fixture["inputs"]
    with torch.no_grad():
        ours = case.backbone.observe(observation(case, t), table)
    assert torch.equal(ours.valid, official.valid) and torch.equal(ours.teacher, official.teacher)
    assert_close(f"step {t} panorama views", ours.extra["pano"][..., :2048], case.pano_visual[t], atol=0.0)
    assert_close(f"step {t} panorama angles", ours.extra["pano"][..., 2048:],
                 point_angles(inputs, inputs["view_index"][t]))
    assert_close(f"step {t} candidates (STOP last, zero)", ours.extra["u"], official.extra["u"])
    assert_close(f"step {t} heading angles", ours.extra["heading_angles"], official.extra["heading_angles"])
