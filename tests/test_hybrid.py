"""Coupling layer: counted-once checks, bad input, quick physics cases."""
import math
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("dolfinx")

from continuum.loads import Fixed
from continuum.solver import ExplicitSolid, UnstableTimeStepError
from continuum.verification import ROCK
from discrete.packing import Packing, lattice_points
from hybrid import verification as hv
from hybrid.coupling import CoupledModel, CouplingError
from meshes.builders import rectangle

D = 1.0


def _column(width=6.0, height=10.0, k=1, packing_shift=(0.0, 0.0), mca_bottom=0.0, periodic=True, **kw):
    h = k * D
    tm = rectangle(width, height, h, origin=(0.0, -height), names={"top": "interface"}, structured=True)
    solid = ExplicitSolid(tm, ROCK, bcs=[Fixed("bottom")])
    pts = lattice_points("hex", D, 0.0, width - (0.5 * D if periodic else 0.0), mca_bottom, height)
    pts = pts + np.asarray(packing_shift)
    packing = Packing(pts, D, 0, "hex", period_x=width if periodic else 0.0)
    return solid, packing, CoupledModel(solid, packing, [hv.mca_material(ROCK)], "interface", **kw)


@pytest.mark.parametrize("k", [1, 2])
def test_mass_is_counted_once(k):
    """FE nodes (with the node-automata share) + free automata = rho x the two regions' area."""
    width, height = 6.0 * k, 10.0
    solid, packing, model = _column(width=width, height=height, k=k)
    fe_mass = solid.comm.allreduce(solid.mass[: 2 * solid.n_owned_nodes : 2].sum())
    a = model.mca.aut
    free = np.setdiff1d(np.arange(len(a)), model.map.automata)
    top = packing.centres[:, 1].max()
    expected = ROCK.rho * width * (height + top)
    assert fe_mass + a.mass[free].sum() == pytest.approx(expected, rel=1e-9)


@pytest.mark.parametrize("strain", [(1e-6, 0.0, 0.0), (0.0, 1e-6, 0.0), (0.0, 0.0, 1e-6)])
@pytest.mark.parametrize("k", [1, 2])
def test_homogeneous_strain_is_an_equilibrium_at_the_interface(strain, k):
    """Patch test across the interface: FE force + MCA force on every interface node vanish
    for a homogeneous strain, i.e. stiffness along the interface is counted once."""
    exx, eyy, gxy = strain
    grad = np.array([[exx, 0.5 * gxy], [0.5 * gxy, eyy]])
    solid, packing, model = _column(k=k, periodic=False, width=12.0 * k)
    solid.set_initial_displacement(solid.node_xy @ grad.T)
    sim = model.mca
    sim.aut.x[:] = packing.centres + packing.centres @ grad.T
    sim.aut.v[:] = packing.centres @ grad.T / sim.dt
    sim._setup_pairs(full=False)
    sim.compute_forces()
    slot_force = model.map.restrict(sim.aut.force[model.map.automata])
    f = solid.force.reshape(-1, 2)[model.nodes].copy()
    f += slot_force[model.node_slots] * model._share[:, None]
    x = solid.node_xy[model.nodes, 0]
    inner = (x > 2.5 * k * D) & (x < 12.0 * k - 2.5 * k * D)
    sigma = ROCK.E / (1 + ROCK.nu) * 1e-6
    assert np.max(np.abs(f[inner])) < 1e-3 * sigma * D
    if gxy == 0.0:
        from continuum import kernels
        eps = np.array([exx, eyy])
        w = 0.5 * (ROCK.lam * eps.sum() ** 2 + 2 * ROCK.mu * (eps ** 2).sum())
        fe_energy = kernels.strain_energy(solid.stress, solid.area, ROCK.lam, ROCK.mu, solid.n_owned_cells)
        total = fe_energy + sim.energy()["elastic"]
        expected = w * (solid.area.sum() + sim.aut.area[np.setdiff1d(np.arange(len(sim.aut)), model.map.automata)].sum()
                        + sim.aut.area[model.map.automata].sum())
        assert total == pytest.approx(expected, rel=2e-3)


def test_missing_interface_group_lists_names():
    tm = rectangle(4.0, 4.0, 1.0, origin=(0.0, -4.0))
    solid = ExplicitSolid(tm, ROCK)
    packing = Packing(lattice_points("hex", D, 0.0, 3.5, 0.0, 4.0), D, 0, "hex", period_x=4.0)
    with pytest.raises(KeyError, match="existing: bottom, left, right, top"):
        CoupledModel(solid, packing, [hv.mca_material(ROCK)], "interface")


def test_empty_interface_group():
    tm = rectangle(4.0, 4.0, 1.0, origin=(0.0, -4.0))
    tm.groups["interface"] = (1, 999)
    solid = ExplicitSolid(tm, ROCK)
    packing = Packing(lattice_points("hex", D, 0.0, 3.5, 0.0, 4.0), D, 0, "hex", period_x=4.0)
    with pytest.raises(CouplingError, match="has no facets"):
        CoupledModel(solid, packing, [hv.mca_material(ROCK)], "interface")


def test_incommensurate_spacing_names_both_sizes():
    tm = rectangle(6.0, 6.0, 1.5, origin=(0.0, -6.0), names={"top": "interface"}, structured=True)
    solid = ExplicitSolid(tm, ROCK)
    packing = Packing(lattice_points("hex", 1.0, 0.0, 5.5, 0.0, 6.0), 1.0, 0, "hex", period_x=6.0)
    with pytest.raises(CouplingError, match=r"length 1\.5 m, automaton size 1 m \(ratio 1\.5000"):
        CoupledModel(solid, packing, [hv.mca_material(ROCK)], "interface")


def test_interface_automata_not_on_nodes():
    with pytest.raises(CouplingError, match="interface automata not on nodes"):
        _column(packing_shift=(0.3, 0.0))


def test_overlapping_regions():
    with pytest.raises(CouplingError, match="overlap beyond the interface row"):
        _column(mca_bottom=-3 * math.sqrt(3.0) / 2.0 * D - 1e-9)


def test_unstable_common_step_is_refused():
    solid, packing, model = _column()
    with pytest.raises(UnstableTimeStepError, match=f"{model.dt_stable:.6g}"):
        CoupledModel(ExplicitSolid(solid.tm, ROCK), packing, [hv.mca_material(ROCK)], "interface",
                     dt=1.5 * model.dt_stable)


@pytest.mark.parametrize("pol", ["P", "S"])
@pytest.mark.parametrize("direction", ["fe-to-mca", "mca-to-fe"])
def test_plane_wave_crosses_interface(pol, direction):
    r = hv.plane_wave_run(pol, direction, k=1)
    assert r["reflected_over_incident"] < (0.02 if pol == "P" else 0.03)
    assert abs(r["transmitted_over_incident"] - 1.0) < 0.03
    assert r["energy_drift"] < 1e-6


@pytest.mark.parametrize("subcycling", ["respa", "interpolation"])
def test_subcycled_case_a_plane_wave(subcycling, monkeypatch):
    """k = 2 with 3 MCA sub-steps per FE step: reflection and transmission as without sub-cycling."""
    import hybrid.coupling as hc
    original = hc.CoupledModel.__init__
    monkeypatch.setattr(hc.CoupledModel, "__init__",
                        lambda self, *a, **kw: original(self, *a, **{**kw, "subcycling": subcycling}))
    r = hv.plane_wave_run("P", "fe-to-mca", k=2, substeps="auto")
    assert r["substeps"] > 1
    assert r["reflected_over_incident"] < 0.02
    assert abs(r["transmitted_over_incident"] - 1.0) < 0.03


def test_hybrid_energy_quick():
    r = hv.hybrid_energy(quick=True)
    assert r["passed"], r["metrics"]


def test_hybrid_lamb_quick(tmp_path):
    r = hv.hybrid_lamb(quick=True, out=tmp_path)
    assert r["passed"], {k: r["metrics"][k] for k in r["tolerances"] if k in r["metrics"]}
    with np.load(tmp_path / "seismograms.npz") as d:
        assert d["u"].shape == (6, len(d["t"]), 2) and d["points"].shape == (6, 2)
    assert (tmp_path / "wavefield.png").stat().st_size > 10_000


@pytest.mark.mpi
def test_hybrid_mpi_one_vs_two_ranks():
    r = hv.hybrid_mpi()
    assert r["passed"], r["metrics"]


def test_receivers_in_either_domain():
    """FE receivers interpolate, MCA receivers follow their automaton; a point in neither is refused."""
    solid, packing, model = _column()
    with pytest.raises(ValueError, match=r"in neither domain: \(3, 50\)"):
        model.add_receivers([(3.0, -5.0), (3.0, 50.0)])
    model.add_receivers([(3.0, -5.0), (3.0, 3 * math.sqrt(3.0)), (2.5, -0.5)])
    solid.set_initial_displacement(np.tile([0.0, 1e-6], (solid.n_nodes, 1)))
    sim = model.mca
    sim.aut.x[:] = packing.centres + np.array([0.0, 1e-6])
    model.run(3 * model.dt)
    seis = model.seismogram()
    assert seis["u"].shape == (3, 3, 2)
    assert np.allclose(seis["u"][:, 0, 1], 1e-6, rtol=1e-9)


@pytest.mark.mpi
def test_main_demo_runs_on_two_ranks(tmp_path):
    """demos/lamb_hybrid.py end to end under mpirun -n 2 (collective calls on every rank)."""
    from continuum.verification import mpirun
    demo = Path(__file__).resolve().parents[1] / "demos" / "lamb_hybrid.py"
    code = (f"import sys, runpy; sys.argv = ['lamb_hybrid', '--per-wavelength', '10', '--frames', '1', "
            f"'--out', {str(tmp_path)!r}]; runpy.run_path({str(demo)!r}, run_name='__main__')")
    proc = mpirun(2, code, timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    for name in ("seismograms.npz", "wavefield.png", "energy.csv", "fields.xdmf", "mca.pvd", "report.json"):
        assert (tmp_path / name).exists(), name
