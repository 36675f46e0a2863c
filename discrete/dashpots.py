"""Dissipation of the pair dashpots booked consistently with the leapfrog kinetic energy
(THEORY.md T15).

With the leapfrog kinetic energy ``K^n = m v^{n-1/2} . v^{n+1/2} / 2`` a force F^n changes the
kinetic energy by ``F^n . v^{n-1/2} dt / 2`` over [t_{n-1}, t_n] and by ``F^n . v^{n+1/2} dt / 2``
over [t_n, t_{n+1}]. The dashpot force of step n is computed from ``v^{n-1/2}``
(``pair_forces``), which books the first half, ``(f_n v_n + f_t v_t)^{-} dt / 2``; this module
books the second half at the start of step n + 1 with the new velocities ``v^{n+1/2}``, from the
dashpot forces and torques that ``pair_forces`` summed on every automaton. Booking the whole
``F^n . v^{n-1/2} dt`` at step n overstates the dissipation of a mode of frequency omega by the
factor ``2 / (1 + cos(omega dt))``.
"""
from __future__ import annotations

import numpy as np
from numba import njit

from .forces import BLOCK
from . import threads


@njit(nogil=True, cache=True)
def dashpot_power_blocks(b0, b1, part, fdash, tdash, v, omg, use_rows, rows):
    """``sum (fdash_i . v_i + tdash_i omg_i)`` over the automata ``rows[b BLOCK:(b + 1) BLOCK]`` of
    the blocks b0 <= b < b1 (``use_rows`` False: automata ``b BLOCK .. (b + 1) BLOCK - 1``) to ``part[b]``."""
    n = rows.shape[0] if use_rows else v.shape[0]
    for b in range(b0, b1):
        e = 0.0
        for s in range(b * BLOCK, min(b * BLOCK + BLOCK, n)):
            i = rows[s] if use_rows else s
            e += fdash[i, 0] * v[i, 0] + fdash[i, 1] * v[i, 1] + tdash[i] * omg[i]
        part[b] = e


def dashpot_power(fdash, tdash, v, omg, rate, wrap_term, rows=None) -> float:
    """Power ``sum_k (f_dn w_n + f_dt w_t)`` of the pair dashpot forces of the last step at the
    velocities ``v``, ``omg`` (w_n, w_t: the pair's normal and shear velocity, the latter with the
    contact-point rotations, T15): with the dashpot force ``fdash_i`` and torque ``tdash_i`` that
    ``pair_forces`` summed on every automaton (pair k adds ``f_dn n + f_dt t`` to i, the opposite
    to j, ``q_ij f_dt`` and ``q_ji f_dt`` to the torques) it is
    ``-sum_i (fdash_i . v_i + tdash_i omg_i) - rate * wrap_term``, ``wrap_term`` the return value
    of ``pair_forces`` (the image velocity ``-wrap dP/dt`` of a periodic x, ``rate`` = dP/dt now).
    ``rows``: the automata to sum over (a distributed rank's owned ones; default all).
    Threads: contiguous shares of fixed blocks of ``BLOCK`` automata, partial sums added in block
    order (THEORY.md T-threads)."""
    use_rows = rows is not None
    rows = np.zeros(0, np.int64) if rows is None else np.ascontiguousarray(rows, dtype=np.int64)
    n = len(rows) if use_rows else len(v)
    nblock = -(-n // BLOCK)
    part = np.zeros(nblock)
    threads.run([(dashpot_power_blocks, (b0, b1, part, fdash, tdash, v, omg, use_rows, rows))
                 for b0, b1 in threads.split(nblock, threads.get_threads())])
    return -float(part.sum()) - float(rate) * float(wrap_term)
