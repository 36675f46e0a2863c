"""Run a 200k-automata MCA problem from a script: a hexagonal block compressed and sheared
by its top row, bonds breaking by the normal-stress criterion.

    /usr/bin/python3 demos/mca_200k_compression.py --steps 300 --out /tmp/mca200k
"""
import argparse
import time
from pathlib import Path

from discrete.bench import build_problem
from discrete.output import TimeSeries, snapshot_png

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("--automata", type=int, default=200_000)
parser.add_argument("--steps", type=int, default=300)
parser.add_argument("--out", default=None)
args = parser.parse_args()

t0 = time.perf_counter()
sim = build_problem(args.automata)
print(f"{len(sim.aut)} automata, {len(sim.pairs)} pairs, dt = {sim.dt:.3e} s "
      f"(stable {sim.dt_stable:.3e} s), set-up {time.perf_counter() - t0:.1f} s")
series = TimeSeries()
t1 = time.perf_counter()
for chunk in range(args.steps // 100 + (args.steps % 100 > 0)):
    n = min(100, args.steps - 100 * chunk)
    sim.run(n)
    e = sim.energy()
    print(f"step {sim.step_count}: kinetic {e['kinetic']:.3e} J/m, elastic {e['elastic']:.3e} J/m, "
          f"balance {e['total']:.3e} J/m, pairs {sim.pair_counts()}")
    if args.out:
        series.record(sim)
wall = time.perf_counter() - t1
print(f"{args.steps} steps in {wall:.1f} s: {args.steps * len(sim.pairs) / wall / 1e6:.1f} M pair updates/s")
if args.out:
    out = Path(args.out)
    series.save(out / "mca200k.npz")
    snapshot_png(out / "mca200k.png", sim, "stress_intensity")
