"""Coupling layer: counted-once checks, bad input, quick physics cases."""
import json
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


def test_hybrid_plane_wave_quick():
    """P and S, both ways, k = 1 and 2 (sub-cycled): the case's reflection, transmission and
    energy bounds."""
    r = hv.hybrid_plane_wave(quick=True)
    assert r["passed"], {k: r["metrics"][k] for k in r["tolerances"]}
    assert {(t["polarisation"], t["direction"], t["k"]) for t in r["metrics"]["table"]} == {
        (p, d, k) for p in "PS" for d in ("fe-to-mca", "mca-to-fe") for k in (1, 2)}


def test_hybrid_energy_quick():
    r = hv.hybrid_energy(quick=True)
    assert r["passed"], {k: r["metrics"][k] for k in r["tolerances"]}


def test_hybrid_lamb_quick(tmp_path):
    r = hv.hybrid_lamb(quick=True, out=tmp_path)
    assert r["passed"], {k: r["metrics"][k] for k in r["tolerances"] if k in r["metrics"]}
    with np.load(tmp_path / "seismograms.npz") as d:
        assert d["u"].shape == (6, len(d["t"]), 2) and d["points"].shape == (6, 2)
    assert (tmp_path / "wavefield.png").stat().st_size > 10_000


@pytest.mark.mpi
def test_hybrid_mpi_one_vs_two_ranks():
    r = hv.hybrid_mpi()
    assert r["passed"], {k: r["metrics"][k] for k in r["tolerances"]}


def _p1_interpolate(solid, point):
    """P1 interpolation of the FE displacement at ``point`` from the nodal values (barycentric)."""
    u = solid.u.x.array.reshape(-1, 2)
    for cell in solid.cell_nodes:
        (x0, y0), (x1, y1), (x2, y2) = solid.node_xy[cell]
        det = (x1 - x0) * (y2 - y0) - (x2 - x0) * (y1 - y0)
        l1 = ((point[0] - x0) * (y2 - y0) - (x2 - x0) * (point[1] - y0)) / det
        l2 = ((x1 - x0) * (point[1] - y0) - (point[0] - x0) * (y1 - y0)) / det
        lam = np.array([1.0 - l1 - l2, l1, l2])
        if lam.min() >= -1e-12:
            return lam @ u[cell]
    raise AssertionError(f"{point} in no cell")


def test_receivers_in_either_domain():
    """FE receivers record the P1 interpolation of the FE field, MCA receivers their automaton's
    own trajectory, at every step of a free vibration; a point in neither domain is refused."""
    solid, packing, model = _column()
    with pytest.raises(ValueError, match=r"in neither domain: \(3, 50\)"):
        model.add_receivers([(3.0, -5.0), (3.0, 50.0)])
    points = [(3.0, -5.0), (3.0, 3 * math.sqrt(3.0)), (2.5, -0.5)]
    model.add_receivers(points)

    def field(xy):
        shape = np.sin(np.pi * (xy[:, 1] + 10.0) / 40.0)
        return 1e-4 * np.stack([0.25 * np.sin(2 * np.pi * xy[:, 0] / 6.0) * shape, shape], axis=1)

    solid.set_initial_displacement(field(solid.node_xy))
    sim = model.mca
    free = np.setdiff1d(np.arange(len(sim.aut)), model.map.automata)
    sim.aut.x[free] = packing.centres[free] + field(packing.centres[free])
    sim._setup_pairs(full=False)
    automaton = int(np.argmin(np.hypot(*(packing.centres - points[1]).T)))
    history = {}

    def record(m):
        history[round(m.t / m.dt)] = (sim.displacement()[automaton].copy(),
                                      _p1_interpolate(solid, points[0]), _p1_interpolate(solid, points[2]))

    record(model)
    model.run(60 * model.dt, callback=record, callback_every=1)
    seis = model.seismogram()
    assert seis["u"].shape == (3, len(seis["t"]), 2) and len(seis["t"]) >= 60
    for k, t in enumerate(seis["t"]):
        mca_u, fe_a, fe_b = history[round(t / model.dt)]
        np.testing.assert_allclose(seis["u"][1, k], mca_u, rtol=0, atol=1e-12 * 1e-4)
        np.testing.assert_allclose(seis["u"][0, k], fe_a, rtol=0, atol=1e-12 * 1e-4)
        np.testing.assert_allclose(seis["u"][2, k], fe_b, rtol=0, atol=1e-12 * 1e-4)
    moved = np.abs(seis["u"][:, -1] - seis["u"][:, 0]).max(axis=1)
    assert np.all(moved > 1e-3 * 1e-4), moved


def _run_demo(ranks, out):
    from continuum.verification import mpirun
    demo = Path(__file__).resolve().parents[1] / "demos" / "lamb_hybrid.py"
    code = (f"import sys, runpy; sys.argv = ['lamb_hybrid', '--per-wavelength', '10', '--frames', '1', "
            f"'--out', {str(out)!r}]; runpy.run_path({str(demo)!r}, run_name='__main__')")
    proc = mpirun(ranks, code, timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]


@pytest.mark.mpi
def test_main_demo_two_ranks_equals_one_rank(tmp_path):
    """demos/lamb_hybrid.py under mpirun -n 2 writes every output, and its seismograms (both sides)
    equal the 1-rank run's up to the round-off of the absolute automaton coordinates: a
    partition changes the summation order, so positions differ by a few ulp(X), X the model's
    extent (measured 2.6 ulp in u, 1.1 ulp / dt in v); the bound is 8 ulp (/ dt)."""
    _run_demo(1, tmp_path / "one")
    _run_demo(2, tmp_path / "two")
    for name in ("seismograms.npz", "wavefield.png", "energy.csv", "fields.xdmf", "mca.xdmf", "mca.h5", "report.json"):
        assert (tmp_path / "two" / name).exists(), name
    params = json.loads((tmp_path / "one" / "report.json").read_text())["params"]
    ulp = np.spacing(math.hypot(params["half_width"], params["depth"]))
    with np.load(tmp_path / "one" / "seismograms.npz") as a, np.load(tmp_path / "two" / "seismograms.npz") as b:
        np.testing.assert_array_equal(a["t"], b["t"])
        np.testing.assert_array_equal(a["points"], b["points"])
        dt = a["t"][1] - a["t"][0]
        assert np.abs(a["u"]).max() > 1e6 * ulp and np.abs(a["v"]).max() > 1e6 * ulp / dt
        assert np.abs(a["u"] - b["u"]).max() <= 8 * ulp
        assert np.abs(a["v"] - b["v"]).max() <= 8 * ulp / dt
