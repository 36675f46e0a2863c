"""Verification cases of the continuum solver (docs/DESIGN.md 6); each returns a JSON-able report."""
from __future__ import annotations

import math
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
from mpi4py import MPI

from hybrid.report import report as _report
from continuum import analysis
from continuum.loads import Absorbing, Fixed, PointSource, PrescribedVelocity, Ricker
from continuum.materials import LinearElastic, WilkinsPlastic
from continuum.solver import ExplicitSolid

ROCK = LinearElastic.from_wave_speeds(c_p=math.sqrt(3.0) * 1000.0, c_s=1000.0, rho=2000.0)
"""nu = 0.25 solid with c_s = 1000 m/s, c_p = 1732 m/s, used by the wave cases."""


ELEMENTS = ("p1", "q1")
"""The elements every fe-* case runs: P1 triangles and the Wilkins Q1 quadrilateral (THEORY.md)."""
CELL = {"p1": "triangle", "q1": "quadrilateral"}


def _check_elements(elements) -> tuple[str, ...]:
    elements = tuple(elements)
    bad = [e for e in elements if e not in CELL]
    if bad or not elements:
        raise ValueError(f"elements must be a non-empty subset of {ELEMENTS}, got {elements}")
    return elements


def _judge(metrics: dict, upper: dict, lower: dict | None = None) -> tuple[dict, bool]:
    """Tolerances keyed by the metric they bound: metric <= upper[k], metric >= lower[k]."""
    lower = lower or {}
    missing = [k for k in (*upper, *lower) if k not in metrics]
    if missing:
        raise KeyError(f"tolerances without a metric: {missing}")
    passed = all(metrics[k] <= v for k, v in upper.items()) and all(metrics[k] >= v for k, v in lower.items())
    return {**upper, **lower}, passed


def _per_element(elements, table: dict) -> dict:
    """{metric: {element: tol}} -> {"<element>_<metric>": tol} for the elements run."""
    return {f"{e}_{k}": v[e] for k, v in table.items() for e in elements if e in v}


def _mesh_params(solver: ExplicitSolid, h: float) -> dict:
    comm = solver.comm
    return {"h": h, "h_min": solver.h_min, "dt": solver.dt, "dt_stable": solver.dt_stable,
            "cells": comm.allreduce(solver.n_owned_cells, MPI.SUM),
            "nodes": comm.allreduce(solver.n_owned_nodes, MPI.SUM), "ranks": comm.size,
            "element": solver.element}


WAVE_SPEED_TOL = {
    # lumped-mass linear elements lag by (kh)^2 / 24 at the pulse's peak frequency: kh = 2 pi / 52
    # (P) and 2 pi / 30 (S) give 6e-4 and 1.8e-3, which P1 measures (5.8e-4, 1.8e-3); the
    # recombined Q1 mesh is less regular, about twice that (1.1e-3, 3.2e-3). Each bound is ~3x
    # the measured error (quick and full alike) and below 10x of it
    "c_p_rel_error": {"p1": 0.002, "q1": 0.004},
    "c_s_rel_error": {"p1": 0.006, "q1": 0.01},
}


def fe_wave_speed(quick: bool = False, out: Path | None = None, elements=ELEMENTS) -> dict:
    """P and S plane-wave pulse speeds along a strip against sqrt((lambda+2mu)/rho), sqrt(mu/rho), per element."""
    from meshes.builders import strip

    elements = _check_elements(elements)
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
    for el in elements:
        tm = strip(length, width, h, cell=CELL[el])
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
            metrics[f"{el}_c_{wave.lower()}_measured"] = measured
            metrics[f"{el}_c_{wave.lower()}_analytic"] = speed
            metrics[f"{el}_c_{wave.lower()}_rel_error"] = abs(measured - speed) / speed
            params[el] = _mesh_params(solver, h)
    tol, passed = _judge(metrics, _per_element(elements, WAVE_SPEED_TOL))
    return _report("fe-wave-speed", params, metrics, tol, passed)


ENERGY_TOL = {
    # leapfrog with the energy taken at t_n (kinetic as v^{n-1/2}.v^{n+1/2}, Q1 hourglass energy
    # included) conserves the linear model's energy exactly; what is left is round-off over
    # 2000 steps, measured 1.4e-15 to 2.4e-15 (quick, full): the bound is 5-8x that
    "elastic_energy_drift": {"p1": 1.2e-14, "q1": 1.1e-14},
    # the incremental Wilkins update differs from sigma = C eps by the Jaumann terms,
    # O(rotation x strain) with strain ~1e-4; measured 2.2e-5 to 5.9e-5: bound ~3-8x that
    "wilkins_energy_drift": {"p1": 1.9e-4, "q1": 1.7e-4},
    # the hourglass share of the initial field's energy is its interpolant's sub-cell bending,
    # ~ eps_hg (h / L)^2: measured 2.7% (h = 0.05) and 1.15% (h = 0.025); bound ~4x
    "elastic_hourglass_max_fraction": {"q1": 0.05},
}
ENERGY_QUICK_TOL = {"elastic_hourglass_max_fraction": {"q1": 0.1}}
ENERGY_LOWER = {
    # the initial field is pure strain, a quarter period later about half is kinetic: a
    # kinetic peak below 20% of the total means the block does not vibrate (10x below: fails)
    "elastic_kinetic_max_fraction": {"p1": 0.2, "q1": 0.2},
    "wilkins_kinetic_max_fraction": {"p1": 0.2, "q1": 0.2},
}


def fe_energy(quick: bool = False, out: Path | None = None, elements=ELEMENTS) -> dict:
    """Undamped free vibration of a clamped block: total energy drift over 2000 steps, per element
    (Q1 counts the stored hourglass energy, reported as ``hourglass_max_fraction``)."""
    from meshes.builders import rectangle

    elements = _check_elements(elements)
    lx, ly, h, n_steps = 1.0, 0.5, (0.05 if quick else 0.025), 2000
    elastic = LinearElastic(E=200e9, nu=0.3, rho=7800.0)
    wilkins = WilkinsPlastic(E=200e9, nu=0.3, rho=7800.0, yield_stress=1e12)
    amp = 1e-4
    metrics, params = {}, {"lx": lx, "ly": ly, "steps": n_steps, "initial_displacement":
                           "u = amp (sin(pi x / lx) y^2 / ly^2, -0.5 sin(pi x / lx) y / ly)", "amp": amp}
    for el in elements:
        tm = rectangle(lx, ly, h, cell=CELL[el])
        for name, mat in (("elastic", elastic), ("wilkins", wilkins)):
            solver = ExplicitSolid(tm, mat, bcs=[Fixed("bottom")])
            x, y = solver.node_xy[:, 0], solver.node_xy[:, 1]
            solver.set_initial_displacement(amp * np.stack([np.sin(np.pi * x / lx) * (y / ly) ** 2,
                                                             -0.5 * np.sin(np.pi * x / lx) * y / ly], axis=1))
            solver.run(n_steps * solver.dt, energy_every=10)
            ledger = solver.ledger
            kin = ledger.column("kinetic")
            metrics[f"{el}_{name}_energy_drift"] = ledger.relative_drift()
            metrics[f"{el}_{name}_kinetic_max_fraction"] = float(kin.max() / ledger.column("total")[0])
            if el == "q1":
                metrics[f"{el}_{name}_hourglass_max_fraction"] = float(
                    ledger.column("hourglass").max() / ledger.column("total")[0])
            params[f"{name}_material"] = mat.as_dict()
            params[el] = _mesh_params(solver, h)
            if out is not None:
                from continuum.output import plot_energy
                out.mkdir(parents=True, exist_ok=True)
                if solver.comm.rank == 0:
                    ledger.save_csv(out / f"energy_{el}_{name}.csv")
                    plot_energy(ledger, out / f"energy_{el}_{name}.png", f"free vibration, {el}, {name}")
    lower = _per_element(elements, ENERGY_LOWER)
    table = {**ENERGY_TOL, **(ENERGY_QUICK_TOL if quick else {})}
    tol, passed = _judge(metrics, _per_element(elements, table), lower)
    params["lower_bounds"] = sorted(lower)
    return _report("fe-energy", params, metrics, tol, passed)


def _smooth_ramp(t: float, t0: float, width: float) -> float:
    """0 -> 1 over [t0, t0 + width] with zero slope at both ends."""
    s = min(max((t - t0) / width, 0.0), 1.0)
    return s * s * (3.0 - 2.0 * s)


PLASTIC_TOL = {
    # A homogeneous uniaxial strain is represented exactly by both elements (no hourglass part).
    # The onset is located to one callback (5 steps) of a loading ramp over t_load: measured
    # (full, t_load = 1000 transits) P1 3.0e-4 / 1.9e-4, Q1 3.4e-4 / 2.1e-4 (strain / stress)
    "onset_rel_error": {"p1": 1.5e-3, "q1": 1.7e-3},
    "onset_stress_rel_error": {"p1": 9e-4, "q1": 1.1e-3},
    # on the hardening branch and in unloading the return mapping is exact for a homogeneous
    # state: round-off only, measured 7.6e-14 / 8.1e-15 / 6.4e-13 (P1) and 8.2e-14 / 2.8e-14 /
    # 1.7e-12 (Q1); every bound here is 5x the measured value
    "hardening_branch_max_rel_error": {"p1": 3.8e-13, "q1": 4.1e-13},
    "deviatoric_plateau_max_rel_error": {"p1": 4e-14, "q1": 1.4e-13},
    "unloading_slope_rel_error": {"p1": 3.2e-12, "q1": 8.4e-12},
}
PLASTIC_QUICK_TOL = {
    # quick: t_load = 300 transits, 3.3x fewer callbacks per strain increment and a stronger
    # inertial transient; measured P1 1.6e-3 / 1.0e-3, Q1 1.7e-3 / 1.0e-3; round-off measured
    # 1.1e-13 / 8.4e-12 / 3.5e-14 (P1), 7.4e-14 / 3.1e-12 / 6.5e-13 (Q1); bounds 5x measured
    "onset_rel_error": {"p1": 8e-3, "q1": 8.4e-3},
    "onset_stress_rel_error": {"p1": 5e-3, "q1": 5.2e-3},
    "hardening_branch_max_rel_error": {"p1": 5.5e-13, "q1": 3.7e-13},
    "deviatoric_plateau_max_rel_error": {"p1": 4.2e-11, "q1": 1.5e-11},
    "unloading_slope_rel_error": {"p1": 1.7e-13, "q1": 3.3e-12},
}


def fe_plastic(quick: bool = False, out: Path | None = None, elements=ELEMENTS) -> dict:
    """Uniaxial strain past yield: onset, hardening branch and elastic unloading slope, per element."""
    elements = _check_elements(elements)
    metrics, params = {}, {}
    for el in elements:
        m, params[el] = _plastic_run(quick, out, el)
        metrics.update({f"{el}_{k}": v for k, v in m.items()})
    tol, passed = _judge(metrics, _per_element(elements, PLASTIC_QUICK_TOL if quick else PLASTIC_TOL))
    return _report("fe-plastic", params, metrics, tol, passed)


def _plastic_run(quick: bool, out: Path | None, element: str) -> tuple[dict, dict]:
    """One fe-plastic run on a 4 x 4 block of ``element`` cells: (metrics, params)."""
    from meshes.builders import rectangle

    mat = WilkinsPlastic(E=200e9, nu=0.3, rho=7800.0, yield_stress=250e6, hardening=2e9)
    L = 0.01
    tm = rectangle(L, L, L / 4, cell=CELL[element])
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
    params = {"material": mat.as_dict(), "block": L, "t_load": t_load, "eps_max": eps_max,
              "eps_unload": eps_back, **_mesh_params(solver, L / 4),
              "loading": "uniaxial strain: left u_x = 0, right v_x(t) smooth ramps, top/bottom u_y = 0"}
    if out is not None and solver.comm.rank == 0:
        out.mkdir(parents=True, exist_ok=True)
        np.savez(out / f"stress_strain_{element}.npz", t=t, eps=eps, sxx=sxx, syy=syy, eps_p=ep)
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
        ax.set_title(f"uniaxial strain, {element}")
        fig.savefig(out / f"stress_strain_{element}.png")
        plt.close(fig)
    return metrics, params


LAMB_FULL = {"f0": 10.0, "offsets": [200.0, 300.0, 400.0, 500.0, 600.0], "base_per_wavelength": 14,
             "refinements": [1, 2]}
LAMB_QUICK = {"f0": 10.0, "offsets": [200.0, 300.0, 400.0], "base_per_wavelength": 10, "refinements": [1, 2]}
"""Lamb runs: a gmsh mesh of ``base_per_wavelength`` elements per S wavelength at f0, split
uniformly (each cell into four) ``refinements`` times: a self-similar h, h/2 family. The Q1
mesh is the same triangulation recombined (gmsh Blossom full-quad): about the same nodes."""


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


def hourglass_fraction(ledger, t_from: float) -> float:
    """max over ledger rows with t >= t_from of hourglass / strain energy (0 for P1)."""
    if "hourglass" not in ledger.columns:
        return 0.0
    t, hg, strain = ledger.column("t"), ledger.column("hourglass"), ledger.column("strain")
    keep = (t >= t_from) & (strain > 0)
    return float(np.max(hg[keep] / strain[keep])) if keep.any() else 0.0


def lamb_run(h: float, f0: float, offsets: list[float], snapshot: float | None = None,
             mat: LinearElastic = ROCK, amplitude: float = 1e6, refinements: int = 0,
             element: str = "p1") -> tuple[dict, dict, dict]:
    """FE Lamb problem: vertical Ricker line load at (0, 0) pushing into the half-space y < 0,
    absorbing sides and bottom; returns (seismogram, params, snapshot cells/values or {})."""
    from meshes.builders import half_space

    dom = lamb_domain(f0, offsets, mat)
    tm = half_space(2 * dom["half_width"], dom["depth"], h, refinements=refinements, cell=CELL[element])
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
    mp = _mesh_params(solver, h)
    area = 2 * dom["half_width"] * dom["depth"]
    params = {"material": mat.as_dict(), "source": source.as_dict(), "receivers": points,
              "domain": {"half_width": dom["half_width"], "depth": dom["depth"]}, "t_end": dom["t_end"],
              "boundaries": {"left": "absorbing", "right": "absorbing", "bottom": "absorbing", "top": "free"},
              **mp, "nodes_per_s_wavelength": mat.c_s / f0 * math.sqrt(mp["nodes"] / area),
              "energy_drift": solver.ledger.relative_drift(),
              "hourglass_fraction_max": hourglass_fraction(solver.ledger, 2.0 * wavelet.delay)}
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


LAMB_TOL = {
    # the 10%-onset pick is itself biased: on the analytic traces it is off by 0.21-0.25%;
    # measured P1 2.1e-3, Q1 2.1e-3 (full, quick 2.4e-3 / 1.5e-3): 1% = pick bias + dispersion
    "c_p_rel_error": {"p1": 0.01, "q1": 0.01},
    # Rayleigh phase lag, second order in h; measured (full, 56 cells per S wavelength) P1 1.4e-4
    # (below the 3.6e-4 bias of the pick, errors partly cancel), Q1 1.5e-3: bounds ~4-7x
    "c_r_rel_error": {"p1": 1e-3, "q1": 6e-3},
    # waveform misfit at the fine level (56 cells per S wavelength), dominated by the Rayleigh
    # phase lag growing with offset: measured P1 1.4%, Q1 (eps_hg = 0.5) 5.8%
    "misfit_fine_max": {"p1": 0.06, "q1": 0.09},
    # Q1 stiffness hourglass energy (THEORY.md T7) over the strain energy once the source has
    # stopped: the 1% bound on non-physical stored energy; measured 0.33% (28 cells) at most
    "hourglass_fraction_max": {"q1": 0.01},
}
LAMB_LOWER = {
    # second order in h: misfit ratio 4 asymptotically; measured P1 3.35 (pre-asymptotic at 28
    # cells), Q1 3.99
    "convergence_ratio_min": {"p1": 3.0, "q1": 3.0},
}
LAMB_QUICK_TOL = {
    # quick: 20 / 40 cells per S wavelength and offsets to 400 m; measured c_r 1.3e-3 (P1),
    # 3.9e-3 (Q1); misfit 2.6% (P1), 7.3% (Q1); hourglass share 0.79% at 20 cells (Q1)
    "c_r_rel_error": {"p1": 6e-3, "q1": 0.015},
    "misfit_fine_max": {"p1": 0.08, "q1": 0.11},
}
LAMB_QUICK_LOWER = {
    # quick: P1 is pre-asymptotic at 20 cells (measured 3.25), Q1 already at 4.0
    "convergence_ratio_min": {"p1": 2.5, "q1": 3.0},
}
"""quick: coarser pre-asymptotic meshes (20/40 per S wavelength), so looser misfit and ratio."""


def fe_lamb(quick: bool = False, out: Path | None = None, elements=ELEMENTS) -> dict:
    """Lamb's problem per element: P and Rayleigh speeds, surface waveforms vs the analytic solution
    converging at second order from h to h/2, Q1 hourglass energy below 1% of the strain energy."""
    elements = _check_elements(elements)
    cfg = LAMB_QUICK if quick else LAMB_FULL
    metrics, params = {}, {"offsets": list(cfg["offsets"]), "f0": cfg["f0"],
                           "per_s_wavelength": [cfg["base_per_wavelength"] * 2**lv for lv in cfg["refinements"]],
                           "mesh_family": "gmsh mesh split uniformly (1 -> 4 cells) per refinement level; "
                                          "Q1: the same triangulation recombined into quadrilaterals"}
    fine = {}
    for el in elements:
        m, params[el], fine[el] = _lamb_element(cfg, el, out)
        metrics.update({f"{el}_{k}": v for k, v in m.items()})
    metrics["misfit_side_by_side"] = {
        n: {"nodes_per_s_wavelength": {el: metrics[f"{el}_nodes_per_s_wavelength"][n] for el in elements},
            "misfit_max": {el: max(metrics[f"{el}_misfit_ux"][n] + metrics[f"{el}_misfit_uy"][n]) for el in elements}}
        for n in metrics[f"{elements[0]}_misfit_ux"]}
    if out is not None and len(elements) > 1 and MPI.COMM_WORLD.rank == 0:
        _lamb_overlay(out, fine, np.array(cfg["offsets"]))
    table, lower_table = dict(LAMB_TOL), dict(LAMB_LOWER)
    if quick:
        table.update(LAMB_QUICK_TOL)
        lower_table.update(LAMB_QUICK_LOWER)
        params["note_quick"] = "quick: coarser pre-asymptotic meshes (20/40), looser misfit and ratio"
    lower = _per_element(elements, lower_table)
    tol, passed = _judge(metrics, _per_element(elements, table), lower)
    params["lower_bounds"] = sorted(lower)
    return _report("fe-lamb", params, metrics, tol, passed)


def _lamb_element(cfg: dict, element: str, out: Path | None) -> tuple[dict, dict, tuple]:
    """The h, h/2 Lamb runs of one element: (metrics, params, (fine seismogram, analytic, cells per wavelength))."""
    from continuum.analytic import lamb_surface_displacement, rayleigh_speed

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
                                      amplitude=amplitude, refinements=level, element=element)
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
        "nodes_per_s_wavelength": {str(r["per_wavelength"]): r["params"]["nodes_per_s_wavelength"] for r in runs},
        "energy_drift_fine": fine["params"]["energy_drift"],
    }
    if element == "q1":
        metrics["hourglass_fraction_max"] = max(r["params"]["hourglass_fraction_max"] for r in runs)
    if out is not None and MPI.COMM_WORLD.rank == 0:
        _lamb_outputs(out, fine, analytic, offsets, "" if element == "p1" else f"_{element}", element)
    return metrics, {"runs": [r["params"] for r in runs]}, (fine["seis"], analytic, fine["per_wavelength"])


def _lamb_outputs(out: Path, run: dict, analytic: tuple, offsets: np.ndarray, suffix: str = "",
                  element: str = "p1") -> None:
    from continuum.output import plot_field, plot_seismograms

    out.mkdir(parents=True, exist_ok=True)
    seis = run["seis"]
    np.savez(out / f"seismograms{suffix}.npz", **seis)
    ref = np.stack(analytic, axis=-1)
    plot_seismograms(seis["t"], offsets, {"FE": seis["u"], "analytic": ref}, out / f"seismograms{suffix}.png",
                     f"Lamb's problem, {element}, surface displacement ({run['per_wavelength']} elements per S wavelength)")
    snap = run["snap"]
    if snap:
        vmax = np.max(np.abs(snap["v_y"]))
        plot_field(snap["cells"], snap["v_y"], out / f"wavefield{suffix}.png",
                   f"vertical velocity at t = {snap['t']:.3f} s (P, S, head and Rayleigh waves)", "v_y [m/s]",
                   clip=0.25 * vmax)


def _lamb_overlay(out: Path, fine: dict, offsets: np.ndarray) -> None:
    """seismograms_elements.png: every element's fine-level surface traces (resampled to the
    first element's times) and the analytic solution."""
    from continuum.output import plot_seismograms

    first_seis, first_analytic, per_wavelength = next(iter(fine.values()))
    t = first_seis["t"]
    traces = {}
    for el, (seis, _, _) in fine.items():
        traces[el.upper()] = np.stack([np.stack([np.interp(t, seis["t"], seis["u"][r, :, c]) for c in (0, 1)], -1)
                                       for r in range(len(offsets))])
    traces["analytic"] = np.stack(first_analytic, axis=-1)
    out.mkdir(parents=True, exist_ok=True)
    plot_seismograms(t, offsets, traces, out / "seismograms_elements.png",
                     f"Lamb's problem, {' vs '.join(el.upper() for el in fine)} ({per_wavelength} cells per S wavelength)")


def mpirun(n: int, code: str, timeout: float = 1200.0) -> subprocess.CompletedProcess:
    """Run ``python -c code`` under ``mpirun -n n`` in a clean environment (no parent MPI singleton)."""
    env = {k: v for k, v in os.environ.items() if not k.startswith(("OMPI_", "PMIX_", "PRTE_"))}
    env.update(OMPI_ALLOW_RUN_AS_ROOT="1", OMPI_ALLOW_RUN_AS_ROOT_CONFIRM="1", OMPI_MCA_rmaps_base_oversubscribe="1")
    root = str(Path(__file__).resolve().parents[1])
    env["PYTHONPATH"] = root + os.pathsep + env.get("PYTHONPATH", "")
    cmd = ["mpirun", "-n", str(n), sys.executable, "-c", code]
    return subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=timeout)


def lamb_seismogram_to_file(path: str, per_wavelength: int, element: str = "p1") -> None:
    """Quick Lamb run written to ``path`` (.npz) by rank 0; used by the 1-vs-2-rank check."""
    cfg = LAMB_QUICK
    seis, _, _ = lamb_run(ROCK.c_s / cfg["f0"] / per_wavelength, cfg["f0"], cfg["offsets"], element=element)
    if MPI.COMM_WORLD.rank == 0:
        np.savez(path, **seis)


MPI_TOL = {
    # The same owned-cell sums, only the ghost accumulation order differs: round-off amplified
    # over 500 (P1) / 900 (Q1) steps. DOLFINx's 2-rank partition, hence that order, varies from
    # run to run (MPI_SCATTER: the range seen over 7-10 runs); each bound sits just below 10x the
    # largest value seen. A partition defect (a lost or doubled ghost contribution) is >= 1e-6.
    "rel_diff_u": {"p1": 1.4e-14, "q1": 1e-14},
    "rel_diff_v": {"p1": 7.5e-14, "q1": 5e-14},
}
MPI_SCATTER = {"p1_rel_diff_u": [1.26e-15, 1.49e-15], "p1_rel_diff_v": [4.7e-15, 7.94e-15],
               "q1_rel_diff_u": [7.3e-16, 1.04e-15], "q1_rel_diff_v": [4.6e-15, 5.7e-15]}
"""Run-to-run range of the fe-mpi metrics (2-rank partition order), reported in ``params``."""


def fe_mpi(quick: bool = False, out: Path | None = None, elements=ELEMENTS) -> dict:
    """The fe-lamb quick run on 1 and 2 MPI ranks gives the same seismograms, per element."""
    elements = _check_elements(elements)
    n = 2 * LAMB_QUICK["base_per_wavelength"]
    metrics: dict = {}
    with tempfile.TemporaryDirectory() as tmp:
        for el in elements:
            results = {}
            for ranks in (1, 2):
                path = os.path.join(tmp, f"seis_{el}_{ranks}.npz")
                proc = mpirun(ranks, "from continuum.verification import lamb_seismogram_to_file as f; "
                                     f"f({path!r}, {n}, {el!r})")
                if proc.returncode != 0:
                    raise RuntimeError(f"mpirun -n {ranks} ({el}) failed ({proc.returncode}):\n{proc.stderr[-3000:]}")
                with np.load(path) as d:
                    results[ranks] = {k: d[k] for k in d.files}
            u1, u2 = results[1]["u"], results[2]["u"]
            v1, v2 = results[1]["v"], results[2]["v"]
            metrics[f"{el}_rel_diff_u"] = float(np.max(np.abs(u1 - u2)) / np.max(np.abs(u1)))
            metrics[f"{el}_rel_diff_v"] = float(np.max(np.abs(v1 - v2)) / np.max(np.abs(v1)))
            metrics[f"{el}_samples"] = int(u1.shape[1])
            metrics[f"{el}_same_times"] = bool(np.array_equal(results[1]["t"], results[2]["t"]))
    tol, passed = _judge(metrics, _per_element(elements, MPI_TOL))
    passed = passed and all(metrics[f"{el}_same_times"] for el in elements)
    params = {"run": "fe-lamb quick", "per_s_wavelength": n, "offsets": LAMB_QUICK["offsets"], "ranks": [1, 2],
              "elements": list(elements),
              "run_to_run_scatter": {k: v for k, v in MPI_SCATTER.items() if k.split("_")[0] in elements}}
    return _report("fe-mpi", params, metrics, tol, passed)


CASES = {
    "fe-wave-speed": fe_wave_speed,
    "fe-energy": fe_energy,
    "fe-plastic": fe_plastic,
    "fe-lamb": fe_lamb,
    "fe-mpi": fe_mpi,
}
