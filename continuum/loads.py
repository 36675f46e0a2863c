"""Boundary conditions, sources and time functions, addressed by physical-group names."""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np

TimeFunction = Callable[[float], float]


@dataclass(frozen=True)
class Ricker:
    """Ricker wavelet (1 - 2 a) exp(-a), a = (pi f0 (t - t0))^2; t0 defaults to 1.2 / f0."""

    f0: float
    t0: float | None = None

    def __post_init__(self) -> None:
        if not self.f0 > 0:
            raise ValueError(f"Ricker.f0 must be > 0 Hz, got {self.f0}")

    @property
    def delay(self) -> float:
        return 1.2 / self.f0 if self.t0 is None else self.t0

    def __call__(self, t: float) -> float:
        a = (math.pi * self.f0 * (t - self.delay)) ** 2
        return (1.0 - 2.0 * a) * math.exp(-a)

    def as_dict(self) -> dict:
        return {"wavelet": "ricker", "f0": self.f0, "t0": self.delay}


def _components(component: int | None) -> tuple[int, ...]:
    if component is None:
        return (0, 1)
    if component not in (0, 1):
        raise ValueError(f"component must be 0 (x), 1 (y) or None (both), got {component}")
    return (component,)


@dataclass(frozen=True)
class PrescribedVelocity:
    """v_c = value(t) on the nodes of a facet group (component None: both)."""

    group: str
    component: int | None = None
    value: TimeFunction | float = 0.0

    @property
    def components(self) -> tuple[int, ...]:
        return _components(self.component)

    def at(self, t: float) -> float:
        return self.value(t) if callable(self.value) else float(self.value)


def Fixed(group: str, component: int | None = None) -> PrescribedVelocity:
    """Zero velocity (hence fixed displacement) on a facet group."""
    return PrescribedVelocity(group, component, 0.0)


@dataclass(frozen=True)
class Traction:
    """Surface traction (t_x, t_y)(t) [Pa] on a facet group, lumped to nodes by facet length / 2."""

    group: str
    value: Callable[[float], Sequence[float]]


@dataclass(frozen=True)
class Absorbing:
    """Lysmer-Kuhlemeyer dashpots on a facet group: t = -rho c_p v_n n - rho c_s v_t t."""

    group: str


@dataclass(frozen=True)
class PointSource:
    """Line load (force per unit thickness, N/m) ``amplitude * wavelet(t) * direction`` at a mesh node."""

    point: tuple[float, float]
    direction: tuple[float, float]
    amplitude: float
    wavelet: TimeFunction

    def as_dict(self) -> dict:
        d = {"point": list(self.point), "direction": list(self.direction), "amplitude": self.amplitude}
        if hasattr(self.wavelet, "as_dict"):
            d.update(self.wavelet.as_dict())
        return d

    def unit_direction(self) -> np.ndarray:
        d = np.asarray(self.direction, dtype=float)
        norm = np.linalg.norm(d)
        if not norm > 0:
            raise ValueError(f"PointSource.direction must be non-zero, got {self.direction}")
        return d / norm
