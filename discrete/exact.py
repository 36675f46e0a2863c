"""Correctly rounded sums that do not depend on how the terms are split over ranks (THEORY.md T-mpi).

A set of floats is replaced by its exact expansion: non-overlapping partials whose sum is exactly
the sum of the terms (Shewchuk's grow-expansion, the algorithm of ``math.fsum``). The expansions
of any split of the terms, put together and rounded once by ``math.fsum``, give the correctly
rounded sum of all the terms: the same bits on one rank and on any number of ranks.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

MAX_PARTIALS = 128
"""Room for the expansion of finite doubles (non-overlapping: at most about 40 partials)."""


@njit(cache=True)
def _grow(values, out) -> int:
    n = 0
    for x in values:
        i = 0
        for j in range(n):
            y = out[j]
            if abs(x) < abs(y):
                x, y = y, x
            hi = x + y
            lo = y - (hi - x)
            if lo != 0.0:
                out[i] = lo
                i += 1
            x = hi
        out[i] = x
        n = i + 1
    return n


def partials(values) -> list[np.ndarray]:
    """The exact expansion of every column of ``values`` ((m,) or (m, k)): a list of k arrays."""
    v = np.asarray(values, dtype=np.float64)
    cols = v.reshape(1, 1) if v.ndim == 0 else v if v.ndim == 2 else v[:, None]
    if not np.all(np.isfinite(cols)):
        return [np.array([float(np.sum(cols[:, c]))]) for c in range(cols.shape[1])]
    buf = np.empty(MAX_PARTIALS)
    out = []
    for c in range(cols.shape[1]):
        n = _grow(np.ascontiguousarray(cols[:, c]), buf)
        out.append(buf[:n].copy())
    return out


def total(expansions: list[list[np.ndarray]]) -> np.ndarray:
    """Correctly rounded column sums (k,) of the expansions of several parts (each from
    :func:`partials`, with the same k)."""
    k = len(expansions[0])
    return np.array([math.fsum(np.concatenate([e[c] for e in expansions]).tolist()) for c in range(k)])
