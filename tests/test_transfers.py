"""Host <-> device traffic: the host-sync counter on toy code with known answers, and the
host-side behaviour of the asynchronous copy helper."""

import numpy as np
import pytest
import torch

from fgr2r.transfers import EMULATED_DEVICE, TrafficCounter, to_device


def test_to_device_on_the_host_is_the_tensor_itself():
    x = torch.arange(5)
    assert to_device(x, "cpu") is x


def test_a_numpy_array_goes_to_the_device_as_its_tensor_shared_on_the_host():
    a = np.arange(4, dtype=np.int64)
    t = to_device(a, "cpu")
    a[0] = 9  # shared, as torch.from_numpy
    assert t.dtype == torch.int64 and t.tolist() == [9, 1, 2, 3]
    w = torch.ones(4)
    with TrafficCounter([w]) as tc:
        to_device(np.ones(4, dtype=np.float32), w.device)  # non_blocking: 16 bytes, no sync
    assert (tc.traffic.h2d_copies, tc.traffic.h2d_blocking, tc.traffic.h2d_bytes) == (1, 0, 16)


def test_a_blocking_copy_a_mask_index_and_a_float_are_three_syncs_and_an_async_copy_is_none():
    w = torch.ones(4)
    with TrafficCounter([w]) as tc:
        x = torch.from_numpy(np.arange(4, dtype=np.float32)).to(w.device)  # blocking: 16 bytes
        y = to_device(torch.ones(4), w.device)  # non_blocking: 16 bytes, no sync
        z = w * x + y
        picked = z[z > 2]  # boolean mask: the output size is read back
        float(picked.sum())  # 4 bytes back
    t = tc.traffic
    assert dict(t.syncs) == {"blocking copy to the device": 1, "boolean-mask index": 1, "float()": 1}
    assert (t.h2d_copies, t.h2d_blocking, t.h2d_bytes, t.d2h_bytes) == (2, 1, 32, 4)


def test_host_work_is_free_and_device_results_are_followed():
    w = torch.ones(3)
    with TrafficCounter([w]) as tc:
        h = torch.zeros(3) + 1  # a host tensor (no device=)
        h.numpy(), h.tolist(), float(h[0])  # reading host values costs nothing
        d = torch.zeros(3, device=w.device)  # made on the device
        g = (d + w).exp()
        assert w.device == EMULATED_DEVICE and h.device == torch.device("cpu")
        g.cpu().numpy()  # one copy back: 12 bytes
    assert tc.on_device(d) and tc.on_device(g) and not tc.on_device(h)
    assert dict(tc.traffic.syncs) == {"copy to the host": 1} and tc.traffic.d2h_bytes == 12


def test_a_host_array_inside_a_device_operation_is_an_implicit_blocking_copy():
    table = torch.randn(10, 2)
    with TrafficCounter([table]) as tc:
        torch.index_select(table, 0, torch.tensor([1, 2, 3]))  # the CPU index would be copied
    assert tc.traffic.h2d_blocking == 1 and tc.traffic.h2d_bytes == 3 * 8


def test_numpy_of_a_device_tensor_is_flagged_as_failing_on_cuda():
    w = torch.ones(2)
    with TrafficCounter([w]) as tc:
        (w * 2).numpy()
    assert len(tc.traffic.errors) == 1 and "numpy() of a device tensor" in next(iter(tc.traffic.errors))


def test_each_sync_names_the_line_that_caused_it():
    w = torch.ones(2)
    with TrafficCounter([w]) as tc:
        bool(w.sum() > 0)
    (site,) = tc.traffic.sites
    assert site.startswith("bool() @ ") and site.endswith(f"test_transfers.py:{_line_of('bool(w.sum() > 0)')}")


def test_per_update_figures_divide_the_totals():
    w = torch.ones(2)
    with TrafficCounter([w]) as tc:
        for _ in range(4):
            float(w.sum())
    figures = tc.traffic.per(2)
    assert figures["syncs"] == 2 and figures["d2h_bytes"] == 8


def _line_of(text: str) -> int:
    with open(__file__) as fh:
        return next(n for n, line in enumerate(fh, 1) if text in line and "_line_of" not in line)


@pytest.mark.parametrize("n", [1, 3])
def test_bytes_to_the_device_count_every_element(n):
    w = torch.ones(1)
    with TrafficCounter([w]) as tc:
        torch.zeros(n, 5, dtype=torch.float64).to(w.device)
    assert tc.traffic.h2d_bytes == n * 5 * 8


def test_an_expanded_host_view_copies_its_stored_elements_only():
    w = torch.ones(8, 4, 32)
    with TrafficCounter([w]) as tc:
        angles = torch.ones(8, 4)  # 128 bytes, seen 32 times over through the view
        w.copy_(angles[:, :, None].expand(8, 4, 32))
    assert tc.traffic.h2d_bytes == 8 * 4 * 4
