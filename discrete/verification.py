"""Verification cases of the MCA engine (docs/DESIGN.md section 6), run by ``python -m hybrid verify``.

Every case returns ``{"case", "passed", "params", "metrics", "tolerances"}`` with plain
JSON numbers; with ``out`` it also writes pictures / ``.npz`` there.
"""
from __future__ import annotations

import math
from pathlib import Path
from typing import Callable

import numpy as np

from hybrid.report import report as _report, within

from . import packing as P
from .materials import Material
from .output import save_plot
from .simulation import Simulation

D = 1e-3  # automaton size used by the cases (m)

# Tolerances: measured value (quick / full) and the reason beside each; a 10-fold regression of
# any bounded metric fails at least the quick variant (run by the test suite).
WAVE_TOL = {"c_p_rel_error": 0.012, "c_s_rel_error": 0.005}
WAVE_REASONS = {
    "c_p_rel_error": "measured -0.71% / -0.71% (wavelength 24 d in both): lattice dispersion, the "
                     "chain group velocity cos(pi a / lambda) - 1 = -0.64% for the row spacing "
                     "a = 0.866 d; 1.2% < 2x",
    "c_s_rel_error": "measured -0.17% / -0.17%: lattice dispersion; 0.5% = 3x",
}
RAYLEIGH_TOL = {"c_R_rel_error": 0.005, "c_p_rel_error": 0.02}
RAYLEIGH_REASONS = {
    "c_R_rel_error": "measured -0.21% (lambda_R = 16 d) / -0.007% (36 d), third-order convergence "
                     "in d / lambda_R (THEORY.md T12 table); 0.5% = 2.4x the coarse value",
    "c_p_rel_error": "measured +0.43% / +0.94%: not converging with d / lambda, consistent with a "
                     "near-field phase of the line source between 1.5 and 3.5 P wavelengths (the "
                     "same in wavelengths at both sizes) less the coarse packing's dispersion; 2%",
}
ENERGY_TOL = {"max_rel_energy_drift": 1e-7, "min_kinetic_fraction": 0.75}
ENERGY_REASONS = {
    "max_rel_energy_drift": "leapfrog is symplectic and the forces are gradients of one energy (T3): "
                            "the estimate oscillates at O(dt^2) without trend; measured 4.1e-8 (16^2) "
                            "/ 1.5e-8 (30^2); 1e-7",
    "min_kinetic_fraction": "the vibration must exchange energy (starts all kinetic): measured 0.56 / "
                            "0.54, bound 0.75 (upper)",
}
PLASTIC_TOL = {"yield_rel_error": 0.015, "unloading_rel_error": 0.01, "loading_rel_error": 0.005,
               "reaction_yield_rel_error": 0.01, "reaction_unloading_rel_error": 0.01,
               "reaction_loading_rel_error": 0.01}
PLASTIC_REASONS = {
    "yield_rel_error": "bilinear-fit intersection: measured 0.60% (16 x 12 block loaded in 40 "
                       "transit times) / 0.09% (30 x 20, 60); 1.5% = 2.5x the quick value",
    "unloading_rel_error": "measured +0.52% / +0.48%: a size-independent offset (source not "
                           "isolated); 1% = 2x",
    "loading_rel_error": "elastic branch: measured 0.10% / 0.10%; 0.5%",
    "reaction_yield_rel_error": "grip reaction less the mass-damping drag, / clipped height (T14): "
                                "measured -0.03% / -0.16%; 1%",
    "reaction_unloading_rel_error": "measured -0.29% / -0.19%; 1% = 3.5x",
    "reaction_loading_rel_error": "measured -0.33% / -0.04%; 1% = 3x",
}
FRACTURE_TOL = {"bar_strength_rel_error": 0.005, "bar_modulus_rel_error": 0.003,
                "first_break_distance_to_tip": 1.0 * D, "crack_max_deviation_from_notch_line": 1.0 * D}
FRACTURE_REASONS = {
    "bar_strength_rel_error": "homogeneous bar (T13): breaks at the threshold up to the strain step and "
                              "the geometric nonlinearity; measured 0.084% / 0.068%; 0.5%",
    "bar_modulus_rel_error": "homogeneous plane-strain uniaxial stress reproduces E/(1-nu^2) (T4): "
                             "measured 0.044% / 0.043%; 0.3%",
    "first_break_distance_to_tip": "the first broken bond is at the notch tip: midpoint 0.66 d "
                                   "(0.5 d along, 0.43 d across) from the tip point at both sizes; "
                                   "the bonds one spacing further along are 1.56 d away; 1 d",
    "crack_max_deviation_from_notch_line": "a straight crack cuts the bonds across the notch line, "
                                           "midpoints 0.43 d (half a row) off it: measured 0.43 d at "
                                           "both sizes; a one-row deflection gives 1.3 d; 1 d",
}


def ricker(t, f0: float, t0: float):
    """Ricker wavelet (1 - 2 a) exp(-a), a = (pi f0 (t - t0))^2."""
    a = (math.pi * f0 * (np.asarray(t) - t0)) ** 2
    return (1.0 - 2.0 * a) * np.exp(-a)


def delay(trace_a: np.ndarray, trace_b: np.ndarray, dt: float) -> float:
    """Time by which ``trace_b`` lags ``trace_a`` (cross-correlation peak, parabolic refinement)."""
    a = trace_a - trace_a.mean()
    b = trace_b - trace_b.mean()
    n = len(a)
    cc = np.fft.irfft(np.fft.rfft(b, 2 * n) * np.conj(np.fft.rfft(a, 2 * n)), 2 * n)
    cc = np.concatenate([cc[-(n - 1):], cc[:n]])
    k = int(np.argmax(cc))
    shift = 0.0
    if 0 < k < len(cc) - 1:
        y0, y1, y2 = cc[k - 1], cc[k], cc[k + 1]
        den = y0 - 2 * y1 + y2
        shift = 0.5 * (y0 - y2) / den if den != 0 else 0.0
    return (k - (n - 1) + shift) * dt


def _fit_gradient(x: np.ndarray, u: np.ndarray):
    """Least-squares displacement gradient du_a/dx_b of u = u0 + H x."""
    A = np.column_stack([np.ones(len(x)), x[:, 0], x[:, 1]])
    coef, *_ = np.linalg.lstsq(A, u, rcond=None)
    return coef[1:].T


def _grip_block(mat: Material, nx: int, ny: int, alpha_factor: float = 1.0, grip: float = 0.75, **kw):
    pk = P.box(nx * D, ny * 0.5 * math.sqrt(3.0) * D + D, D)
    x = pk.centres
    L = x[:, 0].max() - x[:, 0].min()
    alpha = alpha_factor * math.pi * mat.c_s / L
    sim = Simulation(pk, [mat], mass_damping=alpha, **kw)
    left = sim.select(lambda X, Y: X < X.min() + grip * D)
    right = sim.select(lambda X, Y: X > X.max() - grip * D)
    return sim, left, right, L


def _uniaxial_relax(sim, left, right, L, strain, mat, steps):
    """Quasi-static uniaxial stress by a smooth ramp of the right grip, then relaxation."""
    t_ramp = 0.5 * steps * sim.dt
    v_end = strain * L / t_ramp
    sim.prescribe_velocity(left, vx=0.0)
    anchor = left[np.argmin(np.abs(sim.aut.x[left, 1] - np.median(sim.aut.x[left, 1])))]
    sim.prescribe_velocity([anchor], vx=0.0, vy=0.0)
    sim.prescribe_velocity(right, vx=lambda t: v_end * 2.0 * math.sin(math.pi * min(t, t_ramp) / t_ramp) ** 2
                           if t < t_ramp else 0.0)
    sim.run(steps)


def clipped_height(y: np.ndarray) -> float:
    """Height of the body a packing represents with body-clipped surface cells (THEORY.md T12,
    T14): the distance between the centres of its top and bottom rows."""
    return float(y.max() - y.min())


def case_elastic(quick: bool = False, out: Path | None = None) -> dict:
    """Hexagonal block in uniaxial stress (plane strain) reproduces E and nu for nu = 0.2..0.4,
    from the interior automaton stress and, independently, from the grip reaction."""
    nus = (0.2, 0.25, 0.3, 0.35, 0.4)
    nx, ny = (24, 24) if quick else (40, 40)
    steps = 1500 if quick else 3000
    strain = 1e-4
    results = []
    for nu in nus:
        mat = Material(name=f"nu{nu}", density=7800.0, young=200e9, poisson=nu)
        sim, left, right, L = _grip_block(mat, nx, ny)
        _uniaxial_relax(sim, left, right, L, strain, mat, steps)
        x0 = sim.packing.centres
        u = sim.displacement()
        xs, ys = x0[:, 0], x0[:, 1]
        inner = ((xs > xs.min() + 0.25 * L) & (xs < xs.max() - 0.25 * L)
                 & (ys > ys.min() + 2.5 * D) & (ys < ys.max() - 2.5 * D))
        grad = _fit_gradient(x0[inner], u[inner])
        exx, eyy = grad[0, 0], grad[1, 1]
        stress = sim.automaton_stress()
        sxx = float(stress[inner, 0].mean())
        sim.compute_forces()
        reaction = float(-sim.aut.force[right, 0].sum())
        e_ps = sxx / exx
        nu_ps = -eyy / exx
        nu_m = nu_ps / (1.0 + nu_ps)
        e_m = e_ps * (1.0 - nu_m ** 2)
        e_reac = reaction / clipped_height(ys) / exx * (1.0 - nu_m ** 2)
        e = sim.energy()
        results.append({"nu": nu, "E_measured": e_m, "nu_measured": nu_m,
                        "E_rel_error": e_m / mat.young - 1.0, "nu_error": nu_m - nu,
                        "E_from_reaction": e_reac, "E_reaction_rel_error": e_reac / mat.young - 1.0,
                        "kinetic_over_elastic": e["kinetic"] / max(e["elastic"], 1e-300)})
    metrics = {"max_E_rel_error": max(abs(r["E_rel_error"]) for r in results),
               "max_nu_error": max(abs(r["nu_error"]) for r in results),
               "max_E_reaction_rel_error": max(abs(r["E_reaction_rel_error"]) for r in results),
               "max_kinetic_over_elastic": max(r["kinetic_over_elastic"] for r in results),
               "per_nu": results}
    for r in results:
        metrics[f"E_err_nu{r['nu']}"] = r["E_rel_error"]
        metrics[f"nu_meas_nu{r['nu']}"] = r["nu_measured"]
    tol = {"max_E_rel_error": 0.005, "max_nu_error": 0.002, "max_E_reaction_rel_error": 0.002,
           "max_kinetic_over_elastic": 5e-11}
    reasons = {
        "max_E_rel_error": "measured 0.18% (24 rows) / 0.10% (40 rows), largest at nu = 0.4 and "
                           "decreasing with size; 0.5% < 3x the coarse value",
        "max_nu_error": "measured 6.4e-4 / 3.3e-4; 2e-3 = 3x",
        "max_E_reaction_rel_error": "grip reaction / clipped height (T14), independent of the automaton "
                                    "stress: measured 0.017% / 0.034%; 0.2% = 6x",
        "max_kinetic_over_elastic": "relaxed (mass-damped) state at the measurement: "
                                    "measured 7.2e-12 / 5.6e-12; 5e-11",
    }
    passed = within(metrics, tol)
    save_plot(out, "elastic_nu.png", lambda ax: (
        ax.plot(nus, [r["nu_measured"] for r in results], "o-", label="MCA"),
        ax.plot(nus, nus, "k--", label="prescribed"), ax.set_xlabel("nu prescribed"),
        ax.set_ylabel("nu measured"), ax.legend()))
    params = {"material": {"density": 7800.0, "young": 200e9, "poisson": list(nus)},
              "packing": "hex", "automata_x": nx, "rows": ny, "spacing": D, "strain": strain,
              "steps": steps, "loading": "right grip x-velocity ramp, left grip vx = 0, lateral free",
              "measurement": "interior stress (fabric-corrected Love-Weber) and displacement-gradient fit",
              "reaction_convention": "E_from_reaction = (sum of the x-forces on the right grip) / H / "
                                     "eps_xx * (1 - nu^2), H = distance between the centres of the top "
                                     "and bottom rows (the body-clipped height, THEORY.md T12/T14), "
                                     "not rows x row height"}
    return _report("mca-elastic", params, metrics, tol, passed, reasons)


def _strip_wave(mat, polarisation: str, quick: bool):
    width_n = 6
    wavelength = 24 * D
    c = mat.c_p if polarisation == "P" else mat.c_s
    f0 = c / wavelength
    y1, y2 = (50 * D, 110 * D) if quick else (80 * D, 180 * D)
    length = y2 + 4 * wavelength
    pk = P.box(width_n * D, length, D, periodic_x=True)
    sim = Simulation(pk, [mat])
    x0 = pk.centres
    bottom = sim.select(lambda X, Y: Y < Y.min() + 0.25 * D)
    t0 = 1.2 / f0
    amp = 1e-3 * c * 1e-3
    src = (lambda t: amp * float(ricker(t, f0, t0)))
    if polarisation == "P":
        sim.prescribe_velocity(bottom, vx=0.0, vy=src)
    else:
        sim.prescribe_velocity(bottom, vx=src, vy=0.0)
    rows = x0[:, 1] - x0[:, 1].min()
    r1 = np.flatnonzero(np.abs(rows - y1) < 0.45 * D)
    r2 = np.flatnonzero(np.abs(rows - y2) < 0.45 * D)
    dist = float(rows[r2].mean() - rows[r1].mean())
    t_end = t0 + (y2 + 1.5 * wavelength) / c
    n_steps = int(t_end / sim.dt)
    comp = 1 if polarisation == "P" else 0
    tr1 = np.zeros(n_steps)
    tr2 = np.zeros(n_steps)
    for s in range(n_steps):
        sim.step()
        tr1[s] = sim.aut.v[r1, comp].mean()
        tr2[s] = sim.aut.v[r2, comp].mean()
    lag = delay(tr1, tr2, sim.dt)
    speed = dist / lag
    return speed, c, {"f0": f0, "t0": t0, "wavelength": wavelength, "dt": sim.dt, "steps": n_steps,
                      "receivers_y": [float(rows[r1].mean()), float(rows[r2].mean())],
                      "amplitude_m_per_s": amp, "strip_width": width_n * D, "strip_length": length,
                      "automata": len(pk)}, (tr1, tr2, sim.dt)


def case_wave_speed(quick: bool = False, out: Path | None = None) -> dict:
    """P and S pulse speeds in a packed strip (periodic across) within 3% of the continuum values."""
    mat = Material(name="steel", density=7800.0, young=200e9, poisson=0.25)
    cp_m, cp, par_p, tr_p = _strip_wave(mat, "P", quick)
    cs_m, cs, par_s, tr_s = _strip_wave(mat, "S", quick)
    ep, es = cp_m / cp - 1.0, cs_m / cs - 1.0

    def draw(ax):
        for (a, b, dt), lab in ((tr_p, "P"), (tr_s, "S")):
            t = np.arange(len(a)) * dt
            ax.plot(t, a / np.abs(a).max(), label=f"{lab} near")
            ax.plot(t, b / np.abs(b).max(), "--", label=f"{lab} far")
        ax.set_xlabel("t (s)")
        ax.legend()

    save_plot(out, "wave_traces.png", draw)
    params = {"material": mat.as_dict(), "packing": "hex, periodic along x", "spacing": D,
              "source": "prescribed velocity of the bottom row, Ricker", "P": par_p, "S": par_s}
    metrics = {"c_p_measured": cp_m, "c_p_theory": cp, "c_p_rel_error": ep,
               "c_s_measured": cs_m, "c_s_theory": cs, "c_s_rel_error": es}
    tol = dict(WAVE_TOL)
    return _report("mca-wave-speed", params, metrics, tol, within(metrics, tol), WAVE_REASONS)


def rayleigh_run(quick: bool = False, mean_stress: str = "corrected", poisson: float = 0.25,
                 wavelength_d: float | None = None, x_wavelengths=(2.5, 6.0), z_wavelengths=(1.5, 3.5),
                 surface_cells: str | None = None):
    """Ricker line load on the free surface of a packed half-space; returns speeds and traces.

    Surface receivers at ``x_wavelengths`` Rayleigh wavelengths from the load, axis receivers at
    ``z_wavelengths`` P wavelengths below it; the box is sized so that no reflection (bottom)
    or wrapped wave (periodic x) reaches a receiver inside its analysis window.
    """
    mat = Material(name="steel", density=7800.0, young=200e9, poisson=poisson)
    cr, cp = mat.c_r, mat.c_p
    wavelength = (wavelength_d or (16 if quick else 36)) * D
    f0 = cr / wavelength
    lam_p = cp / f0
    x1, x2 = x_wavelengths[0] * wavelength, x_wavelengths[1] * wavelength
    z1, z2 = z_wavelengths[0] * lam_p, z_wavelengths[1] * lam_p
    t0 = 1.2 / f0
    t_r = t0 + (x2 + wavelength) / cr
    t_p = t0 + (z2 + lam_p) / cp
    width = x2 + cp * (t_r - t0) + 2 * D
    depth = 0.5 * max(math.sqrt(max((cp * (t_r - t0)) ** 2 - x2 ** 2, 0.0)), 2 * z2 + lam_p) + 2 * D
    pk = P.box(width, depth, D, periodic_x=True)
    kw = {} if surface_cells is None else {"surface_cells": surface_cells}
    sim = Simulation(pk, [mat], mean_stress=mean_stress, **kw)
    x0 = pk.centres
    top_y = x0[:, 1].max()
    surface = np.flatnonzero(np.abs(x0[:, 1] - top_y) < 0.25 * D)
    xs = 0.5 * (x0[:, 0].min() + x0[:, 0].max())
    src = surface[np.argmin(np.abs(x0[surface, 0] - xs))]
    xs = x0[src, 0]
    bottom = sim.select(lambda X, Y: Y < Y.min() + 0.25 * D)
    sim.fix(bottom)
    amp = 1e-6 * mat.young * D
    sim.apply_force([src], fy=lambda t: -amp * float(ricker(t, f0, t0)))

    def nearest(points, target):
        return int(points[np.argmin(np.abs(points - target))])

    surf_x = x0[surface, 0] - xs
    rs = [surface[np.argmin(np.abs(surf_x - x1))], surface[np.argmin(np.abs(surf_x - x2))]]
    axis = np.flatnonzero(np.abs(x0[:, 0] - xs) < 0.25 * D)
    zz = top_y - x0[axis, 1]
    rp = [axis[np.argmin(np.abs(zz - z1))], axis[np.argmin(np.abs(zz - z2))]]
    n_steps = int(max(t_r, t_p) / sim.dt)
    vr = np.zeros((n_steps, 2))
    vp = np.zeros((n_steps, 2))
    for s in range(n_steps):
        sim.step()
        vr[s] = sim.aut.v[rs, 1]
        vp[s] = sim.aut.v[rp, 1]
    dt = sim.dt
    t = (np.arange(n_steps) + 1) * dt
    dx = float(abs(x0[rs[1], 0] - xs) - abs(x0[rs[0], 0] - xs))
    dz = float(x0[rp[0], 1] - x0[rp[1], 1])
    # Rayleigh window: around the expected arrival at each receiver
    win = []
    for k, r in enumerate(rs):
        ta = t0 + abs(x0[r, 0] - xs) / cr
        w = (t > ta - 1.0 / f0) & (t < ta + 1.0 / f0)
        win.append(np.where(w, vr[:, k], 0.0))
    lag_r = delay(win[0], win[1], dt)
    winp = []
    for k, r in enumerate(rp):
        ta = t0 + (top_y - x0[r, 1]) / mat.c_p
        w = (t > ta - 1.0 / f0) & (t < ta + 1.0 / f0)
        winp.append(np.where(w, vp[:, k], 0.0))
    lag_p = delay(winp[0], winp[1], dt)
    return {"c_R_measured": dx / lag_r, "c_R_theory": cr, "c_p_measured": dz / lag_p,
            "c_p_theory": mat.c_p, "t": t, "vr": vr, "vp": vp,
            "params": {"material": mat.as_dict(), "spacing": D, "width": float(width),
                       "depth": float(depth), "automata": len(pk), "dt": dt, "steps": n_steps,
                       "source": "vertical force on one surface automaton", "wavelet": "Ricker",
                       "f0": f0, "t0": t0, "amplitude_N_per_m": amp,
                       "receivers_surface_x": [float(x0[r, 0] - xs) for r in rs],
                       "receivers_axis_depth": [float(top_y - x0[r, 1]) for r in rp],
                       "mean_stress": mean_stress, "surface_cells": sim.surface_cells,
                       "boundaries": "periodic x, fixed bottom"}}


def case_rayleigh(quick: bool = False, out: Path | None = None) -> dict:
    """Ricker line load on a packed half-space: Rayleigh speed (2%) and P arrival (3%)."""
    res = rayleigh_run(quick)
    er = res["c_R_measured"] / res["c_R_theory"] - 1.0
    ep = res["c_p_measured"] / res["c_p_theory"] - 1.0

    def draw(ax):
        ax.plot(res["t"], res["vr"][:, 0], label="surface near")
        ax.plot(res["t"], res["vr"][:, 1], label="surface far")
        ax.set_xlabel("t (s)")
        ax.set_ylabel("v_y (m/s)")
        ax.legend()

    save_plot(out, "rayleigh_surface.png", draw)
    if out is not None:
        np.savez(Path(out) / "rayleigh_traces.npz", t=res["t"], v_surface=res["vr"], v_axis=res["vp"])
    metrics = {"c_R_measured": res["c_R_measured"], "c_R_theory": res["c_R_theory"], "c_R_rel_error": er,
               "c_p_measured": res["c_p_measured"], "c_p_theory": res["c_p_theory"], "c_p_rel_error": ep}
    tol = dict(RAYLEIGH_TOL)
    return _report("mca-rayleigh", res["params"], metrics, tol, within(metrics, tol), RAYLEIGH_REASONS)


def case_energy(quick: bool = False, out: Path | None = None) -> dict:
    """Undamped elastic vibration of a free block: total energy drift below 0.5% over 5000 steps."""
    mat = Material(name="steel", density=7800.0, young=200e9, poisson=0.3)
    nx, ny = (16, 16) if quick else (30, 30)
    steps = 5000
    pk = P.box(nx * D, ny * 0.5 * math.sqrt(3.0) * D + D, D)
    sim = Simulation(pk, [mat])
    x = pk.centres - pk.centres.mean(axis=0)
    L = np.ptp(pk.centres[:, 0])
    v0 = 1e-3 * mat.c_s
    sim.aut.v[:, 0] = v0 * np.sin(math.pi * x[:, 1] / L)
    sim.aut.v[:, 1] = 0.5 * v0 * np.cos(math.pi * x[:, 0] / L)
    sim.aut.omg[:] = 0.0
    totals = np.zeros(steps)
    kin = np.zeros(steps)
    for s in range(steps):
        sim.step()
        e = sim.energy()
        totals[s] = e["total"]
        kin[s] = e["kinetic"]
    e0 = totals[0]
    drift = float(np.max(np.abs(totals - e0)) / abs(e0))
    final = float(abs(totals[-1] - e0) / abs(e0))
    save_plot(out, "energy.png", lambda ax: (ax.plot(totals / e0, label="total"),
                                             ax.plot(kin / e0, label="kinetic"), ax.legend(),
                                             ax.set_xlabel("step")))
    params = {"material": mat.as_dict(), "packing": "hex", "automata": len(pk), "spacing": D,
              "dt": sim.dt, "dt_stable": sim.dt_stable, "steps": steps,
              "initial_velocity": "v_x = v0 sin(pi y/L), v_y = v0/2 cos(pi x/L)", "v0": v0,
              "damping": 0.0}
    metrics = {"max_rel_energy_drift": drift, "final_rel_energy_drift": final,
               "min_kinetic_fraction": float(kin.min() / e0), "max_kinetic_fraction": float(kin.max() / e0)}
    tol = dict(ENERGY_TOL)
    return _report("mca-energy", params, metrics, tol, within(metrics, tol), ENERGY_REASONS)


def case_plastic(quick: bool = False, out: Path | None = None) -> dict:
    """Uniaxial tension of an elastic-plastic block: yield at the analytic stress and unloading slope
    E, from the interior automaton stress and, independently, from the grip reaction."""
    sy = 200e6
    hard = 10e9
    mat = Material(name="elastic-plastic", density=7800.0, young=200e9, poisson=0.3,
                   response="elastic-plastic", yield_stress=sy, hardening=hard)
    nx, ny = (16, 12) if quick else (30, 20)
    sim, left, right, L = _grip_block(mat, nx, ny, alpha_factor=0.5)
    # plane-strain uniaxial stress: in-plane intensity sqrt(3)/2 |s_xx| reaches sigma_y
    s_yield = 2.0 * sy / math.sqrt(3.0)
    e_ps = mat.plane_strain_modulus
    eps_y = s_yield / e_ps
    eps_max = 3.0 * eps_y
    transit = L / mat.c_s
    rate = eps_max / (60.0 * transit if not quick else 40.0 * transit)
    t_load = eps_max / rate
    t_unload = 0.4 * t_load
    sim.prescribe_velocity(left, vx=0.0)
    anchor = left[np.argmin(np.abs(sim.aut.x[left, 1] - np.median(sim.aut.x[left, 1])))]
    sim.prescribe_velocity([anchor], vx=0.0, vy=0.0)
    vgrip = rate * L
    sim.prescribe_velocity(right, vx=lambda t: vgrip if t < t_load else (-vgrip if t < t_load + t_unload else 0.0))
    x0 = sim.packing.centres
    xs, ys = x0[:, 0], x0[:, 1]
    inner = ((xs > xs.min() + 0.25 * L) & (xs < xs.max() - 0.25 * L)
             & (ys > ys.min() + 2.5 * D) & (ys < ys.max() - 2.5 * D))
    n_steps = int((t_load + t_unload) / sim.dt)
    every = max(1, n_steps // 300)
    height = clipped_height(ys)
    # section through the block centre: grip reaction minus the mass-damping drag of the automata
    # between the section and the grip (the ramp is at constant grip speed: no inertia term)
    beyond = np.setdiff1d(np.flatnonzero(xs > 0.5 * (xs.min() + xs.max())), right)
    m_beyond = sim.aut.mass[beyond]
    strain, stress, reaction, times = [], [], [], []
    for s in range(n_steps):
        sim.step()
        if (s + 1) % every == 0:
            u = sim.displacement()
            g = _fit_gradient(x0[inner], u[inner])
            st = sim.automaton_stress()
            strain.append(g[0, 0])
            stress.append(float(st[inner, 0].mean()))
            drag = sim.mass_damping * float(np.dot(m_beyond, sim.aut.v[beyond, 0]))
            reaction.append((float(-sim.aut.force[right, 0].sum()) - drag) / height)
            times.append(sim.time)
    strain = np.array(strain)
    times = np.array(times)
    load = times < t_load

    def analyse(stress):
        el = load & (stress < 0.7 * s_yield) & (stress > 0.1 * s_yield)
        k_el, b_el = np.polyfit(strain[el], stress[el], 1)
        pl = load & (strain > 1.6 * eps_y) & (strain < 0.97 * eps_max)
        k_pl, b_pl = np.polyfit(strain[pl], stress[pl], 1)
        s_meas = k_el * (b_pl - b_el) / (k_el - k_pl) + b_el
        smax = stress[load].max()
        un = (times > t_load) & (stress < smax - 0.1 * s_yield) & (stress > smax - 0.8 * s_yield)
        k_un = np.polyfit(strain[un], stress[un], 1)[0]
        return float(s_meas), float(k_el), float(k_pl), float(k_un)

    stress, reaction = np.array(stress), np.array(reaction)
    s_meas, k_el, k_pl, k_un = analyse(stress)
    r_meas, r_el, r_pl, r_un = analyse(reaction)
    save_plot(out, "plastic_curve.png", lambda ax: (ax.plot(strain, stress / 1e6, ".-"),
                                                    ax.axhline(s_yield / 1e6, color="k", ls="--"),
                                                    ax.set_xlabel("axial strain"),
                                                    ax.set_ylabel("axial stress (MPa)")))
    params = {"material": mat.as_dict(), "packing": "hex", "automata": len(sim.aut), "spacing": D,
              "dt": sim.dt, "steps": n_steps, "strain_rate": rate, "max_strain": eps_max,
              "mass_damping": sim.mass_damping, "stress_intensity": "in-plane von Mises, sqrt(3)/2 |s1-s2|"}
    params["reaction_convention"] = ("section stress at the block centre = (sum of the x-forces on the right "
                                     "grip - alpha sum m v_x of the automata between the centre and the "
                                     "grip) / H, H = distance between the centres of the top and bottom "
                                     "rows (body-clipped height, THEORY.md T14)")
    metrics = {"yield_stress_measured": s_meas, "yield_stress_theory": s_yield,
               "yield_rel_error": s_meas / s_yield - 1.0, "loading_slope": k_el,
               "hardening_slope": k_pl, "unloading_slope": k_un,
               "plane_strain_modulus": e_ps, "unloading_rel_error": k_un / e_ps - 1.0,
               "loading_rel_error": k_el / e_ps - 1.0,
               "reaction_yield_rel_error": r_meas / s_yield - 1.0,
               "reaction_unloading_rel_error": r_un / e_ps - 1.0,
               "reaction_loading_rel_error": r_el / e_ps - 1.0}
    tol = dict(PLASTIC_TOL)
    return _report("mca-plastic", params, metrics, tol, within(metrics, tol), PLASTIC_REASONS)


def mean_stress_virial(sim: Simulation) -> np.ndarray:
    """Mean stress (sxx, syy, sxy) of the whole body from its pair forces (virial
    ``(1/A) sum_pairs r (x) F`` over the linked and contact pairs, A the total cell area):
    for a periodic bar the mean section force per unit height."""
    p = sim.pairs
    r = p.r0 + p.h
    fx = p.S * (p.sig * p.nx - p.tau * p.ny)
    fy = p.S * (p.sig * p.ny + p.tau * p.nx)
    area = float(sim.aut.area.sum())
    return np.array([np.sum(r * p.nx * fx), np.sum(r * p.ny * fy),
                     0.5 * np.sum(r * (p.nx * fy + p.ny * fx))]) / area


def case_fracture(quick: bool = False, out: Path | None = None) -> dict:
    """Bar in tension breaks at the prescribed strength; a notched plate cracks from the notch tip
    along the notch line."""
    strength = 100e6
    mat = Material(name="brittle", density=7800.0, young=200e9, poisson=0.25,
                   break_criterion="normal-stress", break_threshold=strength,
                   damping_normal=(0.0, 0.0))
    # Bar periodic along x, stretched by growing the period at the constant engineering strain
    # rate eps_dot, started with the matching affine velocity field of uniaxial plane-strain
    # stress (v_x = eps_dot x, v_y = -nu/(1-nu) eps_dot y): no grips, the state stays homogeneous
    # (net force zero on every automaton) until the bonds break.
    nx, rows = (20, 24) if quick else (30, 48)
    h_row = 0.5 * math.sqrt(3.0) * D
    pk = P.box(nx * D, (rows - 1) * h_row + D, D, periodic_x=True)
    sim = Simulation(pk, [mat])
    x0 = pk.centres
    c0 = x0.mean(axis=0)
    e_ps = mat.plane_strain_modulus
    eps_break = strength / e_ps
    steps_to_break = 1000 if quick else 2000
    rate = eps_break / (steps_to_break * sim.dt)
    nu_ps = mat.poisson / (1.0 - mat.poisson)
    period0 = pk.period_x
    sim.aut.v[:, 0] = rate * (x0[:, 0] - c0[0])
    sim.aut.v[:, 1] = -nu_ps * rate * (x0[:, 1] - c0[1])
    sim.set_period_x(lambda t: period0 * (1.0 + rate * t))
    y0 = x0[:, 1]
    interior = (y0 > y0.min() + 2.5 * D) & (y0 < y0.max() - 2.5 * D)
    strain_h, stress_h = [], []
    peak, peak_step, broken_at = 0.0, -1, None
    interior_at_peak = surface_ratio = math.nan
    n_max = int(1.5 * steps_to_break)
    for s in range(n_max):
        sim.step()
        sxx = float(mean_stress_virial(sim)[0])
        strain_h.append(rate * (sim.time - sim.dt))  # forces of this step: positions at t - dt
        stress_h.append(sxx)
        if sxx > peak:
            peak, peak_step = sxx, s
            if sim.pair_counts()["broken"] == 0:
                st = sim.automaton_stress()
                interior_at_peak = float(st[interior, 0].mean())
                p = sim.pairs
                hor = (np.abs(p.ny) < 1e-6) & (p.linked == 1)
                surf = hor & ((np.abs(y0[p.pi] - y0.max()) < 0.25 * D) | (np.abs(y0[p.pi] - y0.min()) < 0.25 * D))
                surface_ratio = float(p.sig[surf].mean() / p.sig[hor & interior[p.pi] & interior[p.pj]].mean())
        if broken_at is None and sim.pair_counts()["broken"] > 0:
            broken_at = s
        if broken_at is not None and sxx < 0.5 * peak:
            break
    strain_h, stress_h = np.array(strain_h), np.array(stress_h)
    el = (stress_h < 0.8 * strength) & (np.arange(len(stress_h)) < peak_step)
    bar_modulus = float(np.polyfit(strain_h[el], stress_h[el], 1)[0])
    e_bar = peak / strength - 1.0
    bar_broken = sim.pair_counts()["broken"]
    bar_dt = sim.dt
    # notched plate
    n2 = 30 if quick else 50
    mat2 = Material(name="brittle", density=7800.0, young=200e9, poisson=0.25,
                    break_criterion="normal-stress", break_threshold=strength,
                    damping_normal=(0.02 * 7800 * mat.c_p, 0.0))
    pk = P.box(n2 * D, n2 * 0.5 * math.sqrt(3.0) * D, D)
    xc, yc = pk.centres[:, 0], pk.centres[:, 1]
    ymid = 0.5 * (yc.min() + yc.max())
    notch_len = 0.25 * np.ptp(xc)
    keep = ~((xc < xc.min() + notch_len) & (np.abs(yc - ymid) < 0.45 * D))
    pk = pk.select(keep)
    tip = np.array([pk.centres[:, 0].min() + notch_len, ymid])
    alpha = 0.3 * math.pi * mat.c_s / np.ptp(pk.centres[:, 1])
    plate = Simulation(pk, [mat2], mass_damping=alpha)
    yc = pk.centres[:, 1]
    bot = plate.select(lambda X, Y: Y < Y.min() + 0.25 * D)
    top = plate.select(lambda X, Y: Y > Y.max() - 0.25 * D)
    plate.prescribe_velocity(bot, vx=0.0, vy=0.0)
    Hp = np.ptp(yc)
    rate2 = 3.0 * eps_break / (60.0 * Hp / mat.c_s)
    plate.prescribe_velocity(top, vx=0.0, vy=rate2 * Hp)
    n2_steps = int(3.0 * eps_break / rate2 / plate.dt)
    first = None
    for s in range(n2_steps):
        plate.step()
        if first is None and plate.pair_counts()["broken"] > 0:
            p = plate.pairs
            brk = np.flatnonzero((p.linked == 0) & (p.ever_linked == 1))
            mid = 0.5 * (plate.aut.x[p.pi[brk]] + plate.aut.x[p.pj[brk]])
            first = mid
        if plate.pair_counts()["broken"] > 0.6 * n2:
            break
    p = plate.pairs
    brk = np.flatnonzero((p.linked == 0) & (p.ever_linked == 1))
    mids = 0.5 * (pk.centres[p.pi[brk]] + pk.centres[p.pj[brk]])
    first_dist = float(np.min(np.hypot(first[:, 0] - tip[0], first[:, 1] - tip[1]))) if first is not None else math.inf
    path_dev = float(np.max(np.abs(mids[:, 1] - ymid))) if len(mids) else math.inf
    if out is not None:
        from .output import snapshot_png

        snapshot_png(Path(out) / "notched_plate.png", plate, "broken_pairs", "notched plate: broken pairs")
        np.savez(Path(out) / "crack_path.npz", broken_pair_midpoints=mids, tip=tip)
    order = np.argsort(mids[:, 0]) if len(mids) else np.zeros(0, int)
    params = {"material": mat.as_dict(), "bar_automata": len(sim.aut), "bar_columns": nx, "bar_rows": rows,
              "bar": "periodic along x, period grown at the strain rate, affine uniaxial-stress "
                     "initial velocity, free top/bottom, no grips",
              "bar_strength_measure": "peak mean axial stress (virial of the pair forces / cell area)",
              "spacing": D, "dt": bar_dt,
              "strain_rate": rate, "criterion": "normal-stress", "plate_automata": len(pk),
              "notch_length": float(notch_len), "notch_tip": tip.tolist(), "plate_strain_rate": rate2}
    metrics = {"bar_peak_stress": peak, "strength": strength, "bar_strength_rel_error": e_bar,
               "bar_broken_pairs": bar_broken,
               "bar_strain_at_first_break": float(strain_h[broken_at]) if broken_at is not None else None,
               "bar_strain_at_first_break_theory_interior": eps_break,
               "bar_interior_stress_at_peak": interior_at_peak,
               "bar_surface_row_bond_stress_ratio": surface_ratio,
               "bar_modulus_over_plane_strain_E": bar_modulus / e_ps,
               "plate_broken_pairs": int(len(brk)), "first_break_distance_to_tip": first_dist,
               "crack_max_deviation_from_notch_line": path_dev,
               "crack_path_xy": mids[order][:: max(1, len(order) // 40)].tolist()}
    metrics["bar_modulus_rel_error"] = bar_modulus / e_ps - 1.0
    tol = dict(FRACTURE_TOL)
    passed = first is not None and within(metrics, tol)
    return _report("mca-fracture", params, metrics, tol, passed, FRACTURE_REASONS)


def case_friction(quick: bool = False, out: Path | None = None) -> dict:
    """Long periodic slide (>= 10 d) of an MCA block on a rigid flat, measured at the driving
    boundary: steady mu from the drive reaction within 2% of mu_k, drive reaction = interface
    tangential force within 1%, energy balance within 1% (``contact_verification``, C8c)."""
    from .contact_verification import case_friction_slide

    return case_friction_slide(quick, out)


CASES: dict[str, Callable] = {
    "mca-elastic": case_elastic,
    "mca-wave-speed": case_wave_speed,
    "mca-rayleigh": case_rayleigh,
    "mca-energy": case_energy,
    "mca-plastic": case_plastic,
    "mca-fracture": case_fracture,
    "mca-friction": case_friction,
}
