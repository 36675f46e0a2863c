"""Checkpoint / restart of the coupled model with the distributed MCA (hybrid/distributed_coupling.py,
hybrid/checkpoint.py; issues 11, 12): the hybrid Lamb model at 10 automata per S wavelength
(receivers at 2 and 3 wavelengths on both sides) and the FE strip under an MCA layer whose 2-rank
partition cuts the interface (tests/test_distributed_coupling.py), N steps + checkpoint + a freshly
built model + restart + N steps against 2N steps in one go: bitwise on one rank, within 1e-12 on
two ranks and across rank counts (1 -> 2, 2 -> 1); a rank-0-MCA CoupledModel checkpoint restarts
the distributed model and back (the same layout).

Run as a script (``python tests/test_distributed_checkpoint.py MODEL OUT CK1``) it is the driver of
the mpirun subprocesses."""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

HERE = Path(__file__).resolve()
ROOT = HERE.parents[1]
for p in (str(ROOT), str(HERE.parent)):
    if p not in sys.path:
        sys.path.insert(0, p)

pytest.importorskip("dolfinx")

from hybrid.checkpoint import checkpoint_info, read_checkpoint, write_checkpoint  # noqa: E402

N_STEPS = {"lamb": 120, "strip": 100, "breaking": 100}
"""N: checkpoint after N steps, comparison after 2N. Lamb: the wave reaches the MCA receivers at
about step 100 (4e-6 m at step 120, 7e-5 m at 240). Strip: the 1 cm pulse is in the MCA by step 60."""
REBUILD_AT = {"lamb": None, "strip": 50, "breaking": None}
"""Step at which the MCA contact list is rebuilt by hand (the strip's pulse moves no automaton by a
skin): the checkpoint is then taken after a rebuild (migration, repartition on 2 ranks). The
breaking strip (bonds break at 0.1 % pair strain, the break log on) loses 148 of 757 bonds by step
100 and 100 more by step 200, and rebuilds its contact list at about step 150."""
BUILD_KEYS = ("solid/node_xy",)
"""State keys describing the build (node coordinates: last bits depend on the partition)."""
PARTITION = "mca_partition/"
"""State keys of the MCA partition (boxes, counters): depend on the rank count."""


def build(name: str, distributed: bool = True):
    """The model ``name`` with the MCA distributed (DistributedCoupledModel) or on rank 0 (CoupledModel)."""
    from hybrid.coupling import CoupledModel
    from hybrid.distributed_coupling import DistributedCoupledModel, lamb_model
    if name == "lamb":
        from hybrid.verification import MPI_CHECK_AMPLITUDE
        return lamb_model(10, [2.0, 3.0], MPI_CHECK_AMPLITUDE, "distributed" if distributed else "rank0")[0]
    if name == "strip":
        import test_distributed_coupling as tdc
        return tdc.strip_model(DistributedCoupledModel if distributed else CoupledModel)
    if name == "breaking":
        return breaking_strip(DistributedCoupledModel if distributed else CoupledModel)
    raise ValueError(f"unknown model {name!r}")


def breaking_strip(cls):
    """tests/test_distributed_coupling.py's strip (1 cm pulse into the MCA layer) with bonds breaking
    at 0.1 % pair strain (``distance`` criterion) and the break log on."""
    import dataclasses
    from continuum.loads import Fixed
    from continuum.solver import ExplicitSolid
    from continuum.verification import ROCK
    from discrete.packing import Packing, lattice_points
    from hybrid import verification as hv
    from meshes.builders import rectangle
    import test_distributed_coupling as tdc
    w, h = tdc.STRIP["width"], tdc.STRIP["fe_height"]
    tm = rectangle(w, h, 1.0, origin=(0.0, -h), names={"top": "interface"}, structured=True)
    solid = ExplicitSolid(tm, ROCK, bcs=[Fixed("bottom")])
    packing = Packing(lattice_points("hex", 1.0, 0.0, w, 0.0, tdc.STRIP["mca_height"]), 1.0, 0, "hex")
    material = dataclasses.replace(hv.mca_material(ROCK), break_criterion="distance", break_threshold=1e-3)
    model = cls(solid, packing, [material], "interface")
    xy = solid.node_xy
    bump = 1e-2 * np.exp(-((xy[:, 0] - 15.0) / 3.0) ** 2) * (xy[:, 1] + h) / h
    solid.set_initial_displacement(np.stack([0.5 * bump, bump], axis=1))
    model.add_receivers(tdc.STRIP_RECEIVERS)
    if model.mca is not None:
        model.mca.enable_break_log()
    return model


def advance(model, name: str, n: int) -> None:
    """n coupled steps, a ledger row every 10th; the MCA contacts rebuilt at step REBUILD_AT."""
    for _ in range(n):
        if model.step_count == REBUILD_AT[name] and model.mca is not None:
            model.mca.rebuild_contacts()
        model.step(record_energy=model.step_count % 10 == 0)


def final(model) -> dict | None:
    """The state and the seismograms of both domains (rank 0; None elsewhere)."""
    state = model.state()
    seis = model.seismogram()
    if state is not None:
        state.update({"seismogram/u": seis["u"], "seismogram/v": seis["v"]})
    return state


def differences(a: dict, b: dict, rtol: float, common: bool = False) -> dict[str, float]:
    """Keys of a and b (``common``: of both) whose arrays differ: bitwise (rtol 0) or by more than
    rtol max|a| (max|a - b| / max|a| reported); build and partition keys left out."""
    keys = set(a) & set(b) if common else set(a) | set(b)
    out = {}
    for k in sorted(keys):
        if k in BUILD_KEYS or k.startswith(PARTITION):
            continue
        if k not in a or k not in b:
            out[k] = float("inf")
            continue
        x, y = np.asarray(a[k]), np.asarray(b[k])
        if x.shape != y.shape:
            out[k] = float("inf")
        elif rtol == 0.0 or x.dtype.kind not in "fc":
            if not np.array_equal(x, y):
                out[k] = float("nan")
        elif x.size:
            scale = float(np.max(np.abs(x)))
            err = float(np.max(np.abs(x - y)))
            if err > rtol * scale:
                out[k] = err / scale
    return out


def worst(a: dict, b: dict) -> float:
    """max over the float arrays of max|a - b| / max|a| (the measured difference)."""
    out = 0.0
    for k in set(a) & set(b):
        x, y = np.asarray(a[k]), np.asarray(b[k])
        if k in BUILD_KEYS or k.startswith(PARTITION) or x.dtype.kind != "f" or x.shape != y.shape or not x.size:
            continue
        scale = float(np.max(np.abs(x)))
        if scale > 0:
            out = max(out, float(np.max(np.abs(x - y))) / scale)
    return out


def save(path: Path, state: dict) -> None:
    np.savez(path, **{k.replace("/", "|"): v for k, v in state.items()})


def load(path: Path) -> dict:
    with np.load(path) as f:
        return {k.replace("|", "/"): f[k] for k in f.files}


# ---------------------------------------------------------------- mpirun driver
def driver(name: str, out: str, ck1_dir: str) -> None:
    """Under mpirun: the 2N run (``ref``), N steps + checkpoint ``<name>_n.h5`` (``at_n``), restarts
    from it (``restart``), from the one-rank distributed checkpoint (``from1``) and from the one-rank
    CoupledModel checkpoint (``from_rank0``), each continued N steps (their states right after the
    restart: ``<key>_at_n``). Rank 0 saves the states."""
    from mpi4py import MPI
    n, o, ck1 = N_STEPS[name], Path(out), Path(ck1_dir)
    saved = {}
    ref = build(name)
    advance(ref, name, 2 * n)
    saved["ref"] = final(ref)
    first = build(name)
    advance(first, name, n)
    write_checkpoint(first, o / f"{name}_n.h5")
    saved["at_n"] = first.state()
    slots = MPI.COMM_WORLD.gather(len(first.owned_slots))
    for key, path in (("restart", o / f"{name}_n.h5"), ("from1", ck1 / f"{name}_dist.h5"),
                      ("from_rank0", ck1 / f"{name}_rank0.h5")):
        model = build(name)
        read_checkpoint(model, path)
        saved[f"{key}_at_n"] = model.state()
        advance(model, name, n)
        saved[key] = final(model)
    if MPI.COMM_WORLD.rank == 0:
        for key, state in saved.items():
            save(o / f"{name}_{key}.npz", state)
        np.save(o / f"{name}_slots.npy", np.array(slots))


if __name__ == "__main__":
    driver(sys.argv[1], sys.argv[2], sys.argv[3])
    sys.exit(0)


# ---------------------------------------------------------------- tests
def _mpirun(n: int, *args: str, timeout: float = 300.0) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if not k.startswith(("OMPI_", "PMIX_", "PRTE_"))}
    env.update(OMPI_ALLOW_RUN_AS_ROOT="1", OMPI_ALLOW_RUN_AS_ROOT_CONFIRM="1", OMPI_MCA_rmaps_base_oversubscribe="1")
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    return subprocess.run(["mpirun", "-n", str(n), "--oversubscribe", sys.executable, str(HERE), *args], env=env,
                          capture_output=True, text=True, timeout=timeout)


def _one_rank(name: str, tmp: Path) -> dict:
    """One rank: the distributed and the rank-0 models, 2N in one go and N + checkpoint + restart + N."""
    n = N_STEPS[name]
    out = {}
    for distributed, tag in ((True, "dist"), (False, "rank0")):
        ref = build(name, distributed)
        advance(ref, name, 2 * n)
        out[f"ref_{tag}"] = final(ref)
        first = build(name, distributed)
        advance(first, name, n)
        out[f"ck_{tag}"] = write_checkpoint(first, tmp / f"{name}_{tag}.h5")
        out[f"at_n_{tag}"] = first.state()
    second = build(name)
    read_checkpoint(second, out["ck_dist"])
    advance(second, name, n)
    out["restart_dist"] = final(second)
    for source, target, key in (("rank0", True, "rank0_to_dist"), ("dist", False, "dist_to_rank0")):
        model = build(name, target)
        read_checkpoint(model, out[f"ck_{source}"])
        advance(model, name, n)
        out[key] = final(model)
    return out


@pytest.fixture(scope="module")
def lamb_one(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("dck_lamb")
    return tmp, _one_rank("lamb", tmp)


def test_one_rank_restart_is_bitwise(lamb_one):
    """2N == N + checkpoint + fresh model + restart + N on one rank, every state array bitwise (FE
    u, v, stress; automata and pairs; ledger; receiver records) and the seismograms of both domains;
    the wave has reached the MCA receivers (rows 2:)."""
    _, out = lamb_one
    ref, got = out["ref_dist"], out["restart_dist"]
    assert np.max(np.abs(ref["seismogram/u"][2:])) > 1e-5 * np.max(np.abs(ref["seismogram/u"][:2]))
    assert ref["coupling/ledger"].shape == (2 * N_STEPS["lamb"] // 10, 6)
    assert differences(ref, got, 0.0) == {}
    assert checkpoint_info(out["ck_dist"])["kind"] == "coupled"


def test_rank0_checkpoint_restarts_the_distributed_model_and_back(lamb_one):
    """The two models' states share their layout: a CoupledModel (MCA on rank 0) checkpoint continued
    by a DistributedCoupledModel, and the reverse, end bitwise at the uninterrupted run of the
    other model (one rank: the two paths are bitwise alike); the keys one model has and the other
    lacks are the serial engine's build constants and the distributed MCA's partition."""
    _, out = lamb_one
    ref_r, ref_d = out["ref_rank0"], out["ref_dist"]
    assert differences(ref_r, out["rank0_to_dist"], 0.0, common=True) == {}
    assert differences(ref_d, out["dist_to_rank0"], 0.0, common=True) == {}
    only_rank0 = {k for k in set(ref_r) - set(ref_d)}
    assert only_rank0 and all(k.startswith("mca/sim/") for k in only_rank0), only_rank0
    assert {k for k in set(ref_d) - set(ref_r)} == {PARTITION + k for k in ("boxes", "migrated", "repartitions")}


def _two_ranks(name: str, tmp: Path, ck1: Path) -> dict:
    proc = _mpirun(2, name, str(tmp), str(ck1))
    assert proc.returncode == 0, proc.stderr[-3000:]
    keys = ("ref", "at_n", "restart", "from1", "from_rank0", "restart_at_n", "from1_at_n", "from_rank0_at_n")
    return {k: load(tmp / f"{name}_{k}.npz") for k in keys}


def _check_storage(name: str, one: dict, two: dict, tmp: Path):
    """Rank-independent storage, state for state and bitwise (the partition keys aside): the 2-rank
    checkpoint read back on 2 ranks and on 1 rank, the 1-rank checkpoints (distributed and rank-0
    MCA, common keys) read on 2 ranks. Returns the 1-rank model restored from the 2-rank checkpoint."""
    assert differences(two["at_n"], two["restart_at_n"], 0.0) == {}
    assert differences(one["at_n_dist"], two["from1_at_n"], 0.0) == {}
    assert differences(one["at_n_rank0"], two["from_rank0_at_n"], 0.0, common=True) == {}
    model = build(name)
    read_checkpoint(model, tmp / f"{name}_n.h5")
    assert differences(two["at_n"], model.state(), 0.0) == {}
    return model


def _check_two_ranks(name: str, one: dict, two: dict, tmp: Path) -> dict[str, float]:
    """(b) 2 ranks: 2N == N + restart + N within 1e-12; (c) a 1-rank checkpoint (distributed or
    rank-0 MCA) continued on 2 ranks and the 2-rank checkpoint continued on 1 rank end within 1e-12
    of the uninterrupted 1-rank run. Returns the measured differences."""
    expected = one["ref_dist"]
    model = _check_storage(name, one, two, tmp)
    assert differences(two["ref"], two["restart"], 1e-12) == {}
    for key in ("from1", "from_rank0"):
        assert differences(expected, two[key], 1e-12) == {}, key
    advance(model, name, N_STEPS[name])
    back = final(model)
    assert differences(expected, back, 1e-12) == {}
    return {"2r restart vs 2r": worst(two["ref"], two["restart"]), "2r vs 1r": worst(expected, two["ref"]),
            "1r ck on 2r": worst(expected, two["from1"]), "rank0 ck on 2r": worst(expected, two["from_rank0"]),
            "2r ck on 1r": worst(expected, back)}


def test_two_ranks_and_across_rank_counts(lamb_one, tmp_path):
    """The Lamb model under mpirun -n 2 (the FE partition keeps its interface on one rank, the other
    rank owns free automata only): (b) and (c) of :func:`_check_two_ranks`."""
    ck1, one = lamb_one
    two = _two_ranks("lamb", tmp_path, ck1)
    measured = _check_two_ranks("lamb", one, two, tmp_path)
    print("lamb", measured)


def test_two_ranks_with_the_interface_cut(tmp_path):
    """The strip model (the 2-rank FE partition cuts the interface, node-automata on both ranks), the
    MCA contacts rebuilt at step 50 before the checkpoint at 100: (a) bitwise on one rank, (b), (c)."""
    ck1 = tmp_path / "ck1"
    one = _one_rank("strip", ck1)
    assert int(one["ref_dist"]["mca/sim/rebuilds"]) == 1
    assert np.max(np.abs(one["ref_dist"]["seismogram/u"][2:])) > 1e-4
    assert differences(one["ref_dist"], one["restart_dist"], 0.0) == {}
    assert differences(one["ref_rank0"], one["rank0_to_dist"], 0.0, common=True) == {}
    two = _two_ranks("strip", tmp_path, ck1)
    assert np.all(np.load(tmp_path / "strip_slots.npy") > 0)
    measured = _check_two_ranks("strip", one, two, tmp_path)
    print("strip", measured)


def test_a_state_of_another_model_is_refused(tmp_path):
    """load_state names what differs (receivers, dt, MCA interactions, automata count) before it
    changes anything; read_checkpoint refuses a model built at another resolution (signature)."""
    from hybrid.checkpoint import CheckpointError
    from hybrid.distributed_coupling import lamb_model
    model = build("lamb")
    advance(model, "lamb", 3)
    state = model.state()
    fresh = build("lamb")
    cases = [({k: v for k, v in state.items() if not k.startswith("coupling/receiver")}, "receivers differ"),
             ({**state, "coupling/dt": 2.0 * state["coupling/dt"]}, "dt = "),
             ({**state, "mca/sim/interactions": np.array([b"RigidSurface"])}, "interactions \\['RigidSurface'\\]"),
             ({**state, "mca/aut/x": state["mca/aut/x"][:-1]}, "automata")]
    for bad, match in cases:
        with pytest.raises(ValueError, match=match):
            fresh.load_state(bad)
    assert fresh.step_count == 0 and fresh.t == 0.0
    path = write_checkpoint(model, tmp_path / "lamb.h5")
    other = lamb_model(8, [2.0, 3.0], 1e6, "distributed")[0]
    with pytest.raises(CheckpointError, match="not built as the one checkpointed"):
        read_checkpoint(other, path)


def test_bond_breaks_and_the_break_log_across_a_restart(tmp_path):
    """The breaking strip: bonds break before and after the checkpoint at step 100 and the contact
    list is rebuilt after it; (a) 2N == N + restart + N bitwise on one rank, break log included, and
    the rank-0 model's checkpoint continued by the distributed one and back; on 2 ranks the storage
    checks of :func:`_check_storage` (break log included). Continued runs are not compared across
    partitions: the FE partition's round-off changes the step of a bond break by step 30 (the
    uninterrupted 2-rank run departs from the 1-rank one by 5e-5 of the energies at step 30 and
    O(1) at step 200, the rank-0-MCA CoupledModel alike), whatever the restart."""
    ck1 = tmp_path / "ck1"
    one = _one_rank("breaking", ck1)
    ref = one["ref_dist"]
    broken = (ref["mca/pairs/linked"] == 0) & (ref["mca/pairs/ever_linked"] == 1)
    before = int(np.sum(ref["mca/break_log/step"] < N_STEPS["breaking"]))
    assert before >= 50 and broken.sum() >= before + 50 and len(ref["mca/break_log/time"]) == broken.sum()
    assert int(ref["mca/sim/rebuilds"]) >= 1 and int(ref["mca/sim/break_log_enabled"]) == 1
    assert differences(ref, one["restart_dist"], 0.0) == {}
    assert differences(one["ref_rank0"], one["rank0_to_dist"], 0.0, common=True) == {}
    assert differences(ref, one["dist_to_rank0"], 0.0, common=True) == {}
    two = _two_ranks("breaking", tmp_path, ck1)
    _check_storage("breaking", one, two, tmp_path)
    assert int(two["at_n"]["mca/sim/break_log_enabled"]) == 1 and len(two["at_n"]["mca/break_log/time"]) >= 50
