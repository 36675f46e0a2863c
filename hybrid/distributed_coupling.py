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
weights are 1 and 0, so the state and forces are bitwise those of the rank-0 path. Supported: the
common step (``substeps=1``), case b, rotation (spin and torque exchange), receivers in both domains
(gathered for output only), the energy ledger (global sums in rank order), checkpoints
(``state`` / ``load_state``, hence ``hybrid.checkpoint``): the state is rank-independent and in the
layout of :meth:`CoupledModel.state` (the MCA in the serial engine's layout,
``discrete.distributed.serial_state``, plus the partition under ``mca_partition/``), so a
checkpoint continues on any rank count and in either model (a CoupledModel checkpoint restarts a
DistributedCoupledModel and back; tests/test_distributed_checkpoint.py), the break log
included. NotImplementedError: sub-cycling (``substeps`` other than 1), automata between
interface nodes (mesh step k > 1 automaton sizes), an interface slot carried by FE nodes of two
ranks (a periodic seam cut by the FE partition; a seam within one rank is supported),
``half_interface_pairs`` without clipped surface cells, and whatever ``DistributedSimulation``
refuses (rigid surfaces, drives, wear monitors, ``set_period_x``).
"""
from __future__ import annotations

import numpy as np
from mpi4py import MPI

from continuum import compat
from discrete.distributed import DistributedSimulation, distributed_state, serial_state
from discrete.packing import Packing
from discrete.periodic import minimum_image
from hybrid import kernels
from hybrid.coupling import CoupledModel


def _reverse_add(x) -> None:
    """Ghost entries of the la.Vector ``x`` added to their owners (ghosts left as they are)."""
    if compat.LEGACY:
        x.scatter_reverse(compat.dolfinx.la.ScatterMode.add)
    else:
        x.scatter_reverse(compat.dolfinx.la.InsertMode.add)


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
        if substeps != 1:
            raise NotImplementedError(f"DistributedCoupledModel: substeps = {substeps!r} (sub-cycling) is not "
                                      f"supported; only the common step substeps=1")
        if mca_options and "pinned" in mca_options:
            raise ValueError("DistributedCoupledModel: mca_options may not contain 'pinned' (the node-automata "
                             "are pinned to the owners of their FE nodes)")
        super().__init__(solid, packing, materials, interface, dt=dt, substeps=1, subcycling=subcycling,
                         band_layers=band_layers, band_step_fraction=band_step_fraction,
                         half_interface_pairs=half_interface_pairs, rotation=rotation, mca_options=mca_options)

    # ------------------------------------------------------------------ set-up hooks
    def _build_mca(self, packing: Packing, materials, options: dict, half_interface_pairs: bool):
        """The distributed MCA, node-automata pinned to the owners of their nodes; the stable step
        and the slot masses (set-up only: one Allreduce)."""
        imap, comm = self.map, self.comm
        if len(imap.automata) != imap.n_slots:
            raise NotImplementedError(
                f"DistributedCoupledModel: {len(imap.automata) - imap.n_slots} automata lie between interface "
                f"nodes (mesh step k > 1 automaton sizes); only one automaton per interface node (case b)")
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
        self.mca = DistributedSimulation(packing, materials, comm, pinned=(imap.node_automata, slot_lo), **options)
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
        mass = np.zeros(imap.n_slots)
        mass[self.owned_slots] = share * sim.aut.mass[self._rows()]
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
        """Gershgorin stiffness 2 sum_pairs(a) (k_n + k_t) of each node-automaton (linked pairs), from
        the owner's local pairs (it holds every pair of an owned automaton); one Allreduce."""
        sim = self.mca
        p, n = sim.pairs, len(sim.aut)
        k_aut = np.zeros(n)
        lk = p.linked == 1
        np.add.at(k_aut, p.pi[lk], p.kn[lk] + p.kt[lk])
        np.add.at(k_aut, p.pj[lk], p.kn[lk] + p.kt[lk])
        local = np.zeros(self.map.n_slots)
        local[self.owned_slots] = 2.0 * k_aut[self._rows()]
        out = np.zeros_like(local)
        self.comm.Allreduce(local, out, op=MPI.SUM)
        return out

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
            rows = np.searchsorted(sim.gid, self._own_gids)
            if len(rows) and not (np.array_equal(sim.gid[rows], self._own_gids) and np.all(sim.owned[rows])):
                raise RuntimeError("DistributedCoupledModel: a node-automaton left the rank of its FE node")
            self._own_rows, self._rows_at = rows, sim.rebuilds
        return self._own_rows

    # ------------------------------------------------------------------ step
    def step(self, record_energy: bool = False) -> None:
        """One coupled step (CoupledModel.step), the exchange rank-local (module docstring)."""
        import time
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
        if self.rotation:
            a.omg[rows] = self._spin_owned()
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
        if self.rotation and self.comm.size > 1:
            self._apply_owned_torque(a.torque[rows], force)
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

    def _spin_owned(self) -> np.ndarray:
        """Spin of the owned node-automata: the cell sums of ``kernels.spin_partial`` at the nodal
        dof 2 j, ghost-accumulated to the node's owner."""
        buf = self._t_carrier.x.array
        buf[self._spin_dofs_all] = 0.0
        kernels.spin_partial(self._fe_v, self._spin_nodes, self._spin_grad, self._spin_dof, self._spin_weight, buf)
        if self.comm.size > 1:
            _reverse_add(self._t_carrier.x)
        spin = np.zeros(len(self.owned_slots))
        np.add.at(spin, self._own_compact, buf[2 * self._own_nodes])
        return spin

    def _apply_owned_torque(self, torque: np.ndarray, force: np.ndarray | None = None) -> None:
        """Nodal forces G^T T of the owned slot torques: T forward-scattered to the ghost copies of
        the nodes, then ``kernels.torque_forces`` over the local cells, ghost-accumulated; with
        ``force`` (the owned nodes' MCA forces) added to the owned nodes before that accumulation,
        so that one scatter carries both to the ghost copies."""
        carrier = self._t_carrier.x.array
        carrier[self._spin_dofs_all] = 0.0
        carrier[2 * self._own_nodes] = torque[self._own_compact]
        if self.comm.size > 1:
            compat.scatter_forward(self._t_carrier.x)
        buf = self._torque_force.x.array
        buf[self._force_dofs] = 0.0
        kernels.torque_forces(carrier, self._spin_nodes, self._spin_grad, self._spin_dof, self._spin_weight, buf)
        if force is not None:
            buf[self._own_dofs] += force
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
        node = self.map.node_automata
        out = {f"solid/{k}": v for k, v in solid.items()}
        out.update({f"mca/{k}": v for k, v in serial.items()})
        out.update({f"mca_partition/{k}": v for k, v in partition.items()})
        out.update({"coupling/t": np.float64(self.t), "coupling/step_count": np.int64(self.step_count),
                    "coupling/dt": np.float64(self.dt), "coupling/substeps": np.int64(self.substeps),
                    "coupling/ledger": self.energy_array(),
                    "coupling/slot_force": np.array(serial["aut/force"][node], dtype=float),
                    "coupling/slot_torque": np.array(serial["aut/torque"][node], dtype=float)})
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
