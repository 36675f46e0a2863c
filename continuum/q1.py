"""Numba kernels of the Wilkins Q1 element: bilinear quadrilateral, one-point (mean-strain)
integration, quarter-share lumped mass, Flanagan-Belytschko stiffness hourglass control.

Cells are given as ``cell_nodes[c] = (n0, n1, n2, n3)`` counter-clockwise; the equations
(T1-T9) are derived in continuum/THEORY.md. Nodal vectors are interleaved as in
:mod:`continuum.kernels`, whose per-cell constitutive helpers the loops below share.
"""
from __future__ import annotations

import math

import numba
import numpy as np

from continuum.kernels import elastic_cell, wilkins_cell

jit = numba.njit(cache=True, fastmath=False, nogil=True)


@jit
def q1_geometry(cell_nodes, node_xy):
    """Area (T2), mean gradients grad[c, a] = (1/A) int dN_a/dx dA (T3), characteristic length
    L = 1 / sqrt(sum_a |b_a|^2) = A sqrt(2 / (d_1^2 + d_2^2)) (T10, d: diagonals) and the smallest
    corner cross product (> 0 for a convex counter-clockwise cell)."""
    nc = cell_nodes.shape[0]
    area = np.empty(nc)
    grad = np.empty((nc, 4, 2))
    height = np.empty(nc)
    corner = np.empty(nc)
    for c in range(nc):
        x0, y0 = node_xy[cell_nodes[c, 0], 0], node_xy[cell_nodes[c, 0], 1]
        x1, y1 = node_xy[cell_nodes[c, 1], 0], node_xy[cell_nodes[c, 1], 1]
        x2, y2 = node_xy[cell_nodes[c, 2], 0], node_xy[cell_nodes[c, 2], 1]
        x3, y3 = node_xy[cell_nodes[c, 3], 0], node_xy[cell_nodes[c, 3], 1]
        a = 0.5 * ((x2 - x0) * (y3 - y1) - (x3 - x1) * (y2 - y0))
        area[c] = a
        s = 0.5 / a
        grad[c, 0, 0] = s * (y1 - y3)
        grad[c, 0, 1] = s * (x3 - x1)
        grad[c, 1, 0] = s * (y2 - y0)
        grad[c, 1, 1] = s * (x0 - x2)
        grad[c, 2, 0] = s * (y3 - y1)
        grad[c, 2, 1] = s * (x1 - x3)
        grad[c, 3, 0] = s * (y0 - y2)
        grad[c, 3, 1] = s * (x2 - x0)
        height[c] = abs(a) * math.sqrt(2.0 / ((x2 - x0) ** 2 + (y2 - y0) ** 2 + (x3 - x1) ** 2 + (y3 - y1) ** 2))
        c0 = (x1 - x0) * (y3 - y0) - (x3 - x0) * (y1 - y0)
        c1 = (x2 - x1) * (y0 - y1) - (x0 - x1) * (y2 - y1)
        c2 = (x3 - x2) * (y1 - y2) - (x1 - x2) * (y3 - y2)
        c3 = (x0 - x3) * (y2 - y3) - (x2 - x3) * (y0 - y3)
        corner[c] = min(min(c0, c1), min(c2, c3))
    return area, grad, height, corner


@jit
def quarter_mass(cell_nodes, area, rho, mass):
    """Wilkins nodal mass phi_O = (1/4) sum_k rho A_k (docs/METHOD.md, below fig. 1.8; THEORY.md T5), both components."""
    mass[:] = 0.0
    for c in range(cell_nodes.shape[0]):
        m = 0.25 * rho * area[c]
        for a in range(4):
            n = cell_nodes[c, a]
            mass[2 * n] += m
            mass[2 * n + 1] += m


@jit
def hourglass_vectors(cell_nodes, node_xy, grad):
    """gamma_a = (1/4) (Gamma_a - (sum_b Gamma_b x_b) . b_a), Gamma = (1, -1, 1, -1) (THEORY.md T6)."""
    nc = cell_nodes.shape[0]
    gamma = np.empty((nc, 4))
    for c in range(nc):
        hx = 0.0
        hy = 0.0
        for a in range(4):
            sign = 1.0 - 2.0 * (a % 2)
            hx += sign * node_xy[cell_nodes[c, a], 0]
            hy += sign * node_xy[cell_nodes[c, a], 1]
        for a in range(4):
            sign = 1.0 - 2.0 * (a % 2)
            gamma[c, a] = 0.25 * (sign - hx * grad[c, a, 0] - hy * grad[c, a, 1])
    return gamma


@jit
def hourglass_stiffness(area, grad, modulus, eps_hg):
    """kappa_c = eps_hg M A_c sum_a |b_a|^2 [Pa], M = (2/3)(lambda + 3 mu) passed as ``modulus``; eps_hg = 1
    is the hourglass stiffness of the fully integrated bilinear square (THEORY.md T7)."""
    nc = area.shape[0]
    kappa = np.empty(nc)
    for c in range(nc):
        s = 0.0
        for a in range(4):
            s += grad[c, a, 0] * grad[c, a, 0] + grad[c, a, 1] * grad[c, a, 1]
        kappa[c] = eps_hg * modulus * area[c] * s
    return kappa


@jit
def cell_gradient4(x, cell_nodes, grad, c):
    """(dx_x/dx, dx_x/dy, dx_y/dx, dx_y/dy) = sum_a x_a b_a, the mean gradient over Q1 cell c (T3)."""
    gxx = 0.0
    gxy = 0.0
    gyx = 0.0
    gyy = 0.0
    for a in range(4):
        n = cell_nodes[c, a]
        gx = grad[c, a, 0]
        gy = grad[c, a, 1]
        gxx += x[2 * n] * gx
        gxy += x[2 * n] * gy
        gyx += x[2 * n + 1] * gx
        gyy += x[2 * n + 1] * gy
    return gxx, gxy, gyx, gyy


@jit
def scatter4(force, cell_nodes, grad, gamma, c, area, sxx, syy, sxy, qx, qy):
    """force_a -= A sigma . b_a + Q gamma_a: mean-stress force (T4, docs/METHOD.md eq. (1.26)) plus hourglass force (T8)."""
    for a in range(4):
        n = cell_nodes[c, a]
        gx = grad[c, a, 0]
        gy = grad[c, a, 1]
        g = gamma[c, a]
        force[2 * n] -= area * (sxx * gx + sxy * gy) + qx * g
        force[2 * n + 1] -= area * (sxy * gx + syy * gy) + qy * g


@jit
def hourglass_mode(x, cell_nodes, gamma, c):
    """q_c = sum_a gamma_a x_a (x and y components), the hourglass amplitude of a nodal field (T6)."""
    qx = 0.0
    qy = 0.0
    for a in range(4):
        n = cell_nodes[c, a]
        qx += gamma[c, a] * x[2 * n]
        qy += gamma[c, a] * x[2 * n + 1]
    return qx, qy


@jit
def q1_elastic_forces(u, cell_nodes, grad, area, gamma, kappa, lam, mu, stress, hg, force):
    """Linear elastic Q1: sigma = C : eps_bar(u) (T3), Q = kappa q(u) (T7),
    force_a = -A sigma . b_a - Q gamma_a (T4, T8). Returns False if a value is non-finite."""
    force[:] = 0.0
    ok = True
    for c in range(cell_nodes.shape[0]):
        exx, uxy, uyx, eyy = cell_gradient4(u, cell_nodes, grad, c)
        sxx, syy, sxy = elastic_cell(stress, c, exx, uxy, uyx, eyy, lam, mu)
        qx, qy = hourglass_mode(u, cell_nodes, gamma, c)
        hg[c, 0] = kappa[c] * qx
        hg[c, 1] = kappa[c] * qy
        if not math.isfinite(sxx + syy + sxy + hg[c, 0] + hg[c, 1]):
            ok = False
        scatter4(force, cell_nodes, grad, gamma, c, area[c], sxx, syy, sxy, hg[c, 0], hg[c, 1])
    return ok


@jit
def q1_wilkins_update(v, dt, cell_nodes, grad, area, gamma, kappa, lam, mu, rho, c_p, yield0, hardening,
                      c_quad, c_lin, stress, eps_p, plastic_work, viscous_work, hg, force,
                      grad_force, area_force, gamma_force):
    """Wilkins update (docs/METHOD.md eqs. (1.21)-(1.25)) on the mean velocity gradient of each Q1 cell, the
    incremental hourglass force Q += kappa q(v) dt (T9) and the nodal forces (T4, T8). Rates use
    ``grad``/``area``/``gamma``, forces the ``*_force`` arrays (same arrays for small strain)."""
    force[:] = 0.0
    ok = True
    for c in range(cell_nodes.shape[0]):
        lxx, lxy, lyx, lyy = cell_gradient4(v, cell_nodes, grad, c)
        sxx, syy, sxy = wilkins_cell(stress, eps_p, plastic_work, viscous_work, c, lxx, lxy, lyx, lyy, dt, area[c],
                                     lam, mu, rho, c_p, yield0, hardening, c_quad, c_lin)
        qx, qy = hourglass_mode(v, cell_nodes, gamma, c)
        hg[c, 0] += kappa[c] * qx * dt
        hg[c, 1] += kappa[c] * qy * dt
        if not math.isfinite(stress[c, 0] + stress[c, 1] + sxy + hg[c, 0] + hg[c, 1]):
            ok = False
        scatter4(force, cell_nodes, grad_force, gamma_force, c, area_force[c], sxx, syy, sxy, hg[c, 0], hg[c, 1])
    return ok


@jit
def hourglass_energy(hg, kappa, n_owned):
    """Stored hourglass energy sum_c |Q_c|^2 / (2 kappa_c) over the first n_owned cells (T7)."""
    e = 0.0
    for c in range(n_owned):
        if kappa[c] > 0.0:
            e += (hg[c, 0] * hg[c, 0] + hg[c, 1] * hg[c, 1]) / (2.0 * kappa[c])
    return e
