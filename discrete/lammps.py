"""The single-core MCA against LAMMPS ``gran/hooke/history`` on the same packing
(``python -m hybrid bench --only lammps``; needs ``lmp`` on PATH, ``apt-get install lammps``).

The bench packing of :mod:`discrete.bench` (hexagonal block, about 200k automata of size d,
bottom row fixed, top row driven at (2, -2) m/s, random initial velocities) is written as a
LAMMPS data file of discs of diameter ``(1 + overlap) d`` so that every lattice neighbour is a
granular contact, the same contact count as the MCA's pair list. LAMMPS runs 2D, SI units,
Hooke normal and tangential springs with history, viscous normal damping, Coulomb friction,
``fix nve/sphere``, the MCA's time step and Verlet skin, one MPI rank and one OpenMP thread.
A pair update is one contact processed in one step: ``contacts x steps / loop time`` for LAMMPS,
``pairs x steps / wall time`` for the MCA, both timed in the same bench run.
"""
from __future__ import annotations

import math
import os
import re
import shutil
import statistics
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np

from . import threads
from .bench import build_problem
from .simulation import Simulation

OVERLAP = 0.05
"""Disc diameter of the LAMMPS run above the lattice spacing, as a fraction of d."""

LOOP_LINE = re.compile(r"Loop time of ([0-9.eE+-]+) on (\d+) procs for (\d+) steps with (\d+) atoms")


def lammps_executable() -> str | None:
    """``$LAMMPS_EXECUTABLE`` or the first of ``lmp``, ``lmp_serial``, ``lmp_mpi`` on PATH."""
    named = os.environ.get("LAMMPS_EXECUTABLE")
    if named:
        return shutil.which(named)
    for name in ("lmp", "lmp_serial", "lmp_mpi"):
        found = shutil.which(name)
        if found:
            return found
    return None


def write_data(sim: Simulation, path: Path, overlap: float = OVERLAP) -> dict:
    """LAMMPS ``atom_style sphere`` data file of the automata of ``sim``: type 1 free, 2 fixed
    (both velocity components held at zero), 3 driven (prescribed velocity); positions, the
    current velocities and per-disc densities that give every disc the automaton's mass.
    Returns the group counts and the total mass."""
    a = sim.aut
    n = len(a)
    d = float(a.size.max())
    held = a.cons[:, 0].astype(bool) & a.cons[:, 1].astype(bool)
    driven = held & (np.abs(a.vpres[:, :2]).sum(axis=1) > 0)
    kind = np.where(driven, 3, np.where(held, 2, 1))
    lo = a.x.min(axis=0) - 10 * d
    hi = a.x.max(axis=0) + 10 * d
    density = a.mass / (math.pi / 6.0 * (a.size * (1.0 + overlap)) ** 3)
    with open(path, "w") as out:
        out.write("MCA bench packing\n\n")
        out.write(f"{n} atoms\n3 atom types\n\n")
        out.write(f"{lo[0]:.17g} {hi[0]:.17g} xlo xhi\n{lo[1]:.17g} {hi[1]:.17g} ylo yhi\n"
                  f"{-0.5 * d:.17g} {0.5 * d:.17g} zlo zhi\n\n")
        out.write("Atoms # sphere\n\n")
        ids = np.arange(1, n + 1)
        table = np.column_stack([ids, kind, a.size * (1.0 + overlap), density, a.x[:, 0], a.x[:, 1],
                                 np.zeros(n)])
        np.savetxt(out, table, fmt=["%d", "%d", "%.17g", "%.17g", "%.17g", "%.17g", "%.1f"])
        out.write("\nVelocities\n\n")
        vel = np.where(held[:, None], a.vpres[:, :2], a.v)
        table = np.column_stack([ids, vel[:, 0], vel[:, 1], np.zeros(n), np.zeros(n), np.zeros(n), a.omg])
        np.savetxt(out, table, fmt=["%d"] + ["%.17g"] * 6)
    return {"atoms": n, "fixed": int(np.sum(kind == 2)), "driven": int(np.sum(kind == 3)), "mass": float(a.mass.sum())}


def write_input(sim: Simulation, directory: Path, steps: int, overlap: float = OVERLAP) -> Path:
    """Data file and input script of the LAMMPS twin of ``sim`` in ``directory``; returns the script.

    Stiffness: kn soft, omega dt = 0.002 for the two-disc frequency (omega^2 = 2 kn / m), so that
    the discs, which overlap by ``overlap d`` to make every lattice neighbour a contact, spread
    by less than the skin over the timed run (the cost per contact does not depend on kn);
    kt = 2 kn / 7; normal damping 1 % of omega; friction 0.3; skin ``sim.skin_abs``; neighbour
    list checked every step."""
    directory.mkdir(parents=True, exist_ok=True)
    info = write_data(sim, directory / "packing.data", overlap)
    mass = float(np.mean(sim.aut.mass))
    omega = 0.002 / sim.dt
    kn = 0.5 * mass * omega ** 2
    script = directory / "in.mca"
    script.write_text(f"""units si
dimension 2
boundary f f p
atom_style sphere
atom_modify map array
comm_modify vel yes
newton off
read_data packing.data
group free type 1
group fixed type 2
group driven type 3
pair_style gran/hooke/history {kn:.17g} {2.0 * kn / 7.0:.17g} {0.01 * omega:.17g} NULL 0.3 1
pair_coeff * *
neighbor {sim.skin_abs:.17g} bin
neigh_modify delay 0 every 1 check yes
timestep {sim.dt:.17g}
fix integrate free nve/sphere
fix drive driven move linear 2.0 -2.0 0.0
fix plane all enforce2d
compute contacts all contact/atom
compute total all reduce sum c_contacts
variable total_mass equal mass(all)
thermo_style custom step atoms c_total v_total_mass
thermo {steps}
thermo_modify format float %.15g
run {steps}
""")
    return script


def run_lammps(script: Path, executable: str) -> dict:
    """Run LAMMPS on one rank and one thread; returns its loop time, the part of it spent in
    neighbour-list builds, steps and the contact count (half the summed per-atom contact counts)
    at the first and last step."""
    env = dict(os.environ, OMP_NUM_THREADS="1")
    done = subprocess.run([executable, "-in", script.name, "-log", "log.lammps", "-screen", "none"],
                          cwd=script.parent, env=env, capture_output=True, text=True)
    log = (script.parent / "log.lammps").read_text() if (script.parent / "log.lammps").exists() else ""
    if done.returncode != 0:
        tail = "\n".join((log or done.stderr or done.stdout).splitlines()[-15:])
        raise RuntimeError(f"LAMMPS ({executable}) failed with exit code {done.returncode}:\n{tail}")
    found = LOOP_LINE.search(log)
    if found is None:
        raise RuntimeError(f"LAMMPS log {script.parent / 'log.lammps'} has no 'Loop time' line")
    neigh = re.search(r"^Neigh\s*\|\s*[0-9.eE+-]+\s*\|\s*([0-9.eE+-]+)", log, re.M)
    builds = re.search(r"Neighbor list builds = (\d+)", log)
    rows = re.findall(r"^\s+(\d+)\s+(\d+)\s+([0-9.eE+-]+)\s+([0-9.eE+-]+)\s*$", log, re.M)
    contacts = [0.5 * float(r[2]) for r in rows]
    return {"loop_s": float(found.group(1)), "neighbour_s": float(neigh.group(1)) if neigh else 0.0,
            "neighbour_builds": int(builds.group(1)) if builds else -1, "steps": int(found.group(3)), "atoms": int(found.group(4)),
            "contacts_first": contacts[0] if contacts else math.nan,
            "contacts_last": contacts[-1] if contacts else math.nan,
            "mass": float(rows[0][3]) if rows else math.nan}


def mca_rate(sim: Simulation, steps: int) -> tuple[float, float]:
    """(pair updates per second, mean pairs per step) of ``steps`` MCA steps of ``sim`` on one
    thread (the comparison is single-core: LAMMPS runs one rank, one thread)."""
    before = threads.get_threads()
    threads.set_threads(1)
    try:
        count = 0
        t0 = time.perf_counter()
        for _ in range(steps):
            count += len(sim.pairs)
            sim.step()
        return count / (time.perf_counter() - t0), count / steps
    finally:
        threads.set_threads(before)


def bench(quick: bool = False, repeats: int = 3) -> dict:
    """MCA and LAMMPS pair-update rates on the same packing, ``repeats`` interleaved rounds;
    the ratio is taken per round (median and range). Both rates leave out the contact-list
    rebuilds (the MCA's step timing has none at this size and step count; LAMMPS's ``Neigh``
    time is subtracted from its loop time and its share reported)."""
    executable = lammps_executable()
    if executable is None:
        return {"lammps": {"skipped": "no LAMMPS executable (lmp) on PATH; apt-get install lammps"}}
    n_target, steps = (20_000, 50) if quick else (200_000, 100)
    sim = build_problem(n_target)
    sim.run(3)
    rounds = []
    with tempfile.TemporaryDirectory(prefix="hybrid-lammps-") as tmp:
        script = write_input(sim, Path(tmp), 2 * steps)
        for _ in range(repeats):
            lmp = run_lammps(script, executable)
            contacts = 0.5 * (lmp["contacts_first"] + lmp["contacts_last"])
            lmp_rate = contacts * lmp["steps"] / (lmp["loop_s"] - lmp["neighbour_s"])
            rebuilds = sim.rebuilds
            rate, pairs = mca_rate(sim, steps)
            rounds.append((rate, lmp_rate, rate / lmp_rate, contacts, pairs, lmp["neighbour_builds"],
                           lmp["neighbour_s"] / lmp["loop_s"], sim.rebuilds - rebuilds))
    col = lambda c: [r[c] for r in rounds]
    med = lambda c: statistics.median(col(c))
    span = lambda c: [min(col(c)), max(col(c))]
    return {"lammps_executable": executable, "lammps_automata": len(sim.aut),
            "lammps_contacts": med(3), "lammps_mca_pairs": med(4),
            "lammps_mpair_updates_per_s": med(1) / 1e6, "lammps_mpair_updates_per_s_range": [v / 1e6 for v in span(1)],
            "lammps_mca_mpair_updates_per_s": med(0) / 1e6,
            "lammps_mca_mpair_updates_per_s_range": [v / 1e6 for v in span(0)],
            "lammps_ratio_mca_over_lammps": med(2), "lammps_ratio_range": span(2), "lammps_repeats": repeats,
            "lammps_target_ratio": 1.5, "lammps_neighbour_builds": med(5), "lammps_neighbour_share": med(6),
            "lammps_mca_rebuilds": med(7)}
