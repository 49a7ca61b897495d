"""Host syncs and host <-> device bytes per training update, counted on CPU.

The configuration of ``benchmarks/train_step.py`` (batch 64, real R2R train, object features,
official sizes and recipes) with the device emulated as ``cpu:0`` under
:class:`fgr2r.transfers.TrafficCounter`: after W warm-up updates (so that the optimiser state
exists), N updates are counted. Per update: the host syncs a GPU would make (reading device
values, outputs sized by device values, blocking copies to the device), each with the library
line that makes it; the copies to the device and their bytes; the bytes read back; the torch
calls on device tensors (about the forward's kernel launches). These depend on the batch and the
episodes, not on the machine, so the GPU run only confirms them.

    python benchmarks/host_syncs.py [--iterations 2] [--warmup 1] [--batch 64] [--agents A ...]
        [--data-dir DIR] [--train-subinstr FILE] [--sites 12]
"""

from __future__ import annotations

import argparse
import shutil
import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import emit, real_data_root
from train_step import overrides

from fgr2r.run.config import compose, derive
from fgr2r.train.trainer import Trainer
from fgr2r.transfers import EMULATED_DEVICE, TrafficCounter


def device_tensors(trainer: Trainer) -> list[torch.Tensor]:
    """What lives on the device before an update: weights, buffers, optimiser state, the feature table."""
    tensors = list(trainer.exp.agent.state_dict(keep_vars=True).values())
    tensors += [p for p in trainer.exp.agent.parameters()]
    for state in trainer.optimizer.state.values():
        tensors += [v for v in state.values() if isinstance(v, torch.Tensor)]
    tensors += [v for v in vars(trainer.exp.features).values() if isinstance(v, torch.Tensor)]
    return tensors


def count(root, agent: str, subinstr: bool, iterations: int, warmup: int, batch: int, work: str,
          train_subinstr: str | None) -> dict:
    # each count is a fresh run: a folder a previous count wrote is another run's
    shutil.rmtree(Path(work) / f"{agent}-{subinstr}", ignore_errors=True)
    cfg = derive(compose(overrides(root, agent, subinstr, batch, 2, work, str(EMULATED_DEVICE), train_subinstr)),
                 log=lambda *a: None)
    trainer = Trainer(cfg, log=lambda *a: None)
    for _ in range(warmup):
        trainer.train_step()
    with TrafficCounter(device_tensors(trainer)) as counter:
        for _ in range(iterations):
            trainer.train_step()
    return counter.traffic.per(iterations)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--iterations", type=int, default=2)
    parser.add_argument("--warmup", type=int, default=1)
    parser.add_argument("--batch", type=int, default=64)
    parser.add_argument("--data-dir", default=None)
    parser.add_argument("--train-subinstr", default=None)
    parser.add_argument("--work-dir", default="/tmp/fgr2r_bench_syncs")
    parser.add_argument("--agents", nargs="+", default=["selfmonitor", "seq2seq", "speaker_follower", "envdrop"])
    parser.add_argument("--sites", type=int, default=12, help="sync sites listed per configuration")
    args = parser.parse_args(argv)
    torch.set_num_threads(2)
    root = real_data_root(args.data_dir)
    figures: dict = {}
    for agent in args.agents:
        for subinstr in (False, True):
            t = count(root, agent, subinstr, args.iterations, args.warmup, args.batch, args.work_dir,
                      args.train_subinstr)
            name = f"{agent}_subinstr_{str(subinstr).lower()}"
            figures[name] = {"syncs_per_update": t["syncs"], "syncs_by_kind": t["syncs_by_kind"],
                             "h2d_copies": t["h2d_copies"], "h2d_blocking": t["h2d_blocking"],
                             "h2d_kib": round(t["h2d_bytes"] / 1024, 1), "d2h_kib": round(t["d2h_bytes"] / 1024, 2),
                             "device_ops": t["device_ops"], "errors": t["errors"],
                             "sites": dict(list(t["sync_sites"].items())[: args.sites])}
            print(f"{agent:16s} subinstr={str(subinstr).lower():5s} {t['syncs']:6.1f} syncs/update "
                  f"({t['h2d_blocking']:.1f} blocking copies), {t['h2d_copies']:.1f} copies to the device "
                  f"{t['h2d_bytes'] / 1024:8.1f} KiB, back {t['d2h_bytes'] / 1024:6.2f} KiB, "
                  f"{t['device_ops']:.0f} device calls", flush=True)
            for site, n in list(t["sync_sites"].items())[: args.sites]:
                print(f"    {n:5.1f}  {site}")
    emit({**figures, "batch": args.batch, "updates_counted": args.iterations, "torch": torch.__version__})
    return 0


if __name__ == "__main__":
    sys.exit(main())
