"""Training iterations per second: batch 64, real R2R train, object features, on CPU or CUDA.

For each backbone with and without the sub-instruction module (train sub-instructions and
sub-paths from the chunker and aligner when FGR2R_train.json is absent, or the file given with
``--train-subinstr``), the official model sizes, the official recipe (student forcing; EnvDrop:
a teacher-forced imitation pass and a sampled A2C pass on two batches per update), W warm-up and
N timed updates. Target: >= 5 it/s for Self-Monitoring with the module on the 2-core CPU;
about 17 it/s on one H100 (60,000 updates in an hour).

Beside each rate:
- the floating-point work of one more update, counted by torch's ``FlopCounterMode`` (matrix
  products, forward and backward), and the rate that work would allow at the device's
  matrix-product peak, measured in the same run (a large square float32 product, before and
  after the updates, the better of the two: an upper bound no implementation can pass);
- where an update's wall time goes: the shares spent in the simulator (``reset_arrays`` and
  ``step``, on the host) and in the feature table's lookups (the gather into model inputs), the
  rest being the model (forward, backward, optimiser, and on a GPU waiting for it); on CUDA each
  timed update ends with a ``torch.cuda.synchronize()``;
- on CUDA the peak GPU memory allocated during the timed updates (MiB).

    python benchmarks/train_step.py [--device cpu|cuda] [--iterations 20] [--warmup 3] [--batch 64]
        [--threads 2] [--data-dir DIR] [--train-subinstr FILE] [--agents A ...] [--subinstr both|true|false]
        [--max-train-episodes N] [--check]

``--check`` only validates the arguments, the data and the device, then prints them (the dry run
of ``scripts/gpu_check.sh``).
"""

from __future__ import annotations

import argparse
import shutil
import sys
import time
from pathlib import Path

import numpy as np
import torch
from torch.utils.flop_counter import FlopCounterMode

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import emit, real_data_root  # noqa: E402

from fgr2r.agents.registry import known_backbones  # noqa: E402
from fgr2r.run.config import compose, derive  # noqa: E402
from fgr2r.train.trainer import Trainer  # noqa: E402

SIMULATOR_CALLS = ("reset_arrays", "step")
GATHER_CALLS = ("views_with_angles", "panorama_with_angles", "views", "panorama")


class Stopwatch:
    """Host wall time spent inside some methods of some objects (wrapped on the instances)."""

    def __init__(self):
        self.seconds: dict[str, float] = {}

    def wrap(self, obj, names, label: str) -> None:
        self.seconds.setdefault(label, 0.0)
        for name in names:
            method = getattr(obj, name, None)
            if method is None:
                continue

            def timed(*args, _method=method, **kwargs):
                start = time.perf_counter()
                try:
                    return _method(*args, **kwargs)
                finally:
                    self.seconds[label] += time.perf_counter() - start

            setattr(obj, name, timed)

    def reset(self) -> None:
        self.seconds = dict.fromkeys(self.seconds, 0.0)


def overrides(root, agent: str, subinstr: bool, batch: int, threads, work, device: str,
              train_subinstr: str | None, max_train_episodes: int | None = None) -> list[str]:
    """The benchmark's configuration of one backbone (also what ``--check`` composes)."""
    over = [f"agent={agent}", f"subinstr={str(subinstr).lower()}", f"data.root={root}", "data.source=real",
            f"batch_size={batch}", f"device={device}", "progress=false", "tensorboard=false",
            f"run_dir={work}/{agent}-{subinstr}", "eval_splits=[val_unseen]", "data.max_eval_episodes=1"]
    if threads is not None:
        over.append(f"threads={threads}")
    if subinstr and train_subinstr:
        over.append(f"data.train_subinstr={train_subinstr}")
    if max_train_episodes:
        over.append(f"data.max_train_episodes={max_train_episodes}")
    return over


def synchronize(device: str) -> None:
    if torch.device(device).type == "cuda":
        torch.cuda.synchronize()


def measure(root, agent, subinstr, iterations, warmup, batch, threads, work, device, train_subinstr,
            max_train_episodes=None) -> dict:
    # each measurement is a fresh run: a folder a previous measurement wrote is another run's
    shutil.rmtree(Path(work) / f"{agent}-{subinstr}", ignore_errors=True)
    cfg = derive(compose(overrides(root, agent, subinstr, batch, threads, work, device, train_subinstr,
                                   max_train_episodes)), log=lambda *a: None)
    trainer = Trainer(cfg, log=lambda *a: None)
    watch = Stopwatch()
    watch.wrap(trainer.env, SIMULATOR_CALLS, "simulator")
    watch.wrap(trainer.exp.features, GATHER_CALLS, "gather")
    cuda = torch.device(device).type == "cuda"
    for _ in range(warmup):
        trainer.train_step()
    synchronize(device)
    if cuda:
        torch.cuda.reset_peak_memory_stats()
    watch.reset()
    times = []
    for _ in range(iterations):
        t = time.perf_counter()
        trainer.train_step()
        synchronize(device)
        times.append(time.perf_counter() - t)
    total = sum(times)
    figures = {"it_per_s": 1.0 / float(np.median(times)),
               "simulator_share": watch.seconds["simulator"] / total, "gather_share": watch.seconds["gather"] / total}
    figures["model_share"] = 1.0 - figures["simulator_share"] - figures["gather_share"]
    if cuda:
        figures["gpu_memory_mib"] = torch.cuda.max_memory_allocated() / 2**20
    counter = FlopCounterMode(display=False)
    with counter:
        trainer.train_step()
    figures["flops"] = counter.get_total_flops()
    return figures


def matmul_peak_flops(device: str = "cpu", repeats: int = 10, n: int | None = None) -> float:
    """Best FLOP/s of an (n, n) @ (n, n) float32 product on ``device`` (default n = 2048 on CPU,
    8192 on CUDA)."""
    n = n or (8192 if torch.device(device).type == "cuda" else 2048)
    a, b = torch.randn(n, n, device=device), torch.randn(n, n, device=device)
    a @ b
    synchronize(device)
    best = float("inf")
    for _ in range(repeats):
        t = time.perf_counter()
        a @ b
        synchronize(device)
        best = min(best, time.perf_counter() - t)
    return 2 * n**3 / best


def parse_args(argv=None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--device", default="cpu", help="cpu, cuda or cuda:N")
    parser.add_argument("--iterations", type=int, default=20)
    parser.add_argument("--warmup", type=int, default=3)
    parser.add_argument("--batch", type=int, default=64)
    parser.add_argument("--threads", type=int, default=None,
                        help="torch CPU threads (default: 2 on CPU, torch's on CUDA)")
    parser.add_argument("--data-dir", default=None)
    parser.add_argument("--train-subinstr", default=None,
                        help="an FGR2R-format train file for the module (default: data.train_subinstr=auto)")
    parser.add_argument("--max-train-episodes", type=int, default=None,
                        help="keep the first N training episodes (a quick trial; the figures need the full split)")
    parser.add_argument("--work-dir", default="/tmp/fgr2r_bench_train")
    parser.add_argument("--agents", nargs="+", default=["selfmonitor", "seq2seq", "speaker_follower", "envdrop"])
    parser.add_argument("--subinstr", choices=("both", "true", "false"), default="both")
    parser.add_argument("--check", action="store_true", help="validate arguments, data and device, then exit")
    parser.add_argument("--matmul-size", type=int, default=None,
                        help="n of the (n, n) product that measures the peak (default 2048 CPU, 8192 CUDA; "
                             "smaller only for a quick trial)")
    args = parser.parse_args(argv)
    if args.threads is None and torch.device(args.device).type == "cpu":
        args.threads = 2
    return args


def check(args, root: Path) -> list[str]:
    """What would stop a run with these arguments (empty: none)."""
    problems = [f"unknown agent '{a}'; known: {', '.join(known_backbones())}" for a in args.agents
                if a not in known_backbones()]
    for sub in ("connectivity", "R2R", "objects"):
        if not (root / sub).is_dir():
            problems.append(f"{root / sub}: missing (the real data root)")
    if args.train_subinstr and not Path(args.train_subinstr).is_file():
        problems.append(f"{args.train_subinstr}: no such file (--train-subinstr)")
    device = torch.device(args.device)
    if device.type == "cuda" and not torch.cuda.is_available():
        problems.append(f"--device {args.device}: no CUDA device here (accepted; the run needs one)")
    if min(args.iterations, args.batch) < 1 or args.warmup < 0:
        problems.append("--iterations and --batch must be >= 1, --warmup >= 0")
    if args.matmul_size is not None and args.matmul_size < 1:
        problems.append("--matmul-size must be >= 1")
    return problems


def main(argv=None) -> int:
    args = parse_args(argv)
    root = real_data_root(args.data_dir)
    subinstr_values = {"both": (False, True), "true": (True,), "false": (False,)}[args.subinstr]
    if args.check:
        problems = check(args, root)
        fatal = [p for p in problems if "accepted" not in p]
        for agent in args.agents if not fatal else ():
            for subinstr in subinstr_values:  # the exact configuration composes and derives
                derive(compose(overrides(root, agent, subinstr, args.batch, args.threads, args.work_dir, "cpu",
                                         args.train_subinstr, args.max_train_episodes)), log=lambda *a: None)
        emit({"check": "failed" if fatal else "ok", "problems": problems, "device": args.device,
              "agents": args.agents, "subinstr": args.subinstr})
        return 2 if fatal else 0
    if args.threads is not None:
        torch.set_num_threads(args.threads)
    peak = matmul_peak_flops(args.device, n=args.matmul_size)
    print(f"matrix-product peak: {peak / 1e9:.0f} GFLOP/s ({args.device}, {torch.get_num_threads()} CPU threads)")
    figures: dict = {"matmul_peak_gflop_per_s": round(peak / 1e9, 1)}
    for agent in args.agents:
        for subinstr in subinstr_values:
            m = measure(root, agent, subinstr, args.iterations, args.warmup, args.batch, args.threads,
                        args.work_dir, args.device, args.train_subinstr, args.max_train_episodes)
            name = f"{agent}_subinstr_{str(subinstr).lower()}"
            figures[f"{name}_it_per_s"] = round(m["it_per_s"], 3)
            figures[f"{name}_gflop_per_update"] = round(m["flops"] / 1e9, 2)
            figures[f"{name}_it_per_s_at_matmul_peak"] = round(peak / m["flops"], 2)
            for share in ("simulator_share", "gather_share", "model_share"):
                figures[f"{name}_{share}"] = round(m[share], 3)
            memory = ""
            if "gpu_memory_mib" in m:
                figures[f"{name}_gpu_memory_mib"] = round(m["gpu_memory_mib"], 1)
                memory = f", {m['gpu_memory_mib']:.0f} MiB GPU memory"
            print(f"{agent:16s} subinstr={str(subinstr).lower():5s} {m['it_per_s']:6.2f} it/s (median of "
                  f"{args.iterations}); simulator {m['simulator_share']:.0%}, gather {m['gather_share']:.0%}, "
                  f"model {m['model_share']:.0%}; {m['flops'] / 1e9:6.1f} GFLOP per update, at most "
                  f"{peak / m['flops']:5.2f} it/s at the peak{memory}", flush=True)
    # the peak again at the end, and the better of the two: a busy host can slow one measurement
    peak = max(peak, matmul_peak_flops(args.device, n=args.matmul_size))
    figures["matmul_peak_gflop_per_s"] = round(peak / 1e9, 1)
    for key in [k for k in figures if k.endswith("_gflop_per_update")]:
        figures[key.replace("_gflop_per_update", "_it_per_s_at_matmul_peak")] = round(peak / (figures[key] * 1e9), 2)
    cuda = torch.device(args.device).type == "cuda"
    device_name = torch.cuda.get_device_name(torch.device(args.device)) if cuda else "cpu"
    emit({**figures, "batch": args.batch, "threads": torch.get_num_threads(), "device": args.device,
          "device_name": device_name, "torch": torch.__version__, "target_selfmonitor_subinstr_it_per_s":
          5 if device_name == "cpu" else 17})
    return 0


if __name__ == "__main__":
    sys.exit(main())
