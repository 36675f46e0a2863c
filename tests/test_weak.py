"""Bench entries of issue 11: weak scaling on 1, 2 and 4 ranks (hybrid/weak.py, each rank count in
its own mpirun, 4 oversubscribed), the x-strip FE partition it uses, and the size-factor keys of
the distributed coupled bench; quick sizes, no timing asserts."""
import os
from pathlib import Path

import numpy as np
import pytest
from mpi4py import MPI

from continuum import compat
from discrete.packing import lattice_points
from hybrid import weak
from meshes.builders import rectangle, x_strip_owner

def test_x_strip_owner_wraps_rank_zero_across_the_seam():
    owner = x_strip_owner(10.0, 40.0)
    x = np.array([[10.1, 0.0], [49.9, 0.0], [14.9, 0.0], [15.1, 0.0], [25.1, 0.0], [44.9, 0.0], [45.1, 0.0]])
    assert owner(x, 4).tolist() == [0, 0, 0, 1, 2, 3, 0]
    assert owner(x, 1).tolist() == [0] * 7


def test_x_strips_mesh_is_the_same_mesh():
    """One rank: the strip partition changes nothing but the partitioner (same cells, same area)."""
    a = rectangle(8.0, 4.0, 1.0, MPI.COMM_SELF, structured=True)
    b = rectangle(8.0, 4.0, 1.0, MPI.COMM_SELF, structured=True, x_strips=True)
    na, nb = (m.mesh.topology.index_map(2).size_local for m in (a, b))
    assert na == nb == 64
    assert sorted(a.groups) == sorted(b.groups)
    assert np.allclose(np.sort(a.mesh.geometry.x[:, 0]), np.sort(b.mesh.geometry.x[:, 0]))


def strip_partition_to_file(path: str, cell: str) -> None:
    """Each rank's owned and ghost cells of the 8 x 4 (h = 1) x-strip rectangle, as the strip (rank)
    ``x_strip_owner`` gives their centroids; written by rank 0 (.npz)."""
    comm = MPI.COMM_WORLD
    mesh = rectangle(8.0, 4.0, 1.0, comm, structured=True, cell=cell, x_strips=True).mesh
    n_owned = mesh.topology.index_map(2).size_local
    centroids = mesh.geometry.x[compat.geometry_dofmap(mesh)][:, :, :2].mean(axis=1)
    strip = x_strip_owner(0.0, 8.0)(centroids, comm.size)
    parts = comm.gather((strip[:n_owned], strip[n_owned:]), root=0)
    if comm.rank == 0:
        np.savez(path, **{f"{kind}{r}": part[i] for r, part in enumerate(parts) for i, kind in enumerate(("owned", "ghost"))})


@pytest.mark.mpi
@pytest.mark.parametrize("cell, n_cells", [("triangle", 64), ("quadrilateral", 32)])
def test_two_rank_x_strip_mesh_puts_every_cell_on_its_strip_rank(tmp_path, cell, n_cells):
    """``mpirun -n 2``: every owned cell's centroid is in its rank's strip (x_strip_owner), all cells
    are owned once, and the ghosts are the other strip's cells across the two cuts x = 2, 6 (one per
    cut facet: 2 cuts x 4 facets)."""
    from continuum.verification import mpirun
    here = str(Path(__file__).resolve().parent)
    path = tmp_path / "strips.npz"
    proc = mpirun(2, f"import sys; sys.path.insert(0, {here!r}); from test_weak import strip_partition_to_file as f; "
                     f"f({str(path)!r}, {cell!r})", timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    with np.load(path) as d:
        for r in (0, 1):
            assert np.all(d[f"owned{r}"] == r) and np.all(d[f"ghost{r}"] == 1 - r)
            assert len(d[f"ghost{r}"]) == 2 * 4
        assert len(d["owned0"]) + len(d["owned1"]) == n_cells
        assert len(d["owned0"]) == len(d["owned1"])


def test_mpirun_command_oversubscribes_only_beyond_the_cores(monkeypatch):
    monkeypatch.setenv(weak.OPTIONS_VARIABLE, "--bind-to none")
    env = weak.launch_environment()
    cmd, over = weak.mpirun_command(4, 2, env)
    assert over and cmd[-1] == "--oversubscribe" and cmd[1:5] == ["--bind-to", "none", "-n", "4"]
    cmd, over = weak.mpirun_command(2, 2, env)
    assert not over and "--oversubscribe" not in cmd
    assert env["PYTHONPATH"].split(os.pathsep)[0] == str(weak.Path(weak.__file__).resolve().parents[1])
    with pytest.raises(ValueError, match="ranks"):
        weak.mpirun_command(0, 2, env)


def test_weak_scaling_runs_on_1_2_4_ranks_and_reports_well_formed_json():
    r = weak.run_ranks((1, 2, 4), quick=True, n_steps=2, repeats=3, timeout=600)
    runs = r["weak_runs"]
    assert all("error" not in run for run in runs), [run.get("error") for run in runs]
    base = runs[0]
    cores = r["weak_cores"]
    for run, k in zip(runs, (1, 2, 4)):
        assert run["ranks"] == k == run["width_factor"] == len(run["automata_per_rank"])
        assert run["oversubscribed"] == (k > cores) == r["weak_oversubscribed"][str(k)]
        assert len(run["load_average_1min_before_after"]) == 2
        assert run["automata"] == k * base["automata"] == sum(run["automata_per_rank"])
        assert run["interface_nodes"] == k * base["interface_nodes"]
        assert run["fe_dofs"] == 2 * (40 * k + 1) * (100 + 1)  # quick bench FE block 40 k x 100, h = 1
        lo, hi = run["step_ms_range"]
        assert len(run["step_ms_all"]) == 3 and 0 < lo <= run["step_ms"] <= hi
        assert run["mca_imbalance"] == pytest.approx(max(run["automata_per_rank"]) * k / run["automata"] - 1)
        assert r["weak_efficiency"][str(k)] == pytest.approx(base["step_ms"] / run["step_ms"])
    assert r["weak_efficiency"]["1"] == 1.0


def test_size_factor_keys_of_the_distributed_bench():
    from hybrid.bench import distributed_coupled_step
    one = distributed_coupled_step(quick=True, repeats=1)
    two = distributed_coupled_step(quick=True, repeats=1, size_factor=2)
    assert one["dcouple_size_factor"] == 1 and two["dcouple2x_size_factor"] == 2
    assert not [k for k in two if not k.startswith("dcouple2x_")]
    assert two["dcouple2x_automata"] == 2 * one["dcouple_automata"]
    assert two["dcouple2x_interface_nodes"] == 2 * one["dcouple_interface_nodes"]


def test_dcouple4x_on_two_ranks_gives_the_2_rank_efficiency_at_4x(tmp_path):
    """``mpirun -n 2 python -m hybrid bench --only dcouple4x --quick``: 4x the quick bench (x-strip
    FE partition, the periodic seam on one rank), the 1-rank reference and the efficiency."""
    import json

    from continuum.verification import mpirun
    out = tmp_path / "b.json"
    proc = mpirun(2, f"import sys; from hybrid.cli import main; sys.exit(main(['bench', '--only', 'dcouple4x', "
                     f"'--quick', '--json', {str(out)!r}]))", timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    r = json.loads(out.read_text())
    assert r["dcouple4x_ranks"] == 2 and r["dcouple4x_size_factor"] == 4
    assert r["dcouple4x_fe_partition"] == "x strips"
    assert r["dcouple4x_automata"] == 4 * len(lattice_points("hex", 1.0, 0.0, 39.5, 0.0, 100.0))
    assert r["dcouple4x_fe_dofs"] == 2 * (160 + 1) * (100 + 1)
    assert r["dcouple4x_step_ms_1rank"] > 0 and r["dcouple4x_step_ms"] > 0
    lo, hi = r["dcouple4x_parallel_efficiency_range"]
    assert lo <= r["dcouple4x_parallel_efficiency"] <= hi
    assert 0.0 <= r["dcouple4x_mca_imbalance"] < 0.2


def test_coupled_step_reports_each_model_timed_after_the_other():
    from hybrid.bench import coupled_step
    r = coupled_step(quick=True, repeats=2)
    c, f, m = r["hybrid_step_ms"], r["hybrid_fe_step_after_mca_ms"], r["hybrid_mca_step_after_fe_ms"]
    assert f > 0 and m > 0
    assert r["coupling_overhead_fraction_after_other"] == pytest.approx((c - f - m) / c)
    lo, hi = r["coupling_overhead_fraction_after_other_range"]
    assert lo <= r["coupling_overhead_fraction_after_other_median"] <= hi
