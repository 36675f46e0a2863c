"""Contact law of unlinked automata and of rigid surfaces (THEORY.md C2-C3, C10).

Normal part: the MCA response in compression only, ``F_n = kc h`` for ``h < 0`` (unlinked
pairs, eq. C2) or ``F_n = k_n g`` for a penetration ``g > 0`` of a rigid surface (eq. C4).
Tangential part: an elastic stick spring ``F_t = kt u_t`` on the accumulated tangential
displacement, limited by Coulomb friction with a static and a kinetic coefficient:

    stick: |F_t| <= mu_s F_n,  slip: F_t = mu_k(v) F_n sign(u_t),
    mu_k(v) = mu_k + (mu_s - mu_k) exp(-|v| / v_w)        (v_w > 0: velocity weakening)

A sticking contact slips when the trial force exceeds ``mu_s F_n``; a slipping contact
sticks again when the trial force is below the kinetic limit and the slip velocity no longer
has the sign of ``u_t`` (the slip stopped or reversed). With the displacement u_0 before the
step, the trial ``u_0 + v_t dt`` and the returned u, the frictional dissipation (ledger
channel ``friction``) is the leapfrog work of the tangential force minus the change of the
spring energy, ``kt (u_0 + u)(u_trial - u_0)/2 - kt (u^2 - u_0^2)/2 = kt (u_0 + u)(u_trial - u)/2``
(THEORY.md C3: zero while sticking, so a sticking contact is conservative in the ledger).

Rate-and-state option (``ContactLaw(rate_state=RateState(...))``, eq. C10): the stick spring
in series with a Dieterich-Ruina slider, regularised at V -> 0 (Rice and Ben-Zion),

    F_t = F_n mu(V, theta),  mu = a asinh(V / (2 V0) exp(psi / a)),  psi = mu0 + b ln(V0 theta / D_c),
    d theta / dt = 1 - |V| theta / D_c  (aging law),

solved per step for the slip increment ``V dt`` with theta from the start of the step, then
theta advanced exactly for that V; the same dissipation formula.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit


def _positive(owner: str, name: str, value, upper: float = math.inf, zero: bool = False):
    ok = isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
    if not ok or not ((value >= 0.0) if zero else (value > 0.0)) or value > upper:
        bound = ">= 0" if zero else "> 0"
        limit = f" and <= {upper:g}" if math.isfinite(upper) else ""
        raise ValueError(f"{owner} field {name!r} = {value!r} must be a finite number {bound}{limit}")


@dataclass(frozen=True)
class RateState:
    """Dieterich-Ruina rate-and-state friction with the aging law, regularised at V -> 0
    (THEORY.md C10): ``mu = a asinh(V / (2 V0) exp(psi / a))``, ``psi = mu0 + b ln(V0 theta / D_c)``,
    ``d theta/dt = 1 - |V| theta / D_c``; for ``V >> V0 exp(-psi/a)``
    ``mu = mu0 + a ln(V/V0) + b ln(V0 theta/D_c)``, steady state ``mu0 + (a - b) ln(V/V0)``.

    mu0: reference friction at V0 in steady state, in (0, 10]. a: direct-effect coefficient,
    in (0, 1] (a > 0: the slip rate is a single-valued function of the force). b: evolution
    coefficient, in [0, 1] (0: rate dependence only; b > a: velocity weakening, stable sliding
    needs a contact stiffness above (b - a) F_n / D_c). d_c: state evolution distance (m, > 0).
    v0: reference slip rate (m/s, > 0). theta0: state of a contact when it closes (s, > 0);
    default D_c / V0 (steady state at V0).
    """

    mu0: float = 0.6
    a: float = 0.01
    b: float = 0.015
    d_c: float = 1e-5
    v0: float = 1e-6
    theta0: float | None = None

    def __post_init__(self):
        _positive("rate-state", "mu0", self.mu0, 10.0)
        _positive("rate-state", "a", self.a, 1.0)
        _positive("rate-state", "b", self.b, 1.0, zero=True)
        _positive("rate-state", "d_c", self.d_c)
        _positive("rate-state", "v0", self.v0)
        if self.theta0 is None:
            object.__setattr__(self, "theta0", self.d_c / self.v0)
        _positive("rate-state", "theta0", self.theta0)

    def friction(self, speed, theta):
        """Regularised mu(V, theta) of eq. C10."""
        v = np.abs(np.asarray(speed, dtype=np.float64))
        psi = self.mu0 + self.b * np.log(self.v0 * np.asarray(theta, dtype=np.float64) / self.d_c)
        return self.a * np.arcsinh(v / (2.0 * self.v0) * np.exp(psi / self.a))

    def steady_state(self, speed):
        """mu_ss(V) = mu0 + (a - b) ln(V/V0) (the unregularised form, V > 0)."""
        return self.mu0 + (self.a - self.b) * np.log(np.asarray(speed, dtype=np.float64) / self.v0)

    def state_at(self, time, speed, theta_start):
        """Aging law at constant slip rate V: ``theta_ss + (theta_start - theta_ss) exp(-V t / D_c)``,
        ``theta_ss = D_c / V``."""
        t = np.asarray(time, dtype=np.float64)
        ss = self.d_c / abs(speed)
        return ss + (theta_start - ss) * np.exp(-abs(speed) * t / self.d_c)

    def params(self) -> np.ndarray:
        """Parameter row read by the kernels: (1, mu0, a, b, d_c, v0, theta0)."""
        return np.array([1.0, self.mu0, self.a, self.b, self.d_c, self.v0, self.theta0])

    def as_dict(self) -> dict:
        return {"mu0": self.mu0, "a": self.a, "b": self.b, "d_c": self.d_c, "v0": self.v0, "theta0": self.theta0}


COULOMB_PARAMS = np.zeros(7)


@dataclass(frozen=True)
class ContactLaw:
    """Friction and adhesion of an interface (between two bodies, or a body and a rigid surface).

    mu_static, mu_kinetic: Coulomb coefficients, ``mu_static >= mu_kinetic >= 0``.
    weakening_velocity: v_w (m/s) of ``mu_k(v) = mu_k + (mu_s - mu_k) exp(-|v|/v_w)``; 0 gives
    the step law (mu_s at rest, mu_k while slipping).
    adhesion_stress: compressive pair stress (Pa, > 0) above which an inter-body pair links
    (micro-welding); 0 (default) keeps inter-body pairs contact-only. Not used by rigid surfaces.
    damping_normal: viscous normal contact stress coefficient (Pa s/m), ``sigma_d = eta v_n``
    (rigid-surface contacts; pairs between bodies use the materials' pair damping).
    damping_tangential: viscous tangential stress coefficient (Pa s/m) of a sticking rigid-surface
    contact, ``tau_d = eta_t v_t`` (none while it slips: the Coulomb force alone).
    rate_state: a :class:`RateState` replaces the Coulomb limit by rate-and-state friction (eq. C10);
    mu_static and mu_kinetic are then not used, weakening_velocity must be 0.
    """

    mu_static: float = 0.3
    mu_kinetic: float | None = None
    weakening_velocity: float = 0.0
    adhesion_stress: float = 0.0
    damping_normal: float = 0.0
    damping_tangential: float = 0.0
    rate_state: RateState | None = None

    def __post_init__(self):
        if self.mu_kinetic is None:
            object.__setattr__(self, "mu_kinetic", self.mu_static)
        for name in ("mu_static", "mu_kinetic", "weakening_velocity", "adhesion_stress", "damping_normal",
                     "damping_tangential"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0.0):
                raise ValueError(f"contact law field {name!r} = {value!r} must be a finite number >= 0")
        if self.mu_static < self.mu_kinetic:
            raise ValueError(f"contact law: static friction mu_static = {self.mu_static!r} is below the "
                             f"kinetic friction mu_kinetic = {self.mu_kinetic!r}; need mu_static >= mu_kinetic")
        if self.mu_static > 10.0:
            raise ValueError(f"contact law field 'mu_static' = {self.mu_static!r} is above 10")
        if self.rate_state is not None:
            if not isinstance(self.rate_state, RateState):
                raise ValueError(f"contact law field 'rate_state' is {type(self.rate_state).__name__}, expected "
                                 f"discrete.friction.RateState or None")
            if self.weakening_velocity > 0.0:
                raise ValueError("contact law: weakening_velocity > 0 and rate_state are two velocity laws; give "
                                 "one (rate_state replaces mu_static, mu_kinetic and weakening_velocity)")

    def friction_params(self) -> np.ndarray:
        """Rate-and-state row of the kernels (eq. C10), zeros for Coulomb friction."""
        return self.rate_state.params() if self.rate_state is not None else COULOMB_PARAMS.copy()

    def kinetic(self, speed):
        """mu_k(v) of eq. C3."""
        speed = np.abs(np.asarray(speed, dtype=np.float64))
        if self.weakening_velocity > 0.0:
            return self.mu_kinetic + (self.mu_static - self.mu_kinetic) * np.exp(-speed / self.weakening_velocity)
        return np.full_like(speed, self.mu_kinetic)

    def as_dict(self) -> dict:
        return {"mu_static": self.mu_static, "mu_kinetic": self.mu_kinetic,
                "weakening_velocity": self.weakening_velocity, "adhesion_stress": self.adhesion_stress,
                "damping_normal": self.damping_normal, "damping_tangential": self.damping_tangential,
                "rate_state": self.rate_state.as_dict() if self.rate_state is not None else None}


@njit(cache=True)
def kinetic_coefficient(mus, muk, vw, speed):
    """mu_k(v) = mu_k + (mu_s - mu_k) exp(-|v|/v_w) (v_w > 0), else mu_k (eq. C3)."""
    if vw > 0.0:
        return muk + (mus - muk) * math.exp(-abs(speed) / vw)
    return muk


@njit(cache=True)
def stick_slip(u0, ut, kt, fn, mus, muk, vw, vt, slip):
    """Return-mapping of the stick spring (eq. C3): ``(u_t, slip, dissipated)`` from the
    displacement u0 before the step and the trial ``ut`` under the compressive normal force
    ``fn >= 0`` and slip velocity vt."""
    ft = kt * ut
    if slip == 0:
        if abs(ft) <= mus * fn:
            return ut, 0, 0.0
    else:
        if abs(ft) <= kinetic_coefficient(mus, muk, vw, vt) * fn:
            if vt * ut <= 0.0:
                return ut, 0, 0.0
            return ut, 1, 0.0
    lim = kinetic_coefficient(mus, muk, vw, vt) * fn / kt
    u1 = lim if ut > 0.0 else -lim
    return u1, 1, 0.5 * kt * (u1 + u0) * (ut - u1)


@njit(cache=True)
def _asinh_exp(z):
    """asinh(exp(z)) without overflow."""
    if z > 30.0:
        return z + math.log(2.0)
    return math.asinh(math.exp(z))


@njit(cache=True)
def rate_state_slip(u0, ut, kt, fn, dt, theta, mu0, a, b, dc, v0):
    """Rate-and-state return of the stick spring (eq. C10): ``(u_t, slip, dissipated, theta, V)``
    from u0 before the step, the trial ``ut`` and the compressive ``fn >= 0``. The slip
    increment delta solves ``kt (|ut| - delta) = fn a asinh(delta / (2 V0 dt) exp(psi/a))``
    (Newton on the force from above, monotone: the residual is concave), ``V = delta/dt``;
    theta then follows the aging law exactly at that V. ``slip = 1`` when the slip is more
    than half of the step's tangential motion (or the contact creeps at rest)."""
    w = abs(ut)
    sgn = 1.0 if ut >= 0.0 else -1.0
    if w == 0.0:
        delta = 0.0
        force = 0.0
    elif fn <= 0.0:
        delta = w
        force = 0.0
    else:
        psi = mu0 + b * math.log(v0 * theta / dc)
        ln_d = math.log(2.0 * v0 * dt) - psi / a
        s = fn * a
        force = min(kt * w, s * _asinh_exp(math.log(w) - ln_d))
        for _ in range(100):
            x = force / s
            ep = math.exp(min(ln_d + x, 700.0))
            em = math.exp(min(ln_d - x, 700.0))
            h = w - force / kt - 0.5 * (ep - em)
            dh = -1.0 / kt - 0.5 * (ep + em) / s
            step = h / dh
            force -= step
            if force <= 0.0:
                force = 0.0
                break
            if abs(step) <= 1e-14 * force:
                break
        delta = max(w - force / kt, 0.0)
    u1 = sgn * (w - delta)
    x = delta / dc
    if x > 1e-12:
        th1 = theta * math.exp(-x) + dt * (-math.expm1(-x)) / x
    else:
        th1 = theta + dt * (1.0 - 0.5 * x) - theta * x
    slip = 1 if 2.0 * delta > abs(ut - u0) and delta > 0.0 else 0
    e = 0.5 * kt * (u1 + u0) * (ut - u1)
    return u1, slip, e, th1, sgn * delta / dt


def assign_interface_laws(sim):
    """Constants of the pairs between bodies from the interface laws of ``sim`` (friction
    mu_k, mu_s, v_w, adhesion); pairs inside a body keep their materials' friction (mu_s = mu_k)."""
    p, body = sim.pairs, sim.aut.body
    bi, bj = body[p.pi], body[p.pj]
    between = bi != bj
    if not np.any(between):
        return
    p.adh[between] = 0.0
    laws = getattr(sim, "interface_laws", {})
    for (a, b), law in laws.items():
        sel = between & (((bi == a) & (bj == b)) | ((bi == b) & (bj == a)))
        if a is None:
            sel = between & ~_explicit(laws, bi, bj)
        if law.rate_state is not None and np.any(sel):
            raise ValueError("rate-and-state friction (ContactLaw.rate_state) is implemented for rigid-surface "
                             "contacts only (discrete.rigid.RigidSurface); between bodies use Coulomb friction")
        p.mu[sel] = law.mu_kinetic
        p.mus[sel] = law.mu_static
        p.vw[sel] = law.weakening_velocity
        p.adh[sel] = law.adhesion_stress


def _explicit(laws, bi, bj):
    out = np.zeros(len(bi), bool)
    for (a, b) in laws:
        if a is not None:
            out |= ((bi == a) & (bj == b)) | ((bi == b) & (bj == a))
    return out
