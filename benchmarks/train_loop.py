"""The real training loop's rate beside the step benchmark's, in one run on one machine.

One configuration of ``benchmarks/train_step.py`` (default Self-Monitoring with the module,
batch 64, real data): first the benchmark (median of N timed updates after W warm-up ones),
then ``fgr2r.train.train`` itself for L updates, logging every K (``perf/iters_per_s`` in the
run's ``metrics.jsonl``, cumulative since the loop started, its first updates included) and
ending with its evaluation on the first E val_unseen episodes (after the last logged rate).
Reported: both rates, the loop's steady rate between its first and last log lines (t_i = i /
rate_i), and steady / benchmark: below 1 by more than the run-to-run spread, the loop's own work
(callbacks, logging, progress bar) has grown.

    python benchmarks/train_loop.py [--device cpu|cuda] [--agent selfmonitor] [--subinstr true]
        [--iterations 10] [--warmup 3] [--loop 30] [--log-every 10] [--eval-episodes 1] [--batch 64] [--threads 2]
        [--data-dir DIR] [--train-subinstr FILE] [--max-train-episodes N]
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import emit, real_data_root
from train_step import measure, overrides

from fgr2r.run.config import compose
from fgr2r.train.trainer import train


def loop_rates(metrics_file: Path) -> tuple[float, float]:
    """(the last logged ``perf/iters_per_s``, the rate between the first and the last log line)."""
    rows = [json.loads(line) for line in metrics_file.read_text().splitlines() if "perf/iters_per_s" in line]
    if len(rows) < 2:
        raise ValueError(f"{metrics_file}: fewer than two logged rates; run more updates than --log-every")
    first, last = rows[0], rows[-1]
    t_first = first["iteration"] / first["perf/iters_per_s"]
    t_last = last["iteration"] / last["perf/iters_per_s"]
    return last["perf/iters_per_s"], (last["iteration"] - first["iteration"]) / (t_last - t_first)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--agent", default="selfmonitor")
    parser.add_argument("--subinstr", choices=("true", "false"), default="true")
    parser.add_argument("--iterations", type=int, default=10, help="timed benchmark updates")
    parser.add_argument("--warmup", type=int, default=3)
    parser.add_argument("--loop", type=int, default=30, help="updates of the real loop")
    parser.add_argument("--log-every", type=int, default=10)
    parser.add_argument("--eval-episodes", type=int, default=1,
                        help="val_unseen episodes the loop evaluates at its end")
    parser.add_argument("--batch", type=int, default=64)
    parser.add_argument("--threads", type=int, default=None, help="default: 2 on CPU, torch's on CUDA")
    parser.add_argument("--data-dir", default=None)
    parser.add_argument("--train-subinstr", default=None)
    parser.add_argument("--max-train-episodes", type=int, default=None, help="a quick trial (not for figures)")
    parser.add_argument("--work-dir", default="/tmp/fgr2r_bench_loop")
    args = parser.parse_args(argv)
    if args.threads is None and torch.device(args.device).type == "cpu":
        args.threads = 2
    if args.threads is not None:
        torch.set_num_threads(args.threads)
    root = real_data_root(args.data_dir)
    subinstr = args.subinstr == "true"
    bench = measure(root, args.agent, subinstr, args.iterations, args.warmup, args.batch, args.threads,
                    f"{args.work_dir}/bench", args.device, args.train_subinstr, args.max_train_episodes)
    run_dir = Path(args.work_dir) / "loop"
    shutil.rmtree(run_dir, ignore_errors=True)  # a fresh run, not a resumed one
    over = overrides(root, args.agent, subinstr, args.batch, args.threads, args.work_dir, args.device,
                     args.train_subinstr, args.max_train_episodes)
    over = [o for o in over if not o.startswith(("run_dir=", "data.max_eval_episodes="))] + [
        f"run_dir={run_dir}", f"iterations={args.loop}", f"log_every={args.log_every}", f"eval_every={args.loop}",
        f"data.max_eval_episodes={args.eval_episodes}"]
    start = time.perf_counter()
    summary = train(compose(over), log=lambda *a: None)
    wall = time.perf_counter() - start
    logged, steady = loop_rates(run_dir / "metrics.jsonl")
    print(f"{args.agent} subinstr={args.subinstr} on {args.device}: benchmark {bench['it_per_s']:.3f} it/s; "
          f"real loop {logged:.3f} it/s logged (cumulative), {steady:.3f} it/s steady; "
          f"steady / benchmark {steady / bench['it_per_s']:.3f}; loop wall {wall:.1f} s for {args.loop} updates")
    emit({"agent": args.agent, "subinstr": subinstr, "device": args.device, "batch": args.batch,
          "benchmark_it_per_s": round(bench["it_per_s"], 3), "loop_logged_it_per_s": round(logged, 3),
          "loop_steady_it_per_s": round(steady, 3), "steady_over_benchmark": round(steady / bench["it_per_s"], 3),
          "loop_updates": args.loop, "loop_wall_s": round(wall, 1), "threads": torch.get_num_threads(),
          "eval_episodes": args.eval_episodes, "final_val_unseen": summary["final"].get("val_unseen"),
          "torch": torch.__version__})
    return 0


if __name__ == "__main__":
    sys.exit(main())
