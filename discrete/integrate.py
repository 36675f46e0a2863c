"""Leapfrog (central difference) integration, walls and the stable step (docs/DESIGN.md sections 3-4).

``v^{n+1/2} = v^{n-1/2} + dt F^n / m``, ``x^{n+1} = x^n + dt v^{n+1/2}``; the same for the
rotation with the moment of inertia. The kinetic energy at step n is the leapfrog one,
``m v^{n-1/2} . v^{n+1/2} / 2``, which with the elastic energy at x^n is conserved exactly
by the scheme for a linear system.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

from .forces import BLOCK, L_DAMP, L_MASSDAMP, L_WORK, L_WORK_PENDING, N_LEDGER
from .periodic import image
from .records import pair_end
from . import threads

FREE, FIXED, VELOCITY, FORCE, COUPLED = 0, 1, 2, 3, 4
FLAG_NAMES = {"free": FREE, "fixed": FIXED, "velocity": VELOCITY, "force": FORCE, "coupled": COUPLED}


def boundary_values(aut, velocity_sets, force_sets, time: float, dt: float, has_force_sets: bool) -> None:
    """Prescribed values of one step: ``vpres`` of the velocity sets at the mid-step time
    ``t + dt/2`` (the leapfrog velocity v^(n+1/2) they hold), ``force_ext`` of the force sets at t
    (each component's total spread by the set's ``share``). ``velocity_sets``: (rows, [(component,
    fn)]); ``force_sets``: (rows, [(component, fn)], share), rows into ``aut``'s arrays;
    ``has_force_sets``: the engine has force sets (anywhere: a rank whose share is empty still
    clears its ``force_ext``)."""
    th = time + 0.5 * dt
    for rows, comps in velocity_sets:
        for c, fn in comps:
            aut.vpres[rows, c] = fn(th)
    if has_force_sets:
        aut.force_ext[:] = 0.0
        for rows, comps, share in force_sets:
            for c, fn in comps:
                aut.force_ext[rows, c] += fn(time) * share


@njit(nogil=True, cache=True)
def first_nonfinite_range(i0, i1, f, fext, trq, v, omg, m, J, dt):
    """``first_nonfinite`` over the automata i0 <= i < i1."""
    for i in range(np.uint64(i0), np.uint64(i1)):
        a = v[i, 0] + dt * (f[i, 0] + fext[i, 0]) / m[i]
        b = v[i, 1] + dt * (f[i, 1] + fext[i, 1]) / m[i]
        c = omg[i] + dt * trq[i] / J[i]
        if not (math.isfinite(a) and math.isfinite(b) and math.isfinite(c)):
            return np.int64(i)
    return -1


@njit(nogil=True, cache=True)
def first_nonfinite_blocks(b0, b1, f, fext, trq, v, omg, m, J, dt, first):
    """``first_nonfinite_range`` of the blocks b0 <= b < b1 of ``BLOCK`` automata to ``first[b]``."""
    n = f.shape[0]
    for b in range(b0, b1):
        first[b] = first_nonfinite_range(b * BLOCK, min(b * BLOCK + BLOCK, n), f, fext, trq, v, omg, m, J, dt)


def first_nonfinite(f, fext, trq, v, omg, m, J, dt) -> int:
    """Index of the first automaton whose force or next velocity is not finite, else -1
    (threads: per fixed block, the first block with one wins)."""
    nblock = -(-len(f) // BLOCK)
    first = np.empty(nblock, np.int64)
    threads.run([(first_nonfinite_blocks, (b0, b1, f, fext, trq, v, omg, m, J, float(dt), first))
                 for b0, b1 in threads.split(nblock, threads.get_threads())])
    bad = np.flatnonzero(first >= 0)
    return int(first[bad[0]]) if len(bad) else -1


@njit(nogil=True, cache=True)
def leapfrog_range(i0, i1, dt, x, x_ref, u, v, rot, omg, m, J, f, trq, fext, cons, vpres, flag, alpha, ke, ledger):
    """``leapfrog`` of the automata i0 <= i < i1 (writes only their entries; ``ke`` and
    ``ledger`` are this block's rows)."""
    k_t = 0.0
    k_r = 0.0
    work = 0.0
    work_new = 0.0
    dmass = 0.0
    ca = 0.5 * alpha * dt
    for i in range(np.uint64(i0), np.uint64(i1)):
        if flag[i] == 4:
            continue
        mi = m[i]
        for c in range(2):
            vo = v[i, c]
            if cons[i, c]:
                vn = vpres[i, c]
                reaction = mi * (vn - vo) / dt - f[i, c]
                work += reaction * 0.5 * (vo + vn) * dt
                work_new += reaction * 0.5 * vn * dt
            else:
                force = f[i, c] + fext[i, c]
                vn = ((1.0 - ca) * vo + dt * force / mi) / (1.0 + ca)
                vm = 0.5 * (vo + vn)
                dmass += alpha * mi * vm * vm * dt
                work += fext[i, c] * vm * dt
                work_new += fext[i, c] * 0.5 * vn * dt
            k_t += 0.5 * mi * vo * vn
            v[i, c] = vn
            u[i, c] += dt * vn
            x[i, c] = x_ref[i, c] + u[i, c]
        wo = omg[i]
        if cons[i, 2]:
            wn = vpres[i, 2]
            reaction_t = J[i] * (wn - wo) / dt - trq[i]
            work += reaction_t * 0.5 * (wo + wn) * dt
            work_new += reaction_t * 0.5 * wn * dt
        else:
            wn = ((1.0 - ca) * wo + dt * trq[i] / J[i]) / (1.0 + ca)
            wm = 0.5 * (wo + wn)
            dmass += alpha * J[i] * wm * wm * dt
        k_r += 0.5 * J[i] * wo * wn
        omg[i] = wn
        rot[i] += dt * wn
    ke[0] = k_t
    ke[1] = k_r
    ledger[L_WORK] += work
    ledger[L_WORK_PENDING] = work_new
    ledger[L_MASSDAMP] += dmass


@njit(nogil=True, cache=True)
def leapfrog_blocks(b0, b1, dt, x, x_ref, u, v, rot, omg, m, J, f, trq, fext, cons, vpres, flag, alpha, kes, rows):
    """``leapfrog_range`` of the blocks b0 <= b < b1 of ``BLOCK`` automata, block b's energies
    to ``kes[b]`` and ``rows[b]``."""
    n = x.shape[0]
    for b in range(b0, b1):
        i0 = b * BLOCK
        leapfrog_range(i0, min(i0 + BLOCK, n), dt, x, x_ref, u, v, rot, omg, m, J, f, trq, fext, cons, vpres, flag,
                       alpha, kes[b], rows[b])


def leapfrog(dt, x, x_ref, u, v, rot, omg, m, J, f, trq, fext, cons, vpres, flag, alpha, ke, ledger) -> None:
    """One leapfrog step; constrained components take ``vpres`` (velocity at n+1/2) and the
    work of their reaction goes to the external-work slot, as does that of ``fext``: the work
    F^n (v^{n-1/2} + v^{n+1/2}) dt / 2, whose second half belongs after t_n and is kept in the
    pending slot (the balance at t_n, with the leapfrog kinetic energy, excludes it).
    Mass-proportional damping ``alpha`` (1/s) is integrated implicitly (trapezoidal). The
    displacement ``u`` is integrated, the position follows as ``x = x_ref + u`` (THEORY.md T17).
    Threads: contiguous shares of fixed blocks of automata, the energies summed per block and
    added in block order (THEORY.md T-threads)."""
    nblock = -(-len(x) // BLOCK)
    kes = np.zeros((nblock, 2))
    rows = np.zeros((nblock, N_LEDGER))
    threads.run([(leapfrog_blocks, (b0, b1, float(dt), x, x_ref, u, v, rot, omg, m, J, f, trq, fext, cons, vpres, flag,
                                    float(alpha), kes, rows))
                 for b0, b1 in threads.split(nblock, threads.get_threads())])
    k = kes.sum(axis=0)
    total = rows.sum(axis=0)
    ke[0] = k[0]
    ke[1] = k[1]
    ledger[L_WORK] += total[L_WORK]
    ledger[L_MASSDAMP] += total[L_MASSDAMP]
    ledger[L_WORK_PENDING] = total[L_WORK_PENDING]


@njit(nogil=True, cache=True)
def wall_forces_range(i0, i1, walls, x, v, d, f, dt, ledger):
    """``wall_forces`` on the automata i0 <= i < i1 (``ledger`` is this block's row)."""
    e = 0.0
    for w in range(walls.shape[0]):
        px, py, wx, wy, k, c = walls[w, 0], walls[w, 1], walls[w, 2], walls[w, 3], walls[w, 4], walls[w, 5]
        for i in range(np.uint64(i0), np.uint64(i1)):
            g = 0.5 * d[i] - ((x[i, 0] - px) * wx + (x[i, 1] - py) * wy)
            if g > 0.0:
                vn = v[i, 0] * wx + v[i, 1] * wy
                fw = k * g - c * vn
                f[i, 0] += fw * wx
                f[i, 1] += fw * wy
                e += 0.5 * k * g * g
                ledger[L_DAMP] += c * vn * vn * dt
    return e


@njit(nogil=True, cache=True)
def wall_forces_blocks(b0, b1, walls, x, v, d, f, dt, part, rows):
    """``wall_forces_range`` of the blocks b0 <= b < b1 of ``BLOCK`` automata, block b's
    energy to ``part[b]``, its damping to ``rows[b]``."""
    n = x.shape[0]
    for b in range(b0, b1):
        part[b] = wall_forces_range(b * BLOCK, min(b * BLOCK + BLOCK, n), walls, x, v, d, f, dt, rows[b])


def wall_forces(walls, x, v, d, f, dt, ledger) -> float:
    """Elastic / viscoelastic half-plane walls: row (px, py, nx, ny, k, c); an automaton whose
    disc crosses the wall line gets ``(k g - c v.n) n`` with g the penetration depth.
    Returns the elastic wall energy ``sum k g^2 / 2``. Threads: contiguous shares of fixed
    blocks of automata (each adds its walls in wall order), energies per block, blocks in order."""
    if len(walls) == 0:
        return 0.0
    nblock = -(-len(x) // BLOCK)
    part = np.zeros(nblock)
    rows = np.zeros((nblock, N_LEDGER))
    threads.run([(wall_forces_blocks, (b0, b1, walls, x, v, d, f, float(dt), part, rows))
                 for b0, b1 in threads.split(nblock, threads.get_threads())])
    ledger[L_DAMP] += rows[:, L_DAMP].sum()
    return float(part.sum())


@njit(cache=True)
def stiffness_rows(m, J, pi, pj, kn, kt, kc, linked, ci, cj, nx, ny, lam_eff, vol, r_arm_i, r_arm_j,
                   adj_start, adj_pairs):
    """Per-automaton rows of the Gershgorin-type bound of omega_max^2 of M^-1 K (THEORY.md T11),
    walls left out: the sum, over the pair elements and many-body elements touching the
    automaton, of the element's largest eigenvalue with the full masses."""
    n = m.shape[0]
    row = np.zeros(n)
    for k in range(pi.shape[0]):
        i = pi[k]
        j = pj[k]
        knk = max(kn[k], kc[k])
        inv = 1.0 / m[i] + 1.0 / m[j]
        lam_e = knk * inv + kt[k] * (inv + r_arm_i[k] ** 2 / J[i] + r_arm_j[k] ** 2 / J[j])
        row[i] += lam_e
        row[j] += lam_e
    for i in range(n):
        sx = 0.0
        sy = 0.0
        s2 = 0.0
        for s in range(adj_start[i], adj_start[i + 1]):
            k = adj_pairs[s]
            if linked[k] != 1:
                continue
            other, c = pair_end(k, i, pi, pj, ci, cj)
            side = -1.0 if pi[k] == i else 1.0
            sx += side * c * nx[k]
            sy += side * c * ny[k]
            s2 += c * c / m[other]
        lam_e = lam_eff[i] * vol[i] * ((sx * sx + sy * sy) / m[i] + s2)
        row[i] += lam_e
        for s in range(adj_start[i], adj_start[i + 1]):
            k = adj_pairs[s]
            if linked[k] == 1:
                row[pair_end(k, i, pi, pj, ci, cj)[0]] += lam_e
    return row


@njit(cache=True)
def stiffness_bound(m, J, pi, pj, kn, kt, kc, linked, ci, cj, nx, ny, lam_eff, vol, r_arm_i, r_arm_j,
                    adj_start, adj_pairs, wall_k):
    """Largest row of :func:`stiffness_rows` with the walls' stiffness ``wall_k / m`` added, and its
    automaton (THEORY.md T11)."""
    row = stiffness_rows(m, J, pi, pj, kn, kt, kc, linked, ci, cj, nx, ny, lam_eff, vol, r_arm_i, r_arm_j,
                         adj_start, adj_pairs)
    best = 0.0
    arg = 0
    for i in range(m.shape[0]):
        r = row[i] + wall_k / m[i]
        if r > best:
            best = r
            arg = i
    return best, arg


@njit(nogil=True, cache=True)
def _take_over_range(i0, i1, x, x_ref, u, x_build, period_x):
    """``verlet_displacement`` of the automata i0 <= i < i1: ``u = x - x_ref`` where ``x != x_ref + u``
    (returns their count) and the largest ``|x - x_build|^2`` (minimum image along a periodic x)."""
    moved = 0
    best = 0.0
    for i in range(i0, i1):
        for c in range(2):
            if x[i, c] != x_ref[i, c] + u[i, c]:
                u[i, c] = x[i, c] - x_ref[i, c]
                moved += 1
        dx = x[i, 0] - x_build[i, 0]
        dx -= period_x * image(dx, period_x)
        dy = x[i, 1] - x_build[i, 1]
        r2 = dx * dx + dy * dy
        if r2 > best:
            best = r2
    return best, moved


def verlet_displacement(x, x_ref, u, x_build, period_x) -> tuple[float, int]:
    """Largest centre displacement since ``x_build`` (minimum image along a periodic x) for the
    Verlet check, and the number of position components written into ``x`` since the last step,
    whose displacements ``u = x - x_ref`` are taken over (THEORY.md T17). Threads over
    contiguous shares (a maximum and a count: exact in any order)."""
    shares = threads.split(len(x), min(threads.get_threads(), len(x) // 16384))
    out = threads.run([(_take_over_range, (i0, i1, x, x_ref, u, x_build, float(period_x))) for i0, i1 in shares])
    if not out:
        return 0.0, 0
    return float(np.sqrt(max(b for b, _ in out))), int(sum(m for _, m in out))
