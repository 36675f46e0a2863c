"""Rigid surfaces and drives in the distributed MCA (discrete/THEORY.md T-mpi, interactions): a block
sliding on a rigid floor across the 2-rank cut under a driven rigid lid, on 1 and 2 ranks against
the serial ``Simulation``; checkpoints across rank counts; wrong use raises the serial engine's
errors. The drivers below run inside mpirun; the tests run them and compare."""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from discrete import packing as P
from discrete.bodies import define_group
from discrete.drives import ForceDrive, SpringDrive, VelocityDrive
from discrete.friction import ContactLaw, RateState
from discrete.materials import Material
from discrete.rigid import RigidSurface

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
D = 1e-3
V_BLOCK = 100.0
"""Velocity of the sliding block (m/s): it crosses the whole 2-rank cut in the run."""


def mpirun(n: int, call: str, timeout: float = 150.0) -> subprocess.CompletedProcess:
    """``python -c`` of ``call`` (a driver of this file) under ``mpirun -n n`` in a clean environment."""
    env = {k: v for k, v in os.environ.items() if not k.startswith(("OMPI_", "PMIX_", "PRTE_"))}
    env.update(OMPI_ALLOW_RUN_AS_ROOT="1", OMPI_ALLOW_RUN_AS_ROOT_CONFIRM="1", OMPI_MCA_rmaps_base_oversubscribe="1")
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    code = f"import sys; sys.path.insert(0, {str(HERE)!r}); import test_distributed_interactions as t; t.{call}"
    return subprocess.run(["mpirun", "-n", str(n), "--oversubscribe", sys.executable, "-c", code], env=env,
                          capture_output=True, text=True, timeout=timeout)


# ------------------------------------------------------------------ the model (built alike on every rank)
def slide_model(distributed: bool, rate_state: bool = False):
    """A 20 x 8 hexagonal block (160 automata) on a fixed rigid floor (mu_s 0.5, mu_k 0.4, contact
    dashpot), moving at 100 m/s along x: its left column is driven at that velocity
    (``VelocityDrive``), its right column pulled by a spring moving alike (``SpringDrive`` on
    automata), a group in its middle pushed down by 10 kN/m (``ForceDrive`` on a group). A rigid lid
    of 0.05 kg/m (mu 0.3) is pressed on it by 30 MPa ramped over 20 us (``ForceDrive`` pressure on
    the surface) and dragged at 20 m/s by a spring (``SpringDrive`` on the surface). ``rate_state``:
    the floor's friction is rate-and-state (mu0 0.5 at 1 m/s, a 0.01, b 0.015, D_c 10 um; C10).
    Returns the engine, the floor, the lid and the drives."""
    pk = P.box(20 * D, 8 * D * 0.866, D)
    mats = [Material(young=70e9, poisson=0.25, density=2700.0)]
    if distributed:
        from discrete.distributed import DistributedSimulation
        sim = DistributedSimulation(pk, mats, rebalance=None)
    else:
        from discrete.simulation import Simulation
        sim = Simulation(pk, mats)
    x, y = pk.centres[:, 0], pk.centres[:, 1]
    left = np.flatnonzero(x < x.min() + 0.6 * D)
    right = np.flatnonzero(x > x.max() - 0.6 * D)
    middle = np.flatnonzero(np.abs(x - x.mean()) < 2 * D)
    floor_law = (ContactLaw(rate_state=RateState(mu0=0.5, a=0.01, b=0.015, d_c=1e-5, v0=1.0), damping_normal=2e6)
                 if rate_state else ContactLaw(0.5, 0.4, damping_normal=2e6))
    floor = sim.add_interaction(RigidSurface.line((0.0, y.min() - 0.5 * D), (0.0, 1.0), floor_law, name="floor"))
    lid = sim.add_interaction(RigidSurface.line((0.0, y.max() + 0.5 * D), (0.0, -1.0),
                                                ContactLaw(0.3, damping_normal=2e6), mass=0.05, name="lid"))
    if distributed:
        sim.set_velocity(np.arange(len(pk)), np.array([V_BLOCK, 0.0]))
    else:
        sim.aut.v[:] = (V_BLOCK, 0.0)
    define_group(sim, "middle", middle)
    drives = [sim.add_interaction(ForceDrive(pressure=lambda t: 30e6 * min(1.0, t / 2e-5), length=20 * D,
                                             surface=lid, name="press")),
              sim.add_interaction(SpringDrive(1e9, 20.0, direction=(1.0, 0.0), surface=lid, name="drag")),
              sim.add_interaction(VelocityDrive(vx=V_BLOCK, automata=left, name="tail")),
              sim.add_interaction(SpringDrive(1e7, V_BLOCK, direction=(1.0, 0.0), automata=right, name="pull")),
              sim.add_interaction(ForceDrive(force=(0.0, -1e4), group="middle", name="weight"))]
    return sim, floor, lid, drives


def cylinder_model(distributed: bool):
    """A periodic layer (period 20 d, 6 rows, bottom row fixed) under a rigid cylinder (radius 8 d,
    0.05 kg/m, mu_s 0.4, mu_k 0.3, rate-free Coulomb with tangential damping) pressed by 5 kN/m
    (``ForceDrive`` on the surface) and dragged along x at 60 m/s by a spring (``SpringDrive``): the
    contact patch slides across the rank cut and the period seam. Returns the engine, the
    interactions and None (the slide model's last item)."""
    pk = P.box(20 * D, 6 * D * 0.866, D, periodic_x=True)
    mats = [Material(young=70e9, poisson=0.25, density=2700.0)]
    if distributed:
        from discrete.distributed import DistributedSimulation
        sim = DistributedSimulation(pk, mats)
    else:
        from discrete.simulation import Simulation
        sim = Simulation(pk, mats)
    y = pk.centres[:, 1]
    sim.fix(np.flatnonzero(y < y.min() + 0.1 * D))
    radius = 8 * D
    cyl = sim.add_interaction(RigidSurface.circle((9 * D, y.max() + 0.5 * D + radius), radius,
                                                  ContactLaw(0.4, 0.3, damping_normal=2e7, damping_tangential=1e6),
                                                  mass=0.05, name="cylinder"))
    drives = [sim.add_interaction(ForceDrive(force=(0.0, lambda t: -2e5 * min(1.0, t / 2e-5)), surface=cyl)),
              sim.add_interaction(SpringDrive(1e8, 20.0, direction=(1.0, 0.0), surface=cyl))]
    return sim, cyl, None, drives


MODELS = {"slide": slide_model, "slide-rate-state": lambda d: slide_model(d, rate_state=True),
          "cylinder": cylinder_model}


def _record(sim, floor, lid, drives) -> np.ndarray:
    """One history row: the surfaces' reactions, positions and velocities, the drives' reactions
    and works (equal on every rank)."""
    row = []
    for s in (floor, lid):
        if s is not None:
            row += [s.contact_force, s.displacement, s.velocity, s.drive_force, [s.e_contact, s.kinetic, s.work]]
    for d in drives:
        row += [np.ravel(d.reaction), [d.work]]
        if isinstance(d, SpringDrive):
            row.append([d.extension])
    return np.concatenate(row)


def _ledger(sim) -> np.ndarray:
    e = sim.energy()
    return np.array([e["kinetic"], e["elastic"], e["external_work"], e["drive_work"], e["total"]]
                    + [e["dissipated"][k] for k in sorted(e["dissipated"])])


def _final(sim, distributed: bool, history) -> dict | None:
    led = _ledger(sim)
    if distributed:
        g = sim.gather(("x", "v", "omg"))
        if sim.rank != 0:
            return None
        out = dict(g, migrated=sim.migrated, rebuilds=sim.rebuilds)
    else:
        a = sim.aut
        out = dict(x=a.x.copy(), v=a.v.copy(), omg=a.omg.copy(), migrated=0, rebuilds=sim.rebuilds)
    out.update(history=np.array(history), ledger=led, x0=sim.packing.centres)
    return out


def run_slide(distributed: bool, steps: int, path: str | None = None, every: int = 10,
              model: str = "slide") -> dict | None:
    """Driver: the ``model`` (slide, cylinder) for ``steps`` steps, a history row every ``every``
    steps; the result on rank 0 (also saved to ``path``)."""
    from discrete.contact_output import InterfaceMonitor
    sim, floor, lid, drives = MODELS[model](distributed)
    monitors = [InterfaceMonitor(sim, 0, s, drive=s) for s in (floor, lid) if s is not None]
    history = []

    def watch(s):
        history.append(_record(s, floor, lid, drives))
        if s.step_count % (5 * every) == 0:
            for m in monitors:
                m.record()
    sim.run(steps, every, watch)
    snaps = [m.snapshot() for m in monitors]
    out = _final(sim, distributed, history)
    if out is None:
        return None
    for k, (m, snap) in enumerate(zip(monitors, snaps)):
        out.update({f"monitor{k}/{c}": v for c, v in m.series().items()})
        out.update({f"snapshot{k}/{c}": np.asarray(v) for c, v in snap.items()})
    if path:
        np.savez(path, **out)
    return out


def run_restart(phase: int, steps: int, checkpoint: str, path: str | None = None, every: int = 10):
    """Driver: the slide model for ``steps`` steps, then (phase 1) its checkpoint written by rank 0,
    or (phase 2) restored from the checkpoint before the steps and the result written."""
    sim, floor, lid, drives = slide_model(True)
    if phase == 1:
        sim.run(steps)
        st = sim.state()
        if st is not None:
            np.savez(checkpoint, **st)
        return
    with np.load(checkpoint) as d:
        sim.load_state({k: d[k] for k in d.files})
    history = []
    sim.run(steps, every, lambda s: history.append(_record(s, floor, lid, drives)))
    out = _final(sim, True, history)
    if out is not None and path:
        np.savez(path, **out)


def _error(fn) -> str:
    try:
        fn()
    except (ValueError, NotImplementedError) as err:
        return f"{type(err).__name__}: {err}"
    return "no error"


def wrong_uses(distributed: bool, path: str | None = None) -> list[str] | None:
    """Driver: the error of every wrong use below (the same on every rank: rank 0 writes them)."""
    from discrete.simulation import Simulation
    sim, floor, lid, drives = slide_model(distributed)
    y = sim.packing.centres[:, 1]
    other = Simulation(P.box(4 * D, 2 * D, D), [Material(young=70e9, poisson=0.25, density=2700.0)])
    stray = RigidSurface.line((0.0, -1.0), (0.0, 1.0), ContactLaw(0.3), name="stray")
    other.add_interaction(stray)
    cases = [lambda: sim.add_interaction(ForceDrive(force=(0.0, -1.0), automata=[], name="empty")),
             lambda: sim.add_interaction(SpringDrive(1e7, 1.0, body=3)),
             lambda: sim.add_interaction(VelocityDrive(vx=1.0, group="nowhere")),
             lambda: sim.add_interaction(ForceDrive(force=(0.0, -1.0), surface=stray)),
             lambda: sim.add_interaction(ForceDrive(force=(0.0, -1.0), automata=[0, len(y)])),
             lambda: sim.add_interaction(RigidSurface.line((0.0, float(y.max()) - 0.2 * D), (0.0, -1.0),
                                                           ContactLaw(0.3), name="deep")),
             lambda: sim.add_interaction(RigidSurface.line((0.0, float(y.max()) + 0.5 * D), (0.0, -1.0),
                                                           ContactLaw(0.3, damping_normal=1e12), name="stiff"))]
    messages = [_error(c) for c in cases]
    if distributed:
        everyone = sim.comm.allgather(messages)
        if sim.rank != 0:
            return None
        assert all(m == messages for m in everyone), everyone
        messages.append(_error(lambda: sim.add_interaction(object())))
    if path:
        Path(path).write_text("\n".join(messages))
    return messages


def run_wear(distributed: bool, steps: int, path: str | None = None, every: int = 50) -> dict | None:
    """Driver: the oblique impact of tests/test_mca_mpi.py (bonds breaking into debris) watched by a
    ``WearMonitor`` (bulks: the block's fixed row, the projectile's top row), a row every ``every``
    steps and a snapshot at the end; series and snapshot on rank 0 (None elsewhere)."""
    from discrete.wear import WearMonitor, anchors
    from test_mca_mpi import _engine, _set_velocity, impact_model
    pk, mats, fixed, moving, v = impact_model()
    sim = _engine(distributed, pk, mats)
    sim.fix(fixed)
    _set_velocity(sim, moving, v)
    y = pk.centres[:, 1]
    top = moving[y[moving] > y[moving].max() - 0.1 * D]
    mon = WearMonitor(sim, {"block": anchors(sim, body=0, flag="fixed"), "projectile": top}, hardness=1e9)
    for k in range(steps // every):
        sim.run(every)
        mon.record(k * 1e-4, normal_force=1e5, snapshot=(k == steps // every - 1))
    out = {f"series/{k}": v for k, v in mon.series().items()}
    snap = mon.snapshots[-1]
    for part, fields in snap.items():
        if isinstance(fields, dict):
            out.update({f"snap/{part}/{f}": np.asarray(val) for f, val in fields.items()})
    out["initial_block"] = mon.initial_bulk_mass["block"]
    if distributed and sim.rank != 0:
        return None
    if path:
        np.savez(path, **out)
    return out


# ------------------------------------------------------------------ tests
def _load(path) -> dict:
    with np.load(path) as d:
        return {k: d[k] for k in d.files}


def _differences(serial: dict, par: dict) -> dict:
    """Largest differences relative to the serial amplitudes: positions (to the displacement),
    velocities, rotation rates, history columns, ledger entries."""
    u = np.abs(serial["x"] - serial["x0"]).max()
    h_s, h_p = serial["history"], par["history"]
    col = np.maximum(np.abs(h_s).max(axis=0), 1e-300)
    led = np.abs(serial["ledger"]).max()
    return {"x": float(np.abs(par["x"] - serial["x"]).max() / u),
            "v": float(np.abs(par["v"] - serial["v"]).max() / np.abs(serial["v"]).max()),
            "omg": float(np.abs(par["omg"] - serial["omg"]).max() / np.abs(serial["omg"]).max()),
            "history": float((np.abs(h_p - h_s) / col).max()),
            "ledger": float(np.abs(par["ledger"] - serial["ledger"]).max() / led)}


STEPS = 2500


def test_exact_sums_do_not_depend_on_the_split():
    """``discrete.exact``: the expansions of any split of the terms, rounded once, give the correctly
    rounded sum (``math.fsum`` of all terms), where a sum of partial sums depends on the split."""
    import math
    from discrete.exact import partials, total
    rng = np.random.default_rng(3)
    terms = rng.standard_normal((4000, 2)) * 10.0 ** rng.integers(-12, 12, (4000, 2))
    exact = np.array([math.fsum(terms[:, c]) for c in range(2)])
    naive = set()
    for cuts in ([], [1000], [7, 2500, 3999], list(range(100, 4000, 100))):
        parts = np.split(terms, cuts)
        assert np.array_equal(total([partials(q) for q in parts]), exact), cuts
        naive.add(tuple(sum(q.sum(axis=0) for q in parts)))
    assert len(naive) > 1   # the split changes a sum of partial sums
    assert np.array_equal(total([partials(terms[:0])]), [0.0, 0.0])
    assert total([partials(np.array([1e300, 1.0, -1e300]))])[0] == 1.0


@pytest.mark.mpi
@pytest.mark.parametrize("ranks, model", [(1, "slide"), (2, "slide"), (4, "slide"), (2, "slide-rate-state"),
                                          (2, "cylinder")])
def test_rigid_surfaces_and_drives_equal_serial(tmp_path, ranks, model):
    """The slide model (rigid floor and driven lid with friction, stick and slip, contact dashpots;
    force, spring and velocity drives on automata sets and on the lid; the block crosses the rank
    cut, its automata migrate with their contact history) on 1, 2 and 4 (oversubscribed) ranks,
    and the cylinder model (a pressed, spring-dragged cylinder sticking, then sliding across the
    rank cut of a periodic layer) on 2 ranks, and the slide with rate-and-state friction on the floor
    (the state theta migrates with its automaton) on 2 ranks equal the serial run: positions, velocities, rotation
    rates, the history of the surfaces' reactions, motion, energies and the drives' reactions and
    works, and the energy ledger within 1e-10 relative (measured: bitwise but the ledger, 4e-15);
    the ``InterfaceMonitor`` series and snapshots of the surfaces equal the serial ones exactly."""
    path = tmp_path / "par.npz"
    proc = mpirun(ranks, f"run_slide(True, {STEPS}, {str(path)!r}, model={model!r})")
    assert proc.returncode == 0, proc.stderr[-3000:]
    par = _load(path)
    serial = run_slide(False, STEPS, model=model)
    h = serial["history"]
    assert serial["ledger"][9] > 0.1 * serial["ledger"][0]               # friction vs kinetic energy
    if model.startswith("slide"):
        assert np.abs(h[:, 1]).max() > 1e5 and np.abs(h[:, 12]).max() > 1e5   # floor and lid in contact (N/m)
        assert int(serial["rebuilds"]) > 10 and int(par["rebuilds"]) == int(serial["rebuilds"])
        if ranks > 1:
            assert int(par["migrated"]) >= 0.3 * len(serial["x"])
    else:
        assert np.mean(h[:, 1] > 5e4) > 0.9                               # the cylinder stays in contact
        assert h[-1, 2] > 1.5 * D and h[:30, 2].max() < 0.01 * D           # sticks, then slides 1.5 d
    diff = _differences(serial, par)
    print(ranks, model, diff)
    assert all(v <= 1e-10 for v in diff.values()), diff
    monitored = [k for k in serial if k.startswith(("monitor", "snapshot"))]
    assert len(monitored) > 10 and serial["monitor0/contacts"].max() > 0
    for key in monitored:   # the interface outputs (C7) read the gathered model: the serial values
        assert np.array_equal(par[key], serial[key], equal_nan=True), key


@pytest.mark.mpi
def test_checkpoint_with_interactions_on_another_rank_count(tmp_path):
    """1250 steps on 2 ranks, checkpoint (rigid surfaces with their contact lists and histories,
    drives), 1250 more on 3 ranks from it, and on the serial engine from its serial layout
    (``serial_state``): both equal the uninterrupted serial run of 2500 steps (state, the histories
    of the second half, ledger) within 1e-10."""
    half = STEPS // 2
    ck, path = tmp_path / "ck.npz", tmp_path / "restart.npz"
    proc = mpirun(2, f"run_restart(1, {half}, {str(ck)!r})")
    assert proc.returncode == 0, proc.stderr[-3000:]
    proc = mpirun(3, f"run_restart(2, {half}, {str(ck)!r}, {str(path)!r})")
    assert proc.returncode == 0, proc.stderr[-3000:]
    serial = run_slide(False, STEPS)
    second = dict(serial, history=serial["history"][half // 10:])
    par = _load(path)
    diff = _differences(second, par)
    print("3 ranks from a 2-rank checkpoint", diff)
    assert all(v <= 1e-10 for v in diff.values()), diff

    from discrete.distributed import serial_state
    state, _ = serial_state(_load(ck))
    assert [s.decode() for s in state["sim/interactions"]] == ["RigidSurface", "RigidSurface", "ForceDrive",
                                                               "SpringDrive", "SpringDrive", "ForceDrive",
                                                               "VelocityDrive"]
    sim, floor, lid, drives = slide_model(False)
    sim.load_state(state)
    history = []
    sim.run(half, 10, lambda s: history.append(_record(s, floor, lid, drives)))
    diff = _differences(second, _final(sim, False, history))
    print("serial from the 2-rank checkpoint", diff)
    assert all(v <= 1e-10 for v in diff.values()), diff


@pytest.mark.mpi
def test_wrong_uses_raise_the_serial_errors(tmp_path):
    """A drive naming no automata, a missing body or group, a surface of another simulation, an
    index out of range, a surface starting inside the packing (naming the deepest automaton by its
    global index) and too much contact damping raise on every one of 2 ranks the serial engine's
    error; an interaction the distributed engine does not support raises NotImplementedError."""
    path = tmp_path / "errors.txt"
    proc = mpirun(2, f"wrong_uses(True, {str(path)!r})")
    assert proc.returncode == 0, proc.stderr[-3000:]
    par = path.read_text().split("\n")
    serial = wrong_uses(False)
    assert par[:-1] == serial
    assert "the automaton set is empty" in serial[0] and "deepest automaton" in serial[5], serial
    assert all(m.startswith("ValueError") for m in serial), serial
    assert par[-1].startswith("NotImplementedError") and "interactions of type object" in par[-1]


@pytest.mark.mpi
def test_wear_monitor_equals_serial(tmp_path):
    """A ``WearMonitor`` on the 2-rank impact (its view of the model gathered from the ranks) records
    the serial series (particles, debris automata, worn mass and volume, layer, bulk and debris masses
    by body) and the serial snapshot (debris particles, profiles) exactly."""
    path = tmp_path / "wear.npz"
    proc = mpirun(2, f"run_wear(True, 300, {str(path)!r})")
    assert proc.returncode == 0, proc.stderr[-3000:]
    par = _load(path)
    serial = run_wear(False, 300)
    assert serial["series/particles"][-1] >= 1 and serial["series/worn_mass"][-1] > 0
    assert set(par) == set(serial)
    for key, value in serial.items():
        assert np.array_equal(par[key], value, equal_nan=True), key
