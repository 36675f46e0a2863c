"""Multi-time-step coupling by nodal partition with a transition band (hybrid/MULTISTEP.md).

The MCA takes ``n`` sub-steps of ``dt/n`` per FE step, and so do the FE nodes of a *transition
band*: the interface nodes and the nodes of the FE cells within ``layers`` cell layers of the
interface. At every sub-step t_j the band nodes feel their whole FE force, evaluated with the
outer neighbours (the *ring* nodes: nodes of cells touching the band, not in it) at the
linearly interpolated positions of their own leapfrog path, ``u_r(t_j) = u_r^n + (t_j - t_n)
v_r^{n+1/2}`` (nodal-partition subcycling, Belytschko, Yen & Mullen 1979; MULTISTEP.md M3):

    m_b (v_b^{j+1/2} - v_b^{j-1/2}) / tau = F_MCA,b(t_j) - K_bb u_b(t_j) - K_br u_r(t_j) + r_b^n,

with ``K_bb``, ``K_br`` the elastic stiffness of the cells touching band nodes and ``r_b^n`` the
part of the FE force at t_n that is not elastic (zero for :class:`LinearElastic`). The FE
integrates every other node with its own step and sees the band nodes at t_n. No FE force acts
on the band as an impulse, so the MCA modes living on the interface are not kicked at the FE
rate (the r-RESPA resonance, MULTISTEP.md M1).
"""
from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
from mpi4py import MPI
from scipy import sparse
from scipy.spatial import cKDTree


class SubcyclingError(ValueError):
    """A configuration the multi-time-step scheme does not support."""


def p1_element_stiffness(grad: np.ndarray, area: np.ndarray, lam: float, mu: float) -> np.ndarray:
    """K_e = A B^T D B of plane-strain P1 triangles, (n_cells, 6, 6), dofs (x0, y0, x1, y1, x2, y2).

    B maps nodal displacements to (eps_xx, eps_yy, gamma_xy); D = [[l+2m, l, 0], [l, l+2m, 0],
    [0, 0, m]]: the stiffness of ``inner(sigma(u), eps(w)) dx`` with constant strain per cell."""
    n = len(area)
    b = np.zeros((n, 3, 6))
    b[:, 0, 0::2] = grad[:, :, 0]
    b[:, 1, 1::2] = grad[:, :, 1]
    b[:, 2, 0::2] = grad[:, :, 1]
    b[:, 2, 1::2] = grad[:, :, 0]
    d = np.array([[lam + 2 * mu, lam, 0.0], [lam, lam + 2 * mu, 0.0], [0.0, 0.0, mu]])
    return area[:, None, None] * np.einsum("cki,kl,clj->cij", b, d, b)


def _allgather_points(comm: MPI.Comm, xy: np.ndarray) -> np.ndarray:
    parts = comm.allgather(np.asarray(xy, dtype=float).reshape(-1, 2))
    return np.concatenate(parts)


def _sum_all(comm: MPI.Comm, local: np.ndarray) -> np.ndarray:
    total = np.zeros_like(local)
    comm.Allreduce(np.ascontiguousarray(local), total, op=MPI.SUM)
    return total


def _unique_points(xy: np.ndarray, tol: float) -> np.ndarray:
    """Points merged within ``tol``, sorted by (y, x): a rank-independent order."""
    if len(xy) == 0:
        return xy.reshape(0, 2)
    key = np.round(xy / tol).astype(np.int64)
    _, first = np.unique(key, axis=0, return_index=True)
    pts = xy[np.sort(first)]
    return pts[np.lexsort((pts[:, 0], pts[:, 1]))]


def _touching(points: np.ndarray, xy: np.ndarray, cell_nodes: np.ndarray, tol: float) -> np.ndarray:
    """Mask of the cells with a vertex at one of ``points``."""
    if len(points) == 0 or len(cell_nodes) == 0:
        return np.zeros(len(cell_nodes), dtype=bool)
    dist, _ = cKDTree(points).query(xy[cell_nodes].reshape(-1, 2))
    return (dist < tol).reshape(cell_nodes.shape).any(axis=1)


def _index_points(points: np.ndarray, xy: np.ndarray, tol: float, exclude: np.ndarray) -> np.ndarray:
    """Index of each local node in ``points`` (-1 if absent or excluded)."""
    out = np.full(len(xy), -1, dtype=np.int64)
    if len(points):
        dist, idx = cKDTree(points).query(xy)
        hit = (dist < tol) & ~exclude
        out[hit] = idx[hit]
    return out


@dataclass
class TransitionBand:
    """Band and ring numbering, masses and stiffness of the nodal partition.

    Band index: the interface slots first (band index = slot), then the other band nodes in
    (y, x) order; ``band_index`` / ``ring_index`` of every local FE node (-1 outside). On the
    root: ``k_bb`` (2n x 2n) and ``k_br`` (2n x 2n_ring) CSR stiffness of the cells touching band
    nodes (dof 2i + c), ``spin`` CSR ``omega_slot = G v_band`` (n_slots x 2n) or None."""

    n: int
    n_slots: int
    n_ring: int
    band_index: np.ndarray
    ring_index: np.ndarray
    mass: np.ndarray
    held: np.ndarray
    k_bb: sparse.csr_matrix | None
    k_br: sparse.csr_matrix | None
    spin: sparse.csr_matrix | None
    layers: int


def _check_supported(solid, band_index: np.ndarray, layers: int) -> None:
    what = f"FE nodes within {layers} cell layer(s) of the interface" if layers else "interface nodes"
    for bc, dofs, _ in solid.prescribed:
        if np.any(band_index[dofs // 2] >= 0) and (callable(bc.value) or bc.value != 0.0):
            raise SubcyclingError(f"sub-cycling holds band nodes only at zero velocity; the prescribed velocity on "
                                  f"{bc.group!r} reaches {what} (use substeps=1 or move that boundary)")
    if len(solid.damped_nodes) and np.any(band_index[solid.damped_nodes] >= 0):
        raise SubcyclingError(f"sub-cycling does not support absorbing boundaries on {what} (use substeps=1)")
    loaded = [nodes for _, nodes, _, _ in solid.tractions] + [np.array([nd]) for _, nd, _, _ in solid.sources if nd >= 0]
    if any(len(nodes) and np.any(band_index[nodes] >= 0) for nodes in loaded):
        raise SubcyclingError(f"sub-cycling: tractions and point sources on {what} are not supported (use substeps=1)")


def build_band(solid, interface_nodes: np.ndarray, node_slots: np.ndarray, n_slots: int, layers: int,
               spin_weight: tuple[np.ndarray, np.ndarray, np.ndarray] | None, root: int = 0) -> TransitionBand:
    """The band (interface nodes and ``layers`` >= 0 cell layers around them), its ring, numbering,
    masses, held components, stiffness and spin matrix, identical on every rank count.

    ``spin_weight`` = (cells, slots, weight) of the area-averaged node-automaton spin (docs/DESIGN.md 5)
    or None without rotation."""
    if not (isinstance(layers, int) and layers >= 0):
        raise SubcyclingError(f"band layers must be an integer >= 0, got {layers!r}")
    if solid.cell_nodes.shape[1] != 3:
        raise SubcyclingError("sub-cycling needs the band stiffness, implemented for P1 triangles; this mesh has "
                              f"{solid.cell_nodes.shape[1]}-node cells (use substeps=1)")
    comm = solid.comm
    tol = 1e-9 * solid.h_min
    xy, cn = solid.node_xy, solid.cell_nodes
    iface_xy = _unique_points(_allgather_points(comm, xy[interface_nodes]), tol)
    band_xy = iface_xy
    for _ in range(layers):
        touch = _touching(band_xy, xy, cn, tol)
        band_xy = _unique_points(np.concatenate([band_xy, _allgather_points(comm, xy[cn[touch]])]), tol)
    ring_cells = np.flatnonzero(_touching(band_xy, xy, cn, tol))
    on_iface = np.zeros(solid.n_nodes, dtype=bool)
    on_iface[interface_nodes] = True
    others = band_xy
    if len(others):
        d_if, _ = cKDTree(iface_xy).query(others)
        others = others[d_if > tol]
    band_index = _index_points(others, xy, tol, on_iface)
    band_index[band_index >= 0] += n_slots
    band_index[interface_nodes] = node_slots
    n = n_slots + len(others)
    ring_xy = _unique_points(_allgather_points(comm, xy[cn[ring_cells]]), tol)
    in_band = _index_points(band_xy, ring_xy, tol, np.zeros(len(ring_xy), bool)) >= 0 if len(ring_xy) else \
        np.zeros(0, bool)
    ring_xy = ring_xy[~in_band]
    ring_index = _index_points(ring_xy, xy, tol, band_index >= 0)
    owned = np.arange(solid.n_owned_nodes)
    ob = owned[band_index[owned] >= 0]
    mass = _sum_all(comm, np.bincount(band_index[ob], weights=solid.mass[2 * ob], minlength=n).astype(float))
    held_local = np.zeros((n, 2), dtype=np.int32)
    for _, dofs, _ in solid.prescribed:
        b = band_index[dofs // 2]
        sel = b >= 0
        np.maximum.at(held_local, (b[sel], dofs[sel] % 2), 1)
    held = np.zeros_like(held_local)
    comm.Allreduce(held_local, held, op=MPI.MAX)
    held = held.astype(bool)
    _check_supported(solid, band_index, layers)
    mat = solid.material
    ke = p1_element_stiffness(solid.grad[ring_cells], solid.area[ring_cells], mat.lam, mat.mu)
    nodes = cn[ring_cells]
    is_band = band_index[nodes] >= 0
    idx = np.where(is_band, band_index[nodes], ring_index[nodes])
    dof = (2 * idx[:, :, None] + np.arange(2)).reshape(len(ring_cells), 6)
    band_dof = np.repeat(is_band, 2, axis=1)
    rows = np.repeat(dof, 6, axis=1)
    cols = np.tile(dof, (1, 6))
    row_band = np.repeat(band_dof, 6, axis=1)
    col_band = np.tile(band_dof, (1, 6))
    vals = ke.reshape(len(ring_cells), 36)
    bb, br = row_band & col_band, row_band & ~col_band
    parts = comm.gather(((rows[bb], cols[bb], vals[bb]), (rows[br], cols[br], vals[br])), root=root)
    spin_part = None
    if spin_weight is not None:
        sc, ss, sw = spin_weight
        g = solid.grad[sc]
        b = band_index[cn[sc]].ravel()
        r = np.repeat(ss, 3)
        spin_part = comm.gather((np.concatenate([r, r]), np.concatenate([2 * b + 1, 2 * b]),
                                 np.concatenate([(0.5 * sw[:, None] * g[:, :, 0]).ravel(),
                                                 (-0.5 * sw[:, None] * g[:, :, 1]).ravel()])), root=root)
    k_bb = k_br = spin = None
    if comm.rank == root:
        def csr(triples, shape):
            r_, c_, v_ = (np.concatenate([t[i] for t in triples]) for i in range(3))
            return sparse.csr_matrix((v_, (r_, c_)), shape=shape)
        k_bb = csr([p[0] for p in parts], (2 * n, 2 * n))
        k_br = csr([p[1] for p in parts], (2 * n, 2 * len(ring_xy)))
        if spin_part is not None:
            spin = csr(spin_part, (n_slots, 2 * n))
    return TransitionBand(n, n_slots, len(ring_xy), band_index, ring_index, mass, held, k_bb, k_br, spin, layers)


def band_stable_step(band: TransitionBand, slot_mca_stiffness: np.ndarray, cfl: float = 0.9) -> float:
    """Sub-step bound of the band nodes (root): Gershgorin omega^2 <= (sum_j |K_ij| + k_MCA,i) / m_i."""
    row = np.asarray(abs(band.k_bb).sum(axis=1)).ravel() + np.asarray(abs(band.k_br).sum(axis=1)).ravel()
    row = row.reshape(-1, 2).max(axis=1)
    row[: band.n_slots] += slot_mca_stiffness
    return float(cfl * 2.0 / np.sqrt(np.max(row / band.mass)))


def band_step(comm: MPI.Comm, solid, advance_band, out: dict, t0: float, record_energy: bool):
    """The FE step with the band advanced after its drift (``advance_band`` fills ``out``: the
    phase times, ``mca_energy`` and ``fe_band_ke``); returns (MCA energy, the band's kinetic
    energy taken out of the FE sum, the step's phase times from ``t0``)."""
    solid.step(record_energy=record_energy, after_drift=advance_band)
    t4 = time.perf_counter()
    ta, tb, tc, td = out["times"]
    kinetic_fix = -comm.allreduce(out["fe_band_ke"], MPI.SUM) if record_energy else 0.0
    return out["mca_energy"], kinetic_fix, (t0, t0 + (tb - ta), t0 + (tc - ta), t0 + (td - ta), t4)


class _Gather:
    """Sum over owned nodes by an index (copies of one slot across a periodic seam share it)."""

    def __init__(self, comm: MPI.Comm, index: np.ndarray, n_owned: int, size: int, root: int):
        self.comm, self.root, self.size = comm, root, size
        own = np.arange(n_owned)
        self.nodes = own[index[own] >= 0]
        self.index = index[self.nodes]
        count = _sum_all(comm, np.bincount(self.index, minlength=size).astype(float))
        self.share = (1.0 / np.maximum(count, 1.0))[self.index, None]
        self.all_nodes = np.flatnonzero(index >= 0)
        self.all_index = index[self.all_nodes]

    def reduce(self, arrays: list[np.ndarray], mean: list[bool]) -> np.ndarray | None:
        local = np.zeros((len(arrays), self.size, 2))
        for k, (arr, avg) in enumerate(zip(arrays, mean)):
            vals = arr.reshape(-1, 2)[self.nodes]
            np.add.at(local[k], self.index, self.share * vals if avg else vals)
        total = np.zeros_like(local) if self.comm.rank == self.root else None
        self.comm.Reduce(local, total, op=MPI.SUM, root=self.root)
        return total


class BandSubcycler:
    """The coupled step with ``substeps`` sub-steps of the MCA and the band nodes (module docstring).

    Data flow per FE step: the ranks reduce u^n and the FE force at t_n of their owned band nodes
    to the root; the FE kicks and drifts its nodes; in the drift hook the ring nodes' u^{n+1},
    v^{n+1/2} go to the root, which runs the sub-steps and broadcasts the band nodes' u^{n+1} and
    step-average velocity (u^{n+1} - u^n)/dt; every rank places them on its band nodes (owned and
    ghosts) before the FE forces of t_{n+1}. The sub-step velocity stays on the root."""

    def __init__(self, model, layers: int = 1):
        self.model = model
        s = model.solid
        spin = (model._spin_cells, model._spin_slots, model._spin_weight) if model.rotation else None
        self.band = build_band(s, model.nodes, model.node_slots, model.map.n_slots, layers, spin, model.root)
        b = self.band
        self._band_io = _Gather(model.comm, b.band_index, s.n_owned_nodes, b.n, model.root)
        self._ring_io = _Gather(model.comm, b.ring_index, s.n_owned_nodes, b.n_ring, model.root)
        own = self._band_io.nodes
        self._own_dofs = np.concatenate([2 * own, 2 * own + 1])
        self._v_fine: np.ndarray | None = None
        self.inv_mass = np.repeat(1.0 / b.mass, 2)
        imap = model.map
        na = len(imap.automata)
        rows = np.concatenate([np.arange(na), np.arange(na)])
        interp = sparse.csr_matrix((np.concatenate([imap.weight_a, 1.0 - imap.weight_a]),
                                    (rows, np.concatenate([imap.slot_a, imap.slot_b]))), shape=(na, imap.n_slots))
        self._interp, self._restrict = interp, interp.T.tocsr()
        self._spin_t = b.spin.T.tocsr() if b.spin is not None else None

    def state(self) -> dict[str, np.ndarray]:
        """Root: the band nodes' sub-step velocity v^{j+1/2} carried between FE steps (band order,
        rank-independent); empty before the first step."""
        return {} if self._v_fine is None else {"v_fine": self._v_fine.copy()}

    def load_state(self, state: dict) -> None:
        """Root: restore a :meth:`state`."""
        v = state.get("v_fine")
        if v is not None and np.shape(v) != (self.band.n, 2):
            raise ValueError(f"band state: v_fine has shape {np.shape(v)}, this band {(self.band.n, 2)}")
        self._v_fine = None if v is None else np.array(v, dtype=float)

    def stable_substep(self) -> float:
        """The band nodes' bound on the sub-step (root value, broadcast)."""
        m = self.model
        value = band_stable_step(self.band, m.slot_mca_stiffness()) if m.comm.rank == m.root else None
        return m.comm.bcast(value, root=m.root)

    def fast_loop(self, u_b: np.ndarray, v_b: np.ndarray, f_b: np.ndarray, u_r: np.ndarray, v_r: np.ndarray,
                  record_energy: bool):
        """Root: the ``n`` sub-steps of the MCA and the band nodes (module docstring); ``u_r`` is the
        ring at t_{n+1}, ``v_r`` its v^{n+1/2}. Returns u_b^{n+1}, the last sub-step velocity and, if
        asked, the energy at t_n (kinetic of band + MCA, MCA elastic, dissipated, external work)."""
        m, b = self.model, self.band
        sim, imap, n, dt = m.mca, m.map, m.substeps, m.dt
        tau = dt / n
        ns = b.n_slots
        k_bb, k_br, g = b.k_bb, b.k_br, b.spin
        u = u_b.reshape(-1).copy()
        v = v_b.reshape(-1).copy()
        ur0 = u_r.reshape(-1) - dt * v_r.reshape(-1)
        vr = v_r.reshape(-1)
        residual = f_b.reshape(-1) + k_bb @ u + k_br @ ur0
        held = b.held.reshape(-1)
        energy = None
        interp, restrict, g_t = self._interp, self._restrict, self._spin_t
        aut = imap.automata
        for j in range(n):
            us, vs = u[: 2 * ns].reshape(-1, 2), v[: 2 * ns].reshape(-1, 2)
            sim.set_coupled_state(u=interp @ us, v=interp @ vs)
            if g is not None:
                sim.aut.omg[aut] = interp @ (g @ v)
            sim.step()
            force = residual - k_bb @ u - k_br @ (ur0 + (j * tau) * vr)
            force[: 2 * ns] += (restrict @ sim.aut.force[aut]).ravel()
            if g is not None:
                force += g_t @ (restrict @ sim.aut.torque[aut])
            v_old = v.copy() if j == 0 else None
            v += tau * force * self.inv_mass
            v[held] = 0.0
            u += tau * v
            if j == 0 and record_energy:
                e = sim.energy()
                energy = (e["kinetic"] + float(np.sum(0.5 * v_old * v / self.inv_mass)), e["elastic"],
                          sum(e["dissipated"].values()), e["external_work"])
        return u.reshape(-1, 2), v.reshape(-1, 2), energy

    def step(self, record_energy: bool) -> tuple:
        """The coupled step; returns (mca_energy, kinetic_fix, times) for the model's ledger row."""
        m, s = self.model, self.model.solid
        t0 = time.perf_counter()
        band_state = self._band_io.reduce([s.u.x.array, s.v.x.array, s.force], [True, True, False])
        v_old = s.v.x.array[self._own_dofs].copy()
        out = {"fe_band_ke": 0.0, "mca_energy": None, "times": [t0, t0, t0, t0]}

        def advance_band(u_arr: np.ndarray, v_arr: np.ndarray) -> None:
            out["fe_band_ke"] = float(np.sum(0.5 * s.mass[self._own_dofs] * v_old * v_arr[self._own_dofs]))
            ta = time.perf_counter()
            ring = self._ring_io.reduce([u_arr, v_arr], [True, True])
            packed = np.zeros((2, self.band.n, 2))
            tb = time.perf_counter()
            if m.comm.rank == m.root:
                if self._v_fine is None:
                    self._v_fine = band_state[1].copy()
                m._record_mca_receivers(before=True)
                u, v, out["mca_energy"] = self.fast_loop(band_state[0], self._v_fine, band_state[2], ring[0], ring[1],
                                                         record_energy)
                m._record_mca_receivers(before=False)
                packed[0], packed[1] = u, (u - band_state[0]) / m.dt
                self._v_fine = v
            tc = time.perf_counter()
            m.comm.Bcast(packed, root=m.root)
            io = self._band_io
            u_arr.reshape(-1, 2)[io.all_nodes] = packed[0][io.all_index]
            v_arr.reshape(-1, 2)[io.all_nodes] = packed[1][io.all_index]
            out["times"] = [ta, tb, tc, time.perf_counter()]

        return band_step(m.comm, s, advance_band, out, t0, record_energy)
