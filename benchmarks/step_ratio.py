"""Seconds per training update of this checkout against another one, side by side.

Each measurement is a fresh process with ``PYTHONPATH`` at one checkout: the README's first
command's configuration (the synthetic world, batch 32; with ``--data-dir`` real R2R, batch 64),
``--warmup`` updates, then ``--updates`` timed ones; the two checkouts alternate ``--repeats``
times, so that a change in the machine's load reaches both. Figures per agent and checkout: the
median over the repeats of each process's median wall seconds and CPU seconds (user + system of
the process, all its threads) per update, and the ratio baseline / this checkout. On a shared
machine the CPU seconds are the steadier figure; the wall seconds are what a user waits.

    git -C . archive fb89c12 | tar -x -C /tmp/base      # the other checkout, e.g. an older commit
    python benchmarks/step_ratio.py --baseline /tmp/base [--agents selfmonitor envdrop]
        [--repeats 3] [--updates 6] [--warmup 2] [--threads 1] [--data-dir DIR]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import REPO, emit

WORKER = r"""
import json, os, statistics, sys, time
import torch
try:  # the run layer; a checkout from before it kept the config under train
    from fgr2r.run.config import compose, derive
except ImportError:
    from fgr2r.train.config import compose, derive
from fgr2r.train.trainer import Trainer
agent, threads, warmup, updates, run_dir, data = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), int(sys.argv[4]), sys.argv[5], sys.argv[6]
over = [f"agent={agent}", "subinstr=true", "progress=false", "tensorboard=false", f"threads={threads}", f"run_dir={run_dir}"]
if data:
    over += [f"data.root={data}", "data.source=real", "batch_size=64", "eval_splits=[val_unseen]", "data.max_eval_episodes=1"]
trainer = Trainer(derive(compose(over), log=lambda *a: None), log=lambda *a: None)
for _ in range(warmup):
    trainer.train_step()
wall, cpu = [], []
for _ in range(updates):
    t, c = time.perf_counter(), time.process_time()
    trainer.train_step()
    wall.append(time.perf_counter() - t)
    cpu.append(time.process_time() - c)
trainer.close()
print(json.dumps({"wall_s": statistics.median(wall), "cpu_s": statistics.median(cpu)}))
"""


def measure(checkout: Path, agent: str, args, env: dict) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        done = subprocess.run([sys.executable, "-c", WORKER, agent, str(args.threads), str(args.warmup),
                               str(args.updates), str(Path(tmp) / "run"), args.data_dir or ""],
                              env={**env, "PYTHONPATH": str(checkout)}, cwd=tmp, capture_output=True, text=True,
                              check=False)
    if done.returncode != 0:
        sys.stderr.write(done.stderr[-3000:])
        raise SystemExit(f"{checkout}: the step failed (exit code {done.returncode})")
    return json.loads(done.stdout.strip().splitlines()[-1])


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--baseline", required=True, help="the other checkout (a folder holding fgr2r/)")
    parser.add_argument("--agents", nargs="+", default=["selfmonitor", "envdrop"])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--updates", type=int, default=6)
    parser.add_argument("--warmup", type=int, default=2)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--data-dir", default=None, help="real R2R (batch 64) instead of the synthetic world")
    args = parser.parse_args(argv)
    baseline = Path(args.baseline).resolve()
    if not (baseline / "fgr2r").is_dir():
        raise SystemExit(f"{baseline}: no fgr2r/ folder (--baseline)")
    with tempfile.TemporaryDirectory() as tmp:
        env = dict(os.environ)
        if not args.data_dir:  # the first command's world, generated once into this run's cache
            env.update(FGR2R_CACHE=str(Path(tmp) / "cache"), FGR2R_DATA=str(Path(tmp) / "no_data"))
        figures: dict = {}
        for agent in args.agents:
            runs: dict[str, list[dict]] = {"baseline": [], "this": []}
            for _ in range(args.repeats):
                for name, checkout in (("baseline", baseline), ("this", REPO)):
                    runs[name].append(measure(checkout, agent, args, env))
            for key in ("wall_s", "cpu_s"):
                base = statistics.median(r[key] for r in runs["baseline"])
                this = statistics.median(r[key] for r in runs["this"])
                figures[f"{agent}_{key}_baseline"] = round(base, 3)
                figures[f"{agent}_{key}_this"] = round(this, 3)
                figures[f"{agent}_{key}_ratio"] = round(base / this, 3)
            print(f"{agent:12s} wall {figures[f'{agent}_wall_s_baseline']:.3f} -> {figures[f'{agent}_wall_s_this']:.3f} s"
                  f" ({figures[f'{agent}_wall_s_ratio']:.2f}x), cpu {figures[f'{agent}_cpu_s_baseline']:.3f} -> "
                  f"{figures[f'{agent}_cpu_s_this']:.3f} s ({figures[f'{agent}_cpu_s_ratio']:.2f}x)", flush=True)
    emit({"benchmark": "step_ratio", "baseline": str(baseline), "threads": args.threads, "updates": args.updates,
          "repeats": args.repeats, "data": args.data_dir or "synthetic", "load_average_1min": round(os.getloadavg()[0], 2),
          **figures})
    return 0


if __name__ == "__main__":
    sys.exit(main())
