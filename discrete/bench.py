"""Performance of the full MCA model on >= 200k automata, single core (``python -m hybrid bench --only mca``).

Full model: many-body normal term, shear with rotation, pair damping, a break criterion
evaluated on every linked pair, unlinked contacts with friction, the Verlet / cell-list contact
search, leapfrog. A pair update is one pair processed in one step.
"""
from __future__ import annotations

import math
import time

import numpy as np

from . import packing as P
from .materials import Material
from .simulation import Simulation


def build_problem(n_target: int = 200_000, d: float = 1e-3) -> Simulation:
    """Hexagonal block of about ``n_target`` automata, compressed from the top by a moving
    rigid row, bottom fixed; bonds break by the normal-stress criterion."""
    mat = Material(name="bench", density=7800.0, young=200e9, poisson=0.3, friction=0.3,
                   damping_normal=(0.01 * 7800 * 5500, 0.0), damping_shear=(0.01 * 7800 * 3200, 0.0),
                   break_criterion="normal-stress", break_threshold=400e6)
    nx = int(math.sqrt(n_target / (0.5 * math.sqrt(3.0)))) + 1
    ny = int(math.ceil(n_target / nx))
    pk = P.box(nx * d, ny * 0.5 * math.sqrt(3.0) * d + d, d, jitter=0.01)
    sim = Simulation(pk, [mat], skin=0.1)
    y = pk.centres[:, 1]
    sim.fix(np.flatnonzero(y < y.min() + 0.25 * d))
    sim.prescribe_velocity(np.flatnonzero(y > y.max() - 0.25 * d), vx=2.0, vy=-2.0)
    rng = np.random.default_rng(1)
    sim.aut.v[:] = rng.normal(0.0, 0.5, sim.aut.v.shape)
    return sim


def run(quick: bool = False) -> dict:
    n_target = 20_000 if quick else 200_000
    steps = 20 if quick else 100
    t0 = time.perf_counter()
    sim = build_problem(n_target)
    sim.run(3)
    t_setup = time.perf_counter() - t0
    for key in sim.timing:
        sim.timing[key] = 0.0
    rebuilds0 = sim.rebuilds
    pair_count = 0
    t1 = time.perf_counter()
    for _ in range(steps):
        pair_count += len(sim.pairs)
        sim.step()
    wall = time.perf_counter() - t1
    t2 = time.perf_counter()
    n_rebuild = 3
    for _ in range(n_rebuild):
        sim.rebuild_contacts()
    rebuild_s = (time.perf_counter() - t2) / n_rebuild
    step_every = wall / steps + rebuild_s
    return {
        "mca_mpair_updates_per_s": pair_count / wall / 1e6,
        "mca_n_automata": len(sim.aut),
        "mca_n_pairs": len(sim.pairs),
        "mca_n_linked": int(np.sum(sim.pairs.linked == 1)),
        "mca_steps": steps,
        "mca_step_s": wall / steps,
        "mca_split_s": {k: v / steps for k, v in sim.timing.items()},
        "mca_contact_rebuilds": sim.rebuilds - rebuilds0,
        "mca_cell_list_rebuild_s": rebuild_s,
        "mca_mpair_updates_per_s_rebuild_every_step": len(sim.pairs) / step_every / 1e6,
        "mca_setup_and_compile_s": t_setup,
        "mca_dt_s": sim.dt,
        "mca_threads": 1,
    }
