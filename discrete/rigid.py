"""Rigid surfaces with an analytic shape (THEORY.md C4-C5): a line (half-plane), a circle
(cylinder) or a polyline, translated by a prescribed velocity or driven (mass, drives).

An automaton i of size d touches a surface when its penetration ``g = d/2 - dist`` is
positive (``dist``: signed distance of its centre from the surface, positive on the free
side; ``n``: unit normal from the surface towards the centre). Contact width ``S_r = d``
(the automaton's share of a close-packed surface row); the stiffnesses are those of the
automaton's half towards the contact point with the rigid side taking no strain (as ``kc``
and ``kn`` of a pair, T1 with q0 = d/2):

    k_n = S_r M / (d/2) = 2 M,   k_t = S_r 2 G / (d/2) = 4 G      (M = lambda + 2 G)

    F_n = k_n g - eta S_r v_n,   F_t = -k_t u_t (stick-slip of ``friction.stick_slip`` with the
    limit on max(F_n, 0), damping included, or the rate-and-state return of
    ``friction.rate_state_slip``, eq. C10) - eta_t S_r v_t while the contact sticks,
    u_t += [(v_i - V_s).t - omega_i r_c] dt,  torque on i: -r_c F_t  (contact arm r_c = d/2, or 0).

The surface's reaction (force of the automata on it) is ``contact_force``. On a
``DistributedSimulation`` each rank handles the contacts of the automata it owns (the engine's
``own_rows``); the reaction and the contact energy are correctly rounded sums over all ranks
(``exact_sum``), so the surface moves alike on every rank (THEORY.md T-mpi, interactions).
"""
from __future__ import annotations

import math
from typing import Callable

import numpy as np
from numba import njit

from .forces import L_DAMP, L_FRICTION
from .friction import ContactLaw, rate_state_slip, stick_slip
from .materials import G, KMOD
from .periodic import image
from .state import attribute_state, load_attribute_state

LINE, CIRCLE, POLYLINE = 0, 1, 2
KIND_NAMES = {LINE: "line", CIRCLE: "circle", POLYLINE: "polyline"}


@njit(cache=True)
def surface_distance(kind, geom, ox, oy, px, py, period_x):
    """Signed distance of the point (px, py) from the surface translated by (ox, oy) (positive
    on the free side) and the unit normal towards the point; periodic x: minimum image about
    the reference point ``geom[0:2]``."""
    if kind == 0:
        nx = geom[2]
        ny = geom[3]
        return (px - geom[0] - ox) * nx + (py - geom[1] - oy) * ny, nx, ny
    rx = px - geom[0] - ox
    rx -= period_x * image(rx, period_x)
    ry = py - geom[1] - oy
    if kind == 1:
        r = math.sqrt(rx * rx + ry * ry)
        if r > 0.0:
            return r - geom[2], rx / r, ry / r
        return -geom[2], 0.0, 1.0
    nv = int(geom[2])
    best = 1e300
    bs = 0
    bt = 0.0
    bcx = 0.0
    bcy = 0.0
    for s in range(nv - 1):
        ax = geom[3 + 2 * s]
        ay = geom[4 + 2 * s]
        ex = geom[5 + 2 * s] - ax
        ey = geom[6 + 2 * s] - ay
        t = ((rx - ax) * ex + (ry - ay) * ey) / (ex * ex + ey * ey)
        t = min(max(t, 0.0), 1.0)
        cx = ax + t * ex
        cy = ay + t * ey
        d2 = (rx - cx) ** 2 + (ry - cy) ** 2
        if d2 < best:
            best = d2
            bs = s
            bt = t
            bcx = cx
            bcy = cy
    ex = geom[5 + 2 * bs] - geom[3 + 2 * bs]
    ey = geom[6 + 2 * bs] - geom[4 + 2 * bs]
    le = math.sqrt(ex * ex + ey * ey)
    pnx = ey / le
    pny = -ex / le
    if bt >= 1.0 and bs < nv - 2:
        fx = geom[7 + 2 * bs] - geom[5 + 2 * bs]
        fy = geom[8 + 2 * bs] - geom[6 + 2 * bs]
        lf = math.sqrt(fx * fx + fy * fy)
        pnx += fy / lf
        pny -= fx / lf
    dx = rx - bcx
    dy = ry - bcy
    dist = math.sqrt(best)
    side = 1.0 if dx * pnx + dy * pny >= 0.0 else -1.0
    if dist > 0.0:
        return side * dist, side * dx / dist, side * dy / dist
    lp = math.sqrt(pnx * pnx + pny * pny)
    return 0.0, pnx / lp, pny / lp


@njit(cache=True)
def penetrations(kind, geom, ox, oy, x, d, period_x):
    """Penetration ``d/2 - dist`` of every automaton."""
    out = np.empty(x.shape[0])
    for i in range(x.shape[0]):
        dist, _, _ = surface_distance(kind, geom, ox, oy, x[i, 0], x[i, 1], period_x)
        out[i] = 0.5 * d[i] - dist
    return out


@njit(cache=True)
def rigid_contact_forces(kind, geom, ox, oy, vsx, vsy, period_x, dt, cand, x, v, omg, d, kn, kt,
                         mus, muk, vw, eta, eta_t, ut, slip, f, trq, fn_out, ft_out, gap_out, nrm_out,
                         vt_out, ledger, arm, rs, theta, vs_out, fd_out, res_out):
    """Contact forces of the candidate automata ``cand`` (eqs C4-C5) added to ``f``/``trq``;
    returns (Fx, Fy, elastic energy): the force of the automata on the surface and the
    contact energy ``sum k_n g^2/2 + k_t u_t^2/2`` of these candidates, summed in candidate order;
    ``res_out`` (m, 3) gets each candidate's terms (force on the surface, energy), which
    ``RigidSurface`` sums over all ranks with ``exact_sum``. ``arm``: contact arm r_c / d; ``rs``: the
    rate-and-state row of ``ContactLaw.friction_params`` (rs[0] = 0: Coulomb), ``theta`` the
    state of every candidate (reset to rs[6] when its contact opens), ``vs_out`` its slip rate.
    Dashpot work: the first half ``-(f_dn v_n + f_dt v_t) dt / 2`` at the velocities of the
    forces, v^{n-1/2}; the dashpot forces go to ``fd_out`` (normal, tangential) for the second
    half at v^{n+1/2} (:func:`rigid_dashpot_power`, THEORY.md T15)."""
    fsx = 0.0
    fsy = 0.0
    energy = 0.0
    for c in range(cand.shape[0]):
        i = cand[c]
        dist, nx, ny = surface_distance(kind, geom, ox, oy, x[i, 0], x[i, 1], period_x)
        g = 0.5 * d[i] - dist
        gap_out[c] = -g
        nrm_out[c, 0] = nx
        nrm_out[c, 1] = ny
        if g <= 0.0:
            if ut[c] != 0.0 or slip[c] != 0:
                ledger[L_FRICTION] += 0.5 * kt[c] * ut[c] * ut[c]
                ut[c] = 0.0
                slip[c] = 0
            if rs[0] > 0.0:
                theta[c] = rs[6]
            vs_out[c] = 0.0
            fn_out[c] = 0.0
            ft_out[c] = 0.0
            vt_out[c] = 0.0
            fd_out[c, 0] = 0.0
            fd_out[c, 1] = 0.0
            res_out[c, 0] = 0.0
            res_out[c, 1] = 0.0
            res_out[c, 2] = 0.0
            continue
        tx = -ny
        ty = nx
        rvx = v[i, 0] - vsx
        rvy = v[i, 1] - vsy
        vn = rvx * nx + rvy * ny
        vt = rvx * tx + rvy * ty - omg[i] * arm * d[i]
        fdn = -eta * d[i] * vn
        ledger[L_DAMP] += 0.5 * eta * d[i] * vn * vn * dt
        fn = kn[c] * g + fdn
        u_trial = ut[c] + vt * dt
        if rs[0] > 0.0:
            u1, s1, e_fric, th1, vslip = rate_state_slip(ut[c], u_trial, kt[c], max(fn, 0.0), dt, theta[c], rs[1],
                                                         rs[2], rs[3], rs[4], rs[5])
            theta[c] = th1
            vs_out[c] = vslip
        else:
            u1, s1, e_fric = stick_slip(ut[c], u_trial, kt[c], max(fn, 0.0), mus, muk, vw, vt, slip[c])
            vs_out[c] = (u_trial - u1) / dt
        ut[c] = u1
        slip[c] = s1
        ledger[L_FRICTION] += e_fric
        ftan = -kt[c] * u1
        fd_out[c, 0] = fdn
        fd_out[c, 1] = 0.0
        if s1 == 0 and eta_t > 0.0:
            fd_out[c, 1] = -eta_t * d[i] * vt
            ftan += fd_out[c, 1]
            ledger[L_DAMP] += 0.5 * eta_t * d[i] * vt * vt * dt
        fx = fn * nx + ftan * tx
        fy = fn * ny + ftan * ty
        f[i, 0] += fx
        f[i, 1] += fy
        trq[i] -= arm * d[i] * ftan
        res_out[c, 0] = -fx
        res_out[c, 1] = -fy
        res_out[c, 2] = 0.5 * kn[c] * g * g + 0.5 * kt[c] * u1 * u1
        fsx += res_out[c, 0]
        fsy += res_out[c, 1]
        energy += res_out[c, 2]
        fn_out[c] = fn
        ft_out[c] = ftan
        vt_out[c] = vt
    return fsx, fsy, energy


@njit(cache=True)
def rigid_dashpot_power(cand, fd, nrm, v, omg, d, arm, vsx, vsy):
    """Power ``-sum_c (f_dn v_n + f_dt v_t)`` dissipated by the contact dashpots ``fd`` of the last
    step at the current velocities (automata v^{n+1/2}, surface ``vsx, vsy``), with the last step's
    normals ``nrm`` (THEORY.md T15: the second half of the dashpot work)."""
    e = 0.0
    for c in range(cand.shape[0]):
        if fd[c, 0] == 0.0 and fd[c, 1] == 0.0:
            continue
        i = cand[c]
        nx = nrm[c, 0]
        ny = nrm[c, 1]
        rvx = v[i, 0] - vsx
        rvy = v[i, 1] - vsy
        vn = rvx * nx + rvy * ny
        vt = -rvx * ny + rvy * nx - omg[i] * arm * d[i]
        e -= fd[c, 0] * vn + fd[c, 1] * vt
    return e


def _component(value) -> Callable[[float], float] | None:
    if value is None:
        return None
    if callable(value):
        return value
    v = float(value)
    if not math.isfinite(v):
        raise ValueError(f"rigid surface velocity component {value!r} must be finite")
    return lambda t: v


class RigidSurface:
    """A rigid surface in contact with the automata through ``law`` (eqs C4-C5).

    Build with ``line``, ``circle`` or ``polyline``. Motion: ``velocity=(vx, vy)`` prescribes
    the components given (floats or functions of time, m/s); a component left ``None`` is free
    and needs ``mass`` (kg per m of thickness): it moves under the contact force and the
    drives acting on the surface. Without velocity and mass the surface is fixed.
    ``stiffness_scale`` multiplies k_n and k_t (1: the automaton side, eq. C4; larger values
    remove the compliance of the automaton half outside a clipped body, at a smaller stable step).
    ``contact_arm``: distance r_c of the tangential contact point from the automaton centre, in
    units of d: 0.5 (default, the disc surface, eq. C4) or 0 (the centre, on the body-clipped
    surface of T12: no contact torque, the automaton rotation does not move the contact point;
    THEORY.md C9). ``set_law`` changes the contact law during a run.
    Outputs: ``contact_force`` (force of the automata on the surface, N/m), ``drive_force``
    (force the prescribed motion applies), ``displacement``, ``velocity``, per-contact arrays
    ``candidates``, ``fn``, ``ft``, ``gap``, ``normal``, ``slip``, ``vt`` (tangential velocity of
    the contact point), ``slip_rate`` (its slip part, m/s) and ``state`` (rate-and-state theta, s).
    """

    order = 0

    def __init__(self, kind: int, geometry, law: ContactLaw, velocity=(None, None), mass: float | None = None,
                 name: str | None = None, overlap_tolerance: float = 0.02, stiffness_scale: float = 1.0,
                 contact_arm: float = 0.5):
        if not isinstance(law, ContactLaw):
            raise ValueError(f"rigid surface: law is {type(law).__name__}, expected discrete.friction.ContactLaw")
        self.kind = int(kind)
        self.geom = np.ascontiguousarray(geometry, dtype=np.float64)
        self.law = law
        self.name = name or KIND_NAMES[self.kind]
        if velocity is None:
            velocity = (None, None)
        self.velocity_fn = [_component(c) for c in velocity]
        free = [fn is None for fn in self.velocity_fn]
        if mass is None:
            if any(free) and any(fn is not None for fn in self.velocity_fn):
                raise ValueError(f"rigid surface {self.name!r}: a free velocity component needs a mass")
            if all(free):
                self.velocity_fn = [lambda t: 0.0, lambda t: 0.0]
        elif not (math.isfinite(mass) and mass > 0.0):
            raise ValueError(f"rigid surface {self.name!r}: mass = {mass!r} must be > 0 (kg per m)")
        self.mass = mass
        if not (math.isfinite(stiffness_scale) and stiffness_scale > 0.0):
            raise ValueError(f"rigid surface {self.name!r}: stiffness_scale = {stiffness_scale!r} must be > 0")
        self.stiffness_scale = float(stiffness_scale)
        if not (isinstance(contact_arm, (int, float)) and 0.0 <= contact_arm <= 0.5):
            raise ValueError(f"rigid surface {self.name!r}: contact_arm = {contact_arm!r} must be in [0, 0.5] "
                             f"(distance of the contact point from the automaton centre in units of d)")
        self.contact_arm = float(contact_arm)
        self._rs = law.friction_params()
        self.overlap_tolerance = float(overlap_tolerance)
        self.offset = np.zeros(2)
        self.vel = np.zeros(2)
        self.contact_force = np.zeros(2)
        self.drive_force = np.zeros(2)
        self.applied_force = np.zeros(2)
        self.e_contact = 0.0
        self.kinetic = 0.0
        self.work = 0.0
        self.work_pending = 0.0
        self.sim = None

    # ---------------------------------------------------------------- shapes
    @classmethod
    def line(cls, point, normal, law: ContactLaw, **kw) -> "RigidSurface":
        """Half-plane bounded by the line through ``point``; ``normal`` points from the solid
        to the free side (towards the automata)."""
        n = np.asarray(normal, dtype=np.float64)
        ln = float(np.hypot(*n))
        if not (math.isfinite(ln) and ln > 0.0):
            raise ValueError(f"rigid line: normal {normal!r} must be a non-zero vector")
        return cls(LINE, [point[0], point[1], n[0] / ln, n[1] / ln], law, **kw)

    @classmethod
    def circle(cls, centre, radius: float, law: ContactLaw, **kw) -> "RigidSurface":
        """Rigid disc (a cylinder in plane strain) of the given radius; automata outside it."""
        if not (math.isfinite(radius) and radius > 0.0):
            raise ValueError(f"rigid circle: radius = {radius!r} must be > 0 (m)")
        return cls(CIRCLE, [centre[0], centre[1], radius], law, **kw)

    @classmethod
    def polyline(cls, vertices, law: ContactLaw, **kw) -> "RigidSurface":
        """Open polyline; the solid lies to the left of the path from the first vertex to the
        last (a punch pressing down: vertices from left to right along its face)."""
        v = np.asarray(vertices, dtype=np.float64)
        if v.ndim != 2 or v.shape[1] != 2 or len(v) < 2:
            raise ValueError("rigid polyline: give at least 2 vertices as (x, y) pairs")
        if np.any(np.hypot(*np.diff(v, axis=0).T) <= 0.0):
            raise ValueError("rigid polyline: consecutive vertices must differ")
        ref = 0.5 * (v.min(axis=0) + v.max(axis=0))
        return cls(POLYLINE, np.concatenate([ref, [len(v)], (v - ref).ravel()]), law, **kw)

    # ---------------------------------------------------------------- engine hooks
    def attach(self, sim):
        """Join ``sim`` (collective on a distributed engine): the initial penetration check over all
        automata, the stable-step row ``(k_n + 3 k_t)/m`` (T11), the damping check, the candidates."""
        self.sim = sim
        a = sim.aut
        own = sim.own_rows
        kn = 2.0 * self.stiffness_scale * sim.table[a.material[own], KMOD]
        kt = 4.0 * self.stiffness_scale * sim.table[a.material[own], G]
        pen = penetrations(self.kind, self.geom, 0.0, 0.0, a.x[own], a.size[own], sim.period_x)
        size = a.size[own]
        bad = np.flatnonzero(pen > self.overlap_tolerance * size)
        g, ratio, body, depth, d = sim.gather_sorted(sim.global_ids(own[bad]), pen[bad] / size[bad],
                                                     a.body[own[bad]], pen[bad], size[bad])
        if len(g):
            k = int(np.argmax(ratio))
            raise ValueError(f"rigid surface {self.name!r} starts inside the packing: {len(g)} automata "
                             f"penetrate it beyond {self.overlap_tolerance:g} d, the deepest automaton {g[k]} "
                             f"(body {body[k]}) by {depth[k]:.6g} m (size {d[k]:.6g} m)")
        row = float(sim.reduce(np.max(kn + 3.0 * kt) if len(own) else 0.0, op="max"))
        sim.extra_wall_stiffness = max(sim.extra_wall_stiffness, row)
        sim.stiffness_changed()
        self._check_damping(self.law)
        self.cand = np.zeros(0, np.int64)
        self.cand_gid = np.zeros(0, np.int64)
        self.dashpot_pending, self.dashpot_dt = 0, 0.0
        self.ut = np.zeros(0)
        self.slip = np.zeros(0, np.int8)
        self.state = np.zeros(0)
        self._layout = sim.layout
        self._rebuild()

    CANDIDATE_ARRAYS = ("ut", "slip", "state", "kn", "kt", "fn", "ft", "gap", "vt", "slip_rate", "normal",
                        "dashpot_force", "resultant_rows")
    """Per-candidate arrays (besides ``cand``): they follow their automaton to its owner."""

    def _take_owned(self, sim, gids, values: dict):
        """Keep the candidates ``gids`` (global, increasing) owned by this rank, with their rows."""
        keep, rows = sim.owned_rows(gids)
        self.cand = np.asarray(rows, np.int64)[keep]
        self.cand_gid = np.asarray(gids, np.int64)[keep]
        for name, v in values.items():
            setattr(self, name, np.ascontiguousarray(np.asarray(v)[keep]))
        self._layout = sim.layout

    def _follow_layout(self, sim):
        """After the engine renumbered its rows (a distributed rebuild: automata migrate), every
        candidate's history goes to the rank owning its automaton (collective)."""
        names = self.CANDIDATE_ARRAYS
        g, *vals = sim.gather_sorted(self.cand_gid, *(getattr(self, k) for k in names))
        self._take_owned(sim, g, dict(zip(names, vals)))

    def _rebuild(self):
        sim, a = self.sim, self.sim.aut
        own = sim.own_rows
        pen = penetrations(self.kind, self.geom, self.offset[0], self.offset[1], a.x[own], a.size[own], sim.period_x)
        new = own[pen > -sim.skin_abs].astype(np.int64)
        ut = np.zeros(len(new))
        slip = np.zeros(len(new), np.int8)
        state = np.full(len(new), self._rs[6])
        if len(self.cand):
            pos = np.minimum(np.searchsorted(self.cand, new), len(self.cand) - 1)
            found = self.cand[pos] == new
            ut[found] = self.ut[pos[found]]
            slip[found] = self.slip[pos[found]]
            state[found] = self.state[pos[found]]
            lost = np.setdiff1d(np.arange(len(self.cand)), pos[found])
            sim.ledger[L_FRICTION] += float(np.sum(0.5 * self.kt[lost] * self.ut[lost] ** 2)) if len(lost) else 0.0
        self.cand, self.ut, self.slip, self.state = new, ut, slip, state
        self.cand_gid = sim.global_ids(new)
        self.kn = 2.0 * self.stiffness_scale * sim.table[a.material[new], KMOD]
        self.kt = 4.0 * self.stiffness_scale * sim.table[a.material[new], G]
        m = len(new)
        self.fn, self.ft, self.gap, self.vt = np.zeros(m), np.zeros(m), np.zeros(m), np.zeros(m)
        self.slip_rate = np.zeros(m)
        self.normal = np.zeros((m, 2))
        self.dashpot_force = np.zeros((m, 2))
        self.resultant_rows = np.zeros((m, 3))
        self._offset_build = self.offset.copy()
        self._rebuilds_seen = sim.rebuilds
        if self.mass is None:
            return
        m, size_sum, k_sum = sim.reduce(np.array([m, float(np.sum(sim.aut.size[new])),
                                                  float(np.sum(self.kn + self.kt))]))
        m = int(m)
        if m:
            c_sum = max(self.law.damping_normal, self.law.damping_tangential) * size_sum
            if c_sum * sim.dt / self.mass > 1.0:
                raise ValueError(f"rigid surface {self.name!r}: mass {self.mass:g} kg/m is too small for its contact "
                                 f"damping with {m} candidates (needs mass >= {c_sum * sim.dt:.6g} kg/m)")
            omega = math.sqrt(k_sum / self.mass)
            if sim.dt > 2.0 / omega:
                raise ValueError(f"rigid surface {self.name!r}: mass {self.mass:g} kg/m is too small for the "
                                 f"time step {sim.dt:.6g} s with {m} contact candidates (stable needs mass >= "
                                 f"{k_sum * sim.dt ** 2 / 4.0:.6g} kg/m)")

    @property
    def candidates(self) -> np.ndarray:
        return self.cand

    @property
    def displacement(self) -> np.ndarray:
        return self.offset.copy()

    @property
    def velocity(self) -> np.ndarray:
        return self.vel.copy()

    def in_contact(self) -> np.ndarray:
        """Mask of the candidates in contact (penetration > 0)."""
        return self.gap < 0.0

    OUTPUT_ARRAYS = ("fn", "ft", "gap", "normal", "slip", "vt", "slip_rate", "state", "ut")

    def contacts(self) -> dict[str, np.ndarray]:
        """The candidates of all ranks in global-index order (collective on a distributed engine):
        ``cand`` (global automaton indices, the serial rows) and :data:`OUTPUT_ARRAYS`."""
        g, *vals = self.sim.gather_sorted(self.cand_gid, *(getattr(self, k) for k in self.OUTPUT_ARRAYS))
        return {"cand": g, **dict(zip(self.OUTPUT_ARRAYS, vals))}

    def add_forces(self, sim):
        if sim.layout != self._layout:
            self._follow_layout(sim)
        self._book_dashpot_half(sim)
        moved = float(np.hypot(*(self.offset - self._offset_build)))
        if sim.rebuilds != self._rebuilds_seen or 2.0 * moved >= sim.skin_abs:
            self._rebuild()
        a, law = sim.aut, self.law
        rigid_contact_forces(self.kind, self.geom, self.offset[0], self.offset[1], self.vel[0], self.vel[1],
                             sim.period_x, sim.dt, self.cand, a.x, a.v, a.omg, a.size, self.kn, self.kt,
                             law.mu_static, law.mu_kinetic, law.weakening_velocity, law.damping_normal,
                             law.damping_tangential, self.ut, self.slip, a.force, a.torque, self.fn, self.ft,
                             self.gap, self.normal, self.vt, sim.ledger, self.contact_arm, self._rs, self.state,
                             self.slip_rate, self.dashpot_force, self.resultant_rows)
        self.dashpot_pending = int(law.damping_normal > 0.0 or law.damping_tangential > 0.0)
        self.dashpot_dt = sim.dt
        fx, fy, e = sim.exact_sum(self.resultant_rows)
        self.contact_force[:] = (fx, fy)
        self.e_contact = float(e)
        self.applied_force[:] = 0.0

    def _book_dashpot_half(self, sim):
        """Second half of the last step's contact dashpot work, at v^{n+1/2} (THEORY.md T15)."""
        if not self.dashpot_pending:
            return
        self.dashpot_pending = 0
        a = sim.aut
        power = rigid_dashpot_power(self.cand, self.dashpot_force, self.normal, a.v, a.omg, a.size,
                                    self.contact_arm, self.vel[0], self.vel[1])
        sim.ledger[L_DAMP] += 0.5 * self.dashpot_dt * power

    def _check_damping(self, law):
        sim, a = self.sim, self.sim.aut
        own = sim.own_rows
        local = np.max(max(law.damping_normal, law.damping_tangential) * a.size[own] / a.mass[own]) if len(own) else 0.0
        ratio = float(sim.reduce(local, op="max")) * sim.dt
        if ratio > 1.0:
            raise ValueError(f"rigid surface {self.name!r}: contact damping_normal = {law.damping_normal:g} "
                             f"Pa s/m is too large for the explicit step (eta d dt / m = {ratio:.3g} > 1); use "
                             f"damping_normal <= {law.damping_normal / ratio:.4g} Pa s/m")

    def set_law(self, law: ContactLaw):
        """Replace the contact law; the tangential history (u_t, stick/slip, state) restarts:
        the stick-spring energy is booked as friction (as for an opening contact), theta = theta0."""
        if not isinstance(law, ContactLaw):
            raise ValueError(f"rigid surface {self.name!r}: law is {type(law).__name__}, expected "
                             f"discrete.friction.ContactLaw")
        if self.sim is not None:
            self._check_damping(law)
        self.law = law
        self._rs = law.friction_params()
        if self.sim is not None:
            self.sim.ledger[L_FRICTION] += float(np.sum(0.5 * self.kt * self.ut ** 2))
            self.ut[:] = 0.0
            self.slip[:] = 0
            self.state[:] = self._rs[6]

    def apply(self, force):
        """Add a drive force (N/m) acting on the surface in this step."""
        self.applied_force += force

    def advance(self, sim):
        dt = sim.dt
        th = sim.time + 0.5 * dt
        total = self.contact_force + self.applied_force
        w = 0.0
        w_new = 0.0
        kin = 0.0
        for c in range(2):
            vo = self.vel[c]
            fn = self.velocity_fn[c]
            if fn is not None:
                vn = float(fn(th))
                inertia = self.mass * (vn - vo) / dt if self.mass is not None else 0.0
                reaction = inertia - total[c]
                self.drive_force[c] = reaction
                w += reaction * 0.5 * (vo + vn) * dt
                w_new += reaction * 0.5 * vn * dt
            else:
                vn = vo + dt * total[c] / self.mass
                self.drive_force[c] = 0.0
            if self.mass is not None:
                kin += 0.5 * self.mass * vo * vn
            self.vel[c] = vn
            self.offset[c] += dt * vn
        self.work += w
        self.work_pending = w_new
        self.kinetic = kin

    def energy(self) -> dict:
        w = self.work - self.work_pending
        return {"kinetic": self.kinetic, "elastic": self.e_contact, "work": w, "drive_work": w}

    STATE_SKIP = ("kind", "geom", "_rs", "mass", "stiffness_scale", "contact_arm", "overlap_tolerance", "cand_gid",
                  "_layout")

    def checkpoint_state(self) -> dict[str, np.ndarray]:
        """Motion (offset, velocity), forces, work, and the contact list with its tangential history
        (candidates, u_t, stick/slip, rate-and-state theta ``state``, Verlet reference offset), as arrays;
        the candidates of all ranks in global-index order, ``cand`` their global indices (the serial
        engine's rows), so that the state does not depend on the rank count (collective)."""
        names = self.CANDIDATE_ARRAYS
        out = attribute_state(self, self.STATE_SKIP + ("cand",) + names)
        g, *vals = self.sim.gather_sorted(self.cand_gid, *(getattr(self, k) for k in names))
        out["cand"] = g
        out.update({k: np.array(v) for k, v in zip(names, vals)})
        return out

    def load_checkpoint_state(self, state: dict) -> None:
        """Restore a :meth:`checkpoint_state` (the surface built and attached identically): every
        rank keeps the candidates it owns."""
        what = f"rigid surface {self.name!r}"
        state = {k: v for k, v in state.items() if k not in ("cand_gid", "_layout")}
        if "cand" not in state:
            raise ValueError(f"{what}: the state has no contact candidates 'cand'")
        g = np.asarray(state.pop("cand"), np.int64)
        values = {}
        for name in self.CANDIDATE_ARRAYS:
            old = getattr(self, name)
            if name in state:
                values[name] = np.asarray(state.pop(name)).astype(old.dtype)
            else:
                values[name] = np.zeros((len(g),) + old.shape[1:], old.dtype)
            if len(values[name]) != len(g):
                raise ValueError(f"{what}: the state has {len(values[name])} rows of {name!r} for {len(g)} candidates")
        load_attribute_state(self, state, what)
        self._take_owned(self.sim, g, values)

    def describe(self) -> dict:
        return {"name": self.name, "kind": KIND_NAMES[self.kind], "geometry": self.geom.tolist(),
                "law": self.law.as_dict(), "mass": self.mass, "contact_width": "automaton size d",
                "normal_stiffness": f"{2.0 * self.stiffness_scale:g} (lambda + 2 G) per contact (N/m)",
                "tangential_stiffness": f"{4.0 * self.stiffness_scale:g} G per contact (N/m)",
                "contact_arm": f"{self.contact_arm:g} d"}
