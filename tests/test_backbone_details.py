"""Details of the backbones that follow the official codes (Seq2Seq's ``tasks/R2R/model.py::AttnDecoderLSTM``, Self-Monitoring's
``tasks/R2R-pano/agents/pano_agent.py`` loss)."""

import numpy as np
import torch
from torch import nn

from fgr2r.agents.base import StepInput, StepOutput
from fgr2r.agents.selfmonitor import SelfMonitor, SelfMonitorConfig
from fgr2r.agents.seq2seq import Seq2Seq, Seq2SeqConfig
from fgr2r.models.encoder import EncodedInstruction


class Halve(nn.Module):
    """A deterministic stand-in for dropout: every activation times 0.5."""

    def forward(self, x):
        return 0.5 * x


def test_seq2seq_concatenates_the_same_dropped_h_t_its_attention_queries_with():
    torch.manual_seed(0)
    bb = Seq2Seq(Seq2SeqConfig(word_embedding=8, action_embedding=4, hidden=6), vocab_size=10, feature_dim=5).train()
    bb.dropout = Halve()
    seen = {}
    bb.attention_out.register_forward_hook(lambda m, args, out: seen.update(x=args[0]))
    b, length = 3, 4
    text = EncodedInstruction(torch.randn(b, length, 6), torch.ones(b, length, dtype=torch.bool),
                              torch.zeros(b, 6), torch.zeros(b, 6))
    inp = StepInput(torch.ones(b, 6, dtype=torch.bool), torch.zeros(b, dtype=torch.long), {"f": torch.randn(b, 5)})
    out = bb.step(text, text.mask, inp, (torch.randn(b, 6), torch.randn(b, 6), torch.zeros(b, dtype=torch.long)))
    # h_tilde = tanh(W [c; dropout(h_t)]): the second half of W's input is the halved h_t
    assert torch.allclose(seen["x"][:, 6:], 0.5 * out.h)


def _progress_losses(t: int, d0=(10.0, 8.0), dt=(5.0, 2.0), floor=None) -> dict:
    bb = SelfMonitor(SelfMonitorConfig(word_embedding=8, hidden=6, projection=8, max_length=10, angle_repeat=2,
                                       progress_floor=floor), vocab_size=10, feature_dim=4).train()
    out = StepOutput(torch.zeros(2, 3), torch.zeros(2, 6), torch.zeros(2, 6), torch.zeros(2, 6), torch.zeros(2, 10),
                     None, {"progress": torch.tensor([0.5, 0.0])})
    first = type("Obs", (), {"distance_to_goal": np.array(d0)})()
    now = type("Obs", (), {"distance_to_goal": np.array(dt)})()
    return bb.auxiliary_losses(out, now, first, torch.tensor([True, True]), torch.tensor(2.0), t)


def test_self_monitoring_has_no_progress_loss_at_the_first_step():
    assert _progress_losses(0) == {}


def test_self_monitoring_progress_loss_from_the_second_step_on():
    # targets: (10 - 5) / 10 = 0.5, and 1 within 3 m; estimates 0.5 and 0: squared errors 0 and 1, over 2 agents
    got = _progress_losses(1)
    assert set(got) == {"progress"} and float(got["progress"]) == 0.5


def test_self_monitoring_progress_target_is_bounded_below_by_its_floor_on_a_goal_beside_the_start():
    # an R4R path whose goal is its start (d0 = 0), the agent 10 m away; and d0 = 4 m, the agent 6 m away
    d0, dt = (0.0, 4.0), (10.0, 6.0)
    unbounded = float(_progress_losses(1, d0, dt)["progress"])
    assert unbounded > 1e12  # (0 - 10) / 1e-6 = -1e7: what the official target gives
    # floor -1: targets -1 and max(-1, (4 - 6) / 4) = -0.5; estimates 0.5 and 0: (1.5^2 + 0.5^2) / 2
    assert float(_progress_losses(1, d0, dt, floor=-1.0)["progress"]) == 1.25

