"""Centre of the pair-level plastic return (discrete/THEORY.md T9a).

The radial return of T9 scales every linked pair's deviation from a centre by ``1 - M``. Taking
as centre of automaton i the mean of its pairs' spring stresses ``e_k = k_k (h_k - hp_k) / S_k``
weighted by the pair compliances ``w_k = S_k^2 / k_k``,

    c_i = sum_k S_k (h_k - hp_k) / sum_k S_k^2 / k_k        (k_k = (1 - (D_i + D_j)/2) kn_k),

makes the return dissipative for every automaton, whatever its pair states: the stored energy
of its springs drops by ``(1 - M^2)/2 sum_k w_k (e_k - c_i)^2 >= 0`` (T9a). For a complete
automaton in a homogeneous stress c_i is the automaton's mean stress minus the many-body part,
and the return is that of T9.
"""
from __future__ import annotations

import numpy as np
from numba import njit

from . import threads

BLOCK = 2048


@njit(nogil=True, cache=True)
def return_centre_range(i0, i1, adj_start, adj_pairs, pi, pj, linked, kn, S, h, hp, dmg, centre):
    """``return_centres`` of the automata i0 <= i < i1 (ascending adjacency order)."""
    for i in range(i0, i1):
        num = 0.0
        den = 0.0
        for s in range(adj_start[i], adj_start[i + 1]):
            k = adj_pairs[s]
            if linked[k] == 1:
                stiff = (1.0 - 0.5 * (dmg[pi[k]] + dmg[pj[k]])) * kn[k]
                num += S[k] * (h[k] - hp[k])
                den += S[k] * S[k] / stiff
        centre[i] = num / den if den > 0.0 else 0.0


def return_centres(adj_start, adj_pairs, pi, pj, linked, kn, S, h, hp, dmg, centre) -> None:
    """c_i of every automaton into ``centre`` (module docstring); threads over fixed blocks, each
    automaton summed alone, so the result is independent of the thread and rank count."""
    n = len(centre)
    shares = threads.split(n, min(threads.get_threads(), max(-(-n // BLOCK), 1)))
    threads.run([(return_centre_range, (i0, i1, adj_start, adj_pairs, pi, pj, linked, kn, S, h, hp, dmg, centre))
                 for i0, i1 in shares])
