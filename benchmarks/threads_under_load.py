"""Seconds per training update with every core against one thread, beside busy processes.

The README's first command's model (Self-Monitoring with the module, the synthetic world's batch
of 32, the official sizes) with ``--busy N`` processes that spin on the CPU beside it (0: only
what else runs on the machine). Thread counts alternate in blocks of ``--block`` updates, so a
change of load during the run falls on both alike; the figure per count is the median over its
updates. Also the count the default (``threads=null``, :func:`fgr2r.perf.choose_threads`) picks
here at the start.

    python benchmarks/threads_under_load.py [--busy 1] [--blocks 4] [--block 5]
"""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import emit  # noqa: E402

from fgr2r.perf import choose_threads, usable_cores  # noqa: E402
from fgr2r.run.config import compose, derive  # noqa: E402
from fgr2r.train.trainer import Trainer  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--busy", type=int, default=1, help="spinning processes started beside the training")
    parser.add_argument("--blocks", type=int, default=4, help="blocks per thread count")
    parser.add_argument("--block", type=int, default=5, help="updates per block")
    args = parser.parse_args()
    cores = usable_cores()
    signal.signal(signal.SIGTERM, lambda *a: sys.exit(143))  # a kill still stops the spinners (finally)
    spinners = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(args.busy)]
    try:
        time.sleep(2.0)
        default = choose_threads(lambda *a: None)
        with tempfile.TemporaryDirectory() as work:
            cfg = derive(compose(["agent=selfmonitor", "subinstr=true", "data.source=synthetic", "progress=false",
                                  "tensorboard=false", f"threads={cores}", f"run_dir={work}/run",
                                  "data.max_eval_episodes=1"]), log=lambda *a: None)
            trainer = Trainer(cfg, log=lambda *a: None)
            for _ in range(2):
                trainer.train_step()
            times: dict[int, list[float]] = {cores: [], 1: []}
            for _ in range(args.blocks):
                for threads in times:
                    torch.set_num_threads(threads)
                    for _ in range(args.block):
                        t = time.perf_counter()
                        trainer.train_step()
                        times[threads].append(time.perf_counter() - t)
            trainer._lock.release()
    finally:
        for p in spinners:
            p.kill()
            p.wait()
    median = {t: float(np.median(v)) for t, v in times.items()}
    for t, v in median.items():
        print(f"threads={t}: {v:.3f} s/update (median of {len(times[t])})")
    emit({f"s_per_update_threads_{t}": round(v, 4) for t, v in median.items()} |
         {"slowdown_all_cores_vs_1": round(median[cores] / median[1], 2), "busy_processes": args.busy,
          "default_threads_here": default, "load_average_1min_at_end": round(os.getloadavg()[0], 2),
          "batch": int(cfg.batch_size)})


if __name__ == "__main__":
    main()
