"""Semi-analytic surface seismograms of 2D Lamb's problem (plane strain), docs/DESIGN.md section 8.

Elastic half-space z > 0 (z into the solid), free surface z = 0, vertical line load
P(t) = amplitude * s(t) per unit thickness at x = 0, positive along +z (pushing into the
solid).  Conventions: f(k) = int f(x) e^{ikx} dx, f(x) = (1/2pi) int f(k) e^{-ikx} dk,
time factor e^{iwt}, F(w) = int f(t) e^{-iwt} dt.  With mu = rho c_s^2, k_a = w / c_a,
nu_a = sqrt(k^2 - k_a^2) (Re >= 0) and R(k) = (2k^2 - k_s^2)^2 - 4 k^2 nu_p nu_s:

    u_z(k, w) = -k_s^2 nu_p P(w) / (mu R),
    u_x(k, w) = i k P(w) ((2k^2 - k_s^2) - 2 nu_p nu_s) / (mu R).

Two independent evaluations are provided:

* ``lamb_surface_displacement`` / ``lamb_surface_velocity``: discrete wavenumber sum
  (Bouchon) on complex frequencies w = w_r - i eps, with the static (Flamant) asymptotes
  u_z -> P (1 - nu) / (mu |k|), u_x -> -i P / (2 (lambda + mu) k) subtracted term by term
  and summed in closed form.
* ``lamb_surface_cagniard``: Cagniard-de Hoop time-domain form of the same problem,
  u_a(x, t) = (1 / (pi mu)) int Im F_a(p + i0) P(t - p |x|) dp, p = horizontal slowness.

Only numpy and scipy are used.
"""
from __future__ import annotations

import math
from typing import Any, Callable

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import brentq
from scipy.special import erf

__all__ = [
    "rayleigh_speed",
    "ricker",
    "ricker_derivative",
    "ricker_spectrum",
    "smooth_step",
    "smooth_step_spectrum",
    "lamb_surface_kernel",
    "flamant_surface_displacement",
    "lamb_surface_displacement",
    "lamb_surface_velocity",
    "lamb_surface_cagniard",
]

_WAVELETS = ("ricker", "smooth_step")
_HALF_WIDTH = 2.0


def _check_speeds(c_p: float, c_s: float) -> None:
    if not (math.isfinite(c_p) and math.isfinite(c_s) and c_p > c_s > 0.0):
        raise ValueError(f"need finite c_p > c_s > 0, got c_p={c_p}, c_s={c_s}")


def rayleigh_speed(c_p: float, c_s: float) -> float:
    """Rayleigh speed c_R: root x = (c_R/c_s)^2 in (0, 1) of
    (2 - x)^2 = 4 sqrt(1 - x c_s^2/c_p^2) sqrt(1 - x)  (docs/DESIGN.md section 8)."""
    _check_speeds(c_p, c_s)
    g = (c_s / c_p) ** 2

    def f(x: float) -> float:
        return (2.0 - x) ** 2 - 4.0 * math.sqrt(1.0 - x * g) * math.sqrt(1.0 - x)

    x = brentq(f, 1e-6, 1.0, xtol=1e-15, rtol=4.0 * np.finfo(float).eps, maxiter=200)
    return c_s * math.sqrt(x)


def ricker(t: ArrayLike, f0: float, t0: float) -> NDArray[np.float64]:
    """Ricker wavelet (1 - 2 y^2) exp(-y^2), y = pi f0 (t - t0)."""
    y2 = (math.pi * f0 * (np.asarray(t, dtype=float) - t0)) ** 2
    return (1.0 - 2.0 * y2) * np.exp(-y2)


def ricker_derivative(t: ArrayLike, f0: float, t0: float) -> NDArray[np.float64]:
    """Time derivative of ``ricker``: pi f0 (4 y^3 - 6 y) exp(-y^2)."""
    y = math.pi * f0 * (np.asarray(t, dtype=float) - t0)
    return math.pi * f0 * (4.0 * y**3 - 6.0 * y) * np.exp(-y * y)


def ricker_spectrum(w: ArrayLike, f0: float, t0: float) -> NDArray[np.complex128]:
    """F(w) = int ricker(t) e^{-iwt} dt = sqrt(pi) w^2 / (2 a^3) exp(-w^2/(4 a^2) - i w t0),
    a = pi f0; entire in w, valid for complex w."""
    a = math.pi * f0
    w = np.asarray(w, dtype=complex)
    return math.sqrt(math.pi) * w**2 / (2.0 * a**3) * np.exp(-(w**2) / (4.0 * a * a) - 1j * w * t0)


def smooth_step(t: ArrayLike, f0: float, t0: float) -> NDArray[np.float64]:
    """Smooth unit step (1 + erf(pi f0 (t - t0))) / 2 (rise time ~ 1/f0)."""
    return 0.5 * (1.0 + erf(math.pi * f0 * (np.asarray(t, dtype=float) - t0)))


def _smooth_step_derivative(t: ArrayLike, f0: float, t0: float) -> NDArray[np.float64]:
    a = math.pi * f0
    y = a * (np.asarray(t, dtype=float) - t0)
    return a / math.sqrt(math.pi) * np.exp(-y * y)


def smooth_step_spectrum(w: ArrayLike, f0: float, t0: float) -> NDArray[np.complex128]:
    """F(w) = exp(-w^2/(4 a^2) - i w t0) / (i w), a = pi f0, for Im w < 0."""
    a = math.pi * f0
    w = np.asarray(w, dtype=complex)
    return np.exp(-(w**2) / (4.0 * a * a) - 1j * w * t0) / (1j * w)


_SPECTRA: dict[str, Callable[[ArrayLike, float, float], NDArray[np.complex128]]] = {
    "ricker": ricker_spectrum,
    "smooth_step": smooth_step_spectrum,
}
_TIME_FUNCTIONS = {
    ("ricker", False): ricker,
    ("ricker", True): ricker_derivative,
    ("smooth_step", False): smooth_step,
    ("smooth_step", True): _smooth_step_derivative,
}


def _lame(rho: float, c_p: float, c_s: float) -> tuple[float, float]:
    if not (math.isfinite(rho) and rho > 0.0):
        raise ValueError(f"need finite rho > 0, got {rho}")
    _check_speeds(c_p, c_s)
    mu = rho * c_s**2
    return rho * c_p**2 - 2.0 * mu, mu


def _flamant_constants(rho: float, c_p: float, c_s: float) -> tuple[float, float]:
    """(A_x, A_z) with u_x -> -i A_x P / k, u_z -> A_z P / |k| as |k| -> infinity."""
    lam, mu = _lame(rho, c_p, c_s)
    return 1.0 / (2.0 * (lam + mu)), (lam + 2.0 * mu) / (2.0 * mu * (lam + mu))


def lamb_surface_kernel(
    k: ArrayLike, w: ArrayLike, *, rho: float, c_p: float, c_s: float
) -> tuple[NDArray[np.complex128], NDArray[np.complex128]]:
    """Surface response per unit load spectrum, (u_x, u_z)(k, w) / P(w) (module docstring);
    k and w broadcast; w complex with Im w < 0, or real w >= 0 (limit from below).

    For |k| > 2 |k_s| the cancelling differences are rationalised, with g = c_s^2/c_p^2 and a = 2k^2:
    R = k_s^2 N / D, N = 2a^3 (g - 1) + 2a^2 k_s^2 (3 - 2g) - 4a k_s^4 + k_s^6,
    D = (2k^2 - k_s^2)^2 + 4k^2 nu_p nu_s, (2k^2 - k_s^2) - 2 nu_p nu_s
    = k_s^2 (4g k^2 + (1 - 4g) k_s^2) / ((2k^2 - k_s^2) + 2 nu_p nu_s).
    """
    _, mu = _lame(rho, c_p, c_s)
    k = np.asarray(k, dtype=float)
    w = np.asarray(w, dtype=complex)
    g = (c_s / c_p) ** 2
    k2 = k * k
    ks2 = (w / c_s) ** 2
    nu_p = np.sqrt(k2 - g * ks2)
    nu_s = np.sqrt(k2 - ks2)
    s = 2.0 * k2 - ks2
    nn = nu_p * nu_s
    far = k2 > 4.0 * np.abs(ks2)
    with np.errstate(divide="ignore", invalid="ignore"):
        mr = mu * (s * s - 4.0 * k2 * nn)
        near_x, near_z = 1j * k * (s - 2.0 * nn) / mr, -ks2 * nu_p / mr
        a = 2.0 * k2
        md = mu * (2.0 * a**3 * (g - 1.0) + 2.0 * a * a * ks2 * (3.0 - 2.0 * g) - 4.0 * a * ks2**2 + ks2**3)
        d = s * s + 4.0 * k2 * nn
        far_x = 1j * k * (4.0 * g * k2 + (1.0 - 4.0 * g) * ks2) * d / (md * (s + 2.0 * nn))
        far_z = -nu_p * d / md
    return np.where(far, far_x, near_x), np.where(far, far_z, near_z)


def flamant_surface_displacement(
    x: ArrayLike, *, rho: float, c_p: float, c_s: float, force: float, x_ref: float = 1.0
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Static (Flamant) surface displacement under a line load ``force`` into the solid:
    u_x = -(1 - 2 nu) P sign(x) / (4 mu), u_z = (1 - nu) P log(x_ref / |x|) / (pi mu)."""
    lam, mu = _lame(rho, c_p, c_s)
    nu = lam / (2.0 * (lam + mu))
    x = np.asarray(x, dtype=float)
    return (-(1.0 - 2.0 * nu) * force / (4.0 * mu) * np.sign(x),
            (1.0 - nu) * force / (math.pi * mu) * np.log(x_ref / np.abs(x)))


def _asymptote_sums(x: NDArray[np.float64], length: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Closed forms of (1/L) sum_{n != 0} e^{-i k_n x} (-i / k_n) = -(1/2 - x/L) (0 < x < L, odd,
    L-periodic) and (1/L) sum_{n != 0} e^{-i k_n x} / |k_n| = -log|2 sin(pi x / L)| / pi,
    k_n = 2 pi n / L."""
    xm = np.mod(x, length)
    odd = np.where(xm == 0.0, 0.0, xm / length - 0.5)
    return odd, -np.log(np.abs(2.0 * np.sin(math.pi * x / length))) / math.pi


def _prepare(
    x: ArrayLike, t: ArrayLike, f0: float, wavelet: str
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    x = np.atleast_1d(np.asarray(x, dtype=float))
    t = np.atleast_1d(np.asarray(t, dtype=float))
    if x.ndim != 1 or t.ndim != 1:
        raise ValueError("x and t must be scalars or 1D arrays")
    if not np.all(np.isfinite(x)) or np.any(x == 0.0):
        raise ValueError("receivers need finite x != 0 (the surface response is singular under the load)")
    if not np.all(np.isfinite(t)):
        raise ValueError("t must be finite")
    if not (math.isfinite(f0) and f0 > 0.0):
        raise ValueError(f"need f0 > 0, got {f0}")
    if wavelet not in _WAVELETS:
        raise ValueError(f"wavelet must be one of {_WAVELETS}, got {wavelet!r}")
    return x, t


def lamb_surface_displacement(
    x: ArrayLike,
    t: ArrayLike,
    *,
    rho: float,
    c_p: float,
    c_s: float,
    amplitude: float,
    f0: float,
    t0: float,
    wavelet: str = "ricker",
    velocity: bool = False,
    k_max_factor: float = 20.0,
    f_max_factor: float = 5.0,
    period_factor: float = 4.0,
    alias_damping: float = 1e-7,
    length: float | None = None,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Surface displacement (u_x, u_z), each of shape (len(x), len(t)), by the discrete
    wavenumber method (docs/DESIGN.md section 8).

    P(t) = amplitude * s(t) with s = ``ricker`` or ``smooth_step`` (f0, t0).  With k_n = 2 pi n / L,
    w_m = 2 pi m / T_p - i eps and the kernel K of ``lamb_surface_kernel``:

        u(x, t) = e^{eps t} / T_p sum_m P(w_m) e^{i Re(w_m) t} U(x, w_m),
        U_z = (1/L) sum_n (K_z - A_z/|k_n|) e^{-i k_n x} - A_z log|2 sin(pi x/L)| / pi,
        U_x = (1/L) sum_n (K_x + i A_x/k_n) e^{-i k_n x} - A_x (1/2 - x/L),

    A_z = (lambda + 2 mu) / (2 mu (lambda + mu)), A_x = 1 / (2 (lambda + mu)); the n = 0 terms
    are used without asymptote.  Defaults: t_end = max(t_max, t0 + 2/f0),
    T_p = period_factor * (t_end - min(0, t_min)), eps = -log(alias_damping) / T_p,
    L = 1.1 (x_max + c_p (t_end + max(0, 2/f0 - t0))),
    frequencies up to f_max_factor * f0, k up to k_max_factor * 2 pi f_max / c_s.
    ``velocity=True`` returns the time derivative (factor i w).
    """
    x, t = _prepare(x, t, f0, wavelet)
    a_x, a_z = _flamant_constants(rho, c_p, c_s)
    if not (0.0 < alias_damping < 1.0 and period_factor >= 1.0 and k_max_factor > 0 and f_max_factor > 0):
        raise ValueError("need 0 < alias_damping < 1, period_factor >= 1, k_max_factor > 0, f_max_factor > 0")
    t_end = max(float(t.max()), t0 + _HALF_WIDTH / f0)
    period = period_factor * (t_end - min(0.0, float(t.min())))
    eps = -math.log(alias_damping) / period
    x_abs = np.abs(x)
    if length is None:
        length = 1.1 * (float(x_abs.max()) + c_p * (t_end + max(0.0, _HALF_WIDTH / f0 - t0)))
    if not length > 2.0 * float(x_abs.max()):
        raise ValueError(f"spatial period {length} too short for receivers up to |x| = {x_abs.max()}")

    f_max = f_max_factor * f0
    n_w = int(math.ceil(f_max * period)) + 1
    w = 2.0 * math.pi * np.arange(n_w) / period - 1j * eps
    k_max = k_max_factor * 2.0 * math.pi * f_max / c_s
    n_k = int(math.ceil(k_max * length / (2.0 * math.pi))) + 1
    k = 2.0 * math.pi * np.arange(n_k) / length

    kx = np.outer(k, x_abs)
    cos_w = np.cos(kx)
    cos_w[1:] *= 2.0
    sin_w = -2.0 * np.sin(kx)
    inv_k = np.zeros_like(k)
    inv_k[1:] = 1.0 / k[1:]

    s_z = np.empty((n_w, x.size), dtype=complex)
    s_x = np.empty((n_w, x.size), dtype=complex)
    block = max(1, int(2_000_000 // n_k))
    for i in range(0, n_w, block):
        kern_x, kern_z = lamb_surface_kernel(k[None, :], w[i:i + block, None], rho=rho, c_p=c_p, c_s=c_s)
        kern_z -= a_z * inv_k
        kern_x += 1j * a_x * inv_k
        s_z[i:i + block] = kern_z.real @ cos_w + 1j * (kern_z.imag @ cos_w)
        s_x[i:i + block] = 1j * (kern_x.real @ sin_w + 1j * (kern_x.imag @ sin_w))
    odd, even = _asymptote_sums(x_abs, length)
    u_z_w = s_z / length + a_z * even
    u_x_w = (s_x / length + a_x * odd) * np.sign(x)

    spec = amplitude * _SPECTRA[wavelet](w, f0, t0)
    if velocity:
        spec = spec * (1j * w)
    coef = np.full(n_w, 2.0 / period)
    coef[0] = 1.0 / period
    synth = (coef * spec)[:, None] * np.exp(1j * np.outer(w.real, t))
    growth = np.exp(eps * t)
    return (u_x_w.T @ synth).real * growth, (u_z_w.T @ synth).real * growth


def lamb_surface_velocity(
    x: ArrayLike, t: ArrayLike, **kwargs: Any
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Surface velocity (v_x, v_z): ``lamb_surface_displacement(..., velocity=True)``."""
    kwargs["velocity"] = True
    return lamb_surface_displacement(x, t, **kwargs)


def _gauss_panels(lo: float, hi: float, n_panels: int, order: int = 16) -> tuple[NDArray, NDArray]:
    g, gw = np.polynomial.legendre.leggauss(order)
    edges = np.linspace(lo, hi, n_panels + 1)
    half = 0.5 * np.diff(edges)
    mid = 0.5 * (edges[1:] + edges[:-1])
    return (mid[:, None] + half[:, None] * g).ravel(), (half[:, None] * gw).ravel()


def _rayleigh_function_factor(c_p: float, c_s: float, c_r: float) -> Callable[[NDArray], NDArray]:
    """Q2 with R_L(p) R_L*(p) = (p^2 - p_R^2) Q2(p^2), R_L* = (1/c_s^2 - 2p^2)^2 - 4p^2 g_p g_s."""
    s, pp = c_s**-2, c_p**-2
    cubic = np.array([16.0 * (pp - s), 8.0 * s * (3.0 * s - 2.0 * pp), -8.0 * s**3, s**4])
    quad, _ = np.polydiv(cubic, np.array([1.0, -(c_r**-2)]))
    return lambda q: np.polyval(quad, q)


def lamb_surface_cagniard(
    x: ArrayLike,
    t: ArrayLike,
    *,
    rho: float,
    c_p: float,
    c_s: float,
    amplitude: float,
    f0: float,
    t0: float,
    wavelet: str = "ricker",
    velocity: bool = False,
    panels_per_period: float = 6.0,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Surface (u_x, u_z) of shape (len(x), len(t)) by the Cagniard-de Hoop method.

    With g_a = sqrt(1/c_a^2 - p^2) (Re >= 0, g_a(p + i0) = -i sqrt(p^2 - 1/c_a^2) for p > 1/c_a),
    R_L(p) = (1/c_s^2 - 2p^2)^2 + 4 p^2 g_p g_s, F_x = p (1/c_s^2 - 2p^2 - 2 g_p g_s) / R_L and
    F_z = g_p / (c_s^2 R_L), the impulse response is G_a = Im F_a(t/|x| + i0) / (pi mu |x|):

        u_a(x, t) = amplitude / (pi mu) int_{1/c_p}^inf Im F_a(p + i0) s(t - p|x|) dp,

    the Rayleigh pole p_R = 1/c_R giving a delta term -b s(t - p_R|x|) / mu in u_x
    (b = residue of F_x) and a principal value in u_z; u_x is odd and u_z even in x.
    ``velocity=True`` uses s' in place of s.
    """
    x, t = _prepare(x, t, f0, wavelet)
    _, mu = _lame(rho, c_p, c_s)
    c_r = rayleigh_speed(c_p, c_s)
    src = _TIME_FUNCTIONS[(wavelet, velocity)]
    sp, ss, p_r = 1.0 / c_p, 1.0 / c_s, 1.0 / c_r
    q2 = _rayleigh_function_factor(c_p, c_s, c_r)

    def f_body(p: NDArray) -> tuple[NDArray, NDArray]:
        g_p = -1j * np.sqrt(p * p - sp * sp)
        g_s = np.sqrt(ss * ss - p * p + 0j)
        r_l = (ss * ss - 2.0 * p * p) ** 2 + 4.0 * p * p * g_p * g_s
        return (p * (ss * ss - 2.0 * p * p - 2.0 * g_p * g_s) / r_l).imag, (ss * ss * g_p / r_l).imag

    def h_pole(p: NDArray) -> NDArray:
        alpha = np.sqrt(p * p - sp * sp)
        r_star = (ss * ss - 2.0 * p * p) ** 2 + 4.0 * p * p * alpha * np.sqrt(np.maximum(p * p - ss * ss, 0.0))
        return -ss * ss * alpha * r_star / ((p + p_r) * q2(p * p))

    alpha_r = math.sqrt(p_r**2 - sp**2)
    beta_r = math.sqrt(p_r**2 - ss**2)
    r_star_r = (ss * ss - 2.0 * p_r**2) ** 2 + 4.0 * p_r**2 * alpha_r * beta_r
    dr_l = 2.0 * p_r * float(q2(p_r**2)) / r_star_r
    b_x = p_r * (ss * ss - 2.0 * p_r**2 + 2.0 * alpha_r * beta_r) / dr_l
    h_r = float(h_pole(np.array([p_r]))[0])

    u_x = np.empty((x.size, t.size))
    u_z = np.empty((x.size, t.size))
    for j, xa in enumerate(np.abs(x)):
        p_max = max((float(t.max()) - t0 + _HALF_WIDTH / f0) / xa, 1.5 * p_r)
        n_per = panels_per_period * f0 * xa

        def panels(span: float) -> int:
            return max(4, int(math.ceil(n_per * span)))

        th, wth = _gauss_panels(0.0, math.pi, panels(0.5 * math.pi * (ss - sp)))
        p1 = sp + 0.5 * (ss - sp) * (1.0 - np.cos(th))
        w1 = wth * 0.5 * (ss - sp) * np.sin(th)
        fx1, fz1 = f_body(p1)
        uu, wu = _gauss_panels(0.0, 1.0, panels(2.0 * (p_r - ss)))
        p2 = ss + (p_r - ss) * uu * uu
        w2 = wu * 2.0 * (p_r - ss) * uu
        p3, w3 = _gauss_panels(p_r, p_max, panels(p_max - p_r))
        p23 = np.concatenate([p2, p3])
        d = p23 - p_r
        w23 = np.concatenate([w2, w3]) / d
        h23 = w23 * h_pole(p23)
        pv = math.log((p_max - p_r) / (p_r - ss)) - w23.sum()
        step = max(1, int(4_000_000 // (p1.size + p23.size)))
        for i in range(0, t.size, step):
            tc = t[i:i + step]
            s1 = src(tc[None, :] - p1[:, None] * xa, f0, t0)
            s_r = src(tc - p_r * xa, f0, t0)
            iz = (fz1 * w1) @ s1 + h23 @ src(tc[None, :] - p23[:, None] * xa, f0, t0) + pv * h_r * s_r
            u_x[j, i:i + step] = amplitude * (((fx1 * w1) @ s1) / (math.pi * mu) - b_x * s_r / mu) * np.sign(x[j])
            u_z[j, i:i + step] = amplitude * iz / (math.pi * mu)
    return u_x, u_z
