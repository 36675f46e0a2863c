"""Numba kernels of the explicit plane-strain solver over flat arrays (docs/DESIGN.md 3).

The cell loops serve P1 triangles and Q1 quadrilaterals alike: ``grad[c, a]`` is the exact
(P1) or mean (Q1, one-point) shape-function gradient, see continuum/THEORY.md.

Nodal vectors are interleaved ``[x0, y0, x1, y1, ...]`` exactly as DOLFINx stores a
blocked P1 function, so a Function's ``x.array`` is used without copying. Cell stress is
``stress[c] = (s_xx, s_yy, s_zz, s_xy)`` (total Cauchy stress, plane strain).
"""
from __future__ import annotations

import math

import numba
import numpy as np

jit = numba.njit(cache=True, fastmath=False, nogil=True)
inline = numba.njit(cache=True, fastmath=False, nogil=True, inline="always")


@jit
def p1_geometry(cell_nodes, node_xy):
    """Area and shape-function gradients of straight triangles: grad[c, a] = dN_a/dx, the third as
    grad N_2 = -(grad N_0 + grad N_1), so that sum_a grad N_a = 0 holds in floating point (a rigid
    translation strains no cell; within 3 ulp of max_a |grad N_a| of the quotient (y0 - y1) / det)."""
    nc = cell_nodes.shape[0]
    area = np.empty(nc)
    grad = np.empty((nc, 3, 2))
    height = np.empty(nc)
    for c in range(nc):
        i0, i1, i2 = cell_nodes[c, 0], cell_nodes[c, 1], cell_nodes[c, 2]
        x0, y0 = node_xy[i0, 0], node_xy[i0, 1]
        x1, y1 = node_xy[i1, 0], node_xy[i1, 1]
        x2, y2 = node_xy[i2, 0], node_xy[i2, 1]
        det = (x1 - x0) * (y2 - y0) - (x2 - x0) * (y1 - y0)
        grad[c, 0, 0] = (y1 - y2) / det
        grad[c, 0, 1] = (x2 - x1) / det
        grad[c, 1, 0] = (y2 - y0) / det
        grad[c, 1, 1] = (x0 - x2) / det
        grad[c, 2, 0] = -(grad[c, 0, 0] + grad[c, 1, 0])
        grad[c, 2, 1] = -(grad[c, 0, 1] + grad[c, 1, 1])
        area[c] = 0.5 * abs(det)
        e0 = math.hypot(x1 - x2, y1 - y2)
        e1 = math.hypot(x2 - x0, y2 - y0)
        e2 = math.hypot(x0 - x1, y0 - y1)
        height[c] = abs(det) / max(e0, max(e1, e2))
    return area, grad, height


@jit
def cell_gradient(x, cell_nodes, grad, c):
    """(dx_x/dx, dx_x/dy, dx_y/dx, dx_y/dy) of an interleaved nodal field over cell c: sum_a x_a grad N_a
    (exact for P1; for Q1 the mean gradient of continuum/THEORY.md eq. T3)."""
    gxx = 0.0
    gxy = 0.0
    gyx = 0.0
    gyy = 0.0
    for a in range(3):
        n = cell_nodes[c, a]
        gx = grad[c, a, 0]
        gy = grad[c, a, 1]
        gxx += x[2 * n] * gx
        gxy += x[2 * n] * gy
        gyx += x[2 * n + 1] * gx
        gyy += x[2 * n + 1] * gy
    return gxx, gxy, gyx, gyy


@jit
def pressure_deviator(stress, c):
    """p = -tr(sigma)/3 and the deviator (s_xx, s_yy, s_zz) of cell c's plane-strain stress."""
    p = -(stress[c, 0] + stress[c, 1] + stress[c, 2]) / 3.0
    return p, stress[c, 0] + p, stress[c, 1] + p, stress[c, 2] + p


@jit
def scatter_stress(force, cell_nodes, grad, c, area, sxx, syy, sxy):
    """force_a -= A_c sigma_c . grad N_a (docs/METHOD.md eq. (1.26) for one cell; continuum/THEORY.md eq. T4)."""
    for a in range(3):
        n = cell_nodes[c, a]
        gx = grad[c, a, 0]
        gy = grad[c, a, 1]
        force[2 * n] -= area * (sxx * gx + sxy * gy)
        force[2 * n + 1] -= area * (sxy * gx + syy * gy)


@jit
def stress_forces(stress, cell_nodes, grad, area, force):
    """force = -sum_c A_c sigma_c . grad N_a for a given cellwise stress (docs/METHOD.md eq. (1.26), THEORY.md T4)."""
    force[:] = 0.0
    for c in range(cell_nodes.shape[0]):
        sxx, syy, sxy = stress[c, 0], stress[c, 1], stress[c, 3]
        for a in range(cell_nodes.shape[1]):
            n = cell_nodes[c, a]
            force[2 * n] -= area[c] * (sxx * grad[c, a, 0] + sxy * grad[c, a, 1])
            force[2 * n + 1] -= area[c] * (sxy * grad[c, a, 0] + syy * grad[c, a, 1])


@inline
def elastic_stress_cell(exx, uxy, uyx, eyy, lam, mu):
    """sigma = C : eps of plane strain from a displacement gradient: (s_xx, s_yy, s_zz, s_xy)."""
    exy2 = uxy + uyx
    tr = exx + eyy
    return lam * tr + 2.0 * mu * exx, lam * tr + 2.0 * mu * eyy, lam * tr, mu * exy2


@inline
def elastic_cell(stress, c, exx, uxy, uyx, eyy, lam, mu):
    """sigma = C : eps for the displacement gradient of cell c, stored in ``stress[c]``; returns (s_xx, s_yy, s_xy)."""
    sxx, syy, szz, sxy = elastic_stress_cell(exx, uxy, uyx, eyy, lam, mu)
    stress[c, 0] = sxx
    stress[c, 1] = syy
    stress[c, 2] = szz
    stress[c, 3] = sxy
    return sxx, syy, sxy


@jit
def elastic_forces(u, cell_nodes, grad, area, lam, mu, stress, force):
    """Linear elastic fast path: stress = C : eps(u); force = -f_int = -sum_c A_c sigma_c grad N_a.

    This is the residual of ``inner(sigma, grad(w)) dx`` for P1 (constant sigma per cell),
    i.e. the Wilkins nodal force sum of docs/METHOD.md eq. (1.26). Returns False if a value is non-finite.
    """
    force[:] = 0.0
    ok = True
    for c in range(cell_nodes.shape[0]):
        exx, uxy, uyx, eyy = cell_gradient(u, cell_nodes, grad, c)
        sxx, syy, sxy = elastic_cell(stress, c, exx, uxy, uyx, eyy, lam, mu)
        if not math.isfinite(sxx + syy + sxy):
            ok = False
        scatter_stress(force, cell_nodes, grad, c, area[c], sxx, syy, sxy)
    return ok


@jit
def elastic_nodal_forces(u, cell_nodes, grad01, area, lam, mu, force):
    """:func:`elastic_forces` of P1 triangles without storing the cell stress, bitwise the same force:
    the time step's kernel. ``grad01[c] = (dN_0/dx, dN_0/dy, dN_1/dx, dN_1/dy)`` and grad N_2 =
    -(grad N_0 + grad N_1) (as :func:`p1_geometry` defines it), so that it streams per cell only
    ``cell_nodes``, ``grad01`` and ``area`` (52 B) and per dof ``u`` and ``force``; the stress is
    recomputed from u by :func:`elastic_stress` when asked for."""
    force[:] = 0.0
    ok = True
    for c in range(cell_nodes.shape[0]):
        n0, n1, n2 = cell_nodes[c, 0], cell_nodes[c, 1], cell_nodes[c, 2]
        g0x, g0y, g1x, g1y = grad01[c, 0], grad01[c, 1], grad01[c, 2], grad01[c, 3]
        g2x = -(g0x + g1x)
        g2y = -(g0y + g1y)
        exx = 0.0
        uxy = 0.0
        uyx = 0.0
        eyy = 0.0
        exx += u[2 * n0] * g0x
        uxy += u[2 * n0] * g0y
        uyx += u[2 * n0 + 1] * g0x
        eyy += u[2 * n0 + 1] * g0y
        exx += u[2 * n1] * g1x
        uxy += u[2 * n1] * g1y
        uyx += u[2 * n1 + 1] * g1x
        eyy += u[2 * n1 + 1] * g1y
        exx += u[2 * n2] * g2x
        uxy += u[2 * n2] * g2y
        uyx += u[2 * n2 + 1] * g2x
        eyy += u[2 * n2 + 1] * g2y
        sxx, syy, szz, sxy = elastic_stress_cell(exx, uxy, uyx, eyy, lam, mu)
        if not math.isfinite(sxx + syy + sxy):
            ok = False
        a = area[c]
        force[2 * n0] -= a * (sxx * g0x + sxy * g0y)
        force[2 * n0 + 1] -= a * (sxy * g0x + syy * g0y)
        force[2 * n1] -= a * (sxx * g1x + sxy * g1y)
        force[2 * n1 + 1] -= a * (sxy * g1x + syy * g1y)
        force[2 * n2] -= a * (sxx * g2x + sxy * g2y)
        force[2 * n2 + 1] -= a * (sxy * g2x + syy * g2y)
    return ok


@jit
def elastic_stress(u, cell_nodes, grad, lam, mu, stress):
    """stress[c] = C : eps(u) per cell (the values :func:`elastic_forces` stores)."""
    for c in range(cell_nodes.shape[0]):
        exx, uxy, uyx, eyy = cell_gradient(u, cell_nodes, grad, c)
        elastic_cell(stress, c, exx, uxy, uyx, eyy, lam, mu)


@inline
def wilkins_cell(stress, eps_p, plastic_work, viscous_work, c, lxx, lxy, lyx, lyy, dt, A, lam, mu, rho, c_p,
                 yield0, hardening, c_quad, c_lin):
    """One cell of the Wilkins update (docs/METHOD.md eqs. (1.21)-(1.25)) from its velocity gradient L; returns
    (s_xx - q, s_yy - q, s_xy), the stress the nodal forces use (q: artificial viscosity)."""
    K = lam + 2.0 * mu / 3.0
    trd = lxx + lyy
    dxy = 0.5 * (lxy + lyx)
    wxy = 0.5 * (lxy - lyx)
    sxy = stress[c, 3]
    p, dxx, dyy, dzz = pressure_deviator(stress, c)
    p -= K * trd * dt
    rxx = 2.0 * wxy * sxy
    rxy = wxy * (dyy - dxx)
    dxx += (2.0 * mu * (lxx - trd / 3.0) + rxx) * dt
    dyy += (2.0 * mu * (lyy - trd / 3.0) - rxx) * dt
    dzz += (2.0 * mu * (-trd / 3.0)) * dt
    sxy += (2.0 * mu * dxy + rxy) * dt
    seq = math.sqrt(1.5 * (dxx * dxx + dyy * dyy + dzz * dzz + 2.0 * sxy * sxy))
    Y = yield0 + hardening * eps_p[c]
    if seq > Y:
        deps = (seq - Y) / (3.0 * mu + hardening)
        ynew = Y + hardening * deps
        scale = ynew / seq
        dxx *= scale
        dyy *= scale
        dzz *= scale
        sxy *= scale
        eps_p[c] += deps
        plastic_work[c] += ynew * deps * A
    sxx = dxx - p
    syy = dyy - p
    stress[c, 0] = sxx
    stress[c, 1] = syy
    stress[c, 2] = dzz - p
    stress[c, 3] = sxy
    q = 0.0
    if trd < 0.0 and (c_quad > 0.0 or c_lin > 0.0):
        q = rho * (c_quad * c_quad * A * trd * trd - c_lin * c_p * math.sqrt(A) * trd)
        viscous_work[c] += -q * trd * dt * A
    return sxx - q, syy - q, sxy


@jit
def wilkins_update(v, dt, cell_nodes, grad, area, lam, mu, rho, c_p, yield0, hardening,
                   c_quad, c_lin, stress, eps_p, plastic_work, viscous_work, force, assemble,
                   grad_force, area_force):
    """Wilkins hypoelastic-plastic stress update per cell and nodal forces (docs/DESIGN.md 3).

    L = grad v; D = sym L, W = skew L; p -= K tr(D) dt;
    s += 2G (D - tr(D)/3 I) dt + (W s - s W) dt (Jaumann); von Mises radial return with
    linear hardening: d_eps_p = (s_eq - Y)/(3G + H), s *= (Y + H d_eps_p)/s_eq;
    q = rho (c_quad^2 A tr(D)^2 + c_lin c_p sqrt(A) |tr(D)|) in compression;
    force = -sum_c A_c (sigma_c - q I) grad N_a when ``assemble``. The rates use ``grad`` /
    ``area``, the forces ``grad_force`` / ``area_force`` (the same arrays for small strain; the
    mid-step and the new configuration for the updated-Lagrangian option).
    """
    if assemble:
        force[:] = 0.0
    ok = True
    for c in range(cell_nodes.shape[0]):
        lxx, lxy, lyx, lyy = cell_gradient(v, cell_nodes, grad, c)
        sxx, syy, sxy = wilkins_cell(stress, eps_p, plastic_work, viscous_work, c, lxx, lxy, lyx, lyy, dt, area[c],
                                     lam, mu, rho, c_p, yield0, hardening, c_quad, c_lin)
        if not math.isfinite(stress[c, 0] + stress[c, 1] + sxy):
            ok = False
        if assemble:
            scatter_stress(force, cell_nodes, grad_force, c, area_force[c], sxx, syy, sxy)
    return ok


@jit
def strain_energy(stress, area, lam, mu, n_owned):
    """Elastic energy sum_c A_c (p^2 / 2K + s:s / 4G) over the first n_owned cells."""
    K = lam + 2.0 * mu / 3.0
    e = 0.0
    for c in range(n_owned):
        sxy = stress[c, 3]
        p, dxx, dyy, dzz = pressure_deviator(stress, c)
        e += area[c] * (p * p / (2.0 * K) + (dxx * dxx + dyy * dyy + dzz * dzz + 2.0 * sxy * sxy) / (4.0 * mu))
    return e


@jit
def kick(v, force, inv_mass, dt):
    """v^{n+1/2} = v^{n-1/2} + dt M^{-1} f^n (lumped mass, per dof)."""
    for i in range(v.shape[0]):
        v[i] += dt * inv_mass[i] * force[i]


@jit
def pairwise_sum(a, lo, n):
    """sum of a[lo:lo + n] in numpy's pairwise order (8 running sums in blocks of <= 128, halves above)."""
    if n < 8:
        res = 0.0
        for i in range(lo, lo + n):
            res += a[i]
        return res
    if n <= 128:
        r0, r1, r2, r3 = a[lo], a[lo + 1], a[lo + 2], a[lo + 3]
        r4, r5, r6, r7 = a[lo + 4], a[lo + 5], a[lo + 6], a[lo + 7]
        i = 8
        while i < n - (n % 8):
            r0 += a[lo + i]
            r1 += a[lo + i + 1]
            r2 += a[lo + i + 2]
            r3 += a[lo + i + 3]
            r4 += a[lo + i + 4]
            r5 += a[lo + i + 5]
            r6 += a[lo + i + 6]
            r7 += a[lo + i + 7]
            i += 8
        res = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
        while i < n:
            res += a[lo + i]
            i += 1
        return res
    n2 = n // 2
    n2 -= n2 % 8
    return pairwise_sum(a, lo, n2) + pairwise_sum(a, lo + n2, n - n2)


@jit
def numpy_sum(a):
    """sum(a) of a contiguous float64 vector bitwise as ``np.sum`` (pairwise within 8192-element buffers)."""
    res = 0.0
    lo = 0
    while lo < a.shape[0]:
        m = min(8192, a.shape[0] - lo)
        res += pairwise_sum(a, lo, m)
        lo += m
    return res


@jit
def prescribe_velocity(v, force, kick_mass, dofs, n_own, v_old, target, dt):
    """Held dofs after the kick: reaction r = m (target - v^{n-1/2}) / dt - f^n, v^{n+1/2} = target.
    Returns (sum r v^{n-1/2}, sum r target) over the first n_own (counted) dofs, each summed as np.sum."""
    w_old = np.empty(n_own)
    w_new = np.empty(n_own)
    for k in range(n_own):
        d = dofs[k]
        r = kick_mass[d] * (target - v_old[k]) / dt - force[d]
        w_old[k] = r * v_old[k]
        w_new[k] = r * target
    for k in range(dofs.shape[0]):
        v[dofs[k]] = target
    return numpy_sum(w_old), numpy_sum(w_new)


@jit
def kick_nodal(v, force, inv_node_mass, dt):
    """:func:`kick` with one inverse mass per node (both components): v_i += dt m_n^{-1} f_i, i = 2n, 2n + 1."""
    for n in range(inv_node_mass.shape[0]):
        w = dt * inv_node_mass[n]
        v[2 * n] += w * force[2 * n]
        v[2 * n + 1] += w * force[2 * n + 1]


@jit
def drift(u, v, dt):
    """u^{n+1} = u^n + dt v^{n+1/2}."""
    for i in range(u.shape[0]):
        u[i] += dt * v[i]


@jit
def dashpot_kick(v, v_old, force, mass, damping, nodes, n_owned, dt):
    """Lysmer-Kuhlemeyer dashpots, central in time (docs/DESIGN.md 3):
    (M/dt + C/2) v^{n+1/2} = (M/dt - C/2) v^{n-1/2} + f^n for each 2x2 nodal C.
    Returns the energy absorbed by the first n_owned nodes, dt vbar . C vbar, split into the
    halves dt/2 vbar . C v^{n-1/2} and dt/2 vbar . C v^{n+1/2} (the energy ledger at t_n takes the first)."""
    absorbed_old = 0.0
    absorbed_new = 0.0
    for k in range(nodes.shape[0]):
        n = nodes[k]
        m = mass[2 * n] / dt
        cxx = 0.5 * damping[k, 0, 0]
        cxy = 0.5 * damping[k, 0, 1]
        cyy = 0.5 * damping[k, 1, 1]
        vx = v_old[k, 0]
        vy = v_old[k, 1]
        bx = (m - cxx) * vx - cxy * vy + force[2 * n]
        by = -cxy * vx + (m - cyy) * vy + force[2 * n + 1]
        a11 = m + cxx
        a22 = m + cyy
        det = a11 * a22 - cxy * cxy
        nx = (a22 * bx - cxy * by) / det
        ny = (a11 * by - cxy * bx) / det
        v[2 * n] = nx
        v[2 * n + 1] = ny
        if k >= n_owned:
            continue
        mx = 0.5 * (nx + vx)
        my = 0.5 * (ny + vy)
        fx = damping[k, 0, 0] * mx + damping[k, 0, 1] * my
        fy = damping[k, 0, 1] * mx + damping[k, 1, 1] * my
        absorbed_old += 0.5 * dt * (fx * vx + fy * vy)
        absorbed_new += 0.5 * dt * (fx * nx + fy * ny)
    return absorbed_old, absorbed_new


@jit
def kinetic_energy(v_old, v_new, mass, n_owned_dofs):
    """Leapfrog kinetic energy at step n: 1/2 sum m v^{n-1/2} v^{n+1/2} (owned dofs)."""
    e = 0.0
    for i in range(n_owned_dofs):
        e += 0.5 * mass[i] * v_old[i] * v_new[i]
    return e
