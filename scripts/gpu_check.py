"""The prepared device check: everything a GPU machine should confirm, as one command.

    python scripts/gpu_check.py prepare            # here, once: data/, the generated train file, wheels
    python scripts/gpu_check.py run OUT            # on the GPU machine (scripts/gpu_check.sh OUT)
    python scripts/gpu_check.py run OUT --dry-run  # on CPU: every step checked, tiny sizes

The GPU machine sees only a copy of the checkout and the paths carried with it, and reaches no
network, so ``prepare`` puts into ignored folders of the checkout what the run needs:

- ``data/{connectivity,R2R,FGR2R,objects}``: the real data (38 MB), copied from ``$FGR2R_DATA``
  (default ``../shared/data``);
- ``data/generated/FGR2R_train_generated.json``: train sub-instructions and sub-paths from the
  chunker and aligner (7 MB; the GPU machine has no spaCy to make it);
- ``build/gpu_wheels/``: wheels of the pure-Python packages the library needs that the GPU image
  lacks (hydra-core, omegaconf, antlr4-python3-runtime), installed there offline only if missing.

Carry exactly (the device tool's ``carry``): ``data/connectivity``, ``data/R2R``, ``data/FGR2R``,
``data/objects``, ``data/generated``, ``build/gpu_wheels``.

``run OUT`` writes into OUT (at most 8 files): ``summary.json`` (every step: status, seconds,
exit code, figures; rewritten after each step, so a killed run keeps what it did),
``environment.txt``, ``pytest_cuda.log``, ``train_step.log``, ``train_loop.log`` and
``loop_metrics.jsonl``. Steps and their time budgets (seconds; a step past its budget is killed
and recorded as ``timeout``; the whole stays under 8 minutes): environment and imports (40),
``pytest -m cuda`` (170), ``benchmarks/train_step.py --device cuda`` for each backbone with and
without the module (4 x 32), and a short real training run of Self-Monitoring with the module
beside the step benchmark (``benchmarks/train_loop.py``, 100). ``--dry-run`` takes the same
steps on CPU: it checks the files and the data, collects the CUDA tests, validates every
benchmark invocation (``--check``) and runs each with a tiny size (the step benchmark with the
module only).
"""

from __future__ import annotations

import argparse
import datetime
import importlib.util
import json
import os
import platform
import shutil
import signal
import subprocess
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
DATA_PARTS = ("connectivity", "R2R", "FGR2R", "objects")
GENERATED = Path("generated") / "FGR2R_train_generated.json"
WHEELS = REPO / "build" / "gpu_wheels"
CARRY = [f"data/{p}" for p in DATA_PARTS] + ["data/generated", "build/gpu_wheels"]
WHEEL_PACKAGES = ("hydra-core", "omegaconf", "antlr4-python3-runtime")
MODULES = ("torch", "numpy", "scipy", "networkx", "yaml", "tqdm", "pytest", "omegaconf", "hydra", "antlr4")
AGENTS = ("selfmonitor", "seq2seq", "speaker_follower", "envdrop")
TOTAL_BUDGET_S = 470  # the whole run, under 8 minutes
BUDGETS_S = {"environment": 40, "pytest_cuda": 170, "train_step": 32, "train_loop": 100}
SITE = Path("/tmp/fgr2r_gpu_site")  # where missing wheels are installed on the GPU machine


@dataclass
class StepResult:
    name: str
    status: str  # ok | failed | timeout | skipped
    seconds: float = 0.0
    returncode: int | None = None
    command: list[str] = field(default_factory=list)
    figures: dict = field(default_factory=dict)
    note: str = ""


class Check:
    """One run of the check: the steps, their log files in ``out`` and the summary."""

    def __init__(self, out: Path, data: Path, dry_run: bool, agents, total_budget_s: float = TOTAL_BUDGET_S):
        self.out, self.data, self.dry_run, self.agents = out, data, dry_run, list(agents)
        self.deadline = time.monotonic() + total_budget_s
        self.results: list[StepResult] = []
        self.env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")]).rstrip(
            os.pathsep), FGR2R_DATA=str(data), FGR2R_CACHE=os.environ.get("FGR2R_CACHE", "/tmp/fgr2r_gpu_cache"),
            PYTHONUNBUFFERED="1")
        self.summary = {"started": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
                        "dry_run": dry_run, "repo": str(REPO), "data": str(data), "steps": []}

    # -------------------------------------------------------------------------------- bookkeeping
    def record(self, result: StepResult) -> StepResult:
        self.results.append(result)
        self.summary["steps"] = [asdict(r) for r in self.results]
        (self.out / "summary.json").write_text(json.dumps(self.summary, indent=1))
        print(f"[{result.status:7s}] {result.name} ({result.seconds:.0f} s) {result.note}", flush=True)
        return result

    def budget(self, name: str) -> float:
        return min(BUDGETS_S[name.split(":")[0]], self.deadline - time.monotonic() - 5)

    def command(self, name: str, cmd: list[str], log: str, budget_s: float | None = None,
                post=None) -> StepResult:
        """Run ``cmd`` in the repository with its output appended to ``out/log``, killed (with
        its children) past the step's budget. The figures are the JSON object on its last line;
        ``post(result)`` may amend the result before it is recorded."""
        budget_s = self.budget(name) if budget_s is None else budget_s
        if budget_s < 10:
            return self.record(StepResult(name, "skipped", command=cmd, note="no time left in the 8-minute budget"))
        start = time.monotonic()
        with open(self.out / log, "a") as fh:
            fh.write(f"\n$ {' '.join(cmd)}  (budget {budget_s:.0f} s)\n")
            fh.flush()
            proc = subprocess.Popen(cmd, cwd=REPO, env=self.env, stdout=fh, stderr=subprocess.STDOUT,
                                    start_new_session=True)
            try:
                rc = proc.wait(timeout=budget_s)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait()
                return self.record(StepResult(name, "timeout", time.monotonic() - start, None, cmd,
                                              note=f"killed after its budget of {budget_s:.0f} s"))
        seconds = time.monotonic() - start
        figures = last_json_line(self.out / log) if rc == 0 else None  # a failed run's last line is another's
        result = StepResult(name, "ok" if rc == 0 else "failed", seconds, rc, cmd, figures or {},
                            "" if rc == 0 else f"exit code {rc}; see {log}")
        if post is not None:
            post(result)
        return self.record(result)

    # -------------------------------------------------------------------------------- the steps
    def environment(self) -> bool:
        """The machine, torch and CUDA, the packages, the data; missing wheels installed. -> can go on."""
        start = time.monotonic()
        missing = [m for m in MODULES if importlib.util.find_spec(m) is None]
        problems = ["torch is missing: nothing can run"] if "torch" in missing else []
        lines = describe_machine() if not problems else []
        lines.append(f"missing modules: {', '.join(missing) or 'none'}")
        for part in DATA_PARTS:
            if not (self.data / part).is_dir():
                problems.append(f"{self.data / part}: missing; run `python scripts/gpu_check.py prepare` and carry "
                                f"{' '.join(CARRY)}")
        if not (self.data / GENERATED).is_file():
            problems.append(f"{self.data / GENERATED}: missing (python scripts/gpu_check.py prepare)")
        for script in ("benchmarks/train_step.py", "benchmarks/train_loop.py", "tests/test_cuda.py"):
            if not (REPO / script).is_file():
                problems.append(f"{script}: missing")
        installable = [m for m in missing if m in ("omegaconf", "hydra", "antlr4")]
        others = [m for m in missing if m not in installable]
        if others:
            problems.append(f"missing and not carried: {', '.join(others)} (install them on that machine first)")
        wheels = sorted(WHEELS.glob("*.whl")) if WHEELS.is_dir() else []
        if installable and not wheels:
            problems.append(f"missing {', '.join(installable)} and no wheels in {WHEELS} (prepare, then carry it)")
        elif installable:
            cmd = [sys.executable, "-m", "pip", "install", "-q", "--no-index", "--no-deps", "--no-compile",
                   "--target", str(SITE), *map(str, wheels)]
            lines.append(("would run: " if self.dry_run else "$ ") + " ".join(cmd))
            if not self.dry_run:
                done = subprocess.run(cmd, capture_output=True, text=True, timeout=30)
                lines.append(done.stdout + done.stderr)
                if done.returncode != 0:
                    problems.append(f"offline install of {', '.join(installable)} failed (exit {done.returncode})")
                self.env["PYTHONPATH"] = os.pathsep.join([str(SITE), self.env["PYTHONPATH"]])
        if not problems:
            probe = subprocess.run([sys.executable, "-c", "import fgr2r.train.trainer"], cwd=REPO, env=self.env,
                                   capture_output=True, text=True, timeout=30)
            if probe.returncode != 0:
                problems.append("import fgr2r.train.trainer failed: " + probe.stderr.strip().splitlines()[-1])
        lines += [f"problem: {p}" for p in problems]
        (self.out / "environment.txt").write_text("\n".join(lines) + "\n")
        self.summary["environment"] = {"missing_modules": missing, "problems": problems}
        import torch

        if not self.dry_run and "torch" not in missing and not torch.cuda.is_available():
            problems.append("torch sees no CUDA device (run with --dry-run on a machine without one)")
        self.record(StepResult("environment", "failed" if problems else "ok", time.monotonic() - start,
                               note="; ".join(problems)))
        return not problems

    def pytest_cuda(self) -> None:
        base = [sys.executable, "-m", "pytest", "-p", "no:cacheprovider", "-m", "cuda", "tests/test_cuda.py"]
        log = self.out / "pytest_cuda.log"

        def collected(result: StepResult) -> None:
            result.figures = {"collected": collected_count(log)}
            if result.status == "ok" and not result.figures["collected"]:
                result.status, result.note = "failed", "no CUDA test collected"

        def outcome(result: StepResult) -> None:
            result.figures = pytest_outcome(log)

        if self.dry_run:
            self.command("pytest_cuda", base + ["--collect-only", "-q"], log.name, 120, post=collected)
        else:
            self.command("pytest_cuda", base + ["-q", "-rs", "--durations=15"], log.name, post=outcome)

    def benchmark_args(self) -> list[str]:
        return ["--data-dir", str(self.data), "--train-subinstr", str(self.data / GENERATED)]

    def train_step(self) -> None:
        for agent in self.agents:
            cmd = [sys.executable, "benchmarks/train_step.py", "--device", "cuda", "--agents", agent,
                   "--iterations", "10", "--warmup", "3", "--work-dir", "/tmp/fgr2r_gpu_bench", *self.benchmark_args()]
            if self.dry_run:
                check = self.command(f"train_step:{agent}:check", cmd + ["--check"], "train_step.log", 90)
                if check.status != "ok":
                    continue
                # tiny, and with the module only (the GPU run measures both)
                cmd = [c if c != "cuda" else "cpu" for c in cmd] + [
                    "--batch", "2", "--iterations", "1", "--warmup", "0", "--max-train-episodes", "8",
                    "--matmul-size", "256", "--subinstr", "true"]
                self.command(f"train_step:{agent}", cmd, "train_step.log", 240)
            else:
                self.command(f"train_step:{agent}", cmd, "train_step.log")

    def train_loop(self) -> None:
        work = Path("/tmp/fgr2r_gpu_loop")
        cmd = [sys.executable, "benchmarks/train_loop.py", "--device", "cuda", "--agent", "selfmonitor",
               "--subinstr", "true", "--iterations", "20", "--warmup", "3", "--loop", "300", "--log-every", "50",
               "--eval-episodes", "512", "--work-dir", str(work), *self.benchmark_args()]
        if self.dry_run:
            cmd = [c if c != "cuda" else "cpu" for c in cmd]
            for option, tiny in (("--iterations", "1"), ("--warmup", "0"), ("--loop", "2"), ("--log-every", "1"),
                                 ("--eval-episodes", "1")):
                cmd[cmd.index(option) + 1] = tiny
            cmd += ["--batch", "2", "--max-train-episodes", "8"]
        metrics = work / "loop" / "metrics.jsonl"

        def keep_metrics(result: StepResult) -> None:
            if metrics.is_file():
                shutil.copyfile(metrics, self.out / "loop_metrics.jsonl")
            elif result.status == "ok":
                result.status, result.note = "failed", f"{metrics}: not written"

        self.command("train_loop", cmd, "train_loop.log", 240 if self.dry_run else None, post=keep_metrics)

    def run(self) -> int:
        self.out.mkdir(parents=True, exist_ok=True)
        if self.environment():
            self.pytest_cuda()
            self.train_step()
            self.train_loop()
        self.summary["finished"] = datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")
        self.summary["ok"] = all(r.status == "ok" for r in self.results)
        (self.out / "summary.json").write_text(json.dumps(self.summary, indent=1))
        return 0 if self.summary["ok"] else 1


def describe_machine() -> list[str]:
    import torch

    lines = [f"python {platform.python_version()} ({sys.executable}), {platform.platform()}, {os.cpu_count()} CPUs",
             f"torch {torch.__version__}, CUDA build {torch.version.cuda}, cuda available {torch.cuda.is_available()}"]
    if torch.cuda.is_available():
        for i in range(torch.cuda.device_count()):
            p = torch.cuda.get_device_properties(i)
            lines.append(f"cuda:{i} {p.name}, {p.total_memory / 2**30:.1f} GiB, capability {p.major}.{p.minor}, "
                         f"{p.multi_processor_count} SMs")
        lines.append(f"cudnn {torch.backends.cudnn.version()}, nccl {'.'.join(map(str, torch.cuda.nccl.version()))}")
    if shutil.which("nvidia-smi"):
        try:
            smi = subprocess.run(["nvidia-smi"], capture_output=True, text=True, timeout=10)
            lines.append(smi.stdout)
        except subprocess.TimeoutExpired:
            lines.append("nvidia-smi: no answer within 10 s")
    return lines


def last_json_line(log: Path) -> dict | None:
    """The JSON object on the log's last line, if there is one."""
    lines = [line for line in log.read_text(errors="replace").splitlines() if line.strip()]
    if not lines:
        return None
    try:
        value = json.loads(lines[-1])
    except json.JSONDecodeError:
        return None
    return value if isinstance(value, dict) else None


def collected_count(log: Path) -> int:
    """How many tests ``pytest --collect-only -q`` listed (lines ``file::test``)."""
    return sum("::" in line for line in log.read_text(errors="replace").splitlines())


def pytest_outcome(log: Path) -> dict:
    """pytest's closing line, e.g. ``12 passed, 1 skipped in 80.1s`` -> counts by outcome."""
    import re

    closing = [line for line in log.read_text(errors="replace").splitlines() if re.search(r"\d+ (passed|failed)", line)]
    if not closing:
        return {}
    return {word: int(n) for n, word in re.findall(r"(\d+) (passed|failed|skipped|errors?|deselected)", closing[-1])}


# ------------------------------------------------------------------------------------ prepare
def prepare(source: Path, data: Path, generated: Path | None) -> int:
    """Copy the real data and the generated train file into ``data``, the wheels into build/."""
    for part in DATA_PARTS:
        if not (source / part).is_dir():
            print(f"error: {source / part}: missing (set FGR2R_DATA to the real data root)")
            return 2
        shutil.copytree(source / part, data / part, dirs_exist_ok=True)
    target = data / GENERATED
    target.parent.mkdir(parents=True, exist_ok=True)
    if generated is None and not target.is_file():
        from fgr2r.data.aligner import generated_train_path, make_generated_train

        generated = generated_train_path(source)  # training makes the same file there
        if not generated.is_file():
            print(f"generating the train sub-instructions into {generated} (chunker + aligner; minutes) ...",
                  flush=True)
            make_generated_train(source, log=print)
    if generated is not None:
        shutil.copyfile(generated, target)
    WHEELS.mkdir(parents=True, exist_ok=True)
    from importlib import metadata

    for package in WHEEL_PACKAGES:
        version = metadata.version(package)
        if any(WHEELS.glob(f"{package.replace('-', '_')}-{version}-*.whl")):
            continue
        # a wheel, built here from the sdist where PyPI has no wheel (antlr4-python3-runtime 4.9.3)
        subprocess.run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", f"{package}=={version}", "-w",
                        str(WHEELS)], check=True)
    size = sum(f.stat().st_size for p in CARRY for f in (REPO / p).rglob("*") if f.is_file())
    print(f"ready: carry {json.dumps(CARRY)} ({size / 2**20:.1f} MiB; with the checkout under the 64 MiB limit)")
    return 0


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description="The prepared GPU check (see the module docstring).")
    sub = parser.add_subparsers(dest="verb", required=True)
    prep = sub.add_parser("prepare", help="copy the data, the generated train file and wheels into the checkout")
    prep.add_argument("--source", default=os.environ.get("FGR2R_DATA", str(REPO.parent / "shared" / "data")))
    prep.add_argument("--generated", default=None, help="an existing generated train file to copy")
    prep.add_argument("--data-dir", default=str(REPO / "data"))
    run = sub.add_parser("run", help="run the check, writing into OUT")
    run.add_argument("out")
    run.add_argument("--dry-run", action="store_true", help="on CPU: check every step with tiny sizes")
    run.add_argument("--data-dir", default=str(REPO / "data"))
    run.add_argument("--agents", nargs="+", default=list(AGENTS), choices=AGENTS)
    args = parser.parse_args(argv)
    if args.verb == "prepare":
        return prepare(Path(args.source), Path(args.data_dir), Path(args.generated) if args.generated else None)
    budget = 3600 if args.dry_run else TOTAL_BUDGET_S  # a dry run on a 2-core machine is slower, not bounded
    return Check(Path(args.out), Path(args.data_dir).resolve(), args.dry_run, args.agents, budget).run()


if __name__ == "__main__":
    sys.exit(main())
