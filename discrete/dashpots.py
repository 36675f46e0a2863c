"""Dissipation of the pair dashpots booked consistently with the leapfrog kinetic energy
(THEORY.md T15).

With the leapfrog kinetic energy ``K^n = m v^{n-1/2} . v^{n+1/2} / 2`` a force F^n changes the
kinetic energy by ``F^n . v^{n-1/2} dt / 2`` over [t_{n-1}, t_n] and by ``F^n . v^{n+1/2} dt / 2``
over [t_n, t_{n+1}]. The dashpot force of step n is computed from ``v^{n-1/2}``
(``pair_forces``), which books the first half, ``(f_n v_n + f_t v_t)^{-} dt / 2``; this module
books the second half at the start of step n + 1, with the same pair geometry and the new
velocities ``v^{n+1/2}``. Booking the whole ``F^n . v^{n-1/2} dt`` at step n overstates the
dissipation of a mode of frequency omega by the factor ``2 / (1 + cos(omega dt))``.
"""
from __future__ import annotations

import numpy as np
from numba import njit

from . import threads

PAIR_BLOCK = 4096
"""Pairs per fixed block of the power sum (partial sums per block, added in block order)."""


@njit(nogil=True, cache=True)
def dashpot_power_blocks(b0, b1, part, v_old, omg_old, v, omg, rate_old, rate, pi, pj, linked, h, slip, S, eta1, eta2,
                         zeta1, zeta2, nx, ny, qi, qj, wrap):
    """``dashpot_power`` of the pair blocks b0 <= b < b1 (``PAIR_BLOCK`` pairs each) to ``part[b]``."""
    npair = pi.shape[0]
    for b in range(b0, b1):
        part[b] = _power_range(b * PAIR_BLOCK, min(b * PAIR_BLOCK + PAIR_BLOCK, npair), v_old, omg_old, v, omg,
                               rate_old, rate, pi, pj, linked, h, slip, S, eta1, eta2, zeta1, zeta2, nx, ny, qi, qj,
                               wrap)


@njit(nogil=True, cache=True)
def _power_range(k0, k1, v_old, omg_old, v, omg, rate_old, rate, pi, pj, linked, h, slip, S, eta1, eta2, zeta1,
                 zeta2, nx, ny, qi, qj, wrap):
    """The power of ``dashpot_power`` summed over the pairs k0 <= k < k1 in ascending order."""
    e = 0.0
    for k in range(k0, k1):
        lk = linked[k]
        if lk != 1 and h[k] >= 0.0:
            continue
        i = pi[k]
        j = pj[k]
        ex = nx[k]
        ey = ny[k]
        a = qi[k]
        b = qj[k]
        dvx = v_old[j, 0] - v_old[i, 0] - wrap[k] * rate_old
        dvy = v_old[j, 1] - v_old[i, 1]
        vn = dvx * ex + dvy * ey
        vt = -dvx * ey + dvy * ex - (omg_old[i] * a + omg_old[j] * b)
        fdn = S[k] * (eta1[k] * vn + eta2[k] * vn * abs(vn))
        fdt = 0.0
        if lk == 1 or slip[k] != 1:
            fdt = S[k] * (zeta1[k] * vt + zeta2[k] * vt * abs(vt))
        if fdn == 0.0 and fdt == 0.0:
            continue
        dvx = v[j, 0] - v[i, 0] - wrap[k] * rate
        dvy = v[j, 1] - v[i, 1]
        wn = dvx * ex + dvy * ey
        wt = -dvx * ey + dvy * ex - (omg[i] * a + omg[j] * b)
        e += fdn * wn + fdt * wt
    return e


def dashpot_power(v_old, omg_old, v, omg, rate_old, rate, pi, pj, linked, h, slip, S, eta1, eta2, zeta1, zeta2,
                  nx, ny, qi, qj, wrap) -> float:
    """Power ``sum_k (f_dn v_n + f_dt v_t)`` of the dashpot forces of the last step (computed from
    ``v_old``, ``omg_old``: normal ``S (eta1 v_n + eta2 v_n |v_n|)``, shear ``S (zeta1 v_t + zeta2
    v_t |v_t|)`` for linked and sticking contacts, none for slipping ones) at the velocities
    ``v``, ``omg`` (``rate_old``, ``rate``: the period's rate of change at the two velocities); ``nx, ny, qi, qj, h, linked, slip`` as the last ``pair_forces`` left them.
    Threads: contiguous shares of fixed blocks of ``PAIR_BLOCK`` pairs, partial sums added in block
    order (THEORY.md T-threads)."""
    nblock = -(-len(pi) // PAIR_BLOCK)
    part = np.zeros(nblock)
    threads.run([(dashpot_power_blocks, (b0, b1, part, v_old, omg_old, v, omg, float(rate_old), float(rate), pi, pj,
                                         linked, h, slip, S, eta1, eta2, zeta1, zeta2, nx, ny, qi, qj, wrap))
                 for b0, b1 in threads.split(nblock, threads.get_threads())])
    return float(part.sum())


def has_dashpots(pairs) -> bool:
    """True when any pair carries a normal or shear dashpot."""
    return bool(pairs.eta1.any() or pairs.eta2.any() or pairs.zeta1.any() or pairs.zeta2.any())
