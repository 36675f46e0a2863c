"""Explicit dynamic plane-strain solid on DOLFINx: the Wilkins scheme in FE nodal-force form.

Vector P1 on triangles (lumped row-sum mass) or the Wilkins Q1 element on quadrilaterals
(mean-strain one-point integration, quarter-share mass, stiffness hourglass control,
continuum/THEORY.md), central-difference leapfrog (docs/DESIGN.md 3):
``v^{n+1/2} = v^{n-1/2} + dt M^{-1} (f_ext - f_int)``, ``u^{n+1} = u^n + dt v^{n+1/2}``,
with ``f_int`` the residual of ``inner(sigma, grad(w)) dx`` for a cellwise stress, evaluated
by :mod:`continuum.kernels` over the owned cells and ghost-accumulated through DOLFINx.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np
from mpi4py import MPI
from scipy.spatial import cKDTree

from continuum import compat, kernels, periodic as _periodic, q1
from continuum.loads import Absorbing, PointSource, PrescribedVelocity, SpringDrive, Traction
from continuum.materials import ArtificialViscosity, LinearElastic, WilkinsPlastic
from continuum.mesh import TaggedMesh
from continuum.periodic import Periodic
from continuum.receivers import ReceiverRecord, locate


class NonFiniteStateError(RuntimeError):
    """The state became non-finite; the solver was rolled back to ``last_good_step``."""

    def __init__(self, step: int, t: float, last_good_step: int, last_good_t: float):
        self.step, self.t, self.last_good_step, self.last_good_t = step, t, last_good_step, last_good_t
        super().__init__(f"non-finite state at step {step} (t = {t:.6g} s); state restored to the last "
                         f"finite step {last_good_step} (t = {last_good_t:.6g} s)")


class UnstableTimeStepError(ValueError):
    pass


@dataclass
class EnergyLedger:
    """Energy history [J per unit thickness]; ``total`` = kinetic + strain + dissipated - external work."""

    rows: list[tuple[float, ...]] = field(default_factory=list)
    columns: tuple[str, ...] = ("t", "kinetic", "strain", "plastic", "viscous", "absorbed", "external_work", "total")
    Q1_COLUMNS = ("t", "kinetic", "strain", "plastic", "viscous", "absorbed", "external_work", "hourglass", "total")
    """Q1 adds the stored hourglass energy (THEORY.md T7) before ``total``; the first seven stay in place."""
    DRIVE_COLUMNS = ("drive_spring", "drive_damping")
    """With a SpringDrive: its stored spring energy and dashpot dissipation, before ``total``; the drive's
    work is part of ``external_work`` (THEORY.md 8)."""

    def array(self) -> np.ndarray:
        return np.array(self.rows, dtype=float).reshape(-1, len(self.columns))

    def column(self, name: str) -> np.ndarray:
        return self.array()[:, self.columns.index(name)]

    def relative_drift(self) -> float:
        """max |total - total_0| / max(total energy scale) over the history."""
        a = self.array()
        scale = np.max(np.abs(a[:, 1:3]).sum(axis=1))
        scale = max(scale, np.max(np.abs(a[:, 6])))
        return float(np.max(np.abs(a[:, -1] - a[0, -1])) / scale) if scale > 0 else 0.0

    def save_csv(self, path) -> None:
        np.savetxt(path, self.array(), delimiter=",", header=",".join(self.columns), comments="")


def _ccw_quadrilaterals(cells: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """DOLFINx quadrilateral dofs (tensor order v0 v1 v2 v3) -> corner cycle (v0 v1 v3 v2), counter-clockwise,
    started at the corner of smallest (x, y): the cell geometry is then bitwise the same on any partition."""
    cyc = np.ascontiguousarray(cells[:, [0, 1, 3, 2]], dtype=np.int32)
    p = xy[cyc]
    signed = (p[:, 2, 0] - p[:, 0, 0]) * (p[:, 3, 1] - p[:, 1, 1]) - (p[:, 3, 0] - p[:, 1, 0]) * (p[:, 2, 1] - p[:, 0, 1])
    cyc[signed < 0] = cyc[signed < 0][:, [0, 3, 2, 1]]
    p = xy[cyc]
    lowest_x = p[:, :, 0] == p[:, :, 0].min(axis=1, keepdims=True)
    start = np.argmin(np.where(lowest_x, p[:, :, 1], np.inf), axis=1)
    return np.ascontiguousarray(np.take_along_axis(cyc, (start[:, None] + np.arange(4)[None, :]) % 4, axis=1))


def _owned_facet_nodes(tm: TaggedMesh, facets: np.ndarray, vertex_node: np.ndarray,
                       cell_nodes_all: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Owned facets of a group -> (node pairs (nf, 2), outward unit normals (nf, 2))."""
    mesh = tm.mesh
    tdim = mesh.topology.dim
    n_owned = mesh.topology.index_map(tdim - 1).size_local
    facets = facets[facets < n_owned]
    f2v = compat.connectivity(mesh.topology, tdim - 1, 0)
    f2c = mesh.topology.connectivity(tdim - 1, tdim)
    pairs = vertex_node[f2v[facets]]
    cells = np.asarray(f2c.array)[np.asarray(f2c.offsets)[facets]]
    nodes = cell_nodes_all[cells]
    off_facet = (nodes != pairs[:, :1]) & (nodes != pairs[:, 1:2])
    third = nodes[np.arange(len(facets)), np.argmax(off_facet, axis=1)].astype(np.int32)
    return pairs, third


class ExplicitSolid:
    """Explicit dynamic solid on a tagged triangle (P1) or quadrilateral (Q1) mesh.

    The element follows the mesh cell type (``element`` is ``"p1"`` or ``"q1"``). Q1 is the
    Wilkins quadrilateral (continuum/THEORY.md): mean-strain one-point integration, mass
    rho A / 4 per cell corner, Flanagan-Belytschko stiffness hourglass control of strength
    ``hourglass`` (eps_hg, default 0.5: half the fully integrated square's hourglass
    stiffness; T7). Parameters: ``bcs`` (PrescribedVelocity / Fixed, Traction, Absorbing, SpringDrive; where
    prescribed velocities overlap the last one wins, and a dashpot acts only on unconstrained components),
    ``periodic`` (a :class:`~continuum.periodic.Periodic` or a sequence of them: identified nodes share one
    set of unknowns, THEORY.md 7; a held component of one member holds its whole class), ``sources``
    (PointSource), ``viscosity`` (ArtificialViscosity, Wilkins material only), ``dt`` (refused
    above the stable step ``cfl * min_cells(h) / c_p``, h the smallest triangle height, for Q1
    the element length 1 / sqrt(sum_a |b_a|^2), THEORY.md T10).
    A :class:`LinearElastic` material uses the stiffness fast path ``sigma = C eps(u)``; a
    :class:`WilkinsPlastic` one the incremental Wilkins update (Jaumann rate, radial return),
    on the fixed mesh (small strain) or, with ``large_deformation``, updated-Lagrangian: strain
    rates on the mid-step configuration, forces on the new one (Wilkins 1964).
    """

    def __init__(self, tm: TaggedMesh, material: LinearElastic, *, bcs: Sequence = (),
                 sources: Sequence[PointSource] = (), viscosity: ArtificialViscosity | None = None,
                 dt: float | None = None, cfl: float = 0.9, check_every: int = 50,
                 large_deformation: bool = False, hourglass: float | None = None,
                 periodic: Periodic | Sequence[Periodic] | None = None):
        cell_name = tm.mesh.topology.cell_name()
        if tm.mesh.topology.dim != 2 or cell_name not in ("triangle", "quadrilateral"):
            raise ValueError(f"ExplicitSolid needs a 2D triangle or quadrilateral mesh, got {cell_name}")
        self.element = "q1" if cell_name == "quadrilateral" else "p1"
        if hourglass is not None and self.element == "p1":
            raise ValueError("hourglass control applies to Q1 quadrilaterals only; this mesh has triangles")
        self.hourglass = (0.5 if hourglass is None else float(hourglass)) if self.element == "q1" else 0.0
        if not (math.isfinite(self.hourglass) and self.hourglass >= 0.0):
            raise ValueError(f"hourglass (eps_hg) must be finite and >= 0, got {hourglass}")
        if not 0 < cfl <= 1:
            raise ValueError(f"cfl must lie in (0, 1], got {cfl}")
        if viscosity is not None and not isinstance(material, WilkinsPlastic):
            raise ValueError("artificial viscosity needs the incremental Wilkins material (WilkinsPlastic)")
        if large_deformation and not isinstance(material, WilkinsPlastic):
            raise ValueError("large_deformation (updated Lagrangian) needs the incremental Wilkins material "
                             "(WilkinsPlastic); LinearElastic is a small-strain model")
        self.large_deformation = large_deformation
        self.tm, self.material, self.viscosity = tm, material, viscosity
        self.comm: MPI.Comm = tm.mesh.comm
        mesh = tm.mesh
        self.V = compat.vector_space(mesh, 1)
        self.u = compat.dolfinx.fem.Function(self.V, name="displacement")
        self.v = compat.dolfinx.fem.Function(self.V, name="velocity")
        self._f = compat.dolfinx.fem.Function(self.V, name="force")
        self.force = self._f.x.array
        imap = self.V.dofmap.index_map
        self.n_owned_nodes = imap.size_local
        self.n_nodes = imap.size_local + imap.num_ghosts
        self.n_owned_cells = mesh.topology.index_map(2).size_local
        cell_nodes_all = compat.cell_dofs(self.V)
        self.node_xy = np.ascontiguousarray(self.V.tabulate_dof_coordinates()[:, :2])
        if self.element == "q1":
            self.node_xy[cell_nodes_all] = mesh.geometry.x[compat.geometry_dofmap(mesh), :2]
            self.cell_nodes = _ccw_quadrilaterals(cell_nodes_all[: self.n_owned_cells], self.node_xy)
        else:
            self.cell_nodes = np.ascontiguousarray(cell_nodes_all[: self.n_owned_cells])
        self.area, self.grad, height = self._geometry(self.node_xy, check=True)
        h_min = self.comm.allreduce(float(height.min()) if len(height) else math.inf, MPI.MIN)
        self.h_min = h_min
        self.dt_stable = cfl * h_min / material.c_p
        if dt is None:
            dt = self.dt_stable
        elif not dt <= self.dt_stable:
            raise UnstableTimeStepError(f"time step dt = {dt:.6g} s exceeds the stable step "
                                        f"{self.dt_stable:.6g} s (cfl {cfl} x h_min {h_min:.6g} m / c_p {material.c_p:.6g} m/s)")
        self.dt = float(dt)
        self.mass = self._lumped_mass() if self.element == "p1" else self._quarter_mass()
        self.hourglass_force = np.zeros((self.n_owned_cells, 2))
        if self.element == "q1":
            self.gamma = q1.hourglass_vectors(self.cell_nodes, self.node_xy, self.grad)
            self.kappa = q1.hourglass_stiffness(self.area, self.grad, 2.0 / 3.0 * (material.lam + 3.0 * material.mu),
                                                self.hourglass)
        self._stress = np.zeros((self.n_owned_cells, 4))
        self._stress_from_u = self.is_elastic and self.element == "p1"
        self._stress_loaded = False
        self._grad01 = np.ascontiguousarray(self.grad[:, :2, :].reshape(-1, 4)) if self._stress_from_u else None
        self._good_arrays: list[np.ndarray] = []
        self._pres_old: list[np.ndarray] = []
        self.eps_p = np.zeros(self.n_owned_cells)
        self.plastic_work = np.zeros(self.n_owned_cells)
        self.viscous_work = np.zeros(self.n_owned_cells)
        self.t, self.step_count = 0.0, 0
        self.ledger = EnergyLedger() if self.element == "p1" else EnergyLedger(columns=EnergyLedger.Q1_COLUMNS)
        self._absorbed = self._external_work = 0.0
        self._vertex_node = self._vertex_to_node(cell_nodes_all)
        self._cell_nodes_all = cell_nodes_all
        self._setup_periodic(_periodic.as_constraints(periodic))
        self._update_kick_mass()
        self._setup_bcs(bcs)
        if self.drives:
            self.ledger = EnergyLedger(columns=self.ledger.columns[:-1] + EnergyLedger.DRIVE_COLUMNS + ("total",))
        self._setup_sources(sources)
        self._load_dofs = ([np.array([2 * node, 2 * node + 1]) for _, node, _, _ in self.sources],
                           [np.stack([2 * nodes, 2 * nodes + 1], axis=1).ravel() for _, nodes, _, _ in self.tractions])
        self._receivers = None
        self._record = ReceiverRecord(0)
        self._ok_local, self._bad_step = True, -1
        self.check_every = check_every
        self._checkpoint()

    # set-up -----------------------------------------------------------------------------
    def _geometry(self, xy: np.ndarray, check: bool = False) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(area, grad, characteristic length) of the owned cells at nodal positions ``xy``."""
        if self.element == "p1":
            return kernels.p1_geometry(self.cell_nodes, xy)
        area, grad, height, corner = q1.q1_geometry(self.cell_nodes, xy)
        if check and len(corner) and corner.min() <= 0.0:
            c = int(np.argmin(corner))
            pts = ", ".join(f"({x:.6g}, {y:.6g})" for x, y in xy[self.cell_nodes[c]])
            raise ValueError(f"quadrilateral cell {c} (rank {self.comm.rank}) is not convex or is degenerate: "
                             f"vertices {pts}, smallest corner cross product {corner[c]:.3g} m^2")
        return area, grad, height

    def _quarter_mass(self) -> np.ndarray:
        """Q1 nodal mass rho A / 4 per cell corner (THEORY.md T5), ghosts accumulated."""
        m = compat.dolfinx.fem.Function(self.V)
        q1.quarter_mass(self.cell_nodes, self.area, self.material.rho, m.x.array)
        compat.scatter_add(m.x)
        return m.x.array.copy()

    def _lumped_mass(self) -> np.ndarray:
        """Row-sum mass m_a = int rho phi_a dx, assembled by DOLFINx, ghosts accumulated."""
        ufl = compat.ufl
        w = ufl.TestFunction(self.V)
        one = compat.dolfinx.fem.Constant(self.tm.mesh, np.ones(2))
        form = compat.compile_form(self.material.rho * ufl.inner(one, w) * ufl.dx)
        m = compat.dolfinx.fem.Function(self.V)
        compat.assemble_into(m, form)
        return m.x.array.copy()

    def _vertex_to_node(self, cell_nodes_all: np.ndarray) -> np.ndarray:
        c2v = compat.connectivity(self.tm.mesh.topology, 2, 0)
        n_vertices = self.tm.mesh.topology.index_map(0).size_local + self.tm.mesh.topology.index_map(0).num_ghosts
        vertex_node = np.full(n_vertices, -1, dtype=np.int32)
        vertex_node[c2v.ravel()] = cell_nodes_all[: len(c2v)].ravel()
        return vertex_node

    def group_facets(self, name: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Owned facets of a facet group: local node pairs (nf, 2), lengths (nf,) [m], outward unit
        normals (nf, 2); KeyError listing the existing groups if ``name`` is not one."""
        return self._group_facets(name)

    def _group_facets(self, name: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Owned facets of a group: node pairs, facet lengths, outward normals."""
        self.tm.mesh.topology.create_connectivity(1, 2)
        pairs, third = _owned_facet_nodes(self.tm, self.tm.facets(name), self._vertex_node, self._cell_nodes_all)
        a, b = self.node_xy[pairs[:, 0]], self.node_xy[pairs[:, 1]]
        tangent = b - a
        length = np.linalg.norm(tangent, axis=1)
        normal = np.stack([tangent[:, 1], -tangent[:, 0]], axis=1) / np.maximum(length, 1e-300)[:, None]
        flip = np.einsum("ij,ij->i", normal, self.node_xy[third] - a) > 0
        normal[flip] *= -1
        return pairs, length, normal

    def _nodal_sum(self, pairs: np.ndarray, values: np.ndarray) -> np.ndarray:
        """Half of each facet value to each of its two nodes, ghost-accumulated: (n_nodes,)."""
        f = compat.dolfinx.fem.Function(self.V)
        acc = np.zeros(self.n_nodes)
        for k in (0, 1):
            np.add.at(acc, pairs[:, k], 0.5 * values)
        f.x.array[0::2] = acc
        compat.scatter_add(f.x)
        return f.x.array[0::2].copy()

    def _ordered(self, nodes: np.ndarray) -> tuple[np.ndarray, int]:
        """Nodes sorted owned first; returns (nodes, number owned)."""
        nodes = np.unique(nodes).astype(np.int32)
        owned = nodes[nodes < self.n_owned_nodes]
        return np.concatenate([owned, nodes[nodes >= self.n_owned_nodes]]).astype(np.int32), len(owned)

    def _ordered_counted(self, nodes: np.ndarray) -> tuple[np.ndarray, int]:
        """Nodes sorted counted first: owned and not a periodic follower (a class is counted once, at its
        representative); returns (nodes, number counted)."""
        nodes = np.unique(nodes).astype(np.int32)
        counted = (nodes < self.n_owned_nodes) & ~self._follower[nodes]
        return np.concatenate([nodes[counted], nodes[~counted]]).astype(np.int32), int(counted.sum())

    def _setup_periodic(self, constraints: tuple[Periodic, ...]) -> None:
        self._periodic = None
        self._follower = np.zeros(self.n_nodes, bool)
        self._periodic_synced = True
        if not constraints:
            return
        glob = compat.global_indices(self.V.dofmap.index_map)
        self._periodic = _periodic.build(constraints, self.comm, glob, self.node_xy, self.n_owned_nodes,
                                         self.h_min, self.group_nodes)
        self._follower = self._periodic.follower
        self._periodic_synced = False

    @property
    def periodic_pairs(self) -> tuple[np.ndarray, np.ndarray]:
        """(master_nodes, slave_nodes): local node indices (-1 where the node is not on this rank) of
        every periodic pair, the same pair order on every rank and partition (constraints in the given
        order, each sorted by master position); empty without ``periodic``."""
        if self._periodic is None:
            return np.zeros(0, np.int64), np.zeros(0, np.int64)
        return (np.concatenate([m for m, _ in self._periodic.pairs]),
                np.concatenate([s for _, s in self._periodic.pairs]))

    @property
    def periodic_mismatch(self) -> list[float]:
        """Worst |x_slave - offset - x_master| [m] per periodic constraint."""
        return [] if self._periodic is None else list(self._periodic.worst)

    def periodic_sum(self, values: np.ndarray) -> None:
        """Collective, in place: each periodic node's row of an (n_nodes, k) array (e.g. ``force.reshape(-1, 2)``)
        becomes the sum over its class (THEORY.md 7); no-op without ``periodic``."""
        if self._periodic is not None:
            self._periodic.sum(values)

    def sync_periodic(self) -> None:
        """Collective: copy each class representative's u and v to the other members (the solver does this
        before the first step and after ``after_drift``; call it after writing u or v of periodic nodes)."""
        if self._periodic is not None:
            self._periodic.sync(self.u.x.array.reshape(-1, 2), self.v.x.array.reshape(-1, 2))
            self._periodic_synced = True

    def _update_kick_mass(self) -> None:
        """Mass of the velocity update: the lumped mass, summed over each periodic class (THEORY.md 7)."""
        km = self.mass.copy()
        if self._periodic is not None:
            self._periodic.sum(km.reshape(-1, 2))
        self._kick_mass = km
        self.inv_mass = 1.0 / km
        nodal = self.inv_mass.reshape(-1, 2)
        self._inv_node_mass = np.ascontiguousarray(nodal[:, 0]) if np.array_equal(nodal[:, 0], nodal[:, 1]) else None

    def _setup_bcs(self, bcs: Sequence) -> None:
        mat = self.material
        self.prescribed: list[tuple[PrescribedVelocity, np.ndarray, int]] = []
        claimed = np.zeros(2 * self.n_nodes, dtype=bool)
        pending = []
        self.tractions: list[tuple[Traction, np.ndarray, np.ndarray, int]] = []
        damping = np.zeros((self.n_nodes, 2, 2))
        absorbing = False
        drives = []
        for bc in bcs:
            if isinstance(bc, SpringDrive):
                drives.append(bc)
                continue
            pairs, length, normal = self._group_facets(bc.group)
            if isinstance(bc, PrescribedVelocity):
                mark = self._nodal_sum(pairs, np.ones(len(length)))
                nodes = np.flatnonzero(mark > 0)
                self._require_nonempty(bc.group, nodes)
                if self._periodic is not None:
                    nodes = self._periodic.expand(nodes)
                nodes, n_own = self._ordered_counted(nodes)
                pending.append((bc, nodes, n_own))
            elif isinstance(bc, Traction):
                weight = self._nodal_sum(pairs, length)
                nodes, n_own = self._ordered(np.flatnonzero(weight > 0))
                self._require_nonempty(bc.group, nodes)
                self.tractions.append((bc, nodes, weight[nodes], n_own))
            elif isinstance(bc, Absorbing):
                absorbing = True
                t = np.stack([-normal[:, 1], normal[:, 0]], axis=1)
                c = (mat.rho * mat.c_p * np.einsum("fi,fj->fij", normal, normal)
                     + mat.rho * mat.c_s * np.einsum("fi,fj->fij", t, t)) * length[:, None, None]
                for i, j in ((0, 0), (0, 1), (1, 1)):
                    damping[:, i, j] += self._nodal_sum(pairs, c[:, i, j])
            else:
                raise TypeError(f"unknown boundary condition {bc!r}")
        for bc, nodes, n_own in reversed(pending):
            dofs = np.concatenate([2 * nodes[:n_own, None] + np.array(bc.components)[None, :],
                                   2 * nodes[n_own:, None] + np.array(bc.components)[None, :]]).ravel()
            owned = np.repeat(np.arange(len(nodes)) < n_own, len(bc.components))
            free = ~claimed[dofs]
            claimed[dofs] = True
            dofs, owned = dofs[free], owned[free]
            self.prescribed.insert(0, (bc, np.concatenate([dofs[owned], dofs[~owned]]).astype(np.int64), int(owned.sum())))
        damping[:, 1, 0] = damping[:, 0, 1]
        if absorbing and self._periodic is not None:
            self._periodic.sum(damping.reshape(-1, 4))
        constrained = claimed.reshape(-1, 2)
        for c in (0, 1):
            damping[constrained[:, c], c, :] = 0.0
            damping[constrained[:, c], :, c] = 0.0
        if absorbing:
            nodes, n_own = self._ordered_counted(np.flatnonzero(np.abs(damping).sum(axis=(1, 2)) > 0))
        else:
            nodes, n_own = np.zeros(0, np.int32), 0
        self.damped_nodes, self.n_owned_damped = nodes, n_own
        self.damping = np.ascontiguousarray(damping[nodes])
        self._setup_drives(drives)

    def _setup_drives(self, drives: list[SpringDrive]) -> None:
        """Per drive: group nodes (owned first), their dofs in the drive's component; weights m_a / M_g."""
        self.drives: list[SpringDrive] = list(drives)
        self._drive_nodes: list[tuple[np.ndarray, int, np.ndarray]] = []
        for d in self.drives:
            nodes, n_own = self.group_nodes(d.group)
            self._drive_nodes.append((nodes, n_own, (2 * nodes + d.component).astype(np.int64)))
        self._update_drive_weights()
        self._drive_work = self._drive_damping = 0.0
        self._drive_pending = np.zeros(len(self.drives))
        self._drive_state = np.zeros((len(self.drives), 3))
        self._drive_history: list[list[tuple[float, float, float, float]]] = [[] for _ in self.drives]

    def _update_drive_weights(self) -> None:
        """w_a = m_a / M_g over each drive group (M_g its lumped mass); refuses dt above the drive's limits
        dt sqrt(k / M_g) <= 0.5 and c dt / M_g <= 0.5 (THEORY.md 8)."""
        self._drive_weights, self.drive_mass = [], []
        for d, (nodes, n_own, dofs) in zip(self.drives, self._drive_nodes):
            m_g = self.comm.allreduce(float(self.mass[dofs[:n_own]].sum()), MPI.SUM)
            self._drive_weights.append(self.mass[dofs] / m_g)
            self.drive_mass.append(m_g)
            if self.dt * math.sqrt(d.stiffness / m_g) > 0.5 or d.damping * self.dt / m_g > 0.5:
                raise UnstableTimeStepError(
                    f"SpringDrive on {d.group!r}: dt = {self.dt:.6g} s needs dt sqrt(k / M) <= 0.5 and c dt / M "
                    f"<= 0.5 with the group mass M = {m_g:.6g} kg/m; got {self.dt * math.sqrt(d.stiffness / m_g):.3g} "
                    f"(k = {d.stiffness:.6g} N/m) and {d.damping * self.dt / m_g:.3g} (c = {d.damping:.6g} N s/m)")

    def _require_nonempty(self, group: str, nodes: np.ndarray) -> None:
        if self.comm.allreduce(len(nodes), MPI.SUM) == 0:
            raise ValueError(f"facet group {group!r} has no facets on the mesh")

    def _setup_sources(self, sources: Sequence[PointSource]) -> None:
        self.sources: list[tuple[PointSource, int, np.ndarray, bool]] = []
        tree = cKDTree(self.node_xy) if (len(sources) and self.n_nodes) else None
        for src in sources:
            p = np.asarray(src.point, dtype=float)[:2]
            dk, k = tree.query(p) if tree is not None else (np.inf, 0)
            dk, k = float(dk), int(k)
            dmin = self.comm.allreduce(dk, MPI.MIN)
            if dmin > 1e-6 * self.h_min:
                raise ValueError(f"point source at {tuple(p)} is not on a mesh node (nearest node at "
                                 f"{dmin:.3g} m); put a gmsh point there")
            node = k if dk <= 1e-6 * self.h_min else -1
            self.sources.append((src, node, src.unit_direction(), 0 <= node < self.n_owned_nodes))

    def group_nodes(self, name: str) -> tuple[np.ndarray, int]:
        """Local nodes (owned first, then ghosts) of a facet group and how many are owned."""
        pairs, length, _ = self._group_facets(name)
        mark = self._nodal_sum(pairs, np.ones(len(length)))
        nodes, n_own = self._ordered(np.flatnonzero(mark > 0))
        self._require_nonempty(name, nodes)
        return nodes, n_own

    def add_lumped_mass(self, nodes: np.ndarray, mass: np.ndarray) -> None:
        """Add nodal masses (both components) on local nodes, given identically on every copy (collective
        with ``periodic`` or a SpringDrive: class masses and drive weights are updated)."""
        for c in (0, 1):
            self.mass[2 * nodes + c] += mass
        self._update_kick_mass()
        if self.drives:
            self._update_drive_weights()

    # receivers ---------------------------------------------------------------------------
    def add_receivers(self, points) -> None:
        """Record displacement u^n and velocity (v^{n-1/2} + v^{n+1/2})/2 at these points every step."""
        self._receivers = locate(np.asarray(points, dtype=float), self.cell_nodes, self.node_xy, self.comm)
        self._record = ReceiverRecord(len(self._receivers.index))

    @property
    def receiver_points(self) -> np.ndarray | None:
        """The receiver points (nr, 2) given to :meth:`add_receivers`, None without receivers."""
        return None if self._receivers is None else self._receivers.points

    def seismogram(self) -> dict[str, np.ndarray]:
        """{'t', 'points', 'u' (nr, nt, 2), 'v' (nr, nt, 2)} on every rank."""
        rec = self._receivers
        if rec is None:
            raise RuntimeError("no receivers: call add_receivers(points) before run()")
        nt, nr = len(self._record), len(rec.points)
        t = self._record.times()
        local = np.zeros((2, nr, nt, 2))
        if nt and len(rec.index):
            local[0][rec.index], local[1][rec.index] = self._record.fields()
        total = np.zeros_like(local)
        self.comm.Allreduce(local, total, op=MPI.SUM)
        return {"t": t, "points": rec.points.copy(), "u": total[0], "v": total[1]}

    def clear_histories(self) -> None:
        """Drop the time series recorded so far (ledger rows, receiver samples, SpringDrive rows),
        once a caller has written them out (hybrid/streams.py); the state is untouched. A later
        non-finite rollback keeps what was already dropped."""
        self.ledger.rows.clear()
        self._record.clear()
        for h in self._drive_history:
            h.clear()
        if getattr(self, "_good", None) is not None:
            g = list(self._good)
            g[4], g[5], g[8] = 0, 0, [0] * len(self._drive_history)
            self._good = tuple(g)

    def save_seismogram(self, path) -> None:
        data = self.seismogram()
        if self.comm.rank == 0:
            np.savez(path, **data)

    # checkpoint state ---------------------------------------------------------------------
    def input_node_index(self) -> np.ndarray:
        """Index of every local node (owned, then ghosts) in the mesh's input node list
        (``mesh.geometry.input_global_indices``): a numbering independent of the rank count."""
        mesh = self.tm.mesh
        geo = compat.geometry_dofmap(mesh)
        geo_of_node = np.full(self.n_nodes, -1, dtype=np.int64)
        geo_of_node[self._cell_nodes_all.ravel()] = geo[: len(self._cell_nodes_all)].ravel()
        return np.asarray(mesh.geometry.input_global_indices, dtype=np.int64)[geo_of_node]

    def input_cell_index(self) -> np.ndarray:
        """Index of every owned cell in the mesh's input cell list (``topology.original_cell_index``)."""
        return np.asarray(self.tm.mesh.topology.original_cell_index, dtype=np.int64)[: self.n_owned_cells]

    def state(self) -> dict[str, np.ndarray] | None:
        """Collective: the complete time-stepping state, rank-independent, on rank 0 (None elsewhere).

        Nodal arrays (u^n, v^{n-1/2}, the force f^n of the next kick; rows in ascending input node
        index ``node_index``), cell arrays (stress, eps_p, plastic and viscous work, Q1 hourglass
        force; rows in ascending input cell index ``cell_index``), the energy ledger rows, the
        accumulated absorbed / external / drive work, the SpringDrive state and histories, the
        receiver records (u, v (nr, nt, 2)), ``t`` and ``step_count``."""
        comm, n_own, n_cell = self.comm, self.n_owned_nodes, self.n_owned_cells
        nodal = np.concatenate([self.u.x.array[: 2 * n_own].reshape(-1, 2), self.v.x.array[: 2 * n_own].reshape(-1, 2),
                                self.force[: 2 * n_own].reshape(-1, 2), self.node_xy[:n_own]], axis=1)
        cells = np.concatenate([self.stress, self.eps_p[:, None], self.plastic_work[:, None],
                                self.viscous_work[:, None], self.hourglass_force], axis=1)
        rec = self._receivers
        rec_local = None
        if rec is not None and len(rec.index) and self._record:
            rec_local = (rec.index, *self._record.fields())
        parts = comm.gather((self.input_node_index()[:n_own], nodal, self.input_cell_index(), cells, rec_local,
                             self._absorbed, self._external_work), root=0)
        if comm.rank != 0:
            return None
        node_index = np.concatenate([p[0] for p in parts])
        order = np.argsort(node_index, kind="stable")
        nodal = np.concatenate([p[1] for p in parts])[order]
        cell_index = np.concatenate([p[2] for p in parts])
        corder = np.argsort(cell_index, kind="stable")
        cells = np.concatenate([p[3] for p in parts])[corder]
        out = {"node_index": node_index[order], "node_xy": nodal[:, 6:8].copy(), "u": nodal[:, 0:2].copy(),
               "v": nodal[:, 2:4].copy(), "force": nodal[:, 4:6].copy(), "cell_index": cell_index[corder],
               "stress": cells[:, 0:4].copy(), "eps_p": cells[:, 4].copy(), "plastic_work": cells[:, 5].copy(),
               "viscous_work": cells[:, 6].copy(), "hourglass_force": cells[:, 7:9].copy(),
               "t": np.float64(self.t), "step_count": np.int64(self.step_count),
               "dt": np.float64(self.dt), "absorbed": np.float64(sum(p[5] for p in parts)),
               "external_work": np.float64(sum(p[6] for p in parts)),
               "ledger": self.ledger.array(), "drive_work": np.float64(self._drive_work),
               "drive_damping": np.float64(self._drive_damping), "drive_pending": self._drive_pending.copy(),
               "drive_state": self._drive_state.copy(),
               "drive_history": np.array([row for h in self._drive_history for row in h], dtype=float).reshape(-1, 4),
               "drive_history_count": np.array([len(h) for h in self._drive_history], dtype=np.int64)}
        if rec is not None:
            nr, nt = len(rec.points), len(self._record)
            u, v = np.zeros((nr, nt, 2)), np.zeros((nr, nt, 2))
            for p in parts:
                if p[4] is not None:
                    u[p[4][0]], v[p[4][0]] = p[4][1], p[4][2]
            out.update(receiver_points=rec.points.copy(), receiver_t=self._record.times(),
                       receiver_u=u, receiver_v=v)
        return out

    def load_state(self, state: dict[str, np.ndarray] | None) -> None:
        """Collective: restore a :meth:`state` (given on rank 0; ignored elsewhere) on a solid built
        identically (same mesh, materials, loads, receivers), on any rank count; ValueError naming what
        differs otherwise."""
        comm = self.comm
        if comm.rank == 0 and state is None:
            raise ValueError("load_state: rank 0 needs the state dict")
        state = comm.bcast(state if comm.rank == 0 else None, root=0)
        node_index, cell_index = np.asarray(state["node_index"]), np.asarray(state["cell_index"])
        local_nodes, local_cells = self.input_node_index(), self.input_cell_index()
        n_glob = comm.allreduce(self.n_owned_nodes, MPI.SUM)
        c_glob = comm.allreduce(self.n_owned_cells, MPI.SUM)
        if len(node_index) != n_glob or len(cell_index) != c_glob:
            raise ValueError(f"load_state: the state has {len(node_index)} nodes and {len(cell_index)} cells, this "
                             f"solid {n_glob} nodes and {c_glob} cells")
        pos = np.searchsorted(node_index, local_nodes)
        cpos = np.searchsorted(cell_index, local_cells)
        ok = bool(np.all(node_index[np.minimum(pos, len(node_index) - 1)] == local_nodes)
                  and np.all(cell_index[np.minimum(cpos, max(len(cell_index) - 1, 0))] == local_cells))
        if ok and len(pos):
            ok = bool(np.allclose(np.asarray(state["node_xy"])[pos], self.node_xy, rtol=0.0,
                                  atol=1e-9 * max(self.h_min, 1e-300)))
        if not comm.allreduce(ok, MPI.LAND):
            raise ValueError("load_state: the mesh differs (input node / cell numbering or node coordinates)")
        n_drive = len(self.drives)
        if len(state["drive_state"]) != n_drive:
            raise ValueError(f"load_state: the state has {len(state['drive_state'])} SpringDrives, this solid {n_drive}")
        if tuple(np.shape(state["ledger"])[1:]) not in ((len(self.ledger.columns),), (0,)) and len(state["ledger"]):
            raise ValueError(f"load_state: ledger columns differ ({np.shape(state['ledger'])[1]} in the state, "
                             f"{len(self.ledger.columns)} here)")
        self.u.x.array[:] = np.asarray(state["u"])[pos].ravel()
        self.v.x.array[:] = np.asarray(state["v"])[pos].ravel()
        self.force[:] = np.asarray(state["force"])[pos].ravel()
        self._stress[:] = np.asarray(state["stress"])[cpos]
        self._stress_loaded = self._stress_from_u
        self.eps_p[:] = np.asarray(state["eps_p"])[cpos]
        self.plastic_work[:] = np.asarray(state["plastic_work"])[cpos]
        self.viscous_work[:] = np.asarray(state["viscous_work"])[cpos]
        self.hourglass_force[:] = np.asarray(state["hourglass_force"])[cpos]
        self.t, self.step_count = float(state["t"]), int(state["step_count"])
        root = comm.rank == 0
        self._absorbed = float(state["absorbed"]) if root else 0.0
        self._external_work = float(state["external_work"]) if root else 0.0
        self.ledger.rows[:] = [tuple(float(x) for x in row) for row in np.asarray(state["ledger"])]
        self._drive_work, self._drive_damping = float(state["drive_work"]), float(state["drive_damping"])
        self._drive_pending[:] = state["drive_pending"]
        self._drive_state[:] = state["drive_state"]
        hist, counts = np.asarray(state["drive_history"]), np.asarray(state["drive_history_count"])
        starts = np.concatenate([[0], np.cumsum(counts)])
        self._drive_history = [[tuple(float(x) for x in row) for row in hist[starts[k]:starts[k + 1]]]
                               for k in range(n_drive)]
        rec = self._receivers
        has = "receiver_t" in state
        if (rec is not None) != has or (has and len(state["receiver_points"]) != len(rec.points)):
            raise ValueError("load_state: receivers differ (add the same receivers before load_state)")
        if rec is not None:
            t, u, v = np.asarray(state["receiver_t"]), np.asarray(state["receiver_u"]), np.asarray(state["receiver_v"])
            self._record.reset(t, u[rec.index], v[rec.index])
        self._ok_local, self._bad_step = True, -1
        self._checkpoint()

    # state --------------------------------------------------------------------------------
    @property
    def is_elastic(self) -> bool:
        return not isinstance(self.material, WilkinsPlastic)

    @property
    def stress(self) -> np.ndarray:
        """Cell stress (n_owned_cells, 4) = (s_xx, s_yy, s_zz, s_xy) [Pa] at t_n (the stress of the last force
        evaluation). For LinearElastic P1 it is sigma = C : eps(u^n), recomputed from u on each access (the
        step does not store it; after :meth:`load_state` the loaded stress until the next step); otherwise
        the evolved state array itself (writes change the state)."""
        if self._stress_from_u and not self._stress_loaded:
            kernels.elastic_stress(self.u.x.array, self.cell_nodes, self.grad, self.material.lam, self.material.mu,
                                   self._stress)
        return self._stress

    def set_initial_displacement(self, values: np.ndarray) -> None:
        """u^0 from an (n_nodes, 2) array of nodal values (e.g. a function of ``node_xy``); periodic
        nodes take their class representative's value."""
        self.u.x.array[:] = np.asarray(values, dtype=float).reshape(-1)
        if self._periodic is not None:
            self._periodic.sync(self.u.x.array.reshape(-1, 2))
        self._elastic_forces(self.u.x.array, self._stress, self.force)
        compat.scatter_add(self._f.x)
        self._checkpoint()

    def _elastic_forces(self, u: np.ndarray, stress: np.ndarray, force: np.ndarray) -> bool:
        """force = -f_int(u) of the linear elastic model (stress and, Q1, hourglass state set)."""
        mat = self.material
        if self.element == "q1":
            return q1.q1_elastic_forces(u, self.cell_nodes, self.grad, self.area, self.gamma, self.kappa,
                                        mat.lam, mat.mu, stress, self.hourglass_force, force)
        return kernels.elastic_forces(u, self.cell_nodes, self.grad, self.area, mat.lam, mat.mu, stress, force)

    def stress_force(self, stress: np.ndarray) -> np.ndarray:
        """Nodal force -sum_c A_c sigma_c . grad N_a of a cellwise stress (n_owned_cells, 4), ghosts
        accumulated: the docs/METHOD.md eq. (1.26) node force (THEORY.md T4); no hourglass part."""
        f = compat.dolfinx.fem.Function(self.V)
        kernels.stress_forces(np.ascontiguousarray(stress, dtype=float), self.cell_nodes, self.grad, self.area,
                              f.x.array)
        compat.scatter_add(f.x)
        return f.x.array.copy()

    def _internal_forces(self) -> bool:
        mat = self.material
        if self._stress_from_u:
            self._stress_loaded = False
            ok = kernels.elastic_nodal_forces(self.u.x.array, self.cell_nodes, self._grad01, self.area, mat.lam,
                                              mat.mu, self.force)
        elif self.is_elastic:
            ok = self._elastic_forces(self.u.x.array, self._stress, self.force)
        elif self.element == "q1":
            ok = self._q1_wilkins_forces()
        else:
            visc = self.viscosity or ArtificialViscosity(0.0, 0.0)
            grad, area, grad_f, area_f = self.grad, self.area, self.grad, self.area
            if self.large_deformation:
                x_new = self.node_xy + self.u.x.array.reshape(-1, 2)
                x_mid = x_new - 0.5 * self.dt * self.v.x.array.reshape(-1, 2)
                area, grad, _ = kernels.p1_geometry(self.cell_nodes, x_mid)
                area_f, grad_f, _ = kernels.p1_geometry(self.cell_nodes, x_new)
            ok = kernels.wilkins_update(self.v.x.array, self.dt, self.cell_nodes, grad, area,
                                        mat.lam, mat.mu, mat.rho, mat.c_p, mat.yield_stress, mat.hardening,
                                        visc.c_quad, visc.c_lin, self._stress, self.eps_p, self.plastic_work,
                                        self.viscous_work, self.force, True, grad_f, area_f)
        compat.scatter_add(self._f.x)
        return ok

    def _q1_wilkins_forces(self) -> bool:
        mat = self.material
        visc = self.viscosity or ArtificialViscosity(0.0, 0.0)
        grad, area, gamma = self.grad, self.area, self.gamma
        grad_f, area_f, gamma_f = grad, area, gamma
        if self.large_deformation:
            x_new = self.node_xy + self.u.x.array.reshape(-1, 2)
            x_mid = x_new - 0.5 * self.dt * self.v.x.array.reshape(-1, 2)
            area, grad, _ = self._geometry(x_mid)
            area_f, grad_f, _ = self._geometry(x_new)
            gamma = q1.hourglass_vectors(self.cell_nodes, x_mid, grad)
            gamma_f = q1.hourglass_vectors(self.cell_nodes, x_new, grad_f)
        return q1.q1_wilkins_update(self.v.x.array, self.dt, self.cell_nodes, grad, area, gamma, self.kappa,
                                    mat.lam, mat.mu, mat.rho, mat.c_p, mat.yield_stress, mat.hardening,
                                    visc.c_quad, visc.c_lin, self._stress, self.eps_p, self.plastic_work,
                                    self.viscous_work, self.hourglass_force, self.force, grad_f, area_f, gamma_f)

    def external_loads(self, t: float) -> list[tuple[np.ndarray, np.ndarray, int]]:
        """Prescribed external nodal forces at t (point sources, tractions) as (dofs, values, n_owned)
        blocks; the step adds them to ``force`` (SpringDrive forces depend on the state and are not here)."""
        return self._external(t)

    def _external(self, t: float) -> list[tuple[np.ndarray, np.ndarray, int]]:
        """External nodal forces at t as (dofs, values, n_owned) blocks, added to ``force``."""
        blocks = []
        for (src, node, direction, _owned), dofs in zip(self.sources, self._load_dofs[0]):
            if node >= 0:
                blocks.append((dofs, src.amplitude * src.wavelet(t) * direction, 2 if node < self.n_owned_nodes else 0))
        for (bc, nodes, weight, n_own), dofs in zip(self.tractions, self._load_dofs[1]):
            tx, ty = bc.value(t)
            vals = np.empty(2 * len(nodes))
            np.multiply(weight, tx, out=vals[0::2])
            np.multiply(weight, ty, out=vals[1::2])
            blocks.append((dofs, vals, 2 * n_own))
        return blocks

    def _state_arrays(self) -> list[np.ndarray]:
        """The arrays a roll-back restores: u, v, force, the drive state and the cell state the material
        evolves (none for LinearElastic P1, whose stress follows from u unless loaded; no plastic state for
        LinearElastic)."""
        arrays = [self.u.x.array, self.v.x.array, self.force, self._drive_pending]
        if not self._stress_from_u or self._stress_loaded:
            arrays.append(self._stress)
        if not self.is_elastic:
            arrays += [self.eps_p, self.plastic_work, self.viscous_work]
        if self.element == "q1":
            arrays.append(self.hourglass_force)
        return arrays

    def _checkpoint(self) -> None:
        live = self._state_arrays()
        if [a.shape for a in live] != [b.shape for b in self._good_arrays]:
            self._good_arrays = [np.empty_like(a) for a in live]
        for a, b in zip(live, self._good_arrays):
            np.copyto(b, a)
        self._good = (self.t, self.step_count, self._absorbed, self._external_work, len(self.ledger.rows),
                      len(self._record), self._drive_work, self._drive_damping, [len(h) for h in self._drive_history],
                      self._stress_loaded)

    def _restore(self) -> None:
        (self.t, self.step_count, self._absorbed, self._external_work, n_ledger, n_rec,
         self._drive_work, self._drive_damping, n_hist, self._stress_loaded) = self._good
        for a, b in zip(self._state_arrays(), self._good_arrays):
            np.copyto(a, b)
        for h, n in zip(self._drive_history, n_hist):
            del h[n:]
        del self.ledger.rows[n_ledger:]
        self._record.truncate(n_rec)

    # time stepping -----------------------------------------------------------------------
    def step(self, record_energy: bool = False, after_drift=None) -> None:
        """One leapfrog step t_n -> t_{n+1} (docs/DESIGN.md 3); energy ledger row at t_n if asked.
        f^n = internal (ghost-accumulated) + whatever the caller added to ``force`` + external loads +
        SpringDrive forces, then summed over each periodic class (THEORY.md 7) before the velocity update.
        ``after_drift(u, v)`` may overwrite nodal values before the forces of t_{n+1} (coupling); periodic
        classes are re-synchronised after it."""
        dt, t = self.dt, self.t
        v = self.v.x.array
        f = self.force
        if not self._periodic_synced:
            self.sync_periodic()
        ext = self._external(t)
        for dofs, vals, _ in ext:
            f[dofs] += vals
        if self.drives:
            self._apply_drives(t, f)
        if self._periodic is not None:
            self._periodic.sum(f.reshape(-1, 2))
        v_old = v.copy() if record_energy else None
        rec = self._receivers
        v_rec_old = rec.sample(v) if rec is not None else None
        damped_old = v.reshape(-1, 2)[self.damped_nodes] if len(self.damped_nodes) else None
        if len(self._pres_old) != len(self.prescribed):
            self._pres_old = [np.empty(len(dofs)) for _, dofs, _ in self.prescribed]
        for (_, dofs, _), old in zip(self.prescribed, self._pres_old):
            np.take(v, dofs, out=old)
        ext_old = [v[dofs] for dofs, _, _ in ext]
        if self._inv_node_mass is not None:
            kernels.kick_nodal(v, f, self._inv_node_mass, dt)
        else:
            kernels.kick(v, f, self.inv_mass, dt)
        absorbed_old = absorbed_new = 0.0
        if len(self.damped_nodes):
            absorbed_old, absorbed_new = kernels.dashpot_kick(v, damped_old, f, self._kick_mass, self.damping,
                                                              self.damped_nodes, self.n_owned_damped, dt)
        work_old = work_new = 0.0
        for (bc, dofs, n_own), old in zip(self.prescribed, self._pres_old):
            w_old, w_new = kernels.prescribe_velocity(v, f, self._kick_mass, dofs, n_own, old,
                                                      float(bc.at(t + 0.5 * dt)), dt)
            work_old += 0.5 * dt * w_old
            work_new += 0.5 * dt * w_new
        for (dofs, vals, n_own), old in zip(ext, ext_old):
            work_old += 0.5 * dt * float(np.sum(vals[:n_own] * old[:n_own]))
            work_new += 0.5 * dt * float(np.sum(vals[:n_own] * v[dofs[:n_own]]))
        self._external_work += work_old
        self._absorbed += absorbed_old
        if rec is not None:
            self._record.append(t, rec.sample(self.u.x.array), 0.5 * (rec.sample(v) + v_rec_old))
        if record_energy:
            self._ledger_row(t, v_old, v)
        self._external_work += work_new
        self._absorbed += absorbed_new
        for k, d in enumerate(self.drives):
            self._drive_work += 0.5 * dt * d.speed(t) * self._drive_state[k, 0]
        kernels.drift(self.u.x.array, v, dt)
        if after_drift is not None:
            after_drift(self.u.x.array, v)
            self.sync_periodic()
        ok = self._internal_forces()
        self.t = t + dt
        self.step_count += 1
        if not ok and self._ok_local:
            self._ok_local, self._bad_step = False, self.step_count
        if self.step_count % self.check_every == 0:
            self.check_finite()

    def _apply_drives(self, t: float, f: np.ndarray) -> None:
        """Add each SpringDrive's force at t_n, F = k (x_d - u_bar^n) + c (V - ubar_dot^{n-1/2}), as w_a F to
        its nodes; drive work and dashpot dissipation split at t_n like the other loads (THEORY.md 8)."""
        u, v, dt = self.u.x.array, self.v.x.array, self.dt
        local = np.zeros((len(self.drives), 2))
        for k, ((nodes, n_own, dofs), w) in enumerate(zip(self._drive_nodes, self._drive_weights)):
            local[k] = float(np.dot(w[:n_own], u[dofs[:n_own]])), float(np.dot(w[:n_own], v[dofs[:n_own]]))
        means = np.zeros_like(local)
        self.comm.Allreduce(local, means, op=MPI.SUM)
        for k, (d, (_, _, dofs), w) in enumerate(zip(self.drives, self._drive_nodes, self._drive_weights)):
            u_bar, v_bar = means[k]
            slip = d.speed(t) - v_bar
            self._drive_damping += 0.5 * dt * self._drive_pending[k] * slip
            x_d = d.position(t)
            f_c = d.damping * slip
            force = d.stiffness * (x_d - u_bar) + f_c
            f[dofs] += w * force
            self._drive_work += 0.5 * dt * d.speed(t) * force
            self._drive_damping += 0.5 * dt * f_c * slip
            self._drive_pending[k] = f_c
            self._drive_state[k] = force, x_d, u_bar
            self._drive_history[k].append((t, force, x_d, u_bar))

    def drive_history(self, which: int | str = 0) -> dict[str, np.ndarray]:
        """History of a SpringDrive (index, or group name if unique), one row per step at t_n:
        {'t', 'force' (F on the body, N/m), 'x_d' (drive point, m), 'u_mean' (u_bar, m)}, on every rank."""
        if isinstance(which, str):
            hits = [k for k, d in enumerate(self.drives) if d.group == which]
            if len(hits) != 1:
                have = ", ".join(repr(d.group) for d in self.drives) or "none"
                raise KeyError(f"{len(hits)} SpringDrives on group {which!r} (drives on: {have}); pass the index")
            which = hits[0]
        if not 0 <= which < len(self.drives):
            raise IndexError(f"SpringDrive index {which} out of range ({len(self.drives)} drives)")
        a = np.array(self._drive_history[which], dtype=float).reshape(-1, 4)
        return {"t": a[:, 0], "force": a[:, 1], "x_d": a[:, 2], "u_mean": a[:, 3]}

    def check_finite(self) -> None:
        """Collective: raise NonFiniteStateError (after rolling back) if any rank went non-finite."""
        bad = self.comm.allreduce(self._bad_step if not self._ok_local else 2**62, MPI.MIN)
        if bad < 2**62:
            t_bad = bad * self.dt
            self._restore()
            self._ok_local, self._bad_step = True, -1
            raise NonFiniteStateError(bad, t_bad, self.step_count, self.t)
        self._checkpoint()

    def _ledger_row(self, t: float, v_old: np.ndarray, v_new: np.ndarray) -> None:
        mat, comm = self.material, self.comm
        n_dofs = 2 * self.n_owned_nodes
        local = np.array([
            kernels.kinetic_energy(v_old, v_new, self.mass, n_dofs),
            kernels.strain_energy(self.stress, self.area, mat.lam, mat.mu, self.n_owned_cells),
            float(self.plastic_work.sum()), float(self.viscous_work.sum()), self._absorbed, self._external_work])
        if self.element == "q1":
            local = np.append(local, q1.hourglass_energy(self.hourglass_force, self.kappa, self.n_owned_cells))
        glob = np.zeros_like(local)
        comm.Allreduce(local, glob, op=MPI.SUM)
        if self.drives:
            glob[5] += self._drive_work
            e = self._drive_state[:, 1] - self._drive_state[:, 2]
            spring = float(sum(0.5 * d.stiffness * e[k] ** 2 for k, d in enumerate(self.drives)))
            glob = np.append(glob, [spring, self._drive_damping])
        total = glob[0] + glob[1] + glob[2] + glob[3] + glob[4] - glob[5] + float(glob[6:].sum())
        self.ledger.rows.append((t, *glob, total))

    def run(self, t_end: float, *, energy_every: int = 10, callback=None, callback_every: int = 0,
            progress: bool = False) -> None:
        """Advance to ``t_end``; energy row every ``energy_every`` steps; ``callback(self)`` hook."""
        n_steps = int(math.ceil((t_end - self.t) / self.dt - 1e-9))
        bar = ProgressBar(n_steps, enabled=progress and self.comm.rank == 0)
        for k in range(n_steps):
            self.step(record_energy=energy_every > 0 and self.step_count % energy_every == 0)
            if callback is not None and callback_every and self.step_count % callback_every == 0:
                callback(self)
            bar.update(k + 1)
        self.check_finite()
        bar.close()

    # diagnostics ---------------------------------------------------------------------------
    def max_frequency(self, iterations: int = 200, seed: int = 0) -> float:
        """Largest omega of M^{-1} K by power iteration (elastic), for the true stability limit 2/omega."""
        rng = np.random.default_rng(seed + self.comm.rank)
        x = compat.dolfinx.fem.Function(self.V)
        x.x.array[:] = rng.standard_normal(x.x.array.size)
        compat.scatter_forward(x.x)
        if self._periodic is not None:
            self._periodic.sync(x.x.array.reshape(-1, 2))
        stress = np.zeros_like(self._stress)
        hg_state = self.hourglass_force.copy()
        lam_max = 0.0
        g = compat.dolfinx.fem.Function(self.V)
        for _ in range(iterations):
            self._elastic_forces(x.x.array, stress, g.x.array)
            compat.scatter_add(g.x)
            self.periodic_sum(g.x.array.reshape(-1, 2))
            y = -g.x.array * self.inv_mass
            n = 2 * self.n_owned_nodes
            num = self.comm.allreduce(float(np.dot(x.x.array[:n], (y * self.mass)[:n])), MPI.SUM)
            den = self.comm.allreduce(float(np.dot(x.x.array[:n], (x.x.array * self.mass)[:n])), MPI.SUM)
            lam_max = num / den
            norm = math.sqrt(self.comm.allreduce(float(np.dot(y[:n], y[:n])), MPI.SUM))
            x.x.array[:] = y / norm
        self.hourglass_force[:] = hg_state
        return math.sqrt(lam_max)


class ProgressBar:
    """Minimal text progress bar on stderr (rank 0)."""

    def __init__(self, total: int, enabled: bool):
        import sys
        self.total, self.enabled, self.stream, self.last = max(total, 1), enabled, sys.stderr, -1
        self.tty = self.stream.isatty()

    def update(self, k: int) -> None:
        if not self.enabled:
            return
        pct = min(int(100 * k / self.total), 100)
        step = 1 if self.tty else 10
        if pct // step != self.last:
            self.last = pct // step
            bar = "#" * (pct // 4)
            end = "" if self.tty else "\n"
            self.stream.write(f"\r[{bar:<25s}] {pct:3d}% step {k}/{self.total}{end}")
            self.stream.flush()

    def close(self) -> None:
        if self.enabled and self.tty:
            self.stream.write("\n")
            self.stream.flush()
