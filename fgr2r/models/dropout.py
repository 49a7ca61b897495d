"""Dropout with its keep mask drawn by ``torch.rand`` on CPU.

Same semantics as ``torch.nn.Dropout`` / ``F.dropout`` (inverted dropout: each element zeroed
with probability p, the rest scaled by 1 / (1 - p); identity outside training). Why: on CPU
``F.dropout`` draws its mask with ``bernoulli_``, which is not vectorised: for the instruction
embeddings of a batch (64 x 80 x 256) it takes 15 ms against 3.6 ms for ``torch.rand``, and the
masks were 13 % of a Self-Monitoring update. The masks differ from ``F.dropout``'s for the same
seed (another draw from the same generator), not in distribution. On other devices ``F.dropout``
(fused there) is used.
"""

from __future__ import annotations

import torch
from torch import nn
from torch.nn import functional as F


def dropout(x: torch.Tensor, p: float, training: bool = True, inplace: bool = False) -> torch.Tensor:
    """``F.dropout(x, p, training, inplace)`` with a ``torch.rand`` mask on CPU."""
    if not 0.0 <= p <= 1.0:
        raise ValueError(f"dropout probability has to be between 0 and 1, but got {p}")
    if not training or p == 0.0:
        return x
    if x.device.type != "cpu" or p == 1.0:
        return F.dropout(x, p, True, inplace)
    mask = torch.rand(x.shape, dtype=x.dtype, device=x.device).ge_(p).mul_(1.0 / (1.0 - p))  # 0 or 1/(1-p)
    return x.mul_(mask) if inplace else x * mask


class Dropout(nn.Dropout):
    """``nn.Dropout`` (same ``p``, ``inplace``, no parameters) drawing its mask with :func:`dropout`."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return dropout(x, self.p, self.training, self.inplace)


def drop_visual_channels(x: torch.Tensor, dim: int, p: float, training: bool, features) -> torch.Tensor:
    """Feature dropout (element-wise, ``p``) on the first ``dim`` (visual) channels of model
    inputs ``x`` (..., dim + E), the angles untouched; in place, as ``x`` is a fresh buffer from
    ``features.views_with_angles`` that needs no gradient. A no-op outside training, and on features
    that carry an environmental-dropout mask (it replaces the ordinary dropout). -> ``x``."""
    if training and p > 0 and not getattr(features, "replaces_feature_dropout", False):
        dropout(x[..., :dim], p, True, inplace=True)
    return x
