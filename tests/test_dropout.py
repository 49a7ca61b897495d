"""fgr2r.models.dropout behaves as torch's dropout: the drop rate, the scale of what is kept, the
gradient, identity outside training, and one mask per seed."""

import pytest
import torch

from fgr2r.models.dropout import Dropout, dropout


def test_each_element_is_dropped_with_probability_p_and_the_rest_scaled():
    torch.manual_seed(0)
    y = dropout(torch.ones(1_000_000), 0.3)
    dropped = (y == 0).double().mean().item()
    assert abs(dropped - 0.3) < 4 * (0.3 * 0.7 / 1e6) ** 0.5  # four standard deviations
    assert torch.unique(y).tolist() == [0.0, pytest.approx(1 / 0.7)]


def test_the_gradient_is_the_mask():
    torch.manual_seed(0)
    x = torch.ones(1000, requires_grad=True)
    y = dropout(x, 0.5)
    y.sum().backward()
    torch.testing.assert_close(x.grad, y.detach(), rtol=0, atol=0)  # x = 1: y is the mask itself


def test_outside_training_and_at_p_zero_it_is_the_identity():
    x = torch.randn(10)
    assert dropout(x, 0.5, training=False) is x and dropout(x, 0.0) is x
    module = Dropout(0.5).eval()
    assert module(x) is x


def test_p_one_drops_everything_and_p_outside_zero_one_is_an_error():
    assert not dropout(torch.ones(5), 1.0).any()
    with pytest.raises(ValueError, match="between 0 and 1"):
        dropout(torch.ones(5), 1.5)


def test_inplace_writes_into_its_input():
    torch.manual_seed(0)
    x = torch.ones(100)
    y = dropout(x, 0.5, inplace=True)
    assert y.data_ptr() == x.data_ptr() and (x == 0).any()


def test_the_same_seed_gives_the_same_mask_and_the_module_has_no_parameters():
    masks = []
    for _ in range(2):
        torch.manual_seed(7)
        masks.append(Dropout(0.4)(torch.ones(50)))
    torch.testing.assert_close(masks[0], masks[1], rtol=0, atol=0)
    assert isinstance(Dropout(0.4), torch.nn.Dropout) and not Dropout(0.4).state_dict()
