"""The MCA on several MPI ranks by domain decomposition (THEORY.md T-mpi).

Each rank owns the automata of its RCB box (``discrete.domain.rcb``) and keeps ghost copies of
the other ends of its pairs. It holds every pair with an owned end; a pair across a subdomain
boundary is held and computed on both ranks from bitwise-identical inputs, so the two copies stay
identical; the copy on the rank owning the lower global id (the pair's end i) is the canonical one.
Local automata are kept in increasing global id and local pairs in increasing global key, so that
every owned automaton accumulates its pair terms (theta, force, torque, Love-Weber sums, weights)
in the serial order: the trajectory is bitwise that of ``Simulation`` for any rank count. The
kernels run once over all local pairs; their ledger increments from the non-canonical copies are
removed by a second run over a compact copy of those pairs into a scratch ledger.

Exchanges per step (forward, owner -> ghosts, ``domain.refresh``):
  1. before the dashpot booking: x, v, omg, rot, stress intensity, mean stress;
  2. after the kinematics: theta; when some rank switched pairs, also coverage between the two
     ``refresh_weights`` passes, then vol, coverage, finv and the pair weights ci/cj of the ghost's
     side (``_PairPlan``) after the refresh;
  3. with plastic or degrading materials, after the trial pass and the owned automata's return:
     return factor, mean stress, stress intensity, damage.
Plus three scalar Allreduce (Verlet check, switch count, non-finite check), and per rigid surface
and drive one allgather of exact partial sums (``discrete.exact``). At a contact rebuild
automata outside their box migrate with all their arrays, pairs go to the new owners of their ends,
the halo within ``d_max + skin`` of every box is sent to its rank and the Verlet list is rebuilt
locally (``contacts.candidate_pairs``, ``state.merge_pairs``).
"""
from __future__ import annotations

import math
import time as _time
from dataclasses import dataclass, fields
from types import SimpleNamespace
from typing import Sequence

import numpy as np

from . import domain as D
from . import forces as K
from . import materials as M
from .contacts import candidate_pairs
from .dashpots import dashpot_power
from .drives import ForceDrive, SpringDrive, VelocityDrive
from .exact import partials, total
from .friction import ContactLaw, assign_interface_laws
from .integrate import COUPLED, FIXED, FORCE, VELOCITY, stiffness_rows, wall_forces
from .packing import Packing
from .engine import Engine, check_engine_options, clip_surface_cells, time_function
from .simulation import FABRIC_TOL, add_interaction_energies, scratch_array
from .plasticity import return_centres
from .records import Adjacency, automaton_arrays, force_sums, pair_arrays
from .rigid import RigidSurface
from .state import Automata, Pairs, adjacency, build, check_packing, merge_pairs

AUT_FIELDS = tuple(f.name for f in fields(Automata))
PAIR_FIELDS = tuple(f.name for f in fields(Pairs))
SUPPORTED_INTERACTIONS = (RigidSurface, ForceDrive, SpringDrive, VelocityDrive)
VIEW_FIELDS = ("x", "v", "mass", "area", "size", "body", "flag")
"""Automaton arrays of :meth:`DistributedSimulation.output_view`."""


class GatheredAutomata(SimpleNamespace):
    """Automaton arrays of all ranks in global order (an output gather)."""

    def __len__(self) -> int:
        return len(self.x)


@dataclass
class GatheredModel:
    """:meth:`DistributedSimulation.output_view`: the model in the serial engine's layout."""

    aut: GatheredAutomata
    pairs: SimpleNamespace
    groups: dict
    packing: Packing
    period_x: float
    time: float
    period_rate: float
    interactions: list
SETUP_RINGS = 6
"""Width of the set-up region around a rank's box, in neighbour spacings: enough for the cell
clipping, many-body weights and stable-step rows of the owned automata to equal the serial ones."""


def _member(ref: np.ndarray, values: np.ndarray) -> np.ndarray:
    """``values`` found in the sorted array ``ref``."""
    if len(ref) == 0:
        return np.zeros(len(values), bool)
    pos = np.minimum(np.searchsorted(ref, values), len(ref) - 1)
    return ref[pos] == values


def _bbox_distance(x: np.ndarray, box: np.ndarray) -> np.ndarray:
    """Distance of points (n, 2) to the box ``(x_lo, x_hi, y_lo, y_hi)`` (0 inside; inf for an
    empty box ``lo > hi``)."""
    if box[0] > box[1]:
        return np.full(len(x), math.inf)
    dx = np.maximum(np.maximum(box[0] - x[:, 0], x[:, 0] - box[1]), 0.0)
    dy = np.maximum(np.maximum(box[2] - x[:, 1], x[:, 1] - box[3]), 0.0)
    return np.hypot(dx, dy)


def _periodic_distance(x: np.ndarray, box: np.ndarray, period: float) -> np.ndarray:
    """``_bbox_distance`` to the nearest periodic image of the box along x (``period`` 0: none)."""
    if period <= 0.0:
        return _bbox_distance(x, box)
    shifted = [x + np.array([s * period, 0.0]) for s in (-1.0, 0.0, 1.0)]
    return np.minimum.reduce([_bbox_distance(xs, box) for xs in shifted])


def _bbox(x: np.ndarray) -> np.ndarray:
    if len(x) == 0:
        return np.array([math.inf, -math.inf, math.inf, -math.inf])
    return np.array([x[:, 0].min(), x[:, 0].max(), x[:, 1].min(), x[:, 1].max()])


def _take_pairs(p: Pairs, idx) -> Pairs:
    return Pairs(**{name: np.ascontiguousarray(getattr(p, name)[idx]) for name in PAIR_FIELDS})


def _take_aut(a: Automata, idx) -> Automata:
    return Automata(**{name: np.ascontiguousarray(getattr(a, name)[idx]) for name in AUT_FIELDS})


class _PairPlan:
    """Cross-boundary pairs per neighbour, in global key order on both sides: this rank sends the
    weight of its own end (ci if it owns end i, else cj) and receives the other end's."""

    def __init__(self, comm, owned, ghost_owner_local, pi, pj, key):
        cross = np.flatnonzero(owned[pi] != owned[pj])
        mine_i = owned[pi[cross]]
        ghost = np.where(mine_i, pj[cross], pi[cross])
        q = ghost_owner_local[ghost]
        self.neighbours, self.rows, self.mine_i = [], [], []
        for r in np.unique(q):
            sel = np.flatnonzero(q == r)
            sel = sel[np.argsort(key[cross[sel]], kind="stable")]
            self.neighbours.append(int(r))
            self.rows.append(cross[sel])
            self.mine_i.append(mine_i[sel])

    def exchange(self, comm, p: Pairs):
        send = [np.ascontiguousarray(np.where(mi, p.ci[rows], p.cj[rows])) for rows, mi in zip(self.rows, self.mine_i)]
        recv = [np.empty(len(rows)) for rows in self.rows]
        D.exchange_blocks(comm, self.neighbours, send, recv, tag=21)
        for rows, mi, buf in zip(self.rows, self.mine_i, recv):
            p.cj[rows[mi]] = buf[mi]
            p.ci[rows[~mi]] = buf[~mi]


class DistributedSimulation(Engine):
    """The MCA of ``discrete.Simulation`` on the ranks of ``comm`` (THEORY.md T-mpi).

    Same physics and keyword arguments as :class:`discrete.simulation.Simulation`; automaton sets
    (``fix``, ``prescribe_velocity``, ``apply_force``, ``set_velocity``, ``set_coupled``) are given
    by global automaton index (the packing's order). Supported: elastic, plastic and degrading
    automata, linked / unlinked pairs with any break criterion and adhesion, unlinked contact with
    friction, pair dashpots, mass damping, walls, fixed / prescribed-velocity / prescribed-force
    sets, coupled automata (per rank: ``coupled_indices``, ``set_coupled_state``, ``coupled_force``),
    the break log, a periodic x (constant period; partition and halo in the wrapped coordinate),
    interface laws between bodies (``set_contact_law``, not ``bodies.set_contact_law``), named groups
    (``bodies.define_group``, global indices), rigid surfaces (``discrete.rigid``) and drives
    (``discrete.drives``: force, spring and velocity drives on a body, group, automata set or
    surface) by ``add_interaction``, wear and interface monitors (``discrete.wear``,
    ``discrete.contact_output``, through the collective ``output_view`` and ``RigidSurface.contacts``). An interaction acts on the owned automata; its sums over automata (surface
    resultant and contact energy, drive mass, momentum, reaction, work) are correctly rounded over
    all ranks (``exact_sum``), so the run stays bitwise the serial one and the interaction's
    attributes (motion, forces, histories) are equal on every rank; its per-contact arrays
    (``cand``, ``fn``, ...) hold the rank's owned candidates. Not supported (NotImplementedError):
    a changing period (``set_period_x``), interactions of other types, walls or rigid surfaces added
    after a contact rebuild. Checkpoints: ``state`` / ``load_state`` (any rank count on reload; the
    serial layout by :func:`serial_state`, interactions included). ``allow_disconnected`` is
    accepted but the packing's connectivity is not checked (that needs a global connected-components
    pass).

    ``rebalance``: at a contact rebuild the RCB is redone from the current centres when the
    imbalance (max/mean - 1 of the owned counts) exceeds it (``None``: the boxes are kept).
    ``partition``: boxes given by the caller, kept for the whole run. ``pinned``: ``(indices,
    ranks)``, automata owned by the given ranks wherever they are (those on FE interface nodes, by
    the node's owner); they never migrate. ``energy``, ``gather``, ``gather_pairs``, ``pair_counts``,
    ``break_log``, ``imbalance``, ``step``, ``rebuild_contacts``, ``add_interaction``,
    ``output_view``, ``reduce``, ``exact_sum`` and ``gather_sorted`` are collective.
    """

    def __init__(self, packing: Packing, materials: Sequence[M.Material], comm=None, *, dt: float | None = None,
                 cfl: float = 0.9, mean_stress: str = "corrected", mass_damping: float = 0.0,
                 skin: float = 0.3, bond_tolerance: float = 0.02, overlap_tolerance: float = 0.02,
                 allow_disconnected: bool = False, surface_cells: str = "clipped", rebalance: float | None = 0.2,
                 partition: D.Partition | None = None, pinned=None):
        if rebalance is not None and not (math.isfinite(rebalance) and rebalance > 0.0):
            raise ValueError(f"rebalance = {rebalance!r} must be a positive imbalance threshold (max/mean - 1) or None")
        self.rebalance = rebalance
        self.repartitions = 0
        self._buffers: dict[str, np.ndarray] = {}
        check_engine_options(surface_cells, mean_stress, skin, mass_damping)
        self.comm = D.world() if comm is None else comm
        self.rank, self.size = self.comm.rank, self.comm.size
        self.materials = list(materials)
        self.table = M.material_table(self.materials)
        check_packing(packing, len(self.table))
        self.needs_return = bool(np.any(self.table[:, M.RESP] > 0))
        self.packing = packing
        self.n_total = len(packing)
        self.period_x = float(packing.period_x)
        self._x_origin = float(packing.centres[:, 0].min())
        self.period_rate = 0.0
        self.width_factor = packing.width_factor
        self.corrected = mean_stress == "corrected"
        self.mean_stress_mode = mean_stress
        self.surface_cells = surface_cells
        self.mass_damping = float(mass_damping)
        self.interface_laws: dict = {}
        self.interactions: list = []
        self.groups: dict = {}
        self.extra_wall_stiffness = 0.0
        self.layout = 0
        d = packing.sizes
        self.skin_abs = skin * float(d.min())
        self.halo = float(d.max()) + self.skin_abs
        self.needs_stress = bool(np.any(self.table[:, M.CRIT] >= K.CRIT_INTENSITY))
        self.time = 0.0
        self.step_count = 0
        self.rebuilds = 0
        self.migrated = 0
        self.ledger = np.zeros(K.N_LEDGER)
        self._scratch_ledger = np.zeros(K.N_LEDGER)
        self.ke = np.zeros(2)
        self.walls = np.zeros((0, 6))
        self.energy_vol = 0.0
        self.energy_wall = 0.0
        self._velocity_sets: list = []
        self._force_sets: list = []
        self._dashpot_pending = 0
        self._dashpot_dt = 0.0
        self._break_log = None
        self.timing = {"forces": 0.0, "contact_search": 0.0, "integration": 0.0, "exchange": 0.0,
                       "forces_cpu": 0.0}
        self._dt_auto = dt is None
        self._cfl = cfl

        if partition is None:
            chunk = np.array_split(np.arange(self.n_total), self.size)[self.rank]
            self.partition = D.rcb(self._wrapped(packing.centres[chunk]), self.comm)
        else:
            if partition.n_parts != self.size:
                raise ValueError(f"partition has {partition.n_parts} boxes for {self.size} ranks")
            self.partition = partition
            self.rebalance = None
        owner = self.partition.locate(self._wrapped(packing.centres))
        self._pin_gid, self._pin_rank = np.zeros(0, np.int64), np.zeros(0, np.int64)
        if pinned is not None:
            g, r = (np.asarray(v, np.int64).ravel() for v in pinned)
            if len(g) != len(r) or (len(g) and (g.min() < 0 or g.max() >= self.n_total)):
                raise ValueError(f"pinned: give (automaton indices in 0..{self.n_total - 1}, ranks) of equal length")
            if len(r) and (r.min() < 0 or r.max() >= self.size):
                raise ValueError(f"pinned: ranks must be in 0..{self.size - 1}")
            order = np.argsort(g, kind="stable")
            self._pin_gid, self._pin_rank = g[order], r[order]
            owner[self._pin_gid] = self._pin_rank
        self._setup(packing, owner, bond_tolerance, overlap_tolerance, skin)
        self.dt_stable = self._stable_step()
        if dt is None:
            dt = cfl * self.dt_stable
        self.dt = self._check_dt(dt)

    # ---------------------------------------------------------------- set-up
    def _setup(self, packing, owner, bond_tolerance, overlap_tolerance, skin):
        """Build the owned automata and a set-up region of ``SETUP_RINGS`` neighbour spacings around
        the box with ``state.build`` (as the serial engine does on the whole packing), clip cells and
        compute the many-body weights there, then keep the owned automata, their pairs and the
        pairs' other ends (ghosts)."""
        d = packing.sizes
        dmax = float(d.max())
        spacing = dmax * (1.0 + bond_tolerance) + max(self.skin_abs, bond_tolerance * dmax)
        xw = self._wrapped(packing.centres)
        region = _periodic_distance(xw, _bbox(xw[owner == self.rank]), self.period_x) <= SETUP_RINGS * spacing
        region[int(np.argmin(d))] = True   # the same dmin, dmax (hence build's Verlet skin) as the serial build
        region[int(np.argmax(d))] = True
        gid = np.flatnonzero(region).astype(np.int64)
        aut, pairs, _, _ = build(packing.select(region), self.materials, bond_tolerance, overlap_tolerance,
                                 True, skin)
        self.aut, self.pairs, self.gid = aut, pairs, gid
        if self.surface_cells == "clipped":
            clip_surface_cells(aut, pairs, self.period_x)
        assign_interface_laws(self)
        self.adj_start, self.adj_pairs = adjacency(pairs.pi, pairs.pj, len(aut))
        self._geometry()
        everyone = np.arange(len(aut), dtype=np.int64)
        self._refresh_pass(everyone)
        self._refresh_pass(everyone)
        aut.lam_eff[:] = self.table[aut.material, M.LAM]
        if not self.corrected:
            d_mb = self.table[aut.material, M.LAM] / (self.table[aut.material, M.LAM] + aut.gmod)
            aut.lam_eff *= (1.0 - d_mb) / (1.0 - d_mb * aut.coverage)
        K.areal_strain(everyone, Adjacency(self.adj_start, self.adj_pairs), pair_arrays(pairs), aut.theta)
        owned = owner[gid] == self.rank
        self._rows_setup = self._owned_rows(owned)
        keep_p = owned[pairs.pi] | owned[pairs.pj]
        keep_a = owned.copy()
        keep_a[pairs.pi[keep_p]] = True
        keep_a[pairs.pj[keep_p]] = True
        self._install(_take_aut(aut, keep_a), _take_pairs(pairs, keep_p), gid[keep_a], owned[keep_a],
                      owner[gid[keep_a]], remap=np.cumsum(keep_a) - 1)
        self._refresh_ghosts_all()

    def _owned_rows(self, owned):
        """Stiffness rows (without walls) and dashpot rows of the owned automata (THEORY.md T11)."""
        p, a = self.pairs, self.aut
        arm_i = np.maximum(p.qi, 0.5 * a.size[p.pi])
        arm_j = np.maximum(p.qj, 0.5 * a.size[p.pj])
        rows = stiffness_rows(a.mass, a.inertia, p.pi, p.pj, p.kn, p.kt, p.kc, p.linked, p.ci, p.cj, p.nx, p.ny,
                              a.lam_eff, a.vol, arm_i, arm_j, self.adj_start, self.adj_pairs)
        eta = np.maximum(p.eta1, p.zeta1) * p.S
        c_row = np.zeros(len(a))
        np.add.at(c_row, p.pi, 2.0 * eta * (1.0 / a.mass[p.pi] + 1.0 / a.mass[p.pj]))
        np.add.at(c_row, p.pj, 2.0 * eta * (1.0 / a.mass[p.pi] + 1.0 / a.mass[p.pj]))
        return rows[owned], c_row[owned], a.mass[owned]

    def _stable_step(self) -> float:
        """The serial ``Simulation.stable_time_step`` from the set-up rows: maxima over owned
        automata, then over the ranks."""
        rows, c_row, mass = self._rows_setup
        wall_k = (float(self.walls[:, 4].sum()) if len(self.walls) else 0.0) + self.extra_wall_stiffness
        w2 = D.allmax(self.comm, float((rows + wall_k / mass).max()) if len(rows) else 0.0)
        cmax = D.allmax(self.comm, float(c_row.max()) if len(c_row) else 0.0)
        omega = math.sqrt(w2)
        xi = 0.5 * (cmax + self.mass_damping) / omega
        return 2.0 / omega * (math.sqrt(1.0 + xi * xi) - xi)

    def _install(self, aut: Automata, pairs: Pairs, gid, owned, ghost_owner, remap):
        """Make ``aut`` (rows in increasing global id ``gid``) and ``pairs`` (indices before
        ``remap``) the local state: pairs ordered [canonical | other], adjacency, plans."""
        pairs.pi = remap[pairs.pi].astype(np.int32)
        pairs.pj = remap[pairs.pj].astype(np.int32)
        key = gid[pairs.pi] * self.n_total + gid[pairs.pj]
        self.pairs = _take_pairs(pairs, np.argsort(key, kind="stable"))
        self.aut = aut
        self.gid = np.asarray(gid, np.int64)
        self.owned = np.asarray(owned, bool)
        self.own_rows = np.flatnonzero(self.owned)
        self.ghost_owner = np.where(self.owned, self.rank, ghost_owner).astype(np.int64)
        self.layout += 1
        p = self.pairs
        self.canonical = self.owned[p.pi]
        self.n_canonical = int(self.canonical.sum())
        self._noncanon = np.flatnonzero(~self.canonical)
        self.adj_start, self.adj_pairs = adjacency(p.pi, p.pj, len(aut))
        ghosts = np.flatnonzero(~self.owned)
        self.plan = D.ghost_plan(self.comm, self.gid, ghosts, self.ghost_owner[ghosts])
        self.pair_plan = _PairPlan(self.comm, self.owned, self.ghost_owner, p.pi, p.pj,
                                   self.gid[p.pi] * self.n_total + self.gid[p.pj])
        self._events = np.zeros(max(len(p), 1), np.int64)
        self._events_o = np.zeros(max(len(self._noncanon), 1), np.int64)
        self._theta_o = np.zeros(len(aut))
        self._f_o = np.zeros_like(aut.force)
        self._trq_o = np.zeros_like(aut.torque)
        self._tsum_o = np.zeros((len(aut), 4))
        self._dash_o = np.zeros((len(aut), 3))
        self._dashpot = np.zeros((len(aut), 3))
        self._damping = K.damping_kind(p.eta1, p.eta2, p.zeta1, p.zeta2)
        self._has_dashpots = self._damping > 0
        self._x_build = aut.x.copy()
        self._flag_step = np.where(self.owned, aut.flag, COUPLED).astype(aut.flag.dtype)
        self._schedule = self._global_schedule()
        self._map_sets()

    def _global_schedule(self) -> K.PairSchedule:
        """The serial engine's region schedule (``forces.pair_blocks`` of the global pair list,
        T-threads) restricted to the local pairs: the separator width from the reach quantile of
        the canonical pairs of all ranks, the regions in global ids. The pair kernels then add
        every automaton's terms in the serial engine's order (T-mpi)."""
        p, gid = self.pairs, self.gid
        gi, gj = gid[p.pi], gid[p.pj]
        n_pairs = D.allsum_int(self.comm, self.n_canonical)
        reach = (gj - gi)[self.canonical]
        if n_pairs:
            q = int(K.FAR_SHARE_QUANTILE * (n_pairs - 1))
            w = D.global_order_statistic(self.comm, reach, q) + 1
        else:
            w = 1
        return K.PairSchedule(*K.blocks_of_regions(gi, gj, K.region_starts(w, self.n_total)))

    def _refresh_ghosts_all(self):
        a = self.aut
        D.refresh(self.comm, self.plan, [a.x, a.u, a.v, a.omg, a.rot, a.stress_intensity, a.mean_stress, a.theta,
                                         a.vol, a.coverage, a.finv, a.lam_eff, a.damage, a.mass, a.inertia,
                                         a.area])
        self.pair_plan.exchange(self.comm, self.pairs)

    def _wrapped(self, x: np.ndarray) -> np.ndarray:
        """Positions with x brought into the period [x_origin, x_origin + period) (partition space)."""
        if self.period_x <= 0.0:
            return x
        out = np.array(x, dtype=np.float64)
        out[:, 0] = self._x_origin + np.mod(out[:, 0] - self._x_origin, self.period_x)
        return out

    def _refresh_pass(self, automata: np.ndarray):
        p, a = self.pairs, self.aut
        K.refresh_weights(automata, self.adj_start, self.adj_pairs, p.pi, p.pj, p.linked, p.r0, p.S, p.wi,
                          p.nx, p.ny, p.h, a.area, FABRIC_TOL, self.corrected, p.ci, p.cj, a.vol, a.finv,
                          a.coverage)

    # ---------------------------------------------------------------- sets and walls
    def _global_indices(self, indices, what: str) -> np.ndarray:
        idx = np.asarray(indices)
        if idx.dtype == bool:
            idx = np.flatnonzero(idx)
        idx = np.unique(idx.astype(np.int64).ravel())
        if len(idx) == 0:
            raise ValueError(f"{what}: the automaton set is empty (it names no automata)")
        if idx.min() < 0 or idx.max() >= self.n_total:
            raise ValueError(f"{what}: automaton index out of range 0..{self.n_total - 1}")
        return idx

    def _local(self, gset: np.ndarray, owned_only: bool = False) -> np.ndarray:
        rows = np.flatnonzero(np.isin(self.gid, gset))
        return rows[self.owned[rows]] if owned_only else rows

    def _map_sets(self):
        self._vsets_local = [(self._local(g, True), comps) for g, comps in self._velocity_sets]
        self._fsets_local = [(self._local(g, True), comps, share) for g, comps, share in self._force_sets]

    def _flags_changed(self):
        self._flag_step = np.where(self.owned, self.aut.flag, COUPLED).astype(self.aut.flag.dtype)

    def fix(self, indices):
        """Fixed automata (global indices): zero velocity and angular velocity."""
        rows = self._local(self._global_indices(indices, "fix"))
        a = self.aut
        a.cons[rows] = 1
        a.vpres[rows] = 0.0
        a.v[rows] = 0.0
        a.omg[rows] = 0.0
        a.flag[rows] = FIXED
        self._flags_changed()

    def set_velocity(self, indices, v=None, omega=None):
        """Set the velocity (2,) or (k, 2) and / or angular velocity of a global automaton set
        (initial conditions; ``Simulation`` users write ``sim.aut.v[idx]``)."""
        g = self._global_indices(indices, "set_velocity")
        rows = self._local(g)
        pos = np.searchsorted(g, self.gid[rows])
        if v is not None:
            v = np.broadcast_to(np.asarray(v, np.float64), (len(g), 2))
            self.aut.v[rows] = v[pos]
        if omega is not None:
            self.aut.omg[rows] = np.broadcast_to(np.asarray(omega, np.float64), (len(g),))[pos]

    def prescribe_velocity(self, indices, vx=None, vy=None, omega=None):
        """Prescribed velocity components (floats or functions of time) of a global automaton set."""
        g = self._global_indices(indices, "prescribe_velocity")
        comps = [(c, time_function(val)) for c, val in enumerate((vx, vy, omega)) if val is not None]
        if not comps:
            raise ValueError("prescribe_velocity: give at least one of vx, vy, omega")
        rows = self._local(g)
        for c, fn in comps:
            self.aut.cons[rows, c] = 1
            self.aut.vpres[rows, c] = fn(0.5 * self.dt)
        self.aut.flag[rows] = VELOCITY
        self._velocity_sets.append((g, comps))
        self._map_sets()
        self._flags_changed()

    def apply_force(self, indices, fx=None, fy=None, total: bool = True):
        """Prescribed external force (N/m) on a global automaton set, shared equally with ``total``."""
        g = self._global_indices(indices, "apply_force")
        comps = [(c, time_function(val)) for c, val in enumerate((fx, fy)) if val is not None]
        if not comps:
            raise ValueError("apply_force: give fx and/or fy")
        rows = self._local(g)
        self.aut.flag[rows] = np.where(self.aut.flag[rows] == 0, FORCE, self.aut.flag[rows])
        self._force_sets.append((g, comps, 1.0 / len(g) if total else 1.0))
        self._map_sets()
        self._flags_changed()

    def add_wall(self, point, normal, stiffness: float, damping: float = 0.0):
        """Half-plane wall as ``Simulation.add_wall``; only before the first contact rebuild (the
        stable step is taken from the set-up rows)."""
        if self.rebuilds:
            raise NotImplementedError("DistributedSimulation.add_wall after a contact rebuild is not supported yet")
        nrm = np.asarray(normal, dtype=np.float64)
        if not (np.all(np.isfinite(nrm)) and np.hypot(*nrm) > 0):
            raise ValueError(f"wall normal {normal!r} must be a non-zero vector")
        if not (stiffness > 0 and math.isfinite(stiffness)) or damping < 0:
            raise ValueError("wall stiffness must be > 0 and damping >= 0")
        nrm = nrm / np.hypot(*nrm)
        self.walls = np.vstack([self.walls, [[point[0], point[1], nrm[0], nrm[1], stiffness, damping]]])
        self.stiffness_changed()

    def stiffness_changed(self):
        """Collective: recompute the stable step after a stiffness was added (walls, rigid surfaces,
        ``extra_wall_stiffness``) as ``Simulation.stiffness_changed``; only before the first contact
        rebuild (the step is taken from the set-up rows)."""
        if self.rebuilds:
            raise NotImplementedError("DistributedSimulation: adding a wall or rigid-surface stiffness after a "
                                      "contact rebuild is not supported yet")
        self.dt_stable = self._stable_step()
        if self._dt_auto:
            self.dt = self._cfl * self.dt_stable
        self._check_dt(self.dt)

    def set_contact_law(self, law: ContactLaw, bodies: tuple[int, int] | None = None):
        """``discrete.bodies.set_contact_law`` with the bodies checked against the whole packing
        (collective; that function checks the local automata only)."""
        if not isinstance(law, ContactLaw):
            raise ValueError(f"set_contact_law: law is {type(law).__name__}, expected discrete.friction.ContactLaw")
        ids = sorted(int(b) for b in np.unique(self.packing.body))
        if bodies is None:
            key = (None, None)
        else:
            a, b = (int(x) for x in bodies)
            for x in (a, b):
                if x not in ids:
                    raise ValueError(f"set_contact_law: body {x!r} does not exist; the bodies are {ids}")
            if a == b:
                raise ValueError(f"set_contact_law: an interface joins two different bodies, got ({a}, {b})")
            key = (min(a, b), max(a, b))
        self.interface_laws[key] = law
        self._collective(lambda: assign_interface_laws(self), "set_contact_law")

    def add_interaction(self, item):
        """Collective: add a rigid surface (``discrete.rigid``) or a drive (``discrete.drives``), as
        ``Simulation.add_interaction``, built alike on every rank. Each rank computes the contacts and
        drive forces of the automata it owns; the surface's resultant and the drives' sums over their
        automata are correctly rounded over all ranks (``exact_sum``), so the surface motion and the
        drive quantities are equal on every rank and to the serial run (THEORY.md T-mpi,
        interactions). NotImplementedError for other types."""
        if not isinstance(item, SUPPORTED_INTERACTIONS):
            raise NotImplementedError(f"DistributedSimulation: interactions of type {type(item).__name__} are not "
                                      f"supported (supported: "
                                      f"{', '.join(t.__name__ for t in SUPPORTED_INTERACTIONS)})")
        item.attach(self)
        self.interactions.append(item)
        self.interactions.sort(key=lambda it: it.order)
        return item

    # ---------------------------------------------------------------- rank hooks of the interactions
    def _indices(self, indices, what: str) -> np.ndarray:
        """Global automaton indices, checked (the name ``discrete.bodies`` uses on either engine)."""
        return self._global_indices(indices, what)

    def global_ids(self, rows) -> np.ndarray:
        """Global automaton indices of local rows."""
        return self.gid[np.asarray(rows, dtype=np.int64)]

    def _global_max(self, value):
        return D.allmax(self.comm, value)

    def _step_sets(self) -> tuple[list, list]:
        return self._vsets_local, self._fsets_local

    def _step_flags(self) -> np.ndarray:
        return self._flag_step

    def _canonical(self, ev: np.ndarray) -> np.ndarray:
        return self.canonical[ev]

    def owned_rows(self, indices) -> tuple[np.ndarray, np.ndarray]:
        """``(mask, rows)``: which of the global automaton indices this rank owns and their local rows
        (meaningful where the mask is set)."""
        g = np.asarray(indices, dtype=np.int64).ravel()
        if len(self.gid) == 0:
            return np.zeros(len(g), bool), np.zeros(len(g), np.int64)
        rows = np.minimum(np.searchsorted(self.gid, g), len(self.gid) - 1)
        return (self.gid[rows] == g) & self.owned[rows], rows.astype(np.int64)

    def reduce(self, values, op: str = "sum") -> np.ndarray:
        """Collective: sum (``op="sum"``, added in rank order) or maximum (``"max"``) of per-rank
        values over the ranks, the same on every rank."""
        if op == "sum":
            return D.sum_in_rank_order(self.comm, values)
        if op == "max":
            return np.max(np.stack(self.comm.allgather(np.asarray(values, dtype=np.float64))), axis=0)
        raise ValueError(f"reduce: op = {op!r} must be 'sum' or 'max'")

    def exact_sum(self, values) -> np.ndarray:
        """Collective: correctly rounded sum over the rows of ``values`` ((m,) or (m, k)) of all ranks
        (``discrete.exact``: the ranks' exact expansions gathered and rounded once), bitwise that of
        ``Simulation.exact_sum`` over all rows; shape ``values.shape[1:]``."""
        return total(self.comm.allgather(partials(values))).reshape(np.shape(values)[1:])

    def output_view(self, aut_fields: Sequence[str] = VIEW_FIELDS,
                    pair_fields: Sequence[str] = ("linked",)) -> "GatheredModel":
        """Collective output gather: the automaton arrays ``aut_fields`` and the canonical pairs (ends
        ``pi``, ``pj`` and ``pair_fields``) of all ranks in the serial engine's layout on every rank,
        with ``groups``, ``packing``, ``period_x``, ``period_rate``, ``interactions`` and ``time``:
        what the outputs (``discrete.wear``, ``discrete.contact_output``) read. O(n) memory and
        traffic per call: for records, not for every step."""
        g = self.gather(tuple(aut_fields), root=None)
        gp = self.gather_pairs(tuple(pair_fields), root=None)
        pairs = SimpleNamespace(pi=gp["i"], pj=gp["j"], **{k: gp[k] for k in pair_fields})
        return GatheredModel(GatheredAutomata(**g), pairs, self.groups, self.packing, self.period_x, self.time,
                             self.period_rate, self.interactions)

    def gather_sorted(self, keys, *arrays) -> tuple[np.ndarray, ...]:
        """Collective: the rows of all ranks sorted by ``keys`` (global automaton indices, each on one
        rank), ``(keys, *arrays)`` on every rank (small sets: a surface's contact candidates)."""
        parts = self.comm.allgather((np.asarray(keys, dtype=np.int64), [np.asarray(a) for a in arrays]))
        k = np.concatenate([q[0] for q in parts])
        order = np.argsort(k, kind="stable")
        return (k[order], *(np.concatenate([q[1][m] for q in parts])[order] for m in range(len(arrays))))

    def set_coupled(self, indices):
        """Mark automata (global indices) as coupled: not integrated, positions and velocities set
        from outside (``set_coupled_state``), MCA forces read back (``coupled_force``). An FE coupling
        also pins them to the rank owning their interface node (``pinned``)."""
        g = self._global_indices(indices, "set_coupled")
        self.aut.flag[self._local(g)] = COUPLED
        self._flags_changed()

    def coupled_indices(self) -> np.ndarray:
        """Global indices of the coupled automata owned by this rank (increasing)."""
        return self.gid[self.own_rows[self.aut.flag[self.own_rows] == COUPLED]]

    def _owned_rows_of(self, indices, what: str) -> np.ndarray:
        g = np.asarray(indices, np.int64).ravel()
        rows = np.minimum(np.searchsorted(self.gid, g), max(len(self.gid) - 1, 0))
        ok = (self.gid[rows] == g) & self.owned[rows] if len(self.gid) else np.zeros(len(g), bool)
        if not np.all(ok):
            raise ValueError(f"{what}: automaton {int(g[~ok][0])} is not owned by rank {self.rank}")
        return rows

    def set_displacement(self, indices, u):
        """Displacements ``u`` (k, 2) of the automata with the global ``indices`` (every rank passes the
        same arrays; each sets its owned and ghost copies): positions ``x_ref + u`` (THEORY.md T17), as
        ``Simulation.set_displacement``. Call ``rebuild_contacts`` (collective) after moving automata far."""
        g = np.asarray(indices)
        g = np.flatnonzero(g) if g.dtype == bool else g.astype(np.int64).ravel()
        self._global_indices(g, "set_displacement")
        u = np.broadcast_to(np.asarray(u, dtype=np.float64), (len(g), 2))
        a = self.aut
        if len(self.gid):
            rows = np.minimum(np.searchsorted(self.gid, g), len(self.gid) - 1)
            here = self.gid[rows] == g
            rows = rows[here]
            a.u[rows] = u[here]
            a.x[rows] = a.x_ref[rows] + a.u[rows]

    def set_coupled_state(self, x=None, v=None, indices=None, u=None):
        """Positions ``x`` or displacements ``u`` (the more precise form, THEORY.md T17) and / or
        velocities (k, 2) of owned coupled automata (global ``indices``, default
        ``coupled_indices()``); ghosts receive them at the next force computation."""
        g = self.coupled_indices() if indices is None else indices
        rows = self._owned_rows_of(g, "set_coupled_state")
        a = self.aut
        if x is not None and u is not None:
            raise ValueError("set_coupled_state: give positions x or displacements u, not both")
        if u is not None:
            a.u[rows] = u
            a.x[rows] = a.x_ref[rows] + a.u[rows]
        if x is not None:
            a.x[rows] = x
            a.u[rows] = a.x[rows] - a.x_ref[rows]
        if v is not None:
            a.v[rows] = v

    def coupled_force(self, indices=None) -> tuple[np.ndarray, np.ndarray]:
        """MCA force (k, 2) and torque (k,) of the last force computation on owned automata (global
        ``indices``, default ``coupled_indices()``)."""
        g = self.coupled_indices() if indices is None else indices
        rows = self._owned_rows_of(g, "coupled_force")
        return self.aut.force[rows].copy(), self.aut.torque[rows].copy()

    def break_log(self) -> dict:
        """Collective: the breaks of all ranks as ``Simulation.break_log`` (events in step and pair
        order; per-step many-body energies and counts summed over the ranks in rank order)."""
        if self._break_log is None:
            raise ValueError("break_log: the break log is off; call enable_break_log() before running")
        ev, st = self._break_log["events"], self._break_log["steps"]
        cat = lambda c, dtype, shape=(0,): np.concatenate([e[c] for e in ev]) if ev else np.zeros(shape, dtype)
        mine = {"time": cat(0, np.float64), "step": cat(1, np.int64), "i": cat(2, np.int64), "j": cat(3, np.int64),
                "x": cat(4, np.float64, (0, 2)), "energy": cat(5, np.float64), "dh": cat(6, np.float64),
                "ut": cat(7, np.float64)}
        parts = self.comm.allgather(mine)
        out = {k: np.concatenate([q[k] for q in parts]) for k in mine}
        order = np.lexsort((out["j"], out["i"], out["step"]))
        out = {k: v[order] for k, v in out.items()}
        steps = np.array([[s[2], s[3], s[4]] for s in st], np.float64).reshape(-1, 3)
        tot = D.sum_in_rank_order(self.comm, steps)
        out.update(step_time=np.array([s[0] for s in st], np.float64), step_index=np.array([s[1] for s in st], np.int64),
                   step_many_body=tot[:, 0], step_breaks=tot[:, 1].astype(np.int64),
                   step_links=tot[:, 2].astype(np.int64))
        return out

    def load_break_log(self, log: dict | None) -> None:
        """Restore a :meth:`break_log` (every rank passes the same dict; None: the log off): rank 0
        holds every event and the per-step sums, the other ranks the same steps with zero counts,
        so that :meth:`break_log` gathers the same log and the run appends to it."""
        if log is None:
            self._break_log = None
            return
        log = {k: np.asarray(v) for k, v in log.items()}
        first = self.rank == 0
        n = len(log["time"]) if first else 0
        events = [tuple(np.array(log[k][:n]) for k in ("time", "step", "i", "j", "x", "energy", "dh", "ut"))]
        steps = [(float(t), int(k), float(e) * first, int(b) * first, int(c) * first) for t, k, e, b, c in
                 zip(log["step_time"], log["step_index"], log["step_many_body"], log["step_breaks"],
                     log["step_links"])]
        self._break_log = {"events": events if n else [], "steps": steps}

    def set_period_x(self, period):
        raise NotImplementedError("DistributedSimulation: changing the period (set_period_x) is not supported yet")

    def state(self, root: int = 0) -> dict | None:
        """Collective checkpoint in a rank-count-free form, on ``root`` (``None`` elsewhere):
        ``aut/<field>`` in global order, the canonical pairs ``pairs/<field>`` (``pi``, ``pj`` global
        ids, key order), ``sim/<name>`` (Verlet reference positions, the pending dashpot half-step,
        the global ledger and energies, time, step, dt, counters, partition boxes, walls),
        ``sim/interactions`` and ``interaction/<k>/<name>`` (every interaction's checkpoint state,
        rank-independent: a rigid surface's candidates of all ranks by global index, as the serial
        engine stores them). Boundary sets, interface laws and the break log are not in it: rebuild
        them as for the run (the break log: :meth:`break_log` / :meth:`load_break_log`; the serial
        layout: :func:`serial_state`)."""
        fields_a = {"gid": None, **{k: None for k in AUT_FIELDS}}
        o = self.own_rows
        mine = {k: (self.gid[o] if k == "gid" else getattr(self.aut, k)[o]) for k in fields_a}
        mine.update(x_build=self._x_build[o], dashpot=self._dashpot[o])
        c = self.canonical
        pmine = {k: getattr(self.pairs, k)[c] for k in PAIR_FIELDS}
        pmine["pi"], pmine["pj"] = self.gid[self.pairs.pi[c]], self.gid[self.pairs.pj[c]]
        local = np.concatenate([self.ledger, self.ke, [self.energy_vol, self.energy_wall]])
        tot = D.sum_in_rank_order(self.comm, local)
        pending = D.allmax(self.comm, self._dashpot_pending)
        inter = self._interaction_state()
        parts = self.comm.gather((mine, pmine), root=root)
        if parts is None:
            return None
        cat = lambda k, which: np.concatenate([q[which][k] for q in parts])
        gid = cat("gid", 0)
        order = np.argsort(gid)
        if not np.array_equal(gid[order], np.arange(self.n_total)):
            raise RuntimeError("state: the owned sets do not cover every automaton exactly once")
        out = {f"aut/{k}": cat(k, 0)[order] for k in AUT_FIELDS}
        for k in ("x_build", "dashpot"):
            out[f"sim/{k}"] = cat(k, 0)[order]
        pi, pj = cat("pi", 1), cat("pj", 1)
        porder = np.lexsort((pj, pi))
        out.update({f"pairs/{k}": cat(k, 1)[porder] for k in PAIR_FIELDS})
        n = K.N_LEDGER
        out.update({"sim/ledger": tot[:n], "sim/ke": tot[n:n + 2], "sim/energy_vol": np.float64(tot[n + 2]),
                    "sim/energy_wall": np.float64(tot[n + 3]), "sim/dashpot_pending": np.int64(pending),
                    "sim/dashpot_dt": np.float64(self._dashpot_dt), "sim/time": np.float64(self.time),
                    "sim/step_count": np.int64(self.step_count), "sim/dt": np.float64(self.dt),
                    "sim/rebuilds": np.int64(self.rebuilds), "sim/migrated": np.int64(self.migrated),
                    "sim/repartitions": np.int64(self.repartitions), "sim/boxes": self.partition.boxes.copy(),
                    "sim/walls": self.walls.copy()})
        out.update(inter)
        return out

    def _interaction_state(self) -> dict:
        """``sim/interactions`` (type names) and ``interaction/<k>/<name>``: the ``checkpoint_state``
        of every interaction, rank-independent, as ``Simulation.state`` stores them (collective)."""
        out = {"sim/interactions": np.array([type(it).__name__ for it in self.interactions], dtype="S")}
        for k, item in enumerate(self.interactions):
            out.update({f"interaction/{k}/{name}": v for name, v in item.checkpoint_state().items()})
        return out

    def load_state(self, state: dict) -> None:
        """Collective: restore a :meth:`state` (every rank passes the same dict; any rank count) into
        a simulation built identically (same packing, materials, boundary sets, interactions; a
        different interaction list is refused before anything changes); the partition is the
        checkpoint's if it has as many boxes as ranks, else a new RCB."""
        x = np.asarray(state["aut/x"])
        if len(x) != self.n_total:
            raise ValueError(f"load_state: the state has {len(x)} automata, this simulation {self.n_total}")
        names = [t.decode() if isinstance(t, bytes) else str(t)
                 for t in np.asarray(state.get("sim/interactions", np.zeros(0, "S1"))).tolist()]
        have = [type(it).__name__ for it in self.interactions]
        if names != have:
            raise ValueError(f"load_state: the state has interactions {names}, this simulation {have}")
        boxes = np.asarray(state["sim/boxes"])
        if len(boxes) == self.size:
            self.partition = D.Partition(boxes)
        else:
            chunk = np.array_split(np.arange(self.n_total), self.size)[self.rank]
            self.partition = D.rcb(self._wrapped(x[chunk]), self.comm)
        owner = self.partition.locate(self._wrapped(x))
        if len(self._pin_gid):
            owner[self._pin_gid] = self._pin_rank
        gi, gj = np.asarray(state["pairs/pi"], np.int64), np.asarray(state["pairs/pj"], np.int64)
        mine = (owner[gi] == self.rank) | (owner[gj] == self.rank)
        local = np.union1d(np.flatnonzero(owner == self.rank), np.concatenate([gi[mine], gj[mine]]))
        aut = Automata(**{k: np.array(np.asarray(state[f"aut/{k}"])[local]) for k in AUT_FIELDS})
        pairs = Pairs(pi=np.searchsorted(local, gi[mine]).astype(np.int32),
                      pj=np.searchsorted(local, gj[mine]).astype(np.int32),
                      **{k: np.array(np.asarray(state[f"pairs/{k}"])[mine]) for k in PAIR_FIELDS if k not in ("pi", "pj")})
        self._install(aut, pairs, local, owner[local] == self.rank, owner[local], remap=np.arange(len(local)))
        self._x_build = np.array(np.asarray(state["sim/x_build"])[local])
        self._dashpot = np.array(np.asarray(state["sim/dashpot"])[local])
        self._dashpot_pending = int(state["sim/dashpot_pending"]) * int(self._has_dashpots)
        self._dashpot_dt = float(state["sim/dashpot_dt"])
        first = self.rank == 0
        self.ledger = np.array(state["sim/ledger"], np.float64) * first
        self.ke = np.array(state["sim/ke"], np.float64) * first
        self.energy_vol = float(state["sim/energy_vol"]) * first
        self.energy_wall = float(state["sim/energy_wall"]) * first
        self.time, self.dt = float(state["sim/time"]), float(state["sim/dt"])
        self.step_count, self.rebuilds = int(state["sim/step_count"]), int(state["sim/rebuilds"])
        self.migrated, self.repartitions = int(state["sim/migrated"]), int(state["sim/repartitions"])
        self.walls = np.array(state["sim/walls"], np.float64).reshape(-1, 6)
        for k, item in enumerate(self.interactions):
            prefix = f"interaction/{k}/"
            item.load_checkpoint_state({key[len(prefix):]: v for key, v in state.items() if key.startswith(prefix)})

    # ---------------------------------------------------------------- rebuild and migration
    def _collective(self, fn, what: str):
        """``fn()`` on every rank; an exception on any rank is raised on all (no rank left waiting)."""
        err = None
        try:
            out = fn()
        except Exception as exc:  # re-raised below, on this rank as itself
            err = exc
        bad = self.comm.allgather(None if err is None else f"{type(err).__name__}: {err}")
        if err is not None:
            raise err
        for q, msg in enumerate(bad):
            if msg is not None:
                raise RuntimeError(f"{what} failed on rank {q}: {msg}")
        return out

    def rebuild_contacts(self):
        """Collective contact rebuild: migration of the automata that left their box (with all their
        arrays, and the pairs of their owned ends), halo of every box, local Verlet list merged
        with the kept pairs (``state.merge_pairs``), ghosts = the pairs' other ends."""
        self._book_dashpot_half()
        comm, rank, N = self.comm, self.rank, self.n_total
        a, p = self.aut, self.pairs
        own = self.own_rows
        if self.rebalance is not None and D.imbalance(comm, len(own)) > self.rebalance:
            self.partition = D.rcb(self._wrapped(a.x[own]), comm)
            self.repartitions += 1
        dest_own = self._collective(lambda: self.partition.locate(self._wrapped(a.x[own])), "locating the automata")
        if len(self._pin_gid):
            pin = _member(self._pin_gid, self.gid[own])
            dest_own[pin] = self._pin_rank[np.searchsorted(self._pin_gid, self.gid[own][pin])]
        dest = np.full(len(a), -1, np.int64)
        dest[own] = dest_own
        arec = {name: getattr(a, name)[own] for name in AUT_FIELDS}
        arec["gid"] = self.gid[own]
        leave = np.flatnonzero(dest_own != rank)
        got_a = D.route(comm, arec, leave, dest_own[leave])
        self.migrated += D.allsum_int(comm, len(leave))
        prec = {name: getattr(p, name) for name in PAIR_FIELDS if name not in ("pi", "pj")}
        prec["gi"] = self.gid[p.pi]
        prec["gj"] = self.gid[p.pj]
        rows, dests = [], []
        for end in (p.pi, p.pj):
            k = np.flatnonzero(self.owned[end] & (dest[end] != rank) & (dest[end] >= 0))
            rows.append(k)
            dests.append(dest[end[k]])
        got_p = D.route(comm, prec, np.concatenate(rows), np.concatenate(dests))
        new_own = {k: np.concatenate([arec[k][dest_own == rank], got_a[k]]) for k in arec}
        order = np.argsort(new_own["gid"], kind="stable")
        new_own = {k: v[order] for k, v in new_own.items()}
        own_gid = new_own["gid"]
        # pair pool: local pairs and received ones, once each, with an end owned here
        if len(got_p["gi"]):
            pool = {k: np.concatenate([prec[k], got_p[k]]) for k in prec}
            _, first = np.unique(pool["gi"] * N + pool["gj"], return_index=True)
            pool = {k: v[first] for k, v in pool.items()}
        else:
            pool = prec   # the local pairs: unique and sorted by key already
        mine = _member(own_gid, pool["gi"]) | _member(own_gid, pool["gj"])
        pool = {k: v[mine] for k, v in pool.items()}
        # halo: owned automata within d_max + skin of the bounding box of every other rank's automata
        xw = self._wrapped(new_own["x"])
        boxes = comm.allgather(_bbox(xw))
        rows, dests = [], []
        for q in range(self.size):
            if q == rank:
                continue
            k = np.flatnonzero(_periodic_distance(xw, boxes[q], self.period_x) <= self.halo * (1.0 + 1e-9))
            rows.append(k)
            dests.append(np.full(len(k), q, np.int64))
        new_own["owner"] = np.full(len(own_gid), rank, np.int64)
        halo = D.route(comm, new_own, np.concatenate(rows) if rows else np.zeros(0, np.int64),
                       np.concatenate(dests) if dests else np.zeros(0, np.int64))
        # other ends of kept pairs outside the halo (stretched linked pairs): request from all
        have = np.sort(np.concatenate([own_gid, halo["gid"]]))
        missing = np.unique(np.concatenate([pool["gi"][~_member(have, pool["gi"])],
                                            pool["gj"][~_member(have, pool["gj"])]]))
        asked = comm.allgather(missing)
        rows, dests = [], []
        for q, want in enumerate(asked):
            if q == rank or len(want) == 0:
                continue
            k = np.flatnonzero(_member(np.asarray(want, np.int64), own_gid))
            rows.append(k)
            dests.append(np.full(len(k), q, np.int64))
        extra = D.route(comm, new_own, np.concatenate(rows) if rows else np.zeros(0, np.int64),
                        np.concatenate(dests) if dests else np.zeros(0, np.int64))
        loc = {k: np.concatenate([new_own[k], halo[k], extra[k]]) for k in new_own}
        g_all, first = np.unique(loc["gid"], return_index=True)
        loc = {k: v[first] for k, v in loc.items()}
        if not (np.all(_member(g_all, pool["gi"])) and np.all(_member(g_all, pool["gj"]))):
            raise RuntimeError("rebuild_contacts: a pair end is held by no rank (lost automaton)")
        aut = Automata(**{name: loc[name] for name in AUT_FIELDS})
        gid = loc["gid"]
        owned = loc["owner"] == rank
        n = len(aut)
        old = Pairs(pi=np.searchsorted(gid, pool["gi"]).astype(np.int32),
                    pj=np.searchsorted(gid, pool["gj"]).astype(np.int32),
                    **{k: pool[k] for k in PAIR_FIELDS if k not in ("pi", "pj")})
        ci, cj = self._collective(lambda: candidate_pairs(aut.x, aut.size, self.skin_abs, self.period_x),
                                  "the contact search")
        sel = owned[ci] | owned[cj]
        self.aut = aut
        self.pairs = merge_pairs(old, ci[sel], cj[sel], aut.x, aut.size, aut.material, self.table,
                                 self.width_factor, self.period_x, n, x_ref=aut.x_ref)
        assign_interface_laws(self)
        p = self.pairs
        used = owned.copy()
        used[p.pi] = True
        used[p.pj] = True
        self._install(_take_aut(aut, used), p, gid[used], owned[used], loc["owner"][used],
                      remap=np.cumsum(used) - 1)
        self.rebuilds += 1

    # ---------------------------------------------------------------- stepping
    def _book_dashpot_half(self):
        """Second half of the last step's dashpot work (THEORY.md T15) from the dashpot forces on the
        owned automata (each automaton's are complete on its owner; the period is constant)."""
        if not self._dashpot_pending:
            return
        self._dashpot_pending = 0
        a = self.aut
        power = dashpot_power(self._dashpot[:, :2], self._dashpot[:, 2], a.v, a.omg, 0.0, 0.0, rows=self.own_rows)
        self.ledger[K.L_DAMP] += 0.5 * self._dashpot_dt * power

    def _kinematics(self, q: Pairs, theta, events, ledger) -> int:
        a = self.aut
        return K.pair_kinematics(automaton_arrays(a, theta=theta), pair_arrays(q), self.period_x, 0.0, self.dt, events,
                                 ledger, schedule=self._schedule if q is self.pairs else None)

    def _forces(self, q: Pairs, f, trq, fdash, tdash, tsum, ledger, mode: int = 2, centre=None):
        a = self.aut
        aut = automaton_arrays(a) if centre is None else automaton_arrays(a, mean_stress=centre)
        K.pair_forces(mode, aut, pair_arrays(q), force_sums(f, trq, fdash, tdash, tsum), self.dt, 0.0, ledger,
                      damping=self._damping, moving_images=False, schedule=self._schedule if q is self.pairs else None)

    def compute_forces(self):
        """Collective: ghost refresh, pair kinematics and switching, many-body weights, forces; the
        forces on owned automata (ghost rows of ``aut.force`` are partial sums)."""
        t0 = _time.perf_counter()
        a = self.aut
        D.refresh(self.comm, self.plan, [a.x, a.u, a.v, a.omg, a.rot, a.stress_intensity, a.mean_stress])
        te0 = _time.perf_counter() - t0
        td = _time.perf_counter()
        self._book_dashpot_half()
        td = _time.perf_counter() - td
        self._maybe_rebuild()
        t1 = _time.perf_counter()
        c1 = _time.process_time()
        te, ce = 0.0, 0.0
        a, p = self.aut, self.pairs
        log = self._break_log
        if log is not None:
            hp0, ut0 = p.hp.copy(), p.ut.copy()
        scratch = self._scratch_ledger
        scratch[:] = 0.0
        if len(self._noncanon):
            self._kinematics(_take_pairs(p, self._noncanon), self._theta_o, self._events_o, scratch)
        nev = self._kinematics(p, a.theta, self._events, self.ledger)
        self.ledger -= scratch
        ev = self._events[:nev]
        tx, cx = _time.perf_counter(), _time.process_time()
        any_ev = D.allmax(self.comm, len(ev))
        te, ce = te + _time.perf_counter() - tx, ce + _time.process_time() - cx
        if any_ev:
            if len(ev):
                p.ever_linked[ev[p.linked[ev] == 1]] = 1
            touched = np.unique(np.concatenate([p.pi[ev], p.pj[ev]])).astype(np.int64)
            touched = touched[self.owned[touched]]
            e_old = K.mean_stress_energy(a.lam_eff[touched], a.vol[touched], a.damage[touched], a.theta[touched])
            self._refresh_pass(touched)
            D.refresh(self.comm, self.plan, [a.coverage], tag=13)
            self._refresh_pass(touched)
            K.areal_strain(touched, Adjacency(self.adj_start, self.adj_pairs), pair_arrays(p), a.theta)
            e_new = K.mean_stress_energy(a.lam_eff[touched], a.vol[touched], a.damage[touched], a.theta[touched])
            self.ledger[K.L_BROKEN] += e_old - e_new
            if log is not None:
                self._log_breaks(ev, hp0, ut0, e_old - e_new)
            tx, cx = _time.perf_counter(), _time.process_time()
            self.pair_plan.exchange(self.comm, p)
            D.refresh(self.comm, self.plan, [a.theta, a.vol, a.coverage, a.finv], tag=14)
        else:
            tx, cx = _time.perf_counter(), _time.process_time()
            D.refresh(self.comm, self.plan, [a.theta], tag=14)
        te, ce = te + _time.perf_counter() - tx, ce + _time.process_time() - cx
        tsum = scratch_array(self._buffers, "tsum", (len(a), 4))
        K.clear_force_sums(force_sums(a.force, a.torque, self._dashpot[:, :2], self._dashpot[:, 2], tsum),
                           self._has_dashpots)
        mode, centre = 2, None
        if self.needs_return:
            self._forces(p, a.force, a.torque, self._dashpot[:, :2], self._dashpot[:, 2], tsum, self.ledger, mode=0)
            self._owned_response(tsum)
            tx, cx = _time.perf_counter(), _time.process_time()
            D.refresh(self.comm, self.plan, [a.return_factor, a.mean_stress, a.stress_intensity, a.damage], tag=15)
            te, ce = te + _time.perf_counter() - tx, ce + _time.process_time() - cx
            centre = np.zeros(len(a))
            return_centres(Adjacency(self.adj_start, self.adj_pairs), pair_arrays(p), automaton_arrays(a), centre)
            tx, cx = _time.perf_counter(), _time.process_time()
            D.refresh(self.comm, self.plan, [centre], tag=16)
            te, ce = te + _time.perf_counter() - tx, ce + _time.process_time() - cx
            mode = 1
        scratch[:] = 0.0
        if len(self._noncanon):
            self._forces(_take_pairs(p, self._noncanon), self._f_o, self._trq_o, self._dash_o[:, :2], self._dash_o[:, 2],
                         self._tsum_o, scratch, mode=mode, centre=centre)
        self._forces(p, a.force, a.torque, self._dashpot[:, :2], self._dashpot[:, 2], tsum, self.ledger, mode=mode,
                     centre=centre)
        self.ledger -= scratch
        if self.needs_stress and not self.needs_return:
            K.automaton_response(tsum, a.finv, a.material, self.table, a.area, a.damage, a.plastic_strain,
                                 a.stress, a.stress_intensity, a.mean_stress, a.return_factor, False, self.ledger)
        o = self.own_rows
        self.energy_vol = K.mean_stress_energy(a.lam_eff[o], a.vol[o], a.damage[o], a.theta[o])
        self._dashpot_pending = int(self._has_dashpots)
        self._dashpot_dt = self.dt
        if len(self.walls):
            f = a.force[o]
            self.energy_wall = wall_forces(self.walls, a.x[o], a.v[o], a.size[o], f, self.dt, self.ledger)
            a.force[o] = f
        for item in self.interactions:
            item.add_forces(self)
        t2 = _time.perf_counter()
        self.timing["exchange"] += te0 + te
        self.timing["contact_search"] += t1 - t0 - te0 - td
        self.timing["forces"] += t2 - t1 - te + td
        self.timing["forces_cpu"] += _time.process_time() - c1 - ce
        return a.force, a.torque

    def _owned_response(self, tsum):
        """``automaton_response`` with the plastic return and degradation (T9) on the owned rows
        (ghost rows hold partial Love-Weber sums; their values come from the owners)."""
        a, o = self.aut, self.own_rows
        out = {k: getattr(a, k)[o] for k in ("damage", "plastic_strain", "stress", "stress_intensity", "mean_stress",
                                              "return_factor")}
        K.automaton_response(np.ascontiguousarray(tsum[o]), a.finv[o], a.material[o], self.table, a.area[o],
                             out["damage"], out["plastic_strain"], out["stress"], out["stress_intensity"],
                             out["mean_stress"], out["return_factor"], True, self.ledger)
        for k, v in out.items():
            getattr(a, k)[o] = v

    # ---------------------------------------------------------------- diagnostics (collective)
    def imbalance(self) -> float:
        """Load imbalance ``max / mean - 1`` of the owned automaton counts."""
        return D.imbalance(self.comm, len(self.own_rows))

    def energy(self) -> dict:
        """The energy ledger of ``Simulation.energy``, summed over the ranks in rank order."""
        local = np.concatenate([self.ledger, self.ke, [self.energy_vol, self.energy_wall]])
        tot = D.sum_in_rank_order(self.comm, local)
        L, ke = tot[:K.N_LEDGER], tot[K.N_LEDGER:K.N_LEDGER + 2]
        e_vol, e_wall = tot[K.N_LEDGER + 2], tot[K.N_LEDGER + 3]
        kin = float(ke[0] + ke[1])
        el = float(L[K.L_ELASTIC_PAIR] + e_vol + e_wall)
        diss = {"damping": float(L[K.L_DAMP]), "friction": float(L[K.L_FRICTION]),
                "plasticity": float(L[K.L_PLASTIC]), "broken_bonds": float(L[K.L_BROKEN]),
                "degradation": float(L[K.L_DEGRADATION]), "mass_damping": float(L[K.L_MASSDAMP])}
        work = float(L[K.L_WORK] - L[K.L_WORK_PENDING])
        # the interactions' energies are global (equal on every rank)
        kin, el, work, drive_work = add_interaction_energies(self.interactions, kin, el, work, diss)
        total_d = sum(diss.values())
        return {"kinetic": kin, "kinetic_translational": float(ke[0]), "kinetic_rotational": float(ke[1]),
                "elastic": el, "dissipated": diss, "external_work": work, "drive_work": drive_work,
                "total": kin + el + total_d - work}

    def gather(self, names: Sequence[str] = ("x", "v", "omg", "rot"), root: int | None = 0) -> dict | None:
        """Owned automaton arrays of all ranks in global order (explicit output gather); ``None`` on
        the other ranks, on every rank with ``root=None``."""
        o = self.own_rows
        mine = {"gid": self.gid[o], **{k: getattr(self.aut, k)[o] for k in names}}
        parts = self.comm.allgather(mine) if root is None else self.comm.gather(mine, root=root)
        if parts is None:
            return None
        gid = np.concatenate([q["gid"] for q in parts])
        order = np.argsort(gid)
        if len(gid) != self.n_total or not np.array_equal(gid[order], np.arange(self.n_total)):
            raise RuntimeError("gather: the owned sets do not cover every automaton exactly once")
        return {k: np.concatenate([q[k] for q in parts])[order] for k in names}

    def gather_pairs(self, names: Sequence[str] = ("linked", "ever_linked"), root: int | None = 0) -> dict | None:
        """Canonical pairs of all ranks sorted by global (i, j): ``i``, ``j`` and the given arrays."""
        c = _take_pairs(self.pairs, self.canonical)
        mine = {"i": self.gid[c.pi], "j": self.gid[c.pj], **{k: np.asarray(getattr(c, k)) for k in names}}
        parts = self.comm.allgather(mine) if root is None else self.comm.gather(mine, root=root)
        if parts is None:
            return None
        out = {k: np.concatenate([q[k] for q in parts]) for k in mine}
        order = np.lexsort((out["j"], out["i"]))
        return {k: v[order] for k, v in out.items()}

    def pair_counts(self) -> dict:
        c = _take_pairs(self.pairs, self.canonical)
        loc = np.array([np.sum(c.linked == 1), np.sum((c.linked == 0) & (c.ever_linked == 1)),
                        np.sum((c.linked == 0) & (c.h < c.hp)), len(c)], np.float64)
        tot = D.sum_in_rank_order(self.comm, loc).astype(np.int64)
        return {"linked": int(tot[0]), "broken": int(tot[1]), "unlinked_in_contact": int(tot[2]),
                "listed": int(tot[3])}


SERIAL_SIM_KEYS = {"x_build": "_x_build", "dashpot": "_dashpot", "dashpot_pending": "_dashpot_pending",
                   "dashpot_dt": "_dashpot_dt"}
"""``sim/<key>`` of :meth:`DistributedSimulation.state` and the name of the same array in
:meth:`discrete.simulation.Simulation.state` (the others, ledger, ke, time, ..., are named alike)."""
PARTITION_KEYS = ("boxes", "migrated", "repartitions")
"""``sim/<key>`` of :meth:`DistributedSimulation.state` with no serial counterpart."""


def serial_state(state: dict) -> tuple[dict, dict]:
    """A :meth:`DistributedSimulation.state` in the layout of ``Simulation.state`` (loadable by
    ``Simulation.load_state`` of an identically built serial engine: ``aut/*``, ``pairs/*`` with
    int32 ends, ``sim/*`` renamed by :data:`SERIAL_SIM_KEYS`, the interactions as they are, the
    break log off)
    and the partition part (``boxes``, ``migrated``, ``repartitions``) that has no serial meaning."""
    out, part = {}, {}
    for key, value in state.items():
        group, name = key.split("/", 1)
        if group == "sim" and name in PARTITION_KEYS:
            part[name] = value
        elif group == "sim":
            out[f"sim/{SERIAL_SIM_KEYS.get(name, name)}"] = value
        elif group == "pairs" and name in ("pi", "pj"):
            out[key] = np.asarray(value).astype(np.int32)
        else:
            out[key] = value
    out["sim/_dashpot_wrap"] = np.float64(0.0)
    out["sim/break_log_enabled"] = np.int8(0)
    out.setdefault("sim/interactions", np.zeros(0, dtype="S1"))
    return out, part


def distributed_state(state: dict, partition: dict | None = None) -> dict:
    """Inverse of :func:`serial_state`: a ``Simulation.state`` (or a :func:`serial_state`) as
    :meth:`DistributedSimulation.load_state` takes it; ``partition`` (``boxes``, ``migrated``,
    ``repartitions``) default: no boxes (a new RCB on loading), counters 0. ValueError if the
    serial state holds interactions (not converted here; a :meth:`DistributedSimulation.state`
    holds them). The serial
    engine's build constants (dt_stable, skin, ...) and its break log are not carried."""
    names = [s.decode() if isinstance(s, bytes) else str(s)
             for s in np.asarray(state.get("sim/interactions", np.zeros(0, "S1"))).tolist()]
    if names:
        raise ValueError(f"the MCA state holds interactions {names}; distributed_state converts none")
    back = {v: k for k, v in SERIAL_SIM_KEYS.items()}
    out = {k: v for k, v in state.items() if k.startswith(("aut/", "pairs/"))}
    needed = ("ledger", "ke", "energy_vol", "energy_wall", "time", "step_count", "dt", "rebuilds", "walls",
              *SERIAL_SIM_KEYS.values())
    missing = [k for k in needed if f"sim/{k}" not in state]
    if missing:
        raise ValueError(f"the MCA state lacks sim/{missing}")
    out.update({f"sim/{back.get(k, k)}": state[f"sim/{k}"] for k in needed})
    part = partition or {}
    out["sim/boxes"] = np.asarray(part.get("boxes", np.zeros((0, 4))), np.float64).reshape(-1, 4)
    out["sim/migrated"] = np.int64(part.get("migrated", 0))
    out["sim/repartitions"] = np.int64(part.get("repartitions", 0))
    return out
