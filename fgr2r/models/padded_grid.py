"""A training-mode MLP over a zero-padded grid, computed on its real rows.

The official Self-Monitoring agent runs its candidate MLP g (BatchNorm, Linear, BatchNorm,
Dropout, ReLU) in training over a (B * 16, D) grid of candidate slots, the empty slots zero, so
that BatchNorm's batch statistics and running averages count the zero rows; about 70 % of the
rows are padding. Every zero row enters as the same vector and stays one vector through the
per-row layers, so the grid's output on its real rows is computed here from the real rows and
one padding row counted ``total - n`` times: BatchNorm's mean and variance are the counted
sums, the matrix products run on n + 1 rows instead of ``total``, and autograd differentiates
the counted statistics exactly as it would the grid's. Dropout draws the whole grid's mask (the
same draw from the same generator) and keeps the real rows' part, after which the padding row
is no longer needed (every layer after the first Dropout must be per-row). The values equal the
grid's up to the order of float sums (about 1e-7 relative: tests/test_padded_grid.py).
"""

from __future__ import annotations

import torch
from torch import nn
from torch.nn import functional as F

from fgr2r.models.dropout import Dropout, dropout


def _counted_batch_norm(bn: nn.BatchNorm1d, real: torch.Tensor, pad: torch.Tensor | None, count: int,
                        total: int) -> tuple[torch.Tensor, torch.Tensor | None]:
    """``bn`` in training over ``total`` rows: ``real`` (n, C) and ``count`` copies of ``pad`` (1, C).
    Updates the running averages as ``nn.BatchNorm1d`` does (unbiased variance, ``momentum``)."""
    if count and pad is None:
        raise ValueError("a BatchNorm after the grid's first Dropout: the padding rows differ there")
    n_sum = real.sum(0) + (count * pad[0] if count else 0.0)
    mean = n_sum / total
    squares = (real - mean).square().sum(0) + (count * (pad[0] - mean).square() if count else 0.0)
    var = squares / total
    if bn.track_running_stats and bn.running_mean is not None:
        # through .data, as BatchNorm's kernel writes them: no version bump, so the native
        # BatchNorm nodes of the same graph that saved these buffers stay valid for backward
        with torch.no_grad():
            bn.num_batches_tracked.data.add_(1)
            momentum = bn.momentum if bn.momentum is not None else 1.0 / float(bn.num_batches_tracked)
            bn.running_mean.data.mul_(1 - momentum).add_(mean.detach(), alpha=momentum)
            bn.running_var.data.mul_(1 - momentum).add_(var.detach() * (total / max(total - 1, 1)), alpha=momentum)
    scale = torch.rsqrt(var + bn.eps)
    if bn.affine:
        scale = scale * bn.weight
    shift = -mean * scale + (bn.bias if bn.affine else 0.0)
    return real * scale + shift, (None if pad is None else pad * scale + shift)


def zero_padded_grid_forward(layers: nn.Sequential, real: torch.Tensor, positions: torch.Tensor,
                             total: int) -> torch.Tensor:
    """``layers(grid)[positions]`` for a grid of ``total`` rows that is zero outside ``positions``.

    ``real`` (n, D): the grid's rows at ``positions`` (n,) long, in that order. ``layers``: in
    training, a sequence of BatchNorm1d, Linear, ReLU and Dropout (``fgr2r.models.dropout``, on the
    CPU: its mask is drawn for the whole grid, as the grid would draw it). -> (n, P).
    """
    if not layers.training:
        raise ValueError("zero_padded_grid_forward is BatchNorm's training form; in eval run the layers on the real rows")
    count = total - len(real)
    pad: torch.Tensor | None = real.new_zeros(1, real.shape[1]) if count else None
    x = real
    for layer in layers:
        if isinstance(layer, nn.BatchNorm1d):
            x, pad = _counted_batch_norm(layer, x, pad, count, total)
        elif isinstance(layer, nn.Linear):
            both = layer(x if pad is None else torch.cat([x, pad], 0))
            x, pad = (both, None) if pad is None else (both[: len(x)], both[len(x):])
        elif isinstance(layer, nn.ReLU):
            x, pad = F.relu(x), (None if pad is None else F.relu(pad))
        elif isinstance(layer, Dropout) and x.device.type == "cpu":
            if layer.training and layer.p > 0:
                mask = dropout(x.new_ones(total, x.shape[1]), layer.p, True, inplace=True)  # the grid's draw
                x = x * mask[positions]
            pad = None  # each padding row now has its own mask
        else:
            raise TypeError(f"zero_padded_grid_forward: no counted form of {type(layer).__name__} "
                            f"(on {x.device.type}); run the layers over the whole grid")
    return x
