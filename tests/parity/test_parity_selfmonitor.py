"""fgr2r's Self-Monitoring backbone (``agent=selfmonitor subinstr=false``) computes what the
official one computes (chihyaoma/selfmonitoring-agent, tasks/R2R-pano), step by step.

The fixture (``generate_selfmonitor.py``) holds the official model's outputs for seeded weights
and inputs: 4 agents, 4 teacher-forced steps, 2-8 candidates, one agent stopping at step 1 and
one at step 3. Each test converts the official weights with the ``--from selfmonitor`` layout,
builds the backbone as ``python -m fgr2r.train agent=selfmonitor subinstr=false`` does, and
compares one kind of output with the official one to 1e-5.
"""

from __future__ import annotations

import base64
import math
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from fgr2r.agents.base import StepInput
from fgr2r.agents.batch import Batch
from fgr2r.agents.selfmonitor import SPECIALS, snap_heading, view_angles
from fgr2r.official import build_follower, get_layout, to_fgr2r_state
from fgr2r.official.selfmonitor import feature_dim, sinusoid_table
from fgr2r.sim.actions import angle_features

sys.path.insert(0, str(Path(__file__).resolve().parent))
from parity_io import assert_close, load_fixture  # noqa: E402

pytestmark = pytest.mark.parity

NAME = "selfmonitor"


@pytest.fixture(scope="module")
def fixture():
    return load_fixture(NAME)


def official_file_state(fix) -> dict[str, torch.Tensor]:
    """The official state as ``read_official`` returns it (keys ``checkpoint.<net>.<key>``), with
    the positional table that the official model computes itself and the fixture does not store."""
    state = {f"checkpoint.{k}": v for k, v in fix["official_state"].items()}
    state["checkpoint.policy.lang_position.pe"] = sinusoid_table(80, 512)[None]
    return state


def official_words(size: int) -> list[str]:
    """An official-format vocabulary of ``size`` words: ``<PAD> <START> <EOS> <UNK>`` first."""
    return ["<PAD>", "<START>", "<EOS>", "<UNK>"] + [f"word{i}" for i in range(4, size)]


def converted(fix, **params):
    """The fgr2r backbone of the fixture's official weights, in eval mode."""
    layout = get_layout(NAME)
    state, order = to_fgr2r_state(layout, official_file_state(fix), official_words(fix["inputs"]["vocab_size"]))
    assert order.words[: len(SPECIALS)] == SPECIALS
    agent = build_follower(layout, order.words, feature_dim(state, False), params)
    agent.backbone.load_state_dict(state)  # strict: every key mapped, none left over
    return agent.backbone.eval()


def candidate_inputs(fix, t: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Step t's candidates as the official agent lays them out, from the fixture's parts:
    (u (B, 16, 2176): STOP's zeros, then per neighbour the agent's panorama view towards it and
    that view's official angle features, then zero padding; valid (B, 16) bool)."""
    inp, out = fix["inputs"], fix["outputs"]
    b, slots = inp["views"].shape[1], inp["max_navigable"]
    u = torch.zeros(b, slots, 2048 + 128)
    valid = torch.zeros(b, slots, dtype=torch.bool)
    for i in range(b):
        n = int(inp["neighbours"][t, i])
        views = inp["views"][t, i, :n]
        u[i, 1: n + 1] = torch.cat([inp["pano"][t, i, views], out["angle_table"][inp["heading_index"][t, i], views]], 1)
        valid[i, : n + 1] = True
    return u, valid


def ended_before(fix, t: int) -> np.ndarray:
    """(B,) bool: the agent chose STOP (column 0) at an earlier step."""
    choice = fix["inputs"]["choice"].numpy()
    return (choice[:t] == 0).any(0) if t else np.zeros(choice.shape[1], bool)


def actions(fix, t: int) -> torch.Tensor:
    """The executed actions: the teacher's column, STOP once ended."""
    return torch.where(torch.from_numpy(ended_before(fix, t)), 0, fix["inputs"]["choice"][t])


def run(fix, bb, steps: int | None = None):
    """Drive ``encode``, ``step`` and ``commit`` over the fixture's steps -> per-step StepOutputs."""
    inp = fix["inputs"]
    ids, lengths = inp["ids"], inp["lengths"]
    batch = Batch([None] * len(ids), ids, lengths, np.zeros(len(ids)), np.zeros(len(ids)), np.zeros(len(ids)))
    text, state = bb.encode(batch)
    outs = []
    for t in range(steps or inp["choice"].shape[0]):
        u, valid = candidate_inputs(fix, t)
        teacher = actions(fix, t)
        step_in = StepInput(valid, teacher, {"u": u, "flat": torch.from_numpy(np.flatnonzero(valid.numpy()))})
        out = bb.step(text, text.mask, step_in, state)
        outs.append(out)
        state = bb.commit(out, step_in, teacher)
    return text, outs


@pytest.fixture(scope="module")
def rollout(fixture):
    with torch.no_grad():
        bb = converted(fixture)
        return bb, *run(fixture, bb)


def test_the_encoder_states_match_over_the_real_positions(fixture, rollout):
    bb, text, _ = rollout
    inp, out = fixture["inputs"], fixture["outputs"]
    with torch.no_grad():
        enc = bb.encoder(inp["ids"], inp["lengths"])
    assert torch.equal(enc.mask, out["encoder_mask"][:, : enc.mask.shape[1]])
    assert_close("encoder context", enc.context[enc.mask], out["encoder_ctx"])
    assert_close("encoder final h", enc.h, out["encoder_h"])
    assert_close("encoder final c", enc.c, out["encoder_c"])


def test_action_logits_match_at_every_step(fixture, rollout):
    for t, o in enumerate(rollout[2]):
        assert_close(f"logits at step {t}", o.logits, fixture["outputs"]["logits"][t])


def test_textual_attention_matches_at_every_step(fixture, rollout):
    for t, o in enumerate(rollout[2]):
        alpha = torch.nn.functional.pad(o.text_attention, (0, 80 - o.text_attention.shape[1]))
        assert_close(f"textual attention at step {t}", alpha, fixture["outputs"]["ctx_attn"][t])
        assert_close(f"attended instruction at step {t}", o.attended, fixture["outputs"]["attended"][t])


def test_visual_attention_matches_at_every_step(fixture, rollout):
    for t, o in enumerate(rollout[2]):
        assert_close(f"visual attention at step {t}", o.extra["visual_attention"], fixture["outputs"]["img_attn"][t])


def test_progress_monitor_matches_at_every_step(fixture, rollout):
    for t, o in enumerate(rollout[2]):
        assert_close(f"progress estimate at step {t}", o.extra["progress"], fixture["outputs"]["progress"][t])


def test_carried_lstm_state_matches_at_every_step(fixture, rollout):
    for t, o in enumerate(rollout[2]):
        assert_close(f"h at step {t}", o.h, fixture["outputs"]["h"][t])
        assert_close(f"c at step {t}", o.c, fixture["outputs"]["c"][t])


def test_the_teacher_forced_loss_is_the_official_loss_over_one_minus_lambda(fixture, rollout):
    # fgr2r's rollout: per step the CE over agents still going (sum / their count) plus the
    # backbone's auxiliary losses; the official one (1 - l) CE + l MSE, CE alone at step 0
    bb, _, outs = rollout
    inp, out = fixture["inputs"], fixture["outputs"]
    lam = inp["value_loss_weight"]
    first = SimpleNamespace(distance_to_goal=inp["distance"][0].numpy())
    bb.train(True)  # auxiliary losses are training losses; the outputs above were computed in eval mode
    try:
        for t, o in enumerate(outs):
            rows = torch.from_numpy(np.flatnonzero(~ended_before(fixture, t)))
            denom = torch.tensor(float(len(rows)))
            ce = torch.nn.functional.cross_entropy(o.logits[rows], actions(fixture, t)[rows], reduction="sum") / denom
            now = SimpleNamespace(distance_to_goal=inp["distance"][t].numpy())
            aux = bb.auxiliary_losses(o, now, first, rows, denom, t)
            assert_close(f"cross entropy at step {t}", ce, out["ce"][t])
            if t:
                assert_close(f"progress MSE at step {t}", aux["progress"], out["mse"][t])
            assert_close(f"loss at step {t}", (1 - lam) * (ce + sum(aux.values())), out["loss"][t])
    finally:
        bb.train(False)


def test_training_mode_batch_norm_sees_the_official_padded_grid(fixture):
    # dropout off: training differs from eval only by BatchNorm's batch statistics, which the
    # official model takes over 16 slots per agent (zeros included), then the previous features alone
    bb = converted(fixture).train()
    for m in bb.modules():
        if isinstance(m, torch.nn.Dropout):
            m.p = 0.0
    out = fixture["outputs"]
    with torch.no_grad():
        _, outs = run(fixture, bb, steps=out["train_logits"].shape[0])
    for t, o in enumerate(outs):
        assert_close(f"training-mode logits at step {t}", o.logits, out["train_logits"][t])
        assert_close(f"training-mode progress at step {t}", o.extra["progress"], out["train_progress"][t])
    for i in (0, 2):
        for k in ("running_mean", "running_var"):
            assert_close(f"g.{i}.{k} after training steps", getattr(bb.g[i], k), out[f"train_bn.{i}.{k}"])


def test_real_candidate_batch_norm_is_not_the_official_training_statistics(fixture):
    # the non-default bn_statistics=real (one batch of the real candidates and the previous
    # features) normalises otherwise: the option matters, and is not the official behaviour
    bb = converted(fixture, bn_statistics="real").train()
    for m in bb.modules():
        if isinstance(m, torch.nn.Dropout):
            m.p = 0.0
    with torch.no_grad():
        _, outs = run(fixture, bb, steps=1)
    diff = (outs[0].logits - fixture["outputs"]["train_logits"][0]).nan_to_num(0.0, 0.0, 0.0).abs().max()
    assert diff > 1e-3


def test_angle_features_at_the_simulators_headings_are_the_official_whole_degrees(fixture):
    # the official angles of the 36 views for an agent at k x 30 degrees, as MatterSim keeps it
    # (step * (2 pi / 12): k pi / 6 can differ in the last bit, and truncate to another degree)
    table = fixture["outputs"]["angle_table"]
    for k in range(12):
        heading = snap_heading(np.array([k * np.pi / 6 + 0.2]))  # 11 degrees off: snapped back
        rel_h, rel_e = view_angles(np.arange(36)[None], heading, np.zeros(1), truncate=True)
        ours = torch.as_tensor(angle_features(rel_h, rel_e, "blocks", 32)[0])
        assert_close(f"angles at heading {30 * k} degrees", ours, table[k], atol=1e-6)


def test_angle_features_at_other_headings_and_elevations_are_the_official_whole_degrees(fixture):
    for (heading, elevation), official in zip(fixture["inputs"]["free_angles"].numpy(), fixture["outputs"]["angle_free"]):
        rel_h, rel_e = view_angles(np.arange(36)[None], np.array([heading]), np.array([elevation]), truncate=True)
        ours = torch.as_tensor(angle_features(rel_h, rel_e, "blocks", 32)[0])
        assert_close(f"angles at ({heading:.2f}, {elevation:.2f}) rad", ours, official, atol=1e-6)


def test_exact_angles_are_not_the_official_features(fixture):
    # at 30 degrees the official view 0 reads -29 degrees (29.999... truncated), exact angles -30
    rel_h, rel_e = view_angles(np.arange(36)[None], np.array([np.pi / 6]), np.zeros(1), truncate=False)
    exact = torch.as_tensor(angle_features(rel_h, rel_e, "blocks", 32)[0], dtype=torch.float32)
    assert (exact - fixture["outputs"]["angle_table"][1]).abs().max() > 1e-3


def write_official_tsv(path: Path, rows) -> Path:
    """The official ResNet-152 feature file: per row scanId, viewpointId, image_w, image_h, vfov
    and the base64 of the (36, 2048) float32 features, tab separated, no header."""
    lines = []
    for scan, viewpoint, features in rows:
        b64 = base64.b64encode(np.ascontiguousarray(features, dtype=np.float32).tobytes()).decode()
        lines.append("\t".join([scan, viewpoint, "640", "480", "60", b64]))
    path.write_text("".join(line + "\r\n" for line in lines))
    return path


def test_the_feature_store_path_yields_the_candidate_inputs_the_official_agent_builds(fixture, tmp_path):
    # every (step, agent) panorama is a viewpoint of a TSV; fgr2r's observe, on observations whose
    # neighbours are other viewpoints and whose headings are 11 degrees off the simulator's,
    # must give the official candidate tensors: the agent's own views, the whole-degree angles of
    # its snapped heading, STOP's zeros first, padding zero (checked through a random projection)
    from fgr2r.data.features import FeatureTable
    from fgr2r.data.features.store import viewpoint_key
    from fgr2r.data.features.tsv import load_tsv
    from fgr2r.sim.panoramic import PanoramicObservation

    inp, out = fixture["inputs"], fixture["outputs"]
    steps, b = inp["choice"].shape
    names = [f"t{t}b{i}" for t in range(steps) for i in range(b)]
    rows = [("parityScan", names[t * b + i], inp["pano"][t, i].numpy()) for t in range(steps) for i in range(b)]
    table = FeatureTable(load_tsv(write_official_tsv(tmp_path / "features.tsv", rows)),
                         [viewpoint_key("parityScan", n) for n in names])
    bb = converted(fixture)
    for t in range(steps):
        views = inp["views"][t].numpy()
        real = views >= 0
        here = t * b + np.arange(b)
        elsewhere = np.where(real, (here[:, None] + b) % len(names), -1)  # the neighbours: other viewpoints
        zeros = np.zeros(views.shape)
        obs = PanoramicObservation(
            viewpoint=here, heading=inp["headings"][t].numpy() + np.radians(11), elevation=np.zeros(b),
            view_index=inp["heading_index"][t].numpy() + 12, candidate=elsewhere, candidate_view=views,
            candidate_heading=zeros, candidate_elevation=zeros, candidate_distance=zeros, candidate_mask=real,
            teacher=inp["choice"][t].numpy() - 1, distance_to_goal=inp["distance"][t].numpy(),
            ended=np.zeros(b, bool), step=t)
        step_in = bb.observe(obs, table)
        u = step_in.extra["u"]
        assert torch.equal(step_in.valid, out["valid"][t])
        assert torch.equal(step_in.teacher, inp["choice"][t])
        assert not u[:, 0].any()  # STOP: zero features and zero angles
        projection = inp["fingerprint"] / math.sqrt(u.shape[-1])  # as the generator scales it
        assert_close(f"candidate inputs at step {t} (projected)", u @ projection, out["fingerprint"][t])


def test_the_official_choices_are_the_defaults_of_both_the_config_class_and_the_yaml():
    # a backbone built in code (SelfMonitorConfig()) and one built from the command line
    # (conf/agent/selfmonitor.yaml) make the same official choices
    from dataclasses import asdict

    from omegaconf import OmegaConf

    from fgr2r.agents.selfmonitor import SelfMonitorConfig
    from fgr2r.run.config import compose

    official = {"candidate_views": "here", "angle_degrees": "truncated", "snap_heading": True,
                "bn_statistics": "padded", "max_navigable": 16, "progress_mean": "batch",
                "first_step_action_weight": 2.0, "progress_weight": 1.0, "angle_repeat": 32}
    yaml = OmegaConf.to_container(compose(["agent=selfmonitor", "subinstr=false"]).agent.params)
    code = asdict(SelfMonitorConfig())
    assert {k: yaml[k] for k in official} == official
    assert {k: code[k] for k in official} == official
