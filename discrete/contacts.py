"""Neighbour search by a cell list (optionally periodic along x).

``candidate_pairs`` returns every pair ``i < j`` with centre distance below
``(d_i + d_j)/2 + skin``. Used once to link the packing and then as a Verlet list: a pair
outside the list cannot come into contact before some automaton has moved ``skin/2``
since the last build, and the list is rebuilt before that happens.
"""
from __future__ import annotations

import numpy as np
from numba import njit

from . import threads


@njit(cache=True)
def _cell_sort(x, period_x, cell, ncx, ncy, xmin, ymin):
    n = x.shape[0]
    cid = np.empty(n, np.int64)
    for i in range(n):
        xi = x[i, 0]
        if period_x > 0.0:
            xi = xi - xmin
            xi = xi - period_x * np.floor(xi / period_x)
            cx = int(xi / cell)
            if cx >= ncx:
                cx = ncx - 1
        else:
            cx = int((xi - xmin) / cell)
        cy = int((x[i, 1] - ymin) / cell)
        if cx < 0:
            cx = 0
        if cy < 0:
            cy = 0
        if cx >= ncx:
            cx = ncx - 1
        if cy >= ncy:
            cy = ncy - 1
        cid[i] = cy * ncx + cx
    ncell = ncx * ncy
    start = np.zeros(ncell + 1, np.int64)
    for i in range(n):
        start[cid[i] + 1] += 1
    for c in range(ncell):
        start[c + 1] += start[c]
    fill = start[:-1].copy()
    order = np.empty(n, np.int64)
    for i in range(n):
        c = cid[i]
        order[fill[c]] = i
        fill[c] += 1
    return cid, start, order


@njit(nogil=True, cache=True)
def _scan_one(i, x, d, skin, period_x, cell, ncx, ncy, cid, start, order, pi, pj, m, count_only):
    """Partners j > i of automaton i closer than (d_i + d_j)/2 + skin, written from ``pi[m]``
    on (unless ``count_only``); returns the end position."""
    c = cid[i]
    cx = c % ncx
    cy = c // ncx
    for oy in range(-1, 2):
        ny = cy + oy
        if ny < 0 or ny >= ncy:
            continue
        for ox in range(-1, 2):
            nx = cx + ox
            if period_x > 0.0:
                if ncx < 3 and ox != 0:
                    continue
                nx = nx % ncx
            elif nx < 0 or nx >= ncx:
                continue
            nc = ny * ncx + nx
            for s in range(start[nc], start[nc + 1]):
                j = order[s]
                if j <= i:
                    continue
                dx = x[j, 0] - x[i, 0]
                if period_x > 0.0:
                    dx -= period_x * np.floor(dx / period_x + 0.5)
                dy = x[j, 1] - x[i, 1]
                cut = 0.5 * (d[i] + d[j]) + skin
                if dx * dx + dy * dy < cut * cut:
                    if not count_only:
                        pi[m] = i
                        pj[m] = j
                    m += 1
    return m


@njit(nogil=True, cache=True)
def _scan_counts(i0, i1, x, d, skin, period_x, cell, ncx, ncy, cid, start, order, counts):
    """Partner count of every automaton i0 <= i < i1 to ``counts[i]``."""
    dummy = np.zeros(1, np.int32)
    for i in range(i0, i1):
        counts[i] = _scan_one(i, x, d, skin, period_x, cell, ncx, ncy, cid, start, order, dummy, dummy, 0,
                              True)


@njit(nogil=True, cache=True)
def _scan_fill(i0, i1, x, d, skin, period_x, cell, ncx, ncy, cid, start, order, offset, pi, pj):
    """Fill the partners of every automaton i0 <= i < i1 into ``offset[i]:offset[i + 1]``, sorted
    by j (each automaton writes only its own segment: thread-count independent)."""
    for i in range(i0, i1):
        m0 = offset[i]
        m1 = _scan_one(i, x, d, skin, period_x, cell, ncx, ncy, cid, start, order, pi, pj, m0, False)
        for s in range(m0 + 1, m1):
            v = pj[s]
            t = s - 1
            while t >= m0 and pj[t] > v:
                pj[t + 1] = pj[t]
                t -= 1
            pj[t + 1] = v


class ContactSearchError(RuntimeError):
    """The contact search cannot cover the packing (an automaton far from all the others)."""


def candidate_pairs(x: np.ndarray, d: np.ndarray, skin: float, period_x: float = 0.0):
    """All pairs (i < j, int32 arrays sorted by i then j) closer than (d_i+d_j)/2 + skin.
    Threads: contiguous shares of the automata, each filling its automata's own segments."""
    x = np.ascontiguousarray(x, dtype=np.float64)
    n = len(x)
    if n == 0:
        return np.zeros(0, np.int32), np.zeros(0, np.int32)
    cell = float(d.max()) + float(skin)
    xmin, ymin = x.min(axis=0) - 1e-12
    xmax, ymax = x.max(axis=0) + 1e-12
    if period_x > 0.0:
        if period_x < 3.0 * cell:
            raise ValueError(f"period along x {period_x:g} m is shorter than 3 search cells ({3 * cell:g} m)")
        ncx = int(period_x // cell)
        cell = period_x / ncx
    else:
        ncx = int((xmax - xmin) // cell) + 1
    ncy = int((ymax - ymin) // cell) + 1
    if float(ncx) * float(ncy) > max(64.0 * n, 1e6):
        centre = np.median(x, axis=0)
        k = int(np.argmax(np.hypot(x[:, 0] - centre[0], x[:, 1] - centre[1])))
        raise ContactSearchError(
            f"automaton {k} at ({x[k, 0]:.6g}, {x[k, 1]:.6g}) m lies "
            f"{float(np.hypot(*(x[k] - centre))):.3g} m from the packing's median position: the contact search "
            f"would need {float(ncx) * float(ncy):.3g} cells for {n} automata (an automaton escaped: an ejected "
            f"particle or an unstable step)")
    xmin, ymin, cell_use = float(xmin), float(ymin), cell
    cid, start, order = _cell_sort(x, period_x, cell_use, ncx, ncy, xmin, ymin)
    shares = threads.split(n, min(threads.get_threads(), -(-n // 2048)))
    grid = (x, d, float(skin), float(period_x), cell_use, ncx, ncy, cid, start, order)
    counts = np.empty(n, np.int64)
    threads.run([(_scan_counts, (i0, i1) + grid + (counts,)) for i0, i1 in shares])
    offset = np.zeros(n + 1, np.int64)
    np.cumsum(counts, out=offset[1:])
    m = int(offset[-1])
    pi = np.empty(m, np.int32)
    pj = np.empty(m, np.int32)
    threads.run([(_scan_fill, (i0, i1) + grid + (offset, pi, pj)) for i0, i1 in shares])
    return pi, pj


@njit(nogil=True, cache=True)
def _max_displacement2(i0, i1, x, x_ref, period_x):
    best = 0.0
    for i in range(i0, i1):
        dx = x[i, 0] - x_ref[i, 0]
        if period_x > 0.0:
            dx -= period_x * np.floor(dx / period_x + 0.5)
        dy = x[i, 1] - x_ref[i, 1]
        r2 = dx * dx + dy * dy
        if r2 > best:
            best = r2
    return best


def max_displacement(x, x_ref, period_x) -> float:
    """Largest centre displacement since ``x_ref`` (minimum image along a periodic x); threads
    over contiguous shares of the automata (a maximum: exact in any order)."""
    shares = threads.split(len(x), min(threads.get_threads(), len(x) // 16384))
    best = threads.run([(_max_displacement2, (i0, i1, x, x_ref, float(period_x))) for i0, i1 in shares])
    return float(np.sqrt(max(best))) if best else 0.0
