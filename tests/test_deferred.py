"""StepLSTMCell, whose weight gradients are one product per backward pass, equals nn.LSTMCell: the
states, every parameter's gradient and the inputs' gradients over a rollout of steps, to float
rounding, in the cases a training loop meets."""

import pytest
import torch
from torch import nn

from fgr2r.models.deferred import StepLSTMCell

B, I, H, T = 5, 7, 6, 4


def _cells(bias=True):
    torch.manual_seed(0)
    ref = nn.LSTMCell(I, H, bias=bias)
    ours = StepLSTMCell(I, H, bias=bias)
    ours.load_state_dict(ref.state_dict())
    return ref, ours


def _rollout(cell, xs, steps=T):
    """A loss over ``steps`` steps that uses every state (the last step's h alone, too)."""
    h = c = torch.zeros(B, H)
    loss = 0.0
    for x in xs[:steps]:
        h, c = cell(x, (h, c))
        loss = loss + (h * torch.linspace(-1, 1, H)).sum() + 0.1 * c.square().sum()
    return loss


def _inputs(seed=1):
    g = torch.Generator().manual_seed(seed)
    return [torch.randn(B, I, generator=g, requires_grad=True) for _ in range(T)]


def _grads(cell, xs):
    return {n: p.grad.clone() for n, p in cell.named_parameters()}, [x.grad.clone() for x in xs]


@pytest.mark.parametrize("bias", [True, False])
def test_states_and_gradients_equal_nn_lstm_cell(bias):
    ref, ours = _cells(bias)
    xs_ref, xs_ours = _inputs(), _inputs()
    loss_ref, loss_ours = _rollout(ref, xs_ref), _rollout(ours, xs_ours)
    torch.testing.assert_close(loss_ours, loss_ref, rtol=1e-5, atol=1e-5)
    loss_ref.backward()
    loss_ours.backward()
    (p_ref, x_ref), (p_ours, x_ours) = _grads(ref, xs_ref), _grads(ours, xs_ours)
    for name in p_ref:
        torch.testing.assert_close(p_ours[name], p_ref[name], rtol=1e-5, atol=1e-5, msg=name)
    for a, b in zip(x_ours, x_ref):
        torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-5)


def test_two_backward_passes_of_one_update_accumulate_as_autograd_does():
    # EnvDrop's update: an imitation pass and its backward, then an A2C pass and its backward
    ref, ours = _cells()
    for cell in (ref, ours):
        _rollout(cell, _inputs(1)).backward()
        _rollout(cell, _inputs(2), steps=3).backward()
    for (name, a), b in zip(ref.named_parameters(), ours.parameters()):
        torch.testing.assert_close(b.grad, a.grad, rtol=1e-5, atol=1e-5, msg=name)


def test_a_forward_without_backward_is_collected_with_the_next_pass():
    # a recorded training rollout (no backward), then an update's rollout and its backward
    ref, ours = _cells()
    _rollout(ours, _inputs(3))  # its graph is dropped
    for cell in (ref, ours):
        _rollout(cell, _inputs(1)).backward()
    for (name, a), b in zip(ref.named_parameters(), ours.parameters()):
        torch.testing.assert_close(b.grad, a.grad, rtol=1e-5, atol=1e-5, msg=name)


def test_outside_training_it_is_nn_lstm_cell_s_own_forward():
    ref, ours = _cells()
    x, state = torch.randn(B, I), (torch.randn(B, H), torch.randn(B, H))
    with torch.no_grad():
        for a, b in zip(ours(x, state), ref(x, state)):
            assert torch.equal(a, b)
    ours.eval()
    ref.eval()
    for a, b in zip(ours(x, state), ref(x, state)):
        assert torch.equal(a, b)


def _weight_products(cell, loss) -> int:
    """How many matrix products of the backward pass give a (4H, I) result: weight_ih's gradients."""
    from torch.utils._python_dispatch import TorchDispatchMode

    shapes = []

    class Record(TorchDispatchMode):
        def __torch_dispatch__(self, func, types, args=(), kwargs=None):
            out = func(*args, **(kwargs or {}))
            if func in (torch.ops.aten.mm.default, torch.ops.aten.addmm.default):
                shapes.append(tuple(out.shape))
            return out

    with Record():
        loss.backward()
    return shapes.count((4 * H, I))


def test_the_weight_gradient_is_one_product_not_one_per_step():
    # what makes it faster: weight_ih's (4H, I) gradient made once per backward pass, not T times
    ref, ours = _cells()
    assert _weight_products(ref, _rollout(ref, _inputs())) == T
    assert _weight_products(ours, _rollout(ours, _inputs())) == 1


# ------------------------------------------------------------------------------ attention's context
def _attention_loss(att, context, queries, mask):
    loss = 0.0
    for q in queries:
        weighted, alpha = att(q, context, mask)
        loss = loss + (weighted * torch.linspace(-1, 1, weighted.shape[1])).sum() + alpha.square().sum()
    return loss


def _attention_grads(train: bool, steps=T, seed=0):
    """Gradients of the context's source, the queries and the attention's weights, over ``steps``
    steps that attend to one encoded context (padding masked), in training or through the plain path."""
    from fgr2r.models.attention import SoftDotAttention

    torch.manual_seed(seed)
    att = SoftDotAttention(H, 2 * H, bias=True).train(train)
    source = torch.randn(B, 9, 2 * H, requires_grad=True)
    queries = [torch.randn(B, H, requires_grad=True) for _ in range(steps)]
    mask = torch.arange(9)[None, :] < torch.tensor([9, 4, 7, 1, 9])[:, None]
    loss = _attention_loss(att, source * 2.0, queries, mask)  # an encoder's output: not a leaf
    loss.backward()
    return loss, [source.grad, *(q.grad for q in queries)], {n: p.grad for n, p in att.named_parameters()}


def test_the_attention_s_deferred_context_gradient_equals_the_plain_one():
    loss_plain, inputs_plain, params_plain = _attention_grads(train=False)
    loss, inputs, params = _attention_grads(train=True)
    torch.testing.assert_close(loss, loss_plain, rtol=1e-5, atol=1e-5)
    for a, b in zip(inputs, inputs_plain):
        torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-5)
    for name in params_plain:
        torch.testing.assert_close(params[name], params_plain[name], rtol=1e-5, atol=1e-5, msg=name)


def test_each_rollout_s_context_is_collected_on_its_own():
    # two rollouts, two contexts, one backward each; a copied attention starts with nothing pending
    import copy

    from fgr2r.models.attention import SoftDotAttention

    torch.manual_seed(0)
    plain, ours = SoftDotAttention(H, H).eval(), None
    ours = copy.deepcopy(plain).train()
    for seed in (1, 2):
        g = torch.Generator().manual_seed(seed)
        sources = [torch.randn(B, 6, H, generator=g, requires_grad=True) for _ in range(2)]
        queries = [torch.randn(B, H, generator=g) for _ in range(3)]
        _attention_loss(plain, sources[0] * 1.0, queries, None).backward()
        _attention_loss(ours, sources[1].detach().clone().requires_grad_() * 1.0, queries, None)  # dropped
        fresh = sources[0].detach().clone().requires_grad_()
        _attention_loss(ours, fresh * 1.0, queries, None).backward()
        torch.testing.assert_close(fresh.grad, sources[0].grad, rtol=1e-5, atol=1e-5)
        copy.deepcopy(ours)


def test_a_module_in_the_middle_of_a_pass_can_be_copied_and_saved(tmp_path):
    # between a training forward and its backward: the pending products are not part of the module
    import copy

    from fgr2r.models.attention import SoftDotAttention

    cell, att = StepLSTMCell(I, H), SoftDotAttention(H, H).train()
    context = torch.randn(B, 3, H, requires_grad=True) * 1.0
    h, c = cell(torch.randn(B, I), (torch.zeros(B, H), torch.zeros(B, H)))
    att(h, context)
    for module in (cell, att):
        copy.deepcopy(module)
        torch.save(module, tmp_path / "module.pt")
        torch.load(tmp_path / "module.pt", weights_only=False)
