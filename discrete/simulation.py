"""The MCA time loop: Python orchestrates, the Numba kernels of ``forces`` and ``integrate`` work.

One step: (1) Verlet-list check / rebuild of the contact candidates (cell list);
(2) pair kinematics and switching; (3) many-body weights of automata whose bonds changed;
(4) pair stresses, automaton response (plasticity, degradation), forces and torques;
(5) leapfrog. Coupled automata (flag ``coupled``) are not integrated: their positions and
velocities come from outside (``set_coupled_state``) and their MCA force is read back.
"""
from __future__ import annotations

import math
from typing import Callable, Sequence

import numpy as np

from . import forces as K
from . import materials as M
from .contacts import candidate_pairs
from .dashpots import dashpot_power
from .engine import Engine, NonFiniteStateError, check_engine_options, clip_surface_cells, time_function
from .exact import partials, total
from .friction import assign_interface_laws
from .integrate import COUPLED, FIXED, FORCE, VELOCITY, stiffness_bound, wall_forces
from .packing import Packing
from .periodic import minimum_image
from .plasticity import return_centres
from .records import Adjacency, automaton_arrays, force_sums, pair_arrays
from .state import (adjacency, attribute_state, build, dataclass_state, load_attribute_state,
                    merge_pairs, pairs_from_state)

FABRIC_TOL = 1e-6


def scratch_array(buffers: dict, name: str, shape: tuple[int, ...]) -> np.ndarray:
    """A float array of ``shape`` kept in ``buffers`` under ``name`` and reused while the shape
    stays (contents undefined): no fresh allocation, and no page faults on its first touch, per step."""
    out = buffers.get(name)
    if out is None or out.shape != tuple(shape):
        out = buffers[name] = np.empty(shape)
    return out


def add_interaction_energies(interactions, kinetic: float, elastic: float, work: float,
                             dissipated: dict) -> tuple[float, float, float, float]:
    """The energies of the interactions (rigid surfaces, drives: ``item.energy()``) added to an
    engine's: returns (kinetic, elastic, external work, drive work); their dissipation channels are
    added to ``dissipated`` in place."""
    drive_work = 0.0
    for item in interactions:
        e = item.energy()
        kinetic += e.get("kinetic", 0.0)
        elastic += e.get("elastic", 0.0)
        for name, value in e.get("dissipated", {}).items():
            dissipated[name] = dissipated.get(name, 0.0) + value
        work += e.get("work", 0.0)
        drive_work += e.get("drive_work", 0.0)
    return kinetic, elastic, work, drive_work


class Simulation(Engine):
    """A 2D MCA model (plane strain, unit thickness) built from a packing and its materials.

    dt: time step (s); ``None`` takes ``cfl * dt_stable``; a dt above ``dt_stable`` is refused.
    mean_stress: ``"corrected"`` (default, THEORY.md T6-T8, free-surface / missing-contact
    correction) or ``"published"`` (force-based Love-Weber mean stress divided by the full
    cell area, the uncorrected form, kept for comparison).
    surface_cells: ``"full"`` (every automaton has its whole Voronoi cell) or ``"clipped"``
    (automata on a free surface represent only the part of their cell inside the body: half
    on a flat surface, with half the contact width along the surface row, THEORY.md T12).
    mass_damping: alpha (1/s) of a global ``-alpha m v`` damping (quasi-static runs only).
    skin: Verlet skin of the contact candidates as a fraction of the smallest automaton size.
    Several bodies (``packing.body``, ``discrete.bodies``): pairs between bodies start unlinked;
    interface laws (``discrete.bodies.set_contact_law``), rigid surfaces (``discrete.rigid``)
    and drives (``discrete.drives``) are interactions added by ``add_interaction``.
    """

    def __init__(self, packing: Packing, materials: Sequence[M.Material], *, dt: float | None = None,
                 cfl: float = 0.9, mean_stress: str = "corrected", mass_damping: float = 0.0,
                 skin: float = 0.3, bond_tolerance: float = 0.02, overlap_tolerance: float = 0.02,
                 allow_disconnected: bool = False, surface_cells: str = "clipped"):
        check_engine_options(surface_cells, mean_stress, skin, mass_damping)
        self.materials = list(materials)
        self.packing = packing
        self.interactions: list = []
        self.interface_laws: dict = {}
        self.groups: dict = {}
        self.extra_wall_stiffness = 0.0
        self._dt_auto = dt is None
        self._cfl = cfl
        self.aut, self.pairs, self.table, self.n_components = build(
            packing, self.materials, bond_tolerance, overlap_tolerance, allow_disconnected, skin)
        self.period_x = float(packing.period_x)
        self.surface_cells = surface_cells
        if surface_cells == "clipped":
            self._clip_cells()
        self._period_fn = None
        self.period_rate = 0.0
        self.width_factor = packing.width_factor
        self.corrected = mean_stress == "corrected"
        self.mean_stress_mode = mean_stress
        self.mass_damping = float(mass_damping)
        self.skin_abs = skin * float(self.aut.size.min())
        self.time = 0.0
        self.step_count = 0
        self.ledger = np.zeros(K.N_LEDGER)
        self.ke = np.zeros(2)
        self.walls = np.zeros((0, 6))
        self.energy_vol = 0.0
        self.energy_wall = 0.0
        self._velocity_sets: list = []
        self._force_sets: list = []
        self._events = np.zeros(16, np.int64)
        self._dashpot_pending = 0
        self._dashpot_pairs, self._pairs_have_dashpots, self._damping = None, False, 0
        self._dashpot = np.zeros((len(self.aut), 3))
        self._buffers: dict[str, np.ndarray] = {}
        self._dashpot_wrap = 0.0
        self._dashpot_dt = 0.0
        self._break_log = None
        self.needs_return = bool(np.any(self.table[:, M.RESP] > 0))
        self.needs_stress = bool(np.any(self.table[:, M.CRIT] >= K.CRIT_INTENSITY))
        self.rebuilds = 0
        self.timing = {"forces": 0.0, "contact_search": 0.0, "integration": 0.0}
        self._x_build = self.aut.x.copy()
        assign_interface_laws(self)
        self._setup_pairs(full=True)
        self.dt_stable = self.stable_time_step()
        if dt is None:
            dt = cfl * self.dt_stable
        self.dt = self._check_dt(dt)

    # ---------------------------------------------------------------- set-up
    def _clip_cells(self):
        """Free-surface automata represent only the part of their Voronoi cell inside the body
        (THEORY.md T12): cell area, mass, inertia and the contact width (with the pair
        stiffnesses) of the bonds along the surface scaled by the clipped fractions."""
        self.cell_fraction = clip_surface_cells(self.aut, self.pairs, self.period_x)

    def _setup_pairs(self, full: bool):
        p, a = self.pairs, self.aut
        self.adj_start, self.adj_pairs = adjacency(p.pi, p.pj, len(a))
        if len(self._events) < len(p):
            self._events = np.zeros(len(p), np.int64)
        self._pair_blocks()
        self._geometry()
        if full:
            everyone = np.arange(len(a), dtype=np.int64)
            self._refresh(everyone)
            a.lam_eff[:] = self.table[a.material, M.LAM]
            if not self.corrected:
                d_mb = self.table[a.material, M.LAM] / (self.table[a.material, M.LAM] + a.gmod)
                a.lam_eff *= (1.0 - d_mb) / (1.0 - d_mb * a.coverage)
            K.areal_strain(everyone, Adjacency(self.adj_start, self.adj_pairs), pair_arrays(p), a.theta)

    def _pair_blocks(self):
        """Two-colour region schedule of the current pair list for the threaded pair kernels
        (``forces.pair_schedule``, THEORY.md T-threads)."""
        self._schedule = K.pair_schedule(self.pairs.pi, self.pairs.pj, len(self.aut))
        self._blocks_for = self.pairs

    def _refresh(self, automata: np.ndarray):
        p, a = self.pairs, self.aut
        for _ in range(2):
            K.refresh_weights(automata, self.adj_start, self.adj_pairs, p.pi, p.pj, p.linked, p.r0, p.S,
                              p.wi, p.nx, p.ny, p.h, a.area, FABRIC_TOL, self.corrected, p.ci, p.cj,
                              a.vol, a.finv, a.coverage)

    def stable_time_step(self) -> float:
        """2 / sqrt(bound of omega_max^2) from the stiffest pairs and smallest masses (THEORY.md T11),
        reduced for the damping present."""
        p, a = self.pairs, self.aut
        arm_i = np.maximum(p.qi, 0.5 * a.size[p.pi])
        arm_j = np.maximum(p.qj, 0.5 * a.size[p.pj])
        wall_k = (float(self.walls[:, 4].sum()) if len(self.walls) else 0.0) + self.extra_wall_stiffness
        w2, _ = stiffness_bound(a.mass, a.inertia, p.pi, p.pj, p.kn, p.kt, p.kc, p.linked, p.ci, p.cj,
                                p.nx, p.ny, a.lam_eff, a.vol, arm_i, arm_j, self.adj_start,
                                self.adj_pairs, wall_k)
        omega = math.sqrt(w2)
        eta = np.maximum(p.eta1, p.zeta1) * p.S
        c_row = np.zeros(len(a))
        np.add.at(c_row, p.pi, 2.0 * eta * (1.0 / a.mass[p.pi] + 1.0 / a.mass[p.pj]))
        np.add.at(c_row, p.pj, 2.0 * eta * (1.0 / a.mass[p.pi] + 1.0 / a.mass[p.pj]))
        xi = 0.5 * (float(c_row.max()) + self.mass_damping) / omega
        return 2.0 / omega * (math.sqrt(1.0 + xi * xi) - xi)

    def set_time_step(self, dt: float):
        self.dt = self._check_dt(dt)
        self._dt_auto = False

    def stiffness_changed(self):
        """Recompute the stable step after a stiffness was added (walls, rigid surfaces); a time
        step chosen automatically follows it, an explicit one is checked."""
        self.dt_stable = self.stable_time_step()
        if self._dt_auto:
            self.dt = self._cfl * self.dt_stable
        self._check_dt(self.dt)

    def add_interaction(self, item):
        """Add a rigid surface or a drive (``discrete.rigid``, ``discrete.drives``): it adds its
        forces in ``compute_forces``, advances after the leapfrog and reports its energy."""
        item.attach(self)
        self.interactions.append(item)
        self.interactions.sort(key=lambda it: it.order)
        return item

    # ---------------------------------------------------------------- rank hooks of the interactions
    # Interactions (rigid surfaces, drives) are written once for this engine and for
    # ``discrete.distributed.DistributedSimulation``: they act on ``own_rows``, name automata by
    # global index and sum over ranks with ``reduce`` / ``gather_sorted`` (THEORY.md T-mpi). Here
    # every row is owned, a row is its global index and the rows never move (``layout`` 0).
    layout = 0
    """Version of the local row layout (the distributed engine renumbers its rows at rebuilds)."""

    @property
    def own_rows(self) -> np.ndarray:
        """Rows of the automata this engine integrates: all of them."""
        return np.arange(len(self.aut), dtype=np.int64)

    def global_ids(self, rows) -> np.ndarray:
        """Global automaton indices of local rows (here the rows themselves)."""
        return np.asarray(rows, dtype=np.int64)

    def _global_max(self, value):
        return value

    def _step_sets(self) -> tuple[list, list]:
        return self._velocity_sets, self._force_sets

    def _step_flags(self) -> np.ndarray:
        return self.aut.flag

    def _canonical(self, ev: np.ndarray) -> np.ndarray:
        return np.ones(len(ev), dtype=bool)

    def owned_rows(self, indices) -> tuple[np.ndarray, np.ndarray]:
        """``(mask, rows)``: which global automaton indices are owned here (all) and their rows."""
        idx = np.asarray(indices, dtype=np.int64)
        return np.ones(len(idx), bool), idx

    def reduce(self, values, op: str = "sum") -> np.ndarray:
        """Sum (``op="sum"``) or maximum (``"max"``) of per-rank values over the ranks: one rank here."""
        if op not in ("sum", "max"):
            raise ValueError(f"reduce: op = {op!r} must be 'sum' or 'max'")
        return np.array(values, dtype=np.float64)

    def exact_sum(self, values) -> np.ndarray:
        """Correctly rounded sum over the rows of ``values`` ((m,) or (m, k)) of all ranks
        (``discrete.exact``): the same bits for any rank count; shape ``values.shape[1:]``."""
        return total([partials(values)]).reshape(np.shape(values)[1:])

    def output_view(self, aut_fields=None, pair_fields=None) -> "Simulation":
        """The model as outputs read it (``aut``, ``pairs``, ``groups``, ``packing``, ``period_x``,
        ``period_rate``, ``interactions``, ``time``): this engine itself (the distributed engine
        gathers the named arrays of its ranks)."""
        return self

    def gather_sorted(self, keys, *arrays) -> tuple[np.ndarray, ...]:
        """Rows of all ranks sorted by ``keys`` (global indices): ``(keys, *arrays)``."""
        keys = np.asarray(keys, dtype=np.int64)
        order = np.argsort(keys, kind="stable")
        return (keys[order], *(np.asarray(a)[order] for a in arrays))

    # ---------------------------------------------------------------- boundaries
    def _indices(self, indices, what: str) -> np.ndarray:
        idx = np.asarray(indices)
        if idx.dtype == bool:
            idx = np.flatnonzero(idx)
        idx = idx.astype(np.int64).ravel()
        if len(idx) == 0:
            raise ValueError(f"{what}: the automaton set is empty (it names no automata)")
        if idx.min() < 0 or idx.max() >= len(self.aut):
            raise ValueError(f"{what}: automaton index out of range 0..{len(self.aut) - 1}")
        return idx

    def select(self, predicate: Callable[[np.ndarray, np.ndarray], np.ndarray]) -> np.ndarray:
        """Indices of automata whose centre satisfies ``predicate(x, y)``."""
        return np.flatnonzero(predicate(self.aut.x[:, 0], self.aut.x[:, 1]))

    def fix(self, indices):
        """Fixed automata: zero velocity and angular velocity."""
        idx = self._indices(indices, "fix")
        self.aut.cons[idx] = 1
        self.aut.vpres[idx] = 0.0
        self.aut.v[idx] = 0.0
        self.aut.omg[idx] = 0.0
        self.aut.flag[idx] = FIXED

    def prescribe_velocity(self, indices, vx=None, vy=None, omega=None):
        """Prescribed velocity components (floats or functions of time, m/s and rad/s); a
        component left ``None`` stays free."""
        idx = self._indices(indices, "prescribe_velocity")
        comps = [(c, time_function(val)) for c, val in enumerate((vx, vy, omega)) if val is not None]
        if not comps:
            raise ValueError("prescribe_velocity: give at least one of vx, vy, omega")
        for c, _ in comps:
            self.aut.cons[idx, c] = 1
        self.aut.flag[idx] = VELOCITY
        self._velocity_sets.append((idx, comps))
        for c, fn in comps:
            self.aut.vpres[idx, c] = fn(0.5 * self.dt if hasattr(self, "dt") else 0.0)

    def apply_force(self, indices, fx=None, fy=None, total: bool = True):
        """Prescribed external force (N per m of thickness, floats or functions of time); with
        ``total`` the force is shared equally by the automata of the set."""
        idx = self._indices(indices, "apply_force")
        comps = [(c, time_function(val)) for c, val in enumerate((fx, fy)) if val is not None]
        if not comps:
            raise ValueError("apply_force: give fx and/or fy")
        self.aut.flag[idx] = np.where(self.aut.flag[idx] == 0, FORCE, self.aut.flag[idx])
        self._force_sets.append((idx, comps, 1.0 / len(idx) if total else 1.0))

    def add_wall(self, point, normal, stiffness: float, damping: float = 0.0):
        """Elastic (damping 0) or viscoelastic half-plane wall through ``point`` with inward
        ``normal``; stiffness N/m and damping N s/m per automaton contact (unit thickness)."""
        nrm = np.asarray(normal, dtype=np.float64)
        if not (np.all(np.isfinite(nrm)) and np.hypot(*nrm) > 0):
            raise ValueError(f"wall normal {normal!r} must be a non-zero vector")
        if not (stiffness > 0 and math.isfinite(stiffness)) or damping < 0:
            raise ValueError("wall stiffness must be > 0 and damping >= 0")
        nrm = nrm / np.hypot(*nrm)
        row = np.array([[point[0], point[1], nrm[0], nrm[1], stiffness, damping]], dtype=np.float64)
        self.walls = np.vstack([self.walls, row])
        self.stiffness_changed()

    def set_coupled(self, indices):
        """Mark automata as coupled: positions/velocities set from outside, forces read back."""
        idx = self._indices(indices, "set_coupled")
        self.aut.flag[idx] = COUPLED
        self.coupled = idx

    def set_coupled_state(self, x=None, v=None, indices=None, u=None):
        """Set positions ``x`` or displacements ``u`` (from the build's centres; the more precise
        form, THEORY.md T17) and/or velocities (arrays (k, 2)) of the coupled automata."""
        idx = self.coupled if indices is None else self._indices(indices, "set_coupled_state")
        if x is not None and u is not None:
            raise ValueError("set_coupled_state: give positions x or displacements u, not both")
        if u is not None:
            self.set_displacement(idx, u)
        if x is not None:
            self.aut.x[idx] = x
            self.aut.u[idx] = self.aut.x[idx] - self.aut.x_ref[idx]
        if v is not None:
            self.aut.v[idx] = v

    def set_displacement(self, indices, u):
        """Displacements ``u`` (k, 2) (m, from the build's centres ``aut.x_ref``) of the given
        automata; their positions become ``x_ref + u`` (THEORY.md T17)."""
        idx = self._indices(indices, "set_displacement")
        a = self.aut
        a.u[idx] = u
        a.x[idx] = a.x_ref[idx] + a.u[idx]

    def set_period_x(self, period):
        """Period along x (m) of a periodic packing: a float, or a function of time evaluated at
        every force computation (``period(t)`` at the time of the positions), e.g. a bar stretched
        homogeneously by growing its period, without grips. The work of a changing period is not
        in the energy ledger."""
        if self.period_x <= 0.0:
            raise ValueError("set_period_x: the packing is not periodic along x")
        fn = period if callable(period) else None
        value = float(fn(self.time) if fn else period)
        cell = float(self.aut.size.max()) + self.skin_abs
        if not (math.isfinite(value) and value >= 3.0 * cell):
            raise ValueError(f"set_period_x: period {value!r} m must be finite and at least 3 search "
                             f"cells ({3.0 * cell:g} m)")
        self._period_fn = fn
        self.period_x = value
        self.period_rate = 0.0

    # ---------------------------------------------------------------- stepping
    def rebuild_contacts(self):
        """Rebuild the contact candidate list (cell list) keeping the state of listed pairs."""
        self._book_dashpot_half()
        if True:
            a = self.aut
            pi, pj = candidate_pairs(a.x, a.size, self.skin_abs, self.period_x)
            self.pairs = merge_pairs(self.pairs, pi, pj, a.x, a.size, a.material, self.table,
                                     self.width_factor, self.period_x, len(a), x_ref=a.x_ref)
            assign_interface_laws(self)
            self.adj_start, self.adj_pairs = adjacency(self.pairs.pi, self.pairs.pj, len(a))
            if len(self._events) < len(self.pairs):
                self._events = np.zeros(len(self.pairs), np.int64)
            self._pair_blocks()
            self._x_build = a.x.copy()
            self.rebuilds += 1

    def compute_forces(self):
        """Pair kinematics, switching and forces at the current positions without integrating;
        returns the force (n, 2) and torque (n,) arrays (MCA forces on every automaton)."""
        import time as _time

        t0 = _time.perf_counter()
        if self._period_fn is not None:
            self.period_x = float(self._period_fn(self.time))
            # rate over the last step, consistent with the leapfrog velocities v^(n-1/2)
            self.period_rate = (self.period_x - float(self._period_fn(self.time - self.dt))) / self.dt
        td = _time.perf_counter()
        self._book_dashpot_half()
        td = _time.perf_counter() - td
        self._maybe_rebuild()
        if self._blocks_for is not self.pairs:
            self._pair_blocks()
        t1 = _time.perf_counter()
        p, a = self.pairs, self.aut
        log = self._break_log
        if log is not None:
            hp0, ut0 = p.hp.copy(), p.ut.copy()
        aut, pairs = automaton_arrays(a), pair_arrays(p)
        nev = K.pair_kinematics(aut, pairs, self.period_x, self.period_rate, self.dt, self._events, self.ledger,
                                schedule=self._schedule)
        if nev:
            ev = self._events[:nev]
            p.ever_linked[ev[p.linked[ev] == 1]] = 1
            touched = np.unique(np.concatenate([p.pi[ev], p.pj[ev]])).astype(np.int64)
            e_old = K.mean_stress_energy(a.lam_eff[touched], a.vol[touched], a.damage[touched],
                                         a.theta[touched])
            self._refresh(touched)
            K.areal_strain(touched, Adjacency(self.adj_start, self.adj_pairs), pairs, a.theta)
            e_new = K.mean_stress_energy(a.lam_eff[touched], a.vol[touched], a.damage[touched],
                                         a.theta[touched])
            self.ledger[K.L_BROKEN] += e_old - e_new
            if log is not None:
                self._log_breaks(ev, hp0, ut0, e_old - e_new)
        if self._dashpot_pairs is not p:
            self._damping = K.damping_kind(p.eta1, p.eta2, p.zeta1, p.zeta2)
            self._dashpot_pairs, self._pairs_have_dashpots = p, self._damping > 0
        tsum = scratch_array(self._buffers, "tsum", (len(a) if self.needs_return or self.needs_stress else 0, 4))
        sums = force_sums(a.force, a.torque, self._dashpot[:, :2], self._dashpot[:, 2], tsum)
        K.clear_force_sums(sums, self._pairs_have_dashpots)
        args = (pairs, sums, self.dt, self.period_rate, self.ledger)
        kw = dict(schedule=self._schedule, damping=self._damping, moving_images=self._period_fn is not None)
        if self.needs_return:
            K.pair_forces(0, aut, *args, **kw)
            K.automaton_response(tsum, a.finv, a.material, self.table, a.area, a.damage,
                                 a.plastic_strain, a.stress, a.stress_intensity, a.mean_stress,
                                 a.return_factor, True, self.ledger)
            centre = np.empty(len(a))
            return_centres(Adjacency(self.adj_start, self.adj_pairs), pairs, aut, centre)
            self._dashpot_wrap = K.pair_forces(1, automaton_arrays(a, mean_stress=centre), *args, **kw)
        else:
            self._dashpot_wrap = K.pair_forces(2 if self.needs_stress else 3, aut, *args, **kw)
            if self.needs_stress:
                K.automaton_response(tsum, a.finv, a.material, self.table, a.area, a.damage,
                                     a.plastic_strain, a.stress, a.stress_intensity, a.mean_stress,
                                     a.return_factor, False, self.ledger)
        self.energy_vol = K.mean_stress_energy(a.lam_eff, a.vol, a.damage, a.theta)
        self._dashpot_pending = int(self._pairs_have_dashpots)
        self._dashpot_dt = self.dt
        if len(self.walls):
            self.energy_wall = wall_forces(self.walls, a.x, a.v, a.size, a.force, self.dt, self.ledger)
        for item in self.interactions:
            item.add_forces(self)
        t2 = _time.perf_counter()
        self.timing["contact_search"] += t1 - t0 - td
        self.timing["forces"] += t2 - t1 + td
        return a.force, a.torque

    def _book_dashpot_half(self):
        """Second half of the last step's dashpot work, at the velocities v^{n+1/2} (THEORY.md T15)."""
        if not self._dashpot_pending:
            return
        self._dashpot_pending = 0
        a = self.aut
        power = dashpot_power(self._dashpot[:, :2], self._dashpot[:, 2], a.v, a.omg, self.period_rate,
                              self._dashpot_wrap)
        self.ledger[K.L_DAMP] += 0.5 * self._dashpot_dt * power

    def break_log(self) -> dict:
        """The bond breaks logged since ``enable_break_log`` (THEORY.md C14), one entry per break:
        ``time`` (s, time of the positions at which the pair broke), ``step`` (steps done then),
        automata ``i``, ``j``, contact point ``x`` (n, 2) (m, ``x_i + q_ij n``, not wrapped into the
        period), released pair energy ``energy`` = ``kn (h - hp)^2/2 + kt ut^2/2`` (J/m) of the
        state before the switch (what the kernel books as ``broken_bonds``), normal displacement
        ``dh`` = h - hp (m), tangential ``ut`` (m); per step with switches: ``step_time``,
        ``step_index``, ``step_many_body`` (many-body energy released by the step's switches, J/m,
        the rest of ``broken_bonds``), ``step_breaks``, ``step_links``."""
        if self._break_log is None:
            raise ValueError("break_log: the break log is off; call enable_break_log() before running")
        ev, st = self._break_log["events"], self._break_log["steps"]
        cat = lambda c, dtype, shape=(0,): np.concatenate([e[c] for e in ev]) if ev else np.zeros(shape, dtype)
        col = lambda c, dtype: np.array([s[c] for s in st], dtype=dtype)
        return {"time": cat(0, np.float64), "step": cat(1, np.int64), "i": cat(2, np.int64),
                "j": cat(3, np.int64), "x": cat(4, np.float64, (0, 2)), "energy": cat(5, np.float64),
                "dh": cat(6, np.float64), "ut": cat(7, np.float64), "step_time": col(0, np.float64),
                "step_index": col(1, np.int64), "step_many_body": col(2, np.float64),
                "step_breaks": col(3, np.int64), "step_links": col(4, np.int64)}

    # ---------------------------------------------------------------- checkpoint state
    STATE_SKIP = ("table", "adj_start", "adj_pairs", "_events", "cell_fraction", "coupled")
    """Numeric attributes left out of :meth:`state`: constants of the build and arrays derived from the pairs."""

    def state(self) -> dict[str, np.ndarray]:
        """The complete state as flat arrays: ``aut/<field>`` and ``pairs/<field>`` (every automaton
        and pair array: positions, velocities, rotations, links, plastic and many-body state,
        tangential springs, stick/slip, break flags, the contact list), the engine's numbers (time,
        step, ledger, kinetic energy, Verlet reference positions ``_x_build``, rebuild count, dt,
        period), ``break_log/<key>`` (:meth:`break_log`, if on) and ``interaction/<k>/<name>`` (the
        ``checkpoint_state()`` of every rigid surface and drive, in their order)."""
        out = {f"aut/{k}": v for k, v in dataclass_state(self.aut).items()}
        out.update({f"pairs/{k}": v for k, v in dataclass_state(self.pairs).items()})
        out.update({f"sim/{k}": v for k, v in attribute_state(self, self.STATE_SKIP).items()})
        out["sim/break_log_enabled"] = np.int8(self._break_log is not None)
        if self._break_log is not None:
            out.update({f"break_log/{k}": v for k, v in self.break_log().items()})
        out["sim/interactions"] = np.array([type(it).__name__ for it in self.interactions], dtype="S")
        for k, item in enumerate(self.interactions):
            if not hasattr(item, "checkpoint_state"):
                raise TypeError(f"interaction {k} ({type(item).__name__}) has no checkpoint_state(): this "
                                f"simulation cannot be checkpointed")
            out.update({f"interaction/{k}/{name}": v for name, v in item.checkpoint_state().items()})
        return out

    def load_state(self, state: dict) -> None:
        """Restore a :meth:`state` into a simulation built identically (same packing, materials,
        boundary sets and interactions); ValueError naming what differs."""
        n = int(np.shape(state["aut/x"])[0])
        if n != len(self.aut):
            raise ValueError(f"load_state: the state has {n} automata, this simulation {len(self.aut)}")
        names = [s.decode() if isinstance(s, bytes) else str(s) for s in np.asarray(state["sim/interactions"]).tolist()]
        have = [type(it).__name__ for it in self.interactions]
        if names != have:
            raise ValueError(f"load_state: the state has interactions {names}, this simulation {have}")
        aut = {k[4:]: v for k, v in state.items() if k.startswith("aut/")}
        for name, value in aut.items():
            old = getattr(self.aut, name)
            value = np.asarray(value)
            if old.shape != value.shape:
                raise ValueError(f"load_state: automaton array {name!r} has shape {value.shape} in the state, "
                                 f"{old.shape} here")
            np.copyto(old, value)
        self.pairs = pairs_from_state({k[6:]: v for k, v in state.items() if k.startswith("pairs/")})
        load_attribute_state(self, {k[4:]: v for k, v in state.items()
                                    if k.startswith("sim/") and k not in ("sim/break_log_enabled", "sim/interactions")},
                             "Simulation.load_state")
        self.adj_start, self.adj_pairs = adjacency(self.pairs.pi, self.pairs.pj, len(self.aut))
        if len(self._events) < len(self.pairs):
            self._events = np.zeros(len(self.pairs), np.int64)
        if int(state["sim/break_log_enabled"]):
            log = {k[10:]: np.asarray(v) for k, v in state.items() if k.startswith("break_log/")}
            events = [(log["time"], log["step"], log["i"], log["j"], log["x"], log["energy"], log["dh"], log["ut"])]
            steps = [(float(a), int(b), float(c), int(d), int(e)) for a, b, c, d, e in
                     zip(log["step_time"], log["step_index"], log["step_many_body"], log["step_breaks"],
                         log["step_links"])]
            self._break_log = {"events": events if len(log["time"]) else [], "steps": steps}
        else:
            self._break_log = None
        for k, item in enumerate(self.interactions):
            prefix = f"interaction/{k}/"
            item.load_checkpoint_state({key[len(prefix):]: v for key, v in state.items() if key.startswith(prefix)})

    # ---------------------------------------------------------------- diagnostics
    def energy(self) -> dict:
        """Energy ledger (J per m of thickness) at the last step: kinetic (leapfrog, translational
        and rotational), elastic (pairs, many-body term, walls), dissipated by channel, external
        work and the balance ``kinetic + elastic + dissipated - external``. Rigid surfaces and
        drives add their kinetic and elastic (contact, spring) energy, their dissipation
        (friction, damping, ``drive_damping``) and their work; ``drive_work`` is the part of the
        external work done by drives and moving rigid surfaces (THEORY.md C6)."""
        L = self.ledger
        kin = float(self.ke[0] + self.ke[1])
        el = float(L[K.L_ELASTIC_PAIR] + self.energy_vol + self.energy_wall)
        diss = {"damping": float(L[K.L_DAMP]), "friction": float(L[K.L_FRICTION]),
                "plasticity": float(L[K.L_PLASTIC]), "broken_bonds": float(L[K.L_BROKEN]),
                "degradation": float(L[K.L_DEGRADATION]), "mass_damping": float(L[K.L_MASSDAMP])}
        work = float(L[K.L_WORK] - L[K.L_WORK_PENDING])
        kin, el, work, drive_work = add_interaction_energies(self.interactions, kin, el, work, diss)
        total_d = sum(diss.values())
        return {"kinetic": kin, "kinetic_translational": float(self.ke[0]),
                "kinetic_rotational": float(self.ke[1]), "elastic": el, "dissipated": diss,
                "external_work": work, "drive_work": drive_work, "total": kin + el + total_d - work}

    def automaton_stress(self) -> np.ndarray:
        """Current stress (sxx, syy, sxy) of every automaton (fabric-corrected Love-Weber, Pa);
        also refreshes ``aut.stress_intensity`` and ``aut.mean_stress``."""
        p, a = self.pairs, self.aut
        tsum = np.zeros((len(a), 4))
        scratch_f = np.zeros_like(a.force)
        scratch_t = np.zeros_like(a.torque)
        scratch_d = np.zeros((len(a), 3))
        ledger = np.zeros(K.N_LEDGER)
        sig, tau = p.sig.copy(), p.tau.copy()
        if self._blocks_for is not p:
            self._pair_blocks()
        K.pair_forces(0, automaton_arrays(a), pair_arrays(p, ut=p.ut.copy(), sig=sig, tau=tau, slip=p.slip.copy()),
                      force_sums(scratch_f, scratch_t, scratch_d[:, :2], scratch_d[:, 2], tsum), self.dt,
                      self.period_rate, ledger, schedule=self._schedule)
        K.automaton_response(tsum, a.finv, a.material, self.table, a.area, a.damage, a.plastic_strain,
                             a.stress, a.stress_intensity, a.mean_stress, a.return_factor, False, ledger)
        return a.stress

    def pair_counts(self) -> dict:
        p = self.pairs
        linked = int(np.sum(p.linked == 1))
        broken = int(np.sum((p.linked == 0) & (p.ever_linked == 1)))
        contact = int(np.sum((p.linked == 0) & (p.h < p.hp)))
        return {"linked": linked, "broken": broken, "unlinked_in_contact": contact, "listed": len(p)}

    def displacement(self, indices=None) -> np.ndarray:
        """Displacement (n, 2) or (k, 2) of all or the given automata from the build's centres
        ``aut.x_ref`` (minimum image along a periodic x); positions written into ``aut.x`` since the
        last step are taken over first (THEORY.md T17)."""
        a = self.aut
        idx = slice(None) if indices is None else np.asarray(indices)
        x, x_ref = a.x[idx], a.x_ref[idx]
        moved = x != x_ref + a.u[idx]
        if np.any(moved):
            a.u[idx] = np.where(moved, x - x_ref, a.u[idx])
        u = a.u[idx].copy()
        u[:, 0] = minimum_image(u[:, 0], self.period_x)
        return u
