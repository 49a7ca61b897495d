"""Soft dot-product attention with masks, and the sinusoidal positional encoding."""

from __future__ import annotations

import math

import torch
from torch import nn

from fgr2r.models.deferred import ContextSteps
from fgr2r.models.dropout import Dropout


def masked_softmax(logits: torch.Tensor, mask: torch.Tensor | None, dim: int = -1) -> torch.Tensor:
    """Softmax over ``dim`` where ``mask`` is True; a row with nothing unmasked gives zeros
    (instead of NaN), so padded agents cost nothing."""
    if mask is None:
        return torch.softmax(logits, dim)
    logits = logits.masked_fill(~mask, float("-inf"))
    weights = torch.softmax(logits, dim)
    return torch.nan_to_num(weights, nan=0.0)


class SoftDotAttention(nn.Module):
    """e_i = ctx_i . (W q); alpha = softmax over unmasked i; returns (sum_i alpha_i ctx_i, alpha).

    query (B, Q), context (B, L, C), mask (B, L) bool (True = attend) -> (B, C), (B, L).

    In training, the context's gradient (two outer products a step) is made once per backward pass
    over all the steps that attended to it (:class:`fgr2r.models.deferred.ContextSteps`): the same
    sum in another order.
    """

    def __init__(self, query_dim: int, context_dim: int, bias: bool = False):
        super().__init__()
        self.linear_in = nn.Linear(query_dim, context_dim, bias=bias)
        self.steps = ContextSteps()

    def forward(self, query: torch.Tensor, context: torch.Tensor, mask: torch.Tensor | None = None):
        target = self.linear_in(query)  # (B, C)
        if self.training and torch.is_grad_enabled() and context.requires_grad and context.dim() == 3:
            alpha = masked_softmax(self.steps.scores(context, target), mask)
            return self.steps.weighted(alpha, context), alpha
        logits = torch.bmm(context, target.unsqueeze(2)).squeeze(2)  # (B, L)
        alpha = masked_softmax(logits, mask)
        return torch.bmm(alpha.unsqueeze(1), context).squeeze(1), alpha


class PositionalEncoding(nn.Module):
    """Adds the sinusoidal encoding of Vaswani et al. to (B, L, D) inputs, then dropout."""

    def __init__(self, dim: int, max_length: int = 512, dropout: float = 0.1):
        super().__init__()
        position = torch.arange(max_length).unsqueeze(1)
        div = torch.exp(torch.arange(0, dim, 2) * (-math.log(10000.0) / dim))
        table = torch.zeros(max_length, dim)
        table[:, 0::2] = torch.sin(position * div)
        table[:, 1::2] = torch.cos(position * div[: dim // 2])
        self.register_buffer("table", table, persistent=False)
        self.dropout = Dropout(dropout)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.dropout(x + self.table[: x.shape[1]])
