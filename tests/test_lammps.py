"""The LAMMPS twin of the MCA bench packing (discrete.lammps): same automata, mass and contacts."""
from pathlib import Path

import numpy as np
import pytest

from discrete.bench import build_problem
from discrete.lammps import lammps_executable, run_lammps, write_input

needs_lammps = pytest.mark.skipif(lammps_executable() is None, reason="no LAMMPS executable (apt-get install lammps)")


@pytest.fixture(scope="module")
def bench_sim():
    sim = build_problem(3000)
    sim.run(3)
    return sim


def test_data_file_groups(bench_sim, tmp_path: Path):
    script = write_input(bench_sim, tmp_path, 10)
    text = (tmp_path / "packing.data").read_text()
    atoms = text.split("Atoms # sphere\n\n")[1].split("\n\nVelocities")[0]
    table = np.loadtxt(atoms.splitlines())
    a = bench_sim.aut
    assert len(table) == len(a)
    held = (a.cons[:, 0] == 1) & (a.cons[:, 1] == 1)
    assert np.sum(table[:, 1] == 2) + np.sum(table[:, 1] == 3) == np.sum(held)
    assert np.sum(table[:, 1] == 3) == np.sum(held & (np.abs(a.vpres[:, :2]).sum(axis=1) > 0))
    disc_mass = table[:, 3] * np.pi / 6.0 * table[:, 2] ** 3
    assert np.allclose(disc_mass, a.mass, rtol=1e-14)
    assert f"timestep {bench_sim.dt:.17g}" in script.read_text()


@needs_lammps
def test_lammps_sees_the_mca_contacts(bench_sim, tmp_path: Path):
    """LAMMPS's own contact detection on the written discs finds the MCA's lattice neighbours
    (every linked pair, nothing else), keeps them over the run without a neighbour-list build,
    and has the same total mass."""
    sim = bench_sim
    out = run_lammps(write_input(sim, tmp_path, 20), lammps_executable())
    assert out["atoms"] == len(sim.aut) and out["steps"] == 20
    assert out["contacts_first"] == np.sum(sim.pairs.linked == 1)
    assert out["mass"] == pytest.approx(sim.aut.mass.sum(), rel=1e-9)
    assert out["contacts_last"] == out["contacts_first"] and out["neighbour_builds"] == 0
    assert out["loop_s"] > 0.0
