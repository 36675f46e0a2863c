"""MPI domain decomposition of the MCA (discrete/THEORY.md T-mpi): the partition, the ghost exchange
and ``DistributedSimulation`` under ``mpirun -n 2`` / ``-n 3`` against the serial ``Simulation`` of
the same packing. The drivers below run inside mpirun; the tests run them and compare."""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from discrete import packing as P
from discrete.bodies import combine, set_contact_law
from discrete.friction import ContactLaw
from discrete.materials import Material

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
D = 1e-3


def mpirun(n: int, call: str, timeout: float = 150.0) -> subprocess.CompletedProcess:
    """``python -c`` of ``call`` (a driver of this file) under ``mpirun -n n`` in a clean environment."""
    env = {k: v for k, v in os.environ.items() if not k.startswith(("OMPI_", "PMIX_", "PRTE_"))}
    env.update(OMPI_ALLOW_RUN_AS_ROOT="1", OMPI_ALLOW_RUN_AS_ROOT_CONFIRM="1", OMPI_MCA_rmaps_base_oversubscribe="1")
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    code = f"import sys; sys.path.insert(0, {str(HERE)!r}); import test_mca_mpi as t; t.{call}"
    return subprocess.run(["mpirun", "-n", str(n), "--oversubscribe", sys.executable, "-c", code], env=env, capture_output=True,
                          text=True, timeout=timeout)


# ------------------------------------------------------------------ models (built alike on every rank)
BREAK = {"distance": 2e-3, "intensity": 4e8}
"""Break thresholds of the impact model: pair strain, automaton stress intensity (Pa)."""


def impact_model(criterion: str = "distance", response: str = "elastic", polydisperse: bool = False):
    """A 60 x 40 hexagonal block (2400 automata, bottom row fixed) hit obliquely by a 12 x 8 block
    (a second body: unlinked contact with friction 0.4) at (60, -150) m/s; bonds break at 0.2 %
    pair strain or at a stress intensity of 400 MPa of the automata (the mean of the two ends), pair
    dashpots on; ``response="plastic-degradation"``: yield at 300 MPa with hardening, degradation
    beyond 400 MPa. ``polydisperse``: block sizes drawn from [0.985, 1] d (all neighbours still
    linked)."""
    block = P.box(60 * D, 40 * D * 0.866, D)
    if polydisperse:
        block.sizes[:] = D * (1.0 - 0.015 * np.random.default_rng(1).random(len(block)))
    top = block.centres[:, 1].max()
    proj = P.box(12 * D, 8 * D * 0.866, D, origin=(24 * D, top + 0.7 * D))
    pk = combine(block, proj)
    inelastic = {} if response == "elastic" else dict(yield_stress=3e8, hardening=2e9, degradation_stress=4e8,
                                                      degradation_slope=5e9)
    mats = [Material(young=70e9, poisson=0.25, density=2700.0, friction=0.4, break_criterion=criterion,
                     break_threshold=BREAK[criterion], damping_normal=(2e3, 0.0), damping_shear=(1e3, 0.0),
                     response=response, **inelastic)]
    fixed = np.flatnonzero(pk.centres[:, 1] < pk.centres[:, 1].min() + 0.1 * D)
    moving = np.flatnonzero(pk.body == 1)
    return pk, mats, fixed, moving, np.array([60.0, -150.0])


def flight_model():
    """A free 24 x 10 block flying at 1000 m/s along x and spinning (omega 2e4 rad/s), with a shear
    velocity gradient: it crosses the 2-rank cut (every automaton left of it migrates)."""
    pk = P.box(24 * D, 10 * D * 0.866, D)
    mats = [Material(young=70e9, poisson=0.25, density=2700.0, break_criterion="distance", break_threshold=5e-3)]
    y = pk.centres[:, 1] - pk.centres[:, 1].mean()
    v = np.column_stack([1000.0 + 2e3 * y, np.zeros(len(pk))])
    return pk, mats, v


def _engine(distributed: bool, pk, mats, **kw):
    """The distributed engine (imports mpi4py) or the serial one; ``kw``: keywords of both, or of
    the distributed one only (``pinned``), dropped for the serial engine."""
    if distributed:
        from discrete.distributed import DistributedSimulation
        return DistributedSimulation(pk, mats, **kw)
    from discrete.simulation import Simulation
    return Simulation(pk, mats, **{k: v for k, v in kw.items() if k != "pinned"})


def _set_velocity(sim, idx, v, omega=None):
    if hasattr(sim, "set_velocity"):
        sim.set_velocity(idx, v, omega)
    else:
        sim.aut.v[idx] = v
        if omega is not None:
            sim.aut.omg[idx] = omega


def _result(sim, distributed: bool, path: str | None = None) -> dict | None:
    """The final state, pairs and ledger on rank 0 (None elsewhere), also saved to ``path`` (.npz)."""
    e = sim.energy()
    led = np.array([e["kinetic"], e["elastic"], e["external_work"], e["total"]] + list(e["dissipated"].values()))
    if distributed:
        g = sim.gather(("x", "v", "omg", "rot", "damage", "plastic_strain"))
        gp = sim.gather_pairs(("linked", "ever_linked", "ut"))
        extra = dict(rebuilds=sim.rebuilds, migrated=sim.migrated, imbalance=sim.imbalance(),
                     repartitions=sim.repartitions)
        if sim.rank != 0:
            return None
        out = dict(x=g["x"], v=g["v"], omg=g["omg"], rot=g["rot"], damage=g["damage"], epsp=g["plastic_strain"],
                   i=gp["i"], j=gp["j"], linked=gp["linked"],
                   ever=gp["ever_linked"], ut=gp["ut"], **extra)
    else:
        p, a = sim.pairs, sim.aut
        out = dict(x=a.x, v=a.v, omg=a.omg, rot=a.rot, damage=a.damage, epsp=a.plastic_strain, i=p.pi.astype(np.int64), j=p.pj.astype(np.int64),
                   linked=p.linked, ever=p.ever_linked, ut=p.ut, rebuilds=sim.rebuilds, migrated=0, imbalance=0.0,
                   repartitions=0)
    out.update(ledger=led, dt=sim.dt, x0=sim.packing.centres)
    if path:
        np.savez(path, **out)
    return out


def pinned_set(pk) -> np.ndarray:
    """Automata of a band through the impact zone, to be owned by the last rank (the FE-interface
    hook: automata whose owner is given, not located)."""
    x = pk.centres[:, 0]
    return np.flatnonzero((pk.body == 0) & (x > 20 * D) & (x < 34 * D))


def run_impact(distributed: bool, steps: int, path: str | None = None, criterion: str = "distance",
               response: str = "elastic", pin: bool = False, polydisperse: bool = False) -> dict | None:
    pk, mats, fixed, moving, v = impact_model(criterion, response, polydisperse)
    kw = {}
    if pin and distributed:
        from discrete import domain as Dm
        kw["pinned"] = (pinned_set(pk), np.full(len(pinned_set(pk)), Dm.world().size - 1))
    sim = _engine(distributed, pk, mats, **kw)
    sim.fix(fixed)
    _set_velocity(sim, moving, v)
    sim.enable_break_log()
    sim.run(steps)
    out = _result(sim, distributed)
    log = sim.break_log()
    if out is not None:
        out.update({f"log_{k}": v for k, v in log.items()})
    if pin and distributed:
        mine = np.isin(sim.gid[sim.owned], pinned_set(pk))
        held = sim.comm.gather(int(mine.sum()) if sim.rank == sim.size - 1 else -int(mine.sum()), root=0)
        if out is not None:
            out["pinned_held"] = np.array(held)
    if path and out is not None:
        np.savez(path, **out)
    return out


def run_flight(distributed: bool, steps: int, path: str | None = None) -> dict | None:
    pk, mats, v = flight_model()
    sim = _engine(distributed, pk, mats)
    everyone = np.arange(len(pk))
    _set_velocity(sim, everyone, v, np.full(len(pk), 2e4))
    sim.run(steps)
    return _result(sim, distributed, path)


def run_loaded(distributed: bool, steps: int, path: str | None = None) -> dict | None:
    """The impact block without the projectile, loaded on all boundary kinds: the bottom row fixed,
    the right half of the top row pushed down at a time-dependent prescribed velocity, a force on
    the left half of the top row, a viscoelastic wall against the left side, mass damping."""
    pk, mats, fixed, *_ = impact_model()
    keep = pk.body == 0
    pk = pk.select(keep)
    sim = _engine(distributed, pk, mats, mass_damping=2e3)
    x, y = pk.centres[:, 0], pk.centres[:, 1]
    top = y > y.max() - 0.1 * D
    sim.fix(np.flatnonzero(y < y.min() + 0.1 * D))
    sim.prescribe_velocity(np.flatnonzero(top & (x > x.mean())), vy=lambda t: -5.0 * min(t / 2e-6, 1.0))
    sim.apply_force(np.flatnonzero(top & (x <= x.mean())), fx=2e5, fy=lambda t: -1e5)
    sim.add_wall((x.min() - 0.5 * D + 1e-6, 0.0), (1.0, 0.0), 5e9, 2e2)
    sim.run(steps)
    return _result(sim, distributed, path)


def run_coupled(distributed: bool, steps: int, path: str | None = None) -> dict | None:
    """The impact block with its two bottom rows coupled (pinned to the rank of their RCB box at the
    start), driven from outside along ``u_y = A sin(omega t)``: the reaction (sum of the MCA forces on
    the coupled automata) and the state."""
    pk, mats, *_ = impact_model()
    pk = pk.select(pk.body == 0)
    y0 = pk.centres[:, 1]
    coupled = np.flatnonzero(y0 < y0.min() + 1.0 * D)
    amp, omega = 2e-6, 2 * np.pi * 2e5
    kw = {}
    if distributed:
        from discrete import domain as Dm
        part = Dm.rcb(pk.centres, Dm.self_comm(), Dm.world().size)
        kw["pinned"] = (coupled, part.locate(pk.centres[coupled]))
    sim = _engine(distributed, pk, mats, **kw)
    sim.set_coupled(coupled)
    reaction = []
    for n in range(steps):
        t = sim.time
        idx = sim.coupled_indices() if distributed else coupled
        x = pk.centres[idx] + np.column_stack([np.zeros(len(idx)), np.full(len(idx), amp * np.sin(omega * t))])
        v = np.column_stack([np.zeros(len(idx)), np.full(len(idx), amp * omega * np.cos(omega * t))])
        sim.set_coupled_state(x=x, v=v, indices=idx)
        sim.step()
        f = sim.coupled_force()[0] if distributed else sim.aut.force[coupled]
        fy = f[:, 1].sum()
        reaction.append(sim.comm.allreduce(fy) if distributed else fy)
    out = _result(sim, distributed)
    if out is not None:
        out["reaction"] = np.array(reaction)
        if path:
            np.savez(path, **out)
    return out


def run_sliding(distributed: bool, steps: int, path: str | None = None) -> dict | None:
    """Two periodic layers (40 x 10 automata each, period 40 d, two bodies): the lower one on a fixed
    bottom row, the upper one sliding over it at 200 m/s along x (its top row driven at (200, -2)
    m/s), friction across the interface and the seam (interface law mu_s 0.6, mu_k 0.4); bonds
    break at 0.2 %."""
    low = P.box(40 * D, 10 * D * 0.866, D, periodic_x=True)
    top = low.centres[:, 1].max()
    high = P.box(40 * D, 10 * D * 0.866, D, origin=(0.0, top + 0.5 * D + 1e-6), periodic_x=True)
    pk = combine(low, high)
    mats = [Material(young=70e9, poisson=0.25, density=2700.0, friction=0.5, break_criterion="distance",
                     break_threshold=2e-3, damping_normal=(2e3, 0.0))]
    sim = _engine(distributed, pk, mats)
    y = pk.centres[:, 1]
    upper = np.flatnonzero(pk.body == 1)
    sim.fix(np.flatnonzero(y < y.min() + 0.1 * D))
    law = ContactLaw(mu_static=0.6, mu_kinetic=0.4)
    if distributed:
        sim.set_contact_law(law, (0, 1))
    else:
        set_contact_law(sim, law, (0, 1))
    _set_velocity(sim, upper, np.array([200.0, 0.0]))
    sim.prescribe_velocity(np.flatnonzero(y > y.max() - 0.1 * D), vx=200.0, vy=-2.0)
    sim.run(steps)
    return _result(sim, distributed, path)


def run_restart(phase: int, steps: int, checkpoint: str, path: str | None = None):
    """Driver: the impact model for ``steps`` steps, then (phase 1) its checkpoint written by rank 0,
    or (phase 2) restored from the checkpoint before the steps and the result written."""
    from discrete.distributed import DistributedSimulation
    pk, mats, fixed, moving, v = impact_model()
    sim = DistributedSimulation(pk, mats)
    sim.fix(fixed)
    sim.set_velocity(moving, v)
    if phase == 1:
        sim.run(steps)
        st = sim.state()
        if st is not None:
            np.savez(checkpoint, **st)
        return
    with np.load(checkpoint) as d:
        sim.load_state({k: d[k] for k in d.files})
    sim.run(steps)
    _result(sim, True, path)


def check_domain(path: str):
    """Driver: partition of a 60 x 40 block, ghost plan and exchange checked on every rank; rank 0
    writes the owned ids of all ranks and the imbalance."""
    from discrete import domain as Dm
    from discrete.distributed import DistributedSimulation
    pk, mats, *_ = impact_model()
    sim = DistributedSimulation(pk, mats)
    comm = sim.comm
    a, gid = sim.aut, sim.gid
    signature = lambda g: np.column_stack([np.sin(g * 0.37), np.cos(g * 1.3)])
    field = np.full((len(a), 2), np.nan)
    field[sim.owned] = signature(gid[sim.owned])
    Dm.refresh(comm, sim.plan, [field])
    ghost_ok = bool(np.array_equal(field, signature(gid)))
    x_ok = bool(np.array_equal(a.x, pk.centres[gid]))
    # every pair with an owned end is held, and its other end is local
    p = sim.pairs
    held = bool(np.all(sim.owned[p.pi] | sim.owned[p.pj]))
    owned_ids = comm.gather(gid[sim.owned], root=0)
    inside = bool(np.all(sim.partition.locate(a.x[sim.owned]) == comm.rank))
    flags = comm.gather((ghost_ok, x_ok, held, inside, sim.plan.n_ghost), root=0)
    imb = sim.imbalance()
    if comm.rank == 0:
        np.savez(path, owned=np.concatenate(owned_ids), sizes=np.array([len(o) for o in owned_ids]),
                 flags=np.array([f[:4] for f in flags]), ghosts=np.array([f[4] for f in flags]), imbalance=imb,
                 n=len(pk))


# ------------------------------------------------------------------ tests
def _load(path) -> dict:
    with np.load(path) as d:
        return {k: d[k] for k in d.files}


@pytest.mark.mpi
@pytest.mark.parametrize("ranks", [2, 3])
def test_partition_and_ghost_exchange(tmp_path, ranks):
    """Every automaton is owned exactly once, owned automata lie in their RCB box, the RCB balances
    the counts to within one lattice column, and after the exchange every ghost holds its owner's
    values (a field set on owned rows only arrives on all ghost rows)."""
    path = tmp_path / "dom.npz"
    proc = mpirun(ranks, f"check_domain({str(path)!r})")
    assert proc.returncode == 0, proc.stderr[-3000:]
    r = _load(path)
    assert len(r["sizes"]) == ranks
    assert np.array_equal(np.sort(r["owned"]), np.arange(int(r["n"])))
    assert r["flags"].all(), r["flags"]
    assert np.all(r["ghosts"] > 0)
    column = 40 + 8  # automata per lattice column of the two bodies at most
    assert float(r["imbalance"]) * int(r["n"]) / ranks <= column


def _compare(serial: dict, par: dict):
    u_scale = np.abs(serial["x"] - serial["x0"]).max()
    v_scale = np.abs(serial["v"]).max()
    assert u_scale > 0 and v_scale > 0
    assert np.abs(par["x"] - serial["x"]).max() <= 1e-10 * u_scale
    assert np.abs(par["v"] - serial["v"]).max() <= 1e-10 * v_scale
    assert np.abs(par["omg"] - serial["omg"]).max() <= 1e-10 * np.abs(serial["omg"]).max()
    assert np.abs(par["rot"] - serial["rot"]).max() <= 1e-10 * np.abs(serial["rot"]).max()
    led_s, led_p = serial["ledger"], par["ledger"]
    assert np.abs(led_p - led_s).max() <= 1e-10 * np.abs(led_s).max()
    assert float(par["dt"]) == float(serial["dt"])
    # the same pair list (canonical copies), the same links and breaks, the same shear springs
    assert np.array_equal(par["i"], serial["i"]) and np.array_equal(par["j"], serial["j"])
    assert np.array_equal(par["linked"], serial["linked"])
    assert np.array_equal(par["ever"], serial["ever"])
    for key in ("ut", "damage", "epsp"):
        assert np.abs(par[key] - serial[key]).max() <= 1e-10 * max(np.abs(serial[key]).max(), 1e-300), key


@pytest.mark.mpi
@pytest.mark.parametrize("ranks, criterion, response, poly", [(2, "distance", "elastic", False),
                                                             (3, "distance", "elastic", True),
                                                             (2, "intensity", "elastic", False),
                                                             (2, "distance", "plastic-degradation", False)])
def test_impact_equals_serial(tmp_path, ranks, criterion, response, poly):
    """Oblique impact with bond breaking (pair strain, or the stress intensity of both ends, which
    ghosts receive from their owners), frictional contact between bodies, dashpots, a fixed set,
    elastic or plastic-degrading automata (return factors and damage of ghosts from their owners),
    equal or unequal sizes:
    positions, velocities, rotations, damage, plastic strain, the pair list, links, breaks, the break
    log (THEORY.md C14) and the energy ledger on 2 and 3 ranks equal the serial run within 1e-10 (measured: bitwise for the
    state, ledger 1e-15 relative), with automata migrating at the rebuilds."""
    steps = 300
    path = tmp_path / "par.npz"
    proc = mpirun(ranks, f"run_impact(True, {steps}, {str(path)!r}, {criterion!r}, {response!r}, polydisperse={poly})")
    assert proc.returncode == 0, proc.stderr[-3000:]
    par = _load(path)
    serial = run_impact(False, steps, criterion=criterion, response=response, polydisperse=poly)
    for key in ("time", "step", "i", "j", "x", "energy", "dh", "ut", "step_index", "step_breaks", "step_links"):
        assert np.array_equal(par[f"log_{key}"], serial[f"log_{key}"]), key
    if response != "elastic":
        assert serial["ledger"][6] > 0.01 * serial["ledger"][0]   # plastic work
        assert serial["ledger"][8] > 0 and serial["damage"].max() > 0
    broken = int(np.sum((serial["ever"] == 1) & (serial["linked"] == 0)))
    assert broken > 100
    assert len(serial["log_i"]) >= broken   # broken pairs that separated leave the pair list, not the log
    mb = serial["log_step_many_body"]
    assert np.abs(par["log_step_many_body"] - mb).max() <= 1e-10 * np.abs(mb).max()
    assert serial["ledger"][5] > 0.1 * serial["ledger"][0]   # friction dissipated (J/m) vs kinetic energy
    assert int(par["rebuilds"]) == int(serial["rebuilds"]) > 5
    assert int(par["migrated"]) > 0
    _compare(serial, par)


@pytest.mark.mpi
def test_pinned_automata_stay_with_their_rank(tmp_path):
    """Automata pinned to a rank (the FE-interface hook) are owned by it throughout, though they lie
    across the RCB cut, and the run still equals the serial one."""
    steps = 300
    path = tmp_path / "pin.npz"
    proc = mpirun(2, f"run_impact(True, {steps}, {str(path)!r}, pin=True)")
    assert proc.returncode == 0, proc.stderr[-3000:]
    par = _load(path)
    serial = run_impact(False, steps)
    pk = impact_model()[0]
    assert par["pinned_held"].tolist() == [0, len(pinned_set(pk))]
    _compare(serial, par)


@pytest.mark.mpi
def test_coupled_automata_equal_serial(tmp_path):
    """Coupled automata driven from outside on the rank that owns them (the FE-coupling hooks
    ``pinned``, ``set_coupled_state``, ``coupled_force``): the state equals the serial run and the
    reaction history agrees within 1e-10 of its amplitude (its sum over ranks is the only
    reordered operation)."""
    steps = 200
    path = tmp_path / "cpl.npz"
    proc = mpirun(2, f"run_coupled(True, {steps}, {str(path)!r})")
    assert proc.returncode == 0, proc.stderr[-3000:]
    par = _load(path)
    serial = run_coupled(False, steps)
    scale = np.abs(serial["reaction"]).max()
    assert scale > 0
    assert np.abs(par["reaction"] - serial["reaction"]).max() <= 1e-10 * scale
    _compare(serial, par)


@pytest.mark.mpi
def test_periodic_sliding_equals_serial(tmp_path):
    """Periodic x: a layer sliding over another across the period seam and the subdomain cuts, with
    friction and breaking; the state, pairs (and their wraps) and ledger equal the serial run."""
    steps = 500
    path = tmp_path / "slide.npz"
    proc = mpirun(2, f"run_sliding(True, {steps}, {str(path)!r})")
    assert proc.returncode == 0, proc.stderr[-3000:]
    par = _load(path)
    serial = run_sliding(False, steps)
    assert serial["ledger"][5] > 0 and int(par["migrated"]) > 0
    assert float(serial["x"][:, 0].max() - serial["x0"][:, 0].max()) > 2 * D   # the upper layer went across the seam
    _compare(serial, par)


@pytest.mark.mpi
def test_checkpoint_restart_on_another_rank_count(tmp_path):
    """150 impact steps on 2 ranks, checkpoint, 150 more on 3 ranks from it: the state equals the
    uninterrupted serial run of 300 steps (the checkpoint holds every pair and automaton state,
    the Verlet reference and the pending dashpot half-step)."""
    ck, path = tmp_path / "ck.npz", tmp_path / "restart.npz"
    proc = mpirun(2, f"run_restart(1, 150, {str(ck)!r})")
    assert proc.returncode == 0, proc.stderr[-3000:]
    proc = mpirun(3, f"run_restart(2, 150, {str(ck)!r}, {str(path)!r})")
    assert proc.returncode == 0, proc.stderr[-3000:]
    par = _load(path)
    serial = run_impact(False, 300)
    assert int(par["rebuilds"]) == int(serial["rebuilds"])
    _compare(serial, par)


@pytest.mark.mpi
def test_boundary_conditions_equal_serial(tmp_path):
    """Fixed, prescribed-velocity and prescribed-force sets split over 2 ranks, a damped wall and mass
    damping: the state and the ledger (external work, wall and mass damping) equal the serial run."""
    steps = 300
    path = tmp_path / "bc.npz"
    proc = mpirun(2, f"run_loaded(True, {steps}, {str(path)!r})")
    assert proc.returncode == 0, proc.stderr[-3000:]
    par = _load(path)
    serial = run_loaded(False, steps)
    assert abs(serial["ledger"][2]) > 0 and serial["ledger"][9] > 0   # external work, mass damping
    _compare(serial, par)


@pytest.mark.mpi
def test_migration_carries_state(tmp_path):
    """A spinning, shearing block flying across the subdomain cut: its automata migrate with their
    state (velocities, rotations, linked pairs and their shear springs, the ledger), which stays
    equal to the serial run; the partition is redone when one rank holds too many (the final
    imbalance stays below the 0.2 threshold plus what one rebuild interval adds)."""
    steps = 500
    path = tmp_path / "fly.npz"
    proc = mpirun(2, f"run_flight(True, {steps}, {str(path)!r})")
    assert proc.returncode == 0, proc.stderr[-3000:]
    par = _load(path)
    serial = run_flight(False, steps)
    n = len(serial["x"])
    assert float(serial["x"][:, 0].min() - serial["x0"][:, 0].max()) > 0.0   # every automaton passed every start x
    assert int(par["migrated"]) >= 0.4 * n
    assert int(par["repartitions"]) >= 1
    assert float(par["imbalance"]) < 0.5
    assert np.abs(serial["ut"]).max() > 0
    _compare(serial, par)
