"""Lamb's problem on a pure FE half-space: a vertical Ricker line load on the free surface.

Run: ``python demos/lamb_continuum.py [--per-wavelength 25] [--out results/lamb_continuum]``
(or under ``mpirun -n 2``). Writes the seismograms (.npz + PNG against the analytic
solution), a wave-field snapshot (PNG), the energy ledger (CSV + PNG), the fields (XDMF for
ParaView) and a JSON summary.
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
from mpi4py import MPI

from continuum import analysis
from continuum.analytic import lamb_surface_displacement, rayleigh_speed
from continuum.loads import Absorbing, PointSource, Ricker
from continuum.materials import LinearElastic
from continuum.output import FieldWriter, gather_cells, plot_energy, plot_field, plot_seismograms
from continuum.solver import ExplicitSolid
from continuum.verification import lamb_domain
from meshes.builders import half_space


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--per-wavelength", type=int, default=25, help="elements per S wavelength at f0")
    parser.add_argument("--out", default="results/lamb_continuum")
    args = parser.parse_args()
    comm = MPI.COMM_WORLD
    out = Path(args.out)
    if comm.rank == 0:
        out.mkdir(parents=True, exist_ok=True)

    material = LinearElastic.from_wave_speeds(c_p=np.sqrt(3.0) * 1000.0, c_s=1000.0, rho=2000.0)
    f0, amplitude = 10.0, 1e6
    offsets = [200.0, 300.0, 400.0, 500.0, 600.0]
    domain = lamb_domain(f0, offsets, material)
    h = material.c_s / f0 / args.per_wavelength

    mesh = half_space(2 * domain["half_width"], domain["depth"], h, comm)
    source = PointSource(point=(0.0, 0.0), direction=(0.0, -1.0), amplitude=amplitude, wavelet=Ricker(f0))
    solver = ExplicitSolid(mesh, material, sources=[source],
                           bcs=[Absorbing("left"), Absorbing("right"), Absorbing("bottom")])
    solver.add_receivers([(a, 0.0) for a in offsets])
    n_cells = comm.allreduce(solver.n_owned_cells)
    if comm.rank == 0:
        print(f"{n_cells} cells, mesh h = {h:.2f} m, dt = {solver.dt:.3e} s "
              f"(stable {solver.dt_stable:.3e} s), window {domain['t_end']:.3f} s")

    fields = FieldWriter(solver, out / "fields.xdmf")
    snapshot_time = 0.6 * domain["t_end"]
    snapshot = {}

    def every_output(s: ExplicitSolid) -> None:
        fields.write()
        if not snapshot and s.t >= snapshot_time:
            snapshot["t"] = s.t
            snapshot["cells"] = gather_cells(s, s.v.x.array[1::2])

    n_out = max(int(domain["t_end"] / solver.dt) // 20, 1)
    solver.run(domain["t_end"], energy_every=10, callback=every_output, callback_every=n_out, progress=True)
    fields.close()
    seis = solver.seismogram()

    if comm.rank == 0:
        np.savez(out / "seismograms.npz", **seis)
        solver.ledger.save_csv(out / "energy.csv")
        plot_energy(solver.ledger, out / "energy.png", "Lamb's problem: energy ledger")
        ux, uz = lamb_surface_displacement(np.array(offsets), seis["t"], rho=material.rho, c_p=material.c_p,
                                           c_s=material.c_s, amplitude=amplitude, f0=f0, t0=source.wavelet.delay)
        reference = np.stack([ux, -uz], axis=-1)
        plot_seismograms(seis["t"], np.array(offsets), {"FE": seis["u"], "analytic": reference},
                         out / "seismograms.png", f"Lamb's problem, {args.per_wavelength} elements per S wavelength")
        cells, values = snapshot["cells"]
        plot_field(cells, values, out / "wavefield.png", f"v_y at t = {snapshot['t']:.3f} s", "v_y [m/s]",
                   clip=0.25 * np.abs(values).max())
        misfit = {f"{a:g}": [analysis.relative_l2(seis["u"][r, :, c], reference[r, :, c]) for c in (0, 1)]
                  for r, a in enumerate(offsets)}
        summary = {"h": h, "dt": solver.dt, "c_R": rayleigh_speed(material.c_p, material.c_s),
                   "energy_drift": solver.ledger.relative_drift(), "misfit_ux_uy": misfit}
        (out / "summary.json").write_text(json.dumps(summary, indent=2))
        print(json.dumps(summary, indent=2))
        print(f"wrote {out}/: seismograms.npz/png, wavefield.png, energy.csv/png, fields.xdmf, summary.json")


if __name__ == "__main__":
    main()
