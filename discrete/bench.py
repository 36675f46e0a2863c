"""Performance of the full MCA model on >= 200k automata (``python -m hybrid bench --only mca``).

Full model: many-body normal term, shear with rotation, pair damping, a break criterion
evaluated on every linked pair, unlinked contacts with friction, the Verlet / cell-list contact
search, leapfrog. A pair update is one pair processed in one step. The ``mca_*`` figures are
single-thread (comparable with earlier runs and with single-core LAMMPS); ``thread_scaling``
times the same model at 1 and 2 threads (THEORY.md T-threads), interleaved repetitions;
``rebuild`` splits a contact rebuild and gives it in step-equivalents, with ``merge_pairs`` against
the former union1d merge (issue 11).
"""
from __future__ import annotations

import math
import os
import statistics
import time

import numba
import numpy as np

from . import forces as K
from . import packing as P
from . import threads as mca_threads
from .contacts import candidate_pairs, cell_grid
from .friction import assign_interface_laws
from .materials import Material
from .simulation import Simulation
from .state import PAIR_CONSTANTS, PAIR_STATE, Pairs, adjacency, merge_pairs, new_pairs, pair_constants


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


def _timed_steps(sim: Simulation, steps: int) -> tuple[float, float, int]:
    pair_count = 0
    t0 = time.perf_counter()
    c0 = time.process_time()
    for _ in range(steps):
        pair_count += len(sim.pairs)
        sim.step()
    return time.perf_counter() - t0, time.process_time() - c0, pair_count


@numba.njit(nogil=True, cache=True)
def _control_chunks(b0: int, b1: int, n: int, part: np.ndarray) -> None:
    for b in range(b0, b1):
        acc = 0.0
        for i in range(n):
            acc += math.sin(1e-3 * i + b)
        part[b] = acc


def _control_work(n: int) -> float:
    """Compute-bound, perfectly parallel control loop on the MCA threads (64 chunks shared out
    like the kernels' blocks; no memory traffic, no reductions across threads): its speed-up is
    what the machine offers the threads at the time of the test."""
    part = np.zeros(64)
    mca_threads.run([(_control_chunks, (b0, b1, n, part)) for b0, b1 in mca_threads.split(64, mca_threads.get_threads())])
    return float(part.sum())


def thread_scaling(sim: Simulation, steps: int = 20, repeats: int = 3, threads=(1, 2)) -> dict:
    """Step time of ``sim`` at each thread count: ``repeats`` rounds, each timing ``steps`` steps
    at every count in turn (interleaved, so that a noisy machine affects all counts alike);
    median and range of the step time, pair updates/s at the median, speed-up
    t(1 thread) / t(n threads) of the medians, the range of the per-round ratios and the ratio of
    the fastest rounds (the least disturbed on a shared machine); the median
    time per step of each part of the step (``Simulation.timing``: what scales and what does
    not); also the process CPU time per step (all threads: on a machine shared with other jobs
    the wall-time speed-up is bounded by the cores the threads actually get, ``load_average``
    at the start). Each round also times ``_control_work`` at every count:
    ``control_speedup_*`` is the speed-up the machine offered then,
    ``speedup_*_over_control`` the kernels' share of it. Restores the thread count."""
    counts = [n for n in threads if n >= 1]
    before = mca_threads.get_threads()
    step_s: dict = {n: [] for n in counts}
    cpu_s: dict = {n: [] for n in counts}
    rate: dict = {n: [] for n in counts}
    control: dict = {n: [] for n in counts}
    split: dict = {n: [] for n in counts}
    _control_work(10)
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    try:
        for _ in range(repeats):
            for n in counts:
                mca_threads.set_threads(n)
                for key in sim.timing:
                    sim.timing[key] = 0.0
                wall, cpu, pairs = _timed_steps(sim, steps)
                split[n].append({k: v / steps for k, v in sim.timing.items()})
                step_s[n].append(wall / steps)
                cpu_s[n].append(cpu / steps)
                t0 = time.perf_counter()
                _control_work(100_000)
                control[n].append(time.perf_counter() - t0)
                rate[n].append(pairs / wall / 1e6)
    finally:
        mca_threads.set_threads(before)
    out = {"threads": counts, "repeats": repeats, "steps_per_repeat": steps, "n_automata": len(sim.aut),
           "n_pairs": len(sim.pairs), "scheme": "nogil kernels on a ThreadPoolExecutor (THEORY.md T-threads)",
           "step_s_median": {str(n): statistics.median(step_s[n]) for n in counts},
           "step_s_range": {str(n): [min(step_s[n]), max(step_s[n])] for n in counts},
           "step_s_all": {str(n): step_s[n] for n in counts},
           "split_s_median": {str(n): {k: statistics.median([r[k] for r in split[n]]) for k in split[n][0]}
                              for n in counts},
           "cpu_s_per_step_median": {str(n): statistics.median(cpu_s[n]) for n in counts},
           "mpair_updates_per_s_median": {str(n): statistics.median(rate[n]) for n in counts},
           "control_s_median": {str(n): statistics.median(control[n]) for n in counts},
           "load_average": load, "cores": os.cpu_count(),
           "target_speedup_2_threads": 1.8}
    base = 1 if 1 in counts else None
    for n in counts:
        if base is None or n == base:
            continue
        ratios = [a / b for a, b in zip(step_s[base], step_s[n])]
        out[f"speedup_{n}_threads_median"] = statistics.median(step_s[base]) / statistics.median(step_s[n])
        out[f"speedup_{n}_threads_range"] = [min(ratios), max(ratios)]
        out[f"speedup_{n}_threads_of_minima"] = min(step_s[base]) / min(step_s[n])
        ctrl = [a / b for a, b in zip(control[base], control[n])]
        out[f"control_speedup_{n}_threads_median"] = statistics.median(ctrl)
        out[f"control_speedup_{n}_threads_range"] = [min(ctrl), max(ctrl)]
        out[f"speedup_{n}_threads_over_control"] = out[f"speedup_{n}_threads_median"] / statistics.median(ctrl)
    return out


def merge_pairs_union1d(old: Pairs, pi, pj, x, d, mat, table, width_factor, period_x, n_aut, x_ref=None) -> Pairs:
    """``state.merge_pairs`` before issue 11 (a global sort of the union of the keys, constants of
    every pair recomputed, a masked copy of every array): the reference of ``rebuild`` and of
    tests/test_rebuild.py (same result bit for bit)."""
    keep = old.linked == 1
    key_new = pi.astype(np.int64) * n_aut + pj
    key_old = old.pi.astype(np.int64) * n_aut + old.pj
    keys = np.union1d(key_new, key_old[keep])
    pos = np.searchsorted(key_old, keys)
    pos_c = np.minimum(pos, max(len(key_old) - 1, 0))
    found = (len(key_old) > 0) & (key_old[pos_c] == keys) if len(key_old) else np.zeros(len(keys), bool)
    npi = (keys // n_aut).astype(np.int32)
    npj = (keys % n_aut).astype(np.int32)
    const = pair_constants(npi, npj, x, d, mat, table, width_factor, period_x, x_ref=x_ref)
    out = new_pairs(npi, npj, const, np.zeros(len(keys), np.int8))
    src = pos_c[found]
    for name in PAIR_CONSTANTS + PAIR_STATE:
        getattr(out, name)[found] = getattr(old, name)[src]
    return out


def rebuild_cost(sim: Simulation, steps: int = 20, repeats: int = 5) -> dict:
    """Contact rebuild of ``sim`` (``Simulation.rebuild_contacts``) in seconds and in
    step-equivalents (over the median step time of ``steps`` steps), and its parts on the same
    inputs: ``candidate_pairs`` (of it the sparse ``cell_grid``), ``merge_pairs`` and the former
    ``merge_pairs_union1d``, ``assign_interface_laws``, ``adjacency``, ``pair_schedule``; the
    fastest of ``repeats`` interleaved rounds (each round times every part once: a noisy machine
    affects all parts alike), at unchanged positions (a rebuild then returns the same pair list).
    ``rebuild_union1d``: the rebuild with the former merge substituted (rebuild - merge + union1d
    merge); ``grid_cells`` the occupied cells stored, ``grid_box_cells`` those of the bounding box."""
    step = []
    for _ in range(steps):
        t0 = time.perf_counter()
        sim.step()
        step.append(time.perf_counter() - t0)
    step_s = statistics.median(step)
    a, p = sim.aut, sim.pairs
    pi, pj = candidate_pairs(a.x, a.size, sim.skin_abs, sim.period_x)
    args = (p, pi, pj, a.x, a.size, a.material, sim.table, sim.width_factor, sim.period_x, len(a))
    merged = merge_pairs(*args)
    n_new = int(len(merged) - np.count_nonzero(np.isin(merged.pi.astype(np.int64) * len(a) + merged.pj,
                                                        p.pi.astype(np.int64) * len(a) + p.pj)))
    parts = {
        "candidate_pairs": lambda: candidate_pairs(a.x, a.size, sim.skin_abs, sim.period_x),
        "cell_grid": lambda: cell_grid(a.x, a.size, sim.skin_abs, sim.period_x),
        "merge_pairs": lambda: merge_pairs(*args),
        "merge_pairs_union1d": lambda: merge_pairs_union1d(*args),
        "adjacency": lambda: adjacency(merged.pi, merged.pj, len(a)),
        "pair_schedule": lambda: K.pair_schedule(merged.pi, merged.pj, len(a)),
    }
    parts["assign_interface_laws"] = lambda: assign_interface_laws(sim)
    parts["rebuild_contacts"] = sim.rebuild_contacts
    split = {name: math.inf for name in parts}
    for _ in range(repeats):
        for name, fn in parts.items():
            t0 = time.perf_counter()
            fn()
            split[name] = min(split[name], time.perf_counter() - t0)
    rebuild_s = split.pop("rebuild_contacts")
    before_s = rebuild_s - split["merge_pairs"] + split["merge_pairs_union1d"]
    g = cell_grid(a.x, a.size, sim.skin_abs, sim.period_x)
    return {"n_automata": len(a), "n_pairs": len(merged), "n_new_pairs": n_new, "step_s_median": step_s,
            "rebuild_s": rebuild_s, "rebuild_step_equivalents": rebuild_s / step_s,
            "rebuild_union1d_s": before_s, "rebuild_union1d_step_equivalents": before_s / step_s,
            "merge_speedup": split["merge_pairs_union1d"] / split["merge_pairs"],
            "split_s": split, "grid_cells": g.n_cells, "grid_box_cells": g.ncx * g.ncy}


def run(quick: bool = False, threads: int = 1) -> dict:
    """The ``mca_*`` figures at ``threads`` threads (1: single core, the default) and
    ``thread_scaling`` (1 and 2 threads, 3 interleaved repetitions) on the same model."""
    if isinstance(threads, bool) or not isinstance(threads, int) or threads < 1:
        raise ValueError(f"threads = {threads!r} must be a positive integer")
    n_target = 20_000 if quick else 200_000
    steps = 20 if quick else 100
    before = mca_threads.get_threads()
    mca_threads.set_threads(threads)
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
    out = {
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
        "mca_threads": threads,
    }
    out["rebuild"] = {str(len(sim.aut)): rebuild_cost(sim)}
    small = build_problem(5_000 if quick else 50_000)
    small.run(3)
    out["rebuild"][str(len(small.aut))] = rebuild_cost(small)
    mca_threads.set_threads(before)
    out["thread_scaling"] = thread_scaling(sim, steps=10 if quick else 20)
    return out
