"""Checkpoint / restart (hybrid/checkpoint.py, issue 12): 2N steps in one go against N steps,
checkpoint, a freshly built model, restart, N steps; on one rank bitwise, on two ranks and across
rank counts within 1e-12; a run killed by SIGKILL while it writes a checkpoint restarts from the
previous one.

Run as a script (``python tests/test_checkpoint.py MODE ...``) it is the driver of the mpirun and
SIGKILL subprocesses."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

HERE = Path(__file__).resolve()
ROOT = HERE.parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from hybrid.checkpoint import (CheckpointError, Checkpointer, checkpoint_info, latest_checkpoint,  # noqa: E402
                               list_checkpoints, read_checkpoint, write_checkpoint)

N_STEPS = {"vibration": 40, "sliding": 200, "mca": 200, "q1": 150}
"""N: the checkpoint after N steps, the comparison after 2N. Sliding: the drive starts at step 93,
bonds break from step ~180 to ~250, the contact list is rebuilt at ~300 (with a checkpoint at
200: breaks, slips and a rebuild on both sides of it). MCA: bonds break from the start (random
initial velocities) and from step ~150 to ~230 under the pressed block; 3 contact-list rebuilds."""


# ---------------------------------------------------------------- the three models
VIBRATION_DT = 3.5e-4
"""Common step of the vibration model, given (the default, 0.5 x the FE stable step 3.67e-4 s... is a
minimum over cells whose last bits depend on the partition)."""


def vibration_model(amplitude: float = 0.1):
    """(i) Coupled FE column + periodic MCA layer, k = 2, band sub-cycling ("auto": 2 sub-steps),
    receivers in both domains, released from a smooth displacement of ``amplitude`` (hybrid/subcycling_cases.py).
    The FE receivers lie inside cells, off the mesh lines: gmsh's node coordinates carry errors of
    ~1e-11 m, so a point on a mesh line is interpolated in whichever of its two cells the partition
    owns, a rank-count dependence of 1e-12 relative that is not the checkpoint's."""
    from continuum.verification import ROCK
    from hybrid import subcycling_cases as sc
    model = sc.layered_model(ROCK, 2, "small", substeps="auto", dt=VIBRATION_DT)
    g = sc.GEOMETRIES["small"]
    width, fe_h, mca_h = g["n_columns"] * 2, g["fe_height_d"], g["mca_height_d"]
    s = model.solid

    def field(xy):
        shape = np.sin(np.pi * (xy[:, 1] + fe_h) / (2 * (fe_h + mca_h)))
        return amplitude * np.stack([0.25 * np.sin(2 * np.pi * xy[:, 0] / width) * shape, shape], axis=1)

    s.set_initial_displacement(field(s.node_xy))
    if model.mca is not None:
        free = np.setdiff1d(np.arange(len(model.packing)), model.map.automata)
        model.mca.aut.x[free] = model.packing.centres[free] + field(model.packing.centres[free])
        model.mca.rebuild_contacts()
    model.add_receivers([(0.6, -6.3), (2.7, -0.6), (0.5 * width, 0.5 * mca_h)])
    return model


def sliding_model():
    """(ii) Slider pressed (100 MPa) on a flat layer and pulled by an FE SpringDrive (hybrid/sliding.py at
    8 columns), bonds breaking at 0.8 GPa stress intensity (hybrid/rough_sliding.wear_material), Coulomb
    friction between the bodies, the break log on."""
    from hybrid.rough_sliding import wear_material
    from hybrid.sliding import sliding_model as build
    model, _ = build(8, 3, 4, 3, pressure=100e6, speed=50.0, material=wear_material(break_stress=0.8e9),
                     press_transits=0.5)
    if model.mca is not None:
        model.mca.enable_break_log()
    return model


def mca_model(threshold: float = 150e6, speed: float = 5.0, agitation: float = 3.0):
    """(iii) Pure MCA: a jittered hexagonal block (bottom fixed, random initial velocities of
    ``agitation`` m/s rms, bonds breaking at 150 MPa normal stress) pressed by a rigid block at 5 m/s with rate-and-state friction, the block pulled along x by
    a spring drive (its free x motion), the break log on."""
    from discrete import packing as P
    from discrete.drives import SpringDrive
    from discrete.friction import ContactLaw, RateState
    from discrete.materials import Material
    from discrete.rigid import RigidSurface
    from discrete.simulation import Simulation
    d = 1e-3
    mat = Material(name="m", density=7800.0, young=200e9, poisson=0.3, friction=0.3,
                   damping_normal=(0.05 * 7800 * 5500, 0.0), damping_shear=(0.05 * 7800 * 3200, 0.0),
                   break_criterion="normal-stress", break_threshold=threshold)
    sim = Simulation(P.box(16 * d, 8 * d, d, jitter=0.01), [mat], skin=0.1)
    sim.enable_break_log()
    y = sim.aut.x[:, 1]
    sim.fix(np.flatnonzero(y < y.min() + 0.25 * d))
    free = np.flatnonzero(y >= y.min() + 0.25 * d)
    sim.aut.v[free] = np.random.default_rng(1).normal(0.0, agitation, (len(free), 2))
    law = RateState(mu0=0.6, a=0.01, b=0.015, d_c=1e-6, v0=1e-6, theta0=5e-6)
    block = RigidSurface.line((0.0, float(y.max()) + 0.5 * d), (0.0, -1.0), ContactLaw(rate_state=law, damping_normal=1e7),
                              velocity=(None, -speed), mass=1.0, name="block")
    sim.add_interaction(block)
    sim.add_interaction(SpringDrive(1e7, 2.0, (1.0, 0.0), surface=block))
    return sim


def q1_plastic_solid():
    """An FE-only model: Wilkins plastic Q1 block (yield 50 MPa, hardening, artificial viscosity,
    updated Lagrangian), bottom fixed, a ramped compressive traction on the top, a SpringDrive shearing
    it, receivers inside cells."""
    from continuum.loads import Fixed, SpringDrive, Traction
    from continuum.materials import ArtificialViscosity, WilkinsPlastic
    from continuum.solver import ExplicitSolid
    from meshes.builders import rectangle
    tm = rectangle(1.0, 0.6, 0.1, structured=True, cell="quadrilateral")
    mat = WilkinsPlastic(E=70e9, nu=0.3, rho=2700.0, yield_stress=50e6, hardening=1e9)
    solid = ExplicitSolid(tm, mat, bcs=[Fixed("bottom"), Traction("top", lambda t: (0.0, -2e8 * min(1.0, t / 5e-5))),
                                        SpringDrive("top", 0, 1e9, 20.0, damping=1e4)],
                          viscosity=ArtificialViscosity(), large_deformation=True)
    solid.add_receivers([(0.33, 0.27), (0.71, 0.53)])
    return solid


BUILDERS = {"vibration": vibration_model, "sliding": sliding_model, "mca": mca_model, "q1": q1_plastic_solid}
CONTINUED = ("vibration",)
"""Models whose two-rank runs are continued after the restart and compared (b, c). Not the sliding one:
DOLFINx partitions its two-block periodic mesh differently from one build to the next (the vibration
column always alike), so two 2-rank runs differ by round-off, and its bond breaks, thresholds, turn that
into O(1) differences within the window (measured: 1 vs 2 ranks uninterrupted O(1) at step 400; a
one-rank checkpoint continued on 2 ranks 5e-12 at step 400), whatever the restart. Its checkpoints
are checked on two ranks state for state, bitwise."""


def advance(model, n: int) -> None:
    """n steps; a ledger row every 10th step (coupled models)."""
    from discrete.simulation import Simulation
    for _ in range(n):
        if isinstance(model, Simulation):
            model.step()
        else:
            model.step(record_energy=model.step_count % 10 == 0)


def final_state(model) -> dict | None:
    """Everything to compare (rank 0; None elsewhere): the full state and, for a coupled model with
    receivers, the seismograms of both domains."""
    from discrete.simulation import Simulation
    state = model.state()
    if not isinstance(model, Simulation) and model.receiver_points is not None:
        seis = model.seismogram()
        if state is not None:
            state.update({"seismogram/u": seis["u"], "seismogram/v": seis["v"]})
    return state


BUILD_KEYS = ("solid/node_xy",)
"""Keys that describe the build, not the restored state (the node coordinates, stored to check the
mesh on reading, differ in the last bit between partitions)."""


def differences(a: dict, b: dict, rtol: float, ignore: tuple[str, ...] = (), atol: dict | None = None) -> list[str]:
    """Keys whose arrays differ: bitwise (rtol 0) or max |a - b| > max(rtol max |a|, atol[key]) (per key)."""
    out = [f"{k}: missing" for k in set(a) ^ set(b)]
    for k in sorted((set(a) & set(b)) - set(ignore)):
        x, y = np.asarray(a[k]), np.asarray(b[k])
        if x.shape != y.shape:
            out.append(f"{k}: shape {x.shape} vs {y.shape}")
        elif rtol == 0.0 or x.dtype.kind not in "fc":
            if not np.array_equal(x, y):
                out.append(f"{k}: not bitwise equal")
        elif x.size:
            scale = float(np.max(np.abs(x)))
            err = float(np.max(np.abs(x - y)))
            if err > max(rtol * scale, (atol or {}).get(k, 0.0)):
                out.append(f"{k}: max diff {err:.3g} vs scale {scale:.3g}")
    return out


def strain_roundoff(state: dict) -> dict:
    """Round-off floor of the automata's areal strain across rank counts: a difference quotient of
    absolute coordinates (issue 11), 32 ulp of the largest coordinate over the smallest automaton."""
    x, d = np.abs(state["mca/aut/x"]).max(), np.min(state["mca/aut/size"])
    return {"mca/aut/theta": 32.0 * float(np.spacing(x)) / float(d)}


def save_state(path: Path, state: dict) -> None:
    np.savez(path, **{k.replace("/", "|"): v for k, v in state.items()})


def load_saved(path: Path) -> dict:
    with np.load(path) as f:
        return {k.replace("|", "/"): f[k] for k in f.files}


# ---------------------------------------------------------------- subprocess driver
def _driver_mpi(out: str, ck1_dir: str) -> None:
    """Under mpirun -n 2, for the vibration and sliding models: N steps, checkpoint, the state at N
    (``at_n2``), a fresh model restarted from it (its state: ``reread2``) and a fresh model restarted
    from the one-rank checkpoint of ``ck1_dir`` (``from1_at_n``). For the models of
    :data:`CONTINUED`, also the uninterrupted 2N run (``ref2``), N more steps after each restart
    (``restart2``, ``from1``). Rank 0 saves every state; the two-rank checkpoints stay in ``out``."""
    from mpi4py import MPI
    out_p = Path(out)
    rank0 = MPI.COMM_WORLD.rank == 0
    for name in ("vibration", "sliding"):
        n = N_STEPS[name]
        saved = {}
        if name in CONTINUED:
            ref = BUILDERS[name]()
            advance(ref, 2 * n)
            saved["ref2"] = final_state(ref)
        first = BUILDERS[name]()
        advance(first, n)
        write_checkpoint(first, out_p / f"{name}_2ranks.h5", extra={"ranks": MPI.COMM_WORLD.size})
        saved["at_n2"] = first.state()
        second = BUILDERS[name]()
        read_checkpoint(second, out_p / f"{name}_2ranks.h5")
        saved["reread2"] = second.state()
        third = BUILDERS[name]()
        read_checkpoint(third, Path(ck1_dir) / f"{name}_1rank.h5")
        saved["from1_at_n"] = third.state()
        if name in CONTINUED:
            advance(second, n)
            saved["restart2"] = final_state(second)
            advance(third, n)
            saved["from1"] = final_state(third)
        if rank0:
            for key, state in saved.items():
                save_state(out_p / f"{name}_{key}.npz", state)


def _driver_kill(directory: str, every: int, total: int, hang_at: int) -> None:
    """The vibration model run for ``total`` steps with a Checkpointer every ``every`` steps; while it
    writes the checkpoint of step ``hang_at`` (inside h5py, the temporary file open and partly written)
    it touches ``<directory>/writing`` and sleeps, to be killed there by the test."""
    import h5py
    model = vibration_model()
    ck = Checkpointer(model, directory, every, keep=None)
    original = h5py.Group.create_dataset

    def create_dataset(self, name, *args, **kwargs):
        ds = original(self, name, *args, **kwargs)
        if model.step_count == hang_at and name.startswith("solid/"):
            self.file.flush()
            Path(directory, "writing").write_text(json.dumps({"step": model.step_count, "dataset": name,
                                                             "file": self.file.filename}))
            while True:
                time.sleep(1.0)
        return ds

    h5py.Group.create_dataset = create_dataset
    model.run(total * model.dt, energy_every=10, callback=ck, callback_every=every)


if __name__ == "__main__":
    mode = sys.argv[1]
    if mode == "mpi":
        _driver_mpi(sys.argv[2], sys.argv[3])
    elif mode == "kill":
        _driver_kill(sys.argv[2], int(sys.argv[3]), int(sys.argv[4]), int(sys.argv[5]))
    else:
        raise SystemExit(f"unknown mode {mode!r}")
    sys.exit(0)


# ---------------------------------------------------------------- tests
def _clean_env() -> dict:
    env = {k: v for k, v in os.environ.items() if not k.startswith(("OMPI_", "PMIX_", "PRTE_"))}
    env.update(OMPI_ALLOW_RUN_AS_ROOT="1", OMPI_ALLOW_RUN_AS_ROOT_CONFIRM="1", OMPI_MCA_rmaps_base_oversubscribe="1")
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    return env


def _restart_matches(name: str, tmp: Path, rtol: float = 0.0) -> tuple[dict, Path]:
    n = N_STEPS[name]
    ref = BUILDERS[name]()
    advance(ref, 2 * n)
    expected = final_state(ref)
    first = BUILDERS[name]()
    advance(first, n)
    path = write_checkpoint(first, tmp / f"{name}_1rank.h5", extra={"note": "one rank", "n": n, "a": np.arange(3.0)})
    second = BUILDERS[name]()
    extra = read_checkpoint(second, path)
    assert extra["note"] == "one rank" and extra["n"] == n and np.array_equal(extra["a"], np.arange(3.0))
    advance(second, n)
    got = final_state(second)
    assert differences(expected, got, rtol) == []
    info = checkpoint_info(path)
    assert (info["step"], info["ranks"], info["format_version"]) == (n, 1, 1)
    return expected, path


@pytest.fixture(scope="module")
def one_rank(tmp_path_factory):
    """(a) on one rank for the three models; the references and checkpoints are reused by (b), (c)."""
    tmp = tmp_path_factory.mktemp("ck1")
    out = {}
    for name in BUILDERS:
        expected, path = _restart_matches(name, tmp)
        out[name] = (expected, path)
    return tmp, out


def test_restart_is_bitwise_on_one_rank(one_rank):
    """(a) i-iii and an FE-only plastic Q1 solid: 2N steps == N + checkpoint + fresh model + restart + N,
    every state array bitwise (ledgers, receiver records and seismograms included); the cases exercise
    what they claim."""
    _, out = one_rank
    vib, sliding, mca = (out[k][0] for k in ("vibration", "sliding", "mca"))
    assert int(vib["coupling/substeps"]) == 2 and "coupling/band/v_fine" in vib
    assert vib["seismogram/u"].shape == (3, 2 * N_STEPS["vibration"], 2) and np.abs(vib["seismogram/u"]).max() > 0
    for state, n in ((sliding, "mca/"), (mca, "")):
        broken = (state[f"{n}pairs/linked"] == 0) & (state[f"{n}pairs/ever_linked"] == 1)
        assert broken.sum() >= 5 and len(state[f"{n}break_log/time"]) >= broken.sum()
    assert np.any(sliding["mca/pairs/slip"] == 1) and np.abs(sliding["mca/pairs/ut"]).max() > 0
    assert len(sliding["solid/drive_history"]) == 2 * N_STEPS["sliding"]
    assert np.ptp(sliding["solid/drive_history"][:, 2]) > 0
    assert int(sliding["mca/sim/rebuilds"]) >= 1
    q1 = out["q1"][0]
    assert q1["eps_p"].max() > 0 and np.abs(q1["hourglass_force"]).max() > 0 and q1["receiver_u"].shape == (2, 300, 2)
    theta = mca["interaction/0/state"]
    assert len(theta) and np.ptp(theta) > 0 and abs(float(mca["interaction/0/offset"][0])) > 0


def test_two_ranks_and_across_rank_counts(one_rank, tmp_path):
    """Both models: a checkpoint written on 2 ranks and read on 2 or on 1 rank, and one written on 1
    rank and read on 2, gives back the written state bitwise (rank-independent storage; the node
    coordinates of the build aside).
    Vibration: (b) on 2 ranks 2N == N + restart + N within 1e-12 (max |a - b| / max |a| per array);
    (c) restarted on 1 rank from the 2-rank checkpoint and on 2 ranks from the 1-rank one, the runs end
    within 1e-12 of the uninterrupted one-rank run (the uninterrupted runs on 1 and 2 ranks differ by
    up to 9e-13 themselves, in the MCA forces and torques)."""
    ck1, out = one_rank
    proc = subprocess.run(["mpirun", "-n", "2", sys.executable, str(HERE), "mpi", str(tmp_path), str(ck1)],
                          env=_clean_env(), capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    for name in ("vibration", "sliding"):
        at_n2 = load_saved(tmp_path / f"{name}_at_n2.npz")
        assert differences(at_n2, load_saved(tmp_path / f"{name}_reread2.npz"), 0.0, BUILD_KEYS) == []
        assert checkpoint_info(tmp_path / f"{name}_2ranks.h5")["ranks"] == 2
        model = BUILDERS[name]()
        assert read_checkpoint(model, tmp_path / f"{name}_2ranks.h5") == {"ranks": 2}
        assert differences(at_n2, model.state(), 0.0, BUILD_KEYS) == []
        one = BUILDERS[name]()
        read_checkpoint(one, out[name][1])
        assert differences(one.state(), load_saved(tmp_path / f"{name}_from1_at_n.npz"), 0.0, BUILD_KEYS) == []
        if name not in CONTINUED:
            continue
        expected = out[name][0]
        assert differences(load_saved(tmp_path / f"{name}_ref2.npz"), load_saved(tmp_path / f"{name}_restart2.npz"),
                           1e-12) == []
        floor = strain_roundoff(expected)
        assert differences(expected, load_saved(tmp_path / f"{name}_from1.npz"), 1e-12, atol=floor) == []
        advance(model, N_STEPS[name])
        assert differences(expected, final_state(model), 1e-12, atol=floor) == []


def test_sigkill_during_a_checkpoint_write_leaves_the_previous_one(one_rank, tmp_path):
    """(d) The driver hangs inside the write of the step-40 checkpoint, after creating the temporary
    file and its first datasets (h5py's create_dataset wrapped to signal and sleep), and is SIGKILLed
    there; the half-written temporary file is refused, the step-20 checkpoint is intact, no step-40
    file exists, and restarting from step 20 and running to 2N reproduces the uninterrupted run
    bitwise."""
    every, hang_at, n = 20, 40, N_STEPS["vibration"]
    proc = subprocess.Popen([sys.executable, str(HERE), "kill", str(tmp_path), str(every), str(2 * n), str(hang_at)],
                            env=_clean_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    marker = tmp_path / "writing"
    deadline = time.monotonic() + 300
    while not marker.exists():
        assert proc.poll() is None, proc.stderr.read()[-3000:]
        assert time.monotonic() < deadline, "the driver never reached the checkpoint write"
        time.sleep(0.05)
    where = json.loads(marker.read_text())
    tmp_file = Path(where["file"])
    assert tmp_file.exists() and tmp_file.name.endswith(".tmp") and tmp_file.parent == tmp_path
    proc.send_signal(signal.SIGKILL)
    assert proc.wait(timeout=60) == -signal.SIGKILL
    proc.stdout.close()
    proc.stderr.close()
    assert tmp_file.exists()
    assert [p.name for p in list_checkpoints(tmp_path)] == ["checkpoint_000000020.h5"]
    with pytest.raises(CheckpointError, match="incomplete|cannot read"):
        read_checkpoint(vibration_model(), tmp_file)
    last = latest_checkpoint(tmp_path)
    model = vibration_model()
    read_checkpoint(model, last)
    assert model.step_count == every
    advance(model, 2 * n - every)
    assert differences(one_rank[1]["vibration"][0], final_state(model), 0.0) == []


def test_a_model_built_differently_is_refused(one_rank, tmp_path):
    """Reading into a model of another size, time step or kind names what differs; a half-written
    file is refused with the reason."""
    from continuum.verification import ROCK
    from hybrid import subcycling_cases as sc
    _, out = one_rank
    path = out["vibration"][1]
    other = sc.layered_model(ROCK, 2, {"n_columns": 3, "fe_height_d": 12.0, "mca_height_d": 12.0}, substeps="auto")
    with pytest.raises(CheckpointError, match=r"fe_nodes: checkpoint \d+, model \d+.*automata"):
        read_checkpoint(other, path)
    slower = sc.layered_model(ROCK, 2, "small", substeps="auto", dt=0.9 * other.dt)
    with pytest.raises(CheckpointError, match="dt"):
        read_checkpoint(slower, path)
    with pytest.raises(CheckpointError, match="kind: checkpoint 'coupled', model 'mca'"):
        read_checkpoint(mca_model(), path)
    bad = tmp_path / "truncated.h5"
    bad.write_bytes(path.read_bytes()[:2000])
    with pytest.raises(CheckpointError, match="cannot read"):
        read_checkpoint(vibration_model(), bad)


def test_checkpointer_keeps_the_newest(tmp_path):
    """Checkpointer with Simulation.run: a file every 10 steps, the newest two kept, no temporary left."""
    sim = mca_model()
    ck = Checkpointer(sim, tmp_path, 10, keep=2, compression="lzf")
    sim.run(35, every=1, callback=ck)
    assert [p.name for p in list_checkpoints(tmp_path)] == ["checkpoint_000000020.h5", "checkpoint_000000030.h5"]
    assert not list(tmp_path.glob(".*.tmp"))
    with pytest.raises(ValueError, match="every"):
        Checkpointer(sim, tmp_path, 0)
    with pytest.raises(ValueError, match="compression"):
        Checkpointer(sim, tmp_path, 5, compression="zip")


def test_compressed_checkpoint_is_smaller_and_exact(tmp_path):
    """The bench packing (5000 automata, 3 steps): a gzip checkpoint is at most 0.7 of the plain one
    and restores the state bitwise."""
    from discrete.bench import build_problem
    sim = build_problem(5000)
    sim.run(3)
    plain = write_checkpoint(sim, tmp_path / "plain.h5")
    packed = write_checkpoint(sim, tmp_path / "packed.h5", compression="gzip")
    assert packed.stat().st_size < 0.7 * plain.stat().st_size
    fresh = build_problem(5000)
    read_checkpoint(fresh, packed)
    assert differences(sim.state(), fresh.state(), 0.0) == []
