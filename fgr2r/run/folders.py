"""Run folders: how a new run's folder is named, which run ``resume`` continues, and one writer
per folder.

A run's default folder is ``runs/<world>/<agent>-subinstr_<true|false>-seed<N>-<YYYYmmdd-HHMMSS>``:
the data world (``synthetic-<world>`` or ``real-<root name>-<hash of its path>``) and a time
stamp keep different runs apart, so a synthetic-world run, a real-data run and a second run of
the same settings never share a folder. ``resume=true`` continues the run named by ``run_dir``,
else the latest run of the same agent, module, seed, features and data root; ``resume=auto``
does the same when there is one and starts a new run otherwise. A fresh run never starts in a
folder that holds another run's records, and while a run trains it holds an ``flock`` on
``<run>/.lock``: a second writer is refused, and the kernel releases the lock when the process
dies (kill -9 included), so a stale lock never blocks a resume.
"""

from __future__ import annotations

import hashlib
import json
import os
from datetime import datetime
from pathlib import Path
from typing import IO, Callable

from omegaconf import DictConfig, OmegaConf

from fgr2r.errors import DataError

RUNS_ROOT = Path("runs")  # relative to the working directory, as Hydra's output folders were
RECORDS = ("run.json", "config.yaml", "metrics.jsonl", "checkpoints", "eval")  # what a run writes
LAST = Path("checkpoints") / "last.pt"
LOCK = ".lock"


def data_world(root: str | os.PathLike, source: str) -> str:
    """The data world's part of a run folder name: ``synthetic-<world folder>`` (generator version,
    seed and sizes) or ``real-<root folder name>-<first 8 hex of sha1(resolved root path)>``."""
    root = Path(root).resolve()
    if source == "synthetic":
        return f"synthetic-{root.name}"
    return f"real-{root.name}-{hashlib.sha1(str(root).encode()).hexdigest()[:8]}"


def run_prefix(cfg: DictConfig) -> str:
    """``<agent>-subinstr_<true|false>-seed<N>``: what a run folder's name starts with."""
    return f"{cfg.agent.name}-subinstr_{str(bool(cfg.subinstr)).lower()}-seed{cfg.seed}"


def new_run_dir(cfg: DictConfig, now: datetime, runs_root: Path = RUNS_ROOT, prefix: str | None = None) -> Path:
    """A folder name no run has yet, ``<world>/<prefix>-<time stamp>`` (default prefix:
    :func:`run_prefix`), with ``-2``, ``-3`` ... for runs started in the same second."""
    prefix = run_prefix(cfg) if prefix is None else prefix
    base = runs_root / data_world(cfg.data.root, cfg.data.source) / f"{prefix}-{now:%Y%m%d-%H%M%S}"
    folder, k = base, 1
    while folder.exists():
        k += 1
        folder = base.with_name(f"{base.name}-{k}")
    return folder


def same_run_settings(run: Path, cfg: DictConfig) -> bool:
    """Whether the run in ``run`` (its config.yaml) has ``cfg``'s agent, module, seed, features
    and data root: the runs ``resume=true`` may continue."""
    try:
        theirs = OmegaConf.load(run / "config.yaml")
        keys = ("agent.name", "subinstr", "seed", "features.kind", "data.root")
        return all(OmegaConf.select(theirs, k) == OmegaConf.select(cfg, k) for k in keys)
    except (OSError, ValueError):  # unreadable records: not a run to continue
        return False


def latest_run(cfg: DictConfig, runs_root: Path = RUNS_ROOT) -> Path | None:
    """The latest run folder (by its time stamp) with a last checkpoint and ``cfg``'s settings."""
    world = runs_root / data_world(cfg.data.root, cfg.data.source)
    found = [p for p in world.glob(f"{run_prefix(cfg)}-*") if (p / LAST).is_file() and same_run_settings(p, cfg)]
    return max(found, key=lambda p: p.name, default=None)


def resume_mode(value) -> str:
    """``resume`` -> ``no`` | ``yes`` (a checkpoint must be there) | ``auto`` (when there is one)."""
    if value is False or value is None:
        return "no"
    if value is True:
        return "yes"
    if isinstance(value, str) and value.lower() == "auto":
        return "auto"
    raise ValueError(f"resume={value}; known: true (continue a run; it must have a checkpoint), "
                     "false (a new run), auto (continue when there is a checkpoint)")


def choose_run_dir(cfg: DictConfig, log: Callable = print, now: datetime | None = None,
                   runs_root: Path = RUNS_ROOT) -> tuple[str, bool]:
    """(the run folder, whether training resumes there) for a config whose data root and source
    are resolved. See the module docstring for the rules."""
    mode = resume_mode(cfg.resume)
    named = Path(cfg.run_dir) if cfg.run_dir is not None else None
    if mode != "no":
        found = named if named is not None else latest_run(cfg, runs_root)
        if found is not None and (found / LAST).is_file():
            return str(found.resolve()), True
        if mode == "yes":
            if named is not None:
                raise DataError("no checkpoint to resume (checkpoints/last.pt); start a new run without "
                                "resume=true, or use resume=auto", file=str(named))
            raise DataError(f"no run to resume: no {run_prefix(cfg)}-* folder with a checkpoint and these "
                            "settings; name one with run_dir=..., or start a new run without resume=true",
                            file=str(runs_root / data_world(cfg.data.root, cfg.data.source)))
        log("resume=auto: no checkpoint to resume; starting a new run")
    folder = named if named is not None else new_run_dir(cfg, now or datetime.now(), runs_root)
    return str(folder.resolve()), False


class RunDirLock:
    """An exclusive ``flock`` on ``<run>/.lock`` for as long as a run writes there.

    The lock belongs to the open file: the kernel drops it when the process exits or is killed,
    so a killed run's folder can be resumed at once. The file holds the holder's pid, for the
    message a second writer gets."""

    def __init__(self, run_dir: str | os.PathLike):
        import fcntl

        run_dir = Path(run_dir)
        run_dir.mkdir(parents=True, exist_ok=True)
        self._file: IO[str] | None = open(run_dir / LOCK, "a+")
        try:
            fcntl.flock(self._file, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            self._file.seek(0)
            holder = self._file.read().strip() or "unknown"
            self.release()
            raise DataError(f"another training run (pid {holder}) is writing in this run directory; "
                            "wait for it to end, or choose another run_dir", file=str(run_dir)) from None
        self._file.truncate(0)
        self._file.write(f"{os.getpid()}\n")
        self._file.flush()

    def release(self) -> None:
        if self._file is not None:
            self._file.close()  # closing the last descriptor drops the flock
            self._file = None


def refuse_foreign_records(run_dir: Path) -> None:
    """A new run does not start where another run has written (its checkpoints, history,
    evaluations would mix with this one's)."""
    there = [name for name in RECORDS if (run_dir / name).exists()]
    if there and (run_dir / LAST).is_file():
        raise DataError(f"holds another run's records ({', '.join(there)}); continue it with resume=true "
                        f"run_dir={run_dir}, or leave run_dir out for a new folder", file=str(run_dir))
    if there:
        raise DataError(f"holds another run's records ({', '.join(there)}) but no checkpoint to continue (a run "
                        "stopped before its first one?); remove the folder to start again there, or leave "
                        "run_dir out for a new folder", file=str(run_dir))


def truncate_history(path: Path, iteration: int) -> int:
    """Keep the rows of ``metrics.jsonl`` up to ``iteration`` (the checkpoint a run resumes
    from) and drop the rest: the iterations after it are trained again and logged anew, and a
    line cut short by a kill is not a row. Rewritten atomically. Returns the rows dropped."""
    if not path.is_file():
        return 0
    kept, dropped = [], 0
    for line in path.read_text().splitlines():
        try:
            row = json.loads(line)
            keep = isinstance(row, dict) and int(row["iteration"]) <= iteration
        except (json.JSONDecodeError, KeyError, TypeError, ValueError):
            keep = False
        if keep:
            kept.append(line)
        else:
            dropped += bool(line.strip())
    if dropped:
        tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
        tmp.write_text("".join(f"{line}\n" for line in kept))
        os.replace(tmp, path)
    return dropped


def claim_run_dir(run_dir: Path, resume: bool) -> RunDirLock:
    """Lock ``run_dir`` for this run; a new run (not ``resume``) also refuses another run's
    records there. The caller releases the lock when the run ends."""
    lock = RunDirLock(run_dir)
    if not resume:
        try:
            refuse_foreign_records(run_dir)
        except DataError:
            lock.release()
            raise
    return lock
