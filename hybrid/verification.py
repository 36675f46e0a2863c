"""Verification cases of the FE + MCA coupling (docs/DESIGN.md 6); each returns a JSON-able report."""
from __future__ import annotations

import os
import tempfile
from pathlib import Path

import numpy as np
from mpi4py import MPI

from continuum.loads import Absorbing, Fixed, PrescribedVelocity, Ricker
from continuum.materials import LinearElastic
from continuum.solver import ExplicitSolid
from hybrid.report import report as _report, within
from continuum.verification import ROCK, mpirun
from discrete.materials import Material
from discrete.packing import Packing, lattice_points
from hybrid.coupling import CoupledModel
from meshes.builders import rectangle


PLANE_WAVE_TOL = {"max_reflected_P": 0.01, "max_reflected_S": 0.01, "max_transmitted_error": 0.01,
                  "max_reflected_peak_P": 0.015, "max_reflected_peak_S": 0.015,
                  "k1_max_energy_drift": 5e-7, "subcycled_max_energy_drift": 0.01}
PLANE_WAVE_REASONS = {
    "max_reflected_P": "mismatch of the two discretisations at 20 elements per wavelength, "
                       "saturating for k >= 2: measured 0.26% (k = 1), 0.51% (k = 2), 0.54% (k = 4); 1% < 2x",
    "max_reflected_S": "measured 0.14% (k = 1), 0.45% (k = 2), 0.57% (k = 4); 1% < 2x",
    "max_transmitted_error": "measured 0.54% (k = 1, 2) / 0.58% (k = 4); 1% < 2x",
    "max_reflected_peak_P": "peak ratio, also carries the pulse's dispersive reshaping: measured 0.74% / 0.82%",
    "max_reflected_peak_S": "measured 0.64% / 0.85%; 1.5% < 2x",
    "k1_max_energy_drift": "common step, no sub-cycling: leapfrog ledger (absorbed energy booked) "
                           "conserved to the O(dt^2) oscillation, measured 6.3e-8; 5e-7",
    "subcycled_max_energy_drift": "k > 1 sub-cycles the MCA (transition band): the FE and band estimates "
                                  "oscillate against each other (MULTISTEP.md M4), measured 0.09% (k = 2); 1%",
}
ENERGY_STEPS = 4000
ENERGY_TOL = {"k1_energy_drift": 2e-5, "k2_energy_drift": 1.5e-6, "min_kinetic_max_fraction": 0.5}
ENERGY_REASONS = {
    "k1_energy_drift": "case b, 4000 steps: measured 6.5e-6, growing with the step count (1.8e-6 "
                       "after 1000): a slow secular drift (1.6e-9 per step, secular_drift 5.1e-6), "
                       "not the O(dt^2) oscillation alone; 2e-5 = 3x",
    "k2_energy_drift": "case a, k = 2, common step: measured 3.8e-7 (6.2e-8 after 1000 steps); 1.5e-6 = 4x",
    "min_kinetic_max_fraction": "lower bound: the initial displacement is close to the fundamental "
                                "mode, whose energy swings to kinetic: measured 0.74 (k = 1) / 0.75 (k = 2)",
}
MPI_TOL = {"rel_diff_u": 1e-12, "rel_diff_v": 1e-12}
MPI_REASONS = {
    "rel_diff_u": "summation-order round-off of the partitioned FE mesh, carried into the MCA as "
                  "displacements (automata keep reference + displacement, discrete/THEORY.md T17), at the "
                  "hybrid-lamb load of 1e6 N/m: measured 1.5e-15 (1.5e-12 at a 1e9 N/m load with absolute "
                  "coordinates); 1e-12",
    "rel_diff_v": "the same round-off differenced over one step: measured 7.3e-15; 1e-12",
}


LAMB_DISCRETISATION = {"symmetry_error_uy": (0.1068, 1.85), "antisymmetry_error_ux": (0.0907, 1.85),
                       "fe_misfit_max": (0.0696, 2.0), "mca_misfit_max": (0.0562, 2.0)}
"""Discretisation-error metrics of hybrid-lamb: (value measured at 20 per S wavelength, receivers
out to 4 wavelengths; convergence order p). Dispersion makes the phase error grow linearly with
the distance travelled and as (d / lambda)^p: e(N, x) = e(20, 4) (x / 4) (20 / N)^p. Measured:
symmetry 10.7% / 5.3% / 3.0% at 20 / 30 / 40 per wavelength (offsets to 4, p = 1.83); full case
(50, offsets to 6): symmetry 2.89% (law 2.9%), antisymmetry 2.32% (2.5%), FE misfit 1.74%
(1.67%, P1: p = 2), MCA misfit 1.07% (1.35%)."""
LAMB_MARGIN = 1.2
"""Tolerance = 1.2 x the law: a coupling defect that adds a fifth of the discretisation error fails."""


def lamb_tolerances(per_wavelength: int, max_offset: float) -> tuple[dict, dict]:
    """Tolerances of hybrid-lamb at ``per_wavelength`` automata per S wavelength and receivers out to
    ``max_offset`` wavelengths, with the reason of each."""
    tol, reasons = {}, {}
    for key, (e20, p) in LAMB_DISCRETISATION.items():
        law = e20 * (max_offset / 4.0) * (20.0 / per_wavelength) ** p
        tol[key] = round(LAMB_MARGIN * law, 4)
        reasons[key] = (f"discretisation error {e20:.4f} (x / 4) (20 / N)^{p} = {law:.4f} at N = {per_wavelength}, "
                        f"x = {max_offset:g} (LAMB_DISCRETISATION), x {LAMB_MARGIN}")
    tol.update({"fe_c_p_rel_error": 0.006, "mca_c_p_rel_error": 0.006, "fe_c_r_rel_error": 0.008,
                "mca_c_r_rel_error": 0.008, "energy_drift": 1e-6})
    reasons.update({
        "fe_c_p_rel_error": "P pick, size-independent: FE 0.26% / 0.20%, MCA 0.22% / 0.21% (quick / full); 0.6%",
        "mca_c_p_rel_error": "as fe_c_p_rel_error",
        "fe_c_r_rel_error": "Rayleigh pick, converging: FE 0.081% / 0.012%, MCA 0.32% / 0.055%; 0.8%",
        "mca_c_r_rel_error": "as fe_c_r_rel_error",
        "energy_drift": "common step: ledger balance over the external work, measured 1.2e-7 / 3.8e-8; 1e-6",
    })
    return tol, reasons


def mca_material(solid_material: LinearElastic) -> Material:
    """The automaton material that stands for the same continuum (E, nu, rho)."""
    return Material(density=solid_material.rho, young=solid_material.E, poisson=solid_material.nu)


def spectral_amplitude(t: np.ndarray, v: np.ndarray, t_lo: float, t_hi: float, f: float) -> float:
    """|int_{t_lo}^{t_hi} v(t) e^{-2 pi i f t} dt|: a windowed Fourier amplitude (phase-blind,
    so lattice dispersion, which only shifts phases, does not change it)."""
    m = (t >= t_lo) & (t <= t_hi)
    return float(abs(np.sum(v[m] * np.exp(-2j * np.pi * f * t[m])) * (t[1] - t[0])))


def plane_wave_run(polarisation: str, direction: str, k: int = 1, per_wavelength: int = 20,
                   mat: LinearElastic = ROCK, d: float = 1.0, n_columns: int = 8,
                   substeps: int | str = "auto", cell: str = "triangle") -> dict:
    """A plane Ricker pulse crossing a horizontal interface at y = 0 (FE below, MCA above).

    The strip is ``n_columns`` FE elements wide (rollers: u_x = 0 for P, u_y = 0 for S at
    the FE sides; the MCA packing is periodic along x); the FE mesh step along the interface
    is ``k`` automaton sizes. The pulse (``per_wavelength`` elements and >= 20 automata per
    dominant wavelength) is a prescribed velocity on the far end of the source side.
    Receivers at distance a = 1.5 wavelengths on both sides: the incident and reflected
    pulses on the source side, the transmitted one on the other.
    """
    if polarisation not in ("P", "S") or direction not in ("fe-to-mca", "mca-to-fe"):
        raise ValueError("polarisation P|S, direction fe-to-mca|mca-to-fe")
    h = k * d
    c = mat.c_p if polarisation == "P" else mat.c_s
    lam = max(per_wavelength * h, 20 * d)
    f0 = c / lam
    width = n_columns * h
    length = 6.0 * lam
    comp = 1 if polarisation == "P" else 0
    wavelet = Ricker(f0)
    amp = 1e-3
    fe_source = direction == "fe-to-mca"
    tm = rectangle(width, length, h, origin=(0.0, -length), names={"top": "interface"}, structured=True, cell=cell)
    bcs = [Fixed("left", 1 - comp), Fixed("right", 1 - comp)]
    if fe_source:
        bcs += [PrescribedVelocity("bottom", comp, lambda t: amp * wavelet(t)),
                PrescribedVelocity("bottom", 1 - comp, 0.0)]
    else:
        bcs += [Absorbing("bottom")]
    solid = ExplicitSolid(tm, mat, bcs=bcs)
    packing = Packing(lattice_points("hex", d, 0.0, width - 0.5 * d, 0.0, length), d, 0, "hex", period_x=width)
    model = CoupledModel(solid, packing, [mca_material(mat)], "interface", substeps=substeps)
    a = 1.5 * lam
    rows = np.unique(np.round(packing.centres[:, 1], 9))
    row_y = rows[np.argmin(np.abs(rows - a))]
    row = np.flatnonzero(np.abs(packing.centres[:, 1] - row_y) < 1e-9 * d)
    top = np.flatnonzero(np.abs(packing.centres[:, 1] - rows[-1]) < 1e-9 * d)
    if model.mca is not None and not fe_source:
        vel = {("vx", "vy")[comp]: (lambda t: amp * wavelet(t)), ("vx", "vy")[1 - comp]: 0.0}
        model.mca.prescribe_velocity(top, **vel)
    solid.add_receivers([(x, -a) for x in np.linspace(0.5 * h, width - 0.5 * h, n_columns)])
    mca_hist: list = []

    def sample(m: CoupledModel) -> None:
        if m.mca is not None:
            mca_hist.append((m.t, float(m.mca.aut.v[row, comp].mean())))

    src_to_interface = length if fe_source else rows[-1]
    t_end = wavelet.delay + src_to_interface / c + a / c + 4.0 / f0
    model.run(t_end, energy_every=10, callback=sample, callback_every=1)
    seis = solid.seismogram()
    fe_t, fe_v = seis["t"], seis["v"][:, :, comp].mean(axis=0)
    mca = np.array(mca_hist) if mca_hist else np.zeros((0, 2))
    mca = model.comm.bcast(mca, root=0)
    mca_t, mca_v = mca[:, 0], mca[:, 1]
    src_t, src_v, src_a = (fe_t, fe_v, a) if fe_source else (mca_t, mca_v, row_y)
    oth_t, oth_v, oth_a = (mca_t, mca_v, row_y) if fe_source else (fe_t, fe_v, a)
    t_inc = wavelet.delay + (src_to_interface - src_a) / c
    t_ref = wavelet.delay + (src_to_interface + src_a) / c
    t_tr = wavelet.delay + (src_to_interface + oth_a) / c

    def peak(tt, vv, tc):
        m = np.abs(tt - tc) < 1.5 / f0
        return float(np.max(np.abs(vv[m])))

    inc_f = spectral_amplitude(src_t, src_v, t_inc - 1.5 / f0, t_inc + 1.5 / f0, f0)
    ref_f = spectral_amplitude(src_t, src_v, t_ref - 1.5 / f0, t_ref + 1.5 / f0, f0)
    tr_f = spectral_amplitude(oth_t, oth_v, t_tr - 1.5 / f0, t_tr + 4.0 / f0, f0)
    energy = model.energy_array()
    scale = max(np.max(np.abs(energy[:, 4])), np.max(energy[:, 1] + energy[:, 2]))
    return {"polarisation": polarisation, "direction": direction, "k": k,
            "reflected_over_incident": ref_f / inc_f, "transmitted_over_incident": tr_f / inc_f,
            "reflected_over_incident_peak": peak(src_t, src_v, t_ref) / peak(src_t, src_v, t_inc),
            "transmitted_over_incident_peak": peak(oth_t, oth_v, t_tr) / peak(src_t, src_v, t_inc),
            "energy_drift": float(np.max(np.abs(energy[:, -1] - energy[0, -1])) / scale),
            "f0": f0, "wavelength": lam, "h": h, "d": d, "dt": model.dt, "steps": model.step_count,
            "substeps": model.substeps, "dt_fe_stable": solid.dt_stable, "dt_mca_stable": model.mca_dt_stable,
            "dt_node_stable": model.node_dt_stable,
            "automata": len(packing), "receiver_distance": a}


def hybrid_plane_wave(quick: bool = False, out: Path | None = None) -> dict:
    """Plane P and S Ricker pulses crossing a straight FE/MCA interface both ways, k = 1, 2 (quick)
    and 4: reflected and transmitted amplitudes against the incident one, energy balance."""
    ks = [1, 2] if quick else [1, 2, 4]
    runs = []
    for k in ks:
        for pol in ("P", "S"):
            for direction in ("fe-to-mca", "mca-to-fe"):
                runs.append(plane_wave_run(pol, direction, k))
    q1_runs = [plane_wave_run(pol, "fe-to-mca", 1, cell="quadrilateral") for pol in ("P", "S")]
    table = [{key: r[key] for key in ("polarisation", "direction", "k", "reflected_over_incident",
                                      "transmitted_over_incident", "reflected_over_incident_peak",
                                      "transmitted_over_incident_peak", "energy_drift")} for r in runs]
    max_ref_p = max(r["reflected_over_incident"] for r in runs if r["polarisation"] == "P")
    max_ref_s = max(r["reflected_over_incident"] for r in runs if r["polarisation"] == "S")
    max_tr = max(abs(r["transmitted_over_incident"] - 1.0) for r in runs)
    metrics = {"max_reflected_P": max_ref_p, "max_reflected_S": max_ref_s, "max_transmitted_error": max_tr,
               "max_reflected_peak_P": max(r["reflected_over_incident_peak"] for r in runs if r["polarisation"] == "P"),
               "max_reflected_peak_S": max(r["reflected_over_incident_peak"] for r in runs if r["polarisation"] == "S"),
               "k1_max_energy_drift": max(r["energy_drift"] for r in runs if r["k"] == 1),
               "subcycled_max_energy_drift": max([r["energy_drift"] for r in runs if r["substeps"] > 1],
                                                 default=0.0), "table": table,
               "q1_max_reflected": max(r["reflected_over_incident"] for r in q1_runs),
               "q1_max_transmitted_error": max(abs(r["transmitted_over_incident"] - 1.0) for r in q1_runs),
               "q1_table": [{key: r[key] for key in ("polarisation", "reflected_over_incident",
                                                     "transmitted_over_incident", "energy_drift")} for r in q1_runs]}
    tol, reasons = dict(PLANE_WAVE_TOL), dict(PLANE_WAVE_REASONS)
    tol.update(q1_max_reflected=0.01, q1_max_transmitted_error=0.01)
    reasons.update(q1_max_reflected="the same interface on a transfinite Q1 mesh (k = 1, FE to MCA): measured "
                                    "0.31% (P) / 0.13% (S) against 0.26% / 0.14% on P1; 1% as for P1",
                   q1_max_transmitted_error="as for P1, 1%")
    params = {"material": ROCK.as_dict(), "runs": [{k: v for k, v in r.items() if k not in table[0] or k in
                                                      ("polarisation", "direction", "k")} for r in runs],
              "measure": "windowed Fourier amplitude at f0 of the row-averaged velocity, receivers 1.5 "
                         "wavelengths from the interface; peak ratios reported too",
              "wavelet": "ricker", "amplitude_m_per_s": 1e-3}
    passed = within(metrics, tol)
    if out is not None and MPI.COMM_WORLD.rank == 0:
        out.mkdir(parents=True, exist_ok=True)
        with open(out / "reflection_table.csv", "w") as fh:
            fh.write("polarisation,direction,k,reflected,transmitted,reflected_peak,transmitted_peak,energy_drift\n")
            for r in table:
                fh.write(",".join(str(r[c]) for c in ("polarisation", "direction", "k", "reflected_over_incident",
                                                       "transmitted_over_incident", "reflected_over_incident_peak",
                                                       "transmitted_over_incident_peak", "energy_drift")) + "\n")
    return _report("hybrid-plane-wave", params, metrics, tol, passed, reasons)


CASES = {
    "hybrid-plane-wave": hybrid_plane_wave,
}


def coupled_column(k: int = 1, n_columns: int = 4, height_d: float = 40.0, mat: LinearElastic = ROCK,
                   d: float = 1.0, substeps: int | str = "auto") -> CoupledModel:
    """FE column [0, W] x [-H, 0] (bottom fixed, rollers u_x = 0 at the sides) under a periodic
    MCA column [0, W) x [0, H] (top free), glued at y = 0; mesh step k automaton sizes."""
    h = k * d
    width, height = n_columns * h, height_d * d
    tm = rectangle(width, height, h, origin=(0.0, -height), names={"top": "interface"}, structured=True)
    solid = ExplicitSolid(tm, mat, bcs=[Fixed("bottom"), Fixed("left", 0), Fixed("right", 0)])
    packing = Packing(lattice_points("hex", d, 0.0, width - 0.5 * d, 0.0, height), d, 0, "hex", period_x=width)
    return CoupledModel(solid, packing, [mca_material(mat)], "interface", substeps=substeps)


def _vibration_drift(k: int, substeps: int | str, n_steps: int) -> dict:
    """Free vibration of the coupled column from a smooth initial displacement in both domains."""
    model = coupled_column(k=k, substeps=substeps)
    s = model.solid
    height, width = 40.0, 4 * k * 1.0

    def field(xy: np.ndarray) -> np.ndarray:
        shape = np.sin(np.pi * (xy[:, 1] + height) / (4 * height))
        return 1e-4 * np.stack([0.25 * np.sin(2 * np.pi * xy[:, 0] / width) * shape, shape], axis=1)

    s.set_initial_displacement(field(s.node_xy))
    if model.mca is not None:
        a = model.mca.aut
        free = np.setdiff1d(np.arange(len(a)), model.map.automata)
        a.x[free] = model.packing.centres[free] + field(model.packing.centres[free])
        model.mca._setup_pairs(full=False)
    model.run(n_steps * model.dt, energy_every=10)
    e = model.energy_array()
    scale = np.max(e[:, 1] + e[:, 2])
    fifth = max(len(e) // 5, 1)
    secular = abs(float(np.mean(e[-fifth:, -1]) - np.mean(e[:fifth, -1]))) / scale
    return {"energy_drift": float(np.max(np.abs(e[:, -1] - e[0, -1])) / scale), "secular_drift": secular,
            "kinetic_max_fraction": float(np.max(e[:, 1]) / scale), "dt": model.dt, "substeps": model.substeps,
            "automata": len(model.packing), "fe_nodes": s.comm.allreduce(s.n_owned_nodes, MPI.SUM), "ledger": e}


VIBRATION_IC = "u_y = A sin(pi (y + H) / (4 H)), u_x = A/4 sin(2 pi x / W) sin(pi (y + H) / (4 H)), A = 1e-4 m"


def hybrid_energy(quick: bool = False, out: Path | None = None) -> dict:
    """Undamped coupled vibration of an FE + MCA column (case b and case a, k = 2, common step):
    total energy deviation of each run bounded (it also bounds the secular drift, reported), energy
    exchanged between kinetic and elastic."""
    n_steps = ENERGY_STEPS
    metrics, params = {}, {"steps": n_steps, "material": ROCK.as_dict(), "initial_displacement": VIBRATION_IC,
                           "quick": "same run as the full case (the drift grows with the step count, the "
                                    "column is fixed by coupled_column; about 4 s)"}
    for k in (1, 2):
        r = _vibration_drift(k, 1, n_steps)
        metrics[f"k{k}_energy_drift"] = r["energy_drift"]
        metrics[f"k{k}_secular_drift"] = r["secular_drift"]
        metrics[f"k{k}_kinetic_max_fraction"] = r["kinetic_max_fraction"]
        params[f"k{k}"] = {key: r[key] for key in ("dt", "substeps", "automata", "fe_nodes")}
        if out is not None and MPI.COMM_WORLD.rank == 0:
            out.mkdir(parents=True, exist_ok=True)
            np.savetxt(out / f"energy_k{k}.csv", r["ledger"], delimiter=",",
                       header="t,kinetic,elastic,dissipated,external_work,total", comments="")
    metrics["min_kinetic_max_fraction"] = min(metrics["k1_kinetic_max_fraction"], metrics["k2_kinetic_max_fraction"])
    tol, lower = dict(ENERGY_TOL), ["min_kinetic_max_fraction"]
    return _report("hybrid-energy", params, metrics, tol, within(metrics, tol, lower), ENERGY_REASONS, lower)


CASES["hybrid-energy"] = hybrid_energy


Q1_RAYLEIGH_TOL = 0.016
Q1_RAYLEIGH_REASON = ("Rayleigh pick on the Q1 side: the one-point Q1 element is slower (fe-lamb); measured 1.04% at "
                      "20 / 0.17% at 50 per S wavelength, bound 0.016")

LAMB_HYBRID_FULL = {"per_wavelength": 50, "offsets": [2.0, 3.0, 4.0, 5.0, 6.0]}
LAMB_HYBRID_QUICK = {"per_wavelength": 20, "offsets": [2.0, 3.0, 4.0]}
"""The full case resolves 50 automata (= FE elements along the interface) per S wavelength, the
quick one 20: the same criteria, the discretisation-error bars scaled by lamb_tolerances."""


def hybrid_lamb(quick: bool = False, out: Path | None = None) -> dict:
    """Lamb's problem with the vertical FE/MCA interface through the source (docs/METHOD.md fig. 1.11):
    mirror symmetry and both sides' misfit against the analytic solution within their
    discretisation-error law, P and Rayleigh speeds on both sides, energy balance."""
    from hybrid import lamb

    cfg = LAMB_HYBRID_QUICK if quick else LAMB_HYBRID_FULL
    res = lamb.run(cfg["per_wavelength"], cfg["offsets"], ROCK, snapshot_fraction=0.6 if out is not None else None)
    metrics, traces = lamb.evaluate(res, ROCK)
    tol, reasons = lamb_tolerances(cfg["per_wavelength"], max(cfg["offsets"]))
    q1 = lamb.run(cfg["per_wavelength"], cfg["offsets"], ROCK, cell="quadrilateral")
    q1_metrics, _ = lamb.evaluate(q1, ROCK)
    metrics.update({f"q1_{k}": v for k, v in q1_metrics.items()})
    for key in ("mca_misfit_max", "fe_c_p_rel_error", "mca_c_p_rel_error", "mca_c_r_rel_error", "energy_drift"):
        tol[f"q1_{key}"] = tol[key]
        reasons[f"q1_{key}"] = (f"Q1 bulk (the transfinite zig-zag grid, meshes.builders.zigzag_block): the bound of "
                                f"{key} of the P1 run, the MCA side and the speeds do not depend on the FE element")
    tol["q1_fe_c_r_rel_error"] = Q1_RAYLEIGH_TOL
    reasons["q1_fe_c_r_rel_error"] = Q1_RAYLEIGH_REASON
    passed = within(metrics, tol)
    params = lamb.describe(res, ROCK)
    params["per_s_wavelength"] = cfg["per_wavelength"]
    params["q1"] = {"mesh": "transfinite quadrilaterals, one cell row per automaton row, grid lines blending from "
                            "the straight left side to the zig-zag (hybrid/lamb.py fe_mesh)",
                    "fe_nodes": q1["model"].solid.comm.allreduce(q1["model"].solid.n_owned_nodes, MPI.SUM),
                    "hourglass": q1["model"].solid.hourglass,
                    "reported_not_gated": "q1_fe_misfit_max (the Q1 element's own dispersion, fe-lamb: Q1 5.8% "
                                          "against P1 1.4% at 56 cells per wavelength), q1 symmetry errors"}
    if out is not None and MPI.COMM_WORLD.rank == 0:
        lamb.write_outputs(res, traces, out)
    return _report("hybrid-lamb", params, metrics, tol, passed, reasons)


CASES["hybrid-lamb"] = hybrid_lamb


MPI_CHECK_AMPLITUDE = 1e6
"""Line load [N/m] of the 1-vs-2-rank check: the hybrid-lamb load (displacements ~1e-5 m). The
automata carry the FE displacements as displacements (not as absolute coordinates of ~1e2 m,
ulp ~1e-14 m, which needed a 1e9 N/m load to stay below 1e-11 relative)."""


def lamb_seismogram_to_file(path: str) -> None:
    """hybrid-lamb quick run written to ``path`` (.npz) by rank 0 (for the 1-vs-2-rank check)."""
    from hybrid import lamb
    res = lamb.run(LAMB_HYBRID_QUICK["per_wavelength"], LAMB_HYBRID_QUICK["offsets"],
                   amplitude=MPI_CHECK_AMPLITUDE)
    if MPI.COMM_WORLD.rank == 0:
        np.savez(path, t=res["t"], points=res["points"], u=res["u"], v=res["v"])


def hybrid_mpi(quick: bool = False, out: Path | None = None) -> dict:
    """hybrid-lamb --quick on 1 and 2 MPI ranks gives the same seismograms (relative difference < 1e-10)."""
    results = {}
    with tempfile.TemporaryDirectory() as tmp:
        for ranks in (1, 2):
            path = os.path.join(tmp, f"seis_{ranks}.npz")
            proc = mpirun(ranks, f"from hybrid.verification import lamb_seismogram_to_file as f; f({path!r})")
            if proc.returncode != 0:
                raise RuntimeError(f"mpirun -n {ranks} failed ({proc.returncode}):\n{proc.stderr[-3000:]}")
            with np.load(path) as d:
                results[ranks] = {k: d[k] for k in d.files}
    diff = {k: float(np.max(np.abs(results[1][k] - results[2][k])) / np.max(np.abs(results[1][k]))) for k in ("u", "v")}
    metrics = {"rel_diff_u": diff["u"], "rel_diff_v": diff["v"], "samples": int(results[1]["u"].shape[1]),
               "receivers": int(results[1]["u"].shape[0]),
               "same_times": bool(np.array_equal(results[1]["t"], results[2]["t"]))}
    tol, reasons = dict(MPI_TOL), dict(MPI_REASONS)
    params = {"run": "hybrid-lamb quick", **LAMB_HYBRID_QUICK, "ranks": [1, 2], "amplitude": MPI_CHECK_AMPLITUDE,
              "mca": "advanced on rank 0, interface state gathered / forces broadcast each step"}
    passed = within(metrics, tol) and metrics["same_times"]
    return _report("hybrid-mpi", params, metrics, tol, passed, reasons)


CASES["hybrid-mpi"] = hybrid_mpi
