"""run_lstm: the CPU LSTM over variable-length batches equals packing + nn.LSTM + unpacking, in
outputs, final states and every gradient."""

import pytest
import torch
from torch import nn

from fgr2r.models.recurrent import run_lstm

LENGTHS = torch.tensor([3, 9, 1, 5, 9, 2, 4])  # ties, a single step, the full length


def _run(lstm, x, fused, seed=1):
    out, (h, c) = run_lstm(lstm, x, LENGTHS, fused=fused)
    gen = torch.Generator().manual_seed(seed)  # the same random projection of every output
    loss = sum((t * torch.randn(t.shape, generator=gen, dtype=t.dtype)).sum() for t in (out, h, c))
    return out, h, c, torch.autograd.grad(loss, [x, *lstm.parameters()])


@pytest.mark.parametrize("bidirectional, layers", [(False, 1), (True, 1), (True, 2), (False, 2)])
def test_fused_lstm_equals_packed_nn_lstm_with_gradients(bidirectional, layers):
    torch.manual_seed(0)
    lstm = nn.LSTM(5, 4, batch_first=True, bidirectional=bidirectional, num_layers=layers).double()
    x = torch.randn(len(LENGTHS), 9, 5, dtype=torch.float64, requires_grad=True)
    packed, fused = _run(lstm, x, fused=False), _run(lstm, x, fused=True)
    for name, a, b in zip(("outputs", "h_n", "c_n"), packed[:3], fused[:3]):
        assert a.shape == b.shape, name
        torch.testing.assert_close(b, a, rtol=0, atol=1e-12, msg=name)
    names = ["x"] + [n for n, _ in lstm.named_parameters()]
    for name, a, b in zip(names, packed[3], fused[3]):
        torch.testing.assert_close(b, a, rtol=0, atol=1e-12, msg=f"gradient of {name}")


def test_fused_lstm_outputs_are_zero_past_each_length_and_ignore_padding():
    torch.manual_seed(0)
    lstm = nn.LSTM(3, 2, batch_first=True, bidirectional=True)
    x = torch.randn(len(LENGTHS), 9, 3)
    out, (h, _) = run_lstm(lstm, x, LENGTHS, fused=True)
    noisy = x.clone()
    for b, n in enumerate(LENGTHS.tolist()):
        assert not out[b, n:].any()
        noisy[b, n:] = 1e3  # whatever sits in the padding does not reach the real positions
    out2, (h2, _) = run_lstm(lstm, noisy, LENGTHS, fused=True)
    torch.testing.assert_close(out2, out, rtol=0, atol=0)
    torch.testing.assert_close(h2, h, rtol=0, atol=0)


def test_fused_lstm_trains_in_float32_like_nn_lstm():
    torch.manual_seed(0)
    lstm = nn.LSTM(5, 4, batch_first=True)
    x = torch.randn(len(LENGTHS), 9, 5, requires_grad=True)
    packed, fused = _run(lstm, x, fused=False), _run(lstm, x, fused=True)
    for a, b in zip(packed[3], fused[3]):
        torch.testing.assert_close(b, a, rtol=1e-4, atol=1e-5)


@pytest.mark.parametrize("lengths", [[0, 3], [3, 10]])
def test_lengths_outside_one_to_the_padded_length_are_an_error(lengths):
    lstm = nn.LSTM(3, 2, batch_first=True)
    with pytest.raises(ValueError, match="lengths must be in"):
        run_lstm(lstm, torch.zeros(2, 9, 3), torch.tensor(lengths), fused=True)


def test_an_unsupported_lstm_is_refused():
    with pytest.raises(ValueError, match="batch_first"):
        run_lstm(nn.LSTM(3, 2), torch.zeros(2, 9, 3), torch.tensor([2, 3]))
