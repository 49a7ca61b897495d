"""An LSTM over variable-length batches: ``run_lstm(lstm, x, lengths)``, the same result as
packing, ``nn.LSTM`` and unpacking, faster on CPU.

Why: on CPU, ``nn.LSTM`` over a ``PackedSequence`` is ATen's composite implementation, so
autograd records every time step's slice of the (N, 4H) input projection, and the backward of
each slice allocates and zero-fills a full (N, 4H) gradient before adding it up: for an
instruction batch (64 x up to 80 tokens, N = 2,115 real tokens, 4H = 2,048) that is 17 MB
written twice per time step. The weight gradients are also computed step by step, as products
with an inner dimension of the batch (64), at about half the rate of large products.

Here one layer is one autograd function with the LSTM's backward written out: the batch is
sorted by length (the rows still running at step t are a prefix, as in a ``PackedSequence``),
the input projection is one product over all real tokens, the forward and backward loops touch
only the running rows, and the weight gradients are one product each over all tokens
(``dW_hh = dG^T H_prev``, ``dW_ih = dG^T X``). Gate order and equations are ``nn.LSTM``'s
(i, f, g, o; c' = f c + i g, h' = o tanh c'), so the module's parameters and checkpoints are
unchanged. On other devices (cuDNN) ``nn.LSTM`` with packing is used as it is.

Supported: one or more layers, bidirectional, ``batch_first=True``, zero initial state, no
projections, and no inter-layer dropout.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn
from torch.nn.utils.rnn import pack_padded_sequence, pad_packed_sequence


def run_lstm(lstm: nn.LSTM, x: torch.Tensor, lengths: torch.Tensor,
             fused: bool | None = None) -> tuple[torch.Tensor, tuple[torch.Tensor, torch.Tensor]]:
    """``lstm`` over the first ``lengths[b]`` steps of each row of ``x`` (B, L, E), from a zero
    state -> (outputs (B, L, D·H), zeros past each length; (h_n, c_n) each (layers·D, B, H)), as
    ``pad_packed_sequence(lstm(pack_padded_sequence(x, lengths)))`` returns them.

    ``fused``: the CPU function of this module (True), ``nn.LSTM`` with packing (False), or
    the first on CPU and the second elsewhere (None).
    """
    if not lstm.batch_first or lstm.proj_size or (lstm.num_layers > 1 and lstm.dropout):
        raise ValueError("run_lstm supports batch_first LSTMs without projections or inter-layer dropout")
    lengths = lengths.to("cpu", torch.long)
    if fused is None:
        fused = x.device.type == "cpu"
    if not fused:
        packed = pack_padded_sequence(x, lengths, batch_first=True, enforce_sorted=False)
        out, (h, c) = lstm(packed)
        out, _ = pad_packed_sequence(out, batch_first=True, total_length=x.shape[1])
        return out, (h, c)
    plan = _Plan(lengths, x.shape[1], x.device)
    hs, cs = [], []
    layer_input = x
    for layer in range(lstm.num_layers):
        outs = []
        for suffix in ("", "_reverse")[: 2 if lstm.bidirectional else 1]:
            weights = [getattr(lstm, f"{name}_l{layer}{suffix}") for name in ("weight_ih", "weight_hh")]
            biases = [getattr(lstm, f"{name}_l{layer}{suffix}") if lstm.bias else None
                      for name in ("bias_ih", "bias_hh")]
            seq = plan.reverse(layer_input) if suffix else layer_input
            out, h, c = _SortedLSTM.apply(seq, plan, *weights, *biases)
            outs.append(plan.reverse(out) if suffix else out)
            hs.append(h)
            cs.append(c)
        layer_input = torch.cat(outs, -1) if len(outs) > 1 else outs[0]
    return layer_input, (torch.stack(hs), torch.stack(cs))


class _Plan:
    """Index arithmetic for a batch of lengths (B,): rows sorted by length (longest first),
    ``sizes[t]`` rows running at step t, ``offsets[t]`` where step t's rows start in the packed
    (N, ·) layout (time-major, like a PackedSequence), ``packed`` (N,) the flat (B * L) position
    of each packed row, and the per-row reversal of the real positions."""

    def __init__(self, lengths: torch.Tensor, max_len: int, device: torch.device):
        lens = lengths.numpy()
        if lens.min(initial=1) < 1 or lens.max(initial=0) > max_len:
            raise ValueError(f"lengths must be in [1, {max_len}]; got {lens.tolist()}")
        order = np.argsort(-lens, kind="stable")  # longest first
        sorted_lens = lens[order]
        steps = int(sorted_lens[0]) if len(lens) else 0
        self.sizes = [int(n) for n in (sorted_lens[None, :] > np.arange(steps)[:, None]).sum(1)]
        self.offsets = [0, *np.cumsum(self.sizes).tolist()][:-1]
        self.batch, self.max_len = len(lens), max_len
        packed = np.concatenate([order[:n] * max_len + t for t, n in enumerate(self.sizes)]) if steps else np.zeros(0, np.int64)
        self.order = torch.from_numpy(order).to(device)
        self.inverse = torch.from_numpy(np.argsort(order, kind="stable")).to(device)  # sorted -> caller's order
        self.packed = torch.from_numpy(packed.astype(np.int64)).to(device)
        # position t of row b read backwards: L_b - 1 - t for t < L_b, else t (padding stays)
        pos = np.arange(max_len)[None, :]
        rev = np.where(pos < lens[:, None], lens[:, None] - 1 - pos, pos)
        self._reversed = torch.from_numpy((rev + np.arange(len(lens))[:, None] * max_len).reshape(-1)).to(device)

    def reverse(self, x: torch.Tensor) -> torch.Tensor:
        """(B, L, F) with each row's first L_b positions in reverse order (an involution)."""
        b, length, f = x.shape
        return x.reshape(b * length, f).index_select(0, self._reversed).view(b, length, f)


class _SortedLSTM(torch.autograd.Function):
    """One direction of one layer: x (B, L, E) -> outputs (B, L, H) (zeros past each length),
    final h (B, H) and c (B, H), in the caller's row order."""

    @staticmethod
    def forward(ctx, x, plan: _Plan, w_ih, w_hh, b_ih, b_hh):
        b, length, e = x.shape
        hidden = w_hh.shape[1]
        xs = x.reshape(b * length, e).index_select(0, plan.packed)  # (N, E), time-major, sorted
        bias = None if b_ih is None else b_ih + b_hh
        gates = xs @ w_ih.t() if bias is None else torch.addmm(bias, xs, w_ih.t())  # (N, 4H)
        n_rows = gates.shape[0]
        cells = x.new_empty(n_rows, hidden)  # c_t
        tanh_cells = x.new_empty(n_rows, hidden)
        hiddens = x.new_empty(n_rows, hidden)  # h_t
        h = x.new_zeros(b, hidden)  # carried states, sorted order; row r keeps its last state
        c = x.new_zeros(b, hidden)
        w_hh_t = w_hh.t()
        for off, n in zip(plan.offsets, plan.sizes):
            g = gates[off:off + n]
            g.addmm_(h[:n], w_hh_t)
            g[:, : 2 * hidden].sigmoid_()  # i, f
            g[:, 2 * hidden: 3 * hidden].tanh_()  # g
            g[:, 3 * hidden:].sigmoid_()  # o
            i, f, gg, o = g.split(hidden, 1)
            c_new = torch.addcmul(f * c[:n], i, gg, out=cells[off:off + n])
            torch.tanh(c_new, out=tanh_cells[off:off + n])
            torch.mul(o, tanh_cells[off:off + n], out=hiddens[off:off + n])
            h[:n] = hiddens[off:off + n]
            c[:n] = c_new
        ctx.plan, ctx.shape, ctx.has_bias = plan, x.shape, bias is not None
        ctx.save_for_backward(xs, gates, cells, tanh_cells, hiddens, w_ih, w_hh)
        out = x.new_zeros(b * length, hidden)
        out.index_copy_(0, plan.packed, hiddens)
        return out.view(b, length, hidden), h[plan.inverse], c[plan.inverse]

    @staticmethod
    def backward(ctx, d_out, d_h, d_c):
        xs, acts, cells, tanh_cells, hiddens, w_ih, w_hh = ctx.saved_tensors
        plan: _Plan = ctx.plan
        b, length, e = ctx.shape
        hidden = w_hh.shape[1]
        d_hiddens = d_out.reshape(b * length, hidden).index_select(0, plan.packed)  # (N, H)
        dh = d_h.index_select(0, plan.order).clone()  # carried gradients, sorted order
        dc = d_c.index_select(0, plan.order).clone()
        d_gates = torch.empty_like(acts)  # (N, 4H), pre-activation
        for t in range(len(plan.sizes) - 1, -1, -1):
            off, n = plan.offsets[t], plan.sizes[t]
            rows = slice(off, off + n)
            i, f, gg, o = acts[rows].split(hidden, 1)
            tc = tanh_cells[rows]
            dh_t = dh[:n] + d_hiddens[rows]
            dc_t = dc[:n] + dh_t * o * (1 - tc * tc)
            c_prev = cells[plan.offsets[t - 1]: plan.offsets[t - 1] + n] if t else None
            di, df, dg, do = d_gates[rows].split(hidden, 1)
            torch.mul(dc_t * gg, i * (1 - i), out=di)
            if c_prev is None:
                df.zero_()
            else:
                torch.mul(dc_t * c_prev, f * (1 - f), out=df)
            torch.mul(dc_t * i, 1 - gg * gg, out=dg)
            torch.mul(dh_t * tc, o * (1 - o), out=do)
            dh[:n] = d_gates[rows] @ w_hh
            dc[:n] = dc_t * f
        # the previous hidden state of every packed row (zeros at step 0), for dW_hh
        prev = hiddens.new_zeros(hiddens.shape)
        for t in range(1, len(plan.sizes)):
            off, n = plan.offsets[t], plan.sizes[t]
            prev[off:off + n] = hiddens[plan.offsets[t - 1]: plan.offsets[t - 1] + n]
        d_w_ih = d_gates.t() @ xs if ctx.needs_input_grad[2] else None
        d_w_hh = d_gates.t() @ prev if ctx.needs_input_grad[3] else None
        d_bias = d_gates.sum(0) if ctx.has_bias else None
        d_x = None
        if ctx.needs_input_grad[0]:
            d_x = d_out.new_zeros(b * length, e)
            d_x.index_copy_(0, plan.packed, d_gates @ w_ih)
            d_x = d_x.view(b, length, e)
        return d_x, None, d_w_ih, d_w_hh, d_bias, d_bias
