"""
A second thread for the batch path's compiled loops (they release the GIL while they run).

Used by :meth:`.estimator.AttitudeEstimator.add_samples`: the error budget's accumulators of
one chunk run while the integrator works on the next, and the per-sample bounds are computed
in two halves. Results are the same as with one thread (each loop is the same, in the same
order; only which thread runs it changes). ``CK_ATTITUDE_THREADS=1`` (or :func:`set_threads`)
turns it off, e.g. for one process per core in a fleet; the default is 2 when the process may
use at least two cores.
"""

from concurrent.futures import ThreadPoolExecutor
import os
import threading
from typing import Callable, Optional

from .errors import ParameterError

ENV = 'CK_ATTITUDE_THREADS'
#: below this many rows a loop is not split (the hand-off costs ~20-50 us)
MIN_SPLIT = 8192

_lock = threading.Lock()
_threads: Optional[int] = None
_worker: Optional[ThreadPoolExecutor] = None


def _usable_cores() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:                     # not on Linux
        return os.cpu_count() or 1


def threads() -> int:
    """Return the number of threads the batch path uses (1 or 2)."""
    global _threads
    if _threads is None:
        raw = os.environ.get(ENV, '').strip()
        if raw:
            try:
                value = int(raw)
            except ValueError:
                raise ParameterError(f'{ENV} must be 1 or 2, got {raw!r}') from None
            if value not in (1, 2):
                raise ParameterError(f'{ENV} must be 1 or 2, got {raw!r}')
            _threads = value
        else:
            _threads = 2 if _usable_cores() >= 2 else 1
    return _threads


def set_threads(value: Optional[int]) -> None:
    """Set the number of threads (1 or 2; None: from the environment again)."""
    global _threads
    if value is not None and value not in (1, 2):
        raise ParameterError(f'threads must be 1 or 2, got {value!r}')
    _threads = value


def worker() -> Optional[ThreadPoolExecutor]:
    """Return the second thread (one worker: jobs run in submission order), or None."""
    global _worker
    if threads() < 2:
        return None
    with _lock:
        if _worker is None:
            _worker = ThreadPoolExecutor(max_workers=1, thread_name_prefix='ck-attitude')
        return _worker


def run_halves(loop: Callable[[int, int], None], n: int) -> None:
    """Run ``loop(a, b)`` over rows ``[0, n)``: in two halves on two threads when worth it."""
    pool = worker() if n >= MIN_SPLIT else None
    if pool is None:
        loop(0, n)
        return
    mid = n // 2
    other = pool.submit(loop, 0, mid)
    try:
        loop(mid, n)
    finally:
        other.result()
