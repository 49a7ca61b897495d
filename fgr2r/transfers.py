"""Host <-> device traffic of the training step: moving host arrays to the device without a host
sync (:func:`to_device`), and counting, on a machine without a GPU, what a piece of code would
make a GPU wait for (:class:`TrafficCounter`).

On CUDA the host queues kernels and runs ahead of the device until it needs something back. It
waits ("a host sync") when it reads a device value (``.item()``, ``float(t)``, ``bool(t)``,
``.tolist()``, ``.cpu()``), when an operation's output size depends on device values
(``nonzero``, indexing with a boolean mask, ``masked_select``, ``unique``), and on every
*blocking* copy to the device (``t.to(device)`` from host memory: torch synchronises the stream
after it). :class:`TrafficCounter` replays a step on CPU with the device emulated as
``cpu:0`` and the host as ``cpu``, follows which tensors would live on the device, and records
each such event with the line of library code that caused it, plus the bytes copied each way.
It counts what torch's ``torch.cuda.set_sync_debug_mode`` would warn about and a little more
(implicit copies of host tensors into device operations). Kernels that run inside autograd's
backward or inside one torch call are not seen; none of them syncs in the step.
"""

from __future__ import annotations

import sys
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from torch.overrides import TorchFunctionMode
from torch.utils.weak import WeakIdKeyDictionary

EMULATED_DEVICE = torch.device("cpu", 0)  # the "device" of a TrafficCounter run; the host is plain "cpu"


def to_device(tensor: torch.Tensor | np.ndarray, device: torch.device | str) -> torch.Tensor:
    """A host tensor (or numpy array, shared as by ``torch.from_numpy``) on ``device`` without a
    host sync: on CUDA through pinned memory and an asynchronous copy (the pinned buffer is
    torch's caching host allocator's, kept until the copy has run, so ``tensor`` may change
    right after); elsewhere ``tensor.to(device)``, which on the host is ``tensor`` itself."""
    if isinstance(tensor, np.ndarray):
        tensor = torch.from_numpy(tensor)
    device = torch.device(device)
    if device.type == "cuda":
        return tensor.pin_memory().to(device, non_blocking=True)
    return tensor.to(device, non_blocking=True)


# Torch calls whose output size depends on device values: the host waits for the device.
_SHAPE_FROM_VALUES = {"nonzero", "argwhere", "masked_select", "unique", "unique_consecutive", "bincount",
                      "equal", "allclose"}
# Reading device values on the host.
_READS = {"item", "tolist", "__bool__", "__float__", "__int__", "__index__", "__format__", "__repr__"}
_NOT_ON_CUDA = {"numpy", "__array__"}  # errors on a CUDA tensor (the code would need .cpu() first)
_FACTORIES = {"zeros", "ones", "empty", "full", "arange", "rand", "randn", "randint", "randperm", "linspace",
              "eye", "tensor", "as_tensor", "zeros_like", "ones_like", "empty_like", "full_like", "rand_like",
              "randn_like", "new_zeros", "new_ones", "new_empty", "new_full", "new_tensor"}
_FROM_DATA = {"tensor", "as_tensor", "new_tensor"}  # copy host data to the device when given one
_NO_KERNEL = {"__len__", "size", "dim", "numel", "stride", "is_contiguous", "data_ptr", "element_size",
              "is_floating_point", "requires_grad_", "__hash__"}
_LIBRARY = str(Path(__file__).resolve().parent)
_TORCH = str(Path(torch.__file__).resolve().parent)


@dataclass
class Traffic:
    """What the code under a :class:`TrafficCounter` did, in totals since it started.

    ``syncs`` kind -> count of host syncs; ``sites`` "kind @ file:line" -> count (the library's
    line that caused them); ``h2d_copies`` / ``h2d_bytes`` copies of host memory to the device
    (``h2d_blocking`` of them blocking, each also a sync); ``d2h_bytes`` bytes read back;
    ``device_ops`` torch calls on device tensors (about the forward's kernel launches);
    ``errors`` calls that would fail on CUDA (e.g. ``.numpy()`` of a device tensor)."""

    syncs: Counter = field(default_factory=Counter)
    sites: Counter = field(default_factory=Counter)
    h2d_copies: int = 0
    h2d_blocking: int = 0
    h2d_bytes: int = 0
    d2h_bytes: int = 0
    device_ops: int = 0
    errors: Counter = field(default_factory=Counter)

    @property
    def total_syncs(self) -> int:
        return sum(self.syncs.values())

    def per(self, n: int) -> dict:
        """The totals divided by ``n`` (e.g. updates), as plain numbers for a JSON line."""
        return {"syncs": self.total_syncs / n, "syncs_by_kind": {k: v / n for k, v in sorted(self.syncs.items())},
                "sync_sites": {k: v / n for k, v in self.sites.most_common()},
                "h2d_copies": self.h2d_copies / n, "h2d_blocking": self.h2d_blocking / n,
                "h2d_bytes": self.h2d_bytes / n, "d2h_bytes": self.d2h_bytes / n,
                "device_ops": self.device_ops / n, "errors": dict(self.errors)}


def _site() -> str:
    """``file:line`` of the innermost caller outside torch and this module (library-relative)."""
    frame = sys._getframe(2)
    while frame is not None:
        name = frame.f_code.co_filename
        if not name.startswith(_TORCH) and name != __file__:
            root = str(Path(_LIBRARY).parent)
            return f"{name[len(root) + 1:] if name.startswith(root) else Path(name).name}:{frame.f_lineno}"
        frame = frame.f_back
    return "?"


def _tensors(obj, out: list) -> list:
    if isinstance(obj, torch.Tensor):
        out.append(obj)
    elif isinstance(obj, (list, tuple)):
        for item in obj:
            _tensors(item, out)
    elif isinstance(obj, dict):
        for item in obj.values():
            _tensors(item, out)
    return out


def _bytes(tensor: torch.Tensor) -> int:
    """Bytes a copy of ``tensor`` moves: its elements, or its storage when that is smaller (an
    expanded view repeats its elements without storing them)."""
    return min(tensor.nbytes, tensor.untyped_storage().nbytes())


def _is_emulated_device(device) -> bool:
    return device is not None and torch.device(device) == EMULATED_DEVICE


class TrafficCounter(TorchFunctionMode):
    """Count host syncs and host <-> device bytes of code running with ``device=cpu:0``.

    ``on_device``: tensors that already live on the device when counting starts (model
    parameters and buffers, optimiser state, the feature table). A tensor is on the device when
    it was made there (``.to(cpu:0)``, a factory with ``device=cpu:0``) or computed from one; every
    other tensor is a host tensor (``torch.from_numpy``, a factory without a device). A tensor's
    ``.device`` reads ``cpu:0`` when it is on the device, so ``device=x.device`` keeps working.
    The figures are in :attr:`traffic`.
    """

    def __init__(self, on_device=()):
        super().__init__()
        self.traffic = Traffic()
        self._device = WeakIdKeyDictionary()
        for tensor in on_device:
            self._device[tensor] = True

    def on_device(self, tensor: torch.Tensor) -> bool:
        return tensor in self._device

    def _mark(self, out) -> None:
        for tensor in _tensors(out, []):
            self._device[tensor] = True

    def _sync(self, kind: str, nbytes: int = 0) -> None:
        self.traffic.syncs[kind] += 1
        self.traffic.sites[f"{kind} @ {_site()}"] += 1
        self.traffic.d2h_bytes += nbytes

    def _h2d(self, nbytes: int, blocking: bool) -> None:
        self.traffic.h2d_copies += 1
        self.traffic.h2d_bytes += nbytes
        if blocking:
            self.traffic.h2d_blocking += 1
            self._sync("blocking copy to the device")

    def __torch_function__(self, func, types, args=(), kwargs=None):
        kwargs = kwargs or {}
        name = getattr(func, "__name__", "")
        owner = getattr(getattr(func, "__self__", None), "__name__", None)
        inputs = _tensors(args, []) + _tensors(kwargs, [])
        on_device = [t for t in inputs if t in self._device]
        if name == "__get__":  # a tensor attribute: .device reads cpu:0 on the device, .grad follows
            out = func(*args, **kwargs)
            if on_device and owner == "device":
                return EMULATED_DEVICE
            if on_device:
                self._mark(out)
            return out
        if name in ("to", "cuda", "cpu") and inputs and isinstance(args[0], torch.Tensor):
            return self._move(func, name, args, kwargs)
        if on_device:
            self.traffic.device_ops += name not in _NO_KERNEL
            source = on_device[0]
            if name in _READS:
                self._sync(f"{name}()" if not name.startswith("__") else name.strip("_") + "()", source.nbytes)
            elif name in _NOT_ON_CUDA:
                self.traffic.errors[f"{name}() of a device tensor @ {_site()}"] += 1
                self._sync(f"{name}()", source.nbytes)
            elif name in _SHAPE_FROM_VALUES or (name == "where" and len(args) + len(kwargs) == 1):
                self._sync(name)
            elif name == "repeat_interleave" and "output_size" not in kwargs and len(inputs) > 1:
                self._sync(name)
            elif name in ("__getitem__", "__setitem__", "index_put", "index_put_") and any(
                    t.dtype in (torch.bool, torch.uint8) for t in _tensors(args[1] if len(args) > 1 else (), [])):
                self._sync("boolean-mask index")
            host = [t for t in inputs if t not in self._device and t.dim() > 0]
            if name == "copy_" and host:  # dst.copy_(src, non_blocking): a copy one way or the other
                if args[0] in self._device:
                    non_blocking = kwargs.get("non_blocking", args[2] if len(args) > 2 else False)
                    self._h2d(_bytes(host[0]), blocking=not non_blocking)
                else:
                    self._sync("copy to the host", source.nbytes)
                return func(*args, **kwargs)
            for tensor in host:  # a host array inside a device op: an implicit, blocking copy
                self._h2d(_bytes(tensor), blocking=True)
            out = func(*args, **kwargs)
            if name not in _READS and name not in _NOT_ON_CUDA:
                self._mark(out)
            return out
        out = func(*args, **kwargs)
        if name in _FACTORIES and _is_emulated_device(kwargs.get("device")):
            self._mark(out)
            if name in _FROM_DATA and isinstance(out, torch.Tensor):
                self._h2d(out.nbytes, blocking=True)
        return out

    def _move(self, func, name, args, kwargs):
        tensor = args[0]
        if name == "cuda":
            target, non_blocking = EMULATED_DEVICE, bool(kwargs.get("non_blocking", False))
        elif name == "cpu":
            target, non_blocking = torch.device("cpu"), False
        else:
            target, _, non_blocking, _ = torch._C._nn._parse_to(*args[1:], **kwargs)
        here = tensor in self._device
        out = func(*args, **kwargs) if name != "cuda" else tensor.to(EMULATED_DEVICE)
        if target is None:  # a dtype change: stays where it is
            if here:
                self._mark(out)
            return out
        there = _is_emulated_device(target)
        if here == there:
            if there:
                self._mark(out)
            return out
        if out is tensor:  # on CPU a move can return the tensor itself; on a GPU it is a new one
            out = out.clone()
        if there:
            self._h2d(_bytes(tensor), blocking=not non_blocking)
            self._mark(out)
        else:
            self._sync("copy to the host", tensor.nbytes)
        return out
