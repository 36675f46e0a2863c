"""Near-linear set-up pieces (interface map, receiver location, sparse spin map), incremental
receiver histories and the scale bench entry."""
import json

import numpy as np
import pytest

pytest.importorskip("dolfinx")

from mpi4py import MPI

from continuum.loads import Fixed
from continuum.receivers import History, locate
from continuum.solver import ExplicitSolid
from continuum.verification import ROCK
from discrete.packing import Packing, lattice_points
from hybrid import subcycling_cases as sc
from hybrid import verification as hv
from hybrid.coupling import CoupledModel, build_interface_map
from meshes.builders import rectangle


@pytest.mark.parametrize("k", [1, 3])
def test_interface_map_places_every_automaton_on_its_facet(k):
    """Node-automata sit on the FE interface nodes; each other interface automaton is the
    interpolation w x_a + (1 - w) x_b of its two slots, w = 1 - s/k, and the map covers the row."""
    width = 8.0 * k
    tm = rectangle(width, 6.0, float(k), origin=(0.0, -6.0), names={"top": "interface"}, structured=True)
    solid = ExplicitSolid(tm, ROCK, bcs=[Fixed("bottom")])
    packing = Packing(lattice_points("hex", 1.0, 0.0, width - 0.5, 0.0, 4.0), 1.0, 0, "hex", period_x=width)
    imap = build_interface_map(solid, "interface", packing)
    nodes = solid.node_xy[np.abs(solid.node_xy[:, 1]) < 1e-9]
    nodes = nodes[nodes[:, 0] < width - 1e-9]
    assert imap.n_slots == len(nodes)
    assert np.allclose(np.sort(imap.slot_xy[:, 0]), np.sort(nodes[:, 0]), atol=1e-12)
    row = np.flatnonzero(np.abs(packing.centres[:, 1]) < 1e-9)
    assert np.array_equal(np.sort(imap.automata), np.sort(row))
    x = packing.centres[imap.automata].copy()
    xa, xb = imap.slot_xy[imap.slot_a].copy(), imap.slot_xy[imap.slot_b].copy()
    xb[:, 0] = xa[:, 0] + (xb[:, 0] - xa[:, 0]) - width * np.round((xb[:, 0] - xa[:, 0]) / width)
    w = imap.weight_a[:, None]
    gap = w * xa + (1 - w) * xb - x
    gap[:, 0] -= width * np.round(gap[:, 0] / width)
    assert np.abs(gap).max() < 1e-9
    assert set(np.round(k * (1 - imap.weight_a)).astype(int)) == set(range(k))


def test_locate_matches_the_scan_of_all_cells():
    """Located cells and barycentric weights equal those of a scan over every cell, and the
    weights interpolate the node coordinates back to the point."""
    tm = rectangle(7.0, 5.0, 0.37, origin=(0.0, 0.0))
    solid = ExplicitSolid(tm, ROCK)
    rng = np.random.default_rng(3)
    pts = rng.uniform([0.0, 0.0], [7.0, 5.0], size=(200, 2))
    pts[:3] = solid.node_xy[:3]
    rec = locate(pts, solid.cell_nodes, solid.node_xy, MPI.COMM_WORLD)
    assert np.array_equal(rec.index, np.arange(len(pts)))
    xy = solid.node_xy[solid.cell_nodes]
    for r, p in enumerate(pts):
        x0, x1, x2 = xy[:, 0], xy[:, 1], xy[:, 2]
        det = (x1[:, 0] - x0[:, 0]) * (x2[:, 1] - x0[:, 1]) - (x2[:, 0] - x0[:, 0]) * (x1[:, 1] - x0[:, 1])
        l1 = ((p[0] - x0[:, 0]) * (x2[:, 1] - x0[:, 1]) - (x2[:, 0] - x0[:, 0]) * (p[1] - x0[:, 1])) / det
        l2 = ((x1[:, 0] - x0[:, 0]) * (p[1] - x0[:, 1]) - (p[0] - x0[:, 0]) * (x1[:, 1] - x0[:, 1])) / det
        lam = np.stack([1.0 - l1 - l2, l1, l2], axis=1)
        best = int(np.argmax(lam.min(axis=1)))
        assert lam[best].min() >= -1e-10
        assert np.array_equal(rec.nodes[r], solid.cell_nodes[best])
        assert np.allclose(rec.weights[r], lam[best], rtol=0, atol=1e-14)
    assert np.allclose(np.einsum("rk,rkc->rc", rec.weights, solid.node_xy[rec.nodes]), pts, atol=1e-12)


LOCATE_TWO_RANKS = """
import json
import numpy as np
from mpi4py import MPI
from continuum.receivers import locate
comm = MPI.COMM_WORLD
xy = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
cells = np.array([[0, 1, 2]] if comm.rank == 0 else [[0, 2, 3]], dtype=np.int32)
rec = locate(np.array([[0.5, 0.5 + 1e-12], [0.5, 0.5 - 1e-12]]), cells, xy, comm)
rows = comm.gather([comm.rank, rec.index.tolist(), rec.weights.min(axis=1).tolist()], root=0)
if comm.rank == 0:
    print(json.dumps(rows))
"""


@pytest.mark.mpi
def test_locate_gives_a_point_to_the_rank_whose_cell_holds_it():
    """2 ranks, one triangle each, sharing the diagonal of the unit square: a point 1e-12 above the
    diagonal is within ``tol`` of rank 0's triangle but inside rank 1's, and rank 1 owns it (with
    the lowest rank winning, rank 0 interpolated it with a weight of -1e-12: on a 2-rank Lamb study
    the far FE receiver sat 1e-11 off the 1-rank seismogram); the point 1e-12 below goes to rank 0."""
    from continuum.verification import mpirun
    proc = mpirun(2, LOCATE_TWO_RANKS, timeout=120)
    assert proc.returncode == 0, proc.stderr[-3000:]
    rows = json.loads(proc.stdout.strip().splitlines()[-1])
    assert [(rank, owned) for rank, owned, _ in rows] == [(0, [1]), (1, [0])], rows
    assert [len(w) for _, _, w in rows] == [1, 1], rows
    assert min(min(w) for _, _, w in rows) >= 0.0, rows


def test_sparse_spin_matrix_is_the_slot_part_of_the_spin():
    """With velocity only on the interface nodes, the interior spin vanishes and the sparse slot
    matrix M gives the area-averaged FE spin of the node-automata (the G v of the common step)."""
    model = sc.layered_model(ROCK, 2, "small", substeps=2, subcycling="respa")
    s = model.solid
    rng = np.random.default_rng(1)
    v_slot = rng.standard_normal((model.map.n_slots, 2))
    s.v.x.array[:] = 0.0
    s.v.x.array.reshape(-1, 2)[model.nodes] = v_slot[model.node_slots]
    assert np.allclose(model._interior_spin(), 0.0, atol=1e-15)
    spin = model._spin_matrix @ v_slot.ravel()
    assert np.allclose(spin, model._spin_partial(), rtol=1e-13, atol=1e-13 * np.abs(spin).max())
    assert model._spin_matrix.nnz <= 2 * model.map.n_slots * 4 * 3


def test_history_grows_truncates_and_resets():
    h = History((2,), capacity=2)
    rows = np.arange(14.0).reshape(7, 2)
    for r in rows:
        h.append(r)
    assert len(h) == 7 and np.array_equal(h.array(), rows)
    h.truncate(3)
    h.append([-1.0, -2.0])
    assert np.array_equal(h.array(), np.vstack([rows[:3], [[-1.0, -2.0]]]))
    h.reset(rows[::-1])
    assert np.array_equal(h.array(), rows[::-1])
    with pytest.raises(ValueError, match="capacity"):
        History((), capacity=0)


def test_coupled_seismogram_is_the_per_step_state_beyond_the_first_buffer():
    """More steps than the history's first buffer: the FE receiver on a node records that node's
    displacement u^n each step and the MCA receiver its automaton's displacement ``aut.u``
    (discrete/THEORY.md T17)."""
    width, height = 6.0, 6.0
    tm = rectangle(width, height, 1.0, origin=(0.0, -height), names={"top": "interface"}, structured=True)
    solid = ExplicitSolid(tm, ROCK, bcs=[Fixed("bottom")])
    packing = Packing(lattice_points("hex", 1.0, 0.0, width - 0.5, 0.0, 4.0), 1.0, 0, "hex", period_x=width)
    model = CoupledModel(solid, packing, [hv.mca_material(ROCK)], "interface")
    solid.set_initial_displacement(1e-6 * np.sin(solid.node_xy[:, [1, 0]]))
    node = int(np.argmin(np.linalg.norm(solid.node_xy - [3.0, -3.0], axis=1)))
    aut = int(np.argmin(np.linalg.norm(packing.centres - [2.5, 2.6], axis=1)))
    model.add_receivers([solid.node_xy[node], packing.centres[aut]])
    u_node, u_aut = [], []
    for _ in range(300):
        u_node.append(solid.u.x.array.reshape(-1, 2)[node].copy())
        u_aut.append(model.mca.aut.u[aut].copy())
        model.step()
    seis = model.seismogram()
    assert seis["u"].shape == (2, 300, 2)
    assert np.allclose(seis["u"][0], u_node, rtol=0, atol=1e-12 * np.abs(u_node).max())
    assert np.allclose(seis["u"][1], u_aut, rtol=0, atol=1e-12 * np.abs(u_aut).max())
    assert np.abs(seis["u"][1]).max() > 0


def test_scale_runs_report_setup_parts_memory_and_growth():
    """Two small widths, each in its own process: set-up parts, memory per automaton and the growth
    figures the bench reports."""
    from hybrid.scale import run_sizes
    r = run_sizes([24, 48], n_steps=2, repeats=1, timeout=600)
    runs = r["scale_runs"]
    assert all("error" not in run for run in runs), runs
    for run, width in zip(runs, (24, 48)):
        assert run["automata"] == len(lattice_points("hex", 1.0, 0.0, width - 0.5, 0.0, 450.0))
        for key in ("mesh", "fe_solid", "packing", "coupled_model", "coupled_model/interface_map",
                    "coupled_model/overlap_check", "coupled_model/mca_build"):
            assert run["setup_parts_s"][key] >= 0.0
        assert run["peak_rss_bytes"] > run["rss_before_model_bytes"] > 0
        assert run["bytes_per_automaton"] > 0 and run["coupled_step_ms"] > 0
    (growth,) = r["scale_growth_over_linear"].values()
    assert growth["automata_ratio"] == pytest.approx(runs[1]["automata"] / runs[0]["automata"])
    assert set(growth) >= {"setup_s", "coupled_step_ms", "mesh", "peak_rss_bytes"}
