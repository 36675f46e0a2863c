"""Automaton materials: validated parameters and the table the Numba kernels read.

Elastic constants are given in 3D terms (E, nu); the engine works in plane strain, so the
many-body coefficient is the plane-strain one, ``D = lambda / (lambda + G) = 2 nu``
(see ``discrete/THEORY.md``).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np

RESPONSES = ("elastic", "elastic-degradation", "elastic-plastic", "plastic-degradation")
CRITERIA = ("none", "distance", "normal-stress", "intensity", "drucker-prager")

# Column indices of the material table passed to the kernels.
RHO, G, LAM, KMOD, MU, ETA1, ETA2, ZETA1, ZETA2 = range(9)
RESP, SY, HARD, SD, HD, CRIT, THR, SC, ADH = range(9, 18)
N_PROPS = 18


def _check_range(name: str, value: float, lo: float, hi: float, lo_open=False, hi_open=False):
    ok = math.isfinite(value)
    if ok:
        ok = (value > lo if lo_open else value >= lo) and (value < hi if hi_open else value <= hi)
    if not ok:
        lb = "(" if lo_open else "["
        rb = ")" if hi_open else "]"
        raise ValueError(f"material field {name!r} = {value!r} is outside the allowed range "
                         f"{lb}{lo:g}, {hi:g}{rb}")


@dataclass(frozen=True)
class Material:
    """Parameters of one automaton material (SI units, plane strain, unit thickness).

    density: kg/m^3; young: Pa; poisson: 3D Poisson ratio in [0, 0.5).
    response: one of docs/METHOD.md fig. 1.6: ``elastic``, ``elastic-degradation``,
    ``elastic-plastic``, ``plastic-degradation``.
    yield_stress, hardening: von Mises yield of the automaton's stress intensity and the
    linear hardening modulus (Pa) d sigma_y / d eps_p.
    degradation_stress, degradation_slope: stress intensity at which the modulus starts to
    drop and the slope (Pa) of the intensity - strain intensity envelope beyond it.
    damping_normal, damping_shear: (eta1, eta2) of ``sigma_damp = eta1 v + eta2 v|v|``
    (Pa s/m, Pa s^2/m^2) applied to the relative normal / shear speed of a pair.
    friction: Coulomb coefficient of unlinked pairs.
    break_criterion: ``none``, ``distance`` (pair strain h/r0), ``normal-stress`` (specific
    normal force, tension positive), ``intensity`` (pair stress intensity) or
    ``drucker-prager`` (threshold = tensile strength, compressive_strength = sigma_c).
    adhesion_stress: compressive pair stress (Pa, > 0) above which an unlinked pair links
    again; 0 disables re-linking.
    """

    name: str = "material"
    density: float = 7800.0
    young: float = 210e9
    poisson: float = 0.3
    response: str = "elastic"
    yield_stress: float = math.inf
    hardening: float = 0.0
    degradation_stress: float = math.inf
    degradation_slope: float = 0.0
    damping_normal: tuple = (0.0, 0.0)
    damping_shear: tuple = (0.0, 0.0)
    friction: float = 0.0
    break_criterion: str = "none"
    break_threshold: float = math.inf
    compressive_strength: float = math.inf
    adhesion_stress: float = 0.0

    def __post_init__(self):
        _check_range("density", self.density, 0.0, math.inf, lo_open=True, hi_open=True)
        _check_range("young", self.young, 0.0, math.inf, lo_open=True, hi_open=True)
        _check_range("poisson", self.poisson, 0.0, 0.5, hi_open=True)
        if self.response not in RESPONSES:
            raise ValueError(f"material field 'response' = {self.response!r} is not one of {RESPONSES}")
        if self.break_criterion not in CRITERIA:
            raise ValueError(f"material field 'break_criterion' = {self.break_criterion!r} "
                             f"is not one of {CRITERIA}")
        if self.response in ("elastic-plastic", "plastic-degradation"):
            _check_range("yield_stress", self.yield_stress, 0.0, math.inf, lo_open=True, hi_open=True)
        elif not (self.yield_stress > 0):
            raise ValueError(f"material field 'yield_stress' = {self.yield_stress!r} must be > 0")
        _check_range("hardening", self.hardening, 0.0, math.inf, hi_open=True)
        if self.response in ("elastic-degradation", "plastic-degradation"):
            _check_range("degradation_stress", self.degradation_stress, 0.0, math.inf,
                         lo_open=True, hi_open=True)
            _check_range("degradation_slope", self.degradation_slope, 0.0, 3.0 * self.shear_modulus,
                         hi_open=True)
        for fname in ("damping_normal", "damping_shear"):
            value = getattr(self, fname)
            if len(value) != 2:
                raise ValueError(f"material field {fname!r} must be a pair (eta1, eta2), got {value!r}")
            for k, eta in enumerate(value):
                _check_range(f"{fname}[{k}]", float(eta), 0.0, math.inf, hi_open=True)
        _check_range("friction", self.friction, 0.0, 10.0)
        if self.break_criterion != "none":
            _check_range("break_threshold", self.break_threshold, 0.0, math.inf, lo_open=True,
                         hi_open=True)
        if self.break_criterion == "drucker-prager":
            _check_range("compressive_strength", self.compressive_strength, self.break_threshold,
                         math.inf, hi_open=True)
        _check_range("adhesion_stress", self.adhesion_stress, 0.0, math.inf, hi_open=True)

    @property
    def shear_modulus(self) -> float:
        return self.young / (2.0 * (1.0 + self.poisson))

    @property
    def lame_lambda(self) -> float:
        return self.young * self.poisson / ((1.0 + self.poisson) * (1.0 - 2.0 * self.poisson))

    @property
    def many_body_coefficient(self) -> float:
        """Plane-strain D = lambda / (lambda + G) = 2 nu (THEORY.md, eq. T5)."""
        return self.lame_lambda / (self.lame_lambda + self.shear_modulus)

    @property
    def p_wave_modulus(self) -> float:
        return self.lame_lambda + 2.0 * self.shear_modulus

    @property
    def plane_strain_modulus(self) -> float:
        return self.young / (1.0 - self.poisson ** 2)

    @property
    def c_p(self) -> float:
        return math.sqrt(self.p_wave_modulus / self.density)

    @property
    def c_s(self) -> float:
        return math.sqrt(self.shear_modulus / self.density)

    @property
    def c_r(self) -> float:
        return rayleigh_speed(self.c_p, self.c_s)

    def as_dict(self) -> dict:
        out = {}
        for f in fields(self):
            value = getattr(self, f.name)
            out[f.name] = list(value) if isinstance(value, tuple) else value
        return out


def rayleigh_speed(c_p: float, c_s: float) -> float:
    """Root x = (c_R/c_s)^2 in (0, 1) of (2 - x)^2 = 4 sqrt(1 - x c_s^2/c_p^2) sqrt(1 - x) (docs/DESIGN.md 8)."""
    k2 = (c_s / c_p) ** 2

    def f(x):
        return (2.0 - x) ** 2 - 4.0 * math.sqrt(1.0 - x * k2) * math.sqrt(1.0 - x)

    lo, hi = 1e-6, 1.0 - 1e-15
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if f(lo) * f(mid) <= 0.0:
            hi = mid
        else:
            lo = mid
    return c_s * math.sqrt(0.5 * (lo + hi))


def material_table(materials) -> np.ndarray:
    """Table ``(n_materials, N_PROPS)`` of float64 read by the kernels (column constants above)."""
    if len(materials) == 0:
        raise ValueError("at least one material is required")
    table = np.zeros((len(materials), N_PROPS))
    for k, mat in enumerate(materials):
        if not isinstance(mat, Material):
            raise ValueError(f"materials[{k}] is {type(mat).__name__}, expected discrete.materials.Material")
        row = table[k]
        row[RHO] = mat.density
        row[G] = mat.shear_modulus
        row[LAM] = mat.lame_lambda
        row[KMOD] = mat.p_wave_modulus
        row[MU] = mat.friction
        row[ETA1], row[ETA2] = mat.damping_normal
        row[ZETA1], row[ZETA2] = mat.damping_shear
        row[RESP] = RESPONSES.index(mat.response)
        row[SY] = mat.yield_stress if math.isfinite(mat.yield_stress) else 1e300
        row[HARD] = mat.hardening
        row[SD] = mat.degradation_stress if math.isfinite(mat.degradation_stress) else 1e300
        row[HD] = mat.degradation_slope
        row[CRIT] = CRITERIA.index(mat.break_criterion)
        row[THR] = mat.break_threshold if math.isfinite(mat.break_threshold) else 1e300
        row[SC] = mat.compressive_strength if math.isfinite(mat.compressive_strength) else 1e300
        row[ADH] = mat.adhesion_stress
    return table
