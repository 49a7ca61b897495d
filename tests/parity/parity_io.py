"""Reference fixtures from the official codes: how they are written and read back.

A fixture is one ``tests/parity/fixtures/<name>.pt`` (read with ``weights_only=True``) and a
``<name>.json`` beside it with its provenance. It holds:

- ``weights``: the official model's ``state_dict`` *as a rule*, not as numbers: per key its
  shape, dtype and the SHA-256 of its bytes, and one ``seed``. :func:`seeded_state_dict` makes
  the numbers from (seed, key, shape), so a 40 MB model costs a few kB in the repository and the
  digests prove that the tensors a test rebuilds are the ones the official code ran on;
- ``inputs``: small tensors as they are (token ids, lengths, masks, teacher actions) and large
  float inputs (features) as :func:`seeded_input` specs, rebuilt the same way;
- ``outputs``: what the official code computed (per-step logits, attention weights, heads, the
  losses under teacher forcing), as tensors;
- ``provenance``: repository, commit, file and class of the official model, the command that
  wrote the fixture, and every shim needed to run old code on today's PyTorch.

Generators (``generate_<name>.py`` beside this file) import the official classes from a checkout
given on their command line; the parity tests never need that checkout.
"""

from __future__ import annotations

import hashlib
import json
import zlib
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import torch

FORMAT = 1
FIXTURES = Path(__file__).resolve().parent / "fixtures"


def _rng(seed: int, name: str) -> np.random.Generator:
    return np.random.default_rng([int(seed), zlib.crc32(name.encode("utf-8"))])


def seeded_tensor(seed: int, name: str, shape, dtype: torch.dtype) -> torch.Tensor:
    """The weight ``name`` of ``shape``: uniform in +-1/sqrt(fan_in) for matrices (PyTorch's own
    scale, so that LSTMs over 2048-d inputs do not saturate), +-0.1 for vectors, a positive
    variance in [0.5, 1.5] for a BatchNorm's ``running_var``; integer tensors (``num_batches_tracked``)
    are zero."""
    shape = tuple(int(s) for s in shape)
    if not dtype.is_floating_point:
        return torch.zeros(shape, dtype=dtype)
    rng = _rng(seed, name)
    if name.endswith("running_var"):
        values = rng.uniform(0.5, 1.5, shape)
    elif len(shape) >= 2:
        bound = 1.0 / np.sqrt(max(1, int(np.prod(shape[1:]))))
        values = rng.uniform(-bound, bound, shape)
    else:
        values = rng.uniform(-0.1, 0.1, shape)
    return torch.from_numpy(values.astype(np.float32)).to(dtype)


def seeded_state_dict(template: Mapping[str, torch.Tensor], seed: int) -> dict[str, torch.Tensor]:
    """A state_dict of ``template``'s keys, shapes and dtypes, with :func:`seeded_tensor` values."""
    return {k: seeded_tensor(seed, k, v.shape, v.dtype) for k, v in template.items()}


def seeded_input(seed: int, name: str, shape, low: float = 0.0, high: float = 1.0) -> torch.Tensor:
    """A float32 input of ``shape``, uniform in [low, high) (ResNet features are >= 0)."""
    values = _rng(seed, "input:" + name).uniform(low, high, tuple(int(s) for s in shape))
    return torch.from_numpy(values.astype(np.float32))


def digest(t: torch.Tensor) -> str:
    return hashlib.sha256(t.detach().contiguous().cpu().numpy().tobytes()).hexdigest()


def seeded_spec(seed: int, name: str, shape, low: float = 0.0, high: float = 1.0) -> dict[str, Any]:
    """What a fixture stores for a :func:`seeded_input` (rebuilt by :func:`load_fixture`)."""
    return {"__seeded__": True, "seed": int(seed), "name": name, "shape": [int(s) for s in shape],
            "low": float(low), "high": float(high), "sha256": digest(seeded_input(seed, name, shape, low, high))}


def _materialise(tree):
    if isinstance(tree, dict) and tree.get("__seeded__"):
        t = seeded_input(tree["seed"], tree["name"], tree["shape"], tree["low"], tree["high"])
        if digest(t) != tree["sha256"]:
            raise AssertionError(f"seeded input {tree['name']} does not rebuild to its recorded digest "
                                 "(numpy's generator changed?): regenerate the fixture")
        return t
    if isinstance(tree, dict):
        return {k: _materialise(v) for k, v in tree.items()}
    if isinstance(tree, list):
        return [_materialise(v) for v in tree]
    return tree


def save_fixture(name: str, official_state: Mapping[str, torch.Tensor], seed: int, inputs: dict,
                 outputs: dict, provenance: dict, directory: Path = FIXTURES) -> Path:
    """Write ``<directory>/<name>.pt`` and ``<name>.json``; ``official_state`` must be
    ``seeded_state_dict(template, seed)`` (checked)."""
    for k, v in official_state.items():
        if not torch.equal(v, seeded_tensor(seed, k, v.shape, v.dtype)):
            raise ValueError(f"{k} is not the seeded tensor of seed {seed}: load seeded_state_dict into the model")
    weights = {"seed": int(seed), "tensors": {k: {"shape": list(v.shape), "dtype": str(v.dtype).removeprefix("torch."),
                                                   "sha256": digest(v)} for k, v in official_state.items()}}
    directory.mkdir(parents=True, exist_ok=True)
    payload = {"format": FORMAT, "name": name, "weights": weights, "inputs": inputs, "outputs": outputs,
               "provenance": provenance}
    path = directory / f"{name}.pt"
    torch.save(payload, path)
    (directory / f"{name}.json").write_text(json.dumps(provenance, indent=2) + "\n")
    return path


def load_fixture(name: str, directory: Path = FIXTURES) -> dict[str, Any]:
    """-> {"official_state", "inputs", "outputs", "provenance"}: the official weights rebuilt
    (digests checked), the inputs materialised, the outputs as recorded."""
    payload = torch.load(directory / f"{name}.pt", map_location="cpu", weights_only=True)
    seed = payload["weights"]["seed"]
    state = {}
    for k, meta in payload["weights"]["tensors"].items():
        t = seeded_tensor(seed, k, meta["shape"], getattr(torch, meta["dtype"]))
        if digest(t) != meta["sha256"]:
            raise AssertionError(f"official weight {k} does not rebuild to its recorded digest: regenerate the fixture")
        state[k] = t
    return {"official_state": state, "inputs": _materialise(payload["inputs"]), "outputs": payload["outputs"],
            "provenance": payload["provenance"]}


def assert_close(name: str, ours: torch.Tensor, theirs: torch.Tensor, atol: float = 1e-5) -> None:
    """fgr2r's ``ours`` equals the official ``theirs`` within ``atol`` (-inf where theirs is -inf),
    with a message naming the output and the largest difference."""
    ours, theirs = ours.detach().float().cpu(), theirs.detach().float().cpu()
    assert ours.shape == theirs.shape, f"{name}: shape {tuple(ours.shape)} here, {tuple(theirs.shape)} officially"
    inf = torch.isinf(theirs)
    assert torch.equal(torch.isinf(ours), inf), f"{name}: -inf (masked) at other positions than officially"
    diff = (ours[~inf] - theirs[~inf]).abs()
    worst = float(diff.max()) if diff.numel() else 0.0
    assert worst <= atol, f"{name}: differs from the official output by up to {worst:.3g} (> {atol:g})"
