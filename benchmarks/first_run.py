"""The README's first command as a new user runs it: wall time, cores used, threads chosen.

Runs ``python -m fgr2r.train agent=selfmonitor subinstr=true`` in a subprocess, as right after
the install: an empty cache (``FGR2R_CACHE``), no data (``FGR2R_DATA`` an empty folder, so the
synthetic world is generated first), the run folder in a temporary directory. ``--install``
first runs ``pip install -e .`` of this checkout (a quick reinstall) immediately before, so that
the install's own CPU load is just behind the command, as it is for a new user. Figures: the
wall time, the command's CPU time (user + system, children included) over the wall time (cores
used on average), the ``threads`` the command chose (its run's ``config.yaml``), and its last
evaluation's val_unseen SR and nDTW.

    python benchmarks/first_run.py [--install] [--extra key=value ...]
"""

from __future__ import annotations

import argparse
import json
import os
import re
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import REPO, emit  # noqa: E402

COMMAND = [sys.executable, "-m", "fgr2r.train", "agent=selfmonitor", "subinstr=true"]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--install", action="store_true", help="pip install -e . just before the command")
    parser.add_argument("--extra", nargs="*", default=[], help="more key=value overrides")
    args = parser.parse_args()
    if args.install:
        subprocess.run([sys.executable, "-m", "pip", "install", "-q", "--no-deps", "-e", str(REPO)], check=True)
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        (tmp / "no_data").mkdir()
        env = {**os.environ, "FGR2R_CACHE": str(tmp / "cache"), "FGR2R_DATA": str(tmp / "no_data")}
        load = os.getloadavg()[0]
        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        start = time.perf_counter()
        done = subprocess.run([*COMMAND, f"run_dir={tmp / 'run'}", *args.extra], env=env, cwd=tmp,
                              capture_output=True, text=True)
        wall = time.perf_counter() - start
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
        config = tmp / "run" / "config.yaml"
        chosen = re.search(r"^threads: (\d+)", config.read_text(), re.M) if config.is_file() else None
        evals = sorted((tmp / "run" / "eval").glob("iter*/metrics_val_unseen.json"))
        last = json.loads(evals[-1].read_text()) if evals else {}
    output = done.stdout + done.stderr
    if done.returncode != 0:
        sys.stderr.write(output[-4000:])
        raise SystemExit(f"the command failed with exit code {done.returncode}")
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    emit({"benchmark": "first_run", "command": " ".join(COMMAND[1:] + args.extra), "after_install": args.install,
          "wall_s": round(wall, 1), "cpu_s": round(cpu, 1), "cores_used": round(cpu / wall, 2),
          "threads_warning": "machine is busy" in output, "threads": int(chosen.group(1)) if chosen else None,
          "load_average_1min_before": round(load, 2), "usable_cores": len(os.sched_getaffinity(0)),
          "val_unseen_sr": last.get("sr"), "val_unseen_ndtw": last.get("ndtw"), "evaluated_at": evals[-1].parent.name if evals else None})


if __name__ == "__main__":
    main()
