"""Lamb's problem across the FE / MCA interface (docs/METHOD.md fig. 1.11), end to end.

A vertical Ricker line load at the surface; FE continuum on the left (x < 0), movable
cellular automata on the right (x > 0), glued along the zig-zag column of automata through
the source. Writes, in ``--out``: seismograms.npz (FE and MCA receivers at mirrored
offsets), seismograms.png (both sides against the analytic solution), wavefield.png (both
domains, automata as points, interface marked), wavefield_pyvista.png (the same snapshot rendered
off-screen by PyVista, hybrid/render.py: FE cells and automata discs of radius d/2), energy.csv
(one ledger for the whole model), fields.xdmf (FE fields for ParaView), mca.xdmf + mca.h5 (automata, binary
HDF5, with their fields) and report.json (symmetry, speeds, misfits).

Run: ``python demos/lamb_hybrid.py [--per-wavelength 30] [--out results/lamb_hybrid]``
(also under ``mpirun -n 2``; the MCA runs on rank 0).
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from mpi4py import MPI

from continuum.output import FieldWriter
from continuum.verification import ROCK
from discrete.output import XDMFSeries
from hybrid import lamb, render


def pyvista_wavefield(res: dict, path: Path) -> Path | None:
    """The snapshot of ``lamb.run`` (rank 0) as an off-screen PyVista PNG: v_y of the FE cells and of
    the automata on one colour scale (a quarter of the largest |v_y|, as wavefield.png), interface
    automata marked; None (with the reason on stderr) when PyVista or a display is unavailable."""
    snap = res["snapshot"]
    vmax = 0.25 * max(np.abs(snap["v_cells"]).max(), np.abs(snap["v_automata"]).max())
    scene = render.Scene(snap["cells"], snap["v_cells"], "v_y (m/s)", snap["automata"],
                         0.5 * res["model"].mca.aut.size, {"v_y": snap["v_automata"]},
                         interface_xy=snap["interface"], time=snap["t"])
    try:
        return render.render_scene(scene, path, fe_clim=(-vmax, vmax), shared=("v_y",),
                                   title="hybrid Lamb problem: FE (x < 0) | MCA (x > 0)")
    except render.RenderUnavailable as e:
        print(f"lamb_hybrid: {path.name} not written: {e}", file=sys.stderr)
        return None


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--per-wavelength", type=int, default=30, help="automata (= FE elements) per S wavelength")
    parser.add_argument("--offsets", type=float, nargs="+", default=[2.0, 3.0, 4.0],
                        help="receiver offsets in S wavelengths (both sides)")
    parser.add_argument("--frames", type=int, default=4, help="field output frames (FE and automata XDMF)")
    parser.add_argument("--out", default="results/lamb_hybrid")
    args = parser.parse_args()
    comm = MPI.COMM_WORLD
    out = Path(args.out)
    if comm.rank == 0:
        out.mkdir(parents=True, exist_ok=True)

    setup = lamb.lamb_setup(args.per_wavelength, args.offsets, ROCK)
    writers: dict = {}

    def write_fields(model) -> None:
        if "fe" not in writers:
            writers["fe"] = FieldWriter(model.solid, out / "fields.xdmf")
            writers["mca"] = XDMFSeries(out, "mca") if model.mca is not None else None
        writers["fe"].write(model.t)
        if writers["mca"] is not None:
            writers["mca"].write(model.mca)

    n_steps_estimate = int(setup.t_end / (0.2 * setup.d / ROCK.c_s))
    res = lamb.run(args.per_wavelength, args.offsets, ROCK, snapshot_fraction=0.6, callback=write_fields,
                   callback_every=max(n_steps_estimate // args.frames, 1), progress=True)
    writers["fe"].close()
    metrics, traces = lamb.evaluate(res, ROCK)
    params = lamb.describe(res, ROCK)
    if comm.rank == 0:
        lamb.write_outputs(res, traces, out)
        if res["snapshot"]:
            pyvista_wavefield(res, out / "wavefield_pyvista.png")
        report = {"params": params, "metrics": metrics}
        (out / "report.json").write_text(json.dumps(report, indent=2, default=float) + "\n")
        keys = ("symmetry_error_uy", "antisymmetry_error_ux", "fe_c_r_rel_error", "mca_c_r_rel_error",
                "fe_misfit_max", "mca_misfit_max", "energy_drift")
        print(json.dumps({k: metrics[k] for k in keys}, indent=2))
        print(f"wrote {out}/: seismograms.npz/png, wavefield.png, wavefield_pyvista.png, energy.csv, fields.xdmf, "
              "mca.xdmf/h5, report.json")


if __name__ == "__main__":
    main()
