"""Thread pool of the MCA kernels (THEORY.md T-threads).

The kernels are plain ``@njit(nogil=True)`` functions over a range of pairs or automata; a
Python driver hands each thread one call per phase (a list of regions or a range of blocks) on
a persistent ``ThreadPoolExecutor`` and runs the first share on the calling thread. No Numba
``parallel=True``: no threading layer, and each big kernel is compiled once, serially.
Results do not depend on the thread count (fixed regions and blocks, sums in their order), so
the count is a performance choice only. Default: ``NUMBA_NUM_THREADS`` when set; otherwise the
cores this process may run on, divided by the MPI ranks on this node (``mpirun`` runs keep one
core per rank and do not oversubscribe). ``set_threads(n)`` changes it at any time.
"""
from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor
from typing import Any, Callable, Sequence

LOCAL_RANK_VARIABLES = ("OMPI_COMM_WORLD_LOCAL_SIZE", "MPI_LOCALNRANKS", "MV2_COMM_WORLD_LOCAL_SIZE",
                        "PMI_LOCAL_SIZE")
THREADS_VARIABLE = "NUMBA_NUM_THREADS"


def local_ranks() -> int:
    """MPI ranks on this node from the launcher's environment (Open MPI, MPICH/Intel MPI,
    MVAPICH, PMI); 1 outside ``mpirun``."""
    for name in LOCAL_RANK_VARIABLES:
        value = os.environ.get(name, "")
        if value.isdigit() and int(value) > 0:
            return int(value)
    return 1


def available_cores() -> int:
    """Cores this process may run on (its CPU affinity; a rank bound to one core gets 1)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return max(1, os.cpu_count() or 1)


def default_threads() -> int:
    """``NUMBA_NUM_THREADS`` if set (a positive integer), else min(affinity cores, node cores /
    local ranks), at least 1."""
    value = os.environ.get(THREADS_VARIABLE, "").strip()
    if value:
        if not value.isdigit() or int(value) < 1:
            raise ValueError(f"{THREADS_VARIABLE}={value!r}: the MCA thread count must be a positive integer")
        return int(value)
    per_rank = max(1, (os.cpu_count() or 1) // local_ranks())
    return max(1, min(available_cores(), per_rank))


_threads = default_threads()
_pool: ThreadPoolExecutor | None = None


def _forget_pool_in_child() -> None:
    """A forked child has none of the parent's worker threads: it starts its own pool."""
    global _pool
    _pool = None


if hasattr(os, "register_at_fork"):
    os.register_at_fork(after_in_child=_forget_pool_in_child)


def set_threads(n: int) -> None:
    """Thread count of the MCA kernels from now on (the pool is resized on next use)."""
    global _threads, _pool
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise ValueError(f"set_threads: the thread count must be a positive integer, got {n!r}")
    if n != _threads and _pool is not None:
        _pool.shutdown(wait=True)
        _pool = None
    _threads = n


def get_threads() -> int:
    """Thread count of the MCA kernels."""
    return _threads


def run(calls: Sequence[tuple[Callable, tuple]]) -> list[Any]:
    """Run ``f(*args)`` for every ``(f, args)`` of ``calls`` concurrently (the first on the calling
    thread, the others on the pool, at most ``get_threads()`` at once) and return the results in
    order. The callables must release the GIL (``nogil`` kernels) and touch disjoint data."""
    global _pool
    if len(calls) == 0:
        return []
    if len(calls) == 1:
        f, args = calls[0]
        return [f(*args)]
    if len(calls) > _threads:
        raise ValueError(f"threads.run: {len(calls)} calls for {_threads} threads (split the work into at most "
                         f"get_threads() shares)")
    if _pool is None:
        _pool = ThreadPoolExecutor(max_workers=max(1, _threads - 1), thread_name_prefix="mca")
    futures = [_pool.submit(f, *args) for f, args in calls[1:]]
    try:
        f, args = calls[0]
        first = f(*args)
    finally:
        rest = [fu.result() for fu in futures]
    return [first] + rest


def split(count: int, parts: int) -> list[tuple[int, int]]:
    """``count`` items cut into at most ``parts`` contiguous, non-empty ranges of near-equal size."""
    parts = max(1, min(parts, count))
    edges = [count * p // parts for p in range(parts + 1)]
    return [(edges[p], edges[p + 1]) for p in range(parts) if edges[p + 1] > edges[p]]
