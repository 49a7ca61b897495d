"""Gradients of what every step of a rollout reuses, computed once per backward pass instead of once
per step: an LSTM cell's weights (:class:`StepLSTMCell`) and an attention's context
(:class:`ContextSteps`).

A decoder applies the same weight W at every step t: y_t = x_t W^T. Autograd computes each step's
dW_t = g_t^T x_t, a product with only B rows inside (B = 64 agents), and adds the T results into
one buffer: T thin products and T - 1 additions of a full (out, in) matrix. On a CPU both are
bound by memory, not arithmetic. Here each step's backward keeps (g_t, x_t) and returns only the
gradient of its input; the weight's gradient is one product over all steps,
[g_1; ...; g_T]^T [x_1; ...; x_T], made once every step has passed its gradient back: the same
sum in another order (float rounding apart).

How the last step is known: every step also takes a scalar *trigger* that a :class:`_Collect` node
makes from W, and returns a zero gradient for it. Autograd runs ``_Collect``'s backward only once
all the steps that used the trigger have run theirs, and that backward returns W's gradient, so
W.grad is accumulated as autograd would (hooks, DistributedDataParallel's reducer, clipping see
it as usual). A trigger lasts until its backward has run; a forward without a backward (a recorded
rollout) leaves its trigger to the next pass, which is then collected with it.
"""

from __future__ import annotations

import weakref

import torch
from torch import nn


class _Collect(torch.autograd.Function):
    """tensor -> a scalar zero (the trigger); backward: the tensor's gradient, ``pending.collect()``."""

    @staticmethod
    def forward(ctx, tensor, pending):
        ctx.pending = pending
        return tensor.new_zeros(())

    @staticmethod
    def backward(ctx, _unused):
        return ctx.pending.collect(), None


class _FreshWhenCopied:
    """State that lives for one backward pass: a copied or pickled module (``copy.deepcopy``,
    ``torch.save`` of the module itself) starts with nothing pending, as there is no graph to copy."""

    def __deepcopy__(self, memo):
        return type(self)()

    def __getstate__(self):
        return {}

    def __setstate__(self, state):
        self.__init__()


class _Pending(_FreshWhenCopied):
    """One weight's (grad_output, input) pairs of the steps whose backward has run."""

    def __init__(self):
        self.grads: list[torch.Tensor] = []
        self.inputs: list[torch.Tensor] = []
        self.trigger: torch.Tensor | None = None

    def collect(self) -> torch.Tensor | None:
        """The weight's gradient, [g_1; ...; g_T]^T [x_1; ...; x_T]; the next pass starts anew."""
        grads, inputs = self.grads, self.inputs
        self.grads, self.inputs, self.trigger = [], [], None
        return torch.cat(grads).t() @ torch.cat(inputs) if grads else None


class _StepLinear(torch.autograd.Function):
    """x (B, in), weight (out, in) -> x W^T; backward: the input's gradient now, the weight's later."""

    @staticmethod
    def forward(ctx, x, weight, trigger, pending):
        ctx.save_for_backward(x, weight)
        ctx.pending = pending
        return x @ weight.t()

    @staticmethod
    def backward(ctx, grad):
        x, weight = ctx.saved_tensors
        ctx.pending.grads.append(grad)
        ctx.pending.inputs.append(x)
        grad_x = grad @ weight if ctx.needs_input_grad[0] else None
        return grad_x, None, grad.new_zeros(()), None


def step_linear(x: torch.Tensor, weight: torch.Tensor, pending: _Pending) -> torch.Tensor:
    """``x @ weight.T`` (no bias) with the weight's gradient deferred to ``pending``'s collection."""
    if pending.trigger is None:
        pending.trigger = _Collect.apply(weight, pending)
    return _StepLinear.apply(x, weight, pending.trigger, pending)


class StepLSTMCell(nn.LSTMCell):
    """``nn.LSTMCell`` (the same parameters, gates i, f, g, o, the same values to float rounding)
    whose weight gradients are one product per backward pass (module docstring). Outside training
    or without gradients it is ``nn.LSTMCell``'s own forward."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self._pending = {"ih": _Pending(), "hh": _Pending()}

    def forward(self, x: torch.Tensor, state: tuple[torch.Tensor, torch.Tensor] | None = None):
        if not (self.training and torch.is_grad_enabled() and self.weight_ih.requires_grad) or state is None \
                or x.dim() != 2:
            return super().forward(x, state)
        h, c = state
        gates = step_linear(x, self.weight_ih, self._pending["ih"]) + step_linear(h, self.weight_hh,
                                                                                  self._pending["hh"])
        if self.bias:
            gates = gates + (self.bias_ih + self.bias_hh)
        i, f, g, o = gates.chunk(4, 1)
        c1 = torch.sigmoid(f) * c + torch.sigmoid(i) * torch.tanh(g)
        h1 = torch.sigmoid(o) * torch.tanh(c1)
        return h1, c1


# ------------------------------------------------------------------------------ the context
class _ContextPending:
    """One context's outer-product pairs (left (B, L), right (B, C)) of the steps whose backward has run."""

    def __init__(self, context: torch.Tensor):
        self.context = weakref.ref(context)
        self.left: list[torch.Tensor] = []
        self.right: list[torch.Tensor] = []
        self.collected = False
        self.trigger = _Collect.apply(context, self)

    def collect(self) -> torch.Tensor | None:
        """The context's gradient, sum_k left_k ⊗ right_k: one (B, L, K) x (B, K, C) bmm."""
        left, right = self.left, self.right
        self.left, self.right, self.collected = [], [], True
        return torch.bmm(torch.stack(left, 2), torch.stack(right, 1)) if left else None


class _Scores(torch.autograd.Function):
    """context (B, L, C), query (B, C) -> context . query (B, L); the context's gradient deferred."""

    @staticmethod
    def forward(ctx, context, query, trigger, pending):
        ctx.save_for_backward(context, query)
        ctx.pending = pending
        return torch.bmm(context, query.unsqueeze(2)).squeeze(2)

    @staticmethod
    def backward(ctx, grad):
        context, query = ctx.saved_tensors
        ctx.pending.left.append(grad)
        ctx.pending.right.append(query)
        grad_query = torch.bmm(grad.unsqueeze(1), context).squeeze(1) if ctx.needs_input_grad[1] else None
        return None, grad_query, grad.new_zeros(()), None


class _Weighted(torch.autograd.Function):
    """weights (B, L), context (B, L, C) -> sum_i weights_i context_i (B, C); the context's gradient deferred."""

    @staticmethod
    def forward(ctx, weights, context, trigger, pending):
        ctx.save_for_backward(weights, context)
        ctx.pending = pending
        return torch.bmm(weights.unsqueeze(1), context).squeeze(1)

    @staticmethod
    def backward(ctx, grad):
        weights, context = ctx.saved_tensors
        ctx.pending.left.append(weights)
        ctx.pending.right.append(grad)
        grad_weights = torch.bmm(context, grad.unsqueeze(2)).squeeze(2) if ctx.needs_input_grad[0] else None
        return grad_weights, None, grad.new_zeros(()), None


class ContextSteps(_FreshWhenCopied):
    """The deferred products of one attention over the contexts it is given, one context at a time:
    a new context (the next rollout's) starts a new collection; the previous one, if its backward
    never ran, is dropped with its graph."""

    def __init__(self):
        self._pending: _ContextPending | None = None

    def pending(self, context: torch.Tensor) -> _ContextPending:
        p = self._pending
        if p is None or p.collected or p.context() is not context:
            p = self._pending = _ContextPending(context)
        return p

    def scores(self, context: torch.Tensor, query: torch.Tensor) -> torch.Tensor:
        """``bmm(context, query[..., None])`` (B, L)."""
        p = self.pending(context)
        return _Scores.apply(context, query, p.trigger, p)

    def weighted(self, weights: torch.Tensor, context: torch.Tensor) -> torch.Tensor:
        """``bmm(weights[:, None], context)`` (B, C)."""
        p = self.pending(context)
        return _Weighted.apply(weights, context, p.trigger, p)
