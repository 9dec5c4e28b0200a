"""
The offline tools' allocator setting: freed large blocks stay in the process for the next batch.

A batch of the estimator (65536 samples) allocates tens of MB of arrays and frees them before
the next batch. glibc's malloc hands blocks that large out as fresh zero pages (mmap, or a heap
top it trims back to the system), so every batch page-faults its memory in again: measured on
the project's 2-vCPU VM, 20-30 % of the batch path's time was the kernel clearing pages (about
21000 minor faults per 1e6 samples with every budget term on; none with this setting).

:func:`keep_freed_memory` raises the mmap threshold to 32 MiB (glibc's own dynamic ceiling)
and keeps up to 64 MiB of freed memory at the heap's top, so a process holds at most that much
more than it uses. ``ck-attitude`` calls it once at start, and so does each fleet job's worker;
a script that runs :meth:`AttitudeEstimator.add_samples` on large batches may call it too. It
changes the whole process's allocator, so the library never calls it on its own (the ROS node
does not need it: its messages are small).
"""

from __future__ import annotations

import ctypes
import ctypes.util
import sys

MMAP_THRESHOLD = 32 << 20        # bytes: larger blocks are still mmap'ed (and given back)
TRIM_THRESHOLD = 64 << 20        # bytes of freed memory kept at the heap's top
_M_TRIM_THRESHOLD = -1           # glibc's mallopt parameters (malloc.h)
_M_MMAP_THRESHOLD = -3
_done = []


def keep_freed_memory() -> bool:
    """Set the thresholds once (glibc only); return whether they are set in this process."""
    if _done:
        return _done[0]
    ok = False
    if sys.platform.startswith('linux'):
        try:
            libc = ctypes.CDLL(ctypes.util.find_library('c') or 'libc.so.6')
            mallopt = libc.mallopt
        except (OSError, AttributeError):       # not glibc (musl has no mallopt)
            mallopt = None
        if mallopt is not None:
            mallopt.argtypes, mallopt.restype = (ctypes.c_int, ctypes.c_int), ctypes.c_int
            ok = (mallopt(_M_MMAP_THRESHOLD, MMAP_THRESHOLD) == 1
                  and mallopt(_M_TRIM_THRESHOLD, TRIM_THRESHOLD) == 1)
    _done.append(ok)
    return ok
