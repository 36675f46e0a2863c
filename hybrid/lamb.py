"""Lamb's problem across the FE / MCA interface (docs/METHOD.md fig. 1.11).

A vertical Ricker line load at the surface point (0, 0) of a half-space y < 0. The FE
continuum fills x < 0, the MCA packing (hexagonal, rows along the free surface) x > 0. The
interface is the zig-zag column of automata through the source: row r (y = -r sqrt(3)/2 d)
has its interface automaton at x = (r mod 2) d/2; each one sits on an FE node, so the FE
mesh step along the interface equals the automaton size (case b).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from mpi4py import MPI

from continuum.loads import Absorbing, PointSource, Ricker
from continuum.materials import LinearElastic
from continuum.solver import ExplicitSolid
from continuum.verification import ROCK, lamb_domain
from discrete.packing import Packing
from hybrid.coupling import CoupledModel
from hybrid.verification import mca_material
from meshes.builders import polygon, zigzag_block

ROW = math.sqrt(3.0) / 2.0


@dataclass
class LambSetup:
    """Geometry of a hybrid Lamb run; lengths in m."""

    d: float
    half_width: float
    depth: float
    n_rows: int
    f0: float
    t_end: float
    offsets: list[float]


def lamb_setup(per_wavelength: int, offsets_in_wavelengths: list[float], mat: LinearElastic = ROCK,
               d: float = 1.0) -> LambSetup:
    """Automaton size d = S wavelength / ``per_wavelength``; receivers at the given offsets (in S
    wavelengths, rounded to whole automata); block large enough for a reflection-free window."""
    lam_s = per_wavelength * d
    f0 = mat.c_s / lam_s
    offsets = [round(a * lam_s / d) * d for a in offsets_in_wavelengths]
    dom = lamb_domain(f0, offsets, mat)
    n_rows = int(math.ceil(dom["depth"] / (ROW * d))) + 1
    half_width = math.ceil(dom["half_width"] / d) * d
    return LambSetup(d, half_width, (n_rows - 1) * ROW * d, n_rows, f0, dom["t_end"], offsets)


def zigzag(setup: LambSetup) -> np.ndarray:
    """Interface automata centres, top (source) to bottom."""
    r = np.arange(setup.n_rows)
    return np.stack([(r % 2) * 0.5 * setup.d, -r * ROW * setup.d], axis=1)


def fe_mesh(setup: LambSetup, comm: MPI.Comm = MPI.COMM_WORLD, cell: str = "triangle"):
    """FE half x < zig-zag: groups ``interface`` (the zig-zag), ``top``, ``left``, ``bottom``;
    P1 triangles of size d, or (``cell="quadrilateral"``) the transfinite quadrilateral grid with
    one cell row per automaton row (meshes.builders.zigzag_block: the grid of docs/METHOD.md fig. 1.8, its lines
    blending from the straight left side to the zig-zag)."""
    zz = zigzag(setup)
    if cell == "quadrilateral":
        return zigzag_block(zz, -setup.half_width, setup.d, comm, cell="quadrilateral")
    bottom_y = zz[-1, 1]
    verts = [(-setup.half_width, bottom_y)] + [tuple(p) for p in zz[::-1]] + [(-setup.half_width, 0.0)]
    names = ["bottom"] + ["interface"] * (len(zz) - 1) + ["top", "left"]
    return polygon(verts, names, setup.d, comm)


def mca_packing(setup: LambSetup) -> Packing:
    """Hexagonal rows along the surface, from the interface column to x = half_width."""
    d = setup.d
    pts = []
    for r in range(setup.n_rows):
        x0 = (r % 2) * 0.5 * d
        xs = np.arange(x0, setup.half_width + 1e-9 * d, d)
        pts.append(np.stack([xs, np.full_like(xs, -r * ROW * d)], axis=1))
    return Packing(np.concatenate(pts), d, 0, "hex")


def build(per_wavelength: int, offsets_in_wavelengths: list[float], mat: LinearElastic = ROCK,
          amplitude: float = 1e6, substeps: int | str = 1, comm: MPI.Comm = MPI.COMM_WORLD,
          cell: str = "triangle"):
    """The coupled model, its setup, source and surface receivers (FE side at -a, MCA side at +a);
    ``cell``: the FE element (``triangle`` P1 or ``quadrilateral`` Q1, :func:`fe_mesh`)."""
    setup = lamb_setup(per_wavelength, offsets_in_wavelengths, mat)
    tm = fe_mesh(setup, comm, cell)
    source = PointSource((0.0, 0.0), (0.0, -1.0), amplitude, Ricker(setup.f0))
    solid = ExplicitSolid(tm, mat, bcs=[Absorbing("left"), Absorbing("bottom")], sources=[source])
    packing = mca_packing(setup)
    model = CoupledModel(solid, packing, [mca_material(mat)], "interface", substeps=substeps)
    points = [(-a, 0.0) for a in setup.offsets] + [(a, 0.0) for a in setup.offsets]
    model.add_receivers(points)
    return model, setup, source, points


def run(per_wavelength: int, offsets_in_wavelengths: list[float], mat: LinearElastic = ROCK,
        amplitude: float = 1e6, snapshot_fraction: float | None = None, substeps: int | str = 1,
        callback=None, callback_every: int = 0, progress: bool = False, cell: str = "triangle") -> dict:
    """Run the hybrid Lamb problem; returns the seismograms of both sides (on every rank),
    ``callback(model)`` every ``callback_every`` steps (field output)."""
    model, setup, source, points = build(per_wavelength, offsets_in_wavelengths, mat, amplitude, substeps,
                                         cell=cell)
    snap: dict = {}

    def record(m: CoupledModel) -> None:
        if snapshot_fraction is not None and not snap and m.t >= snapshot_fraction * setup.t_end:
            snap.update(snapshot(m))
        if callback is not None and callback_every and m.step_count % callback_every == 0:
            callback(m)
        bar.update(m.step_count)

    from continuum.solver import ProgressBar
    bar = ProgressBar(int(math.ceil(setup.t_end / model.dt)), enabled=progress and model.comm.rank == 0)
    model.run(setup.t_end, energy_every=20, callback=record, callback_every=1)
    bar.close()
    seis = model.seismogram()
    energy = model.energy_array()
    scale = max(np.max(np.abs(energy[:, 4])), 1e-300)
    return {**seis, "setup": setup, "source": source, "model": model, "snapshot": snap,
            "energy_drift": float(np.max(np.abs(energy[:, -1] - energy[0, -1])) / scale),
            "energy": energy, "n_fe": len(setup.offsets)}


def evaluate(res: dict, mat: LinearElastic = ROCK) -> tuple[dict, dict]:
    """Symmetry of the two sides, P / Rayleigh speeds per side (continuum.verification.lamb_picks)
    and the relative L2 misfit of each side against the analytic solution (docs/DESIGN.md 8)."""
    from continuum import analysis
    from continuum.analytic import lamb_surface_displacement, rayleigh_speed
    from continuum.verification import lamb_picks

    setup, nf, t, u = res["setup"], res["n_fe"], res["t"], res["u"]
    offsets = np.array(setup.offsets)
    fe_ux, fe_uy = -u[:nf, :, 0], u[:nf, :, 1]
    mca_ux, mca_uy = u[nf:, :, 0], u[nf:, :, 1]
    c_r = rayleigh_speed(mat.c_p, mat.c_s)
    ux_a, uz_a = lamb_surface_displacement(offsets, t, rho=mat.rho, c_p=mat.c_p, c_s=mat.c_s,
                                           amplitude=res["source"].amplitude, f0=setup.f0,
                                           t0=res["source"].wavelet.delay)
    metrics = {"symmetry_error_uy": float(np.max(np.abs(mca_uy - fe_uy)) / np.max(np.abs(fe_uy))),
               "antisymmetry_error_ux": float(np.max(np.abs(mca_ux - fe_ux)) / np.max(np.abs(fe_ux))),
               "energy_drift": res["energy_drift"], "c_p_analytic": mat.c_p, "c_r_analytic": c_r}
    for side, ux, uy in (("fe", fe_ux, fe_uy), ("mca", mca_ux, mca_uy)):
        picks = lamb_picks(t, offsets, ux, -uy, setup.f0, mat, c_r)
        metrics[f"{side}_c_p"] = picks["c_p"]
        metrics[f"{side}_c_p_rel_error"] = abs(picks["c_p"] - mat.c_p) / mat.c_p
        metrics[f"{side}_c_r"] = picks["c_r"]
        metrics[f"{side}_c_r_rel_error"] = abs(picks["c_r"] - c_r) / c_r
        mis = [max(analysis.relative_l2(ux[r], ux_a[r]), analysis.relative_l2(uy[r], -uz_a[r]))
               for r in range(len(offsets))]
        metrics[f"{side}_misfit"] = mis
        metrics[f"{side}_misfit_max"] = max(mis)
    metrics["misfit_excess_mca_over_fe"] = metrics["mca_misfit_max"] - metrics["fe_misfit_max"]
    traces = {"FE (x < 0, mirrored)": np.stack([fe_ux, fe_uy], axis=-1),
              "MCA (x > 0)": np.stack([mca_ux, mca_uy], axis=-1),
              "analytic": np.stack([ux_a, -uz_a], axis=-1)}
    return metrics, traces


def describe(res: dict, mat: LinearElastic = ROCK) -> dict:
    """Every input of a run, for the JSON report (collective: call on every rank)."""
    setup, model = res["setup"], res["model"]
    return {"material": mat.as_dict(), "automaton_size": setup.d, "fe_mesh_step": setup.d,
            "offsets": setup.offsets, "f0": setup.f0, "t_end": setup.t_end, "half_width": setup.half_width,
            "depth": setup.depth, "source": res["source"].as_dict(), "receivers": res["points"].tolist(),
            "automata": len(model.packing), "dt": model.dt, "substeps": model.substeps,
            "fe_cells": model.comm.allreduce(model.solid.n_owned_cells, MPI.SUM), "ranks": model.comm.size,
            "boundaries": "FE left/bottom absorbing; MCA right/bottom free (no reflection reaches the "
                          "receivers in the window)"}


def write_outputs(res: dict, traces: dict, out) -> None:
    """seismograms.npz (t, points, u, v: FE receivers then MCA receivers), seismograms.png,
    wavefield.png (if a snapshot was taken) and energy.csv (one ledger for both domains)."""
    from pathlib import Path
    from continuum.output import plot_seismograms

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    np.savez(out / "seismograms.npz", t=res["t"], points=res["points"], u=res["u"], v=res["v"])
    np.savetxt(out / "energy.csv", res["energy"], delimiter=",",
               header="t,kinetic,elastic,dissipated,external_work,total", comments="")
    plot_seismograms(res["t"], np.array(res["setup"].offsets), traces, out / "seismograms.png",
                     "hybrid Lamb problem: surface displacement at mirrored offsets")
    if res["snapshot"]:
        plot_wavefield(res["snapshot"], out / "wavefield.png",
                       f"v_y at t = {res['snapshot']['t']:.3f} s: FE (x < 0) | MCA (x > 0)")


def snapshot(model: CoupledModel) -> dict:
    """Vertical velocity over both domains (FE cells and automata), gathered on rank 0."""
    from continuum.output import gather_cells

    g = gather_cells(model.solid, model.solid.v.x.array[1::2])
    out = {"t": model.t}
    if model.comm.rank == 0:
        out.update(cells=g[0], v_cells=g[1], automata=model.mca.aut.x.copy(), v_automata=model.mca.aut.v[:, 1].copy(),
                   interface=model.packing.centres[model.map.automata])
    return out


def plot_wavefield(snap: dict, path, title: str) -> None:
    """FE field as filled triangles, automata as points coloured by the same quantity."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import matplotlib.tri as mtri

    pts = snap["cells"].reshape(-1, 2)
    tri = mtri.Triangulation(pts[:, 0], pts[:, 1], np.arange(len(pts)).reshape(-1, 3))
    vmax = 0.25 * max(np.abs(snap["v_cells"]).max(), np.abs(snap["v_automata"]).max())
    fig, ax = plt.subplots(figsize=(11, 5), dpi=130)
    span = np.ptp(snap["automata"][:, 0]) + np.ptp(pts[:, 0])
    size = (0.7 * 11 * 72 * float(np.min(np.diff(np.unique(np.round(snap["interface"][:, 1], 9))))) / span) ** 2 * 1.6
    ax.tripcolor(tri, snap["v_cells"].reshape(-1), shading="gouraud", cmap="seismic", vmin=-vmax, vmax=vmax)
    sc = ax.scatter(snap["automata"][:, 0], snap["automata"][:, 1], c=snap["v_automata"], s=size, cmap="seismic",
                    vmin=-vmax, vmax=vmax, linewidths=0)
    ax.plot(snap["interface"][:, 0], snap["interface"][:, 1], "k-", lw=0.6, label="interface")
    ax.set_aspect("equal")
    ax.set_title(title)
    ax.set_xlabel("x [m]  (FE | MCA)")
    ax.set_ylabel("y [m]")
    ax.legend(loc="lower left", fontsize=8)
    fig.colorbar(sc, ax=ax, label="v_y [m/s]", shrink=0.8)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
