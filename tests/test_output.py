"""Binary automata output (discrete.output.XDMFSeries, docs/OUTPUT.md): HDF5 values against the
simulation's arrays, the XDMF text against the HDF5 file after every frame, meshio's reader."""
from xml.etree import ElementTree as ET

import h5py
import numpy as np
import pytest

from discrete import packing as P
from discrete.materials import Material
from discrete.output import (STATE_DAMAGED, STATE_FREE, STATE_INTACT, VTKSeries, XDMFSeries,
                             automaton_state)
from discrete.simulation import Simulation


def _sim():
    pk = P.box(12e-3, 8e-3, 1e-3)
    sim = Simulation(pk, [Material(name="steel", density=7800.0, young=200e9, poisson=0.3)])
    sim.aut.v[:] = np.random.default_rng(3).normal(0.0, 0.5, sim.aut.v.shape)
    sim.aut.body[len(sim.aut) // 2:] = 1
    return sim


def _cut_free(sim, i: int) -> np.ndarray:
    """Break every pair of automaton i; returns its former neighbours."""
    p = sim.pairs
    mine = (p.pi == i) | (p.pj == i)
    assert np.all(p.linked[mine] == 1)
    p.linked[mine] = 0
    p.ever_linked[mine] = 1
    return np.unique(np.concatenate([p.pj[mine & (p.pi == i)], p.pi[mine & (p.pj == i)]]))


def _check_xdmf(xdmf_path, h5_path, n_frames: int) -> list[float]:
    root = ET.parse(xdmf_path).getroot()
    assert root.tag == "Xdmf" and root.get("Version") == "3.0"
    coll = root.find("Domain/Grid")
    assert coll.get("GridType") == "Collection" and coll.get("CollectionType") == "Temporal"
    grids = coll.findall("Grid")
    assert len(grids) == n_frames
    times = []
    with h5py.File(h5_path, "r") as h5:
        for g in grids:
            times.append(float(g.find("Time").get("Value")))
            topo = g.find("Topology")
            assert topo.get("TopologyType") == "Polyvertex"
            items = g.findall(".//DataItem")
            assert len(items) >= 10
            for item in items:
                fname, dset = item.text.split(":")
                assert fname == h5_path.name
                dims = tuple(int(s) for s in item.get("Dimensions").split())
                assert h5[dset].shape == dims, dset
                kind = {"f": "Float", "i": "Int", "u": "UInt"}[h5[dset].dtype.kind]
                assert item.get("NumberType") == kind and int(item.get("Precision")) == h5[dset].dtype.itemsize
            n = int(topo.get("NumberOfElements"))
            assert h5[topo.find("DataItem").text.split(":")[1]][:, 0].tolist() == list(range(n))
    return times


def test_state_from_bonds():
    sim = _sim()
    neighbours = _cut_free(sim, 7)
    state = automaton_state(sim)
    assert state[7] == STATE_FREE
    assert np.all(state[neighbours] == STATE_DAMAGED)
    rest = np.setdiff1d(np.arange(len(sim.aut)), np.concatenate([[7], neighbours]))
    assert np.all(state[rest] == STATE_INTACT)


def test_hdf5_values_equal_simulation_arrays(tmp_path):
    sim = _sim()
    series = XDMFSeries(tmp_path, "mca")
    snapshots = []
    for k in range(3):
        sim.run(4)
        if k == 1:
            _cut_free(sim, 5)
        series.write(sim)
        snapshots.append({"x": sim.aut.x.copy(), "v": sim.aut.v.copy(), "u": sim.displacement(),
                          "stress": sim.automaton_stress().copy(), "sint": sim.aut.stress_intensity.copy(),
                          "r": 0.5 * sim.aut.size, "body": sim.aut.body.copy(), "state": automaton_state(sim),
                          "t": sim.time})
        assert _check_xdmf(series.xdmf_path, series.h5_path, k + 1) == [s["t"] for s in snapshots]
    with h5py.File(series.h5_path, "r") as h5:
        for k, s in enumerate(snapshots):
            g = h5[f"step_{k:05d}"]
            assert np.array_equal(g["position"][:], s["x"])
            assert np.array_equal(g["velocity"][:, :2], s["v"]) and not g["velocity"][:, 2].any()
            assert np.array_equal(g["displacement"][:, :2], s["u"])
            for c, name in enumerate(("stress_xx", "stress_yy", "stress_xy")):
                assert np.array_equal(g[name][:], s["stress"][:, c])
            assert np.array_equal(g["stress_intensity"][:], s["sint"])
            assert np.array_equal(g["radius"][:], s["r"])
            assert np.array_equal(g["body"][:], s["body"])
            assert np.array_equal(g["state"][:], s["state"])
        assert h5["step_00000/state"][5] == STATE_INTACT and h5["step_00001/state"][5] == STATE_FREE
    assert len(np.unique(snapshots[2]["body"])) == 2 and np.abs(snapshots[2]["stress"]).max() > 0


def test_meshio_reads_the_series(tmp_path):
    meshio = pytest.importorskip("meshio")
    sim = _sim()
    series = XDMFSeries(tmp_path, "mca", single=True, compression="gzip")
    for _ in range(2):
        sim.run(3)
        series.write(sim)
    with meshio.xdmf.TimeSeriesReader(series.xdmf_path) as reader:
        points, cells = reader.read_points_cells()
        assert cells[0].type == "vertex" and len(cells[0].data) == len(sim.aut)
        assert reader.num_steps == 2
        t, point_data, _ = reader.read_data(1)
    assert t == pytest.approx(sim.time, rel=1e-15)
    assert np.array_equal(point_data["position"], sim.aut.x.astype(np.float32))
    assert np.array_equal(point_data["velocity"][:, :2], sim.aut.v.astype(np.float32))
    assert points.dtype == np.float32 and points.shape == (len(sim.aut), 2)


def test_bad_field_named(tmp_path):
    series = XDMFSeries(tmp_path)
    with pytest.raises(ValueError, match="'damage'.*expected \\(4,\\)"):
        series.write_frame(0.0, np.zeros((4, 2)), {"damage": np.zeros(3)})
    with pytest.raises(ValueError, match="shape \\(n, 2\\)"):
        series.write_frame(0.0, np.zeros((4, 3)), {})


def test_vtk_series_still_written(tmp_path):
    sim = _sim()
    vtk = VTKSeries(tmp_path, "mca")
    vtk.write(sim)
    vtk.write(sim)
    pvd = ET.parse(tmp_path / "mca.pvd").getroot()
    assert [d.get("file") for d in pvd.iter("DataSet")] == ["mca_00000.vtu", "mca_00001.vtu"]
    piece = ET.parse(tmp_path / "mca_00001.vtu").getroot().find(".//Piece")
    assert int(piece.get("NumberOfPoints")) == len(sim.aut)


JIT_SCRIPT = """
import logging
from mpi4py import MPI
import dolfinx.mesh, ufl
from continuum import compat
mine = logging.getLogger("user.study")
mine.setLevel(logging.INFO)
handler = logging.StreamHandler()
handler.setFormatter(logging.Formatter("%(levelname)s:%(name)s:%(message)s"))
mine.addHandler(handler)
mine.propagate = False
level = logging.getLogger().level
mesh = dolfinx.mesh.create_unit_square(MPI.COMM_WORLD, 2, 2)
V = compat.vector_space(mesh)
w = ufl.TestFunction(V)
compat.compile_form(ufl.inner(ufl.as_vector((1.0, 2.0)), w) * ufl.dx)
mine.info("user message after the compile")
print("root level before/after:", level, logging.getLogger().level, flush=True)
"""


@pytest.mark.parametrize("verbose", [False, True])
def test_jit_build_log_hidden_unless_verbose(tmp_path, verbose):
    """A first JIT compile (fresh FFCx/DOLFINx cache: $XDG_CACHE_HOME/fenics) prints no
    ``INFO:root`` lines, keeps the root logger's level and the user's own logger; with
    ``HYBRID_VERBOSE=1`` the build log (gcc command lines) is shown."""
    import os
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    env = {**os.environ, "XDG_CACHE_HOME": str(tmp_path / "cache"), "PYTHONPATH": str(root)}
    env.pop("HYBRID_VERBOSE", None)
    if verbose:
        env["HYBRID_VERBOSE"] = "1"
    out = subprocess.run([sys.executable, "-c", JIT_SCRIPT], env=env, cwd=tmp_path, capture_output=True,
                         text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    assert any((tmp_path / "cache" / "fenics").glob("*.c")), "no JIT compile happened"
    log = out.stdout + out.stderr
    info_root = [line for line in log.splitlines() if line.startswith("INFO:root")]
    assert "INFO:user.study:user message after the compile" in log
    if verbose:
        import dolfinx
        if tuple(int(p) for p in dolfinx.__version__.split(".")[:2]) >= (0, 6):
            pytest.skip(f"DOLFINx {dolfinx.__version__} logs no build commands (nothing to show)")
        assert len(info_root) >= 4 and any("gcc" in line or "cc " in line for line in info_root)
    else:
        assert info_root == [], info_root
        assert "root level before/after: 30 30" in log


def test_xdmf_appends_constant_bytes_per_frame(tmp_path):
    """The XDMF text grows by appending: every frame of the same automata count and fields adds the
    same number of bytes (frames 1 and 200 alike, nothing earlier is rewritten: the first 200 frames'
    bytes are unchanged by later ones), and the file parses as XDMF with all frames after each one
    (ElementTree against the HDF5 datasets, and meshio's TimeSeriesReader)."""
    try:
        import meshio
    except ImportError:
        meshio = None
    n = 6
    series = XDMFSeries(tmp_path, "mca")
    rng = np.random.default_rng(0)
    sizes = [series.xdmf_path.stat().st_size]
    for k in range(210):
        series.write_frame(1e-7 * k * (1 + 0.123 * k), rng.random((n, 2)),
                           {"velocity": rng.random((n, 2)), "body": np.zeros(n, np.int32),
                            **{f"f{c}": rng.random(n) for c in range(6)}})
        sizes.append(series.xdmf_path.stat().st_size)
        if k in (0, 1, 9, 199):
            head = series.xdmf_path.read_bytes()
            _check_xdmf(series.xdmf_path, series.h5_path, k + 1)
            if meshio is not None:
                with meshio.xdmf.TimeSeriesReader(series.xdmf_path) as reader:
                    reader.read_points_cells()
                    assert reader.num_steps == k + 1
                    assert reader.read_data(k)[1]["f0"].shape == (n,)
            if k == 199:
                head200 = head[:-len(XDMFSeries.TAIL)]
    growth = np.diff(sizes)
    assert len(set(growth.tolist())) == 1 and growth[0] > 0, set(growth.tolist())
    assert series.xdmf_path.read_bytes().startswith(head200)
    times = _check_xdmf(series.xdmf_path, series.h5_path, 210)
    assert times == [1e-7 * k * (1 + 0.123 * k) for k in range(210)]


def test_xdmf_append_refuses_foreign_tail(tmp_path):
    series = XDMFSeries(tmp_path, "mca")
    series.write_frame(0.0, np.zeros((2, 2)), {})
    with open(series.xdmf_path, "ab") as f:
        f.write(b"<!-- edited -->\n")
    with pytest.raises(ValueError, match="does not end with the closing tags"):
        series.write_frame(1.0, np.zeros((2, 2)), {})
