"""The second interface approach: FE interface nodes carry automata (docs/DESIGN.md 5, docs/METHOD.md section 1.3).

Every FE node of the interface group carries one *node-automaton*. Automata between two
interface nodes (mesh step = k automaton sizes) follow the facet's linear interpolation of
the nodes, ``x_a = sum_j P_aj x_j``, and their MCA forces go back with the same weights,
``F_j = sum_a P_aj F_a`` (virtual work). One coupled step (docs/METHOD.md section 1.3, algorithm steps 1-5):

1. the FE solid holds its internal force at t_n (stress of step n);
2. the positions x^n and velocities v^{n-1/2} of the interface nodes go to the MCA;
3. the MCA takes its step: forces on every automaton, free automata integrated;
4. the FE integrates the interface nodes with its internal force plus ``F_j`` (eq. 1.26,
   the missing cells replaced by MCA forces);
5. the step size is the smaller of the two stable steps, agreed at construction.

Counted once. The interface line cuts the interface row of automata in half: the FE cells
represent the part below it, the MCA the part above. Hence (i) each node gets the FE lumped
mass plus the mass of the MCA half of its automata (``P^T m_a / 2``); (ii) the pairs *along*
the interface row, whose contact band straddles the line, keep half their contact width and
stiffness; (iii) the many-body (mean-stress) term of interface automata uses only their MCA
contacts, with the missing-contact correction of the MCA engine (discrete/THEORY.md T7-T8),
which gives them half a cell of volume on a straight interface. The pairs between interface
automata and the MCA interior are MCA material only and stay whole. With the engine's
``surface_cells="clipped"`` the interface row, a surface of the packing, already carries
half cells and half-width pairs (THEORY.md T12); (i) then takes the clipped mass as it is
and (ii) is not applied again.

Sub-cycling (``substeps = n > 1`` or ``"auto"``, the MCA step n times smaller): by default
(``subcycling="band"``, hybrid/multistep.py, MULTISTEP.md) the MCA and the FE nodes of a
transition band around the interface take n sub-steps per FE step, the band feeling the rest of
the FE through its neighbours' linearly interpolated motion (nodal-partition sub-cycling). The
legacy ``subcycling="respa"`` (impulse r-RESPA: the FE force on the interface nodes as one
impulse per FE step) grows energy after about 10^4 steps (the r-RESPA resonance, MULTISTEP.md
M1) and ``"interpolation"`` (interface automata interpolated in time, sub-step-averaged forces
to the FE) drifts by about 1% per 1000 FE steps; both are kept to reproduce that.

MPI: the FE mesh is distributed by DOLFINx; the MCA domain is advanced on rank 0. Each step
the owned interface nodes' state is gathered to rank 0 by interface slot (a rank-independent
numbering) and the slot forces are broadcast, so results do not depend on the rank count.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np
from mpi4py import MPI
from scipy import sparse
from scipy.spatial import cKDTree

from continuum import compat
from continuum.receivers import History
from hybrid import kernels
from hybrid.multistep import BandSubcycler, SubcyclingError
from continuum.solver import ExplicitSolid, UnstableTimeStepError
from discrete.packing import Packing
from discrete.simulation import Simulation


MAX_AUTO_SUBSTEPS = 8
"""``substeps="auto"`` sub-cycles with at most this many MCA sub-steps (the range hybrid-subcycling
verifies, k <= 8 automata per mesh step); beyond it the common step is taken."""


class CouplingError(ValueError):
    """Inconsistent FE mesh / MCA packing at the interface."""


@dataclass
class InterfaceMap:
    """Interface automata and their interpolation from the interface slots (node-automata)."""

    node_automata: np.ndarray
    automata: np.ndarray
    slot_a: np.ndarray
    slot_b: np.ndarray
    weight_a: np.ndarray
    slot_xy: np.ndarray

    @property
    def n_slots(self) -> int:
        return len(self.node_automata)

    def interpolate(self, slot_values: np.ndarray) -> np.ndarray:
        """Values at the interface automata: w_a s_a + (1 - w_a) s_b."""
        wa = self.weight_a.reshape((-1,) + (1,) * (slot_values.ndim - 1))
        return wa * slot_values[self.slot_a] + (1.0 - wa) * slot_values[self.slot_b]

    def restrict(self, automaton_values: np.ndarray) -> np.ndarray:
        """Transpose of :meth:`interpolate` (forces and masses back to the slots)."""
        shape = (self.n_slots,) + automaton_values.shape[1:]
        out = np.zeros(shape)
        wa = self.weight_a.reshape((-1,) + (1,) * (automaton_values.ndim - 1))
        np.add.at(out, self.slot_a, wa * automaton_values)
        np.add.at(out, self.slot_b, (1.0 - wa) * automaton_values)
        return out


def automata_tree(packing: Packing):
    """KD-tree of the automata centres and the map of points into the packing's x period."""
    return cKDTree(packing.centres), periodic_wrap(packing)


def periodic_wrap(packing: Packing):
    """The map of points (n, 2) into the packing's x period (identity without a period)."""
    if packing.period_x > 0:
        x0 = float(packing.centres[:, 0].min())
        period = float(packing.period_x)

        def wrap(p: np.ndarray) -> np.ndarray:
            q = np.array(p, dtype=float, copy=True)
            q[:, 0] = x0 + np.mod(q[:, 0] - x0 + 1e-9 * period, period) - 1e-9 * period
            return q
    else:
        def wrap(p: np.ndarray) -> np.ndarray:
            return np.asarray(p, dtype=float)
    return wrap


def interface_groups(interface: str | Sequence[str]) -> tuple[str, ...]:
    """The interface facet groups: one name or a sequence of distinct names."""
    groups = (interface,) if isinstance(interface, str) else tuple(interface)
    if not groups or not all(isinstance(g, str) for g in groups):
        raise ValueError(f"interface must be a group name or a sequence of group names, got {interface!r}")
    if len(set(groups)) != len(groups):
        raise ValueError(f"interface groups repeated: {list(groups)}")
    return groups


def _interface_facets(solid: ExplicitSolid, group: str) -> np.ndarray:
    """Coordinates (nf, 2, 2) of the interface facets of all ranks, on every rank."""
    pairs, _, _ = solid.group_facets(group)
    xy = solid.node_xy[pairs] if len(pairs) else np.zeros((0, 2, 2))
    return np.concatenate(solid.comm.allgather(xy))


def interface_nodes(solid: ExplicitSolid, groups: Sequence[str]) -> tuple[np.ndarray, int]:
    """Local nodes of the union of facet groups, owned first, and how many are owned."""
    nodes = np.unique(np.concatenate([solid.group_nodes(g)[0] for g in groups]))
    owned = nodes < solid.n_owned_nodes
    return np.concatenate([nodes[owned], nodes[~owned]]).astype(np.int32), int(owned.sum())


def build_interface_map(solid: ExplicitSolid, group: str | Sequence[str], packing: Packing,
                        tol: float = 1e-6) -> InterfaceMap:
    """Match FE interface nodes with automata and interpolate the automata between them; several
    groups (the interfaces of several bodies) give one map over all their facets.

    Raises :class:`CouplingError` when a group has no facets, a node carries no automaton, when the
    automata spacing is not commensurate with the mesh step, or when automata between the nodes
    are missing."""
    groups = interface_groups(group)
    parts = []
    for g in groups:
        f = _interface_facets(solid, g)
        if len(f) == 0:
            raise CouplingError(f"interface group {g!r} has no facets")
        parts.append(f)
    facets = np.concatenate(parts)
    tree, wrap = automata_tree(packing)
    d_min = float(np.min(packing.sizes))
    facet_d = packing.sizes[tree.query(wrap(facets[:, 0]))[1]] if len(facets) else np.zeros(0)
    lengths = np.linalg.norm(facets[:, 1] - facets[:, 0], axis=1)
    ratio = lengths / facet_d
    off = np.flatnonzero((np.abs(ratio - np.rint(ratio)) > 1e-3) | (np.rint(ratio) < 1))
    if off.size:
        j = int(off[0])
        f, length, d_f, k = facets[j], float(lengths[j]), float(facet_d[j]), float(ratio[j])
        raise CouplingError(f"automata spacing not commensurate with the mesh step on the interface: "
                            f"facet ({f[0, 0]:.6g}, {f[0, 1]:.6g})-({f[1, 0]:.6g}, {f[1, 1]:.6g}) has "
                            f"length {length:.6g} m, automaton size {d_f:.6g} m (ratio {k:.4f}, must be "
                            f"an integer)")
    d = d_min
    keys, endpoint_node = np.unique(np.round(facets.reshape(-1, 2) / (tol * d)).astype(np.int64), axis=0,
                                    return_inverse=True)
    node_xy = keys * (tol * d)
    endpoint_node = endpoint_node.reshape(-1, 2)
    dist, idx = tree.query(wrap(node_xy))
    bad = dist > 1e3 * tol * d
    if np.any(bad):
        k = int(np.flatnonzero(bad)[0])
        raise CouplingError(f"interface automata not on nodes: FE interface node at ({node_xy[k, 0]:.6g}, "
                            f"{node_xy[k, 1]:.6g}) carries no automaton (nearest centre at {dist[k]:.3g} m, "
                            f"automaton size {d:.3g} m); {int(bad.sum())} of {len(node_xy)} nodes unmatched")
    node_automata, slot_of_node = np.unique(idx, return_inverse=True)
    slot_xy = packing.centres[node_automata]
    mid_keys = np.round(wrap(0.5 * (facets[:, 0] + facets[:, 1])) / (tol * d)).astype(np.int64)
    _, first = np.unique(mid_keys, axis=0, return_index=True)
    keep = np.sort(first)
    kept, k_facet = facets[keep], np.rint(ratio[keep]).astype(np.int64)
    ia, ib = slot_of_node[endpoint_node[keep, 0]], slot_of_node[endpoint_node[keep, 1]]
    owner = np.repeat(np.arange(len(keep)), np.maximum(k_facet - 1, 0))
    start = np.concatenate([[0], np.cumsum(np.maximum(k_facet - 1, 0))])[:-1]
    s_in = (np.arange(len(owner)) - start[owner] + 1).astype(float)
    frac = s_in / k_facet[owner]
    pts = kept[owner, 0] + (kept[owner, 1] - kept[owner, 0]) * s_in[:, None] / k_facet[owner, None]
    dist_p, inner = tree.query(wrap(pts)) if len(pts) else (np.zeros(0), np.zeros(0, np.int64))
    far = np.flatnonzero(dist_p > 1e3 * tol * d)
    if far.size:
        j = int(far[0])
        p, f, k = pts[j], kept[owner[j]], int(k_facet[owner[j]])
        raise CouplingError(f"no automaton at ({p[0]:.6g}, {p[1]:.6g}) on the interface facet between "
                            f"nodes ({f[0, 0]:.6g}, {f[0, 1]:.6g}) and ({f[1, 0]:.6g}, {f[1, 1]:.6g}): "
                            f"mesh step = {k} automaton sizes needs {k - 1} automata in between")
    n = len(node_automata)
    automata = np.concatenate([node_automata, inner]).astype(np.int64)
    sa = np.concatenate([np.arange(n), ia[owner]]).astype(np.int64)
    sb = np.concatenate([np.arange(n), ib[owner]]).astype(np.int64)
    wa = np.concatenate([np.ones(n), 1.0 - frac])
    imap = InterfaceMap(np.asarray(node_automata, np.int64), automata, sa, sb, wa, slot_xy)
    if len(np.unique(imap.automata)) != len(imap.automata):
        raise CouplingError("an automaton is attached to two interface facets")
    return imap


def check_no_overlap(solid: ExplicitSolid, packing: Packing, interface_automata: np.ndarray) -> None:
    """Automata other than the interface row must lie outside the FE cells. Only the centres within
    the bounding box of this rank's nodes (padded by 1e-9 of its size) go to the cell search."""
    others = np.setdiff1d(np.arange(len(packing)), interface_automata)
    inside_local = np.zeros(len(others), bool)
    if len(others) and len(solid.node_xy):
        lo, hi = solid.node_xy.min(axis=0), solid.node_xy.max(axis=0)
        pad = 1e-9 * float(np.max(hi - lo)) + 1e-300
        c = packing.centres[others]
        near = np.flatnonzero(np.all((c >= lo - pad) & (c <= hi + pad), axis=1))
        if len(near):
            inside_local[near] = compat.points_in_cells(solid.tm.mesh, c[near])
    inside = np.zeros_like(inside_local, dtype=np.int32)
    solid.comm.Allreduce(inside_local.astype(np.int32), inside, op=MPI.MAX)
    if np.any(inside):
        k = others[np.flatnonzero(inside)[0]]
        x, y = packing.centres[k]
        raise CouplingError(f"MCA and FE regions overlap beyond the interface row: {int(inside.sum())} automata "
                            f"lie inside FE cells, e.g. automaton {k} at ({x:.6g}, {y:.6g})")


class CoupledModel:
    """FE solid + MCA packing glued along the facet group ``interface`` (a name, or a sequence of
    names: the interfaces of several bodies, e.g. the disconnected FE parts of one mesh, each
    carrying its own MCA layer; ``self.interfaces``).

    ``mca_options`` are passed to :class:`discrete.simulation.Simulation` (built on rank 0,
    ``self.mca`` is None elsewhere). ``substeps``: MCA steps per FE step, an integer or
    ``"auto"`` (sub-cycle when the MCA step is the smaller, within the verified range, else the
    common step). ``subcycling``: ``"band"`` (default: nodal-partition sub-cycling with a
    transition band of ``band_layers`` FE cell layers, hybrid/multistep.py and MULTISTEP.md),
    or the legacy ``"respa"`` / ``"interpolation"`` schemes (module docstring; their energy
    grows over long runs). ``dt``: the common step, refused above the stable one (FE, n x the
    sub-step bound of the MCA and band nodes, interface nodes with the common step); default the
    stable one, with sub-cycling ``band_step_fraction`` x the FE stable step (the accuracy of the
    coarse/fine junction, MULTISTEP.md M4). ``self.scheme`` reports the choice.
    ``half_interface_pairs`` applies rule (ii) of the module docstring. ``self.setup_timing``: wall
    seconds of the construction's parts (interface_map, overlap_check, mca_build, masses_and_scheme),
    ``self.setup_cpu`` their CPU seconds (this process).
    """

    def __init__(self, solid: ExplicitSolid, packing: Packing, materials, interface: str, *,
                 dt: float | None = None, substeps: int | str = 1, subcycling: str = "band",
                 band_layers: int = 1, band_step_fraction: float = 0.5, half_interface_pairs: bool = True,
                 rotation: bool = True,
                 mca_options: dict | None = None):
        if subcycling not in ("band", "respa", "interpolation"):
            raise ValueError(f"subcycling must be 'band', 'respa' or 'interpolation', got {subcycling!r}")
        import time
        clock = [time.perf_counter(), time.process_time()]

        def lap(name: str) -> None:
            now = (time.perf_counter(), time.process_time())
            self.setup_timing[name] = self.setup_timing.get(name, 0.0) + now[0] - clock[0]
            self.setup_cpu[name] = self.setup_cpu.get(name, 0.0) + now[1] - clock[1]
            clock[:] = now

        self.setup_timing: dict[str, float] = {}
        self.setup_cpu: dict[str, float] = {}
        self.subcycling = subcycling
        self.solid, self.packing, self.comm = solid, packing, solid.comm
        self.rotation = rotation
        self.root = 0
        self.interfaces = interface_groups(interface)
        for g in self.interfaces:
            solid.tm.group(g, solid.tm.mesh.topology.dim - 1)
        self.interface = interface
        self.map = build_interface_map(solid, self.interfaces, packing)
        lap("interface_map")
        check_no_overlap(solid, packing, self.map.automata)
        lap("overlap_check")
        nodes, n_own = interface_nodes(solid, self.interfaces)
        wrap = periodic_wrap(packing)
        _, slots = cKDTree(self.map.slot_xy).query(wrap(solid.node_xy[nodes]))
        self.nodes, self.n_owned, self.node_slots = nodes, n_own, slots.astype(np.int64)
        count = np.bincount(self.node_slots[:n_own], minlength=self.map.n_slots).astype(np.int64)
        self.slot_multiplicity = np.zeros_like(count)
        self.comm.Allreduce(count, self.slot_multiplicity, op=MPI.SUM)
        self._share = 1.0 / self.slot_multiplicity[self.node_slots]
        self._fe_u, self._fe_v = solid.u.x.array, solid.v.x.array
        self._interface_ref = np.ascontiguousarray(packing.centres[self.map.automata], dtype=float)
        self._own_row = np.full(solid.n_nodes, -1, dtype=np.int64)
        self._own_row[nodes[:n_own]] = np.arange(n_own)
        self._setup_spin()
        lap("interface_map")
        self.mca_dt_stable, slot_mass = self._build_mca(packing, materials, mca_options or {}, half_interface_pairs)
        lap("mca_build")
        fe_node_mass = np.zeros(self.map.n_slots)
        np.add.at(fe_node_mass, self.node_slots[:n_own], solid.mass[2 * nodes[:n_own]])
        fe_slot_mass = np.zeros_like(fe_node_mass)
        self.comm.Allreduce(fe_node_mass, fe_slot_mass, op=MPI.SUM)
        solid.add_lumped_mass(nodes, slot_mass[self.node_slots] * self._share)
        self.slot_total_mass = fe_slot_mass + slot_mass
        self.slot_constrained = self._constrained_slots()
        self.node_dt_stable = self._node_stable_step(fe_slot_mass, slot_mass, solid.dt_stable)
        self.scheme = self._choose_scheme(substeps, subcycling, band_layers, band_step_fraction)
        substeps = self.substeps = self.scheme["substeps"]
        if self._band is not None:
            self.dt_stable = min(solid.dt_stable, substeps * self.scheme["substep_stable"])
            default_dt = min(band_step_fraction * solid.dt_stable, self.dt_stable)
        else:
            self.dt_stable = default_dt = min(solid.dt_stable, substeps * self.mca_dt_stable, self.node_dt_stable)
        if dt is None:
            dt = default_dt
        elif not dt <= self.dt_stable:
            raise UnstableTimeStepError(
                f"common time step dt = {dt:.6g} s exceeds the stable step {self.dt_stable:.6g} s "
                f"(FE {solid.dt_stable:.6g} s, MCA {self.mca_dt_stable:.6g} s x {substeps} sub-steps, "
                f"interface nodes {self.node_dt_stable:.6g} s)")
        self.dt = float(dt)
        solid.dt = self.dt
        self._set_mca_step(self.dt / substeps)
        if self.mca is not None and subcycling == "interpolation":
            self.mca.time = -0.5 * (substeps - 1) * self.dt / substeps
        self.ledger: list[tuple[float, ...]] = []
        self.t, self.step_count = 0.0, 0
        self._slot_force = np.zeros((self.map.n_slots, 2))
        self._slot_torque = np.zeros(self.map.n_slots)
        if substeps > 1 and subcycling == "respa":
            self._check_subcycling_constraints()
            self._setup_spin_matrix()
        self.scheme["dt"] = self.dt
        self.scheme["mca_substep"] = self.dt / self.substeps
        self.timing = {"fe": 0.0, "mca": 0.0, "exchange": 0.0}
        lap("masses_and_scheme")

    def _build_mca(self, packing: Packing, materials, options: dict, half_interface_pairs: bool
                   ) -> tuple[float, np.ndarray]:
        """The MCA (``self.mca``, a serial :class:`Simulation` on the root, None elsewhere); returns
        its stable step and the MCA mass of each slot (``P^T m_a`` of the MCA part), on every rank."""
        self.mca = None
        mca_dt = 0.0
        mass = None
        if self.comm.rank == self.root:
            self.mca = Simulation(packing, materials, **options)
            self.mca.set_coupled(self.map.automata)
            clipped = getattr(self.mca, "surface_cells", "full") == "clipped"
            if half_interface_pairs and not clipped:
                self._halve_interface_pairs()
            mca_dt = self.mca.dt_stable
            share = 1.0 if clipped else 0.5
            mass = self.map.restrict(share * self.mca.aut.mass[self.map.automata])
        return self.comm.bcast(mca_dt, root=self.root), self.comm.bcast(mass, root=self.root)

    def _set_mca_step(self, dt: float) -> None:
        if self.mca is not None:
            self.mca.set_time_step(dt)

    def _global_mca_energy(self, mca_energy):
        """The MCA energies (kinetic, elastic, dissipated, external work) on every rank."""
        return self.comm.bcast(mca_energy, root=self.root)

    def _choose_scheme(self, substeps, subcycling: str, layers: int, fraction: float) -> dict:
        """Sub-steps and scheme (``self._band`` set for the transition band); ``"auto"`` sub-cycles
        only within the verified range (at most ``MAX_AUTO_SUBSTEPS``) and otherwise takes the
        common step, saying why in the returned report."""
        if not (substeps == "auto" or (isinstance(substeps, int) and not isinstance(substeps, bool) and substeps >= 1)):
            raise ValueError(f"substeps must be a positive integer or 'auto', got {substeps!r}")
        if not (0.0 < fraction <= 1.0):
            raise ValueError(f"band_step_fraction must lie in (0, 1], got {fraction!r}")
        fe_dt = self.solid.dt_stable
        report = {"requested_substeps": substeps, "subcycling": subcycling, "fe_dt_stable": fe_dt,
                  "mca_dt_stable": self.mca_dt_stable, "interface_node_dt_stable": self.node_dt_stable}
        self._band = None
        if substeps == 1 or (substeps == "auto" and fe_dt <= self.mca_dt_stable):
            report.update(substeps=1, scheme="common step",
                          note="the MCA stable step is not smaller than the FE one" if substeps == "auto" else "")
            return report
        if subcycling == "band" and substeps == "auto" and self.solid.cell_nodes.shape[1] != 3:
            report.update(substeps=1, scheme="common step",
                          note="auto: sub-cycling needs P1 triangles (the band stiffness of Q1 cells is not "
                               "implemented); common step")
            return report
        periodic_fe = len(self.solid.periodic_pairs[0]) > 0
        if subcycling == "band" and periodic_fe:
            if substeps == "auto":
                report.update(substeps=1, scheme="common step",
                              note="auto: the transition band does not sum periodic FE nodes; common step")
                return report
            raise SubcyclingError("sub-cycling with a transition band does not support periodic FE boundaries "
                                  "(use substeps=1 or 'auto')")
        if subcycling != "band":
            n = substeps if substeps != "auto" else max(1, int(math.floor(fe_dt / self.mca_dt_stable)))
            report.update(substeps=n, scheme=f"{subcycling} (legacy; not energy-stable over long runs, MULTISTEP.md M1)")
            return report
        self._band = self._band_subcycler(layers)
        fine = min(self.mca_dt_stable, self._band.stable_substep())
        n = substeps if substeps != "auto" else int(math.ceil(fraction * fe_dt / fine * (1.0 - 1e-12)))
        report.update(substep_stable=fine, band_layers=layers, band_step_fraction=fraction,
                      band_nodes=self._band.band.n, ring_nodes=self._band.band.n_ring)
        if substeps == "auto" and n > MAX_AUTO_SUBSTEPS:
            self._band = None
            report.update(substeps=1, scheme="common step",
                          note=f"auto: {n} sub-steps needed, beyond the verified {MAX_AUTO_SUBSTEPS} "
                               "(hybrid-subcycling); falling back to the common step")
            return report
        if n == 1:
            self._band = None
            report.update(substeps=1, scheme="common step", note="one sub-step suffices")
            return report
        report.update(substeps=n, scheme=f"nodal-partition sub-cycling, transition band of {layers} cell layer(s)")
        return report

    def _band_subcycler(self, layers: int) -> BandSubcycler:
        """The transition-band sub-cycler of this model (hook: the distributed model's is rank-local)."""
        return BandSubcycler(self, layers)

    def _check_subcycling_constraints(self) -> None:
        """r-RESPA integrates the slots itself: interface nodes may only be held at zero velocity."""
        on_interface = np.zeros(2 * self.solid.n_nodes, dtype=bool)
        on_interface[2 * self.nodes] = on_interface[2 * self.nodes + 1] = True
        for bc, dofs, _ in self.solid.prescribed:
            if np.any(on_interface[dofs]) and (callable(bc.value) or bc.value != 0.0):
                raise ValueError(f"sub-cycling holds interface nodes only at zero velocity; the prescribed "
                                 f"velocity on {bc.group!r} reaches interface nodes (use substeps=1)")
        if len(self.solid.damped_nodes) and np.any(on_interface[2 * self.solid.damped_nodes]):
            raise ValueError("sub-cycling does not support absorbing boundaries on interface nodes (use substeps=1)")

    def _setup_spin_matrix(self) -> None:
        """Split the node-automata spin omega = G v into the slot part M v_slot (integrated in the
        fast loop, torques back as M^T T) and the interior part (FE nodes off the interface).
        M is sparse (n_slots x 2 n_slots, CSR, columns 2 j + c for velocity component c of slot j):
        a slot's row holds only the slots of the FE cells at its nodes."""
        s = self.solid
        slot_of_node = np.full(s.n_nodes, -1, dtype=np.int64)
        slot_of_node[self.nodes] = self.node_slots
        corner_slot = slot_of_node[self._spin_nodes]
        rows, cols, vals = [], [], []
        for a in range(corner_slot.shape[1]):
            m = corner_slot[:, a] >= 0
            w = 0.5 * self._spin_weight[m]
            for c, value in ((0, -w * self._spin_grad[m, a, 1]), (1, w * self._spin_grad[m, a, 0])):
                rows.append(self._spin_slots[m])
                cols.append(2 * corner_slot[m, a] + c)
                vals.append(value)
        local = (np.concatenate(rows), np.concatenate(cols), np.concatenate(vals))
        parts = self.comm.allgather(local)
        n = self.map.n_slots
        self._spin_matrix = sparse.csr_matrix(
            (np.concatenate([p[2] for p in parts]), (np.concatenate([p[0] for p in parts]),
                                                     np.concatenate([p[1] for p in parts]))), shape=(n, 2 * n))
        self._spin_matrix.sum_duplicates()
        self._spin_matrix_t = self._spin_matrix.T.tocsr()
        self._interior_corner = corner_slot < 0

    def _interior_spin(self) -> np.ndarray:
        v = self.solid.v.x.array.reshape(-1, 2)[self._spin_nodes]
        g = self._spin_grad
        term = 0.5 * (g[:, :, 0] * v[:, :, 1] - g[:, :, 1] * v[:, :, 0]) * self._interior_corner
        out = np.zeros(self.map.n_slots)
        np.add.at(out, self._spin_slots, self._spin_weight * term.sum(axis=1))
        return out

    def _constrained_slots(self) -> np.ndarray:
        """(n_slots, 2) mask of slot components held by an FE prescribed velocity."""
        s = self.solid
        held = np.zeros(2 * s.n_nodes, dtype=np.int32)
        for _, dofs, _ in s.prescribed:
            held[dofs] = 1
        local = np.zeros((self.map.n_slots, 2), dtype=np.int32)
        np.maximum.at(local, self.node_slots, held.reshape(-1, 2)[self.nodes])
        total = np.zeros_like(local)
        self.comm.Allreduce(local, total, op=MPI.MAX)
        return total.astype(bool)

    def slot_mca_stiffness(self) -> np.ndarray:
        """Root: Gershgorin stiffness 2 sum_a P_aj sum_pairs(a) (k_n + k_t) of the MCA on each slot."""
        p, n = self.mca.pairs, len(self.mca.aut)
        k_aut = np.zeros(n)
        on = np.zeros(n, bool)
        on[self.map.automata] = True
        lk = (p.linked == 1) & (on[p.pi] | on[p.pj])
        np.add.at(k_aut, p.pi[lk], p.kn[lk] + p.kt[lk])
        np.add.at(k_aut, p.pj[lk], p.kn[lk] + p.kt[lk])
        return self.map.restrict(2.0 * k_aut[self.map.automata])

    def _slot_mca_stiffness_all(self) -> np.ndarray:
        stiff = self.slot_mca_stiffness() if self.comm.rank == self.root else None
        return self.comm.bcast(stiff, root=self.root)

    def _node_stable_step(self, fe_mass: np.ndarray, mca_mass: np.ndarray, fe_dt: float,
                          cfl: float = 0.9) -> float:
        """Stable step of the node-automata, integrated with the FE step but tied to stiff MCA
        pairs: Gershgorin bound omega^2 <= (m_FE omega_FE^2 + 2 sum_a P_aj sum_pairs(a) (k_n + k_t)) / m,
        with omega_FE = 2 / dt_FE (the FE row's own bound, the many-body term in the factor 2)."""
        stiff = self._slot_mca_stiffness_all()
        omega2 = (fe_mass * (2.0 / fe_dt) ** 2 + stiff) / (fe_mass + mca_mass)
        return float(cfl * 2.0 / math.sqrt(np.max(omega2)))

    def _setup_spin(self) -> None:
        """Spin of each node-automaton: area average over the FE cells at its node of
        omega_c = (1/2)(dv_y/dx - dv_x/dy), a linear map omega = G v; torques return as G^T T."""
        s = self.solid
        slot_of_node = np.full(s.n_nodes, -1, dtype=np.int64)
        slot_of_node[self.nodes] = self.node_slots
        cn = s.cell_nodes
        hit = slot_of_node[cn]
        cells, corner = np.nonzero(hit >= 0)
        slots = hit[cells, corner]
        area = s.area[cells]
        local = np.zeros(self.map.n_slots)
        np.add.at(local, slots, area)
        total = np.zeros_like(local)
        self.comm.Allreduce(local, total, op=MPI.SUM)
        self._spin_cells, self._spin_slots = cells, slots
        self._spin_weight = area / total[slots]
        self._torque_force = compat.dolfinx.fem.Function(s.V)
        self._spin_grad = np.ascontiguousarray(s.grad[cells])
        self._spin_nodes = np.ascontiguousarray(s.cell_nodes[cells])
        marker = self._torque_force.x.array
        marker[2 * self._spin_nodes.ravel()] = 1.0
        marker[2 * self._spin_nodes.ravel() + 1] = 1.0
        compat.scatter_add(self._torque_force.x)
        self._torque_dofs = np.flatnonzero(marker)
        marker[:] = 0.0
        self._torque_compact = None
        if self.comm.size == 1:
            spin_nodes = np.unique(self._spin_nodes)
            self._torque_compact = (np.searchsorted(spin_nodes, self._spin_nodes).astype(self._spin_nodes.dtype),
                                    np.zeros(2 * len(spin_nodes)))

    def _spin_partial(self) -> np.ndarray:
        out = np.zeros(self.map.n_slots)
        kernels.spin_partial(self._fe_v, self._spin_nodes, self._spin_grad, self._spin_slots,
                             self._spin_weight, out)
        return out

    def _apply_torque(self, torque: np.ndarray) -> None:
        """Nodal forces G^T T of the slot torques (virtual work of T omega), ghost-accumulated (one
        rank: accumulated in a buffer of the spin nodes only, the same sums)."""
        if self._torque_compact is not None:
            local_nodes, buf = self._torque_compact
            buf[:] = 0.0
            kernels.torque_forces(torque, local_nodes, self._spin_grad, self._spin_slots, self._spin_weight, buf)
            self.solid.force[self._torque_dofs] += buf
            return
        buf = self._torque_force.x.array
        buf[self._torque_dofs] = 0.0
        kernels.torque_forces(torque, self._spin_nodes, self._spin_grad, self._spin_slots, self._spin_weight, buf)
        compat.scatter_add(self._torque_force.x)
        self.solid.force[self._torque_dofs] += buf[self._torque_dofs]

    def _halve_interface_pairs(self) -> None:
        sim = self.mca
        p = sim.pairs
        on = np.zeros(len(sim.aut), bool)
        on[self.map.automata] = True
        along = on[p.pi] & on[p.pj]
        for name in ("S", "kn", "kt", "kc"):
            getattr(p, name)[along] *= 0.5
        sim._setup_pairs(full=True)
        sim.dt_stable = sim.stable_time_step()

    def _mca_substeps(self, u_slot: np.ndarray, v_slot: np.ndarray, w_slot: np.ndarray,
                      f_slot: np.ndarray) -> None:
        """The MCA steps of one coupled step: n sub-steps at tau = t_n + (j + 1/2 - n/2) dt/n,
        the interface automata moving by interpolation in time through x^n: with v^{n-1/2}
        before t_n and the predicted v^{n+1/2} = v^{n-1/2} + dt (f_FE + F_prev) / m after it;
        the slot forces and torques are the sub-step averages (centred on t_n). n = 1 is the
        synchronous scheme (no prediction used)."""
        sim, imap, n = self.mca, self.map, self.substeps
        if n == 1:
            a = sim.aut
            self._slot_force[:] = 0.0
            self._slot_torque[:] = 0.0
            kernels.interpolate_state(a.x_ref, u_slot, v_slot, w_slot, imap.slot_a, imap.slot_b,
                                      imap.weight_a, a.x, a.u, a.v, a.omg, imap.automata)
            sim.step()
            kernels.restrict_forces(a.force, a.torque, imap.slot_a, imap.slot_b, imap.weight_a, imap.automata,
                                    self._slot_force, self._slot_torque)
            return
        sub = self.dt / n
        v_pred_slot = v_slot + self.dt * (f_slot + self._slot_force) / self.slot_total_mass[:, None]
        v_pred_slot[self.slot_constrained] = v_slot[self.slot_constrained]
        v_auto = imap.interpolate(v_slot)
        v_next = imap.interpolate(v_pred_slot)
        u_auto = imap.interpolate(u_slot)
        w_auto = imap.interpolate(w_slot)
        self._slot_force[:] = 0.0
        self._slot_torque[:] = 0.0
        for j in range(n):
            tau = (j + 0.5 - 0.5 * n) * sub
            vel = v_auto if tau <= 0.0 else v_next
            sim.set_coupled_state(u=u_auto + tau * vel, v=vel)
            sim.aut.omg[imap.automata] = w_auto
            sim.step()
            self._slot_force += imap.restrict(sim.aut.force[imap.automata])
            self._slot_torque += imap.restrict(sim.aut.torque[imap.automata])
        self._slot_force /= n
        self._slot_torque /= n

    def _fast_loop(self, u_slot: np.ndarray, v_slot: np.ndarray, w_interior: np.ndarray, f_slot: np.ndarray,
                   record_energy: bool) -> tuple:
        """Sub-cycled step (impulse r-RESPA): the node-automata (slot DOFs, FE + MCA mass) and the
        MCA take n leapfrog sub-steps of dt/n under the MCA forces and torques (spin M v_slot +
        interior part, torques back as M^T T); the slow FE force at t_n acts on the slots as one
        impulse dt f / m at the first sub-step. The interface automata follow the slots'
        interpolation at every sub-step. Symplectic: the coupled energy is conserved."""
        sim, imap, n = self.mca, self.map, self.substeps
        sub = self.dt / n
        m = self.slot_total_mass[:, None]
        held = self.slot_constrained
        u, v = u_slot.copy(), v_slot.copy()
        matrix = self._spin_matrix if self.rotation else None
        torque_sum = np.zeros(imap.n_slots)
        energy = None
        for j in range(n):
            sim.set_coupled_state(u=imap.interpolate(u), v=imap.interpolate(v))
            if matrix is not None:
                sim.aut.omg[imap.automata] = imap.interpolate(w_interior + matrix @ v.ravel())
            sim.step()
            force = imap.restrict(sim.aut.force[imap.automata])
            torque = imap.restrict(sim.aut.torque[imap.automata])
            if matrix is not None:
                force += (self._spin_matrix_t @ torque).reshape(-1, 2)
            torque_sum += torque
            v_old = v.copy()
            v += sub * force / m
            if j == 0:
                v += self.dt * f_slot / m
            v[held] = 0.0
            u += sub * v
            if j == 0 and record_energy:
                e = sim.energy()
                energy = (e["kinetic"] + float(np.sum(0.5 * m * v_old * v)), e["elastic"],
                          sum(e["dissipated"].values()), e["external_work"])
        return u, v, torque_sum / n, energy

    def _step_respa(self, record_energy: bool) -> None:
        """Coupled step with n MCA sub-steps (:meth:`_fast_loop`); the FE integrates all nodes
        but the interface ones, which take the slots' state after the fast loop."""
        import time
        t0 = time.perf_counter()
        state = self._gather_interface_state()
        t1 = time.perf_counter()
        packed = np.zeros((2, self.map.n_slots, 2))
        mca_energy = None
        if self.comm.rank == self.root:
            self._record_mca_receivers(before=True)
            u, v, torque, mca_energy = self._fast_loop(*state, record_energy)
            self._record_mca_receivers(before=False)
            packed[0], packed[1] = u, v
            self._slot_torque[:] = torque
        t2 = time.perf_counter()
        self.comm.Bcast(packed, root=self.root)
        s = self.solid
        if self.rotation:
            self.comm.Bcast(self._slot_torque, root=self.root)
            self._apply_torque(self._slot_torque)
        own_dofs = np.concatenate([2 * self.nodes[: self.n_owned], 2 * self.nodes[: self.n_owned] + 1])
        v_old = s.v.x.array[own_dofs].copy()
        fe_iface_ke = [0.0]

        def place_interface(u_arr: np.ndarray, v_arr: np.ndarray) -> None:
            fe_iface_ke[0] = float(np.sum(0.5 * s.mass[own_dofs] * v_old * v_arr[own_dofs]))
            u_arr.reshape(-1, 2)[self.nodes] = packed[0][self.node_slots]
            v_arr.reshape(-1, 2)[self.nodes] = packed[1][self.node_slots]

        t3 = time.perf_counter()
        s.step(record_energy=record_energy, after_drift=place_interface)
        t4 = time.perf_counter()
        kinetic_fix = -self.comm.allreduce(fe_iface_ke[0], MPI.SUM) if record_energy else 0.0
        self._finish_step(record_energy, mca_energy, kinetic_fix, (t0, t1, t2, t3, t4))

    def _gather_interface_state(self) -> tuple[np.ndarray, np.ndarray] | None:
        """Displacement u^n and velocity v^{n-1/2} per slot (mean over the nodes sharing a slot
        across a periodic seam), on the root."""
        s = self.solid
        own = self.nodes[: self.n_owned]
        slots = self.node_slots[: self.n_owned]
        share = self._share[: self.n_owned, None]
        local = np.zeros((4, self.map.n_slots, 2))
        kernels.gather_slots(self._fe_u, self._fe_v, own, slots, self._share, local[0], local[1])
        respa = self.substeps > 1 and self.subcycling == "respa"
        if self.rotation:
            local[2, :, 0] = self._interior_spin() if respa else self._spin_partial()
        if respa:
            slow = s.force.reshape(-1, 2)[own].copy()
            for dofs, vals, _ in s.external_loads(self.t):
                rows = self._own_row[dofs // 2]
                hit = rows >= 0
                np.add.at(slow, (rows[hit], dofs[hit] % 2), vals[hit])
            np.add.at(local[3], slots, slow)
        elif self.substeps > 1:
            np.add.at(local[3], slots, s.force.reshape(-1, 2)[own])
        if self.comm.size == 1:
            total = local
        else:
            total = np.zeros_like(local) if self.comm.rank == self.root else None
            self.comm.Reduce(local, total, op=MPI.SUM, root=self.root)
        return None if total is None else (total[0], total[1], total[2, :, 0], total[3])

    def step(self, record_energy: bool = False) -> None:
        """One coupled step t_n -> t_{n+1} (algorithm steps 1-5 of the module docstring)."""
        if self._band is not None:
            mca_energy, kinetic_fix, times = self._band.step(record_energy)
            self._finish_step(record_energy, mca_energy, kinetic_fix, times)
            return
        if self.substeps > 1 and self.subcycling == "respa":
            self._step_respa(record_energy)
            return
        import time
        t0 = time.perf_counter()
        state = self._gather_interface_state()
        t1 = time.perf_counter()
        mca_energy = None
        if self.comm.rank == self.root:
            self._record_mca_receivers(before=True)
            self._mca_substeps(*state)
            self._record_mca_receivers(before=False)
            if record_energy:
                e = self.mca.energy()
                mca_energy = (e["kinetic"], e["elastic"], sum(e["dissipated"].values()), e["external_work"])
        t2 = time.perf_counter()
        if self.comm.size > 1:
            self.comm.Bcast(self._slot_force, root=self.root)
        kernels.scatter_slots(self._slot_force, self.nodes, self.node_slots, self._share, self.solid.force)
        if self.rotation:
            if self.comm.size > 1:
                self.comm.Bcast(self._slot_torque, root=self.root)
            self._apply_torque(self._slot_torque)
        t3 = time.perf_counter()
        self.solid.step(record_energy=record_energy)
        t4 = time.perf_counter()
        self._finish_step(record_energy, mca_energy, 0.0, (t0, t1, t2, t3, t4))

    def _finish_step(self, record_energy: bool, mca_energy, kinetic_fix: float, times: tuple) -> None:
        """Ledger row of the whole model at t_n (FE row + MCA energies), timings, clock."""
        t0, t1, t2, t3, t4 = times
        if record_energy:
            mca_energy = self._global_mca_energy(mca_energy)
            row = dict(zip(self.solid.ledger.columns, self.solid.ledger.rows[-1]))
            kin = row["kinetic"] + kinetic_fix + mca_energy[0]
            elastic = row["strain"] + row.get("hourglass", 0.0) + row.get("drive_spring", 0.0) + mca_energy[1]
            dissipated = (row["plastic"] + row["viscous"] + row["absorbed"] + row.get("drive_damping", 0.0)
                          + mca_energy[2])
            work = row["external_work"] + mca_energy[3]
            self.ledger.append((self.t, kin, elastic, dissipated, work, kin + elastic + dissipated - work))
        self.timing["exchange"] += (t1 - t0) + (t3 - t2)
        self.timing["mca"] += t2 - t1
        self.timing["fe"] += t4 - t3
        self.t += self.dt
        self.step_count += 1

    def add_receivers(self, points) -> None:
        """Receivers anywhere in the model: a point in an FE cell records the P1-interpolated FE
        fields, any other point the automaton whose centre is within one automaton size of it.
        Both record the displacement u^n and velocity (v^{n-1/2} + v^{n+1/2}) / 2 every step."""
        pts = np.atleast_2d(np.asarray(points, dtype=float))[:, :2]
        local = compat.points_in_cells(self.solid.tm.mesh, pts).astype(np.int32)
        in_fe = np.zeros_like(local)
        self.comm.Allreduce(local, in_fe, op=MPI.MAX)
        fe_rows, mca_rows = np.flatnonzero(in_fe), np.flatnonzero(in_fe == 0)
        dist, automata = cKDTree(self.packing.centres).query(pts[mca_rows]) if len(mca_rows) else ([], [])
        far = [k for k, dd in zip(mca_rows, dist) if dd > float(np.min(self.packing.sizes))]
        if far:
            bad = ", ".join(f"({pts[k, 0]:g}, {pts[k, 1]:g})" for k in far)
            raise ValueError(f"receiver point(s) in neither domain: {bad} (outside the FE mesh and farther "
                             f"than one automaton size from any automaton)")
        self.solid.add_receivers(pts[fe_rows])
        n_mca = len(mca_rows)
        self._receivers = {"points": pts, "fe_rows": fe_rows, "mca_rows": mca_rows,
                           "automata": np.asarray(automata, dtype=np.int64),
                           "u": History((n_mca, 2)), "v": History((n_mca, 2))}

    @property
    def receiver_points(self) -> np.ndarray | None:
        """The receiver points (nr, 2) given to :meth:`add_receivers`, None without receivers."""
        rec = getattr(self, "_receivers", None)
        return None if rec is None else rec["points"]

    def _record_mca_receivers(self, before: bool) -> None:
        rec = getattr(self, "_receivers", None)
        if rec is None or self.mca is None or not len(rec["automata"]):
            return
        idx, sim = rec["automata"], self.mca
        if before:
            rec["pending"] = (sim.displacement(idx), sim.aut.v[idx])
        else:
            u, v_old = rec.pop("pending")
            rec["u"].append(u)
            rec["v"].append(0.5 * (v_old + sim.aut.v[idx]))

    def _mca_receiver_fields(self) -> tuple[np.ndarray, np.ndarray]:
        """Root: the MCA receivers' u, v records as (n, nt, 2) arrays."""
        rec = self._receivers
        return tuple(np.ascontiguousarray(rec[k].array().transpose(1, 0, 2)) for k in ("u", "v"))

    def seismogram(self) -> dict[str, np.ndarray]:
        """{'t', 'points', 'u' (nr, nt, 2), 'v' (nr, nt, 2)} of the receivers of both domains, in the
        order given to :meth:`add_receivers`, on every rank."""
        rec = self._receivers
        fe = self.solid.seismogram()
        nr, nt = len(rec["points"]), len(fe["t"])
        u, v = np.zeros((nr, nt, 2)), np.zeros((nr, nt, 2))
        u[rec["fe_rows"]], v[rec["fe_rows"]] = fe["u"], fe["v"]
        mca = None
        if self.mca is not None and len(rec["u"]):
            mca = self._mca_receiver_fields()
        mca = self.comm.bcast(mca, root=self.root)
        if mca is not None:
            u[rec["mca_rows"]], v[rec["mca_rows"]] = mca[0][:, :nt], mca[1][:, :nt]
        return {"t": fe["t"], "points": rec["points"].copy(), "u": u, "v": v}

    def clear_histories(self) -> None:
        """Drop the time series recorded so far (the model and FE ledgers, the receiver samples of
        both domains, SpringDrive rows) once they are written out (hybrid/streams.py); collective
        in effect: call it on every rank after the same step."""
        self.ledger.clear()
        self.solid.clear_histories()
        rec = getattr(self, "_receivers", None)
        if rec is not None:
            rec["u"].clear()
            rec["v"].clear()

    def run(self, t_end: float, *, energy_every: int = 0, callback=None, callback_every: int = 0) -> None:
        n = int(math.ceil((t_end - self.t) / self.dt - 1e-9))
        for _ in range(n):
            self.step(record_energy=bool(energy_every) and self.step_count % energy_every == 0)
            if callback is not None and callback_every and self.step_count % callback_every == 0:
                callback(self)

    def state(self) -> dict[str, np.ndarray] | None:
        """Collective: the complete state on rank 0 (None elsewhere), rank-independent:
        ``solid/<key>`` (:meth:`ExplicitSolid.state`), ``mca/<key>`` (:meth:`Simulation.state`),
        ``coupling/<key>``: time, step, the model ledger, the slot forces and node-automata torques of
        the last exchange, the band's sub-step velocity (band sub-cycling) and the MCA receiver records."""
        solid = self.solid.state()
        if self.comm.rank != self.root:
            return None
        out = {f"solid/{k}": v for k, v in solid.items()}
        out.update({f"mca/{k}": v for k, v in self.mca.state().items()})
        out.update({"coupling/t": np.float64(self.t), "coupling/step_count": np.int64(self.step_count),
                    "coupling/dt": np.float64(self.dt), "coupling/substeps": np.int64(self.substeps),
                    "coupling/ledger": self.energy_array(), "coupling/slot_force": self._slot_force.copy(),
                    "coupling/slot_torque": self._slot_torque.copy()})
        if self._band is not None:
            out.update({f"coupling/band/{k}": v for k, v in self._band.state().items()})
        rec = getattr(self, "_receivers", None)
        if rec is not None:
            u, v = self._mca_receiver_fields()
            out.update({"coupling/receiver_points": rec["points"].copy(), "coupling/receiver_u": u,
                        "coupling/receiver_v": v})
        return out

    def load_state(self, state: dict[str, np.ndarray] | None) -> None:
        """Collective: restore a :meth:`state` (given on rank 0, ignored elsewhere) into a model built
        identically (same meshes, packing, materials, loads, interactions, receivers), on any rank
        count; ValueError naming what differs."""
        root = self.comm.rank == self.root
        problem = None
        if root:
            if state is None:
                problem = "rank 0 needs the state dict"
            elif (int(state["coupling/substeps"]) != self.substeps
                  or abs(float(state["coupling/dt"]) - self.dt) > 1e-12 * self.dt):
                problem = (f"the state has dt = {float(state['coupling/dt']):.17g} s with "
                           f"{int(state['coupling/substeps'])} MCA sub-steps, this model dt = {self.dt:.17g} s with "
                           f"{self.substeps}")
            elif ("coupling/receiver_points" in state) != (getattr(self, "_receivers", None) is not None):
                problem = "receivers differ (add the same receivers before load_state)"
        problem = self.comm.bcast(problem, root=self.root)
        if problem:
            raise ValueError(f"CoupledModel.load_state: {problem}")
        self.solid.load_state({k[6:]: v for k, v in state.items() if k.startswith("solid/")} if root else None)
        if root:
            try:
                self.mca.load_state({k[4:]: v for k, v in state.items() if k.startswith("mca/")})
                if self._band is not None:
                    self._band.load_state({k[14:]: v for k, v in state.items() if k.startswith("coupling/band/")})
                rec = getattr(self, "_receivers", None)
                if rec is not None and len(state["coupling/receiver_u"]) != len(rec["automata"]):
                    raise ValueError(f"{len(state['coupling/receiver_u'])} MCA receivers in the state, "
                                     f"{len(rec['automata'])} here")
            except (ValueError, KeyError) as err:
                problem = f"{type(err).__name__}: {err}"
        problem = self.comm.bcast(problem, root=self.root)
        if problem:
            raise ValueError(f"CoupledModel.load_state: {problem}")
        self._load_coupling_scalars(state, root)
        rec = getattr(self, "_receivers", None)
        if rec is not None and root:
            u, v = np.asarray(state["coupling/receiver_u"]), np.asarray(state["coupling/receiver_v"])
            rec["u"].reset(u.transpose(1, 0, 2))
            rec["v"].reset(v.transpose(1, 0, 2))
            rec.pop("pending", None)

    def _load_coupling_scalars(self, state: dict | None, root: bool) -> None:
        """Collective: time, step count, ledger and the last exchange's slot forces and torques from
        ``state`` (read on the root, broadcast)."""
        scal = self.comm.bcast((float(state["coupling/t"]), int(state["coupling/step_count"]),
                                np.asarray(state["coupling/ledger"]), np.asarray(state["coupling/slot_force"]),
                                np.asarray(state["coupling/slot_torque"])) if root else None, root=self.root)
        self.t, self.step_count = scal[0], scal[1]
        self.ledger[:] = [tuple(float(x) for x in row) for row in scal[2]]
        self._slot_force[:] = scal[3]
        self._slot_torque[:] = scal[4]

    def energy_array(self) -> np.ndarray:
        """Rows (t, kinetic, elastic, dissipated, external work, total) of the whole model."""
        return np.array(self.ledger).reshape(-1, 6)
