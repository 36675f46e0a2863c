"""The rough friction study with the distributed MCA (issue 11): ``friction_study.run("tiny", ...,
mca_parallel="distributed")`` (hybrid.distributed_coupling.DistributedCoupledModel, node automata on
their FE node's rank) against ``mca_parallel="rank0"`` (CoupledModel, the MCA serial on rank 0) under
``mpirun -n 2``, same FE partition. The driver runs inside mpirun; the test compares.

The two engines add the coupling and pair sums in another order, so the runs agree to round-off
only until a bond breaks one step earlier in one of them; after that the slide is chaotic (the
rough contact and the breaks amplify a 1e-15 change). Measured (2 ranks, x-strip FE partition):
the first 11 of 98 breaks equal in step, pair and energy, drive force, ledger and interface series
within 1e-10 of their amplitudes up to the 12th. After the divergence the slide statistics are printed,
not compared (``STATISTICS``)."""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent

STATISTICS = ("mu_mean", "mu_interface_mean", "real_contact_fraction_mean", "bond_breaks", "mean_normal_force")
"""Slide statistics (rough_metrics) printed for both engines, not compared: after the runs diverge the
tiny slide (one period, a few contact spots) is chaotic. Five rank-0 runs on 2 ranks with the pressure
scaled by 1 + k 1e-15 spread by 17% in mu, 17% in A_r / W, 18% in the break count (81-131) and 2.6% in
the mean normal force (227-240 kN/m against p W = 240 kN/m) on DOLFINx 0.5, while the Debian 13 leg
(DOLFINx 0.9, another FE partition) gave 53 and 106 breaks and 268 and 231 kN/m for rank0 and
distributed: no band set from such samples bounds a chaotic run. The exact comparison up to the
divergence is the test of the distributed engine; after it, what holds for any trajectory."""


def mpirun(n: int, call: str, timeout: float = 240.0) -> subprocess.CompletedProcess:
    """``python -c`` of ``call`` (a driver of this file) under ``mpirun -n n`` in a clean environment."""
    env = {k: v for k, v in os.environ.items() if not k.startswith(("OMPI_", "PMIX_", "PRTE_"))}
    env.update(OMPI_ALLOW_RUN_AS_ROOT="1", OMPI_ALLOW_RUN_AS_ROOT_CONFIRM="1", OMPI_MCA_rmaps_base_oversubscribe="1")
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    code = f"import sys; sys.path.insert(0, {str(HERE)!r}); import test_rough_friction_distributed as t; t.{call}"
    return subprocess.run(["mpirun", "-n", str(n), "--oversubscribe", sys.executable, "-c", code], env=env,
                          capture_output=True, text=True, timeout=timeout)


STATS = ("mu_mean", "mu_interface_mean", "real_contact_fraction_mean", "bond_breaks", "mean_normal_force",
         "automata_count_change",
         "automata_mass_rel_change", "bulk_plus_debris_mass_rel_error", "energy_balance_rel_error")


def run_both(path: str) -> None:
    """Driver (inside mpirun): the tiny study with the distributed MCA (streamed into ``path/out``,
    two XDMF frames) and with the MCA on rank 0 (in memory); rank 0 saves both runs' histories and
    statistics to ``path/<mode>.npz`` and the wall times to ``path/times.json``."""
    import time

    from mpi4py import MPI

    from hybrid import friction_study as F
    from hybrid.rough_sliding import rough_metrics
    times = {}
    for mode, out in (("distributed", Path(path) / "out"), ("rank0", None)):
        t = time.perf_counter()
        res = F.run("tiny", out, frames=2, paraview=out is not None, mca_parallel=mode)
        times[mode] = time.perf_counter() - t
        if MPI.COMM_WORLD.rank == 0:
            m = rough_metrics(res)
            np.savez(Path(path) / f"{mode}.npz", ledger=res["ledger"], slide_start=res["slide_start"],
                     **{f"interface_{k}": v for k, v in res["interface"].items()},
                     **{f"drive_{k}": v for k, v in res["drive"].items()},
                     **{f"breaks_{k}": v for k, v in res["breaks"].items()},
                     **{f"stat_{k}": m[k] for k in STATS})
    if MPI.COMM_WORLD.rank == 0:
        (Path(path) / "times.json").write_text(json.dumps(times))


def run_rank0(path: str) -> None:
    """Driver (inside mpirun): the tiny study with the MCA on rank 0; rank 0 saves its ledger,
    drive series and break log to ``path``."""
    from mpi4py import MPI

    from hybrid import friction_study as F
    res = F.run("tiny", None, mca_parallel="rank0")
    if MPI.COMM_WORLD.rank == 0:
        np.savez(path, ledger=res["ledger"], **{f"drive_{k}": v for k, v in res["drive"].items()},
                 **{f"breaks_{k}": v for k, v in res["breaks"].items()})


def _load(path) -> dict:
    with np.load(path) as d:
        return {k: d[k] for k in d.files}


def _rel(a: np.ndarray, b: np.ndarray) -> float:
    """Largest |a - b| over the largest |a| (0 for empty arrays)."""
    return float(np.abs(a - b).max() / max(np.abs(a).max(), 1e-300)) if len(a) else 0.0


def test_bad_mca_parallel_names_the_choices():
    from hybrid import friction_study as F
    from hybrid.rough_sliding import rough_model, rough_run
    for fn in (rough_model, rough_run, F.run):
        with pytest.raises(ValueError, match=r"mca_parallel = 'gpu' is not one of \['rank0', 'distributed'\]"):
            fn("tiny", mca_parallel="gpu")
    with pytest.raises(ValueError, match="run_sweep: mca_parallel"):
        F.run_sweep("pressure", [1e6], mca_parallel="threads")


@pytest.mark.mpi
def test_tiny_study_distributed_equals_rank0_until_the_breaks_diverge(tmp_path):
    """2 ranks, same FE partition: the distributed MCA's drive force (every step), ledger and
    interface series (N, F_t, A_r) within 1e-10 of the rank-0 run's amplitudes up to the first
    bond break logged differently (step, pair, or energy beyond 1e-10 of the largest), which comes
    after at least one common break; after it (``STATISTICS``): breaks going on, automata count and
    mass conserved, energy balance within 1%. Outputs of the distributed run:
    the streamed break log read back, two XDMF automata frames with the bond state."""
    proc = mpirun(2, f"run_both({str(tmp_path)!r})")
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    d, r = _load(tmp_path / "distributed.npz"), _load(tmp_path / "rank0.npz")
    assert len(d["drive_t"]) == len(r["drive_t"]) and np.array_equal(d["drive_t"], r["drive_t"])
    key = lambda x: np.column_stack([x["breaks_step"], x["breaks_i"], x["breaks_j"]])
    kd, kr = key(d), key(r)
    n = min(len(kd), len(kr))
    scale = max(np.abs(r["breaks_energy"]).max(), 1e-300)
    same = np.all(kd[:n] == kr[:n], axis=1) & (np.abs(d["breaks_energy"][:n] - r["breaks_energy"][:n]) <= 1e-10 * scale)
    common = int(np.argmin(same)) if not same.all() else n
    assert common >= 1, "the runs differ already at the first bond break"
    t_div = min([x["breaks_time"][common] for x in (d, r) if common < len(x["breaks_time"])], default=np.inf)
    t_div -= 1.5 * (r["drive_t"][1] - r["drive_t"][0])
    print(f"equal breaks: {common} of {len(kr)} (rank0) / {len(kd)} (distributed), up to t = {t_div:.6e} s")
    early = r["drive_t"] < t_div
    assert _rel(r["drive_force"][early], d["drive_force"][early]) < 1e-10
    led = r["ledger"][:, 0] < t_div
    for c in range(1, r["ledger"].shape[1]):
        assert _rel(r["ledger"][led, c], d["ledger"][led, c]) < 1e-10, c
    rows = r["interface_time"] < t_div
    for name in ("N", "F_t", "A_r"):
        assert _rel(r[f"interface_{name}"][rows], d[f"interface_{name}"][rows]) < 1e-10, name
    for name in STATISTICS:
        print(f"{name}: rank0 {float(r[f'stat_{name}']):.6g}, distributed {float(d[f'stat_{name}']):.6g}")
    assert min(len(kd), len(kr)) > common, "no bond breaks after the divergence"
    assert int(d["stat_automata_count_change"]) == 0
    assert float(d["stat_automata_mass_rel_change"]) < 1e-12
    assert float(d["stat_bulk_plus_debris_mass_rel_error"]) < 1e-12
    assert abs(float(d["stat_energy_balance_rel_error"])) < 0.01
    out = tmp_path / "out"
    from hybrid.streams import read_break_log
    assert np.array_equal(read_break_log(out)["energy"], d["breaks_energy"])
    import h5py
    assert (out / "mca.xdmf").read_text().count('GridType="Uniform"') == 2
    with h5py.File(out / "mca.h5", "r") as h5:
        frames = sorted(g for g in h5 if g.startswith("step_"))
        assert len(frames) == 2 and len(h5[frames[-1]]["position"]) == len(h5[frames[0]]["position"])
        state = h5[frames[-1]]["state"][()]
        assert set(np.unique(state)) <= {0, 1, 2} and np.any(state > 0)
    print("wall times (s):", (tmp_path / "times.json").read_text())


@pytest.mark.mpi
def test_tiny_study_on_two_ranks_repeats_bit_for_bit(tmp_path):
    """Two separate ``mpirun -n 2`` runs of the tiny study give the same ledger, drive series and
    break log bit for bit: the sliding models' FE partition (x strips) is the same on every run. With
    DOLFINx 0.5's graph partitioner (PT-SCOTCH) the partition varies from run to run, and two runs
    differed from step 3 on (1e-21) and split at the 6th bond break."""
    runs = []
    for k in range(2):
        proc = mpirun(2, f"run_rank0({str(tmp_path / f'run{k}.npz')!r})")
        assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
        runs.append(_load(tmp_path / f"run{k}.npz"))
    a, b = runs
    assert a.keys() == b.keys() and len(a["breaks_step"]) > 5
    for name in a:
        assert a[name].shape == b[name].shape and np.array_equal(a[name], b[name]), name
