"""Physics checks of the 2D Lamb's problem reference solution (continuum/analytic.py, docs/DESIGN.md section 8)."""
from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import quad

from continuum.analytic import (
    _asymptote_sums,
    flamant_surface_displacement,
    lamb_surface_cagniard,
    lamb_surface_displacement,
    lamb_surface_kernel,
    lamb_surface_velocity,
    rayleigh_speed,
    ricker,
    ricker_spectrum,
    smooth_step,
    smooth_step_spectrum,
)

C_S = 1.0
C_P = math.sqrt(3.0)
RHO = 1.0
MU = RHO * C_S**2
NU = 0.25
F0 = 1.0
T0 = 1.5
KW = dict(rho=RHO, c_p=C_P, c_s=C_S, amplitude=1.0, f0=F0, t0=T0)
C_R = rayleigh_speed(C_P, C_S)


def _speeds(nu: float) -> tuple[float, float]:
    return C_S * math.sqrt(2.0 * (1.0 - nu) / (1.0 - 2.0 * nu)), C_S


def _peak_time(t: np.ndarray, u: np.ndarray) -> float:
    i = int(np.argmax(u))
    y0, y1, y2 = u[i - 1:i + 2]
    return float(t[i] + 0.5 * (y0 - y2) / (y0 - 2.0 * y1 + y2) * (t[1] - t[0]))


def _rel_l2(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.linalg.norm(a - b) / np.linalg.norm(b))


def test_rayleigh_speed_poisson_solid() -> None:
    c_r = rayleigh_speed(C_P, C_S)
    assert abs(c_r - 0.9194) < 5e-5
    assert abs(c_r - math.sqrt(2.0 - 2.0 / math.sqrt(3.0))) < 1e-12


@pytest.mark.parametrize("nu", np.linspace(0.1, 0.45, 8))
def test_rayleigh_speed_viktorov(nu: float) -> None:
    c_p, c_s = _speeds(nu)
    x = (rayleigh_speed(c_p, c_s) / c_s) ** 2
    assert 0.0 < x < 1.0
    assert abs((2 - x) ** 2 - 4 * math.sqrt(1 - x * (c_s / c_p) ** 2) * math.sqrt(1 - x)) < 1e-12
    viktorov = (0.862 + 1.14 * nu) / (1 + nu)
    assert abs(math.sqrt(x) / viktorov - 1.0) < (5e-3 if nu >= 0.15 else 7e-3)
    assert abs(math.sqrt(x) / ((0.87 + 1.12 * nu) / (1 + nu)) - 1.0) < 2e-3


def test_rayleigh_speed_incompressible_limit() -> None:
    x = np.roots([1.0, -8.0, 24.0, -16.0])
    x = float(x[np.abs(x.imag) < 1e-12].real[0])
    assert abs(rayleigh_speed(1e5, 1.0) - math.sqrt(x)) < 1e-8


@pytest.mark.parametrize("w", [0.7 + 0j, 3.0 + 0j, 9.0 - 0.4j, 2.0 - 1.5j])
def test_source_spectra_match_quadrature(w: complex) -> None:
    def transform(f, lo, hi):
        damped = lambda s: f(s) * math.exp(w.imag * s)
        re = quad(damped, lo, hi, weight="cos", wvar=w.real, limit=400)[0]
        im = quad(damped, lo, hi, weight="sin", wvar=w.real, limit=400)[0]
        return re - 1j * im

    ref = transform(lambda s: ricker(s, F0, T0), T0 - 8.0, T0 + 8.0)
    assert abs(ricker_spectrum(w, F0, T0) - ref) < 1e-9 * max(1.0, abs(ref))
    if w.imag < 0:
        ref = transform(lambda s: smooth_step(s, F0, T0), T0 - 8.0, T0 + 60.0 / -w.imag)
        assert abs(smooth_step_spectrum(w, F0, T0) - ref) < 1e-8 * abs(ref)


@pytest.mark.parametrize("x", [0.07, 0.31, 0.5, 0.83])
def test_asymptote_sums_against_partial_sums(x: float) -> None:
    length = 1.0
    n = np.arange(1, 400_001)
    k = 2 * np.pi * n / length
    odd_ref = -2.0 / length * np.cumsum(np.sin(k * x) / k)
    even_ref = 2.0 / length * np.cumsum(np.cos(k * x) / k)
    odd, even = _asymptote_sums(np.array([x]), length)
    assert abs(odd[0] - odd_ref[-200_000:].mean()) < 1e-6
    assert abs(even[0] - even_ref[-200_000:].mean()) < 1e-6
    assert abs(odd[0] + 0.5 - x / length) < 1e-15


def test_kernel_tends_to_flamant() -> None:
    k = np.array([-3.0, 0.5, 2.0, 7.0])
    for w in (1e-5 - 1e-7j, 1e-4):
        kx, kz = lamb_surface_kernel(k, w, rho=RHO, c_p=C_P, c_s=C_S)
        np.testing.assert_allclose(kz * np.abs(k), (1 - NU) / MU, rtol=1e-6)
        np.testing.assert_allclose(kx * k, -1j * (1 - 2 * NU) / (2 * MU), rtol=1e-6)
    kx, kz = lamb_surface_kernel(np.array([1e4, -1e5]), 1.0 - 0.1j, rho=RHO, c_p=C_P, c_s=C_S)
    np.testing.assert_allclose(kz * np.abs([1e4, -1e5]), (1 - NU) / MU, rtol=1e-6)
    kx_even, kz_even = lamb_surface_kernel(-k, 2.0 - 0.1j, rho=RHO, c_p=C_P, c_s=C_S)
    kx_ref, kz_ref = lamb_surface_kernel(k, 2.0 - 0.1j, rho=RHO, c_p=C_P, c_s=C_S)
    np.testing.assert_allclose(kz_even, kz_ref, rtol=1e-14)
    np.testing.assert_allclose(kx_even, -kx_ref, rtol=1e-14)


def test_smooth_step_reaches_flamant_static_solution() -> None:
    x = np.array([0.5, 1.0, 2.0, -1.0])
    t = np.linspace(0.0, 30.0, 151)
    kw = dict(KW, wavelet="smooth_step")
    ux, uz = lamb_surface_displacement(x, t, **kw)
    cx, cz = lamb_surface_cagniard(x, t, **kw)
    fx, fz = flamant_surface_displacement(x, rho=RHO, c_p=C_P, c_s=C_S, force=1.0)
    late = t > np.abs(x).max() / C_R + T0 + 2.0 / F0
    assert abs(fx[0] + (1 - 2 * NU) / (4 * MU)) < 1e-15
    assert np.abs(ux[:, late] - fx[:, None]).max() < 1e-5 * abs(fx[0])
    assert np.abs(cx[:, late] - fx[:, None]).max() < 1e-10 * abs(fx[0])
    for u in (uz, cz):
        assert abs((u[0, -1] - u[2, -1]) / (fz[0] - fz[2]) - 1.0) < 4e-3
        assert abs((u[1, -1] - u[2, -1]) / (fz[1] - fz[2]) - 1.0) < 4e-3
        np.testing.assert_allclose(u[3], u[1], rtol=0, atol=1e-12)


@pytest.fixture(scope="module")
def near_field() -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    x = np.linspace(4.0, 8.0, 9) * C_S / F0
    t = np.linspace(0.0, 14.0, 1401)
    ux, uz = lamb_surface_displacement(x, t, **KW)
    return x, t, ux, uz


def test_causality(near_field) -> None:
    x, t, ux, uz = near_field
    for xi, uxi, uzi in zip(x, ux, uz):
        for u in (uxi, uzi):
            peak = np.abs(u).max()
            assert np.abs(u[t < T0 - 3.0 / F0 + xi / C_P]).max() < 1e-3 * peak
            assert np.abs(u[t < T0 - 1.5 / F0 + xi / C_P]).max() < 1e-6 * peak


def test_rayleigh_arrival_moves_at_c_r(near_field) -> None:
    x, t, ux, uz = near_field
    t_z = [_peak_time(t, u) for u in uz]
    t_x = [_peak_time(t, -u) for u in ux]
    slope_z, _ = np.polyfit(x, t_z, 1)
    slope_x, icpt_x = np.polyfit(x, t_x, 1)
    assert abs(1.0 / (slope_z * C_R) - 1.0) < 5e-3
    assert abs(1.0 / (slope_x * C_R) - 1.0) < 5e-3
    assert abs(icpt_x - T0) < 0.01 / F0
    assert np.all(np.argmax(np.abs(ux), axis=1) == np.argmax(-ux, axis=1))


def test_p_onset_moves_at_c_p() -> None:
    x = np.linspace(8.0, 16.0, 5) * C_S / F0
    t = np.linspace(0.0, 12.0, 1201)
    ux, uz = lamb_surface_displacement(x, t, **dict(KW, k_max_factor=10.0))
    for u in (ux, uz):
        onset = []
        for xi, ui in zip(x, u):
            a = np.abs(ui) * (t < xi / C_S + T0 - 1.2 / F0)
            thr = 0.05 * a.max()
            j = int(np.argmax(a > thr))
            onset.append(t[j - 1] + (thr - a[j - 1]) / (a[j] - a[j - 1]) * (t[1] - t[0]))
        slope, _ = np.polyfit(x, onset, 1)
        assert abs(1.0 / (slope * C_P) - 1.0) < 5e-3


def test_rayleigh_motion_is_retrograde(near_field) -> None:
    x, t, ux, uz = near_field
    dt = t[1] - t[0]
    win = np.abs(t - (T0 + x[-1] / C_R)) < 1.5 / F0
    vx, vz = np.gradient(ux[-1], dt), np.gradient(uz[-1], dt)
    orbit = np.sum((ux[-1] * vz - uz[-1] * vx)[win])
    scale = np.sum((np.abs(ux[-1] * vz) + np.abs(uz[-1] * vx))[win])
    assert orbit < -0.8 * scale


def test_discrete_wavenumber_converged() -> None:
    x = np.array([1.0, 5.0, 10.0]) * C_S / F0
    t = np.linspace(0.0, 15.0, 600)
    ux, uz = lamb_surface_displacement(x, t, **KW)
    t_end = max(t.max(), T0 + 2.0 / F0)
    length = 1.1 * (x.max() + C_P * t_end)
    ux2, uz2 = lamb_surface_displacement(x, t, **KW, k_max_factor=40.0, length=2.0 * length)
    assert _rel_l2(ux, ux2) < 1e-3
    assert _rel_l2(uz, uz2) < 1e-3
    ux3, uz3 = lamb_surface_displacement(x, t, **KW, alias_damping=1e-9, period_factor=6.0)
    assert _rel_l2(ux, ux3) < 1e-4
    assert _rel_l2(uz, uz3) < 1e-4


def test_matches_cagniard_de_hoop() -> None:
    x = np.array([0.3, 2.0, 7.0, -4.0]) * C_S / F0
    t = np.linspace(0.0, 12.0, 700)
    for disp, cag in ((lamb_surface_displacement, {}), (lamb_surface_velocity, {"velocity": True})):
        ux, uz = disp(x, t, **KW)
        cx, cz = lamb_surface_cagniard(x, t, **KW, **cag)
        for i in range(x.size):
            assert _rel_l2(ux[i], cx[i]) < 1e-5
            assert _rel_l2(uz[i], cz[i]) < 1e-5
    nu_ref = 0.4
    c_p, c_s = _speeds(nu_ref)
    kw = dict(KW, c_p=c_p, c_s=c_s, rho=2.0, amplitude=3.0)
    ux, uz = lamb_surface_displacement(x[:2], t, **kw)
    cx, cz = lamb_surface_cagniard(x[:2], t, **kw)
    assert _rel_l2(ux, cx) < 1e-5 and _rel_l2(uz, cz) < 1e-5


def _rayleigh_residue_pulse(x: float, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rayleigh-pole term u_R(x, w) = -i Res_{k_R}[K(k, w)] P(w) e^{-i k_R x} (closing Im k < 0)."""
    w = 1.0
    k = w / C_R
    ks2, kp2 = (w / C_S) ** 2, (w / C_P) ** 2
    nu_p, nu_s = math.sqrt(k * k - kp2), math.sqrt(k * k - ks2)
    d_r = 8 * k * (2 * k * k - ks2) - 8 * k * nu_p * nu_s - 4 * k**3 * (nu_s / nu_p + nu_p / nu_s)
    res_z = -ks2 * nu_p / (MU * d_r)
    res_x = 1j * k * ((2 * k * k - ks2) - 2 * nu_p * nu_s) / (MU * d_r)
    dt, n = 0.005, 1 << 14
    tt = np.arange(n) * dt
    spec = np.fft.rfft(ricker(tt, F0, T0)) * dt
    om = 2 * np.pi * np.fft.rfftfreq(n, dt)
    phase = np.exp(-1j * om * x / C_R) * (om > 0)
    uz = np.fft.irfft(-1j * res_z * spec * phase, n) / dt
    ux = np.fft.irfft(-1j * res_x * spec * phase, n) / dt
    return np.interp(t, tt, ux), np.interp(t, tt, uz)


def test_far_field_equals_rayleigh_residue() -> None:
    x = 10.0 * C_S / F0
    t = np.linspace(x / C_R + T0 - 2.0 / F0, x / C_R + T0 + 2.0 / F0, 401)
    ux, uz = lamb_surface_displacement(np.array([x]), t, **KW)
    rx, rz = _rayleigh_residue_pulse(x, t)
    assert _rel_l2(ux[0], rx) < 0.03
    assert _rel_l2(uz[0], rz) < 0.03
    ux20, uz20 = lamb_surface_displacement(np.array([2 * x]), t + x / C_R, **KW)
    assert _rel_l2(ux20[0], rx) < 0.6 * _rel_l2(ux[0], rx)


def test_runtime_and_shapes() -> None:
    import time

    x = np.linspace(1.0, 10.0, 10)
    t = np.linspace(0.0, 16.0, 1000)
    start = time.perf_counter()
    ux, uz = lamb_surface_displacement(x, t, **KW)
    assert time.perf_counter() - start < 10.0
    assert ux.shape == uz.shape == (10, 1000)
    assert np.all(np.isfinite(ux)) and np.all(np.isfinite(uz))


def test_rejects_bad_input() -> None:
    with pytest.raises(ValueError):
        lamb_surface_displacement([0.0, 1.0], [0.0, 1.0], **KW)
    with pytest.raises(ValueError):
        rayleigh_speed(1.0, 1.0)
    with pytest.raises(ValueError):
        lamb_surface_displacement([1.0], [0.0], **dict(KW, wavelet="gabor"))
