"""Rough surfaces (THEORY.md C11): sampled height profiles, self-affine random profiles from
SurfaceTopography, measured profiles read from a file, their description (rms height, rms slope,
power spectrum, Hurst exponent), and MCA layers whose top follows a profile.

A profile ``h(x_k)``, ``x_k = x0 + k dx`` (k = 0..n-1), SI units. Periodic profiles are one period
``L = n dx`` (``h(x0 + L) = h(x0)``). Power spectrum of a line scan (SurfaceTopography's
convention): ``C(q) = |dx sum_k h_k e^{-i q x_k}|^2 / L`` (folded over +-q), ``h_rms^2 = (1/pi) int C dq``;
self-affine ``C(q) = C0 q^{-1-2H}`` between the long and the short cutoff (Hurst exponent H,
``2 pi / lambda_L <= q <= 2 pi / lambda_s``), ``rolloff^2 C(2 pi / lambda_L)`` below the long cutoff.
"""
from __future__ import annotations

import math
import numbers
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from . import packing as P
from .contacts import candidate_pairs
from .periodic import minimum_image

ROW_HEX = 0.5 * math.sqrt(3.0)
MIN_CUTOFF_SIZES = 4.0
METHODS = ("conform", "carve")


class ResolutionWarning(UserWarning):
    """The layer does not resolve the profile's short cutoff (fewer than 4 automaton sizes)."""


def _positive(name: str, value, what: str = "m") -> float:
    v = float(value)
    if not (math.isfinite(v) and v > 0.0):
        raise ValueError(f"{name} = {value!r} must be a positive finite {what}")
    return v


def _spectral_rms(h: np.ndarray, period: float) -> tuple[float, float]:
    """rms height and rms slope of the trigonometric interpolant of one period of samples."""
    n = len(h)
    c = np.fft.rfft(h - h.mean()) / n
    w = np.full(len(c), 2.0)
    w[0] = 0.0
    if n % 2 == 0:
        w[-1] = 1.0
    q = 2.0 * math.pi * np.arange(len(c)) / period
    a2 = w * np.abs(c) ** 2
    return float(math.sqrt(a2.sum())), float(math.sqrt(np.sum(a2 * q ** 2)))


@dataclass(frozen=True, eq=False)
class RoughProfile:
    """A uniformly sampled height profile (THEORY.md C11).

    heights: h_k (m), k = 0..n-1, at ``x_k = x0 + k spacing``; n >= 8.
    periodic: the samples are one period ``L = n spacing`` (the wrap-around step h_0 - h_{n-1} must
    look like the other steps: at most 6 x their rms, else the profile is refused as non-periodic).
    short_cutoff: the shortest wavelength the profile holds (m); default ``2 spacing`` (Nyquist).
    long_cutoff: the wavelength below which the spectrum rolls off (m, or None).
    info: metadata (generation parameters, source file).
    ``height(x)``: the trigonometric interpolant of a periodic profile (exact for a band-limited
    one), linear interpolation otherwise.
    """

    heights: np.ndarray
    spacing: float
    periodic: bool = True
    short_cutoff: float | None = None
    long_cutoff: float | None = None
    x0: float = 0.0
    info: dict = field(default_factory=dict)

    def __post_init__(self):
        h = np.asarray(self.heights, dtype=np.float64)
        if h.ndim != 1 or len(h) < 8:
            raise ValueError(f"profile heights must be a 1-D array of at least 8 samples, got shape {h.shape}")
        bad = np.flatnonzero(~np.isfinite(h))
        if len(bad):
            raise ValueError(f"profile height {bad[0]} is {h[bad[0]]!r}: heights must be finite "
                             f"({len(bad)} non-finite samples)")
        h = h.copy()
        h.setflags(write=False)
        object.__setattr__(self, "heights", h)
        dx = _positive("profile spacing", self.spacing)
        object.__setattr__(self, "spacing", dx)
        if not math.isfinite(float(self.x0)):
            raise ValueError(f"profile x0 = {self.x0!r} must be finite")
        object.__setattr__(self, "periodic", bool(self.periodic))
        if self.short_cutoff is None:
            object.__setattr__(self, "short_cutoff", 2.0 * dx)
        lam_s = _positive("profile short_cutoff", self.short_cutoff)
        if lam_s < 2.0 * dx * (1.0 - 1e-9):
            raise ValueError(f"profile short_cutoff = {lam_s:.6g} m is below the Nyquist wavelength "
                             f"2 spacing = {2.0 * dx:.6g} m of the samples")
        if self.long_cutoff is not None:
            lam_l = _positive("profile long_cutoff", self.long_cutoff)
            if lam_l <= lam_s:
                raise ValueError(f"profile long_cutoff = {lam_l:.6g} m must exceed short_cutoff = {lam_s:.6g} m")
        if self.periodic:
            steps = np.diff(h)
            rms = float(np.sqrt(np.mean(steps ** 2)))
            wrap = abs(float(h[0] - h[-1]))
            if wrap > 6.0 * rms + 1e-12 * max(float(np.ptp(h)), 1e-300):
                raise ValueError(f"profile declared periodic but its wrap-around step |h[0] - h[-1]| = {wrap:.6g} m "
                                 f"is {wrap / max(rms, 1e-300):.3g} x the rms step {rms:.6g} m (allowed: 6): "
                                 f"it is not one period of a periodic profile; use periodic=False")

    def __len__(self) -> int:
        return len(self.heights)

    @property
    def length(self) -> float:
        """Period ``n spacing`` (periodic) or the sampled span ``(n - 1) spacing``."""
        n = len(self.heights)
        return self.spacing * (n if self.periodic else n - 1)

    @property
    def period(self) -> float:
        """The period (m); 0 for a non-periodic profile."""
        return self.length if self.periodic else 0.0

    @property
    def x(self) -> np.ndarray:
        return self.x0 + self.spacing * np.arange(len(self.heights))

    @property
    def mean_height(self) -> float:
        return float(np.mean(self.heights))

    @property
    def rms_height(self) -> float:
        """rms of h about its mean (m)."""
        return float(np.std(self.heights))

    @property
    def rms_slope(self) -> float:
        """rms of dh/dx: of the trigonometric interpolant for a periodic profile (the continuous
        value, ``sqrt((1/pi) int q^2 C dq)``), of the finite differences otherwise."""
        if self.periodic:
            return _spectral_rms(self.heights, self.length)[1]
        return float(np.sqrt(np.mean((np.diff(self.heights) / self.spacing) ** 2)))

    def height(self, x) -> np.ndarray:
        """h at the positions x (m)."""
        xs = np.asarray(x, dtype=np.float64)
        flat = xs.ravel()
        h = self.heights
        if not self.periodic:
            lo, hi = self.x0, self.x0 + self.length
            tol = 1e-9 * self.length
            out = np.flatnonzero((flat < lo - tol) | (flat > hi + tol))
            if len(out):
                raise ValueError(f"profile height asked at x = {flat[out[0]]:.6g} m outside the sampled range "
                                 f"[{lo:.6g}, {hi:.6g}] m of a non-periodic profile")
            return np.interp(flat, self.x, h).reshape(xs.shape)
        n = len(h)
        c = np.fft.rfft(h) / n
        k = np.arange(len(c))
        w = np.full(len(c), 2.0)
        w[0] = 1.0
        if n % 2 == 0:
            w[-1] = 1.0
            c = c.copy()
            c[-1] = c[-1].real
        coef = w * c
        q = 2.0 * math.pi * k / self.length
        res = np.empty(len(flat))
        block = max(1, int(4_000_000 // max(len(c), 1)))
        for s in range(0, len(flat), block):
            ph = np.outer(flat[s:s + block] - self.x0, q)
            res[s:s + block] = np.cos(ph) @ coef.real - np.sin(ph) @ coef.imag
        return res.reshape(xs.shape)

    def slope(self, x) -> np.ndarray:
        """dh/dx at the positions x: of the trigonometric interpolant (periodic), of the linear
        interpolant otherwise."""
        xs = np.asarray(x, dtype=np.float64)
        flat = xs.ravel()
        h = self.heights
        if not self.periodic:
            g = np.diff(h) / self.spacing
            k = np.clip(np.floor((flat - self.x0) / self.spacing).astype(np.int64), 0, len(g) - 1)
            return g[k].reshape(xs.shape)
        n = len(h)
        c = np.fft.rfft(h) / n
        w = np.full(len(c), 2.0)
        w[0] = 0.0
        if n % 2 == 0:
            w[-1] = 0.0
        q = 2.0 * math.pi * np.arange(len(c)) / self.length
        coef = w * q * c
        res = np.empty(len(flat))
        block = max(1, int(4_000_000 // max(len(c), 1)))
        for s in range(0, len(flat), block):
            ph = np.outer(flat[s:s + block] - self.x0, q)
            res[s:s + block] = -(np.sin(ph) @ coef.real) - np.cos(ph) @ coef.imag
        return res.reshape(xs.shape)

    def resample(self, n: int) -> np.ndarray:
        """Heights of a periodic profile at ``x0 + k L / n`` (k = 0..n-1), n >= len(profile): the
        trigonometric interpolant (Fourier zero padding)."""
        if not self.periodic:
            raise ValueError("resample: the profile is not periodic (use height(x))")
        m = len(self.heights)
        if not (isinstance(n, (int, np.integer)) and n >= m):
            raise ValueError(f"resample: n = {n!r} must be an integer >= the {m} samples")
        if n == m:
            return self.heights.copy()
        c = np.fft.rfft(self.heights)
        if m % 2 == 0:
            c[-1] *= 0.5
        full = np.zeros(n // 2 + 1, complex)
        full[:len(c)] = c
        return np.fft.irfft(full, n) * (n / m)

    def describe(self, short_cutoff: float | None = None, long_cutoff: float | None = None) -> dict:
        """:func:`describe_profile` of the samples; the Hurst fit between this profile's cutoffs
        unless others are given."""
        lam_s = short_cutoff if short_cutoff is not None else max(self.short_cutoff, 4.0 * self.spacing)
        lam_l = long_cutoff if long_cutoff is not None else self.long_cutoff
        return describe_profile(self.x, self.heights, period=self.period or None, short_cutoff=lam_s,
                                long_cutoff=lam_l)

    def save(self, path) -> Path:
        """Two-column text file ``x h`` (m), readable by :func:`read_profile` / SurfaceTopography."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        kind = "periodic, one period" if self.periodic else "non-periodic"
        header = f"x (m)  h (m); spacing {self.spacing!r} m, {kind}, short cutoff {self.short_cutoff!r} m"
        np.savetxt(path, np.column_stack([self.x, self.heights]), header=header)
        return path


@dataclass(frozen=True)
class SelfAffine:
    """Parameters of a self-affine random periodic profile (THEORY.md C11), generated by
    SurfaceTopography's ``fourier_synthesis``.

    period: L (m). hurst: H in (0, 1). short_cutoff: lambda_s (m), the shortest wavelength, with
    ``2 L / n_points < lambda_s <= L / 2`` (at least 4 samples per lambda_s). long_cutoff: lambda_L
    (m) in (lambda_s, L], None = L (no roll-off region). rolloff: in [0, 1], the mode amplitudes below the
    long cutoff relative to the one at ``q_L = 2 pi / lambda_L`` (fourier_synthesis scales amplitudes:
    ``C = rolloff^2 C(q_L)`` there; 1 flat, 0 none). Give exactly one of rms_height (m) and
    rms_slope (dimensionless): the realised profile is scaled so that it has that value exactly
    (spectral definition, ``RoughProfile.rms_height`` / ``rms_slope``); the other one scatters about
    its expectation. n_points: samples per period (default: 32 per short cutoff, even). seed: the
    random phases and amplitudes. random_amplitudes: Gaussian mode amplitudes (a random surface);
    False keeps only random phases (every mode exactly on the spectrum).
    """

    period: float
    hurst: float
    short_cutoff: float
    rms_height: float | None = None
    rms_slope: float | None = None
    long_cutoff: float | None = None
    rolloff: float = 1.0
    n_points: int | None = None
    seed: int = 0
    random_amplitudes: bool = True

    def __post_init__(self):
        L = _positive("period", self.period)
        if not (isinstance(self.hurst, numbers.Real) and 0.0 < self.hurst < 1.0):
            raise ValueError(f"hurst = {self.hurst!r} must be in (0, 1)")
        lam_s = _positive("short_cutoff", self.short_cutoff)
        if lam_s > 0.5 * L:
            raise ValueError(f"short_cutoff = {lam_s:.6g} m must be at most half the period {L:.6g} m")
        if (self.rms_height is None) == (self.rms_slope is None):
            raise ValueError("give exactly one of rms_height (m) and rms_slope (dimensionless)")
        if self.rms_height is not None:
            _positive("rms_height", self.rms_height)
        else:
            _positive("rms_slope", self.rms_slope, "slope")
        if self.long_cutoff is not None:
            lam_l = _positive("long_cutoff", self.long_cutoff)
            if not (lam_s < lam_l <= L * (1.0 + 1e-12)):
                raise ValueError(f"long_cutoff = {lam_l:.6g} m must lie in (short_cutoff, period] = "
                                 f"({lam_s:.6g}, {L:.6g}] m")
        if not (isinstance(self.rolloff, numbers.Real) and 0.0 <= self.rolloff <= 1.0):
            raise ValueError(f"rolloff = {self.rolloff!r} must be in [0, 1]")
        n = self.points
        if n < 4.0 * L / lam_s:
            raise ValueError(f"n_points = {n} gives {n * lam_s / L:.3g} samples per short cutoff; at least 4 "
                             f"are needed (n_points >= {math.ceil(4.0 * L / lam_s)})")

    @property
    def points(self) -> int:
        if self.n_points is not None:
            if not (isinstance(self.n_points, (int, np.integer)) and self.n_points >= 8):
                raise ValueError(f"n_points = {self.n_points!r} must be an integer >= 8")
            return int(self.n_points)
        n = int(math.ceil(32.0 * self.period / self.short_cutoff))
        return n + (n % 2)

    def psd(self, q) -> np.ndarray:
        """The model spectrum ``C(q) / C0`` (C0 = 1): q^{-1-2H} between the cutoffs,
        ``rolloff^2 q_L^{-1-2H}`` below the long cutoff, 0 above the short one."""
        q = np.asarray(q, dtype=np.float64)
        q_s = 2.0 * math.pi / self.short_cutoff
        q_l = 2.0 * math.pi / (self.long_cutoff or self.period)
        c = np.where(q > 0, np.abs(q) ** (-1.0 - 2.0 * self.hurst), 0.0)
        c = np.where(q < q_l * (1.0 - 1e-12), self.rolloff ** 2 * q_l ** (-1.0 - 2.0 * self.hurst), c)
        return np.where((q > q_s * (1.0 + 1e-12)) | (q == 0.0), 0.0, c)

    def generate(self) -> RoughProfile:
        """The profile (heights with zero mean, x0 = 0)."""
        from SurfaceTopography.Generation import fourier_synthesis

        n, L = self.points, float(self.period)
        state = np.random.get_state()
        try:
            np.random.seed(self.seed)
            rng = np.random.default_rng(self.seed)
            amp = (lambda m: rng.normal(size=m)) if self.random_amplitudes else (lambda m: np.ones(m))
            top = fourier_synthesis((n,), (L,), hurst=self.hurst, c0=1.0, short_cutoff=self.short_cutoff,
                                    long_cutoff=self.long_cutoff, rolloff=self.rolloff,
                                    amplitude_distribution=amp, periodic=True)
        finally:
            np.random.set_state(state)
        h = np.asarray(top.heights(), dtype=np.float64)
        h = h - h.mean()
        rms_h, rms_s = _spectral_rms(h, L)
        scale = self.rms_height / rms_h if self.rms_height is not None else self.rms_slope / rms_s
        info = {"generator": "SurfaceTopography.Generation.fourier_synthesis", "period": L, "hurst": self.hurst,
                "short_cutoff": self.short_cutoff, "long_cutoff": self.long_cutoff, "rolloff": self.rolloff,
                "rms_height": self.rms_height, "rms_slope": self.rms_slope, "seed": self.seed,
                "random_amplitudes": self.random_amplitudes, "n_points": n}
        return RoughProfile(h * scale, L / n, periodic=True, short_cutoff=self.short_cutoff,
                            long_cutoff=self.long_cutoff, info=info)

    def expected_ratio(self) -> float:
        """Expected ``rms_slope^2 / rms_height^2`` of the realised discrete modes (1/m^2)."""
        q = 2.0 * math.pi * np.arange(1, self.points // 2) / self.period
        c = self.psd(q)
        return float(np.sum(q ** 2 * c) / np.sum(c))


def self_affine_profile(period: float, hurst: float, short_cutoff: float, **kw) -> RoughProfile:
    """``SelfAffine(period, hurst, short_cutoff, **kw).generate()``."""
    return SelfAffine(period, hurst, short_cutoff, **kw).generate()


def read_profile(path, periodic: bool = False, short_cutoff: float | None = None, format: str | None = None,
                 row: int | None = None, **reader_kw) -> RoughProfile:
    """A measured profile read by SurfaceTopography (``read_topography``: every format it reads;
    two-column text ``x h`` in m when the file states no unit, period ``n dx`` when ``periodic``).
    A 2-D map needs ``row`` (the line ``heights[:, row]`` along x); a non-uniformly sampled line scan
    is linearly resampled on its mean spacing. Heights and spacing are converted to m when the file
    gives a unit. ``reader_kw``: passed to ``read_topography`` (e.g. physical_sizes,
    height_scale_factor)."""
    from SurfaceTopography import read_topography

    path = Path(path)
    if not path.is_file():
        raise ValueError(f"profile file {str(path)!r} does not exist")
    top = read_topography(str(path), format=format, periodic=bool(periodic), **reader_kw)
    if getattr(top, "unit", None) not in (None, "m"):
        top = top.to_unit("m")
    if top.dim == 2:
        if row is None:
            raise ValueError(f"{path.name} holds a 2-D topography map {top.nb_grid_pts}: give row= (the line "
                             f"heights[:, row] along x)")
        nx, ny = top.nb_grid_pts
        if not (0 <= row < ny):
            raise ValueError(f"row = {row!r} is outside 0..{ny - 1} of the map {top.nb_grid_pts}")
        h = np.asarray(top.heights())[:, row]
        dx = top.physical_sizes[0] / nx
    elif top.is_uniform:
        h = np.asarray(top.heights(), dtype=np.float64)
        dx = top.physical_sizes[0] / len(h)
    else:
        xs, hs = top.positions_and_heights()
        dx = float(np.mean(np.diff(xs)))
        grid = xs[0] + dx * np.arange(len(xs))
        h = np.interp(grid, xs, hs)
    info = {"source": str(path), "format": format, "unit": "m"}
    return RoughProfile(h, float(dx), periodic=bool(periodic), short_cutoff=short_cutoff, info=info)


def describe_profile(x, h, period: float | None = None, short_cutoff: float | None = None,
                     long_cutoff: float | None = None) -> dict:
    """Statistics of a sampled profile (THEORY.md C11), e.g. of the top automata of a layer.

    x, h: positions and heights (m), any order; non-uniform samples are linearly resampled onto n
    uniform points (periodic: over ``period``). Returns rms_height (about the mean), rms_slope
    (finite differences, SurfaceTopography ``Rdq``), rms_slope_spectral (periodic: of the
    trigonometric interpolant, else nan), the periodogram ``q``, ``C`` (q > 0, SurfaceTopography's
    ``power_spectrum_from_profile``, a Hann window when not periodic) and the Hurst exponent of the
    least-squares fit ``log C = log C0 - (1 + 2H) log q`` over ``2 pi/long_cutoff <= q <=
    2 pi/short_cutoff`` (defaults: the whole length, 4 sample spacings) with its standard error
    from the fit residuals.
    """
    from SurfaceTopography import UniformLineScan

    x = np.asarray(x, dtype=np.float64).ravel()
    h = np.asarray(h, dtype=np.float64).ravel()
    if len(x) != len(h) or len(x) < 8:
        raise ValueError(f"describe_profile needs x and h of the same length >= 8, got {len(x)} and {len(h)}")
    if not (np.all(np.isfinite(x)) and np.all(np.isfinite(h))):
        raise ValueError("describe_profile: x and h must be finite")
    n = len(x)
    if period is not None:
        L = _positive("period", period)
        xs = np.mod(x - x.min(), L)
        order = np.argsort(xs, kind="stable")
        xs, hs = xs[order], h[order]
        dx = L / n
        grid = xs[0] + dx * np.arange(n)
        uniform = np.allclose(xs, grid, rtol=0.0, atol=1e-6 * dx)
        hu = hs if uniform else np.interp(grid, xs, hs, period=L)
    else:
        order = np.argsort(x, kind="stable")
        xs, hs = x[order], h[order]
        span = float(xs[-1] - xs[0])
        if not span > 0.0:
            raise ValueError("describe_profile: the samples span no length (all x equal)")
        dx = span / (n - 1)
        grid = xs[0] + dx * np.arange(n)
        uniform = np.allclose(xs, grid, rtol=0.0, atol=1e-6 * dx)
        hu = hs if uniform else np.interp(grid, xs, hs)
        L = n * dx
    periodic = period is not None
    top = UniformLineScan(hu, L, periodic=periodic)
    rq = top.Rq() if hasattr(top, "Rq") else top.rms_height_from_profile()
    rdq = top.Rdq() if hasattr(top, "Rdq") else top.rms_slope_from_profile()
    q, C = top.power_spectrum_from_profile(resampling_method=None, reliable=False)
    q, C = np.asarray(q)[1:], np.asarray(C)[1:]
    lam_s = float(short_cutoff) if short_cutoff is not None else 4.0 * dx
    lam_l = float(long_cutoff) if long_cutoff is not None else L
    q_min, q_max = 2.0 * math.pi / lam_l, 2.0 * math.pi / lam_s
    fit = (q >= q_min * (1.0 - 1e-9)) & (q <= q_max * (1.0 + 1e-9)) & (C > 0.0)
    hurst = se = c0 = math.nan
    m = int(fit.sum())
    if m >= 3:
        lq, lc = np.log(q[fit]), np.log(C[fit])
        slope, icpt = np.polyfit(lq, lc, 1)
        res = lc - (slope * lq + icpt)
        sxx = float(np.sum((lq - lq.mean()) ** 2))
        se_slope = math.sqrt(float(np.sum(res ** 2)) / max(m - 2, 1) / sxx) if m > 2 else math.nan
        hurst, se, c0 = -0.5 * (1.0 + slope), 0.5 * se_slope, math.exp(icpt)
    return {"n": n, "spacing": dx, "length": L, "periodic": periodic, "resampled": not uniform,
            "mean_height": float(np.mean(hu)), "rms_height": float(rq), "rms_slope": float(rdq),
            "rms_slope_spectral": _spectral_rms(hu, L)[1] if periodic else math.nan,
            "q": q, "C": C, "hurst": hurst, "hurst_std_error": se, "psd_prefactor": c0,
            "fit_q_min": q_min, "fit_q_max": q_max, "fit_points": m}


def top_surface(x, d, period_x: float = 0.0) -> np.ndarray:
    """Indices of the automata seen from above (THEORY.md C11): no other automaton higher by more
    than d/4 within a horizontal distance 0.6 d (the upper neighbours of a hexagonal lattice are at
    d/2, of a square one at 0); the top row of a flat or conforming layer, the terrace tops of a
    carved one."""
    x = np.ascontiguousarray(x, dtype=np.float64).reshape(-1, 2)
    d = np.broadcast_to(np.asarray(d, dtype=np.float64), (len(x),)).copy()
    pi, pj = candidate_pairs(x, d, 0.3 * float(d.min()), float(period_x))
    dx = minimum_image(x[pj, 0] - x[pi, 0], period_x)
    dy = x[pj, 1] - x[pi, 1]
    near = np.abs(dx) <= 0.6 * np.minimum(d[pi], d[pj])
    shaded = np.zeros(len(x), bool)
    shaded[pi[near & (dy > 0.25 * d[pi])]] = True
    shaded[pj[near & (dy < -0.25 * d[pj])]] = True
    return np.flatnonzero(~shaded)


@dataclass
class RoughLayer:
    """An MCA layer whose top follows a profile (``rough_layer``).

    packing: the automata (periodic x with the profile's period when periodic); surface(x): height
    of the body surface, the centre line of the top automata (T12; the discs reach d/2 above);
    top: indices of the top-surface automata (``top_surface``); bottom: the bottom row (y = 0);
    d, kind, method; bond_tolerance, overlap_tolerance: what ``Simulation`` needs to link the
    (conforming) lattice stress free; strain_range: (min, max) of the bond length change of the
    mapping; depth: height of the mean surface above the bottom row (y = 0).
    """

    packing: P.Packing
    surface: Callable[[np.ndarray], np.ndarray]
    top: np.ndarray
    bottom: np.ndarray
    d: float
    kind: str
    method: str
    profile: RoughProfile
    bond_tolerance: float
    overlap_tolerance: float
    strain_range: tuple
    depth: float

    def simulation(self, materials: Sequence, **kw):
        """``Simulation(packing, materials, **kw)`` with this layer's bond and overlap tolerances
        (unless given)."""
        from .simulation import Simulation

        kw.setdefault("bond_tolerance", self.bond_tolerance)
        kw.setdefault("overlap_tolerance", self.overlap_tolerance)
        return Simulation(self.packing, materials, **kw)


def check_resolution(profile: RoughProfile, d: float) -> float:
    """``short_cutoff / d``; warns (``ResolutionWarning``) below 4 (THEORY.md C11)."""
    ratio = profile.short_cutoff / d
    if ratio < MIN_CUTOFF_SIZES * (1.0 - 1e-9):
        warnings.warn(f"rough layer: the profile's short cutoff {profile.short_cutoff:.6g} m is {ratio:.3g} automaton "
                      f"sizes (d = {d:.6g} m); a layer resolves wavelengths of at least {MIN_CUTOFF_SIZES:g} d = "
                      f"{MIN_CUTOFF_SIZES * d:.6g} m: use d <= {profile.short_cutoff / MIN_CUTOFF_SIZES:.6g} m "
                      f"or a profile with a longer short cutoff", ResolutionWarning, stacklevel=3)
    return ratio


def rough_layer(profile: RoughProfile, d: float, depth: float, *, kind: str = "hex", method: str = "conform",
                periodic: bool | None = None, material: int = 0, max_strain: float = 0.2) -> RoughLayer:
    """An MCA layer of automata of size d whose top follows ``profile`` (THEORY.md C11).

    The lattice (hexagonal or square, rows along x, bottom row at y = 0) spans ``depth`` from its
    bottom row (y = 0) to the mean surface y_m (the nearest whole number of rows for "conform"); the
    surface is ``y_m + h(x) - mean(h)``.
    method ``"conform"``: the lattice is mapped by ``y -> y + (h(x) - mean h) y / y_top`` (every
    top-row automaton on the profile, the bottom row flat; bonds get the mapped lengths as
    stress-free reference lengths through the returned tolerances; refused if a bond length changes
    by more than ``max_strain``). ``"carve"``: the automata of a regular lattice with their centre
    below the surface (``Packing.below_profile``), a staircase with the tops within one row height
    below the profile. periodic (default: the profile's): periodic x with the profile's period,
    which must be a whole number of lattice spacings d. Warns (``ResolutionWarning``) when the
    short cutoff is below 4 d. Linked pairs take their packing distance as r0 (``state.build``),
    so the layer is stress free; surface cells are clipped by the engine (T12).
    """
    if not isinstance(profile, RoughProfile):
        raise ValueError(f"profile is {type(profile).__name__}, expected discrete.roughness.RoughProfile")
    d = _positive("automaton size d", d)
    depth = _positive("layer depth", depth)
    if kind not in P.KINDS:
        raise ValueError(f"packing kind {kind!r} is not one of {P.KINDS}")
    if method not in METHODS:
        raise ValueError(f"method = {method!r} must be one of {METHODS}")
    if not (isinstance(max_strain, numbers.Real) and 0.0 < max_strain <= 0.25):
        raise ValueError(f"max_strain = {max_strain!r} must be in (0, 0.25] (bond length change of the mapping)")
    periodic = profile.periodic if periodic is None else bool(periodic)
    if periodic and not profile.periodic:
        raise ValueError("a periodic layer needs a periodic profile: this profile is not periodic (periodic=False); "
                         "read one period with periodic=True, or build a non-periodic layer (periodic=False)")
    L = profile.length
    if periodic:
        cols = L / d
        if abs(cols - round(cols)) > 1e-6 * max(cols, 1.0) or round(cols) < 3:
            nc = max(3, int(round(cols)))
            raise ValueError(f"the period {L:.9g} m is {cols:.6f} lattice spacings d = {d:.6g} m: a periodic layer "
                             f"needs a whole number (>= 3) of spacings; use d = period / n, e.g. d = {L / nc:.9g} m "
                             f"(n = {nc})")
    elif L < 3.0 * d:
        raise ValueError(f"the profile length {L:.6g} m holds fewer than 3 automata of size {d:.6g} m")
    check_resolution(profile, d)
    row = ROW_HEX * d if kind == "hex" else d
    hbar = profile.mean_height
    h_lo, h_hi = float(profile.heights.min()) - hbar, float(profile.heights.max()) - hbar
    x0 = profile.x0
    if method == "conform":
        n_rows = int(round(depth / row)) + 1
        if n_rows < 3:
            raise ValueError(f"layer depth {depth:.6g} m holds fewer than 3 rows of automata of size {d:.6g} m")
        y_top = (n_rows - 1) * row
        height = y_top + d
    else:
        y_top = depth
        height = y_top + h_hi + 2.0 * d
    if y_top + h_lo < 2.0 * row:
        raise ValueError(f"layer depth {depth:.6g} m is too small for the profile: its deepest valley {-h_lo:.6g} m "
                         f"below the mean leaves fewer than 2 rows (needs depth > {-h_lo + 2 * row:.6g} m)")
    if periodic:
        lattice = P.box(L, height, d, kind=kind, origin=(x0, -0.5 * d), material=material, periodic_x=True)
    else:
        lattice = P.box(L + d, height, d, kind=kind, origin=(x0 - 0.5 * d, -0.5 * d), material=material)
    period = lattice.period_x
    x, y = lattice.centres[:, 0].copy(), lattice.centres[:, 1].copy()

    def surface(xq, _y=y_top, _h=hbar):
        return _y + profile.height(xq) - _h

    if method == "conform":
        y_row_top = float(y.max())
        s = profile.height(x) - hbar
        ym = y + s * y / y_row_top
        centres = np.column_stack([x, ym])
        pi, pj = candidate_pairs(lattice.centres, lattice.sizes, 0.1 * d, period)
        dxl = minimum_image(x[pj] - x[pi], period)
        strain = np.hypot(dxl, ym[pj] - ym[pi]) / np.hypot(dxl, y[pj] - y[pi]) - 1.0
        lo, hi = float(strain.min()), float(strain.max())
        if max(hi, -lo) > max_strain:
            k = int(np.argmax(np.abs(strain)))
            raise ValueError(f"method='conform': the mapping changes the bond {pi[k]}-{pj[k]} (x = {x[pi[k]]:.6g} m) "
                             f"by {strain[k]:+.3g} (allowed {max_strain:g}): the profile is too steep over one "
                             f"automaton (its rms slope {profile.rms_slope:.3g}); use method='carve' or a smoother "
                             f"profile")
        bond_tol = max(0.02, hi + 0.01)
        overlap_tol = max(0.02, -lo + 0.01)
        pk = P.Packing(centres, d, material, kind, period_x=period)
        n_near = len(candidate_pairs(pk.centres, pk.sizes, bond_tol * d, period)[0])
        if n_near != len(pi):
            raise ValueError(f"method='conform': the mapped lattice brings {n_near - len(pi)} non-neighbours within "
                             f"the bond distance (1 + {bond_tol:.3g}) d; the profile is too steep for it, use "
                             f"method='carve'")
    else:
        pk = lattice.select(y <= surface(x) + 1e-9 * d)
        lo = hi = 0.0
        bond_tol, overlap_tol = 0.02, 0.02
    top = top_surface(pk.centres, d, period)
    bottom = np.flatnonzero(pk.centres[:, 1] < 0.25 * d)
    return RoughLayer(packing=pk, surface=surface, top=top, bottom=bottom, d=d, kind=kind, method=method,
                      profile=profile, bond_tolerance=bond_tol, overlap_tolerance=overlap_tol, strain_range=(lo, hi),
                      depth=y_top)
