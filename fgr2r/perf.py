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
    """Torch CPU threads for a process that may use ``cores`` cores while the machine's 1-minute
    load average is ``load`` (runnable processes): the cores the others leave free, rounded, at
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


def choose_threads(log=print, local_processes: int = 1) -> int:
    """:func:`default_threads` for this machine now, with a warning when the load leaves fewer
    cores than this process may use."""
    cores = usable_cores(local_processes)
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else 0.0
    threads = default_threads(cores, load)
    if threads < min(cores, THREAD_CAP):
        log(f"warning: the machine is busy (load average {load:.2f} on {cores} cores): threads={threads}, "
            "as more threads than free cores slow every update; threads=N sets it")
    return threads
