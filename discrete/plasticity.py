"""Centre of the pair-level plastic return (discrete/THEORY.md T9a).

The radial return of T9 moves every linked pair's stress ``s_k = f_k / S_k`` (spring and
many-body parts) by ``(1 - M)`` times its deviation from a centre. The centre of automaton i is
the mean of its pairs' stresses weighted by the pair compliances ``w_k = S_k^2 / k_k``,

    c_i = sum_k S_k s_k / k_k / sum_k S_k^2 / k_k        (k_k = (1 - (D_i + D_j)/2) kn_k),

so that the deviations ``s_k - c_i`` have a zero weighted sum: the return then releases
``(1 - M)((1 + M)/2 sum_k w_k (s_k - c_i)^2 - sum_k w_k (s_k - c_i) b_k)`` of the springs' stored
energy, ``b_k`` the pair's many-body stress; the first term is >= 0 and the second vanishes when
``b_k`` is the same on every pair of the automaton. For a complete automaton in a homogeneous
stress c_i is the automaton's mean stress (T10), and the return is that of T9.
"""
from __future__ import annotations

import numpy as np
from numba import njit

from . import threads
from .records import Adjacency, AutomatonArrays, PairArrays

BLOCK = 2048


@njit(nogil=True, cache=True)
def return_centre_range(i0, i1, adj, pairs, aut, centre):
    """``return_centres`` of the automata i0 <= i < i1 (ascending adjacency order)."""
    pi, pj, linked, kn, S, h, hp, ci, cj = pairs.pi, pairs.pj, pairs.linked, pairs.kn, pairs.S, pairs.h, pairs.hp, \
        pairs.ci, pairs.cj
    dmg, theta, lam_eff, vol = aut.damage, aut.theta, aut.lam_eff, aut.vol
    for i in range(i0, i1):
        num = 0.0
        den = 0.0
        for s in range(adj.start[i], adj.start[i + 1]):
            k = adj.pairs[s]
            if linked[k] == 1:
                a = pi[k]
                b = pj[k]
                stiff = (1.0 - 0.5 * (dmg[a] + dmg[b])) * kn[k]
                fn = stiff * (h[k] - hp[k]) + lam_eff[a] * (1.0 - dmg[a]) * theta[a] * vol[a] * ci[k] \
                    + lam_eff[b] * (1.0 - dmg[b]) * theta[b] * vol[b] * cj[k]
                num += S[k] * fn / stiff
                den += S[k] * S[k] / stiff
        centre[i] = num / den if den > 0.0 else 0.0


def return_centres(adj: Adjacency, pairs: PairArrays, aut: AutomatonArrays, centre: np.ndarray) -> None:
    """c_i of every automaton into ``centre`` (module docstring) from the records of
    :mod:`discrete.records`; threads over fixed blocks, each automaton summed alone, so the result
    is independent of the thread and rank count."""
    n = len(centre)
    shares = threads.split(n, min(threads.get_threads(), max(-(-n // BLOCK), 1)))
    threads.run([(return_centre_range, (i0, i1, adj, pairs, aut, centre)) for i0, i1 in shares])
