"""Verification cases of the continuum solver (DESIGN.md 6); each returns a JSON-able report."""
from __future__ import annotations

import math
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
from mpi4py import MPI

from continuum import analysis
from continuum.loads import Absorbing, Fixed, PointSource, PrescribedVelocity, Ricker
from continuum.materials import LinearElastic, WilkinsPlastic
from continuum.solver import ExplicitSolid

ROCK = LinearElastic.from_wave_speeds(c_p=math.sqrt(3.0) * 1000.0, c_s=1000.0, rho=2000.0)
"""nu = 0.25 solid with c_s = 1000 m/s, c_p = 1732 m/s, used by the wave cases."""


def _report(case: str, params: dict, metrics: dict, tolerances: dict, passed: bool) -> dict:
    return {"case": case, "passed": bool(passed), "params": params, "metrics": metrics, "tolerances": tolerances}


def _mesh_params(solver: ExplicitSolid, h: float) -> dict:
    comm = solver.comm
    return {"h": h, "h_min": solver.h_min, "dt": solver.dt, "dt_stable": solver.dt_stable,
            "cells": comm.allreduce(solver.n_owned_cells, MPI.SUM),
            "nodes": comm.allreduce(solver.n_owned_nodes, MPI.SUM), "ranks": comm.size}


def fe_wave_speed(quick: bool = False, out: Path | None = None) -> dict:
    """P and S plane-wave pulse speeds along a strip within 1% of sqrt((lambda+2mu)/rho), sqrt(mu/rho)."""
    from meshes.builders import strip

    mat = ROCK
    f0 = 10.0
    lam_s = mat.c_s / f0
    h = lam_s / 30.0
    x1, x2 = (1.0, 3.0) if quick else (1.0, 4.0)
    x1, x2 = x1 * mat.c_p / f0, x2 * mat.c_p / f0
    length, width = x2 + 2.0 * mat.c_p / f0, lam_s / 2.0
    wavelet = Ricker(f0)
    amplitude = 1e-3
    metrics, params = {}, {"material": mat.as_dict(), "amplitude_m_per_s": amplitude, **wavelet.as_dict(),
                           "strip_length": length, "strip_width": width, "receivers_x": [x1, x2]}
    tm = strip(length, width, h)
    for wave, comp, speed in (("P", 0, mat.c_p), ("S", 1, mat.c_s)):
        bcs = [PrescribedVelocity("left", comp, lambda t: amplitude * wavelet(t)),
               PrescribedVelocity("left", 1 - comp, 0.0),
               Fixed("top", 1 - comp), Fixed("bottom", 1 - comp), Absorbing("right")]
        solver = ExplicitSolid(tm, mat, bcs=bcs)
        solver.add_receivers([(x1, width / 2), (x2, width / 2)])
        solver.run(wavelet.delay + 1.5 / f0 + x2 / speed, energy_every=0)
        seis = solver.seismogram()
        delay = analysis.cross_correlation_delay(seis["v"][0, :, comp], seis["v"][1, :, comp], solver.dt)
        measured = (x2 - x1) / delay
        metrics[f"c_{wave.lower()}_measured"] = measured
        metrics[f"c_{wave.lower()}_analytic"] = speed
        metrics[f"c_{wave.lower()}_rel_error"] = abs(measured - speed) / speed
        params.update(_mesh_params(solver, h))
    tol = {"c_p_rel_error": 0.01, "c_s_rel_error": 0.01}
    passed = all(metrics[k] <= v for k, v in tol.items())
    return _report("fe-wave-speed", params, metrics, tol, passed)


def fe_energy(quick: bool = False, out: Path | None = None) -> dict:
    """Undamped free vibration of a clamped block: total energy drift below 0.1% over 2000 steps."""
    from meshes.builders import rectangle

    lx, ly, h, n_steps = 1.0, 0.5, (0.05 if quick else 0.025), 2000
    elastic = LinearElastic(E=200e9, nu=0.3, rho=7800.0)
    wilkins = WilkinsPlastic(E=200e9, nu=0.3, rho=7800.0, yield_stress=1e12)
    tm = rectangle(lx, ly, h)
    amp = 1e-4
    metrics, params = {}, {"lx": lx, "ly": ly, "steps": n_steps, "initial_displacement":
                           "u = amp (sin(pi x / lx) y^2 / ly^2, -0.5 sin(pi x / lx) y / ly)", "amp": amp}
    for name, mat in (("elastic", elastic), ("wilkins", wilkins)):
        solver = ExplicitSolid(tm, mat, bcs=[Fixed("bottom")])
        x, y = solver.node_xy[:, 0], solver.node_xy[:, 1]
        solver.set_initial_displacement(amp * np.stack([np.sin(np.pi * x / lx) * (y / ly) ** 2,
                                                         -0.5 * np.sin(np.pi * x / lx) * y / ly], axis=1))
        solver.run(n_steps * solver.dt, energy_every=10)
        ledger = solver.ledger
        kin = ledger.column("kinetic")
        metrics[f"{name}_energy_drift"] = ledger.relative_drift()
        metrics[f"{name}_kinetic_max_fraction"] = float(kin.max() / ledger.column("total")[0])
        params[f"{name}_material"] = mat.as_dict()
        params.update(_mesh_params(solver, h))
        if out is not None:
            from continuum.output import plot_energy
            out.mkdir(parents=True, exist_ok=True)
            if solver.comm.rank == 0:
                ledger.save_csv(out / f"energy_{name}.csv")
                plot_energy(ledger, out / f"energy_{name}.png", f"free vibration, {name}")
    tol = {"elastic_energy_drift": 1e-3, "wilkins_energy_drift": 1e-3, "kinetic_max_fraction_min": 0.2}
    passed = (metrics["elastic_energy_drift"] <= tol["elastic_energy_drift"]
              and metrics["wilkins_energy_drift"] <= tol["wilkins_energy_drift"]
              and min(metrics["elastic_kinetic_max_fraction"], metrics["wilkins_kinetic_max_fraction"]) >= 0.2)
    return _report("fe-energy", params, metrics, tol, passed)


def _smooth_ramp(t: float, t0: float, width: float) -> float:
    """0 -> 1 over [t0, t0 + width] with zero slope at both ends."""
    s = min(max((t - t0) / width, 0.0), 1.0)
    return s * s * (3.0 - 2.0 * s)


def fe_plastic(quick: bool = False, out: Path | None = None) -> dict:
    """Uniaxial strain past yield: onset, hardening branch and elastic unloading slope within 1%."""
    from meshes.builders import rectangle

    mat = WilkinsPlastic(E=200e9, nu=0.3, rho=7800.0, yield_stress=250e6, hardening=2e9)
    L = 0.01
    tm = rectangle(L, L, L / 4)
    G, K, H, Y = mat.mu, mat.K, mat.hardening, mat.yield_stress
    eps_y = Y / (2 * G)
    transit = L / mat.c_p
    t_load = (300 if quick else 1000) * transit
    eps_max, eps_back = 3.0 * eps_y, 1.0 * eps_y
    rate_up = eps_max / t_load * L
    ramp = 0.1 * t_load
    t_unload = t_load + ramp
    rate_down = eps_back / t_load * L
    t_end = t_unload + t_load + ramp

    def v_right(t: float) -> float:
        return rate_up * (_smooth_ramp(t, 0.0, ramp) - _smooth_ramp(t, t_load, ramp)) \
            - rate_down * (_smooth_ramp(t, t_unload, ramp) - _smooth_ramp(t, t_unload + t_load, ramp))

    bcs = [Fixed("left", 0), PrescribedVelocity("right", 0, v_right), Fixed("top", 1), Fixed("bottom", 1)]
    solver = ExplicitSolid(tm, mat, bcs=bcs)
    hist = []

    def sample(s: ExplicitSolid) -> None:
        comm = s.comm
        a = s.area
        loc = np.array([np.dot(a, s.stress[:, 0]), np.dot(a, s.stress[:, 1]), np.dot(a, s.eps_p), a.sum()])
        glob = np.zeros(4)
        comm.Allreduce(loc, glob, op=MPI.SUM)
        ux = s.u.x.array[0::2]
        right = np.isclose(s.node_xy[:, 0], L)
        u_r = comm.allreduce(float(ux[right].max()) if right.any() else -np.inf, MPI.MAX)
        hist.append((s.t, u_r / L, glob[0] / glob[3], glob[1] / glob[3], glob[2] / glob[3]))

    solver.run(t_end, energy_every=0, callback=sample, callback_every=5)
    t, eps, sxx, syy, ep = np.array(hist).T
    onset = int(np.argmax(ep > 0))
    eps_onset, sxx_onset = float(eps[onset]), float(sxx[onset])
    sxx_y = (K + 4 * G / 3) * eps_y
    loading = (t > ramp) & (t < t_load) & (eps > 1.5 * eps_y)
    eps_p_an = (2 * G * eps[loading] - Y) / (3 * G + H)
    sxx_an = K * eps[loading] + 2.0 / 3.0 * (Y + H * eps_p_an)
    plateau_err = float(np.max(np.abs(sxx[loading] - sxx_an)) / np.max(np.abs(sxx_an)))
    dev_err = float(np.max(np.abs((sxx - syy)[loading] - (Y + H * eps_p_an))) / Y)
    unloading = (t > t_unload + ramp) & (t < t_unload + t_load)
    slope = float(np.polyfit(eps[unloading], sxx[unloading], 1)[0])
    slope_an = K + 4 * G / 3
    metrics = {"eps_onset": eps_onset, "eps_onset_analytic": eps_y, "onset_rel_error": abs(eps_onset - eps_y) / eps_y,
               "sxx_onset": sxx_onset, "sxx_onset_analytic": sxx_y,
               "onset_stress_rel_error": abs(sxx_onset - sxx_y) / sxx_y,
               "hardening_branch_max_rel_error": plateau_err, "deviatoric_plateau_max_rel_error": dev_err,
               "unloading_slope": slope, "unloading_slope_analytic": slope_an,
               "unloading_slope_rel_error": abs(slope - slope_an) / slope_an,
               "plastic_work": float(solver.comm.allreduce(solver.plastic_work.sum(), MPI.SUM))}
    tol = {"onset_rel_error": 0.01, "onset_stress_rel_error": 0.01, "hardening_branch_max_rel_error": 0.01,
           "deviatoric_plateau_max_rel_error": 0.01, "unloading_slope_rel_error": 0.01}
    params = {"material": mat.as_dict(), "block": L, "t_load": t_load, "eps_max": eps_max,
              "eps_unload": eps_back, **_mesh_params(solver, L / 4),
              "loading": "uniaxial strain: left u_x = 0, right v_x(t) smooth ramps, top/bottom u_y = 0"}
    if out is not None and solver.comm.rank == 0:
        out.mkdir(parents=True, exist_ok=True)
        np.savez(out / "stress_strain.npz", t=t, eps=eps, sxx=sxx, syy=syy, eps_p=ep)
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
        fig, ax = plt.subplots(figsize=(6, 4), dpi=130)
        ax.plot(eps, sxx / 1e6, "k-", label="FE sigma_xx")
        ax.plot(eps, (sxx - syy) / 1e6, "b-", label="FE sigma_xx - sigma_yy")
        ax.plot(eps[loading], sxx_an / 1e6, "r--", label="analytic")
        ax.set_xlabel("eps_xx")
        ax.set_ylabel("stress [MPa]")
        ax.legend()
        fig.tight_layout()
        fig.savefig(out / "stress_strain.png")
        plt.close(fig)
    return _report("fe-plastic", params, metrics, tol, all(metrics[k] <= v for k, v in tol.items()))


CASES = {
    "fe-wave-speed": fe_wave_speed,
    "fe-energy": fe_energy,
    "fe-plastic": fe_plastic,
}
