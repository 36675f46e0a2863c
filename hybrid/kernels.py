"""Numba kernels of the coupling exchange (spin of node-automata and its virtual-work transpose)."""
from __future__ import annotations

import numba

jit = numba.njit(cache=True, nogil=True)


@jit
def spin_partial(v, cell_nodes, grad, slots, weight, out):
    """out[slot] += w_c omega_c, omega_c = (1/2) sum_a (dN_a/dx v_a,y - dN_a/dy v_a,x) (docs/DESIGN.md 5)."""
    for k in range(cell_nodes.shape[0]):
        w = 0.0
        for a in range(cell_nodes.shape[1]):
            n = cell_nodes[k, a]
            w += grad[k, a, 0] * v[2 * n + 1] - grad[k, a, 1] * v[2 * n]
        out[slots[k]] += 0.5 * weight[k] * w


@jit
def torque_forces(torque, cell_nodes, grad, slots, weight, force):
    """force += G^T T: the nodal forces whose power equals T_slot omega_slot."""
    for k in range(cell_nodes.shape[0]):
        t = 0.5 * weight[k] * torque[slots[k]]
        for a in range(cell_nodes.shape[1]):
            n = cell_nodes[k, a]
            force[2 * n] -= t * grad[k, a, 1]
            force[2 * n + 1] += t * grad[k, a, 0]
