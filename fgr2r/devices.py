"""Device names: which ones a config may give, what ``auto`` becomes, and which optimiser kernels
a device has. Below the config derivation and every command that takes ``--device``."""

from __future__ import annotations

import re

from fgr2r.errors import DataError

DEVICE_NAMES = "auto, cpu, cpu:0, cuda, cuda:N or mps"


def valid_device(name) -> bool:
    """Whether ``name`` is a device name a config may give (:data:`DEVICE_NAMES`)."""
    return isinstance(name, str) and re.fullmatch(r"auto|cpu(:0)?|mps|cuda(:\d+)?", name) is not None


def resolve_device(name: str) -> str:
    """``auto`` -> cuda when available, else cpu; any other name checked (:func:`valid_device`)."""
    import torch

    if not valid_device(name):
        raise DataError(f"got {name}; expected {DEVICE_NAMES}", field="device")
    if name == "auto":
        return "cuda" if torch.cuda.is_available() else "cpu"
    if name.startswith("cuda") and not torch.cuda.is_available():
        raise ValueError(f"device={name} but no CUDA device is available; use device=cpu or device=auto")
    return name


def fused_adam(device: str) -> bool | None:
    """Fused Adam where torch has the kernel (CPU and CUDA); torch's default elsewhere."""
    import torch

    return True if torch.device(device).type in ("cpu", "cuda") else None
