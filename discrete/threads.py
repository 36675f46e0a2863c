"""Thread count of the MCA kernels (Numba ``prange``, THEORY.md T-threads).

Results do not depend on the thread count (fixed blocks, per-automaton gathers), so the count
is a performance choice only. Default: ``NUMBA_NUM_THREADS`` when set; otherwise the cores this
process may run on, divided by the MPI ranks on this node (``mpirun`` runs keep one core per
rank and do not oversubscribe). ``numba.set_num_threads(n)`` changes it at any time. Threading
layer: Numba's default (OpenMP here; with one thread its regions run inline, no overhead).
"""
from __future__ import annotations

import os

import numba

LOCAL_RANK_VARIABLES = ("OMPI_COMM_WORLD_LOCAL_SIZE", "MPI_LOCALNRANKS", "MV2_COMM_WORLD_LOCAL_SIZE",
                        "PMI_LOCAL_SIZE")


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
    """``NUMBA_NUM_THREADS`` if set, else min(affinity cores, node cores / local ranks), at
    least 1 and at most Numba's thread pool."""
    pool = int(numba.config.NUMBA_NUM_THREADS)
    if os.environ.get("NUMBA_NUM_THREADS"):
        return pool
    per_rank = max(1, (os.cpu_count() or 1) // local_ranks())
    return max(1, min(available_cores(), per_rank, pool))


def use_default_threads() -> int:
    """Set Numba's thread count to ``default_threads()`` if below the pool (no thread pool is
    started otherwise) and, unless set, ``OMP_WAIT_POLICY=PASSIVE`` for the OpenMP layer: idle
    workers then block instead of spinning (on the shared 2-core machine, with more runnable
    processes than cores, spinning workers made the 2-thread step slower than 1 thread;
    effective only if libgomp is not loaded yet). Returns the count the kernels will use."""
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
    n = default_threads()
    if n < int(numba.config.NUMBA_NUM_THREADS):
        numba.set_num_threads(n)
    return n


def prange_only() -> dict:
    """Numba ``parallel`` options that parallelise the explicit ``prange`` loops only (no implicit
    parallel regions for array expressions and allocations: every region is a barrier)."""
    return dict(comprehension=False, reduction=False, inplace_binop=False, setitem=False, numpy=False,
                stencil=False, fusion=False, prange=True)
