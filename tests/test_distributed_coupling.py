"""The coupled model with the distributed MCA (hybrid/distributed_coupling.py): the hybrid Lamb
model at 10 automata per S wavelength (receivers at 2 and 3 wavelengths on both sides, 323 steps)
on 1 rank equals the rank-0 path bitwise, and on 2 ranks (mpirun subprocess) within 1e-10
relative at the 1e6 N/m line load of hybrid-mpi; unsupported options raise."""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("dolfinx")

from continuum.loads import Fixed
from continuum.solver import ExplicitSolid
from continuum.verification import ROCK
from discrete.packing import Packing, lattice_points
from hybrid import verification as hv
from hybrid.coupling import CoupledModel
from hybrid.distributed_coupling import DistributedCoupledModel, lamb_model
from meshes.builders import rectangle

ROOT = Path(__file__).resolve().parents[1]
PER_WAVELENGTH = 10
OFFSETS = [2.0, 3.0]
AMPLITUDE = hv.MPI_CHECK_AMPLITUDE


def _run(mode: str, amplitude: float) -> dict:
    model, setup = lamb_model(PER_WAVELENGTH, OFFSETS, amplitude, mode)
    model.run(setup.t_end, energy_every=10)
    seis = model.seismogram()
    return {"u": seis["u"], "v": seis["v"], "energy": model.energy_array(), "n_fe": len(setup.offsets)}


def _rel(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.max(np.abs(a - b)) / np.max(np.abs(a)))


def _mpirun(n: int, code: str, timeout: float = 300.0) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if not k.startswith(("OMPI_", "PMIX_", "PRTE_"))}
    env.update(OMPI_ALLOW_RUN_AS_ROOT="1", OMPI_ALLOW_RUN_AS_ROOT_CONFIRM="1", OMPI_MCA_rmaps_base_oversubscribe="1")
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    return subprocess.run(["mpirun", "-n", str(n), "--oversubscribe", sys.executable, "-c", code], env=env,
                          capture_output=True, text=True, timeout=timeout)


@pytest.fixture(scope="module")
def rank0_run() -> dict:
    return _run("rank0", AMPLITUDE)


def test_one_rank_equals_the_rank0_path_bitwise(rank0_run):
    """Case b: interpolation weights 1 and 0, so state, forces, spin and torque are the rank-0
    path's exactly; the MCA receivers (rows n_fe:) see the wave."""
    dist = _run("distributed", AMPLITUDE)
    n_fe = rank0_run["n_fe"]
    assert np.max(np.abs(rank0_run["u"][n_fe:])) > 1e-11 * AMPLITUDE   # the wave reached the MCA receivers (~7e-11 m per N/m)
    for key in ("u", "v", "energy"):
        np.testing.assert_array_equal(dist[key], rank0_run[key])


def test_two_ranks_equal_one_rank(rank0_run, tmp_path):
    """mpirun -n 2: seismograms (FE and MCA receivers) and energy rows within 1e-10 relative of the
    1-rank rank-0 path at hybrid-mpi's 1e6 N/m (automata keep reference + displacement,
    discrete/THEORY.md T17; with absolute coordinates this was ~1e-9 at 1e6 N/m and 6.4e-13 at 1e9).
    In this model's 2-rank FE partitions seen so far the interface lies on one rank; the cut is
    tested below."""
    path = tmp_path / "two.npz"
    code = ("from hybrid.distributed_coupling import lamb_records_to_file as f; "
            f"f({str(path)!r}, {PER_WAVELENGTH}, {OFFSETS!r}, {AMPLITUDE!r}, 'distributed')")
    proc = _mpirun(2, code)
    assert proc.returncode == 0, proc.stderr[-3000:]
    with np.load(path) as two:
        n_fe = rank0_run["n_fe"]
        for key in ("u", "v"):
            assert _rel(rank0_run[key][:n_fe], two[key][:n_fe]) < 1e-10, key
            assert _rel(rank0_run[key][n_fe:], two[key][n_fe:]) < 1e-10, key
        e1, e2 = rank0_run["energy"], two["energy"]
        assert e1.shape == e2.shape
        np.testing.assert_array_equal(e1[:, 0], e2[:, 0])
        assert float(np.max(np.abs(e1[:, 1:] - e2[:, 1:])) / np.max(np.abs(e1[:, 1:5]))) < 1e-10


def _column(k: int, periodic: bool, cls=DistributedCoupledModel, **kw):
    width, height = 6.0, 6.0
    tm = rectangle(width, height, k * 1.0, origin=(0.0, -height), names={"top": "interface"}, structured=True)
    solid = ExplicitSolid(tm, ROCK, bcs=[Fixed("bottom")])
    pts = lattice_points("hex", 1.0, 0.0, width - (0.5 if periodic else 0.0), 0.0, height)
    packing = Packing(pts, 1.0, 0, "hex", period_x=width if periodic else 0.0)
    return cls(solid, packing, [hv.mca_material(ROCK)], "interface", **kw)


def test_periodic_seam_on_one_rank_equals_the_rank0_path():
    """A periodic MCA on a non-periodic FE column: the two seam nodes share a slot (state averaged,
    force shared, as CoupledModel); a shear pulse from an initial FE displacement, 60 steps."""
    runs = []
    for cls in (CoupledModel, DistributedCoupledModel):
        model = _column(1, True, cls)
        s = model.solid
        assert np.max(model.slot_multiplicity) == 2
        xy = s.node_xy
        s.set_initial_displacement(np.stack([1e-3 * np.exp(-((xy[:, 1] + 2.0) / 1.0) ** 2), 0.0 * xy[:, 1]], axis=1))
        for k in range(60):
            model.step(record_energy=k % 10 == 0)
        gid = np.arange(len(model.packing))
        x = model.mca.gather(("x", "omg")) if cls is DistributedCoupledModel else {"x": model.mca.aut.x, "omg": model.mca.aut.omg}
        runs.append((s.u.x.array.copy(), x["x"][gid], x["omg"][gid], model.energy_array()))
    assert np.max(np.abs(runs[0][1] - model.packing.centres)) > 1e-6   # the pulse reached the MCA
    for a, b in zip(*runs):
        np.testing.assert_array_equal(a, b)


STRIP = {"width": 40.0, "fe_height": 8.0, "mca_height": 6.0, "steps": 200}
STRIP_RECEIVERS = [(10.0, -1.0), (25.0, -1.0), (10.0, 3.0), (25.0, 3.0)]


def strip_model(cls=DistributedCoupledModel, mesh_step: int = 1, **kw):
    """A wide FE strip (bottom fixed) under an MCA layer, non-periodic, so that a 2-rank FE
    partition cuts the interface: an initial FE displacement pulse (1 cm) crosses into the MCA.
    ``mesh_step``: FE cell size in automaton sizes (k > 1: k - 1 automata between interface nodes)."""
    w, h = STRIP["width"], STRIP["fe_height"]
    tm = rectangle(w, h, float(mesh_step), origin=(0.0, -h), names={"top": "interface"}, structured=True)
    solid = ExplicitSolid(tm, ROCK, bcs=[Fixed("bottom")])
    packing = Packing(lattice_points("hex", 1.0, 0.0, w, 0.0, STRIP["mca_height"]), 1.0, 0, "hex")
    model = cls(solid, packing, [hv.mca_material(ROCK)], "interface", **kw)
    xy = solid.node_xy
    bump = 1e-2 * np.exp(-((xy[:, 0] - 15.0) / 3.0) ** 2) * (xy[:, 1] + h) / h
    solid.set_initial_displacement(np.stack([0.5 * bump, bump], axis=1))
    model.add_receivers(STRIP_RECEIVERS)
    return model


def strip_records(model) -> dict:
    for k in range(STRIP["steps"]):
        model.step(record_energy=k % 10 == 0)
    return strip_records_after(model)


def strip_records_after(model) -> dict:
    """The receivers' seismograms and the ledger rows of ``model`` so far."""
    seis = model.seismogram()
    return {"u": seis["u"], "v": seis["v"], "energy": model.energy_array()}


def strip_to_file(path: str, **kw) -> None:
    """mpirun driver: the strip on the distributed path (``kw`` to the model); rank 0 writes the
    records, the slots owned per rank and (sub-cycled) the band entries owned per rank."""
    from mpi4py import MPI
    out = {}
    for rotation in (True, False):
        model = strip_model(rotation=rotation, **kw)
        out.update({f"{k}_{rotation}": v for k, v in strip_records(model).items()})
    slots = MPI.COMM_WORLD.gather(len(model.owned_slots))
    band = MPI.COMM_WORLD.gather(model.owned_band_entries())
    if MPI.COMM_WORLD.rank == 0:
        np.savez(path, slots=np.array(slots), band=np.array(band), dt=model.dt, substeps=model.substeps, **out)


def _check_two_rank_strip(ones: dict, path) -> None:
    """The 2-rank strip records in ``path`` (``strip_to_file``) against the 1-rank ones per rotation
    flag: every rank owns interface slots; receivers and energy rows within 1e-10 relative."""
    with np.load(path) as two:
        assert np.all(two["slots"] > 0), two["slots"]
        for rotation, one in ones.items():
            for key in ("u", "v"):
                got = two[f"{key}_{rotation}"]
                assert _rel(one[key][:2], got[:2]) < 1e-10, (key, rotation)
                assert _rel(one[key][2:], got[2:]) < 1e-10, (key, rotation)
            e1, e2 = one["energy"], two[f"energy_{rotation}"]
            assert float(np.max(np.abs(e1[:, 1:] - e2[:, 1:])) / np.max(np.abs(e1[:, 1:5]))) < 1e-10, rotation


def test_two_ranks_with_the_interface_cut_by_the_partition(tmp_path):
    """Both ranks own interface nodes (spin cells, ghost interface nodes and pair ghosts across the
    cut), with and without rotation: the 2-rank distributed run equals the 1-rank rank-0 path within 1e-10 relative (FE and MCA
    receivers, energy rows; measured 1.3e-11 MCA v, 8e-12 FE v, 4e-13 energy at a 1 cm pulse). The
    partition varies from run to run; some put an interface node on a rank without cells at it."""
    ones = {rotation: strip_records(strip_model(CoupledModel, rotation=rotation)) for rotation in (True, False)}
    assert np.max(np.abs(ones[True]["u"][2:])) > 1e-4   # the pulse reached the MCA receivers
    path = tmp_path / "strip.npz"
    code = (f"import sys; sys.path.insert(0, {str(Path(__file__).parent)!r}); "
            f"import test_distributed_coupling as t; t.strip_to_file({str(path)!r})")
    proc = _mpirun(2, code)
    assert proc.returncode == 0, proc.stderr[-3000:]
    _check_two_rank_strip(ones, path)
    assert _rel(ones[True]["v"], ones[False]["v"]) > 1e-6   # the spin exchange matters here


def _balance(energy: np.ndarray) -> float:
    """max |E_total(t) - E_total(0)| over the largest energy term of the ledger rows."""
    return float(np.max(np.abs(energy[:, 5] - energy[0, 5])) / np.max(np.abs(energy[:, 1:5])))


SUBCYCLED = [{"substeps": 2}, {"substeps": "auto", "band_step_fraction": 1.0}]


@pytest.mark.parametrize("kw", SUBCYCLED, ids=["2", "auto"])
def test_subcycled_one_rank_equals_the_rank0_path(kw):
    """Band sub-cycling (2 MCA and band sub-steps per FE step; "auto" at band_step_fraction 1 also
    resolves to 2 here) on 1 rank: the rank-local band integrator equals CoupledModel's within
    1e-13 relative, not bitwise: its band force is summed cell by cell (local element stiffness,
    then nodes) where the rank-0 path multiplies the assembled band matrices (measured 8e-16 u,
    2e-15 v, 5e-16 energy)."""
    runs = []
    for cls in (CoupledModel, DistributedCoupledModel):
        model = strip_model(cls, **kw)
        assert model.scheme["substeps"] == 2 and model.scheme["scheme"].startswith("nodal-partition")
        runs.append(strip_records(model))
    assert np.max(np.abs(runs[0]["u"][2:])) > 1e-4   # the pulse reached the MCA receivers
    for key in ("u", "v", "energy"):
        assert _rel(runs[0][key], runs[1][key]) < 1e-13, key


@pytest.mark.parametrize("kw", SUBCYCLED, ids=["2", "auto"])
def test_subcycled_two_ranks_equal_one_rank(kw, tmp_path):
    """mpirun -n 2, sub-cycled (2, and "auto" resolving to 2 with the same step), the interface (and
    the band) cut by the FE partition, with and without rotation: the 2-rank distributed run equals
    the 1-rank rank-0 path within 1e-10 relative (FE and MCA receivers, energy rows; measured 4e-15
    v, 1e-15 energy), and its ledger balance is the rank-0 path's (0.35% here: the coarse/fine
    junction's oscillation, MULTISTEP.md M4)."""
    models = {rotation: strip_model(CoupledModel, rotation=rotation, **kw) for rotation in (True, False)}
    dt, substeps = models[True].dt, models[True].substeps
    ones = {rotation: strip_records(model) for rotation, model in models.items()}
    path = tmp_path / "strip_sub.npz"
    code = (f"import sys; sys.path.insert(0, {str(Path(__file__).parent)!r}); "
            f"import test_distributed_coupling as t; t.strip_to_file({str(path)!r}, **{kw!r})")
    proc = _mpirun(2, code)
    assert proc.returncode == 0, proc.stderr[-3000:]
    _check_two_rank_strip(ones, path)
    with np.load(path) as two:
        assert np.all(two["band"] > 0), two["band"]
        assert int(two["substeps"]) == substeps == 2 and float(two["dt"]) == dt
        for rotation, one in ones.items():
            e1, e2 = one["energy"], two[f"energy_{rotation}"]
            assert abs(_balance(e2) - _balance(e1)) < 1e-6 * _balance(e1), rotation


def test_subcycled_checkpoint_restarts_either_model():
    """The band's sub-step velocity travels in the checkpoint (``coupling/band/v_fine``, band order):
    100 sub-cycled steps, state, a fresh model, 100 more against 200 in one go; the distributed
    model restarts itself bitwise, and a CoupledModel checkpoint restarts it and back within 1e-13."""
    from hybrid.distributed_coupling import DistributedCoupledModel as Dist
    n, kw = 100, SUBCYCLED[0]

    def run(model, steps: range):
        for k in steps:
            model.step(record_energy=k % 10 == 0)
        return model

    ref = run(strip_model(Dist, **kw), range(2 * n))
    for first, second in ((Dist, Dist), (Dist, CoupledModel), (CoupledModel, Dist)):
        state = run(strip_model(first, **kw), range(n)).state()
        assert state["coupling/band/v_fine"].shape == (ref._band.band.n, 2)
        restarted = strip_model(second, **kw)
        restarted.load_state(state)
        got = strip_records_after(run(restarted, range(n, 2 * n)))
        want = strip_records_after(ref)
        for key in ("u", "v", "energy"):
            if first is second:
                np.testing.assert_array_equal(got[key], want[key])
            else:
                assert _rel(want[key], got[key]) < 1e-13, (key, first.__name__, second.__name__)


@pytest.mark.parametrize("kw", [{}, SUBCYCLED[0]], ids=["common", "subcycled"])
def test_automata_between_nodes_two_ranks_equal_one_rank(kw, tmp_path):
    """Mesh step 2 automaton sizes (one automaton between neighbouring interface nodes, weights 1/2,
    pinned to the owner of one node, the other node's values from the FE ghost layer, forces and
    torques back by the reverse scatter): mpirun -n 2, with and without rotation, equals the 1-rank
    rank-0 path within 1e-10 relative (receivers, energy rows; measured 1-3e-15, the partition seen
    puts 9 and 11 of the 20 between automata on the ranks, one with its second node a ghost), and the
    distributed model on 1 rank equals it within 1e-13 (summation order; measured ~2e-15). Common
    step and band sub-cycling."""
    kw = {"mesh_step": 2, **kw}
    ones = {}
    for rotation in (True, False):
        model = strip_model(CoupledModel, rotation=rotation, **kw)
        assert len(model.map.automata) == 2 * model.map.n_slots - 1
        ones[rotation] = strip_records(model)
    assert np.max(np.abs(ones[True]["u"][2:])) > 1e-4   # the pulse reached the MCA receivers
    local = strip_records(strip_model(DistributedCoupledModel, rotation=True, **kw))
    for key in ("u", "v", "energy"):
        assert _rel(ones[True][key], local[key]) < 1e-13, key
    path = tmp_path / "strip_k2.npz"
    code = (f"import sys; sys.path.insert(0, {str(Path(__file__).parent)!r}); "
            f"import test_distributed_coupling as t; t.strip_to_file({str(path)!r}, **{kw!r})")
    proc = _mpirun(2, code)
    assert proc.returncode == 0, proc.stderr[-3000:]
    _check_two_rank_strip(ones, path)


def strip_state_to_file(path: str, steps: int, **kw) -> None:
    """mpirun driver: ``steps`` steps of the distributed strip (``kw`` to the model); rank 0 writes
    the model's state and the band entries owned per rank."""
    from mpi4py import MPI
    model = strip_model(**kw)
    for k in range(steps):
        model.step(record_energy=k % 10 == 0)
    state = model.state()
    band = MPI.COMM_WORLD.gather(model.owned_band_entries())
    if MPI.COMM_WORLD.rank == 0:
        np.savez(path, band_owned=np.array(band), **state)


def test_subcycled_two_rank_checkpoint_restarts_on_one_rank(tmp_path):
    """A sub-cycled, mesh step 2 checkpoint taken on 2 ranks (the band's sub-step velocity gathered
    in band order) restarts a 1-rank CoupledModel: 100 + 100 steps equal 200 in one go within 1e-10."""
    n, kw = 100, {"mesh_step": 2, **SUBCYCLED[0]}
    path = tmp_path / "state.npz"
    code = (f"import sys; sys.path.insert(0, {str(Path(__file__).parent)!r}); "
            f"import test_distributed_coupling as t; t.strip_state_to_file({str(path)!r}, {n}, **{kw!r})")
    proc = _mpirun(2, code)
    assert proc.returncode == 0, proc.stderr[-3000:]
    with np.load(path) as f:
        state = {k: f[k] for k in f.files}
    assert np.all(state.pop("band_owned") > 0)
    want = strip_model(CoupledModel, **kw)
    for k in range(2 * n):
        want.step(record_energy=k % 10 == 0)
    got = strip_model(CoupledModel, **kw)
    got.load_state(state)
    for k in range(n, 2 * n):
        got.step(record_energy=k % 10 == 0)
    a, b = strip_records_after(want), strip_records_after(got)
    for key in ("u", "v"):
        assert _rel(a[key], b[key]) < 1e-10, key
    assert float(np.max(np.abs(a["energy"][:, 1:] - b["energy"][:, 1:])) / np.max(np.abs(a["energy"][:, 1:5]))) < 1e-10


def test_unsupported_options_raise():
    with pytest.raises(NotImplementedError, match="subcycling"):
        _column(1, False, substeps=2, subcycling="respa")
    with pytest.raises(ValueError, match="pinned"):
        _column(1, False, mca_options={"pinned": ([0], [0])})
    model = _column(1, False)
    with pytest.raises(NotImplementedError, match="interactions"):
        model.mca.add_interaction(object())
