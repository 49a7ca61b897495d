"""The candidate MLP on a zero-padded grid, computed on the grid's real rows, equals the MLP run on
the whole grid: outputs, gradients of every parameter and BatchNorm's running averages, to the
order of float sums."""

import copy

import pytest
import torch
from torch import nn

from fgr2r.models.dropout import Dropout
from fgr2r.models.padded_grid import zero_padded_grid_forward


def _mlp(d=12, p=8, dropout=0.5):  # Self-Monitoring's g
    torch.manual_seed(0)
    g = nn.Sequential(nn.BatchNorm1d(d), nn.Linear(d, p), nn.BatchNorm1d(p), Dropout(dropout), nn.ReLU())
    with torch.no_grad():  # away from BatchNorm's initial identity, so that its parameters matter
        for m in g.modules():
            if isinstance(m, nn.BatchNorm1d):
                m.weight.uniform_(0.5, 1.5)
                m.bias.uniform_(-0.5, 0.5)
    return g


def _both(g, real, positions, total, seed=5):
    """(grid forward at the real rows, counted forward), each after a seeded draw, and a loss's grads."""
    ref_g, ours_g = g, copy.deepcopy(g)
    grid = torch.zeros(total, real.shape[1])
    grid[positions] = real
    weights = torch.randn(len(positions), ref_g[1].out_features, generator=torch.Generator().manual_seed(9))
    torch.manual_seed(seed)
    ref = ref_g(grid)[positions]
    torch.manual_seed(seed)
    ours = zero_padded_grid_forward(ours_g, real, positions, total)
    (ref * weights).sum().backward()
    (ours * weights).sum().backward()
    return ref_g, ours_g, ref, ours


def _assert_same_grads(ref: nn.Module, ours: nn.Module):
    """Equal to 1e-5 of the largest gradient (a bias before a BatchNorm has an exact gradient of zero,
    so its float value is rounding alone)."""
    scale = max(float(p.grad.abs().max()) for p in ref.parameters())
    assert scale > 0
    for (name, a), b in zip(ref.named_parameters(), ours.parameters()):
        torch.testing.assert_close(b.grad, a.grad, rtol=1e-5, atol=1e-5 * scale, msg=name)


@pytest.mark.parametrize("dropout", [0.0, 0.5])
def test_the_counted_grid_gives_the_grids_outputs_gradients_and_running_averages(dropout):
    g = _mlp(dropout=dropout).train()
    positions = torch.tensor([0, 3, 5, 17, 18, 30, 31, 39])
    real = torch.randn(len(positions), 12, generator=torch.Generator().manual_seed(1)) * 2 + 0.5
    ref_g, ours_g, ref, ours = _both(g, real, positions, 40)
    torch.testing.assert_close(ours, ref, rtol=1e-5, atol=1e-5)
    _assert_same_grads(ref_g, ours_g)
    for (name, a), b in zip(ref_g.named_buffers(), ours_g.buffers()):
        torch.testing.assert_close(b, a, rtol=1e-5, atol=1e-6, msg=name)


def test_a_grid_without_padding_is_the_plain_forward():
    g = _mlp(dropout=0.5).train()
    real = torch.randn(10, 12)
    ref_g, ours_g, ref, ours = _both(g, real, torch.arange(10), 10)
    torch.testing.assert_close(ours, ref, rtol=1e-5, atol=1e-5)


def test_most_of_the_grid_padding_changes_the_statistics_it_counts():
    # the padding matters: the same real rows on a larger grid give other outputs
    g = _mlp(dropout=0.0).train()
    real = torch.randn(4, 12)
    small = zero_padded_grid_forward(copy.deepcopy(g), real, torch.arange(4), 4)
    large = zero_padded_grid_forward(copy.deepcopy(g), real, torch.arange(4), 64)
    assert (small - large).abs().max() > 1e-2


def test_eval_mode_and_a_batch_norm_after_dropout_are_refused():
    g = _mlp().eval()
    with pytest.raises(ValueError, match="training form"):
        zero_padded_grid_forward(g, torch.randn(3, 12), torch.arange(3), 8)
    late = nn.Sequential(nn.Linear(12, 8), Dropout(0.5), nn.BatchNorm1d(8)).train()
    with pytest.raises(ValueError, match="after the grid's first Dropout"):
        zero_padded_grid_forward(late, torch.randn(3, 12), torch.arange(3), 8)


def test_self_monitoring_s_training_grid_is_the_same_on_both_paths():
    # the backbone's g in training (bn_statistics=padded): the counted path (flat rows given, on the
    # CPU) against the official grid, on candidates whose padded entries are zero, as observe gives them
    from fgr2r.agents.selfmonitor import SelfMonitor, SelfMonitorConfig

    torch.manual_seed(0)
    bb = SelfMonitor(SelfMonitorConfig(hidden=16, projection=8, word_embedding=8, angle_repeat=2), 30, 6).train()
    b, a = 5, 7
    valid = torch.rand(b, a, generator=torch.Generator().manual_seed(2)) < 0.4
    valid[:, 0] = True  # STOP
    u = torch.randn(b, a, bb.input_dim) * valid.unsqueeze(2)
    prev = torch.randn(b, bb.input_dim)
    flat = torch.nonzero(valid.reshape(-1)).squeeze(1)
    ref_bb = copy.deepcopy(bb)
    torch.manual_seed(3)
    ref_u, ref_prev = ref_bb._g_on_official_grid(u, valid, prev)
    torch.manual_seed(3)
    ours_u, ours_prev = bb._g_on_official_grid(u, valid, prev, flat)
    torch.testing.assert_close(ours_u, ref_u, rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(ours_prev, ref_prev, rtol=1e-5, atol=1e-5)
    (ref_u.square().sum() + ref_prev.sum()).backward()
    (ours_u.square().sum() + ours_prev.sum()).backward()
    _assert_same_grads(ref_bb.g, bb.g)
