"""Training iterations per second: batch 64, real R2R train, object features, 2 CPU threads.

For each backbone with and without the sub-instruction module (train sub-instructions and
sub-paths from the chunker and aligner when FGR2R_train.json is absent), the official model
sizes, the official recipe (student forcing; EnvDrop: a teacher-forced imitation pass and a sampled
A2C pass on two batches of 64 per update), 3 warm-up and N timed updates. Target: >= 5 it/s
for Self-Monitoring with the module.

Beside each rate: the floating-point work of one more update, counted by torch's
``FlopCounterMode`` (matrix products, forward and backward), and the rate that work would allow
at the machine's matrix-product peak, measured in the same run on a large square product with
the same threads, before and after the updates, the better of the two (an upper bound no
implementation of these model sizes can pass).

    python benchmarks/train_step.py [--iterations 20] [--threads 2] [--data-dir DIR] [--agents A ...]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import torch
from torch.utils.flop_counter import FlopCounterMode

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import emit, real_data_root  # noqa: E402

from fgr2r.train.config import compose, derive  # noqa: E402
from fgr2r.train.trainer import Trainer  # noqa: E402


def measure(root, agent, subinstr, iterations, threads, work):
    cfg = derive(compose([f"agent={agent}", f"subinstr={str(subinstr).lower()}", f"data.root={root}",
                          "data.source=real", "batch_size=64", f"threads={threads}", "progress=false",
                          "tensorboard=false", f"run_dir={work}/{agent}-{subinstr}", "eval_splits=[val_unseen]",
                          "data.max_eval_episodes=1"]), log=lambda *a: None)
    trainer = Trainer(cfg, log=lambda *a: None)
    for _ in range(3):
        trainer.train_step()
    times = []
    for _ in range(iterations):
        t = time.perf_counter()
        trainer.train_step()
        times.append(time.perf_counter() - t)
    counter = FlopCounterMode(display=False)
    with counter:
        trainer.train_step()
    return 1.0 / float(np.median(times)), counter.get_total_flops()


def matmul_peak_flops(n: int = 2048, repeats: int = 10) -> float:
    """Best FLOP/s of an (n, n) @ (n, n) float32 product on this machine."""
    a, b = torch.randn(n, n), torch.randn(n, n)
    a @ b
    best = float("inf")
    for _ in range(repeats):
        t = time.perf_counter()
        a @ b
        best = min(best, time.perf_counter() - t)
    return 2 * n**3 / best


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--iterations", type=int, default=20)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--data-dir", default=None)
    parser.add_argument("--work-dir", default="/tmp/fgr2r_bench_train")
    parser.add_argument("--agents", nargs="+", default=["selfmonitor", "seq2seq", "speaker_follower", "envdrop"])
    args = parser.parse_args()
    root = real_data_root(args.data_dir)
    torch.set_num_threads(args.threads)
    peak = matmul_peak_flops()
    print(f"matrix-product peak: {peak / 1e9:.0f} GFLOP/s ({args.threads} threads)")
    figures = {"matmul_peak_gflop_per_s": round(peak / 1e9, 1)}
    for agent in args.agents:
        for subinstr in (False, True):
            rate, flops = measure(root, agent, subinstr, args.iterations, args.threads, args.work_dir)
            name = f"{agent}_subinstr_{str(subinstr).lower()}"
            figures[f"{name}_it_per_s"] = round(rate, 3)
            figures[f"{name}_gflop_per_update"] = round(flops / 1e9, 2)
            figures[f"{name}_it_per_s_at_matmul_peak"] = round(peak / flops, 2)
            print(f"{agent:12s} subinstr={str(subinstr).lower():5s} {rate:6.2f} it/s (median of {args.iterations}); "
                  f"{flops / 1e9:6.1f} GFLOP per update, at most {peak / flops:5.2f} it/s at the peak")
    # the peak again at the end, and the better of the two: a busy host can slow one measurement
    peak = max(peak, matmul_peak_flops())
    figures["matmul_peak_gflop_per_s"] = round(peak / 1e9, 1)
    for key in [k for k in figures if k.endswith("_gflop_per_update")]:
        figures[key.replace("_gflop_per_update", "_it_per_s_at_matmul_peak")] = round(peak / (figures[key] * 1e9), 2)
    emit({**figures, "batch": 64, "threads": args.threads, "torch": torch.__version__,
          "target_selfmonitor_subinstr_it_per_s": 5})


if __name__ == "__main__":
    main()
