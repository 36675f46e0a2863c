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


LAMB_FULL = {"f0": 10.0, "offsets": [200.0, 300.0, 400.0, 500.0, 600.0], "base_per_wavelength": 14,
             "refinements": [1, 2]}
LAMB_QUICK = {"f0": 10.0, "offsets": [200.0, 300.0, 400.0], "base_per_wavelength": 10, "refinements": [1, 2]}
"""Lamb runs: a gmsh mesh of ``base_per_wavelength`` elements per S wavelength at f0, split
uniformly (each triangle into four) ``refinements`` times: a self-similar h, h/2 family."""


def lamb_domain(f0: float, offsets: list[float], mat: LinearElastic = ROCK) -> dict:
    """Window and block size such that no boundary reflection reaches a receiver in the window."""
    from continuum.analytic import rayleigh_speed

    c_r = rayleigh_speed(mat.c_p, mat.c_s)
    delay = 1.2 / f0
    t_end = max(offsets) / c_r + delay + 1.5 / f0
    reach = mat.c_p * t_end
    half_width = 1.05 * (reach + max(offsets)) / 2.0
    depth = 1.05 * reach / 2.0
    return {"t_end": t_end, "half_width": half_width, "depth": depth, "c_r": c_r, "delay": delay}


def lamb_run(h: float, f0: float, offsets: list[float], snapshot: float | None = None,
             mat: LinearElastic = ROCK, amplitude: float = 1e6, refinements: int = 0) -> tuple[dict, dict, dict]:
    """FE Lamb problem: vertical Ricker line load at (0, 0) pushing into the half-space y < 0,
    absorbing sides and bottom; returns (seismogram, params, snapshot cells/values or {})."""
    from meshes.builders import half_space

    dom = lamb_domain(f0, offsets, mat)
    tm = half_space(2 * dom["half_width"], dom["depth"], h, refinements=refinements)
    h = h / 2**refinements
    wavelet = Ricker(f0)
    source = PointSource((0.0, 0.0), (0.0, -1.0), amplitude, wavelet)
    solver = ExplicitSolid(tm, mat, bcs=[Absorbing("left"), Absorbing("right"), Absorbing("bottom")],
                           sources=[source])
    points = [(a, 0.0) for a in offsets]
    solver.add_receivers(points)
    snap: dict = {}
    if snapshot is not None:
        from continuum.output import gather_cells
        solver.run(snapshot, energy_every=50)
        g = gather_cells(solver, solver.v.x.array[1::2])
        if g is not None:
            snap = {"t": solver.t, "cells": g[0], "v_y": g[1]}
    solver.run(dom["t_end"], energy_every=50)
    seis = solver.seismogram()
    params = {"material": mat.as_dict(), "source": source.as_dict(), "receivers": points,
              "domain": {"half_width": dom["half_width"], "depth": dom["depth"]}, "t_end": dom["t_end"],
              "boundaries": {"left": "absorbing", "right": "absorbing", "bottom": "absorbing", "top": "free"},
              **_mesh_params(solver, h), "energy_drift": solver.ledger.relative_drift()}
    return seis, params, snap


def lamb_picks(t: np.ndarray, offsets: np.ndarray, ux: np.ndarray, uz: np.ndarray, f0: float,
               mat: LinearElastic, c_r: float) -> dict:
    """P speed from 10%-onsets of u_x in the P window; Rayleigh speed from cross-correlation
    delays of u_z in the Rayleigh windows (|t - delay - a/c_R| < 1.5/f0) against the nearest receiver."""
    delay = 1.2 / f0
    dt = t[1] - t[0]
    p_times, r_delays = [], []
    windows = [np.abs(t - delay - a / c_r) < 1.5 / f0 for a in offsets]
    for r, a in enumerate(offsets):
        p_window = t < a / mat.c_s + delay - 0.8 / f0
        ref = np.max(np.abs(ux[r][p_window]))
        p_times.append(analysis.onset_time(t, ux[r], 0.1, ref))
        r_delays.append(analysis.cross_correlation_delay(np.where(windows[0], uz[0], 0.0),
                                                         np.where(windows[r], uz[r], 0.0), dt))
    return {"c_p": analysis.fit_speed(offsets, np.array(p_times)),
            "c_r": analysis.fit_speed(offsets, np.array(r_delays))}


def fe_lamb(quick: bool = False, out: Path | None = None) -> dict:
    """Lamb's problem: P and Rayleigh speeds within 2%, surface waveforms vs the analytic solution
    converging at second order (misfit ratio >= 3 from h to h/2, <= 6% on the finer mesh)."""
    from continuum.analytic import lamb_surface_displacement, rayleigh_speed

    cfg = LAMB_QUICK if quick else LAMB_FULL
    mat, f0 = ROCK, cfg["f0"]
    offsets = np.array(cfg["offsets"])
    lam_s = mat.c_s / f0
    amplitude = 1e6
    runs, analytic = [], None
    c_r = rayleigh_speed(mat.c_p, mat.c_s)
    for k, level in enumerate(cfg["refinements"]):
        n = cfg["base_per_wavelength"] * 2**level
        last = k == len(cfg["refinements"]) - 1
        snap_t = 0.6 * lamb_domain(f0, list(offsets))["t_end"] if (last and out is not None) else None
        seis, params, snap = lamb_run(lam_s / cfg["base_per_wavelength"], f0, list(offsets), snapshot=snap_t,
                                      amplitude=amplitude, refinements=level)
        if analytic is None or len(analytic[0][0]) != len(seis["t"]):
            ux_a, uz_a = lamb_surface_displacement(offsets, seis["t"], rho=mat.rho, c_p=mat.c_p, c_s=mat.c_s,
                                                   amplitude=amplitude, f0=f0, t0=1.2 / f0)
            analytic = (ux_a, -uz_a)
        ux_a, uy_a = analytic
        mis_x = [analysis.relative_l2(seis["u"][r, :, 0], ux_a[r]) for r in range(len(offsets))]
        mis_y = [analysis.relative_l2(seis["u"][r, :, 1], uy_a[r]) for r in range(len(offsets))]
        picks = lamb_picks(seis["t"], offsets, seis["u"][:, :, 0], -seis["u"][:, :, 1], f0, mat, c_r)
        runs.append({"per_wavelength": n, "params": params, "misfit_ux": mis_x, "misfit_uy": mis_y,
                     "picks": picks, "seis": seis, "snap": snap})
    fine, coarse = runs[-1], runs[0]
    ux_a, uy_a = analytic
    picks_an = lamb_picks(fine["seis"]["t"], offsets, ux_a, -uy_a, f0, mat, c_r)
    ratio_x = [c / f for c, f in zip(coarse["misfit_ux"], fine["misfit_ux"])]
    ratio_y = [c / f for c, f in zip(coarse["misfit_uy"], fine["misfit_uy"])]
    metrics = {
        "c_p_measured": fine["picks"]["c_p"], "c_p_analytic": mat.c_p,
        "c_p_rel_error": abs(fine["picks"]["c_p"] - mat.c_p) / mat.c_p,
        "c_r_measured": fine["picks"]["c_r"], "c_r_analytic": c_r,
        "c_r_rel_error": abs(fine["picks"]["c_r"] - c_r) / c_r,
        "c_r_over_c_s": c_r / mat.c_s,
        "pick_on_analytic_c_p_rel_error": abs(picks_an["c_p"] - mat.c_p) / mat.c_p,
        "pick_on_analytic_c_r_rel_error": abs(picks_an["c_r"] - c_r) / c_r,
        "misfit_fine_max": max(fine["misfit_ux"] + fine["misfit_uy"]),
        "misfit_coarse_max": max(coarse["misfit_ux"] + coarse["misfit_uy"]),
        "convergence_ratio_min": min(ratio_x + ratio_y),
        "misfit_ux": {str(r["per_wavelength"]): r["misfit_ux"] for r in runs},
        "misfit_uy": {str(r["per_wavelength"]): r["misfit_uy"] for r in runs},
        "ratio_ux": ratio_x, "ratio_uy": ratio_y,
        "energy_drift_fine": fine["params"]["energy_drift"],
    }
    tol = {"c_p_rel_error": 0.02, "c_r_rel_error": 0.02, "misfit_fine_max": 0.06, "convergence_ratio_min": 3.0}
    if quick:
        tol.update(misfit_fine_max=0.08, convergence_ratio_min=2.5)
    passed = (metrics["c_p_rel_error"] <= tol["c_p_rel_error"] and metrics["c_r_rel_error"] <= tol["c_r_rel_error"]
              and metrics["misfit_fine_max"] <= tol["misfit_fine_max"]
              and metrics["convergence_ratio_min"] >= tol["convergence_ratio_min"])
    params = {"offsets": list(offsets), "per_s_wavelength": [r["per_wavelength"] for r in runs], "f0": f0,
              "mesh_family": "gmsh mesh split uniformly (1 -> 4 triangles) per refinement level",
              "note_quick": "quick: coarser pre-asymptotic meshes (20/40), ratio >= 2.5 and misfit <= 8%" if quick else "",
              "runs": [r["params"] for r in runs]}
    if out is not None and MPI.COMM_WORLD.rank == 0:
        _lamb_outputs(out, fine, analytic, offsets)
    return _report("fe-lamb", params, metrics, tol, passed)


def _lamb_outputs(out: Path, run: dict, analytic: tuple, offsets: np.ndarray) -> None:
    from continuum.output import plot_field, plot_seismograms

    out.mkdir(parents=True, exist_ok=True)
    seis = run["seis"]
    np.savez(out / "seismograms.npz", **seis)
    ref = np.stack(analytic, axis=-1)
    plot_seismograms(seis["t"], offsets, {"FE": seis["u"], "analytic": ref}, out / "seismograms.png",
                     f"Lamb's problem, surface displacement ({run['per_wavelength']} elements per S wavelength)")
    snap = run["snap"]
    if snap:
        vmax = np.max(np.abs(snap["v_y"]))
        plot_field(snap["cells"], snap["v_y"], out / "wavefield.png",
                   f"vertical velocity at t = {snap['t']:.3f} s (P, S, head and Rayleigh waves)", "v_y [m/s]",
                   clip=0.25 * vmax)


def mpirun(n: int, code: str, timeout: float = 1200.0) -> subprocess.CompletedProcess:
    """Run ``python -c code`` under ``mpirun -n n`` in a clean environment (no parent MPI singleton)."""
    env = {k: v for k, v in os.environ.items() if not k.startswith(("OMPI_", "PMIX_", "PRTE_"))}
    env.update(OMPI_ALLOW_RUN_AS_ROOT="1", OMPI_ALLOW_RUN_AS_ROOT_CONFIRM="1", OMPI_MCA_rmaps_base_oversubscribe="1")
    root = str(Path(__file__).resolve().parents[1])
    env["PYTHONPATH"] = root + os.pathsep + env.get("PYTHONPATH", "")
    cmd = ["mpirun", "-n", str(n), sys.executable, "-c", code]
    return subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=timeout)


def lamb_seismogram_to_file(path: str, per_wavelength: int) -> None:
    """Quick Lamb run written to ``path`` (.npz) by rank 0; used by the 1-vs-2-rank check."""
    cfg = LAMB_QUICK
    seis, _, _ = lamb_run(ROCK.c_s / cfg["f0"] / per_wavelength, cfg["f0"], cfg["offsets"])
    if MPI.COMM_WORLD.rank == 0:
        np.savez(path, **seis)


def fe_mpi(quick: bool = False, out: Path | None = None) -> dict:
    """The fe-lamb quick run on 1 and 2 MPI ranks gives the same seismograms (relative difference < 1e-10)."""
    n = 2 * LAMB_QUICK["base_per_wavelength"]
    results, logs = {}, {}
    with tempfile.TemporaryDirectory() as tmp:
        for ranks in (1, 2):
            path = os.path.join(tmp, f"seis_{ranks}.npz")
            proc = mpirun(ranks, f"from continuum.verification import lamb_seismogram_to_file as f; f({path!r}, {n})")
            logs[ranks] = proc.returncode
            if proc.returncode != 0:
                raise RuntimeError(f"mpirun -n {ranks} failed ({proc.returncode}):\n{proc.stderr[-3000:]}")
            with np.load(path) as d:
                results[ranks] = {k: d[k] for k in d.files}
    u1, u2 = results[1]["u"], results[2]["u"]
    v1, v2 = results[1]["v"], results[2]["v"]
    diff_u = float(np.max(np.abs(u1 - u2)) / np.max(np.abs(u1)))
    diff_v = float(np.max(np.abs(v1 - v2)) / np.max(np.abs(v1)))
    metrics = {"rel_diff_u": diff_u, "rel_diff_v": diff_v, "samples": int(u1.shape[1]),
               "same_times": bool(np.array_equal(results[1]["t"], results[2]["t"]))}
    tol = {"rel_diff_u": 1e-10, "rel_diff_v": 1e-10}
    params = {"run": "fe-lamb quick", "per_s_wavelength": n, "offsets": LAMB_QUICK["offsets"], "ranks": [1, 2]}
    passed = diff_u < tol["rel_diff_u"] and diff_v < tol["rel_diff_v"] and metrics["same_times"]
    return _report("fe-mpi", params, metrics, tol, passed)


CASES = {
    "fe-wave-speed": fe_wave_speed,
    "fe-energy": fe_energy,
    "fe-plastic": fe_plastic,
    "fe-lamb": fe_lamb,
    "fe-mpi": fe_mpi,
}
