"""What the serial and the distributed MCA engines share (``Simulation``, ``DistributedSimulation``).

:class:`Engine` holds the time-step check, the pair geometry, the Verlet rebuild test, the
break-log switches, the bond-break record and the integration step; an engine supplies the
hooks it names (the serial engine's are the identity, the distributed engine's reduce over the
ranks and map local rows to global automaton ids).
"""
from __future__ import annotations

import math
import time
from typing import Callable

import numpy as np

from .integrate import boundary_values, first_nonfinite, leapfrog, verlet_displacement
from .periodic import minimum_image
from .state import clipped_cell_fractions


class NonFiniteStateError(FloatingPointError):
    """The state became non-finite; the simulation keeps the last good state."""

    def __init__(self, step: int, automaton: int, time: float):
        super().__init__(f"non-finite force or velocity at step {step} (t = {time:.6g} s, automaton "
                         f"{automaton}); stopped, the state of step {step - 1} is kept")
        self.step = step
        self.automaton = automaton


def check_engine_options(surface_cells: str, mean_stress: str, skin: float, mass_damping: float) -> None:
    """ValueError naming the engine option that is out of range, and what is allowed."""
    if surface_cells not in ("full", "clipped"):
        raise ValueError(f"surface_cells = {surface_cells!r} must be 'full' or 'clipped'")
    if mean_stress not in ("corrected", "published"):
        raise ValueError(f"mean_stress = {mean_stress!r} must be 'corrected' or 'published'")
    if not (0.0 < skin < 0.7):
        raise ValueError(f"skin = {skin!r} must be in (0, 0.7) (fraction of the automaton size)")
    if not (math.isfinite(mass_damping) and mass_damping >= 0.0):
        raise ValueError(f"mass_damping = {mass_damping!r} must be >= 0 (1/s)")


def clip_surface_cells(aut, pairs, period_x: float) -> np.ndarray:
    """Free-surface automata represent only the part of their Voronoi cell inside the body
    (THEORY.md T12): scale cell area, mass, inertia and the contact width (with the pair
    stiffnesses) of the bonds along the surface by the clipped fractions; returns the cell fractions."""
    frac, wfrac = clipped_cell_fractions(aut.x, pairs.pi, pairs.pj, pairs.linked, period_x)
    aut.area *= frac
    aut.mass *= frac
    aut.inertia *= frac
    aut.vol[:] = aut.area
    lk = pairs.linked == 1
    for name in ("S", "kn", "kt", "kc"):
        getattr(pairs, name)[lk] *= wfrac[lk]
    return frac


def time_function(value) -> Callable[[float], float]:
    """``value`` if it is a function of time, else the constant function ``t -> value``."""
    if callable(value):
        return value
    v = float(value)
    return lambda t: v


class Engine:
    """Base of the MCA engines. Hooks: ``compute_forces()``, ``rebuild_contacts()``,
    ``global_ids(rows)``, ``_global_max(value)`` (the largest over the ranks, collective),
    ``_step_sets()`` (this rank's velocity and force sets for ``integrate.boundary_values``),
    ``_step_flags()`` (the automaton flags the leapfrog reads) and ``_canonical(ev)`` (which of
    the pairs ``ev`` this rank books: each pair once over the ranks)."""

    def _check_dt(self, dt: float) -> float:
        if not (math.isfinite(dt) and dt > 0):
            raise ValueError(f"time step dt = {dt!r} must be positive and finite")
        if dt > self.dt_stable * (1.0 + 1e-12):
            raise ValueError(f"time step dt = {dt:.6g} s exceeds the stable step {self.dt_stable:.6g} s "
                             f"(stiffest pair / smallest mass); use dt <= {self.dt_stable:.6g} s")
        return float(dt)

    def _geometry(self):
        """Pair normals and gaps from the positions: ``n = dx / |dx|``, ``h = |dx| - r0`` (dx the
        minimum image along a periodic x)."""
        p, a = self.pairs, self.aut
        dx = a.x[p.pj] - a.x[p.pi]
        dx[:, 0] = minimum_image(dx[:, 0], self.period_x)
        r = np.hypot(dx[:, 0], dx[:, 1])
        p.nx[:] = dx[:, 0] / r
        p.ny[:] = dx[:, 1] / r
        p.h[:] = r - p.r0

    def _maybe_rebuild(self):
        """Rebuild the contact list once an automaton has moved half the Verlet skin since the last build."""
        a = self.aut
        moved, _ = verlet_displacement(a.x, a.x_ref, a.u, self._x_build, self.period_x)
        if 2.0 * self._global_max(moved) >= self.skin_abs:
            self.rebuild_contacts()

    # ---------------------------------------------------------------- break log
    def enable_break_log(self, enabled: bool = True):
        """Log every bond break (linked -> unlinked) from now on (THEORY.md C14); ``False`` stops
        and drops the log. Costs two pair-array copies per step while enabled, nothing otherwise.
        Distributed: each rank logs the pairs it books, ``break_log`` gathers."""
        self._break_log = {"events": [], "steps": []} if enabled else None

    def break_log_enabled(self) -> bool:
        """True while bond breaks are logged (``enable_break_log``)."""
        return self._break_log is not None

    def clear_break_log(self) -> None:
        """Drop the breaks logged so far and go on logging (a caller that streams the log to a file
        calls it after each ``break_log``, on every rank, so memory holds only the breaks since)."""
        if self._break_log is None:
            raise ValueError("clear_break_log: the break log is off; call enable_break_log() before running")
        self._break_log = {"events": [], "steps": []}

    def _log_breaks(self, ev, hp0, ut0, e_many_body: float):
        """Record the switches ``ev`` of this step that broke a bond: time, step, the pair's global
        ids, contact point, released energy ``kn dh^2 / 2 + kt ut^2 / 2 - kc min(h - hp, 0)^2 / 2``,
        normal and shear opening; and the step's many-body energy change and break / link counts."""
        p, a = self.pairs, self.aut
        canon = self._canonical(ev)
        k = ev[(p.linked[ev] == 0) & canon]
        dh = p.h[k] - hp0[k]
        u = ut0[k]
        point = a.x[p.pi[k]] + p.qi[k][:, None] * np.column_stack([p.nx[k], p.ny[k]])
        n = len(k)
        self._break_log["events"].append((np.full(n, self.time), np.full(n, self.step_count, np.int64),
                                          self.global_ids(p.pi[k]), self.global_ids(p.pj[k]), point,
                                          0.5 * p.kn[k] * dh * dh + 0.5 * p.kt[k] * u * u
                                          - 0.5 * p.kc[k] * np.minimum(p.h[k] - p.hp[k], 0.0) ** 2, dh, u))
        self._break_log["steps"].append((self.time, self.step_count, e_many_body, n, int(np.count_nonzero(canon)) - n))

    # ---------------------------------------------------------------- time stepping
    def step(self):
        """Advance one time step (collective on a distributed engine): forces, boundary values, the
        finiteness check (:class:`NonFiniteStateError` before anything is integrated, so the last
        good state stays), leapfrog (THEORY.md C3), the interactions' own advance."""
        self.compute_forces()
        t0 = time.perf_counter()
        a = self.aut
        velocity_sets, force_sets = self._step_sets()
        boundary_values(a, velocity_sets, force_sets, self.time, self.dt, bool(self._force_sets))
        bad = first_nonfinite(a.force, a.force_ext, a.torque, a.v, a.omg, a.mass, a.inertia, self.dt)
        worst = self._global_max(int(self.global_ids([bad])[0]) if bad >= 0 else -1)
        if worst >= 0:
            raise NonFiniteStateError(self.step_count + 1, int(worst), self.time + self.dt)
        leapfrog(self.dt, a.x, a.x_ref, a.u, a.v, a.rot, a.omg, a.mass, a.inertia, a.force, a.torque,
                 a.force_ext, a.cons, a.vpres, self._step_flags(), self.mass_damping, self.ke, self.ledger)
        for item in self.interactions:
            item.advance(self)
        self.time += self.dt
        self.step_count += 1
        self.timing["integration"] += time.perf_counter() - t0

    def run(self, n_steps: int, every: int = 0, callback: Callable | None = None):
        """Run ``n_steps`` steps; ``callback(sim)`` every ``every`` steps (on every rank)."""
        for s in range(int(n_steps)):
            self.step()
            if every and callback is not None and (s + 1) % every == 0:
                callback(self)
