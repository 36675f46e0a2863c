"""Threaded MCA kernels (THEORY.md T-threads): the same run on 1 and 2 threads is bitwise equal.

The run: a jittered block compressed and sheared by its top row, random initial velocities
(bonds break by the normal-stress criterion, broken pairs come into frictional contact and
slip), a wall on the left; the elastic-plastic variant also takes the radial-return path.
"""
from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from discrete import packing as P
from discrete import threads
from discrete.forces import BLOCK, MIN_PAIRS_PER_THREAD, REGIONS, pair_blocks, pair_schedule
from discrete.materials import Material
from discrete.simulation import Simulation

ROOT = Path(__file__).resolve().parents[1]
STEPS = 300


def threaded_problem(kind: str = "elastic") -> Simulation:
    """``kind``: "elastic", "plastic", or "renumbered" (elastic, the first and last 10 automata
    swapped: their pairs reach across the index range, the far pairs of ``pair_blocks``)."""
    d = 1e-3
    common = dict(density=7800.0, young=200e9, poisson=0.3, friction=0.3, break_criterion="normal-stress",
                  damping_normal=(0.01 * 7800 * 5500, 0.0), damping_shear=(0.01 * 7800 * 3200, 0.0))
    if kind == "plastic":
        mat = Material(name="p", response="elastic-plastic", yield_stress=300e6, hardening=1e9,
                       break_threshold=200e6, **common)
    else:
        mat = Material(name="e", break_threshold=150e6, **common)
    pk = P.box(60 * d, 50 * d, d, jitter=0.01)
    if kind == "renumbered":
        order = np.arange(len(pk))
        order[:10], order[-10:] = order[-10:].copy(), order[:10].copy()
        pk = P.Packing(pk.centres[order], pk.sizes[order], pk.material[order], pk.kind, pk.period_x,
                       pk.body[order])
    sim = Simulation(pk, [mat], skin=0.1)
    x, y = pk.centres[:, 0], pk.centres[:, 1]
    sim.fix(np.flatnonzero(y < y.min() + 0.25 * d))
    sim.prescribe_velocity(np.flatnonzero(y > y.max() - 0.25 * d), vx=5.0, vy=-5.0)
    sim.add_wall((x.min() - 0.45 * d, 0.0), (1.0, 0.0), stiffness=1e9, damping=10.0)
    sim.aut.v[:] = np.random.default_rng(1).normal(0.0, 2.0, sim.aut.v.shape)
    return sim


def final_state(sim: Simulation) -> dict:
    a, p = sim.aut, sim.pairs
    e = sim.energy()
    energy = np.array([e["kinetic"], e["elastic"], e["external_work"], e["total"], *e["dissipated"].values()])
    return {"x": a.x, "v": a.v, "rot": a.rot, "omg": a.omg, "force": a.force, "torque": a.torque,
            "theta": a.theta, "plastic_strain": a.plastic_strain, "stress": a.stress, "pi": p.pi, "pj": p.pj,
            "linked": p.linked, "ever_linked": p.ever_linked, "hp": p.hp, "ut": p.ut, "sig": p.sig, "tau": p.tau,
            "slip": p.slip, "ledger": sim.ledger, "energy": energy}


def run_state(kind: str, steps: int = STEPS) -> tuple[dict, dict]:
    sim = threaded_problem(kind)
    sim.run(steps)
    p = sim.pairs
    features = {"broken": int(np.sum((p.linked == 0) & (p.ever_linked == 1))),
                "contacts": int(np.sum((p.linked == 0) & (p.h < 0))), "slipping": int(np.sum(p.slip == 1)),
                "plastic": float(sim.aut.plastic_strain.max()), "rebuilds": sim.rebuilds,
                "pairs": len(p), "regions": len(pair_blocks(p.pi, p.pj, len(sim.aut))[0]) - 1,
                "far": len(pair_blocks(p.pi, p.pj, len(sim.aut))[3]),
                "pair_shares_2": len(pair_schedule(p.pi, p.pj, len(sim.aut)).groups(0, 2))
                if len(p) >= 2 * MIN_PAIRS_PER_THREAD else 1,
                "automaton_blocks": -(-len(sim.aut) // BLOCK),
                "friction": sim.energy()["dissipated"]["friction"]}
    return {k: np.array(v, copy=True) for k, v in final_state(sim).items()}, features


def assert_bitwise(a: dict, b: dict):
    assert a.keys() == b.keys()
    for name in a:
        assert a[name].dtype == b[name].dtype and a[name].shape == b[name].shape, name
        same = np.array_equal(a[name].view(np.uint8), b[name].view(np.uint8))
        assert same, f"{name} differs between thread counts (max |diff| {np.max(np.abs(a[name] - b[name])):.3g})"


def test_pair_blocks_regions_of_one_colour_touch_disjoint_automata():
    rng = np.random.default_rng(3)
    n = 3000
    pi = np.sort(rng.integers(0, n - 1, 9000))
    pj = np.minimum(pi + 1 + rng.integers(0, 40, len(pi)), n - 1)
    long = rng.random(len(pi)) < 0.003
    pj[long] = n - 1 - rng.integers(0, 10, int(long.sum()))
    keep = pj > pi
    pi, pj = pi[keep].astype(np.int32), pj[keep].astype(np.int32)
    bounds, far, region_far, far_pairs = pair_blocks(pi, pj, n)
    assert bounds[0] == 0 and bounds[-1] == len(pi) and np.all(np.diff(bounds) >= 0)
    nreg = len(bounds) - 1
    assert nreg >= 8
    touched = []
    for r in range(nreg):
        k = np.arange(bounds[r], bounds[r + 1])
        k = k[far[k] == 0]
        touched.append(set(pi[k].tolist()) | set(pj[k].tolist()))
    for r in range(nreg):
        for q in range(r + 2, nreg, 2):
            assert not touched[r] & touched[q], (r, q)
    assert np.array_equal(far_pairs, np.flatnonzero(far))
    assert [int(far[bounds[r]:bounds[r + 1]].sum()) for r in range(nreg)] == region_far.tolist()
    assert 0 < len(far_pairs) <= 0.01 * len(pi)
    with pytest.raises(ValueError, match="sorted"):
        pair_blocks(pi[::-1].copy(), pj[::-1].copy(), n)


@pytest.mark.parametrize("kind", ["elastic", "plastic", "renumbered"])
def test_one_and_two_threads_bitwise_in_process(kind, monkeypatch):
    before = threads.get_threads()
    shares = []
    run = threads.run

    def counted(calls):
        shares.append(len(calls))
        return run(calls)

    monkeypatch.setattr(threads, "run", counted)
    try:
        threads.set_threads(1)
        one, feat1 = run_state(kind)
        assert max(shares) == 1
        shares.clear()
        threads.set_threads(2)
        two, feat2 = run_state(kind)
        assert shares.count(2) >= 2 * STEPS, "the 2-thread run did not share the kernels out"
    finally:
        threads.set_threads(before)
    assert feat1 == feat2
    # the run exercises what threads could break: several blocks, switches, contacts
    assert feat1["regions"] >= 8 and feat1["rebuilds"] >= 1
    assert feat1["pair_shares_2"] == 2 and feat1["automaton_blocks"] >= 2
    assert feat1["broken"] > 0 and feat1["contacts"] > 0 and feat1["friction"] > 0.0
    if kind == "plastic":
        assert feat1["plastic"] > 0.0
    else:
        assert feat1["slipping"] > 0
    assert (feat1["far"] > 0) == (kind == "renumbered")
    assert_bitwise(one, two)


CHILD = """
import json, sys, numpy as np
sys.path.insert(0, {tests!r})
from test_threads import run_state
from discrete import threads
state, feat = run_state("elastic")
np.savez({out!r}, **state)
print(json.dumps({{"threads": threads.get_threads(), **feat}}))
"""


def test_one_and_two_threads_bitwise_in_subprocesses(tmp_path):
    results = {}
    for n in (1, 2):
        out = tmp_path / f"state_{n}.npz"
        env = {**os.environ, "NUMBA_NUM_THREADS": str(n), "PYTHONPATH": str(ROOT)}
        code = CHILD.format(tests=str(ROOT / "tests"), out=str(out))
        proc = subprocess.run([sys.executable, "-c", code], env=env, cwd=str(ROOT), capture_output=True,
                              text=True, timeout=600)
        assert proc.returncode == 0, proc.stderr[-3000:]
        info = json.loads(proc.stdout.strip().splitlines()[-1])
        assert info["threads"] == n
        with np.load(out) as f:
            results[n] = ({k: f[k] for k in f.files}, info)
    assert results[1][1]["broken"] > 0 and results[1][1]["slipping"] > 0
    assert_bitwise(results[1][0], results[2][0])


def test_default_threads_divides_the_node_among_local_ranks(monkeypatch):
    monkeypatch.delenv("NUMBA_NUM_THREADS", raising=False)
    for name in threads.LOCAL_RANK_VARIABLES:
        monkeypatch.delenv(name, raising=False)
    cores = os.cpu_count()
    assert threads.local_ranks() == 1
    assert threads.default_threads() == max(1, min(threads.available_cores(), cores))
    monkeypatch.setenv("OMPI_COMM_WORLD_LOCAL_SIZE", str(2 * cores))
    assert threads.local_ranks() == 2 * cores
    assert threads.default_threads() == 1
    monkeypatch.setenv("OMPI_COMM_WORLD_LOCAL_SIZE", "2")
    assert threads.default_threads() == max(1, min(threads.available_cores(), cores // 2))
    monkeypatch.setenv("NUMBA_NUM_THREADS", "3")
    assert threads.default_threads() == 3
    monkeypatch.setenv("NUMBA_NUM_THREADS", "0")
    with pytest.raises(ValueError, match="positive integer"):
        threads.default_threads()
    with pytest.raises(ValueError, match="positive integer"):
        threads.set_threads(0)


def _mpirun(n: int, code: str, extra_env: dict) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if not k.startswith(("OMPI_", "PMIX_", "PRTE_", "NUMBA_"))}
    env.update(OMPI_ALLOW_RUN_AS_ROOT="1", OMPI_ALLOW_RUN_AS_ROOT_CONFIRM="1",
               OMPI_MCA_rmaps_base_oversubscribe="1", PYTHONPATH=str(ROOT), **extra_env)
    cmd = ["mpirun", "-n", str(n)] + [a for k in extra_env for a in ("-x", k)] + [sys.executable, "-c", code]
    return subprocess.run(cmd, env=env, cwd=str(ROOT), capture_output=True, text=True, timeout=300)


@pytest.mark.skipif(os.system("command -v mpirun > /dev/null") != 0, reason="no mpirun")
def test_mpirun_ranks_do_not_oversubscribe_and_env_overrides():
    code = ("import discrete.simulation; from discrete import threads; "
            "print(f'\\nthreads {threads.get_threads()}', flush=True)")
    proc = _mpirun(2, code, {})
    assert proc.returncode == 0, proc.stderr[-3000:]
    counts = [int(c) for c in re.findall(r"^threads (\d+)$", proc.stdout, re.M)]
    assert len(counts) == 2
    assert all(1 <= c <= max(1, os.cpu_count() // 2) for c in counts)
    proc = _mpirun(2, code, {"NUMBA_NUM_THREADS": "2"})
    assert proc.returncode == 0, proc.stderr[-3000:]
    counts = [int(c) for c in re.findall(r"^threads (\d+)$", proc.stdout, re.M)]
    assert counts == [2, 2]


def test_run_returns_in_order_propagates_errors_and_survives_fork():
    before = threads.get_threads()
    try:
        threads.set_threads(2)
        assert threads.run([(lambda a: a + 1, (1,)), (lambda a: a * 10, (3,))]) == [2, 30]
        with pytest.raises(ZeroDivisionError):
            threads.run([(lambda: 1, ()), (lambda: 1 / 0, ())])
        with pytest.raises(ValueError, match="at most"):
            threads.run([(abs, (1,))] * 3)
        assert threads.split(10, 3) == [(0, 3), (3, 6), (6, 10)] and threads.split(2, 5) == [(0, 1), (1, 2)]
        pid = os.fork()
        if pid == 0:
            signal.alarm(30)
            ok = threads.run([(abs, (-1,)), (abs, (-2,))]) == [1, 2]
            os._exit(0 if ok else 1)
        _, status = os.waitpid(pid, 0)
        assert os.WIFEXITED(status) and os.WEXITSTATUS(status) == 0
    finally:
        threads.set_threads(before)


def test_schedule_groups_cover_each_colour_in_order_and_balance_the_pairs():
    rng = np.random.default_rng(5)
    n = 20_000
    pi = np.sort(rng.integers(0, n - 60, 60_000))
    pj = pi + 1 + rng.integers(0, 50, len(pi))
    sch = pair_schedule(pi.astype(np.int32), pj.astype(np.int32), n)
    load = np.diff(sch.bounds)
    for colour in (0, 1):
        ids = np.arange(colour, sch.nreg, 2)
        for parts in (1, 2, 3, 4):
            groups = sch.groups(colour, parts)
            assert 1 <= len(groups) <= parts
            assert np.array_equal(np.concatenate(groups), ids)
            share = [int(load[g].sum()) for g in groups]
            assert max(share) - load[ids].sum() / len(groups) <= load[ids].max()
    # the wide regions have equal widths in automata (the last one up to REGIONS fewer)
    m = n - 40
    pi = np.repeat(np.arange(m), 3).astype(np.int32)
    pj = (pi + np.tile([1, 2, 40], m)).astype(np.int32)
    bounds = pair_schedule(pi, pj, n).bounds
    starts = np.append(pi[bounds[:-1]], n)
    width = np.diff(starts)[0::2]
    assert np.all(width[:-1] == width[0]) and 0 <= width[0] - width[-1] <= REGIONS


def test_scheduled_pair_forces_equal_the_serial_kernel_to_round_off():
    """Every pair is processed exactly once by the region schedule (far pairs included): the
    forces equal those of the serial kernel (no schedule, ascending pairs) to round-off."""
    from discrete import forces as K
    from discrete.records import automaton_arrays, force_sums, pair_arrays
    sim = threaded_problem("renumbered")
    sim.run(20)
    p, a = sim.pairs, sim.aut
    sch = pair_schedule(p.pi, p.pj, len(a))
    assert len(sch.far_pairs) > 0

    def call(schedule):
        f, trq, tsum, ledger = np.zeros_like(a.force), np.zeros_like(a.torque), np.zeros((len(a), 4)), np.zeros(K.N_LEDGER)
        dash = np.zeros((len(a), 3))
        fd, td = dash[:, :2], dash[:, 2]
        pairs = pair_arrays(p, hp=p.hp.copy(), ut=p.ut.copy(), sig=p.sig.copy(), tau=p.tau.copy(), slip=p.slip.copy())
        K.pair_forces(2, automaton_arrays(a), pairs, force_sums(f, trq, fd, td, tsum), sim.dt, sim.period_rate, ledger,
                      schedule=schedule)
        return f, trq, fd, td, tsum, ledger

    before = threads.get_threads()
    try:
        threads.set_threads(2)
        serial, scheduled = call(None), call(sch)
    finally:
        threads.set_threads(before)
    for s, t in zip(serial, scheduled):
        assert np.allclose(s, t, rtol=1e-12, atol=1e-12 * np.max(np.abs(s))), np.max(np.abs(s - t))
    assert np.max(np.abs(serial[0])) > 0.0
