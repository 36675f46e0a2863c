"""Notched plate in tension: crack from the notch tip; writes VTK (ParaView) and PNG frames.

    /usr/bin/python3 demos/mca_notched_plate.py --out /tmp/mca_notch
"""
import argparse
import math
from pathlib import Path

import numpy as np

from discrete import packing as P
from discrete.materials import Material
from discrete.output import XDMFSeries, snapshot_png
from discrete.simulation import Simulation

parser = argparse.ArgumentParser()
parser.add_argument("--out", default="mca_notch_out")
parser.add_argument("--n", type=int, default=50)
args = parser.parse_args()
d = 1e-3
mat = Material(density=7800.0, young=200e9, poisson=0.25, break_criterion="normal-stress",
               break_threshold=100e6, damping_normal=(0.02 * 7800 * 5500, 0.0))
pk = P.box(args.n * d, args.n * 0.5 * math.sqrt(3) * d, d)
x, y = pk.centres[:, 0], pk.centres[:, 1]
ymid = 0.5 * (y.min() + y.max())
pk = pk.select(~((x < x.min() + 0.25 * np.ptp(x)) & (np.abs(y - ymid) < 0.45 * d)))
sim = Simulation(pk, [mat], mass_damping=0.3 * math.pi * mat.c_s / np.ptp(y))
bottom = sim.select(lambda X, Y: Y < Y.min() + 0.25 * d)
top = sim.select(lambda X, Y: Y > Y.max() - 0.25 * d)
sim.prescribe_velocity(bottom, vx=0.0, vy=0.0)
sim.prescribe_velocity(top, vx=0.0, vy=0.3)
vtk = XDMFSeries(Path(args.out), "notched")
while sim.pair_counts()["broken"] < 0.6 * args.n and sim.step_count < 40000:
    sim.run(500)
    vtk.write(sim)
    print(sim.step_count, sim.pair_counts())
snapshot_png(Path(args.out) / "notched.png", sim, "broken_pairs")
