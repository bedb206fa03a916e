"""How many threads the compiled kernels of a batched step use, and how a batch is split.

A batch's instances are independent: the simulator (``rmp_gym.sim.integrator``) integrates
a large batch in consecutive parts, and with more than one thread spreads the parts over a
thread pool (its kernels release the GIL); its kernels (``tree_stage``, ``rk4_substep`` in
``rmp_gym.rmp._kernels``) cut each part into cache-sized spans.  Each instance's arithmetic
is the same whatever the parts, the spans and the thread count, so results are identical bit
for bit (tests/test_threads.py).

The count is the simulator's ``num_threads`` (the vector envs' keyword), else the environment
variable ``RMP_GYM_NUM_THREADS``, else ``max(1, cores − 1)``, which leaves a learner its core.
The threads are a pool of this module's (Python threads; the kernels release the GIL), not
numba's: numba's thread count and threading layer are left alone.  docs/performance.md has
the interplay with torch's and BLAS's threads.
"""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor, wait

import numpy as np

from ..rmp import fused

#: The environment variable of the default thread count.
ENV_VAR = "RMP_GYM_NUM_THREADS"
#: A batch runs on threads only where it has at least this much work (instances × n²): below
#: it, handing parts to threads costs more than they save (B = 1, the 2D env's small
#: batches).
MIN_THREADED_WORK = 2048
#: Instances per span are at most this over n² (a span's root metrics, n² numbers each, then
#: stay in the cache while its edges add into them and resolve factorises them), but at least
#: ``MIN_SPAN``, the instances the kernels compute side by side (``_kernels.LANES``): a span
#: of fewer would leave resolve one instance at a time and the pairs' lanes part empty.
SPAN_WORK = 2**15
MIN_SPAN = fused.K.LANES if fused.K is not None else 1  # no kernels (no numba): no lanes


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


def spans(B: int, n: int) -> int:
    """The spans a kernel cuts a batch of B instances of an n-dimensional root into (each at
    most ``max(MIN_SPAN, SPAN_WORK / n²)`` instances)."""
    return -(-B // max(MIN_SPAN, SPAN_WORK // (n * n)))


def parts(B: int, n: int, chunk: int, threads: int) -> tuple[list[slice], int]:
    """How a simulator integrates a batch of B instances of an n-dimensional root: the
    consecutive parts (at most ``chunk`` instances each; equal, and at least one per thread,
    where threaded) and the threads to spread them over (1: one after the other)."""
    if threads > 1 and B > 1 and B * n * n >= MIN_THREADED_WORK:
        count = min(B, max(-(-B // chunk), threads))
        cuts = [k * B // count for k in range(count + 1)]
        return [slice(lo, hi) for lo, hi in zip(cuts[:-1], cuts[1:])], min(threads, count)
    return [slice(lo, min(lo + chunk, B)) for lo in range(0, B, chunk)], 1


_POOLS: dict = {}  # thread pools by size, made on first use and kept
if hasattr(os, "register_at_fork"):  # a forked child has none of its parent's threads
    os.register_at_fork(after_in_child=_POOLS.clear)


def _pool(workers: int) -> ThreadPoolExecutor:
    """The shared pool of ``workers`` threads."""
    if workers not in _POOLS:
        _POOLS[workers] = ThreadPoolExecutor(workers, thread_name_prefix="rmp_gym")
    return _POOLS[workers]


def map_parts(step, count: int, threads: int) -> list:
    """``[step(0), …, step(count − 1)]``: one after the other, or spread over ``threads``
    threads in consecutive groups, the first group on this thread, the others on the pool's
    (the kernels release the GIL).  Where parts fail, the first failing one's error is raised,
    once every part has ended."""
    if threads <= 1:
        return [step(k) for k in range(count)]
    cuts = [g * count // threads for g in range(threads + 1)]

    def group(g):
        return [step(k) for k in range(cuts[g], cuts[g + 1])]

    jobs = [_pool(threads - 1).submit(group, g) for g in range(1, threads)]
    try:
        results = group(0)
    finally:  # every part ends before the caller goes on; a failure here is the first
        wait(jobs)
    for job in jobs:  # in order: the first failing group's error, as one after the other
        results.extend(job.result())
    return results
