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


@jit
def gather_slots(u, v, own, slots, share, out_u, out_v):
    """out[slot] += share_k x_k over the owned interface nodes k (u, v interleaved nodal arrays)."""
    for k in range(own.shape[0]):
        n, s, w = own[k], slots[k], share[k]
        for c in range(2):
            out_u[s, c] += w * u[2 * n + c]
            out_v[s, c] += w * v[2 * n + c]


@jit
def interpolate_state(x_ref, u_slot, v_slot, w_slot, slot_a, slot_b, weight_a, x, u, v, omg, automata):
    """Interface automata from the slots (docs/DESIGN.md 5): u_i = P u, x_i = x_ref_i + u_i,
    v_i = P v, omega_i = P w, P_i = w_a e_a + (1 - w_a) e_b; written into the MCA arrays at
    ``automata`` (displacements, so that the MCA keeps the FE's digits, discrete/THEORY.md T17)."""
    for i in range(automata.shape[0]):
        a, b, wa = slot_a[i], slot_b[i], weight_a[i]
        j = automata[i]
        for c in range(2):
            u[j, c] = wa * u_slot[a, c] + (1.0 - wa) * u_slot[b, c]
            x[j, c] = x_ref[j, c] + u[j, c]
            v[j, c] = wa * v_slot[a, c] + (1.0 - wa) * v_slot[b, c]
        omg[j] = wa * w_slot[a] + (1.0 - wa) * w_slot[b]


@jit
def restrict_forces(force, torque, slot_a, slot_b, weight_a, automata, out_f, out_t):
    """out_f[slot] += P^T F, out_t[slot] += P^T T of the interface automata (the transpose of
    :func:`interpolate_state`; all slot-a terms first, then the slot-b terms)."""
    for i in range(automata.shape[0]):
        j, s, wa = automata[i], slot_a[i], weight_a[i]
        out_f[s, 0] += wa * force[j, 0]
        out_f[s, 1] += wa * force[j, 1]
        out_t[s] += wa * torque[j]
    for i in range(automata.shape[0]):
        j, s, wb = automata[i], slot_b[i], 1.0 - weight_a[i]
        out_f[s, 0] += wb * force[j, 0]
        out_f[s, 1] += wb * force[j, 1]
        out_t[s] += wb * torque[j]


@jit
def scatter_slots(slot_values, nodes, slots, share, force):
    """force[node] += share_k F_slot(k) for the interface nodes (owned and ghost)."""
    for k in range(nodes.shape[0]):
        n, s, w = nodes[k], slots[k], share[k]
        force[2 * n] += slot_values[s, 0] * w
        force[2 * n + 1] += slot_values[s, 1] * w
