"""Material parameter objects for the continuum, validated on construction (SI units)."""
from __future__ import annotations

import math
from dataclasses import dataclass


def _require(cond: bool, what: str) -> None:
    if not cond:
        raise ValueError(what)


@dataclass(frozen=True)
class LinearElastic:
    """Isotropic linear elastic solid: Young's modulus E [Pa], Poisson ratio nu, density rho [kg/m^3]."""

    E: float
    nu: float
    rho: float

    def __post_init__(self) -> None:
        for name in ("E", "nu", "rho"):
            value = getattr(self, name)
            _require(isinstance(value, (int, float)) and math.isfinite(value),
                     f"{type(self).__name__}.{name} must be a finite number, got {value!r}")
        _require(self.E > 0, f"{type(self).__name__}.E must be > 0 Pa, got {self.E}")
        _require(-1.0 < self.nu < 0.5, f"{type(self).__name__}.nu must lie in (-1, 0.5), got {self.nu}")
        _require(self.rho > 0, f"{type(self).__name__}.rho must be > 0 kg/m^3, got {self.rho}")

    @classmethod
    def from_wave_speeds(cls, c_p: float, c_s: float, rho: float, **extra) -> "LinearElastic":
        _require(c_p > math.sqrt(4.0 / 3.0) * c_s > 0,
                 f"wave speeds need c_p > sqrt(4/3) c_s > 0, got c_p={c_p}, c_s={c_s}")
        mu = rho * c_s**2
        lam = rho * c_p**2 - 2 * mu
        nu = lam / (2 * (lam + mu))
        return cls(E=2 * mu * (1 + nu), nu=nu, rho=rho, **extra)

    @property
    def mu(self) -> float:
        return self.E / (2 * (1 + self.nu))

    @property
    def lam(self) -> float:
        return self.E * self.nu / ((1 + self.nu) * (1 - 2 * self.nu))

    @property
    def K(self) -> float:
        """3D bulk modulus lambda + 2 mu / 3 (the pressure modulus of the plane-strain solid)."""
        return self.lam + 2 * self.mu / 3

    @property
    def c_p(self) -> float:
        return math.sqrt((self.lam + 2 * self.mu) / self.rho)

    @property
    def c_s(self) -> float:
        return math.sqrt(self.mu / self.rho)

    def as_dict(self) -> dict:
        d = {k: getattr(self, k) for k in self.__dataclass_fields__}
        d.update(kind=type(self).__name__, c_p=self.c_p, c_s=self.c_s)
        return d


@dataclass(frozen=True)
class WilkinsPlastic(LinearElastic):
    """Wilkins hypoelastic-plastic solid: von Mises yield stress [Pa], linear hardening modulus H [Pa]."""

    yield_stress: float = math.inf
    hardening: float = 0.0

    def __post_init__(self) -> None:
        super().__post_init__()
        _require(self.yield_stress > 0, f"WilkinsPlastic.yield_stress must be > 0 Pa, got {self.yield_stress}")
        _require(self.hardening >= 0 and math.isfinite(self.hardening),
                 f"WilkinsPlastic.hardening must be a finite value >= 0 Pa, got {self.hardening}")


@dataclass(frozen=True)
class ArtificialViscosity:
    """Von Neumann-Richtmyer + linear bulk viscosity in compression (docs/DESIGN.md 3):
    q = rho (c_quad^2 A (dV/V/dt)^2 + c_lin c_p sqrt(A) |dV/V/dt|)."""

    c_quad: float = 2.0
    c_lin: float = 0.1

    def __post_init__(self) -> None:
        _require(self.c_quad >= 0 and self.c_lin >= 0,
                 f"ArtificialViscosity coefficients must be >= 0, got c_quad={self.c_quad}, c_lin={self.c_lin}")
