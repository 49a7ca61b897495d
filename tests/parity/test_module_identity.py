"""The sub-instruction module is a pure addition: held on one sub-instruction that spans the whole
instruction, every backbone with ``subinstr=true`` computes what it computes with
``subinstr=false`` (same weights): the same actions, text attention and imitation loss, step by
step. So a difference between the two settings in a results table is the module's doing."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from agent_fixtures import tiny_experiment  # noqa: E402

from fgr2r.agents.base import Agent  # noqa: E402
from fgr2r.agents.batch import collate  # noqa: E402

pytestmark = [pytest.mark.parity, pytest.mark.realdata]

BACKBONES = ("seq2seq", "speaker_follower", "selfmonitor", "envdrop")


def _whole_instruction(batch):
    """The batch with one sub-instruction per episode covering every encoder position the
    baseline attends to (its words and special tokens), whose sub-path end is unknown."""
    b, length = batch.ids.shape
    mask = torch.arange(length, device=batch.ids.device)[None, :] < batch.lengths.to(batch.ids.device)[:, None]
    batch.spans = mask[:, None, :].clone()
    batch.sub_count = torch.ones(b, dtype=torch.long, device=batch.ids.device)
    batch.sub_ends = np.full((b, 1), -1, dtype=np.int64)
    return batch


def _pair(real_root, tmp_path, agent):
    """(the agent without the module, the agent with it), sharing the backbone's weights."""
    _, plain = tiny_experiment(real_root, agent, False, tmp_path / "plain", episodes=12)
    _, moduled = tiny_experiment(real_root, agent, True, tmp_path / "module", episodes=12, seed=1)
    theirs = plain.agent.backbone.state_dict()
    missing, unexpected = moduled.agent.backbone.load_state_dict(theirs, strict=False)
    # Self-Monitoring drops its progress monitor with the module (it reads the whole instruction)
    assert not missing and all(k.startswith("progress_") for k in unexpected), (missing, unexpected)
    return plain, moduled


@pytest.mark.parametrize("agent", BACKBONES)
def test_one_whole_sub_instruction_is_the_baseline(real_root, tmp_path, agent):
    plain, moduled = _pair(real_root, tmp_path, agent)
    assert isinstance(moduled.agent, Agent) and moduled.agent.subinstr is not None
    items = moduled.eval_items["val_seen"][:12]
    rolls = {}
    for name, exp in (("plain", plain), ("module", moduled)):
        exp.agent.eval()
        batch = collate(items, exp.device)
        if name == "module":
            batch = _whole_instruction(batch)
        with torch.no_grad():
            rolls[name] = (exp.agent.rollout(exp.make_env(), batch, exp.features, feedback="argmax", record=True),
                           exp.agent.rollout(exp.make_env(), batch, exp.features, feedback="teacher"))
    (argmax_a, teacher_a), (argmax_b, teacher_b) = rolls["plain"], rolls["module"]
    assert argmax_a.trajectories == argmax_b.trajectories
    assert len(argmax_a.steps) == len(argmax_b.steps) > 0
    for t, (a, b) in enumerate(zip(argmax_a.steps, argmax_b.steps)):
        np.testing.assert_array_equal(a["action"], b["action"], err_msg=f"step {t}")
        np.testing.assert_allclose(a["text_attention"], b["text_attention"], atol=1e-6, err_msg=f"step {t}")
        assert (b["pointer"] == 0).all()
    assert set(teacher_b.losses) == {"action"}  # no shift loss: nothing to shift to
    torch.testing.assert_close(teacher_a.losses["action"], teacher_b.losses["action"], rtol=0, atol=1e-6)


def test_the_identity_needs_the_whole_span(real_root, tmp_path):
    """The check above can fail: a span that leaves out the instruction's last position changes
    the attention (here Seq2Seq's, whose last position is <EOS>)."""
    plain, moduled = _pair(real_root, tmp_path, "seq2seq")
    items = moduled.eval_items["val_seen"][:12]
    out = {}
    for name, exp in (("plain", plain), ("module", moduled)):
        exp.agent.eval()
        batch = collate(items, exp.device)
        if name == "module":
            batch = _whole_instruction(batch)
            rows = torch.arange(len(items))
            batch.spans[rows, 0, batch.lengths - 1] = False
        with torch.no_grad():
            out[name] = exp.agent.rollout(exp.make_env(), batch, exp.features, feedback="teacher", record=True)
    assert not np.allclose(out["plain"].steps[0]["text_attention"], out["module"].steps[0]["text_attention"])
