"""Process-wide performance settings, each an explicit call (nothing here runs on import)."""

from __future__ import annotations

import ctypes
import ctypes.util
import os
import sys

_M_TRIM_THRESHOLD = -1
_M_MMAP_THRESHOLD = -3
_MMAP_THRESHOLD_MAX = 32 * 1024 * 1024  # glibc's cap on 64-bit systems


def keep_freed_memory() -> bool:
    """Ask glibc to serve allocations up to 32 MiB from the heap and to keep freed memory.

    A training step allocates its model inputs afresh (a few to tens of MiB); by default glibc
    maps each such buffer anew and the first write to every page faults, which halves the
    bandwidth of the feature gather (BENCHMARKS.md). Returns False where this is not glibc.
    """
    if not sys.platform.startswith("linux"):
        return False
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        ok = libc.mallopt(_M_MMAP_THRESHOLD, _MMAP_THRESHOLD_MAX) == 1
        return ok and libc.mallopt(_M_TRIM_THRESHOLD, 2**31 - 1) == 1
    except (OSError, AttributeError):
        return False


THREAD_CAP = 8  # the models' matrices are small: past a few threads, more mostly add synchronisation


def default_threads(cores: int, load: float, cap: int = THREAD_CAP) -> int:
    """Torch CPU threads for a process that may use ``cores`` cores while other processes keep
    ``load`` cores busy (measured, or the 1-minute load average): the cores the others leave free, rounded, at
    least 1, at most ``cap``. torch's own default (every core) collapses under load: each
    parallel region waits for its slowest thread, and a thread that shares its core with another
    process is slow (benchmarks/threads_under_load.py measures it)."""
    return max(1, min(cap, cores, int(cores - load + 0.5)))


def usable_cores(local_processes: int = 1) -> int:
    """The cores this process may run on (its CPU affinity, which containers and ``taskset``
    narrow), shared among ``local_processes`` processes of one job on this machine."""
    try:
        cores = len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        cores = os.cpu_count() or 1
    return max(1, cores // max(1, local_processes))


def _cpu_jiffies(cpus: set[int], stat: str = "/proc/stat") -> tuple[int, int] | None:
    """(busy, total) clock ticks since boot summed over ``cpus`` (Linux ``/proc/stat``), or None."""
    try:
        lines = open(stat).read().splitlines()
    except OSError:
        return None
    busy = total = 0
    seen = False
    for line in lines:
        name, *fields = line.split()
        if not (name.startswith("cpu") and name[3:].isdigit() and int(name[3:]) in cpus):
            continue
        ticks = [int(x) for x in fields[:8]]  # user nice system idle iowait irq softirq steal
        seen = True
        total += sum(ticks)
        busy += sum(ticks) - ticks[3] - ticks[4]
    return (busy, total) if seen else None


def busy_cores(window: float = 0.1, cpus: set[int] | None = None, stat: str = "/proc/stat") -> float | None:
    """How many of ``cpus`` (default: this process's affinity) other processes keep busy, measured
    over the next ``window`` seconds: the machine's busy ticks there less this process's own.
    None where ``/proc/stat`` cannot be read. Unlike the load average, this forgets at once the
    install that just ended and does not count this process's own work (its data generation)."""
    import time

    if cpus is None:
        try:
            cpus = set(os.sched_getaffinity(0))
        except AttributeError:
            return None
    first = _cpu_jiffies(cpus, stat)
    own0 = sum(os.times()[:2])
    if first is None:
        return None
    time.sleep(window)
    second = _cpu_jiffies(cpus, stat)
    own = (sum(os.times()[:2]) - own0) * os.sysconf("SC_CLK_TCK")
    if second is None or second[1] <= first[1]:
        return None
    busy, total = second[0] - first[0], second[1] - first[1]
    return max(0.0, (busy - own) / total * len(cpus))


def choose_threads(log=print, local_processes: int = 1, busy: float | None = None) -> int:
    """:func:`default_threads` for this machine now, with a warning when other processes leave
    fewer cores than this process may use. ``busy`` (cores the others use) defaults to
    :func:`busy_cores`, and to the 1-minute load average where that cannot be measured."""
    cores = usable_cores(local_processes)
    if busy is None:
        busy = busy_cores()
    if busy is None:
        busy = os.getloadavg()[0] if hasattr(os, "getloadavg") else 0.0
        what = f"load average {busy:.2f}"
    else:
        what = f"other processes use {busy:.1f} cores"
    threads = default_threads(cores, busy)
    if threads < min(cores, THREAD_CAP):
        log(f"warning: the machine is busy ({what} of {cores}): threads={threads}, "
            "as more threads than free cores slow every update; threads=N sets it")
    return threads
