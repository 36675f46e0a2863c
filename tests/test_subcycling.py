"""MCA sub-cycling with a transition band (hybrid/multistep.py, MULTISTEP.md)."""
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from continuum.loads import Fixed, PrescribedVelocity
from continuum.solver import ExplicitSolid
from continuum.verification import ROCK
from discrete.packing import Packing, lattice_points
from hybrid import subcycling_cases as sc
from hybrid.coupling import MAX_AUTO_SUBSTEPS, CoupledModel
from hybrid.multistep import SubcyclingError
from meshes.builders import rectangle

ROOT = Path(__file__).resolve().parents[1]


def test_band_stiffness_reproduces_the_fe_force():
    """-(K_bb u_b + K_br u_r) equals the FE nodal force on every band node for a random field
    (the band sees its whole FE force through K)."""
    model = sc.layered_model(ROCK, 2, "small", substeps="auto")
    band = model._band.band
    s = model.solid
    rng = np.random.default_rng(1)
    x, y = s.node_xy[:, 0] / 4.0, s.node_xy[:, 1]
    field = sum(rng.standard_normal((1, 2)) * np.cos(2 * np.pi * n * x + rng.uniform(0, 6))[:, None]
                * np.cos(rng.uniform(0.1, 2.0) * y + rng.uniform(0, 6))[:, None] for n in range(4))
    s.set_initial_displacement(1e-4 * field)
    u = s.u.x.array.reshape(-1, 2)
    ub, ur = np.zeros((band.n, 2)), np.zeros((band.n_ring, 2))
    ub[band.band_index[band.band_index >= 0]] = u[band.band_index >= 0]
    ur[band.ring_index[band.ring_index >= 0]] = u[band.ring_index >= 0]
    f = -(band.k_bb @ ub.ravel() + band.k_br @ ur.ravel()).reshape(-1, 2)
    fe = np.zeros((band.n, 2))
    own = np.flatnonzero(band.band_index[: s.n_owned_nodes] >= 0)
    np.add.at(fe, band.band_index[own], s.force.reshape(-1, 2)[own])
    assert np.max(np.abs(f - fe)) <= 1e-9 * np.max(np.abs(fe))
    assert band.n > band.n_slots and band.n_ring > 0


def test_auto_reports_the_scheme_and_falls_back_beyond_the_verified_range():
    model = sc.layered_model(ROCK, 2, "small", substeps="auto")
    assert model.substeps > 1 and "sub-cycling" in model.scheme["scheme"]
    assert model.dt == pytest.approx(0.5 * model.solid.dt_stable)
    big = 3 * MAX_AUTO_SUBSTEPS
    coarse = sc.layered_model(ROCK, big, "small", substeps="auto")
    assert coarse.substeps == 1 and coarse.scheme["scheme"] == "common step"
    assert f"beyond the verified {MAX_AUTO_SUBSTEPS}" in coarse.scheme["note"]


def test_prescribed_motion_in_the_band_is_refused():
    h = 2.0
    tm = rectangle(4.0, 6.0, h, origin=(0.0, -6.0), names={"top": "interface"}, structured=True)
    solid = ExplicitSolid(tm, ROCK, bcs=[Fixed("bottom"), PrescribedVelocity("left", 1, 1e-3)])
    packing = Packing(lattice_points("hex", 1.0, 0.0, 3.5, 0.0, 6.0), 1.0, 0, "hex", period_x=4.0)
    with pytest.raises(SubcyclingError, match="'left'"):
        CoupledModel(solid, packing, [sc._material(ROCK)], "interface", substeps="auto")


def test_legacy_respa_fails_where_the_band_holds():
    """The quick vibration record catches the r-RESPA growth (the quick variant can fail)."""
    legacy = sc.vibration_record(ROCK, 2, "small", sc.VIBRATION_STEPS, substeps="auto", subcycling="respa")
    assert legacy["energy_max_deviation"] > sc.TOLERANCES["max_energy_deviation"]


@pytest.fixture(scope="module")
def quick_report():
    return sc.hybrid_subcycling(quick=True)


def test_hybrid_subcycling_quick(quick_report):
    """Every bound of the quick case."""
    m, tol = quick_report["metrics"], quick_report["tolerances"]
    for key in ("max_energy_deviation", "max_secular_drift", "max_transmission_error"):
        assert m[key] <= tol[key], (key, m[key])
    for key in ("k2_P0_reflected", "k2_P30_reflected"):
        assert m[key] <= tol["max_reflected"], (key, m[key])


def test_oblique_s_wave_reflection(quick_report):
    """The S wave at 30 deg (MULTISTEP.md M5: its former 2.1% was the P part of the packet coming
    back from the free top, not the interface)."""
    assert quick_report["metrics"]["k2_S30_reflected"] <= quick_report["tolerances"]["max_reflected"]
    assert quick_report["passed"]


def test_packets_are_pure_p_and_s():
    """The P packet is curl-free and the S packet divergence-free (finite differences), and the
    velocity is the time derivative of the displacement."""
    theta, lam, y0, sigma = math.radians(30.0), 30.0, -80.0, 20.0
    rng = np.random.default_rng(0)
    xy = np.column_stack([rng.uniform(0.0, 60.0, 50), rng.uniform(-120.0, -40.0, 50)])
    e = 1e-4
    for pol, c in (("P", ROCK.c_p), ("S", ROCK.c_s)):
        f = lambda p, t=0.0: sc._packet(p, t, pol, theta, lam, y0, sigma, c)[0]
        dx, dy = np.array([e, 0.0]), np.array([0.0, e])
        grad_x = (f(xy + dx) - f(xy - dx)) / (2 * e)
        grad_y = (f(xy + dy) - f(xy - dy)) / (2 * e)
        div, curl = grad_x[:, 0] + grad_y[:, 1], grad_x[:, 1] - grad_y[:, 0]
        scale = np.max(np.abs(grad_x)) + np.max(np.abs(grad_y))
        assert np.max(np.abs(curl if pol == "P" else div)) <= 1e-6 * scale, pol
        v = sc._packet(xy, 0.0, pol, theta, lam, y0, sigma, c)[1]
        dt = 1e-7
        fd = (f(xy, dt) - f(xy, -dt)) / (2 * dt)
        assert np.max(np.abs(fd - v)) <= 1e-6 * np.max(np.abs(v)), pol


@pytest.mark.mpi
def test_subcycling_one_vs_two_ranks(tmp_path):
    """Displacements equal to a few ulp of the model's coordinates (automata store absolute
    positions; measured 2 ulp), the ledger to 1e-9 (sums over ranks in another order)."""
    env = {**os.environ, "OMPI_ALLOW_RUN_AS_ROOT": "1", "OMPI_ALLOW_RUN_AS_ROOT_CONFIRM": "1",
           "PYTHONPATH": str(ROOT)}
    out = {}
    for n in (1, 2):
        path = tmp_path / f"r{n}.npz"
        code = f"from hybrid.subcycling_cases import subcycled_seismogram_to_file as f; f({str(path)!r})"
        proc = subprocess.run(["mpirun", "-n", str(n), "--oversubscribe", sys.executable, "-c", code], env=env,
                              capture_output=True, text=True, timeout=600)
        assert proc.returncode == 0, proc.stderr[-2000:]
        out[n] = np.load(path)
    assert int(out[1]["substeps"]) > 1
    extent = sum(sc.GEOMETRIES["small"][key] for key in ("fe_height_d", "mca_height_d"))
    assert np.max(np.abs(out[1]["u"])) > 1e-5
    assert np.max(np.abs(out[1]["u"] - out[2]["u"])) <= 8 * np.spacing(extent)
    assert np.max(np.abs(out[1]["ledger"] - out[2]["ledger"])) <= 1e-9 * np.max(np.abs(out[1]["ledger"]))


def test_distributed_band_over_a_long_run_equals_the_rank0_model():
    """hybrid-subcycling-mpi --quick: 10 000 sub-cycled steps of the small column, the distributed
    model on 2 ranks against the rank-0 model on 1: both within the energy bounds, ledgers equal to
    round-off (the quick variant of the 100 000-step case, same bounds)."""
    rep = sc.hybrid_subcycling_mpi(quick=True)
    m, tol = rep["metrics"], rep["tolerances"]
    assert m["substeps"][0] == m["substeps"][1] >= 2 and m["steps"] >= 10_000
    for key in tol:
        assert m[key] <= tol[key], (key, m[key], tol[key])
    assert rep["passed"]
