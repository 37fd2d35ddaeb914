"""Keep large blocks of memory mapped, so that a finished run's arrays go
back to the operating system.

glibc serves a large ``malloc`` (numpy's arrays: the loop's ring of 19 MB,
the metrics columns, a tap's windows) with its own ``mmap`` and unmaps it
on ``free`` -- until the first such free, after which it raises its mmap
threshold to that size ("dynamic threshold") and serves the next ones from
its heaps, where freed blocks stay resident between fragments.  With the
Rerun viewer on (more threads, so more heaps), 200 short runs grew the
server by 20 MB steps, 130 MB in all, with no Python object left behind
(tracemalloc flat).  A fixed threshold (``mallopt(M_MMAP_THRESHOLD)``,
which also turns the dynamic one off) keeps it flat (tests/test_soak.py).
A no-op where the C library is not glibc.
"""
from __future__ import annotations

import ctypes
import ctypes.util

M_MMAP_THRESHOLD = -3        # <malloc.h>
THRESHOLD = 1 << 20          # bytes: anything larger is its own mapping


def keep_large_blocks_mapped() -> bool:
    """Fix glibc's mmap threshold at ``THRESHOLD``; True if it took."""
    try:
        mallopt = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6").mallopt
    except (OSError, AttributeError):   # not glibc
        return False
    mallopt.argtypes, mallopt.restype = [ctypes.c_int, ctypes.c_int], ctypes.c_int
    return mallopt(M_MMAP_THRESHOLD, THRESHOLD) == 1
