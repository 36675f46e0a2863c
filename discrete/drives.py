"""Drives of a body, an automata group or a rigid surface (THEORY.md C6).

A drive force F on automata is shared in proportion to their masses (``f_i = F m_i / M``:
the set accelerates uniformly and the drive does no internal work), so its power is
``F . v_G`` with the set's mass-weighted mean velocity v_G. Work is booked like the
leapfrog's: ``W += F^n . (v^{n-1/2} + v^{n+1/2}) dt / 2``, of which ``F^n . v^{n+1/2} dt / 2``
belongs after t_n (pending).

- ``VelocityDrive``: prescribed velocity of an automata set; reaction
  ``R = sum_i m_i (v^{n+1/2} - v^{n-1/2}) / dt - f_i``.
- ``ForceDrive``: applied force F(t), or a pressure p(t) on a face of length L: ``F = p L e``.
- ``SpringDrive``: a point moving at velocity V(t) along ``e`` pulls the target through a
  spring k and a dashpot c: ``F = k (s_p - s_G) + c (V - v_G . e)``, s_p and s_G the
  displacements of the point and of the target's centre of mass along e. Spring energy
  ``k (s_p - s_G)^2 / 2`` is elastic, ``c (V - v_G.e)^2 dt`` goes to ``drive_damping``, the
  work of the point ``F^n (V^{n-1/2} + V^{n+1/2}) dt / 2`` is drive work. Output
  ``reaction``: the force of the spring and dashpot on the target (N/m, along e).

Targets are global automaton indices (the packing's order); on a ``DistributedSimulation`` each
rank drives the target automata it owns and every sum over the target is correctly rounded over
the ranks (``exact_sum``): the drive's force, reaction and work are equal on every rank.
"""
from __future__ import annotations

import math

import numpy as np

from .bodies import automata_of
from .rigid import RigidSurface
from .state import attribute_state, load_attribute_state


def _fn(value, what):
    if callable(value):
        return value
    v = float(value)
    if not math.isfinite(v):
        raise ValueError(f"{what} = {value!r} must be finite")
    return lambda t: v


class _Target:
    """The automata set or rigid surface a drive acts on. Automata by global index; on a distributed
    engine every rank acts on the ones it owns; the sums over the set (mass, momentum) are
    correctly rounded (``sim.exact_sum``), so the drive's quantities are bitwise equal on every rank
    and for any rank count."""

    def __init__(self, body, group, automata, surface):
        self.spec = (body, group, automata, surface)
        self.surface = surface
        self.label = ""

    def attach(self, sim, what):
        body, group, automata, surface = self.spec
        if surface is not None:
            if body is not None or group is not None or automata is not None:
                raise ValueError(f"{what}: give one target (a body, group, automata or a rigid surface)")
            if not isinstance(surface, RigidSurface):
                raise ValueError(f"{what}: surface is {type(surface).__name__}, expected discrete.rigid.RigidSurface")
            if surface not in sim.interactions:
                raise ValueError(f"{what}: rigid surface {surface.name!r} is not part of this simulation "
                                 f"(add it with sim.add_interaction first)")
            self.label = f"surface {surface.name}"
            return
        self.idx, self.label = automata_of(sim, body, group, automata, what)
        self._layout = None
        keep, rows = sim.owned_rows(self.idx)
        self.mass = float(sim.exact_sum(sim.aut.mass[rows[keep]]))

    def _map(self, sim):
        """Owned rows of the target (the order of ``idx`` on one rank) and their ``m_i / M``,
        remapped after the engine renumbered its rows (``sim.layout``)."""
        if self._layout != sim.layout:
            keep, rows = sim.owned_rows(self.idx)
            self._rows = rows[keep]
            self._share = sim.aut.mass[self._rows] / self.mass
            self._layout = sim.layout

    def rows(self, sim) -> np.ndarray:
        self._map(sim)
        return self._rows

    def share(self, sim) -> np.ndarray:
        self._map(sim)
        return self._share

    def velocity(self, sim) -> np.ndarray:
        if self.surface is not None:
            return self.surface.vel.copy()
        return sim.exact_sum(self.share(sim)[:, None] * sim.aut.v[self.rows(sim)])

    def push(self, sim, force):
        if self.surface is not None:
            self.surface.apply(force)
        else:
            sim.aut.force[self.rows(sim)] += np.outer(self.share(sim), force)


class _Stateful:
    """Checkpoint state of a drive: its numeric attributes (work, pending work, forces, spring point)."""

    STATE_SKIP = ("direction", "stiffness", "damping", "length", "mask")

    def checkpoint_state(self) -> dict[str, np.ndarray]:
        return attribute_state(self, self.STATE_SKIP)

    def load_checkpoint_state(self, state: dict) -> None:
        load_attribute_state(self, state, self.name)


class _ForceLike(_Stateful):
    order = 1

    def _book(self, sim, force, v_old, v_new):
        dt = sim.dt
        self.work += float(force @ (0.5 * (v_old + v_new))) * dt
        self.work_pending = float(force @ (0.5 * v_new)) * dt


class ForceDrive(_ForceLike):
    """Applied force ``force=(fx, fy)`` (N/m, floats or functions of time) or ``pressure`` p (Pa,
    float or function of time) on a face of length ``length`` (m; default the x period of a
    periodic packing, else the target's extent across ``direction`` plus one automaton size),
    pushing along ``direction``. Target: one of body, group, automata, surface."""

    def __init__(self, force=None, pressure=None, direction=(0.0, -1.0), length: float | None = None, *,
                 body=None, group=None, automata=None, surface=None, name: str = "force drive"):
        if (force is None) == (pressure is None):
            raise ValueError(f"{name}: give either force=(fx, fy) or pressure")
        self.name = name
        self.target = _Target(body, group, automata, surface)
        e = np.asarray(direction, dtype=np.float64)
        le = float(np.hypot(*e))
        if not (math.isfinite(le) and le > 0):
            raise ValueError(f"{name}: direction {direction!r} must be a non-zero vector")
        self.direction = e / le
        if force is not None:
            if len(force) != 2:
                raise ValueError(f"{name}: force must be (fx, fy), got {force!r}")
            self.force_fn = [_fn(c, f"{name} force component") for c in force]
            self.pressure_fn = None
        else:
            self.pressure_fn = _fn(pressure, f"{name} pressure")
        if length is not None and not (math.isfinite(length) and length > 0):
            raise ValueError(f"{name}: length = {length!r} must be > 0 (m)")
        self.length = length
        self.work = 0.0
        self.work_pending = 0.0
        self.force = np.zeros(2)

    def attach(self, sim):
        self.target.attach(sim, self.name)
        if self.pressure_fn is not None and self.length is None:
            if sim.period_x > 0:
                self.length = sim.period_x
            elif self.target.surface is None:
                rows = self.target.rows(sim)
                across = np.array([-self.direction[1], self.direction[0]])
                s = sim.aut.x[rows] @ across
                hi, neg_lo = sim.reduce(np.array([s.max(), -s.min()]) if len(s) else np.full(2, -np.inf), op="max")
                size_sum, count = sim.exact_sum(np.column_stack([sim.aut.size[rows], np.ones(len(rows))]))
                self.length = float((hi + neg_lo) + size_sum / count)
            else:
                raise ValueError(f"{self.name}: a pressure on a rigid surface needs length")

    def current_force(self, t) -> np.ndarray:
        if self.pressure_fn is not None:
            return self.pressure_fn(t) * self.length * self.direction
        return np.array([fn(t) for fn in self.force_fn])

    def add_forces(self, sim):
        self.force = self.current_force(sim.time)
        self._v_old = self.target.velocity(sim)
        self.target.push(sim, self.force)

    def advance(self, sim):
        self._book(sim, self.force, self._v_old, self.target.velocity(sim))

    @property
    def reaction(self) -> np.ndarray:
        return self.force.copy()

    def energy(self) -> dict:
        w = self.work - self.work_pending
        return {"work": w, "drive_work": w}


class SpringDrive(_ForceLike):
    """A point moving at ``velocity`` V (m/s, float or function of time) along ``direction``
    connected to the target by a spring ``stiffness`` k (N/m per m of thickness) and a dashpot
    ``damping`` c (N s/m per m); target: one of body, group, automata, surface."""

    def __init__(self, stiffness: float, velocity, direction=(1.0, 0.0), damping: float = 0.0, *,
                 body=None, group=None, automata=None, surface=None, name: str = "spring drive"):
        self.name = name
        if not (isinstance(stiffness, (int, float)) and math.isfinite(stiffness) and stiffness > 0):
            raise ValueError(f"{name}: spring stiffness k = {stiffness!r} must be > 0 (N/m per m of thickness)")
        if not (isinstance(damping, (int, float)) and math.isfinite(damping) and damping >= 0):
            raise ValueError(f"{name}: dashpot damping c = {damping!r} must be >= 0 (N s/m per m)")
        e = np.asarray(direction, dtype=np.float64)
        le = float(np.hypot(*e))
        if not (math.isfinite(le) and le > 0):
            raise ValueError(f"{name}: direction {direction!r} must be a non-zero vector")
        self.direction = e / le
        self.stiffness = float(stiffness)
        self.damping = float(damping)
        self.velocity_fn = _fn(velocity, f"{name} velocity")
        self.target = _Target(body, group, automata, surface)
        self.s_point = 0.0
        self.s_target = 0.0
        self.force_along = 0.0
        self.work = 0.0
        self.work_pending = 0.0
        self.dissipated = 0.0
        self.e_spring = 0.0

    def attach(self, sim):
        self.target.attach(sim, self.name)
        self._v_point = float(self.velocity_fn(-0.5 * sim.dt))

    @property
    def extension(self) -> float:
        """Spring extension s_p - s_G (m)."""
        return self.s_point - self.s_target

    @property
    def reaction(self) -> float:
        """Force of the spring and dashpot on the target along ``direction`` (N/m)."""
        return self.force_along

    def add_forces(self, sim):
        v_t = self.target.velocity(sim)
        self._v_old = v_t
        rel = self._v_point - float(v_t @ self.direction)
        ext = self.extension
        self.force_along = self.stiffness * ext + self.damping * rel
        self.e_spring = 0.5 * self.stiffness * ext * ext
        self._rel = rel
        self.target.push(sim, self.force_along * self.direction)

    def advance(self, sim):
        dt = sim.dt
        v_new = self.target.velocity(sim)
        v_point_new = float(self.velocity_fn(sim.time + 0.5 * dt))
        self.dissipated += self.damping * self._rel * self._rel * dt
        self.work += self.force_along * 0.5 * (self._v_point + v_point_new) * dt
        self.work_pending = self.force_along * 0.5 * v_point_new * dt
        self.s_point += v_point_new * dt
        self.s_target += float(v_new @ self.direction) * dt
        self._v_point = v_point_new

    def energy(self) -> dict:
        w = self.work - self.work_pending
        return {"elastic": self.e_spring, "dissipated": {"drive_damping": self.dissipated}, "work": w,
                "drive_work": w}


class VelocityDrive(_Stateful):
    """Prescribed velocity ``(vx, vy)`` (floats or functions of time; ``None`` leaves a component
    free) of an automata set (body, group or automata); ``reaction`` is the force the
    constraint applies to the set (N/m). Its work is in the engine's external work."""

    order = 2

    def __init__(self, vx=None, vy=None, *, body=None, group=None, automata=None, name: str = "velocity drive"):
        if vx is None and vy is None:
            raise ValueError(f"{name}: give at least one of vx, vy")
        self.name = name
        self.components = (vx, vy)
        self.target = _Target(body, group, automata, None)
        self.reaction = np.zeros(2)
        self.work = 0.0
        self.work_pending = 0.0

    def attach(self, sim):
        self.target.attach(sim, self.name)
        vx, vy = self.components
        sim.prescribe_velocity(self.target.idx, vx=vx, vy=vy)
        self.mask = np.array([vx is not None, vy is not None], dtype=float)

    STATE_SKIP = _Stateful.STATE_SKIP + ("_v_old", "_f")

    def add_forces(self, sim):
        rows = self.target.rows(sim)
        self._v_old = sim.aut.v[rows].copy()
        self._f = sim.aut.force[rows].copy()

    def advance(self, sim):
        rows = self.target.rows(sim)
        v_new = sim.aut.v[rows]
        m = sim.aut.mass[rows][:, None]
        r = (m * (v_new - self._v_old) / sim.dt - self._f) * self.mask
        tot = sim.exact_sum(np.column_stack([r, np.sum(r * 0.5 * (self._v_old + v_new), axis=1),
                                             np.sum(r * 0.5 * v_new, axis=1)]))
        self.reaction = tot[:2].copy()
        self.work += float(tot[2]) * sim.dt
        self.work_pending = float(tot[3]) * sim.dt

    def energy(self) -> dict:
        return {"drive_work": self.work - self.work_pending}
