"""Friction of rough surfaces (issue 10): two rough bodies, each a breakable MCA layer on an FE
block, periodic, sliding under pressure (hybrid.rough_sliding's model), end to end.

Writes, in ``--out`` (hybrid/friction_study.py lists every file): interface.csv, contact.csv and
wear.csv streamed while the run goes on (+ .npz at the end), breaks.npz, receivers.npz,
profiles.npz, fields.xdmf (FE, ParaView), mca.xdmf + mca.h5 (automata, binary, with body and state),
PNG plots (mu, contact area, wear, acoustic emission, spectrogram, contact spots, profiles,
wavefield) and summary.json (mu, wear rate, Archard K, AE peak frequency, power-law exponent,
timings). A progress line on stderr (rank 0, when it is a terminal, or ``--progress``). Ctrl-C
stops the run, writes what was computed (summary.json says ``interrupted``) and exits with 130.

Run: ``python demos/rough_friction.py [--size tiny|quick|full] [--out results/rough_friction]
[--pressure 20e6] [--velocity 50] [--mca-parallel rank0|distributed]`` (also under ``mpirun -n 2``;
the MCA runs on rank 0, with ``--mca-parallel distributed`` over all ranks).
"""
from __future__ import annotations

import argparse
import sys
import time

from hybrid import friction_study
from hybrid.rough_sliding import SIZES


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", choices=sorted(SIZES), default="quick")
    parser.add_argument("--out", default="results/rough_friction")
    parser.add_argument("--pressure", type=float, default=20e6, help="Pa on the slider's top")
    parser.add_argument("--velocity", type=float, default=None, help="drive speed (m/s; default the size's)")
    parser.add_argument("--frames", type=int, default=4, help="XDMF + VTU frames")
    parser.add_argument("--progress", action="store_true", help="progress line even when stderr is not a TTY")
    parser.add_argument("--mca-parallel", choices=friction_study.MCA_PARALLEL, default="rank0",
                        help="under mpirun: the MCA serial on rank 0 (rank0) or over all ranks (distributed)")
    args = parser.parse_args(argv)
    from mpi4py import MPI
    t0 = time.perf_counter()
    try:
        summary = friction_study.study(args.size, args.out, pressure=args.pressure, velocity=args.velocity,
                                       frames=args.frames, force_progress=args.progress,
                                       mca_parallel=args.mca_parallel)
    except KeyboardInterrupt:
        if MPI.COMM_WORLD.rank == 0:
            print("interrupted while building the model or writing the outputs: the files hold what was "
                  "written", file=sys.stderr)
        return 130
    if MPI.COMM_WORLD.rank == 0:
        keys = ("mu_mean", "mu_std", "mu_interface_mean", "real_contact_fraction_mean", "wear_rate", "archard_K",
                "bond_breaks", "power_law_alpha", "ae_peak_frequency_max")
        for k in keys:
            print(f"{k:28s} {summary[k]}")
        print(f"wall time {time.perf_counter() - t0:.1f} s; wrote {args.out}/")
        if summary["interrupted"]:
            print(f"interrupted at t = {summary['slide_end']:.4e} s: the files hold what was computed",
                  file=sys.stderr)
            return 130
    return 0


if __name__ == "__main__":
    sys.exit(main())
