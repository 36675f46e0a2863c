"""Numba kernels of the MCA pair interaction (docs/DESIGN.md section 4, docs/METHOD.md eqs. (1.2)-(1.16)).

Conventions (2D, unit thickness, tension positive): pair k joins automata i = pi[k] and
j = pj[k]; ``n`` points from i to j, ``t = (-n_y, n_x)``. The overlap is
``h = r - r0`` (eq. 1.2), the pair normal strain ``h / r0``; ``ut`` is the elastic
tangential displacement, incremented by the shear slip of the contact point
``(V_j - V_i).t - (omega_i q_ij + omega_j q_ji)`` times dt (eq. 1.9ff with rotation) for
unlinked contacts in ``pair_forces`` (stick-slip return); for linked pairs ``pair_kinematics``
adds the total-formulation increment ``r0 (dphi - (w_i omega_i + w_j omega_j) dt)`` (exact pair
angle change dphi, THEORY.md T3a), so ``ut = r0 (phi - phi0) - q0_i rot_i - q0_j rot_j``.

Linked pair (THEORY.md eqs T1-T4):
    sigma = f_d kn (h - hp) / S + [lam_i V_i c_i theta_i + lam_j V_j c_j theta_j] / S
    tau   = f_d kt ut / S   (shear force tau S r0/r along t, torques tau S q0: the gradient
                             of f_d kt ut^2/2, T3a)
with ``theta_i = sum_k c_ik h_k`` the automaton's areal strain (Love-Weber weights c,
corrected on automata with missing contacts) and ``lam_i theta_i = D sigma_mean_i``.
The force on i is ``(sigma n + tau t) S`` (eq. 1.13-1.14), on j the opposite; torques
``q_ij tau S`` and ``q_ji tau S`` (eq. 1.15); for the elastic shear of a linked pair
``r0/r`` and ``q0 = w r0`` instead (T3a; the shear dashpot keeps the current ``q_ij``).
Unlinked pair: only compression ``kc (h - hp)`` (h < hp; hp <= 0 the plastic compression a
broken bond keeps, THEORY.md T16, else 0) and the stick-slip friction of
``friction.stick_slip`` (static mu_s, kinetic mu_k, optional weakening; THEORY.md C2-C3).

Threads (THEORY.md T-threads): given a ``PairSchedule`` the pair kernels run over its regions
in two colours (colour A on the threads of ``discrete.threads``, then colour B: the regions of
one colour touch disjoint automata), the automaton kernels over fixed blocks of ``BLOCK``
automata; every sum has an order fixed by the pair list alone, so that results are bitwise
independent of the thread count. Without a schedule the pair kernels run serially in ascending
pair order.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

from .friction import stick_slip
from .periodic import image
from .materials import G, HARD, HD, LAM, RESP, SD, SY
from . import threads
from .records import Adjacency, AutomatonArrays, ForceSums, PairArrays, pair_end

# ledger slots (accumulated by the kernels)
L_DAMP, L_FRICTION, L_PLASTIC, L_BROKEN, L_DEGRADATION, L_ELASTIC_PAIR, L_WORK, L_MASSDAMP, L_WORK_PENDING = range(9)
N_LEDGER = 9
R_DASH_WRAP = N_LEDGER
"""Slot of the per-region rows of ``pair_forces`` (after the ledger slots) holding
``sum_k wrap_k (f_dn n_x - f_dt n_y)``, the dashpot forces' share of the periodic image velocity (T15)."""
N_ROW = N_LEDGER + 1

FABRIC_MIN = 0.1
"""Least eigenvalue of the contact fabric (1 for a complete automaton) below which an automaton
has no stress estimate (T10: stress, intensity and plastic return zero; THEORY.md T16)."""
RETURN_FABRIC_MIN = 0.5
"""Least fabric eigenvalue below which an automaton takes no plastic return or degradation (it
responds elastically; THEORY.md T16)."""
CRIT_NONE, CRIT_DISTANCE, CRIT_NORMAL, CRIT_INTENSITY, CRIT_DP = range(5)
SQRT3 = math.sqrt(3.0)
BLOCK = 2048


REGIONS = 16
FAR_SHARE_QUANTILE = 0.99
MIN_PAIRS_PER_THREAD = 4096
"""Pair kernels use at most one thread per this many pairs (below it the pool's dispatch costs
more than it saves; the result is the same for any count)."""


def pair_blocks(pi: np.ndarray, pj: np.ndarray, n: int):
    """Two-colour partition of a pair list sorted by ``pi`` with ``pi < pj`` for the threaded pair
    kernels (THEORY.md T-threads). The automata are cut into consecutive regions, alternately
    wide (colour A, REGIONS of equal width, at least 4 W) and narrow separators (colour B,
    W automata, W - 1 the index reach ``pj - pi`` that 99 % of the pairs stay within, so that at
    most 1 % are far); region r holds the pairs whose ``pi`` lies in it. A pair is *far* when
    its ``pj`` reaches region r + 2: then the regions of one colour touch disjoint automata, and
    the far pairs are done serially afterwards. Depends on the pair list only (never on the
    thread count). Returns (pair bounds of the regions (nreg + 1,), per-pair far flags, far
    count per region, far pairs ascending)."""
    pi = np.asarray(pi)
    pj = np.asarray(pj)
    if len(pi) and (np.any(pj <= pi) or np.any(np.diff(pi) < 0)):
        raise ValueError("pair_blocks: the pair list must be sorted by its first automaton, with pi < pj")
    reach = pj.astype(np.int64) - pi
    q = int(FAR_SHARE_QUANTILE * (len(reach) - 1))
    w = int(np.partition(reach, q)[q]) + 1 if len(reach) else 1
    return blocks_of_regions(pi, pj, region_starts(w, n))


def region_starts(w: int, n: int) -> np.ndarray:
    """First automaton of every region of ``pair_blocks`` (and n at the end) for separators of
    ``w`` automata over automata 0 .. n-1."""
    wide = max(4 * w, -(-(n - (REGIONS - 1) * w) // REGIONS), 1)
    starts = []
    u = 0
    while u < n:
        starts.append(u)
        u += wide if len(starts) % 2 == 1 else w
    starts.append(n)
    return np.array(starts, np.int64)


def blocks_of_regions(pi: np.ndarray, pj: np.ndarray, ub: np.ndarray):
    """``pair_blocks`` of a pair list (sorted by ``pi``, ``pi < pj``) for given region starts
    ``ub``; ``pi``, ``pj`` may be any increasing numbering of the automata that ``ub`` refers to
    (a distributed rank passes the global ids of its local pairs, THEORY.md T-mpi)."""
    pi = np.ascontiguousarray(pi, dtype=np.int64)
    pj = np.ascontiguousarray(pj, dtype=np.int64)
    bounds = np.searchsorted(pi, ub[:-1], side="left").astype(np.int64)
    bounds = np.append(bounds, len(pi)).astype(np.int64)
    far, region_far, far_pairs = _far_pairs(pi, pj, ub, bounds)
    return bounds, far, region_far, far_pairs


class PairSchedule:
    """The regions of ``pair_blocks`` and their share-out over threads: per colour, the regions
    cut into contiguous groups of near-equal pair count, one group per thread (the grouping
    changes with the thread count, the result does not)."""

    def __init__(self, bounds: np.ndarray, far: np.ndarray, region_far: np.ndarray, far_pairs: np.ndarray):
        self.bounds, self.far, self.region_far, self.far_pairs = bounds, far, region_far, far_pairs
        self.nreg = len(bounds) - 1
        self._groups: dict = {}
        tail = [self.nreg] if len(far_pairs) else []
        self.serial_order = np.array(list(range(0, self.nreg, 2)) + list(range(1, self.nreg, 2)) + tail, np.int64)
        """All regions in the order of one thread: colour A, colour B, the far pairs."""

    def groups(self, colour: int, parts: int) -> list[np.ndarray]:
        """Region indices of ``colour`` (0: A, even; 1: B, odd) in at most ``parts`` contiguous groups."""
        key = (colour, parts)
        if key not in self._groups:
            ids = np.arange(colour, self.nreg, 2, dtype=np.int64)
            load = np.cumsum(self.bounds[ids + 1] - self.bounds[ids])
            parts = max(1, min(parts, len(ids)))
            cuts = []
            if len(ids):
                target = load[-1] * np.arange(1, parts) / parts
                right = np.clip(np.searchsorted(load, target), 0, len(ids) - 1)
                left = np.maximum(right - 1, 0)
                nearest = np.where(np.abs(load[left] - target) <= np.abs(load[right] - target), left, right)
                cuts = np.unique(nearest + 1)
            self._groups[key] = [g for g in np.split(ids, cuts) if len(g)]
        return self._groups[key]


def pair_schedule(pi: np.ndarray, pj: np.ndarray, n: int) -> PairSchedule:
    """``PairSchedule`` of a pair list (sorted by ``pi``, ``pi < pj``) over ``n`` automata."""
    return PairSchedule(*pair_blocks(pi, pj, n))


def serial_schedule(npair: int) -> PairSchedule:
    """One region holding all pairs, no far pairs: the serial kernels (ascending pair order)."""
    return PairSchedule(np.array([0, npair], np.int64), np.zeros(1, np.int8), np.zeros(1, np.int64),
                        np.zeros(0, np.int64))


def _run_colours(schedule: PairSchedule, kernel, args: tuple) -> None:
    """``kernel(regions, *args)`` for colour A's groups on the threads, then colour B's, then
    the far pairs (region index ``nreg``) on the calling thread; one thread (or fewer than
    2 ``MIN_PAIRS_PER_THREAD`` pairs): a single call in the same region order."""
    nt = min(threads.get_threads(), int(schedule.bounds[-1]) // MIN_PAIRS_PER_THREAD)
    if nt <= 1:
        kernel(schedule.serial_order, *args)
        return
    for colour in (0, 1):
        threads.run([(kernel, (g,) + args) for g in schedule.groups(colour, nt)])
    if len(schedule.far_pairs):
        kernel(np.array([schedule.nreg], np.int64), *args)


@njit(cache=True)
def _far_pairs(pi, pj, ub, bounds):
    """Far flags of ``pair_blocks``: pair k of region r is far when ``pj[k] >= ub[r + 2]``; returns
    (flags, far count per region, far pairs ascending)."""
    nreg = bounds.shape[0] - 1
    far = np.zeros(pi.shape[0], np.int8)
    region_far = np.zeros(nreg, np.int64)
    nfar = 0
    for r in range(nreg):
        if r + 2 >= nreg:
            continue
        for k in range(bounds[r], bounds[r + 1]):
            if pj[k] >= ub[r + 2]:
                far[k] = 1
                region_far[r] += 1
                nfar += 1
    far_pairs = np.empty(nfar, np.int64)
    s = 0
    for k in range(pi.shape[0]):
        if far[k] == 1:
            far_pairs[s] = k
            s += 1
    return far, region_far, far_pairs


@njit(nogil=True, cache=True)
def small_angle(y: float, x: float) -> float:
    """``atan2(y, x)``; for x > 0 and |y| <= 1e-2 x (the pair rotation of one step) the series
    ``z - z^3/3 + z^5/5 - z^7/7``, z = y / x (truncation below 1.2e-17 relative, THEORY.md T17)."""
    if x > 0.0 and abs(y) <= 1e-2 * x:
        z = y / x
        z2 = z * z
        return z * (1.0 - z2 * (1.0 / 3.0 - z2 * (0.2 - z2 * (1.0 / 7.0))))
    return math.atan2(y, x)


@njit(nogil=True, cache=True)
def pair_kinematics_range(k0, k1, skip_far, far, e0, aut, pairs, period_x, period_rate, dt, events, ledger):
    """``pair_kinematics`` of the pairs k0 <= k < k1 (far ones left out with ``skip_far``) of the
    records ``aut`` (:class:`~discrete.records.AutomatonArrays`) and ``pairs`` (``PairArrays``):
    centre difference ``d = D + s`` (D = x_ref_j - x_ref_i - wrap (P, 0), s = u_j - u_i),
    ``n = d / |d|``, linked stretch ``h = (r_ref - r0) + (2 D.s + s.s) / (|d| + r_ref)`` (T17),
    unlinked overlap ``h = |d| - r0``, shear increment ``r0 (dphi - (w_i omega_i + w_j omega_j) dt)``
    (T3a); switched pairs go to ``events[e0:]``, returns their count; ``ledger`` is this block's row.
    ``r_ref`` is the pairs' constant |D| except across a periodic boundary (wrap != 0, where D
    follows the period, which may change in time) and after a change of image: recomputed there."""
    x_ref, u, v, omg, theta, sint, smean = aut.x_ref, aut.u, aut.v, aut.omg, aut.theta, aut.stress_intensity, aut.mean_stress
    pi, pj, linked, r0, r_ref, wi, ci, cj = pairs.pi, pairs.pj, pairs.linked, pairs.r0, pairs.r_ref, pairs.wi, pairs.ci, pairs.cj
    kn, kt, kc, hp, ut, sig, nx, ny, h = pairs.kn, pairs.kt, pairs.kc, pairs.hp, pairs.ut, pairs.sig, pairs.nx, pairs.ny, pairs.h
    wrap, crit, thr, scomp, adh, slip = pairs.wrap, pairs.crit, pairs.thr, pairs.scomp, pairs.adh, pairs.slip
    nev = 0
    periodic = period_x > 0.0
    for k in range(np.uint64(k0), np.uint64(k1)):
        if skip_far and far[k] != 0:
            continue
        i = np.uint64(pi[k])
        j = np.uint64(pj[k])
        rx = x_ref[j, 0] - x_ref[i, 0]
        ry = x_ref[j, 1] - x_ref[i, 1]
        sx = u[j, 0] - u[i, 0]
        sy = u[j, 1] - u[i, 1]
        wk = 0.0
        if periodic:
            wk = image(rx + sx, period_x)
            rx -= period_x * wk
            if wk != 0.0 or wrap[k] != 0.0:
                r_ref[k] = math.sqrt(rx * rx + ry * ry)
                wrap[k] = wk
        dx = rx + sx
        dy = ry + sy
        r2 = dx * dx + dy * dy
        r = math.sqrt(r2)
        inv_r = 1.0 / r
        ex = dx * inv_r
        ey = dy * inv_r
        lk = linked[k]
        r0k = r0[k]
        if lk == 1:
            rr = r_ref[k]
            hk = (rr - r0k) + (2.0 * (rx * sx + ry * sy) + sx * sx + sy * sy) / (r + rr)
        else:
            hk = r - r0k
        nx[k] = ex
        ny[k] = ey
        h[k] = hk
        if lk == 1:
            theta[i] += ci[k] * hk
            theta[j] += cj[k] * hk
            c = crit[k]
            broken = False
            if c == CRIT_DISTANCE:
                broken = hk / r0k > thr[k]
            elif c == CRIT_NORMAL:
                broken = sig[k] > thr[k]
            elif c == CRIT_INTENSITY:
                broken = 0.5 * (sint[i] + sint[j]) > thr[k]
            elif c == CRIT_DP:
                a = scomp[k] / thr[k]
                s_int = 0.5 * (sint[i] + sint[j])
                s_m = 0.5 * (smean[i] + smean[j])
                broken = (a + 1.0) / SQRT3 * s_int + (a - 1.0) * s_m >= scomp[k]
            if broken:
                dh = hk - hp[k]
                ledger[L_BROKEN] += 0.5 * kn[k] * dh * dh + 0.5 * kt[k] * ut[k] * ut[k]
                hpc = min(hp[k], 0.0)
                hc = hk - hpc
                if hc < 0.0:
                    ledger[L_BROKEN] -= 0.5 * kc[k] * hc * hc
                linked[k] = 0
                hp[k] = hpc
                ut[k] = 0.0
                events[e0 + nev] = k
                nev += 1
            else:
                # total-formulation shear increment (THEORY.md T3a): the exact change of the
                # pair angle over the step times r0, minus the rotations times the reference
                # contact-point distances, so that ut = r0 (phi - phi_0) - q0_i rot_i - q0_j rot_j
                # is a function of the configuration and kt ut^2/2 the potential of the forces
                dvx = v[j, 0] - v[i, 0] - wk * period_rate
                dvy = v[j, 1] - v[i, 1]
                dphi = small_angle(dt * (dvy * dx - dvx * dy), r2 - dt * (dvx * dx + dvy * dy))
                wik = wi[k]
                ut[k] += r0k * (dphi - (wik * omg[i] + (1.0 - wik) * omg[j]) * dt)
        else:
            hc = hk - hp[k]
            if hc < 0.0:
                if adh[k] > 0.0 and sig[k] < -adh[k]:
                    linked[k] = 1
                    hp[k] = hk - kc[k] / kn[k] * hc
                    events[e0 + nev] = k
                    nev += 1
            elif ut[k] != 0.0 or slip[k] != 0:
                ledger[L_FRICTION] += 0.5 * kt[k] * ut[k] * ut[k]
                ut[k] = 0.0
                slip[k] = 0
    return nev


@njit(nogil=True, cache=True)
def pair_kinematics_regions(regions, bounds, region_far, far, far_pairs, counts, rows, far_events, aut, pairs,
                            period_x, period_rate, dt, events):
    """``pair_kinematics_range`` over the listed regions in order (index ``nreg``: the far pairs,
    ascending, events to ``far_events``); region r's event count to ``counts[r]``, its ledger
    sums to ``rows[r]``."""
    nreg = bounds.shape[0] - 1
    for s in range(regions.shape[0]):
        r = regions[s]
        if r < nreg:
            k0 = bounds[r]
            counts[r] = pair_kinematics_range(k0, bounds[r + 1], region_far[r] > 0, far, k0, aut, pairs, period_x,
                                              period_rate, dt, events, rows[r])
        else:
            nfar = 0
            for t in range(far_pairs.shape[0]):
                k = far_pairs[t]
                nfar += pair_kinematics_range(k, k + 1, False, far, nfar, aut, pairs, period_x, period_rate, dt,
                                              far_events, rows[nreg])
            counts[nreg] = nfar


@njit(nogil=True, cache=True)
def gather_events(events, bounds, counts, far_events):
    """Move the events of region r from ``events[bounds[r]:]`` into one ascending list (regions in
    order, then the far pairs' events, then sorted if there were any); returns the count."""
    nreg = bounds.shape[0] - 1
    nev = 0
    for r in range(nreg):
        for s in range(counts[r]):
            events[nev] = events[bounds[r] + s]
            nev += 1
    for s in range(counts[nreg]):
        events[nev] = far_events[s]
        nev += 1
    if counts[nreg] > 0:
        events[:nev] = np.sort(events[:nev])
    return nev


def pair_kinematics(aut: AutomatonArrays, pairs: PairArrays, period_x: float, period_rate: float, dt: float,
                    events: np.ndarray, ledger: np.ndarray, schedule: PairSchedule | None = None) -> int:
    """Pair geometry, shear increment, linked <-> unlinked switching and the areal strains
    ``aut.theta`` of the records ``aut`` and ``pairs`` (:mod:`discrete.records`).

    Switching uses the pair / automaton stresses of the previous step. Returns the number of
    pairs that switched (their indices, ascending, in ``events``). ``theta`` is accumulated over
    the pairs linked before switching; ``refresh_weights`` fixes the automata involved.
    Along a periodic x the pair joins i to the image ``x_j - wrap P`` of j, whose velocity is
    ``v_j - wrap dP/dt`` (``period_rate``, a period growing or shrinking in time).
    Positions are ``x_ref + u`` (THEORY.md T17): the centre difference is the reference difference
    D plus the displacement difference s, and a linked pair's stretch is
    ``h = (|D| - r0) + (2 D.s + s.s) / (r + |D|)``, whose round-off scales with s; ``|D|`` is the
    pair constant ``r_ref`` (``state.pair_constants``), one square root per pair and step.
    An unlinked contact that opens loses its stick-spring energy ``kt ut^2 / 2`` (booked as
    friction) and its slip state.

    Threads (THEORY.md T-threads): with ``schedule`` its regions, colour A on the threads, then
    colour B, then the far pairs in order; ledger sums per region, added in region order: bitwise
    independent of the thread count. Without, one region (ascending pairs, calling thread).
    """
    if schedule is None:
        schedule = serial_schedule(len(pairs.pi))
    nreg = schedule.nreg
    counts = np.zeros(nreg + 1, np.int64)
    rows = np.zeros((nreg + 1, N_LEDGER))
    far_events = np.empty(len(schedule.far_pairs), np.int64)
    aut.theta[:] = 0.0
    _run_colours(schedule, pair_kinematics_regions,
                 (schedule.bounds, schedule.region_far, schedule.far, schedule.far_pairs, counts, rows, far_events,
                  aut, pairs, float(period_x), float(period_rate), float(dt), events))
    total = rows.sum(axis=0)
    ledger[L_BROKEN] += total[L_BROKEN]
    ledger[L_FRICTION] += total[L_FRICTION]
    return int(gather_events(events, schedule.bounds, counts, far_events))


@njit(cache=True)
def refresh_weights(automata, adj_start, adj_pairs, pi, pj, linked, r0, S, wi, nx, ny, h, A,
                    area_fabric_tol, corrected, ci, cj, vol, finv, coverage):
    """Many-body weights of the given automata from their linked pairs (THEORY.md T6-T8).

    Love-Weber weights ``c0 = S q0 / (A r0)`` (q0 = wi r0, the contact point distance) give
    ``theta = tr(eps)`` when the contacts close the automaton (sum c0 r0 n n = I). Otherwise
    (free surface, broken bonds, coupling interface) and with ``corrected``: the weights are
    the least change of c0 with ``sum c r0 n n = I`` and the mean-stress volume ``V`` is the
    least-squares fit of ``V c = A c0`` on the pairs towards complete neighbours. Also
    ``finv``: inverse of the contact fabric ``sum S q0 n n`` for the automaton stress, zero when the
    fabric's least eigenvalue (per unit area) is below ``FABRIC_MIN`` (T16).
    """
    for a in range(automata.shape[0]):
        i = automata[a]
        m00 = 0.0
        m11 = 0.0
        m01 = 0.0
        for s in range(adj_start[i], adj_start[i + 1]):
            k = adj_pairs[s]
            if linked[k] != 1:
                continue
            q0 = wi[k] * r0[k] if pi[k] == i else (1.0 - wi[k]) * r0[k]
            c0 = S[k] * q0 / A[i]
            m00 += c0 * nx[k] * nx[k]
            m11 += c0 * ny[k] * ny[k]
            m01 += c0 * nx[k] * ny[k]
        det = m00 * m11 - m01 * m01
        fabric_min = 0.5 * (m00 + m11) - math.sqrt(0.25 * (m00 - m11) ** 2 + m01 * m01)
        if fabric_min > FABRIC_MIN:
            finv[i, 0] = m11 / det / A[i]
            finv[i, 1] = -m01 / det / A[i]
            finv[i, 2] = m00 / det / A[i]
        else:
            finv[i, 0] = 0.0
            finv[i, 1] = 0.0
            finv[i, 2] = 0.0
        coverage[i] = 0.5 * (m00 + m11)
        complete = (abs(m00 - 1.0) < area_fabric_tol and abs(m11 - 1.0) < area_fabric_tol
                    and abs(m01) < area_fabric_tol)
        # Gram matrix of the constraint rows (nx^2, ny^2, nx ny) over the linked pairs
        g = np.zeros((3, 3))
        for s in range(adj_start[i], adj_start[i + 1]):
            k = adj_pairs[s]
            if linked[k] != 1:
                continue
            b0 = nx[k] * nx[k] * r0[k]
            b1 = ny[k] * ny[k] * r0[k]
            b2 = nx[k] * ny[k] * r0[k]
            g[0, 0] += b0 * b0
            g[0, 1] += b0 * b1
            g[0, 2] += b0 * b2
            g[1, 1] += b1 * b1
            g[1, 2] += b1 * b2
            g[2, 2] += b2 * b2
        g[1, 0] = g[0, 1]
        g[2, 0] = g[0, 2]
        g[2, 1] = g[1, 2]
        use_fit = corrected and not complete and abs(np.linalg.det(g)) > 1e-30 * (g[0, 0] + g[1, 1]) ** 3
        mu = np.zeros(3)
        if use_fit:
            rhs = np.array([1.0 - m00, 1.0 - m11, -m01])
            mu = np.linalg.solve(g, rhs)
        if use_fit:
            # keep the fit only if it stays a moderate change of the Love-Weber weights
            c0max = 0.0
            dcmax = 0.0
            for s in range(adj_start[i], adj_start[i + 1]):
                k = adj_pairs[s]
                if linked[k] != 1:
                    continue
                q0 = wi[k] * r0[k] if pi[k] == i else (1.0 - wi[k]) * r0[k]
                c0 = S[k] * q0 / (A[i] * r0[k])
                dc = (mu[0] * nx[k] * nx[k] + mu[1] * ny[k] * ny[k] + mu[2] * nx[k] * ny[k]) * r0[k]
                c0max = max(c0max, c0)
                dcmax = max(dcmax, abs(dc))
            if dcmax > 1.5 * c0max:
                use_fit = False
        scale = 1.0
        num = 0.0
        den = 0.0
        num_all = 0.0
        den_all = 0.0
        for s in range(adj_start[i], adj_start[i + 1]):
            k = adj_pairs[s]
            q0 = wi[k] * r0[k] if pi[k] == i else (1.0 - wi[k]) * r0[k]
            c0 = S[k] * q0 / (A[i] * r0[k])
            if linked[k] != 1:
                c = 0.0
            elif use_fit:
                c = c0 + mu[0] * nx[k] * nx[k] * r0[k] + mu[1] * ny[k] * ny[k] * r0[k] \
                    + mu[2] * nx[k] * ny[k] * r0[k]
            else:
                c = c0 * scale
            other = pair_end(k, i, pi, pj, ci, cj)[0]
            if pi[k] == i:
                ci[k] = c
            else:
                cj[k] = c
            if linked[k] == 1:
                num_all += A[i] * c0 * c
                den_all += c * c
                if coverage[other] > 1.0 - area_fabric_tol:
                    num += A[i] * c0 * c
                    den += c * c
        if complete or not corrected or not use_fit:
            vol[i] = A[i]
        elif den > 0.0:
            vol[i] = num / den
        elif den_all > 0.0:
            vol[i] = num_all / den_all
        else:
            vol[i] = 0.0
        vol[i] = min(max(vol[i], 0.0), A[i])


@njit(nogil=True, cache=True)
def areal_strain_range(a0, a1, automata, adj, pairs, theta):
    """``areal_strain`` of ``automata[a0:a1]``."""
    pi, pj, linked, ci, cj, h = pairs.pi, pairs.pj, pairs.linked, pairs.ci, pairs.cj, pairs.h
    for a in range(a0, a1):
        i = automata[a]
        th = 0.0
        for s in range(adj.start[i], adj.start[i + 1]):
            k = adj.pairs[s]
            if linked[k] == 1:
                th += pair_end(k, i, pi, pj, ci, cj)[1] * h[k]
        theta[i] = th


def areal_strain(automata: np.ndarray, adj: Adjacency, pairs: PairArrays, theta: np.ndarray) -> None:
    """theta_i = sum over linked pairs of c_ik h_k (T1; ascending adjacency order), for the given
    (distinct) automata; threads over contiguous shares of ``automata`` (each writes its own)."""
    shares = threads.split(len(automata), min(threads.get_threads(), -(-len(automata) // BLOCK)))
    threads.run([(areal_strain_range, (a0, a1, automata, adj, pairs, theta)) for a0, a1 in shares])


@njit(nogil=True, cache=True)
def mean_stress_energy_blocks(b0, b1, lam_eff, vol, dmg, theta, part):
    """``sum_i lam_i (1 - D_i) V_i theta_i^2 / 2`` over the automata of the blocks b0 <= b < b1 of
    ``BLOCK`` automata to ``part[b]``."""
    n = theta.shape[0]
    for b in range(b0, b1):
        e = 0.0
        for i in range(b * BLOCK, min(b * BLOCK + BLOCK, n)):
            e += 0.5 * lam_eff[i] * (1.0 - dmg[i]) * vol[i] * theta[i] * theta[i]
        part[b] = e


def mean_stress_energy(lam_eff, vol, dmg, theta) -> float:
    """Energy of the many-body term, sum_i lam_i (1 - D_i) V_i theta_i^2 / 2 (THEORY.md T3).
    Threads: contiguous shares of fixed blocks of ``BLOCK`` automata, partial sums added in block
    order (THEORY.md T-threads)."""
    nblock = -(-len(theta) // BLOCK)
    part = np.zeros(nblock)
    threads.run([(mean_stress_energy_blocks, (b0, b1, lam_eff, vol, dmg, theta, part))
                 for b0, b1 in threads.split(nblock, threads.get_threads())])
    return float(part.sum())


@njit(nogil=True, cache=True)
def clear_force_sums_blocks(b0, b1, sums, dashpots):
    """Zero the force, torque and ``tsum`` rows (and with ``dashpots`` the dashpot sums) of the
    automata of the blocks b0 <= b < b1 of ``BLOCK`` automata."""
    f, trq, fd, td, ts = sums.force, sums.torque, sums.dash_force, sums.dash_torque, sums.tsum
    n = f.shape[0]
    for b in range(b0, b1):
        for i in range(b * BLOCK, min(b * BLOCK + BLOCK, n)):
            f[i, 0] = 0.0
            f[i, 1] = 0.0
            trq[i] = 0.0
            if dashpots:
                fd[i, 0] = 0.0
                fd[i, 1] = 0.0
                td[i] = 0.0
            if ts.shape[0]:
                for c in range(4):
                    ts[i, c] = 0.0


def clear_force_sums(sums: ForceSums, dashpots: bool) -> None:
    """Zero the sums ``pair_forces`` adds to (``tsum`` has every automaton's row or none), on the
    threads over fixed blocks of automata: a serial fill of 16 MB per step at 200k automata does not scale."""
    nblock = -(-len(sums.force) // BLOCK)
    threads.run([(clear_force_sums_blocks, (b0, b1, sums, bool(dashpots)))
                 for b0, b1 in threads.split(nblock, threads.get_threads())])


@njit(nogil=True, cache=True)
def pair_forces_range(k0, k1, skip_far, far, mode, damping, images, aut, pairs, sums, dt, period_rate, ledger):
    """``pair_forces`` of the pairs k0 <= k < k1 (far ones left out with ``skip_far``) of the records
    ``aut``, ``pairs``, adding to ``sums`` (:mod:`discrete.records`): the force on i
    ``(fn + f_dn) n + (gr ft + f_dt) t`` (on j the opposite), torques ``a_i ft + q_ij f_dt`` and
    ``a_j ft + q_ji f_dt``; linked (T1-T4, T3a): ``fn = f_d kn (h - hp) + p_i V_i c_i + p_j V_j c_j``
    (``p = lam (1 - D) theta``, ``f_d = 1 - (D_i + D_j)/2``), ``ft = f_d kt ut``, ``gr = r0 / (r0 + h)``,
    ``a = q0 = w r0``; unlinked in contact: ``fn = kc h``, ``ft`` the stick-slip spring (C2-C3), ``gr = 1``,
    ``a = q``; dashpots ``f_dn = S (eta1 v_n + eta2 v_n |v_n|)``, ``f_dt = S (zeta1 v_t + zeta2 v_t |v_t|)``
    (0 while slipping). ``ledger`` is this region's row (its elastic pair energy is added to the row's slot).
    ``damping`` 0: no dashpots (eta, zeta not read), 1: linear ones only (eta2, zeta2 not read),
    2: linear and quadratic; ``images`` 0: ``wrap`` not read (no image velocity)."""
    v, omg, d, theta, lam_eff, vol, gmod = aut.v, aut.omg, aut.size, aut.theta, aut.lam_eff, aut.vol, aut.gmod
    dmg, mret, smean = aut.damage, aut.return_factor, aut.mean_stress
    pi, pj, linked, r0, S, wi, ci, cj = pairs.pi, pairs.pj, pairs.linked, pairs.r0, pairs.S, pairs.wi, pairs.ci, pairs.cj
    kn, kt, kc, mu, mus, vw = pairs.kn, pairs.kt, pairs.kc, pairs.mu, pairs.mus, pairs.vw
    eta1, eta2, zeta1, zeta2 = pairs.eta1, pairs.eta2, pairs.zeta1, pairs.zeta2
    hp, ut, sig, tau, qi, qj = pairs.hp, pairs.ut, pairs.sig, pairs.tau, pairs.qi, pairs.qj
    nx, ny, h, wrap, slip = pairs.nx, pairs.ny, pairs.h, pairs.wrap, pairs.slip
    f, trq, fdash, tdash, tsum = sums.force, sums.torque, sums.dash_force, sums.dash_torque, sums.tsum
    e_pair = 0.0
    e_damp = 0.0
    for k in range(np.uint64(k0), np.uint64(k1)):
        if skip_far and far[k] != 0:
            continue
        i = np.uint64(pi[k])
        j = np.uint64(pj[k])
        ex = nx[k]
        ey = ny[k]
        hk = h[k]
        lk = linked[k]
        Sk = S[k]
        fn = 0.0
        ft = 0.0
        coulomb = False
        if lk == 1:
            r0k = r0[k]
            d_i = dmg[i]
            d_j = dmg[j]
            fd = 1.0 - 0.5 * (d_i + d_j)
            pm_i = lam_eff[i] * (1.0 - d_i) * theta[i]
            pm_j = lam_eff[j] * (1.0 - d_j) * theta[j]
            knk = fd * kn[k]
            ktk = fd * kt[k]
            hpk = hp[k]
            utk = ut[k]
            fn = knk * (hk - hpk) + pm_i * vol[i] * ci[k] + pm_j * vol[j] * cj[k]
            ft = ktk * utk
            if mode == 1:
                mi = mret[i]
                mj = mret[j]
                if mi < 1.0 or mj < 1.0:
                    s_k = fn / Sk
                    t_k = ft / Sk
                    ds = 0.5 * ((1.0 - mi) * (s_k - smean[i]) + (1.0 - mj) * (s_k - smean[j]))
                    dtau = 0.5 * ((1.0 - mi) + (1.0 - mj)) * t_k
                    dh0 = hk - hpk
                    u0 = utk
                    hpk += ds * Sk / knk
                    utk -= dtau * Sk / ktk
                    hp[k] = hpk
                    ut[k] = utk
                    dh1 = hk - hpk
                    ledger[L_PLASTIC] += 0.5 * knk * (dh0 * dh0 - dh1 * dh1) \
                        + 0.5 * ktk * (u0 * u0 - utk * utk)
                    fn -= ds * Sk
                    ft -= dtau * Sk
            ai = r0k * wi[k]
            if mode != 0:
                dh = hk - hpk
                e_pair += 0.5 * knk * dh * dh + 0.5 * ktk * utk * utk
                eps_i = (fn / Sk - pm_i) / (2.0 * gmod[i] * fd)
                qa = ai * (1.0 + eps_i)
                qb = r0k + hk - qa
                qi[k] = qa
                qj[k] = qb
            else:
                qa = qi[k]
                qb = qj[k]
            # gradient of kt ut^2/2 (T3a): force kt ut r0/r along t, torques kt ut q0
            gr = r0k / (r0k + hk)
            aj = r0k - ai
        elif hk < hp[k]:
            hc = hk - hp[k]
            fn = kc[k] * hc
            if mode != 0:
                qa = 0.5 * d[i] + wi[k] * (hk + r0[k] - 0.5 * (d[i] + d[j]))
                qb = r0[k] + hk - qa
                qi[k] = qa
                qj[k] = qb
                dvx = v[j, 0] - v[i, 0]
                if images:
                    dvx -= wrap[k] * period_rate
                vs = -dvx * ey + (v[j, 1] - v[i, 1]) * ex - (omg[i] * qa + omg[j] * qb)
                u1, s1, e_fric = stick_slip(ut[k], ut[k] + vs * dt, kt[k], -fn, mus[k], mu[k], vw[k], vs,
                                            slip[k])
                ut[k] = u1
                slip[k] = s1
                coulomb = s1 == 1
                ledger[L_FRICTION] += e_fric
                e_pair += 0.5 * kc[k] * hc * hc + 0.5 * kt[k] * u1 * u1
            else:
                qa = qi[k]
                qb = qj[k]
            ft = kt[k] * ut[k]
            gr = 1.0
            ai = qa
            aj = qb
        else:
            if mode != 0:
                sig[k] = 0.0
                tau[k] = 0.0
            continue
        fx = fn * ex - gr * ft * ey
        fy = fn * ey + gr * ft * ex
        if mode == 0 or mode == 2:
            a = qa
            b = qb
            tsum[i, 0] += a * ex * fx
            tsum[i, 1] += a * ex * fy
            tsum[i, 2] += a * ey * fx
            tsum[i, 3] += a * ey * fy
            tsum[j, 0] += b * ex * fx
            tsum[j, 1] += b * ex * fy
            tsum[j, 2] += b * ey * fx
            tsum[j, 3] += b * ey * fy
        if mode == 0:
            continue
        sig[k] = fn / Sk
        tau[k] = ft / Sk
        fdn = 0.0
        fdt = 0.0
        if damping:
            dvx = v[j, 0] - v[i, 0]
            if images:
                dvx -= wrap[k] * period_rate
            dvy = v[j, 1] - v[i, 1]
            vn = dvx * ex + dvy * ey
            vt = -dvx * ey + dvy * ex - (omg[i] * qa + omg[j] * qb)
            if damping == 2:
                fdn = Sk * (eta1[k] * vn + eta2[k] * vn * abs(vn))
                if not coulomb:
                    fdt = Sk * (zeta1[k] * vt + zeta2[k] * vt * abs(vt))
            else:
                fdn = Sk * (eta1[k] * vn)
                if not coulomb:
                    fdt = Sk * (zeta1[k] * vt)
            e_damp += 0.5 * (fdn * vn + fdt * vt) * dt
        fn += fdn
        fts = gr * ft + fdt
        fx = fn * ex - fts * ey
        fy = fn * ey + fts * ex
        f[i, 0] += fx
        f[i, 1] += fy
        f[j, 0] -= fx
        f[j, 1] -= fy
        trq[i] += ai * ft + qa * fdt
        trq[j] += aj * ft + qb * fdt
        if fdn != 0.0 or fdt != 0.0:
            dfx = fdn * ex - fdt * ey
            dfy = fdn * ey + fdt * ex
            fdash[i, 0] += dfx
            fdash[i, 1] += dfy
            fdash[j, 0] -= dfx
            fdash[j, 1] -= dfy
            tdash[i] += qa * fdt
            tdash[j] += qb * fdt
            if images and wrap[k] != 0.0:
                ledger[R_DASH_WRAP] += wrap[k] * dfx
    ledger[L_ELASTIC_PAIR] += e_pair
    ledger[L_DAMP] += e_damp


@njit(nogil=True, cache=True)
def pair_forces_regions(regions, bounds, region_far, far, far_pairs, rows, mode, damping, images, aut, pairs, sums, dt,
                        period_rate):
    """``pair_forces_range`` over the listed regions in order (index ``nreg``: the far pairs,
    ascending); region r's ledger sums to ``rows[r]``."""
    nreg = bounds.shape[0] - 1
    for s in range(regions.shape[0]):
        r = regions[s]
        if r < nreg:
            pair_forces_range(bounds[r], bounds[r + 1], region_far[r] > 0, far, mode, damping, images, aut, pairs, sums,
                              dt, period_rate, rows[r])
        else:
            for t in range(far_pairs.shape[0]):
                k = far_pairs[t]
                pair_forces_range(k, k + 1, False, far, mode, damping, images, aut, pairs, sums, dt, period_rate,
                                  rows[nreg])


def damping_kind(eta1, eta2, zeta1, zeta2) -> int:
    """0 when no pair has a dashpot, 1 when all are linear (``eta2 = zeta2 = 0``), else 2."""
    if eta2.any() or zeta2.any():
        return 2
    return 1 if eta1.any() or zeta1.any() else 0


def pair_forces(mode: int, aut: AutomatonArrays, pairs: PairArrays, sums: ForceSums, dt: float, period_rate: float,
                ledger: np.ndarray, schedule: PairSchedule | None = None, damping: int | None = None,
                moving_images: bool = True) -> float:
    """Pair stresses and forces of the records ``aut`` and ``pairs``, added to ``sums``
    (:mod:`discrete.records`).

    mode 0: trial elastic stresses only, accumulate the Love-Weber sums ``sums.tsum``.
    mode 1: radial return with the automaton factors ``mret`` (THEORY.md T9) of each linked pair's
    stress towards the automata's return centres, passed as ``aut.mean_stress`` in this mode
    (discrete/plasticity.py, T9a), then forces.
    mode 2: forces, accumulate ``tsum`` (elastic path); mode 3: forces only (elastic path).
    Forces/torques are added to ``sums.force``/``torque``, their dashpot parts (modes 1-3) also to
    ``dash_force``/``dash_torque`` (for the second half of the dashpot work, ``dashpots.dashpot_power``, T15);
    returns ``sum_k wrap_k (f_dn n_x - f_dt n_y)`` (the dashpots against the periodic image
    velocity), ledger slots accumulate (the elastic pair energy slot is set, modes 1-3).
    Threads (THEORY.md T-threads): with ``schedule`` its regions (per pair: ``pair_forces_range``),
    colour A on the threads, then colour B (the regions of one colour add to disjoint automata),
    then the far pairs in order; ledger sums per region, added in region order. Without, one
    region (ascending pairs, calling thread).
    ``damping``: ``damping_kind(eta2, zeta2, eta1, zeta1)`` of the pairs (callers cache it per pair
    list; ``None``: computed here); ``moving_images`` False: the period does not change in time, the
    image velocity ``wrap dP/dt`` is zero and ``wrap`` is not read.
    """
    if mode not in (0, 1, 2, 3):
        raise ValueError(f"pair_forces: mode {mode!r} is not one of 0 (trial), 1 (return), 2 (forces + tsum), "
                         f"3 (forces)")
    if schedule is None:
        schedule = serial_schedule(len(pairs.pi))
    if damping is None:
        damping = damping_kind(pairs.eta1, pairs.eta2, pairs.zeta1, pairs.zeta2)
    if damping not in (0, 1, 2):
        raise ValueError(f"pair_forces: damping {damping!r} is not one of 0 (none), 1 (linear), 2 (quadratic)")
    rows = np.zeros((schedule.nreg + 1, N_ROW))
    _run_colours(schedule, pair_forces_regions,
                 (schedule.bounds, schedule.region_far, schedule.far, schedule.far_pairs, rows, int(mode),
                  int(damping), int(bool(moving_images)), aut, pairs, sums, float(dt), float(period_rate)))
    total = rows.sum(axis=0)
    ledger[L_DAMP] += total[L_DAMP]
    ledger[L_FRICTION] += total[L_FRICTION]
    ledger[L_PLASTIC] += total[L_PLASTIC]
    if mode != 0:
        ledger[L_ELASTIC_PAIR] = total[L_ELASTIC_PAIR]
    return float(total[R_DASH_WRAP])


@njit(nogil=True, cache=True)
def automaton_response_range(i0, i1, tsum, finv, mat, props, A, dmg, epsp, stress, sint, smean, mret,
                             do_return, ledger):
    """``automaton_response`` of the automata i0 <= i < i1 (writes only their entries;
    ``ledger`` is this block's row)."""
    for i in range(np.uint64(i0), np.uint64(i1)):
        a = finv[i, 0]
        b = finv[i, 1]
        c = finv[i, 2]
        t00 = tsum[i, 0]
        t01 = tsum[i, 1]
        t10 = tsum[i, 2]
        t11 = tsum[i, 3]
        sxx = a * t00 + b * t10
        syy = b * t01 + c * t11
        sxy = 0.5 * ((a * t01 + b * t11) + (b * t00 + c * t10))
        sm = 0.5 * (sxx + syy)
        half = 0.5 * (sxx - syy)
        si = SQRT3 * math.sqrt(half * half + sxy * sxy)
        mfac = 1.0
        half_tr = 0.5 * (a + c)
        finv_max = A[i] * (half_tr + math.sqrt((0.5 * (a - c)) ** 2 + b * b))
        if do_return and finv_max <= 1.0 / RETURN_FABRIC_MIN:
            m = mat[i]
            resp = int(props[m, RESP])
            gm = props[m, G] * (1.0 - dmg[i])
            if resp == 2 or resp == 3:
                sy = props[m, SY] + props[m, HARD] * epsp[i]
                if si > sy:
                    dep = (si - sy) / (3.0 * gm + props[m, HARD])
                    epsp[i] += dep
                    mfac = (props[m, SY] + props[m, HARD] * epsp[i]) / si
            if resp == 1 or resp == 3:
                g0 = props[m, G]
                e_int = mfac * si / (3.0 * gm)
                e_d = props[m, SD] / (3.0 * g0)
                if e_int > e_d:
                    s_env = props[m, SD] + props[m, HD] * (e_int - e_d)
                    dnew = 1.0 - s_env / (3.0 * g0 * e_int)
                    if dnew > 0.99:
                        dnew = 0.99
                    if dnew > dmg[i]:
                        dev2 = mfac * mfac * (half * half + sxy * sxy)
                        lam = props[m, LAM]
                        w_el = A[i] * (dev2 / (2.0 * gm) + sm * sm / (2.0 * (lam + g0) * (1.0 - dmg[i])))
                        ledger[L_DEGRADATION] += w_el * (dnew - dmg[i]) / (1.0 - dmg[i])
                        dmg[i] = dnew
        mret[i] = mfac
        stress[i, 0] = sm + mfac * half
        stress[i, 1] = sm - mfac * half
        stress[i, 2] = mfac * sxy
        sint[i] = mfac * si
        smean[i] = sm


@njit(nogil=True, cache=True)
def automaton_response_blocks(b0, b1, tsum, finv, mat, props, A, dmg, epsp, stress, sint, smean, mret, do_return,
                              rows):
    """``automaton_response_range`` of the blocks b0 <= b < b1 of ``BLOCK`` automata, block b's
    ledger sums to ``rows[b]``."""
    n = tsum.shape[0]
    for b in range(b0, b1):
        i0 = b * BLOCK
        automaton_response_range(i0, min(i0 + BLOCK, n), tsum, finv, mat, props, A, dmg, epsp, stress, sint,
                                 smean, mret, do_return, rows[b])


def automaton_response(tsum, finv, mat, props, A, dmg, epsp, stress, sint, smean, mret, do_return,
                       ledger) -> None:
    """Automaton stress (fabric-corrected Love-Weber average, THEORY.md T10), stress intensity,
    mean stress; with ``do_return`` the plastic radial-return factor and degradation damage
    (fig. 1.6 b-d). Threads: contiguous shares of fixed blocks of automata, the degradation
    energy summed per block, added in block order (THEORY.md T-threads)."""
    nblock = -(-len(tsum) // BLOCK)
    rows = np.zeros((nblock, N_LEDGER))
    threads.run([(automaton_response_blocks, (b0, b1, tsum, finv, mat, props, A, dmg, epsp, stress, sint, smean,
                                              mret, bool(do_return), rows))
                 for b0, b1 in threads.split(nblock, threads.get_threads())])
    ledger[L_DEGRADATION] += rows[:, L_DEGRADATION].sum()
