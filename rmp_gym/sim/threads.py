"""How many threads the compiled kernels of a batched step use, and how a batch is split.

A batch's instances are independent: the simulator's kernels (``tree_stage``, ``rk4_substep``
in ``rmp_gym.rmp._kernels``) split a batch into spans of consecutive instances and, with more
than one thread, spread the spans over numba's thread pool.  Each instance's arithmetic is the
same whatever the split and the thread count, so results are identical bit for bit
(tests/test_threads.py).

The count is the simulator's ``num_threads`` (the vector envs' keyword), else the environment
variable ``RMP_GYM_NUM_THREADS``, else ``max(1, cores − 1)``, which leaves a learner its core.
The threads are a pool of this module's (Python threads; the kernels release the GIL), not
numba's: numba's thread count and threading layer are left alone.  docs/performance.md has
the interplay with torch's and BLAS's threads.
"""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor

import numpy as np

#: The environment variable of the default thread count.
ENV_VAR = "RMP_GYM_NUM_THREADS"
#: A batch runs on threads only where it has at least this much work (instances × n²): below
#: it, starting the threads costs more than they save (B = 1, the 2D env's small batches).
MIN_THREADED_WORK = 2048
#: Instances per span are at most this over n² (a span's root metrics, n² numbers each, then
#: stay in the cache while its edges add into them and resolve factorises them).
SPAN_WORK = 2**15


def check_threads(value, what: str = "num_threads") -> int:
    """``value`` as a thread count: ``ValueError`` naming ``what`` unless a positive int."""
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < 1:
        raise ValueError(f"{what} must be a positive integer, got {value!r}")
    return int(value)


def cores() -> int:
    """The cores this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


def default_threads() -> int:
    """``RMP_GYM_NUM_THREADS`` if set (``ValueError`` naming it unless a positive integer),
    else ``max(1, cores − 1)``."""
    raw = os.environ.get(ENV_VAR, "").strip()
    if not raw:
        return max(1, cores() - 1)
    try:
        value = int(raw)
    except ValueError:
        value = raw
    return check_threads(value, f"the environment variable {ENV_VAR}")


def resolve_threads(num_threads) -> int:
    """A simulator's thread count: ``num_threads`` checked, or the default for ``None``."""
    return default_threads() if num_threads is None else check_threads(num_threads)


def spans(B: int, n: int, threads: int) -> tuple[int, bool]:
    """How to split a batch of B instances of an n-dimensional root over ``threads``:
    ``(spans, threaded)``, the number of spans (each at most ``SPAN_WORK / n²`` instances,
    and at least one per thread when threaded) and whether to run them on threads."""
    count = -(-B // max(1, SPAN_WORK // (n * n)))
    threaded = threads > 1 and B > 1 and B * n * n >= MIN_THREADED_WORK
    return (min(B, max(count, threads)) if threaded else count), threaded


_POOL: list = [None]  # the shared ThreadPoolExecutor, grown to the largest count asked


def _pool(workers: int) -> ThreadPoolExecutor:
    """A thread pool of at least ``workers`` threads (made on first use, shared)."""
    pool = _POOL[0]
    if pool is None or pool._max_workers < workers:
        if pool is not None:
            pool.shutdown(wait=False)
        pool = _POOL[0] = ThreadPoolExecutor(workers, thread_name_prefix="rmp_gym")
    return pool


def run_spans(kernel, count: int, threads: int, threaded: bool) -> None:
    """``kernel(first, last)`` over the spans ``0 … count − 1``: in one call, or, where
    ``threaded``, in ``threads`` calls on disjoint consecutive groups of spans, all but the
    first on the pool's threads (the kernels release the GIL), the first on this one."""
    if not threaded:
        kernel(0, count)
        return
    cuts = [g * count // threads for g in range(threads + 1)]
    jobs = [
        _pool(threads - 1).submit(kernel, cuts[g], cuts[g + 1])
        for g in range(1, threads)
        if cuts[g] < cuts[g + 1]
    ]
    try:
        kernel(cuts[0], cuts[1])
    finally:
        for job in jobs:
            job.result()
