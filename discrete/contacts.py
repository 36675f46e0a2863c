"""Neighbour search by a cell list (optionally periodic along x).

``candidate_pairs`` returns every pair ``i < j`` with centre distance below
``(d_i + d_j)/2 + skin``. Used once to link the packing and then as a Verlet list: a pair
outside the list cannot come into contact before some automaton has moved ``skin/2``
since the last build, and the list is rebuilt before that happens. The cell grid is sparse
(``cell_grid``): only the occupied cells are stored, found by a hash of the cell key, so an
automaton far from the others costs one cell, not the bounding box.
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit

from .periodic import image
from . import threads

ESCAPE_SPREADS = 1e4
"""An automaton farther than ``ESCAPE_SPREADS`` x (spread + cell) from the packing's median
position has escaped (``ContactSearchError``); spread: the larger median absolute deviation of
the coordinates (y only along a periodic x)."""
_HASH = np.uint64(0x9E3779B97F4A7C15)


@njit(cache=True)
def _bounds(x):
    """Index of the first automaton with a non-finite coordinate (-1: none) and the bounding box
    (xmin, ymin, xmax, ymax) of the centres."""
    lo0, lo1, hi0, hi1 = np.inf, np.inf, -np.inf, -np.inf
    for i in range(x.shape[0]):
        a, b = x[i, 0], x[i, 1]
        if not (np.isfinite(a) and np.isfinite(b)):
            return i, lo0, lo1, hi0, hi1
        lo0 = min(lo0, a)
        lo1 = min(lo1, b)
        hi0 = max(hi0, a)
        hi1 = max(hi1, b)
    return -1, lo0, lo1, hi0, hi1


@njit(cache=True)
def _cell_keys(x, period_x, cell, ncx, ncy, xmin, ymin):
    """Cell key ``cy ncx + cx`` of every automaton in the bounding-box grid."""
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
    return cid


@njit(cache=True)
def _slot(key, shift, direct):
    """Home slot of a cell key: the key itself when the table covers the bounding box (no
    collisions, neighbouring cells in neighbouring slots), else a Fibonacci hash."""
    if direct:
        return np.uint64(key)
    return (np.uint64(key) * _HASH) >> shift


@njit(cache=True)
def _find(slot_key, slot_id, key, shift, direct):
    """Compact id of cell ``key`` in the open-addressing table (linear probing from ``_slot``), -1
    when the cell is not occupied."""
    mask = np.uint64(slot_key.shape[0] - 1)
    s = _slot(key, shift, direct)
    while slot_key[s] != -1:
        if slot_key[s] == key:
            return slot_id[s]
        s = (s + np.uint64(1)) & mask
    return -1


@njit(cache=True)
def _hash_grid(key, ncx, ncy, periodic):
    """Occupied cells of the keys: compact id of every automaton's cell, CSR ``start``/``order``
    of the automata per cell (ascending index) and the compact ids of the 3 x 3 block of every
    cell (-1: empty or outside the grid), from an open-addressing (linear probing) hash table of
    the cell keys with 2-4 slots per automaton: direct-mapped when it covers the bounding box."""
    n = key.shape[0]
    size = 2
    bits = 1
    while size < 2 * n:
        size *= 2
        bits += 1
    mask = np.uint64(size - 1)
    shift = np.uint64(64 - bits)
    direct = ncx * ncy <= size
    slot_key = np.full(size, -1, np.int64)
    slot_id = np.empty(size, np.int32)
    cell_of = np.empty(n, np.int64)
    cell_key = np.empty(n, np.int64)
    nc = 0
    for i in range(n):
        k = key[i]
        s = _slot(k, shift, direct)
        while slot_key[s] != -1 and slot_key[s] != k:
            s = (s + np.uint64(1)) & mask
        if slot_key[s] == -1:
            slot_key[s] = k
            slot_id[s] = nc
            cell_key[nc] = k
            nc += 1
        cell_of[i] = slot_id[s]
    start = np.zeros(nc + 1, np.int64)
    for i in range(n):
        start[cell_of[i] + 1] += 1
    for c in range(nc):
        start[c + 1] += start[c]
    fill = start[:-1].copy()
    order = np.empty(n, np.int64)
    for i in range(n):
        c = cell_of[i]
        order[fill[c]] = i
        fill[c] += 1
    nbr = np.full((nc, 9), -1, np.int32)
    for c in range(nc):
        cx = cell_key[c] % ncx
        cy = cell_key[c] // ncx
        q = 0
        for oy in range(-1, 2):
            ny = cy + oy
            for ox in range(-1, 2):
                nx = cx + ox
                if periodic:
                    nx = nx % ncx
                if 0 <= ny < ncy and 0 <= nx < ncx:
                    nbr[c, q] = _find(slot_key, slot_id, ny * ncx + nx, shift, direct)
                q += 1
    return cell_of, start, order, nbr


class CellGrid(NamedTuple):
    """Sparse cell grid: square cells of side ``cell`` (>= d_max + skin) over the bounding box
    (``ncx`` x ``ncy``, origin ``xmin, ymin``), only the ``n_cells`` occupied ones stored;
    ``cell_of[i]`` the cell of automaton i, ``order[start[c]:start[c + 1]]`` the automata of cell
    c, ``neighbours[c]`` its 3 x 3 block (-1: none)."""

    cell: float
    ncx: int
    ncy: int
    xmin: float
    ymin: float
    cell_of: np.ndarray
    start: np.ndarray
    order: np.ndarray
    neighbours: np.ndarray

    @property
    def n_cells(self) -> int:
        return len(self.start) - 1


class ContactSearchError(RuntimeError):
    """The contact search cannot cover the packing (an automaton far from all the others)."""


def _refuse_escaped(x: np.ndarray, cell: float, period_x: float, extent: float) -> None:
    """ContactSearchError naming the automaton farthest from the median position if it lies
    beyond ``ESCAPE_SPREADS`` (spread + cell); skipped when the bounding box is smaller."""
    if extent <= ESCAPE_SPREADS * cell:
        return
    axes = [1] if period_x > 0.0 else [0, 1]
    centre = np.median(x, axis=0)
    spread = max(float(np.median(np.abs(x[:, a] - centre[a]))) for a in axes)
    dist = np.abs(x[:, 1] - centre[1]) if period_x > 0.0 else np.hypot(x[:, 0] - centre[0], x[:, 1] - centre[1])
    k = int(np.argmax(dist))
    if dist[k] > ESCAPE_SPREADS * (spread + cell):
        raise ContactSearchError(
            f"automaton {k} at ({x[k, 0]:.6g}, {x[k, 1]:.6g}) m lies {float(dist[k]):.3g} m from the packing's "
            f"median position, more than {ESCAPE_SPREADS:g} x (spread {spread:.3g} m + search cell {cell:.3g} m) "
            f"(an automaton escaped: an ejected particle or an unstable step)")


def cell_grid(x: np.ndarray, d: np.ndarray, skin: float, period_x: float = 0.0) -> CellGrid:
    """The sparse cell grid of :func:`candidate_pairs`; ContactSearchError for a non-finite or an
    escaped automaton (``ESCAPE_SPREADS``), ValueError for a period shorter than 3 cells."""
    x = np.ascontiguousarray(x, dtype=np.float64)
    if len(x) == 0:
        raise ValueError("cell_grid: no automata")
    k, xmin, ymin, xmax, ymax = _bounds(x)
    if k >= 0:
        raise ContactSearchError(f"automaton {k} at ({x[k, 0]:.6g}, {x[k, 1]:.6g}) m has a non-finite position "
                                 f"(an unstable step)")
    cell = float(d.max()) + float(skin)
    xmin, ymin, xmax, ymax = xmin - 1e-12, ymin - 1e-12, xmax + 1e-12, ymax + 1e-12
    if period_x > 0.0:
        if period_x < 3.0 * cell:
            raise ValueError(f"period along x {period_x:g} m is shorter than 3 search cells ({3 * cell:g} m)")
        _refuse_escaped(x, cell, period_x, float(ymax - ymin))
        ncx = int(period_x // cell)
        cell = period_x / ncx
    else:
        _refuse_escaped(x, cell, period_x, float(np.hypot(xmax - xmin, ymax - ymin)))
        ncx = int((xmax - xmin) // cell) + 1
    ncy = int((ymax - ymin) // cell) + 1
    if float(ncx) * float(ncy) >= 2.0 ** 62:
        raise ContactSearchError(f"the packing spans {float(ncx) * float(ncy):.3g} search cells of {cell:.3g} m: "
                                 f"cell keys overflow (automata spread over ({xmin:.6g}, {ymin:.6g}) - "
                                 f"({xmax:.6g}, {ymax:.6g}) m)")
    xmin, ymin = float(xmin), float(ymin)
    key = _cell_keys(x, float(period_x), cell, ncx, ncy, xmin, ymin)
    cell_of, start, order, nbr = _hash_grid(key, ncx, ncy, period_x > 0.0)
    return CellGrid(cell, ncx, ncy, xmin, ymin, cell_of, start, order, nbr)


@njit(nogil=True, cache=True)
def _scan_one(i, x, d, skin, period_x, cell_of, start, order, nbr, pi, pj, m, count_only):
    """Partners j > i of automaton i closer than (d_i + d_j)/2 + skin, written from ``pi[m]``
    on (unless ``count_only``); returns the end position."""
    c = cell_of[i]
    for q in range(9):
        nc = nbr[c, q]
        if nc < 0:
            continue
        for s in range(start[nc], start[nc + 1]):
            j = order[s]
            if j <= i:
                continue
            dx = x[j, 0] - x[i, 0]
            dx -= period_x * image(dx, period_x)
            dy = x[j, 1] - x[i, 1]
            cut = 0.5 * (d[i] + d[j]) + skin
            if dx * dx + dy * dy < cut * cut:
                if not count_only:
                    pi[m] = i
                    pj[m] = j
                m += 1
    return m


@njit(nogil=True, cache=True)
def _scan_counts(i0, i1, x, d, skin, period_x, cell_of, start, order, nbr, counts):
    """Partner count of every automaton i0 <= i < i1 to ``counts[i]``."""
    dummy = np.zeros(1, np.int32)
    for i in range(i0, i1):
        counts[i] = _scan_one(i, x, d, skin, period_x, cell_of, start, order, nbr, dummy, dummy, 0, True)


@njit(nogil=True, cache=True)
def _scan_fill(i0, i1, x, d, skin, period_x, cell_of, start, order, nbr, offset, pi, pj):
    """Fill the partners of every automaton i0 <= i < i1 into ``offset[i]:offset[i + 1]``, sorted
    by j (each automaton writes only its own segment: thread-count independent)."""
    for i in range(i0, i1):
        m0 = offset[i]
        m1 = _scan_one(i, x, d, skin, period_x, cell_of, start, order, nbr, pi, pj, m0, False)
        for s in range(m0 + 1, m1):
            v = pj[s]
            t = s - 1
            while t >= m0 and pj[t] > v:
                pj[t + 1] = pj[t]
                t -= 1
            pj[t + 1] = v


def candidate_pairs(x: np.ndarray, d: np.ndarray, skin: float, period_x: float = 0.0):
    """All pairs (i < j, int32 arrays sorted by i then j) closer than (d_i+d_j)/2 + skin, from the
    3 x 3 cell blocks of the sparse :func:`cell_grid`. Threads: contiguous shares of the automata,
    each filling its automata's own segments."""
    x = np.ascontiguousarray(x, dtype=np.float64)
    n = len(x)
    if n == 0:
        return np.zeros(0, np.int32), np.zeros(0, np.int32)
    g = cell_grid(x, d, skin, period_x)
    shares = threads.split(n, min(threads.get_threads(), -(-n // 2048)))
    grid = (x, d, float(skin), float(period_x), g.cell_of, g.start, g.order, g.neighbours)
    counts = np.empty(n, np.int64)
    threads.run([(_scan_counts, (i0, i1) + grid + (counts,)) for i0, i1 in shares])
    offset = np.zeros(n + 1, np.int64)
    np.cumsum(counts, out=offset[1:])
    m = int(offset[-1])
    pi = np.empty(m, np.int32)
    pj = np.empty(m, np.int32)
    threads.run([(_scan_fill, (i0, i1) + grid + (offset, pi, pj)) for i0, i1 in shares])
    return pi, pj
