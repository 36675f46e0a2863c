"""Weak scaling of the distributed coupled step for ``python -m hybrid bench --only weak``.

On k ranks the coupled bench geometry (hybrid/bench.py ``_bench_model``: FE block 520 d under a
periodic hex MCA block 450 d, d = 1 m) is k times as wide (as hybrid/scale.py widens it), so the
automata, FE dofs and interface per rank stay those of the bench; the model is
:class:`hybrid.distributed_coupling.DistributedCoupledModel`. Each k runs in its own
``mpirun -n k`` process group (``--oversubscribe`` when k exceeds the cores, and reported so);
weak efficiency E_k = t_1 / t_k, t_k the median step time on k ranks. The launcher is ``mpirun``
on the PATH (``HYBRID_MPIRUN`` overrides it), its extra options come from ``HYBRID_MPIRUN_OPTIONS``
(shell words) and Open MPI's own variables (``OMPI_ALLOW_RUN_AS_ROOT``, ``OMPI_MCA_*``) from the
caller's environment, as the tests set them (tests/conftest.py). One MCA thread per rank unless
``NUMBA_NUM_THREADS`` is set, so that every rank has the same resources on every k.
"""
from __future__ import annotations

import json
import os
import shlex
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from mpi4py import MPI

WEAK_RANKS = (1, 2, 4)
LAUNCHER_VARIABLE = "HYBRID_MPIRUN"
OPTIONS_VARIABLE = "HYBRID_MPIRUN_OPTIONS"
_LAUNCHED_MARKERS = ("OMPI_COMM_WORLD_SIZE", "PMIX_RANK", "PMI_RANK")


def measure(quick: bool = False, n_steps: int = 50, repeats: int = 3) -> dict:
    """On COMM_WORLD (k ranks): the bench model k times as wide, 5 warm-up steps, then ``repeats``
    timings of ``n_steps`` steps (barrier to barrier): step time median / range / all, the
    busiest rank's CPU time per step, the exchange time (``model.timing``), the owned automata per
    rank and the MCA imbalance max / mean - 1."""
    from discrete import threads
    from hybrid.bench import _timed, _bench_model
    from hybrid.distributed_coupling import DistributedCoupledModel
    world = MPI.COMM_WORLD
    k = world.size
    t0 = time.perf_counter()
    model = _bench_model(quick, world, DistributedCoupledModel, width_factor=k, x_strips=True)
    setup = world.allreduce(time.perf_counter() - t0, MPI.MAX)
    for _ in range(5):
        model.step()
    wall, cpu, exch = [], [], []
    for _ in range(repeats):
        before = model.timing["exchange"]
        c0 = time.process_time()
        wall.append(_timed(model.step, n_steps, world))
        cpu.append(world.allreduce((time.process_time() - c0) / n_steps, MPI.MAX))
        exch.append(world.allreduce((model.timing["exchange"] - before) / n_steps, MPI.MAX))
    owned = world.allgather(len(model.mca.own_rows))
    return {"ranks": k, "width_factor": k, "fe_dofs": world.allreduce(2 * model.solid.n_owned_nodes, MPI.SUM),
            "automata": len(model.packing), "interface_nodes": model.map.n_slots,
            "automata_per_rank": owned, "mca_imbalance": model.mca.imbalance(),
            "fe_partition": "x strips (meshes.builders.x_strip_owner)",
            "threads_per_rank": threads.get_threads(), "setup_s": setup,
            "steps_timed": n_steps, "repeats": repeats,
            "step_ms": 1e3 * statistics.median(wall), "step_ms_range": [1e3 * min(wall), 1e3 * max(wall)],
            "step_ms_all": [1e3 * t for t in wall], "cpu_ms_max_rank": 1e3 * statistics.median(cpu),
            "exchange_ms": 1e3 * statistics.median(exch)}


def measure_to_file(path: str, quick: bool, n_steps: int, repeats: int) -> None:
    result = measure(quick, n_steps, repeats)
    if MPI.COMM_WORLD.rank == 0:
        Path(path).write_text(json.dumps(result))


def launch_environment() -> dict[str, str]:
    """The caller's environment for a nested ``mpirun``: this worktree first on PYTHONPATH, one
    MCA thread per rank unless NUMBA_NUM_THREADS is set; when this process was itself started by
    a launcher, that launcher's Open MPI / PMIx variables removed (the user's
    ``OMPI_ALLOW_RUN_AS_ROOT*`` kept)."""
    env = dict(os.environ)
    if any(m in env for m in _LAUNCHED_MARKERS):
        env = {k: v for k, v in env.items()
               if not k.startswith(("OMPI_", "PMIX_", "PRTE_", "PMI_")) or k.startswith("OMPI_ALLOW_RUN_AS_ROOT")}
    root = str(Path(__file__).resolve().parents[1])
    env["PYTHONPATH"] = root + os.pathsep + env.get("PYTHONPATH", "") if env.get("PYTHONPATH") else root
    env.setdefault("NUMBA_NUM_THREADS", "1")
    return env


def mpirun_command(ranks: int, cores: int, env: dict[str, str]) -> tuple[list[str], bool]:
    """``[launcher, *options, -n, ranks, (--oversubscribe)]`` and whether ``ranks > cores``."""
    if not (isinstance(ranks, int) and ranks >= 1):
        raise ValueError(f"weak scaling: ranks must be a positive integer, got {ranks!r}")
    launcher = env.get(LAUNCHER_VARIABLE) or shutil.which("mpirun", path=env.get("PATH"))
    if not launcher:
        raise FileNotFoundError(f"weak scaling: no mpirun on the PATH (set {LAUNCHER_VARIABLE} to the launcher)")
    over = ranks > cores
    cmd = [*shlex.split(launcher), *shlex.split(env.get(OPTIONS_VARIABLE, "")), "-n", str(ranks)]
    return cmd + (["--oversubscribe"] if over else []), over


def run_ranks(ranks=WEAK_RANKS, quick: bool = False, n_steps: int = 50, repeats: int = 3,
              timeout: float = 3600.0) -> dict:
    """:func:`measure` under ``mpirun -n k`` for each k of ``ranks`` (each in its own process
    group), then ``weak_efficiency`` t_1 / t_k per k (median step times; also from the busiest
    rank's CPU time, less sensitive to other load; the machine's 1-minute load average before and
    after each k). A failed k is reported with its stderr."""
    from discrete.threads import available_cores
    cores = available_cores()
    env = launch_environment()
    out: dict = {"weak_ranks": list(ranks), "weak_cores": cores, "weak_runs": []}
    with tempfile.TemporaryDirectory() as tmp:
        for k in ranks:
            path = os.path.join(tmp, f"weak_{k}.json")
            cmd, over = mpirun_command(k, cores, env)
            load = os.getloadavg()[0]
            code = f"from hybrid.weak import measure_to_file as m; m({path!r}, {bool(quick)!r}, {n_steps}, {repeats})"
            proc = subprocess.run([*cmd, sys.executable, "-c", code], env=env, capture_output=True, text=True,
                                  timeout=timeout)
            entry = {"ranks": k, "oversubscribed": over, "command": shlex.join(cmd),
                     "load_average_1min_before_after": [load, os.getloadavg()[0]]}
            if proc.returncode != 0 or not os.path.exists(path):
                entry["error"] = f"exit {proc.returncode}: {proc.stderr[-2000:]}"
            else:
                entry.update(json.loads(Path(path).read_text()))
            out["weak_runs"].append(entry)
    runs = {r["ranks"]: r for r in out["weak_runs"] if "error" not in r}
    if 1 in runs:
        base = runs[1]
        out["weak_efficiency"] = {str(k): base["step_ms"] / r["step_ms"] for k, r in runs.items()}
        out["weak_cpu_efficiency"] = {str(k): base["cpu_ms_max_rank"] / r["cpu_ms_max_rank"] for k, r in runs.items()}
    out["weak_mca_imbalance"] = {str(k): r["mca_imbalance"] for k, r in runs.items()}
    out["weak_oversubscribed"] = {str(r["ranks"]): r["oversubscribed"] for r in out["weak_runs"]}
    return out


def run(quick: bool = False) -> dict:
    """The bench entry: k = 1, 2, 4 ranks, 50 steps x 3 repeats (quick: the quick bench geometry,
    10 steps)."""
    if MPI.COMM_WORLD.size > 1:
        return {"weak_skipped": "run the weak-scaling bench on one rank (it starts its own mpirun)"}
    return run_ranks(WEAK_RANKS, quick=quick, n_steps=10 if quick else 50, repeats=3)
