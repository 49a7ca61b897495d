"""Process-wide performance settings, each an explicit call (nothing here runs on import)."""

from __future__ import annotations

import ctypes
import ctypes.util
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
