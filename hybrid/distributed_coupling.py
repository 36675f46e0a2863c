"""The coupled model with the MCA distributed over the MPI ranks (issue 11, discrete/THEORY.md T-mpi).

:class:`DistributedCoupledModel` is :class:`hybrid.coupling.CoupledModel` with the MCA a
:class:`discrete.distributed.DistributedSimulation` on the FE communicator. Every node-automaton is
``pinned`` to the rank owning its FE interface node, so the coupling exchange of one step is
rank-local (no gather of the interface, no broadcast of the forces):

1. each rank sets the coupled automata it owns from its own FE nodes, x_a = X_a + u_j^n,
   v_a = v_j^{n-1/2}, omega_a = the area average of the FE cell spins at node j (docs/DESIGN.md 5);
   the spin's cell sums over the cells of other ranks arrive by the FE's own ghost accumulation
   (``scatter_add`` of a nodal vector), not by a reduction to one rank;
2. the distributed MCA takes its step (collective, neighbour exchanges only);
3. each rank adds the MCA force F_a of its owned node-automata to its FE nodes; the ghost copies of
   those nodes on the neighbour ranks receive it by the FE's forward scatter, the torque likewise,
   and the torque's nodal forces G^T T are ghost-accumulated as in the rank-0 path.

With one automaton per interface node (mesh step = automaton size, case b) the interpolation
weights are 1 and 0, so the state and forces are bitwise those of the rank-0 path. An automaton
between interface nodes a and b (mesh step k > 1 automaton sizes; ``InterfaceMap.interpolate``,
x_i = X_i + w u_a + (1 - w) u_b) is pinned to the owner of a if that rank holds b (owned or ghost,
every FE copy of its slot), else to the owner of b; it reads the other node from the FE ghost
layer (its spin from the ghost-accumulated cell sums forward-scattered back), and its P^T F and
P^T T (``InterfaceMap.restrict``) are added at the local copies of both nodes and ghost-accumulated
by the reverse scatter, the slot torques before G^T T. The results equal the rank-0 path to
round-off (another summation order).

Sub-cycling (``substeps`` > 1 or ``"auto"``, ``subcycling="band"``, hybrid/MULTISTEP.md M2) is
rank-local too (:class:`DistributedBandSubcycler`): each rank integrates the band nodes it owns
with the n sub-steps of the MCA, the band force summed over its local cells and ghost-accumulated
by one reverse scatter per sub-step, the owners' sub-step velocities forward-scattered to the ghost
band nodes. Set-up and time step are the rank-0 scheme's (``build_band``; its band matrices on
rank 0 at set-up only, for the stable sub-step); results equal it to round-off (the band force's
summation order). The legacy ``"respa"`` and ``"interpolation"`` schemes are refused.

Supported: the common step and band sub-cycling, automata on and between interface nodes,
rotation (spin and torque exchange), receivers in both domains (gathered for output only), the
energy ledger (global sums in rank order), checkpoints (``state`` / ``load_state``, hence
``hybrid.checkpoint``): the state is rank-independent and in the layout of
:meth:`CoupledModel.state` (the MCA in the serial engine's layout,
``discrete.distributed.serial_state``, plus the partition under ``mca_partition/``), so a
checkpoint continues on any rank count and in either model (a CoupledModel checkpoint restarts a
DistributedCoupledModel and back; tests/test_distributed_checkpoint.py), the break log and the
band's sub-step velocity included. NotImplementedError: the legacy sub-cycling schemes, an
automaton between two nodes of which no owner holds the other, an interface slot carried by FE
nodes of two ranks (a periodic seam cut by the FE partition; a seam within one rank is supported),
``half_interface_pairs`` without clipped surface cells, and whatever ``DistributedSimulation``
refuses (``set_period_x``, interactions added after a contact rebuild). Interface laws
(``mca.set_contact_law``), the break log and the interface and wear monitors
(``discrete.contact_output``, ``discrete.wear``, collective through ``mca.output_view()``) work as
on the rank-0 model (the rough friction study, ``hybrid.friction_study.run(...,
mca_parallel="distributed")``, tests/test_rough_friction_distributed.py).
"""
from __future__ import annotations

import time

import numpy as np
from mpi4py import MPI
from scipy import sparse

from continuum import compat
from discrete.distributed import DistributedSimulation, distributed_state, serial_state
from discrete.domain import sum_in_rank_order
from discrete.packing import Packing
from discrete.periodic import minimum_image
from hybrid import kernels
from hybrid.coupling import CoupledModel
from hybrid.multistep import BandSubcycler, band_step, SubcyclingError, band_stable_step, p1_element_stiffness


def _reverse_add(x) -> None:
    """Ghost entries of the la.Vector ``x`` added to their owners (ghosts left as they are)."""
    if compat.LEGACY:
        x.scatter_reverse(compat.dolfinx.la.ScatterMode.add)
    else:
        x.scatter_reverse(compat.dolfinx.la.InsertMode.add)


class DistributedBandSubcycler(BandSubcycler):
    """:class:`hybrid.multistep.BandSubcycler` with the band integrated rank-locally (MULTISTEP.md M2).

    Each rank integrates the band nodes it owns (the band *entries*: band indices, the FE nodes of one
    interface slot across a periodic MCA seam sharing one); its ghost band nodes receive the
    owners' v^{j+1/2} by the FE's forward scatter after every sub-step and drift themselves. Per
    sub-step t_j the force on an owned entry b is

        F_b = r_b^n - sum_cells K_e u_e(t_j) + (P^T F_MCA)_b + (G^T P^T T_MCA)_b,

    r_b^n = f_FE,b(t_n) + sum_cells K_e u_e(t_n) (MULTISTEP.md M2), the cell sums over the local
    cells touching the band (``p1_element_stiffness``, the ring at u_r^n + j tau v_r^{n+1/2}), the
    torque forces and the P^T F of between automata pinned to a neighbour rank ghost-accumulated by
    one reverse scatter; the spin G v and the between automata's state are those of the model's
    common step with the band's sub-step u and v. The set-up (``build_band``, the stable sub-step)
    is the rank-0 scheme's."""

    def __init__(self, model, layers: int = 1):
        if model.rotation and layers < 1:
            raise SubcyclingError("DistributedCoupledModel: band sub-cycling with rotation needs band_layers >= 1 "
                                  "(the spin cells must lie in the band)")
        super().__init__(model, layers)
        s, b = model.solid, self.band
        bi, ri = b.band_index, b.ring_index
        self._nodes = np.flatnonzero(bi >= 0)
        own_node = self._nodes < s.n_owned_nodes
        own_keys, ghost_keys = np.unique(bi[self._nodes[own_node]]), np.unique(bi[self._nodes[~own_node]])
        if len(np.intersect1d(own_keys, ghost_keys)):
            raise NotImplementedError("DistributedCoupledModel: a band slot is carried by FE nodes of two ranks")
        self._keys = np.concatenate([own_keys, ghost_keys])
        position = np.full(b.n, -1, np.int64)
        position[self._keys] = np.arange(len(self._keys))
        self._entry = position[bi[self._nodes]]
        self._own_nodes_b = self._nodes[own_node]
        self._own_entry_b = self._entry[own_node]
        self._own_e = slice(0, len(own_keys))
        self.owned_entries = own_keys
        ghost = ~own_node
        self._ghost_nodes_b, self._ghost_entry_b = self._nodes[ghost], self._entry[ghost]
        self._ghost_e = slice(len(own_keys), len(self._keys))
        count = np.bincount(self._own_entry_b, minlength=len(self._keys)).astype(float)
        share = (1.0 / np.maximum(count, 1.0))[self._own_entry_b]
        shape, ij = (len(self._keys), len(self._own_nodes_b)), (self._own_entry_b, np.arange(len(self._own_nodes_b)))
        self._sum_own = sparse.csr_matrix((np.ones(len(share)), ij), shape=shape)
        self._mean_own = sparse.csr_matrix((share, ij), shape=shape)
        self._slot_e = position[model.owned_slots]
        self._need_e = position[model._btw_slots]
        self._mass_e = b.mass[self._keys]
        self._inv_mass_e = np.repeat(1.0 / self._mass_e, 2)
        self._held_e = b.held[self._keys].reshape(-1)
        self._node_dofs = np.stack([2 * self._nodes, 2 * self._nodes + 1], axis=1)
        cells = np.flatnonzero((bi[s.cell_nodes] >= 0).any(axis=1))
        cn = s.cell_nodes[cells]
        is_band = bi[cn] >= 0
        if np.any(ri[cn][~is_band] < 0):
            raise RuntimeError("DistributedBandSubcycler: a node of a cell touching the band is in neither band "
                               "nor ring")
        self._ring_nodes = np.unique(cn[~is_band])
        row_of = np.full(s.n_nodes, -1, np.int64)
        row_of[self._nodes] = np.arange(len(self._nodes))
        col_of = np.full(s.n_nodes, -1, np.int64)
        col_of[self._nodes] = self._entry
        col_of[self._ring_nodes] = np.arange(len(self._ring_nodes))
        mat = s.material
        ke = p1_element_stiffness(s.grad[cells], s.area[cells], mat.lam, mat.mu).reshape(len(cells), 36)
        comp = np.arange(2)
        row = (2 * row_of[cn][:, :, None] + comp).reshape(len(cells), 6)
        col = (2 * col_of[cn][:, :, None] + comp).reshape(len(cells), 6)
        band_dof = np.repeat(is_band, 2, axis=1)
        rows, cols = np.repeat(row, 6, axis=1), np.tile(col, (1, 6))
        row_band, col_band = np.repeat(band_dof, 6, axis=1), np.tile(band_dof, (1, 6))
        bb, br = row_band & col_band, row_band & ~col_band
        nr = 2 * len(self._nodes)
        self._k_bb = sparse.csr_matrix((ke[bb], (rows[bb], cols[bb])), shape=(nr, 2 * len(self._keys)))
        self._k_br = sparse.csr_matrix((ke[br], (rows[br], cols[br])), shape=(nr, 2 * len(self._ring_nodes)))
        self._f_carrier = compat.dolfinx.fem.Function(s.V)
        self._v_carrier = compat.dolfinx.fem.Function(s.V)
        self._f_dofs = np.union1d(self._node_dofs.ravel(), model._torque_dofs).astype(np.int64)
        self._u_e: np.ndarray | None = None
        self._v_e: np.ndarray | None = None

    def stable_substep(self) -> float:
        """The band nodes' bound on the sub-step (the rank-0 scheme's; collective)."""
        m = self.model
        stiff = m._slot_mca_stiffness_all()
        value = band_stable_step(self.band, stiff) if m.comm.rank == m.root else None
        return m.comm.bcast(value, root=m.root)

    # ------------------------------------------------------------------ ghost exchange
    def _ghosts(self, values: np.ndarray) -> None:
        """Entries (n_entries, 2) of the ghost band nodes set, in place, from their owners' (forward
        scatter); the carrier then holds ``values`` at every local band node."""
        carrier = self._v_carrier.x.array
        own = self._own_nodes_b
        carrier[2 * own] = values[self._own_entry_b, 0]
        carrier[2 * own + 1] = values[self._own_entry_b, 1]
        if self.model.comm.size > 1:
            compat.scatter_forward(self._v_carrier.x)
        g = self._ghost_nodes_b
        values[self._ghost_entry_b, 0] = carrier[2 * g]
        values[self._ghost_entry_b, 1] = carrier[2 * g + 1]

    def _owned_mean(self, arr: np.ndarray) -> np.ndarray:
        """Entries (n_entries, 2) of the owned band nodes' nodal values (mean over one entry's nodes;
        zero on ghost entries)."""
        return self._mean_own @ arr.reshape(-1, 2)[self._own_nodes_b]

    def _owned_sum(self, arr: np.ndarray) -> np.ndarray:
        """Entries (n_entries, 2) of the owned band nodes' nodal values summed over one entry's nodes."""
        return self._sum_own @ arr.reshape(-1, 2)[self._own_nodes_b]

    def _cell_forces(self, u_e: np.ndarray, u_ring: np.ndarray, torque: np.ndarray | None,
                     between: bool = False) -> np.ndarray:
        """-sum_cells K_e u_e (+ G^T T of the slot torques, + P^T F of the between automata pinned
        here) on the owned entries, ghost-accumulated (one reverse scatter)."""
        buf = self._f_carrier.x.array
        buf[self._f_dofs] = 0.0
        elastic = self._k_bb @ u_e.reshape(-1) + self._k_br @ u_ring.reshape(-1)
        buf[self._node_dofs.ravel()] = -elastic
        if torque is not None:
            self.model._owned_torque_forces(torque, buf)
        if between:
            self.model._between_loads_into(buf, None)
        if self.model.comm.size > 1:
            _reverse_add(self._f_carrier.x)
        return self._owned_sum(buf)

    # ------------------------------------------------------------------ step
    def fast_loop(self, u0: np.ndarray, residual: np.ndarray, ur0: np.ndarray, vr: np.ndarray, record_energy: bool):
        """The ``n`` sub-steps of the MCA and the band (class docstring) from the entries' u^n ``u0``
        (owned and ghost) and ``self._v_e``; returns u^{n+1} of the entries (``self._v_e`` holds the
        last sub-step velocity) and, if asked, the energy at t_n (kinetic of band + MCA, MCA elastic,
        dissipated, external work), global."""
        m = self.model
        sim, n, dt = m.mca, m.substeps, m.dt
        tau = dt / n
        u, v = u0.copy(), self._v_e
        own, ghost, slot_e, need_e = self._own_e, self._ghost_e, self._slot_e, self._need_e
        held = self._held_e.reshape(-1, 2)[own]
        inv_mass = self._inv_mass_e.reshape(-1, 2)[own]
        vcar = self._v_carrier.x.array
        energy = None
        for j in range(n):
            rows = m._rows()
            a = sim.aut
            a.u[rows] = u[slot_e]
            a.x[rows] = a.x_ref[rows] + a.u[rows]
            a.v[rows] = v[slot_e]
            spin = m._slot_spins(vcar) if m.rotation else (None, None)
            if m.rotation:
                a.omg[rows] = spin[0]
            if m._has_between:
                m._set_between(u[need_e], v[need_e], spin[1])
            sim.step()
            rows = m._rows()
            a = sim.aut
            force = residual + self._cell_forces(u, ur0 + (j * tau) * vr, a.torque[rows] if m.rotation else None,
                                                 between=m._has_between)
            force[slot_e] += a.force[rows]
            v_old = v[own].copy() if j == 0 else None
            v[own] += tau * force[own] * inv_mass
            v[own] = np.where(held, 0.0, v[own])
            u[own] += tau * v[own]
            self._ghosts(v)
            u[ghost] += tau * v[ghost]
            if j == 0 and record_energy:
                e = sim.energy()
                band_ke = float(np.sum(0.5 * v_old * v[own] / inv_mass))
                band_ke = float(sum_in_rank_order(m.comm, np.array([band_ke]))[0])
                energy = (e["kinetic"] + band_ke, e["elastic"], sum(e["dissipated"].values()), e["external_work"])
        return u, energy

    def step(self, record_energy: bool) -> tuple:
        """The coupled step, rank-local; returns (mca_energy, kinetic_fix, times) for the ledger row."""
        m, s = self.model, self.model.solid
        t0 = time.perf_counter()
        if self._v_e is None:
            self._v_e = self._owned_mean(s.v.x.array)
            self._ghosts(self._v_e)
        if self._u_e is None:
            self._u_e = self._owned_mean(s.u.x.array)
            self._ghosts(self._u_e)
        u0 = self._u_e.copy()
        u0[self._own_e] = self._owned_mean(s.u.x.array)[self._own_e]
        f_b = self._owned_sum(s.force)
        v_old = s.v.x.array[self._own_dofs].copy()
        out = {"fe_band_ke": 0.0, "mca_energy": None, "times": [t0, t0, t0, t0]}

        def advance_band(u_arr: np.ndarray, v_arr: np.ndarray) -> None:
            out["fe_band_ke"] = float(np.sum(0.5 * s.mass[self._own_dofs] * v_old * v_arr[self._own_dofs]))
            ta = time.perf_counter()
            ring = self._ring_nodes
            vr = v_arr.reshape(-1, 2)[ring]
            ur0 = u_arr.reshape(-1, 2)[ring] - m.dt * vr
            residual = f_b - self._cell_forces(u0, ur0, None)
            self._v_carrier.x.array[self._node_dofs] = self._v_e[self._entry]
            tb = time.perf_counter()
            m._record_mca_receivers(before=True)
            u, out["mca_energy"] = self.fast_loop(u0, residual, ur0, vr, record_energy)
            m._record_mca_receivers(before=False)
            tc = time.perf_counter()
            self._u_e = u
            u_arr.reshape(-1, 2)[self._nodes] = u[self._entry]
            v_arr.reshape(-1, 2)[self._nodes] = ((u - u0) / m.dt)[self._entry]
            out["times"] = [ta, tb, tc, time.perf_counter()]

        return band_step(m.comm, s, advance_band, out, t0, record_energy)

    def state(self) -> dict[str, np.ndarray] | None:
        """Collective: on the root the band nodes' sub-step velocity in band order (the layout of
        :meth:`BandSubcycler.state`, rank-independent; gathered for output only), None elsewhere."""
        m = self.model
        if self._v_e is None:
            return {} if m.comm.rank == m.root else None
        parts = m.comm.gather((self._keys[self._own_e], self._v_e[self._own_e]), root=m.root)
        if m.comm.rank != m.root:
            return None
        v = np.zeros((self.band.n, 2))
        for keys, vals in parts:
            v[keys] = vals
        return {"v_fine": v}

    def load_state(self, state: dict | None) -> None:
        """Collective: restore a :meth:`state` given on the root (ignored elsewhere)."""
        m = self.model
        v = m.comm.bcast(None if state is None else state.get("v_fine"), root=m.root)
        if v is not None and np.shape(v) != (self.band.n, 2):
            raise ValueError(f"band state: v_fine has shape {np.shape(v)}, this band {(self.band.n, 2)}")
        self._v_e = None if v is None else np.array(v, dtype=float)[self._keys]
        self._u_e = None


class DistributedCoupledModel(CoupledModel):
    """:class:`CoupledModel` with the MCA distributed over ``solid.comm`` (module docstring).

    Same arguments as :class:`CoupledModel`; ``mca_options`` go to
    :class:`discrete.distributed.DistributedSimulation` (``pinned`` is set here and may not be
    given). ``self.mca`` is the distributed MCA on every rank; ``self.owned_slots`` the interface
    slots whose node-automata this rank owns.
    """

    def __init__(self, solid, packing: Packing, materials, interface, *, dt: float | None = None,
                 substeps: int | str = 1, subcycling: str = "band", band_layers: int = 1,
                 band_step_fraction: float = 0.5, half_interface_pairs: bool = True, rotation: bool = True,
                 mca_options: dict | None = None):
        if substeps != 1 and subcycling != "band":
            raise NotImplementedError(f"DistributedCoupledModel: subcycling = {subcycling!r} is not supported; "
                                      f"sub-cycling (substeps = {substeps!r}) only with the transition band, "
                                      f"subcycling='band'")
        if mca_options and "pinned" in mca_options:
            raise ValueError("DistributedCoupledModel: mca_options may not contain 'pinned' (the node-automata "
                             "are pinned to the owners of their FE nodes)")
        super().__init__(solid, packing, materials, interface, dt=dt, substeps=substeps, subcycling=subcycling,
                         band_layers=band_layers, band_step_fraction=band_step_fraction,
                         half_interface_pairs=half_interface_pairs, rotation=rotation, mca_options=mca_options)

    # ------------------------------------------------------------------ set-up hooks
    def _build_mca(self, packing: Packing, materials, options: dict, half_interface_pairs: bool):
        """The distributed MCA, node-automata pinned to the owners of their nodes; the stable step
        and the slot masses (set-up only: one Allreduce)."""
        imap, comm = self.map, self.comm
        own_nodes = self.nodes[: self.n_owned].astype(np.int64)
        own_slots = self.node_slots[: self.n_owned]
        lo = np.full(imap.n_slots, comm.size, np.int64)
        hi = np.full(imap.n_slots, -1, np.int64)
        lo[own_slots] = comm.rank
        hi[own_slots] = comm.rank
        slot_lo, slot_hi = np.zeros_like(lo), np.zeros_like(hi)
        comm.Allreduce(lo, slot_lo, op=MPI.MIN)
        comm.Allreduce(hi, slot_hi, op=MPI.MAX)
        if np.any(slot_lo != slot_hi):
            k = int(np.flatnonzero(slot_lo != slot_hi)[0])
            x, y = imap.slot_xy[k]
            raise NotImplementedError(f"DistributedCoupledModel: the interface slot at ({x:.6g}, {y:.6g}) is carried "
                                      f"by FE nodes owned by ranks {int(slot_lo[k])} and {int(slot_hi[k])} (a periodic "
                                      f"FE seam cut by the partition); not supported")
        self._has_between = len(imap.automata) > imap.n_slots
        pin = self._pin_between(slot_lo)
        pinned = (imap.automata, np.concatenate([slot_lo, pin]))
        self.mca = DistributedSimulation(packing, materials, comm, pinned=pinned, **options)
        sim = self.mca
        sim.set_coupled(imap.automata)
        clipped = sim.surface_cells == "clipped"
        if half_interface_pairs and not clipped:
            raise NotImplementedError("DistributedCoupledModel: half_interface_pairs with surface_cells='full' "
                                      "is not supported (use the default clipped cells)")
        self.owned_slots = np.unique(own_slots)
        self._own_nodes = own_nodes
        self._own_compact = np.searchsorted(self.owned_slots, own_slots).astype(np.int64)
        self._own_share = np.ascontiguousarray(self._share[: self.n_owned])
        self._own_gids = imap.node_automata[self.owned_slots]
        self._rows_at = -1
        share = 1.0 if clipped else 0.5
        mass = self._restrict_mine(share * sim.aut.mass[self._rows()], share * sim.aut.mass[self._between_rows()])
        slot_mass = np.zeros_like(mass)
        comm.Allreduce(mass, slot_mass, op=MPI.SUM)
        self._setup_exchange()
        return sim.dt_stable, slot_mass

    def _setup_exchange(self) -> None:
        s = self.solid
        self._f_carrier = compat.dolfinx.fem.Function(s.V)
        self._t_carrier = compat.dolfinx.fem.Function(s.V)
        self._iface_dofs = np.sort(np.concatenate([2 * self.nodes, 2 * self.nodes + 1])).astype(np.int64)
        self._own_dofs = np.stack([2 * self._own_nodes, 2 * self._own_nodes + 1], axis=1)
        slot_of_node = np.full(s.n_nodes, -1, np.int64)
        slot_of_node[self.nodes] = self.node_slots
        match = slot_of_node[self._spin_nodes] == self._spin_slots[:, None]
        if len(match) and not np.all(match.any(axis=1)):
            raise RuntimeError("DistributedCoupledModel: a spin cell has no corner on its interface slot")
        corner = np.argmax(match, axis=1) if len(match) else np.zeros(0, np.int64)
        cell_node = self._spin_nodes[np.arange(len(corner)), corner]
        self._spin_dof = (2 * cell_node).astype(self._spin_slots.dtype)
        self._spin_dofs_all = np.union1d(self._spin_dof, 2 * self.nodes).astype(np.int64)
        self._force_dofs = np.union1d(self._torque_dofs, self._iface_dofs).astype(np.int64)

    def _slot_mca_stiffness_all(self) -> np.ndarray:
        """Gershgorin stiffness 2 sum_a P_aj sum_pairs(a) (k_n + k_t) of the interface automata on each
        slot (linked pairs), from the owners' local pairs (an owner holds every pair of its automata);
        one Allreduce."""
        sim = self.mca
        p, n = sim.pairs, len(sim.aut)
        k_aut = np.zeros(n)
        lk = p.linked == 1
        np.add.at(k_aut, p.pi[lk], p.kn[lk] + p.kt[lk])
        np.add.at(k_aut, p.pj[lk], p.kn[lk] + p.kt[lk])
        local = self._restrict_mine(2.0 * k_aut[self._rows()], 2.0 * k_aut[self._between_rows()])
        out = np.zeros_like(local)
        self.comm.Allreduce(local, out, op=MPI.SUM)
        return out

    def _band_subcycler(self, layers: int) -> DistributedBandSubcycler:
        return DistributedBandSubcycler(self, layers)

    def _set_mca_step(self, dt: float) -> None:
        if not dt <= self.mca.dt_stable * (1.0 + 1e-12):
            raise ValueError(f"MCA time step {dt:.6g} s exceeds its stable step {self.mca.dt_stable:.6g} s")
        self.mca.dt = float(dt)

    def _global_mca_energy(self, mca_energy):
        return mca_energy

    def _rows(self) -> np.ndarray:
        """Local rows of the owned node-automata in slot order (recomputed after a contact rebuild)."""
        sim = self.mca
        if self._rows_at != sim.rebuilds:
            found = []
            for gids in (self._own_gids, self._btw_gids):
                rows = np.searchsorted(sim.gid, gids)
                if len(rows) and not (np.array_equal(sim.gid[rows], gids) and np.all(sim.owned[rows])):
                    raise RuntimeError("DistributedCoupledModel: an interface automaton left the rank it is pinned to")
                found.append(rows)
            (self._own_rows, self._btw_rows), self._rows_at = found, sim.rebuilds
        return self._own_rows

    def _between_rows(self) -> np.ndarray:
        """Local rows of the between-node automata pinned to this rank (``self._btw``)."""
        self._rows()
        return self._btw_rows

    # ------------------------------------------------------------------ automata between nodes
    def _pin_between(self, slot_owner: np.ndarray) -> np.ndarray:
        """The rank of each automaton between interface nodes (imap.automata[n_slots:]): the owner of
        its slot a if that rank holds every FE copy of slot b (owned or ghost), else the owner of b if
        it holds every copy of a (set-up: one Allreduce). Sets ``self._btw`` (the indices, into the
        between automata, of those pinned here), their weights and the local copies of their slots."""
        imap, comm, n = self.map, self.comm, self.map.n_slots
        sa, sb, wa = imap.slot_a[n:], imap.slot_b[n:], imap.weight_a[n:]
        local_count = np.bincount(self.node_slots, minlength=n)
        complete = local_count == self.slot_multiplicity
        ok = np.zeros((2, len(sa)), np.int64)
        ok[0] = (slot_owner[sa] == comm.rank) & complete[sb]
        ok[1] = (slot_owner[sb] == comm.rank) & complete[sa]
        ok_all = np.zeros_like(ok)
        comm.Allreduce(ok, ok_all, op=MPI.MAX)
        pin = np.where(ok_all[0] > 0, slot_owner[sa], np.where(ok_all[1] > 0, slot_owner[sb], -1))
        if np.any(pin < 0):
            k = int(np.flatnonzero(pin < 0)[0])
            xa, ya = imap.slot_xy[sa[k]]
            xb, yb = imap.slot_xy[sb[k]]
            raise NotImplementedError(
                f"DistributedCoupledModel: the automaton between interface nodes ({xa:.6g}, {ya:.6g}) and "
                f"({xb:.6g}, {yb:.6g}) has no rank owning one of them with the other as owned or ghost node")
        mine = np.flatnonzero(pin == comm.rank)
        self._btw = mine
        self._btw_gids = imap.automata[n + mine]
        self._btw_w = wa[mine]
        self._btw_slots, inv = np.unique(np.concatenate([sa[mine], sb[mine]]), return_inverse=True)
        self._btw_a, self._btw_b = inv[: len(mine)], inv[len(mine):]
        copy = np.flatnonzero(np.isin(self.node_slots, self._btw_slots))
        self._btw_nodes = self.nodes[copy].astype(np.int64)
        self._btw_compact = np.searchsorted(self._btw_slots, self.node_slots[copy]).astype(np.int64)
        self._btw_share = np.ascontiguousarray(self._share[copy])
        self._btw_rows = np.zeros(0, np.int64)
        return pin

    def _restrict_mine(self, node_values: np.ndarray, between_values: np.ndarray) -> np.ndarray:
        """P^T of this rank's automata (owned node-automata, then the between ones pinned here; the
        slot-a terms first, then the slot-b terms) as a full slot array; summed over the ranks by the caller."""
        out = np.zeros((self.map.n_slots,) + node_values.shape[1:])
        out[self.owned_slots] = node_values
        w = self._btw_w.reshape((-1,) + (1,) * (between_values.ndim - 1))
        np.add.at(out, self._btw_slots[self._btw_a], w * between_values)
        np.add.at(out, self._btw_slots[self._btw_b], (1.0 - w) * between_values)
        return out

    def _set_between(self, u_need: np.ndarray, v_need: np.ndarray, w_need: np.ndarray | None) -> None:
        """The between automata pinned here from the values (u, v, spin) of their slots (compact order):
        u_i = w_i u_a + (1 - w_i) u_b, x_i = X_i + u_i, likewise v and omega (coupling.InterfaceMap)."""
        rows = self._between_rows()
        if not len(rows):
            return
        a = self.mca.aut
        w = self._btw_w[:, None]
        a.u[rows] = w * u_need[self._btw_a] + (1.0 - w) * u_need[self._btw_b]
        a.x[rows] = a.x_ref[rows] + a.u[rows]
        a.v[rows] = w * v_need[self._btw_a] + (1.0 - w) * v_need[self._btw_b]
        if w_need is not None:
            a.omg[rows] = self._btw_w * w_need[self._btw_a] + (1.0 - self._btw_w) * w_need[self._btw_b]

    def _between_loads_into(self, f_buf: np.ndarray | None, t_buf: np.ndarray | None) -> None:
        """Add the P^T F (into the nodal ``f_buf``) and P^T T (into ``t_buf`` at the dofs 2 j) of the
        between automata pinned here to the local copies of their slots, split by the slot's share;
        not yet ghost-accumulated."""
        rows = self._between_rows()
        if not len(rows):
            return
        a, w = self.mca.aut, self._btw_w
        nc = len(self._btw_slots)
        for buf, val, dim in ((f_buf, a.force[rows], 2), (t_buf, a.torque[rows], 1)):
            if buf is None:
                continue
            wv = w.reshape((-1,) + (1,) * (val.ndim - 1))
            slot = np.zeros((nc,) + val.shape[1:])
            np.add.at(slot, self._btw_a, wv * val)
            np.add.at(slot, self._btw_b, (1.0 - wv) * val)
            share = self._btw_share.reshape((-1,) + (1,) * (val.ndim - 1))
            per_copy = (share * slot[self._btw_compact]).reshape(len(self._btw_nodes), -1)
            for c in range(dim):
                np.add.at(buf, 2 * self._btw_nodes + c, per_copy[:, c])

    # ------------------------------------------------------------------ step
    def step(self, record_energy: bool = False) -> None:
        """One coupled step (CoupledModel.step), the exchange rank-local (module docstring)."""
        if self._band is not None:
            mca_energy, kinetic_fix, times = self._band.step(record_energy)
            self._finish_step(record_energy, mca_energy, kinetic_fix, times)
            return
        t0 = time.perf_counter()
        sim, s = self.mca, self.solid
        self._record_mca_receivers(before=True)
        rows = self._rows()
        a = sim.aut
        n_os = len(self.owned_slots)
        u_slot, v_slot = np.zeros((n_os, 2)), np.zeros((n_os, 2))
        kernels.gather_slots(self._fe_u, self._fe_v, self._own_nodes, self._own_compact, self._own_share,
                             u_slot, v_slot)
        a.u[rows] = u_slot
        a.x[rows] = a.x_ref[rows] + a.u[rows]
        a.v[rows] = v_slot
        spin = self._slot_spins() if self.rotation else (None, None)
        if self.rotation:
            a.omg[rows] = spin[0]
        if self._has_between:
            nc = len(self._btw_slots)
            u_need, v_need = np.zeros((nc, 2)), np.zeros((nc, 2))
            kernels.gather_slots(self._fe_u, self._fe_v, self._btw_nodes, self._btw_compact, self._btw_share,
                                 u_need, v_need)
            self._set_between(u_need, v_need, spin[1])
        t1 = time.perf_counter()
        sim.step()
        self._record_mca_receivers(before=False)
        mca_energy = None
        if record_energy:
            e = sim.energy()
            mca_energy = (e["kinetic"], e["elastic"], sum(e["dissipated"].values()), e["external_work"])
        t2 = time.perf_counter()
        rows = self._rows()
        a = sim.aut
        force = a.force[rows][self._own_compact] * self._own_share[:, None]
        if (self.rotation and self.comm.size > 1) or self._has_between:
            self._apply_owned_torque(a.torque[rows] if self.rotation else None, force)
        else:
            carrier = self._f_carrier.x.array
            carrier[self._own_dofs] = force
            if self.comm.size > 1:
                compat.scatter_forward(self._f_carrier.x)
            s.force[self._iface_dofs] += carrier[self._iface_dofs]
            if self.rotation:
                self._apply_owned_torque(a.torque[rows])
        t3 = time.perf_counter()
        s.step(record_energy=record_energy)
        t4 = time.perf_counter()
        self._finish_step(record_energy, mca_energy, 0.0, (t0, t1, t2, t3, t4))

    def _slot_spins(self, v: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray | None]:
        """Spin of the owned node-automata and (between automata: else None) of the slots of the
        between automata pinned here (compact order), from the nodal velocity ``v`` (owned + ghost
        entries; default the FE's v): the cell sums of ``kernels.spin_partial`` at the nodal dof 2 j,
        ghost-accumulated to the node's owner (and, for the between automata, forward-scattered back
        to the ghost copies: a slot's value is the sum over its FE copies, all local by the pinning)."""
        buf = self._t_carrier.x.array
        buf[self._spin_dofs_all] = 0.0
        kernels.spin_partial(self._fe_v if v is None else v, self._spin_nodes, self._spin_grad, self._spin_dof,
                             self._spin_weight, buf)
        if self.comm.size > 1:
            if self._has_between:
                compat.scatter_add(self._t_carrier.x)
            else:
                _reverse_add(self._t_carrier.x)
        spin = np.zeros(len(self.owned_slots))
        np.add.at(spin, self._own_compact, buf[2 * self._own_nodes])
        if not self._has_between:
            return spin, None
        need = np.zeros(len(self._btw_slots))
        np.add.at(need, self._btw_compact, buf[2 * self._btw_nodes])
        return spin, need

    def _owned_torque_forces(self, torque: np.ndarray, buf: np.ndarray) -> None:
        """buf += G^T T over the local cells (not yet ghost-accumulated) of the slot torques: those of
        the owned node-automata ``torque`` (owned-slot order) plus P^T T of the between automata
        (added at their slots' copies and ghost-accumulated to the slot owner first), the totals
        forward-scattered to the ghost copies of the nodes."""
        carrier = self._t_carrier.x.array
        carrier[self._spin_dofs_all] = 0.0
        if self._has_between:
            self._between_loads_into(None, carrier)
            if self.comm.size > 1:
                _reverse_add(self._t_carrier.x)
            total = torque.copy()
            np.add.at(total, self._own_compact, carrier[2 * self._own_nodes])
            torque = total
        carrier[2 * self._own_nodes] = torque[self._own_compact]
        if self.comm.size > 1:
            compat.scatter_forward(self._t_carrier.x)
        kernels.torque_forces(carrier, self._spin_nodes, self._spin_grad, self._spin_dof, self._spin_weight, buf)

    def _apply_owned_torque(self, torque: np.ndarray | None, force: np.ndarray | None = None) -> None:
        """Nodal forces G^T T of the owned slot torques (None: no rotation): T forward-scattered to the
        ghost copies of the nodes, then ``kernels.torque_forces`` over the local cells, ghost-accumulated;
        with ``force`` (the owned nodes' MCA forces) and P^T F of the between automata pinned here added
        before that accumulation, so that one scatter carries them to the owners and ghost copies."""
        buf = self._torque_force.x.array
        buf[self._force_dofs] = 0.0
        if torque is not None:
            self._owned_torque_forces(torque, buf)
        if force is not None:
            buf[self._own_dofs] += force
        if self._has_between:
            self._between_loads_into(buf, None)
        if self.comm.size > 1:
            compat.scatter_add(self._torque_force.x)
        self.solid.force[self._force_dofs] += buf[self._force_dofs]

    # ------------------------------------------------------------------ receivers
    def _record_mca_receivers(self, before: bool) -> None:
        """Each rank records the receiver automata it owns (zeros elsewhere); summed over the ranks
        in :meth:`seismogram` only."""
        rec = getattr(self, "_receivers", None)
        if rec is None or not len(rec["automata"]):
            return
        sim, idx = self.mca, rec["automata"]
        rows, mine = self._owned_receivers()
        if before:
            u = np.zeros((len(idx), 2))
            du = sim.aut.u[rows].copy()
            du[:, 0] = minimum_image(du[:, 0], sim.period_x)
            u[mine] = du
            vh = np.zeros((len(idx), 2))
            vh[mine] = 0.5 * sim.aut.v[rows]
            rec["pending"] = (u, vh)
        else:
            u, vh = rec.pop("pending")
            vh[mine] += 0.5 * sim.aut.v[rows]
            rec["u"].append(u)
            rec["v"].append(vh)

    def seismogram(self) -> dict[str, np.ndarray]:
        """As :meth:`CoupledModel.seismogram`; the MCA records summed over the ranks (output only)."""
        rec = self._receivers
        fe = self.solid.seismogram()
        nr, nt = len(rec["points"]), len(fe["t"])
        u, v = np.zeros((nr, nt, 2)), np.zeros((nr, nt, 2))
        u[rec["fe_rows"]], v[rec["fe_rows"]] = fe["u"], fe["v"]
        if len(rec["automata"]) and len(rec["u"]):
            local = np.stack(self._mca_receiver_fields())
            total = np.zeros_like(local)
            self.comm.Allreduce(local, total, op=MPI.SUM)
            u[rec["mca_rows"]], v[rec["mca_rows"]] = total[0][:, :nt], total[1][:, :nt]
        return {"t": fe["t"], "points": rec["points"].copy(), "u": u, "v": v}

    # ------------------------------------------------------------------ checkpoints
    def state(self) -> dict[str, np.ndarray] | None:
        """Collective: the complete state on rank 0 (None elsewhere), rank-independent, in the layout
        of :meth:`CoupledModel.state`: ``solid/*``; ``mca/*`` the distributed MCA's state in the serial
        engine's layout (``discrete.distributed.serial_state``; with the break log, if on);
        ``coupling/*`` (the slot forces and torques of the last exchange are the node-automata's
        F_a, T_a, as the rank-0 path's P^T F with weights 1 and 0; the MCA receiver records summed
        over the ranks, each recorded by one rank only); plus ``mca_partition/*`` (RCB boxes,
        migration and repartition counters), which :meth:`CoupledModel.load_state` ignores."""
        solid = self.solid.state()
        mca = self.mca.state(root=self.root)
        band = self._band.state() if self._band is not None else None
        try:
            log = self.mca.break_log()
        except ValueError:
            log = None
        rec = getattr(self, "_receivers", None)
        records = None
        if rec is not None:
            local = np.ascontiguousarray(np.stack(self._mca_receiver_fields()))
            records = np.zeros_like(local) if self.comm.rank == self.root else None
            self.comm.Reduce(local, records, op=MPI.SUM, root=self.root)
        if self.comm.rank != self.root:
            return None
        serial, partition = serial_state(mca)
        if log is not None:
            serial["sim/break_log_enabled"] = np.int8(1)
            serial.update({f"break_log/{k}": v for k, v in log.items()})
        aut = self.map.automata
        out = {f"solid/{k}": v for k, v in solid.items()}
        out.update({f"mca/{k}": v for k, v in serial.items()})
        out.update({f"mca_partition/{k}": v for k, v in partition.items()})
        out.update({"coupling/t": np.float64(self.t), "coupling/step_count": np.int64(self.step_count),
                    "coupling/dt": np.float64(self.dt), "coupling/substeps": np.int64(self.substeps),
                    "coupling/ledger": self.energy_array(),
                    "coupling/slot_force": self.map.restrict(np.asarray(serial["aut/force"], float)[aut]),
                    "coupling/slot_torque": self.map.restrict(np.asarray(serial["aut/torque"], float)[aut])})
        if band is not None:
            out.update({f"coupling/band/{k}": v for k, v in band.items()})
        if rec is not None:
            out.update({"coupling/receiver_points": rec["points"].copy(), "coupling/receiver_u": records[0],
                        "coupling/receiver_v": records[1]})
        return out

    def load_state(self, state: dict[str, np.ndarray] | None) -> None:
        """Collective: restore a :meth:`state`, or a :meth:`CoupledModel.state` (the same layout; its
        MCA must hold no interactions), given on rank 0 (ignored elsewhere), into a model built
        identically, on any rank count. The MCA partition is the checkpoint's if it has as many boxes
        as ranks, else a new RCB (the node-automata stay with their FE nodes' owners); the break log
        as in the state (on or off, as ``Simulation.load_state``). ValueError naming what differs."""
        root = self.comm.rank == self.root
        rec = getattr(self, "_receivers", None)
        problem, mca = None, None
        if root:
            try:
                if state is None:
                    raise ValueError("rank 0 needs the state dict")
                if (int(state["coupling/substeps"]) != self.substeps
                        or abs(float(state["coupling/dt"]) - self.dt) > 1e-12 * self.dt):
                    raise ValueError(f"the state has dt = {float(state['coupling/dt']):.17g} s with "
                                     f"{int(state['coupling/substeps'])} MCA sub-steps, this model dt = "
                                     f"{self.dt:.17g} s with {self.substeps}")
                if ("coupling/receiver_points" in state) != (rec is not None):
                    raise ValueError("receivers differ (add the same receivers before load_state)")
                if rec is not None and len(state["coupling/receiver_u"]) != len(rec["automata"]):
                    raise ValueError(f"{len(state['coupling/receiver_u'])} MCA receivers in the state, "
                                     f"{len(rec['automata'])} here")
                partition = {k[14:]: v for k, v in state.items() if k.startswith("mca_partition/")}
                mca = distributed_state({k[4:]: v for k, v in state.items() if k.startswith("mca/")}, partition)
                if len(mca["aut/x"]) != self.mca.n_total:
                    raise ValueError(f"the state has {len(mca['aut/x'])} automata, this model {self.mca.n_total}")
            except (ValueError, KeyError) as err:
                problem = f"{type(err).__name__}: {err}"
        problem = self.comm.bcast(problem, root=self.root)
        if problem:
            raise ValueError(f"DistributedCoupledModel.load_state: {problem}")
        self.solid.load_state({k[6:]: v for k, v in state.items() if k.startswith("solid/")} if root else None)
        self.mca.load_state(self.comm.bcast(mca, root=self.root))
        log = None
        if root and int(state.get("mca/sim/break_log_enabled", 0)):
            log = {k[14:]: v for k, v in state.items() if k.startswith("mca/break_log/")}
        self.mca.load_break_log(self.comm.bcast(log, root=self.root))
        self._rows_at = -1
        if self._band is not None:
            self._band.load_state({k[14:]: v for k, v in state.items() if k.startswith("coupling/band/")}
                                  if root else None)
        self._load_coupling_scalars(state, root)
        if rec is not None:
            records = np.stack([np.asarray(state["coupling/receiver_u"]), np.asarray(state["coupling/receiver_v"])]) \
                if root else None
            records = np.array(self.comm.bcast(records, root=self.root), dtype=float)
            self._keep_owned_records(records)
            rec["u"].reset(records[0].transpose(1, 0, 2))
            rec["v"].reset(records[1].transpose(1, 0, 2))
            rec.pop("pending", None)

    def _owned_receivers(self) -> tuple[np.ndarray, np.ndarray]:
        """Local rows of the MCA receiver automata this rank owns and the mask of those receivers."""
        sim, idx = self.mca, self._receivers["automata"]
        pos = np.minimum(np.searchsorted(sim.gid, idx), max(len(sim.gid) - 1, 0))
        mine = (sim.gid[pos] == idx) & sim.owned[pos] if len(sim.gid) else np.zeros(len(idx), bool)
        return pos[mine], mine

    def _keep_owned_records(self, records: np.ndarray) -> None:
        """Zero, in place, the MCA receiver records (2, n, nt, 2) of the automata this rank does not
        own (each record is summed over the ranks in :meth:`seismogram`)."""
        records[:, ~self._owned_receivers()[1]] = 0.0

    def slot_mca_stiffness(self) -> np.ndarray:
        return self._slot_mca_stiffness_all()

    def owned_band_entries(self) -> int:
        """How many band DOFs (band sub-cycling) this rank integrates; 0 without sub-cycling."""
        return 0 if self._band is None else len(self._band.owned_entries)


def lamb_model(per_wavelength: int, offsets_in_wavelengths: list[float], amplitude: float = 1e6,
               mca_parallel: str = "distributed", comm: MPI.Comm = MPI.COMM_WORLD):
    """hybrid/lamb.py ``build`` with the MCA on rank 0 (``mca_parallel="rank0"``, CoupledModel) or
    distributed (``"distributed"``): the model, its set-up and the receivers (FE side at -a, MCA side at +a)."""
    from continuum.loads import Absorbing, PointSource, Ricker
    from continuum.solver import ExplicitSolid
    from continuum.verification import ROCK
    from hybrid import lamb
    from hybrid.verification import mca_material

    if mca_parallel not in ("rank0", "distributed"):
        raise ValueError(f"mca_parallel must be 'rank0' or 'distributed', got {mca_parallel!r}")
    setup = lamb.lamb_setup(per_wavelength, offsets_in_wavelengths, ROCK)
    tm = lamb.fe_mesh(setup, comm)
    source = PointSource((0.0, 0.0), (0.0, -1.0), amplitude, Ricker(setup.f0))
    solid = ExplicitSolid(tm, ROCK, bcs=[Absorbing("left"), Absorbing("bottom")], sources=[source])
    cls = DistributedCoupledModel if mca_parallel == "distributed" else CoupledModel
    model = cls(solid, lamb.mca_packing(setup), [mca_material(ROCK)], "interface")
    points = [(-a, 0.0) for a in setup.offsets] + [(a, 0.0) for a in setup.offsets]
    model.add_receivers(points)
    return model, setup


def lamb_records_to_file(path: str, per_wavelength: int, offsets_in_wavelengths: list[float], amplitude: float,
                         mca_parallel: str, steps: int | None = None) -> None:
    """Run :func:`lamb_model` to its end time (or ``steps`` steps), energy every 10 steps; rank 0 writes
    the seismograms and the energy rows to ``path`` (.npz)."""
    import time
    model, setup = lamb_model(per_wavelength, offsets_in_wavelengths, amplitude, mca_parallel)
    t0 = time.perf_counter()
    if steps is None:
        model.run(setup.t_end, energy_every=10)
    else:
        for _ in range(steps):
            model.step(record_energy=model.step_count % 10 == 0)
    wall = time.perf_counter() - t0
    seis = model.seismogram()
    if model.comm.rank == 0:
        np.savez(path, t=seis["t"], u=seis["u"], v=seis["v"], energy=model.energy_array(),
                 steps=model.step_count, wall=wall)
