"""Continuum performance figures for ``python -m hybrid bench`` (JSON, one run, ratios in-run).

``fe_mdof_steps_per_s``: the project's elastic-plastic step (fused Numba stress update + nodal
forces, lumped-mass leapfrog) in million dofs x steps per second; ``fe_baseline_mdof_steps_per_s``:
the same step with the force re-assembled every step from ``inner(sigma, grad(w)) dx`` by
``dolfinx.fem.petsc.assemble_vector`` with a DG0 stress, on the same mesh and state.
``fe_cache_*`` (:func:`cache_flush`): the coupled bench's FE block (LinearElastic P1) stepped alone and
right after a 40 MB write (an MCA step's worth of cache eviction), and the bytes each kernel of its
step streams.
"""
from __future__ import annotations

import json
import os
import statistics
import tempfile
import time

import numpy as np
from mpi4py import MPI

from continuum import compat, kernels
from continuum.loads import Fixed, PrescribedVelocity
from continuum.materials import WilkinsPlastic


def measure(h: float, n_steps: int) -> dict:
    """Time both steps on this communicator; returns global figures (on every rank)."""
    from continuum.solver import ExplicitSolid
    from meshes.builders import rectangle

    comm = MPI.COMM_WORLD
    tm = rectangle(1.0, 1.0, h, comm)
    mat = WilkinsPlastic(E=200e9, nu=0.3, rho=7800.0, yield_stress=250e6, hardening=1e9)
    solver = ExplicitSolid(tm, mat, bcs=[Fixed("bottom"), PrescribedVelocity("top", 1, 20.0)])
    n_dofs = comm.allreduce(2 * solver.n_owned_nodes, MPI.SUM)
    for _ in range(20):
        solver.step()

    ufl = compat.ufl
    T = compat.tensor_space(tm.mesh, "DG", 0)
    sigma = compat.dolfinx.fem.Function(T)
    sig_dofs = compat.cell_dofs(T)[: solver.n_owned_cells, 0]
    form = compat.compile_form(ufl.inner(sigma, ufl.grad(ufl.TestFunction(solver.V))) * ufl.dx)
    b = compat.assemble_vector_petsc(form)

    def baseline_forces() -> None:
        visc = 0.0
        kernels.wilkins_update(solver.v.x.array, solver.dt, solver.cell_nodes, solver.grad, solver.area,
                               mat.lam, mat.mu, mat.rho, mat.c_p, mat.yield_stress, mat.hardening, visc, visc,
                               solver.stress, solver.eps_p, solver.plastic_work, solver.viscous_work,
                               solver.force, False, solver.grad, solver.area)
        arr = sigma.x.array.reshape(-1, 4)
        arr[sig_dofs] = solver.stress[:, [0, 3, 3, 1]]
        compat.scatter_forward(sigma.x)
        compat.assemble_vector_into(b, form)
        with b.localForm() as loc:
            solver.force[:] = -loc.array_r
        compat.scatter_forward(solver._f.x)

    state = (solver.u.x.array.copy(), solver.v.x.array.copy(), solver.stress.copy(), solver.eps_p.copy())
    solver._internal_forces()
    f_project = solver.force.copy()
    solver.u.x.array[:], solver.v.x.array[:], solver.stress[:], solver.eps_p[:] = (a.copy() for a in state)
    baseline_forces()
    f_baseline = solver.force.copy()
    n_own = 2 * solver.n_owned_nodes
    diff = comm.allreduce(float(np.max(np.abs(f_project[:n_own] - f_baseline[:n_own]))), MPI.MAX)
    scale = comm.allreduce(float(np.max(np.abs(f_project[:n_own]))), MPI.MAX)
    plastic_cells = comm.allreduce(int(np.count_nonzero(solver.eps_p)), MPI.SUM)

    comm.Barrier()
    t0 = time.perf_counter()
    for _ in range(n_steps):
        solver.step()
    comm.Barrier()
    t_project = time.perf_counter() - t0

    project_forces = solver._internal_forces
    solver._internal_forces = lambda: (baseline_forces(), True)[1]
    comm.Barrier()
    t0 = time.perf_counter()
    for _ in range(n_steps):
        solver.step()
    comm.Barrier()
    t_baseline = time.perf_counter() - t0
    solver._internal_forces = project_forces
    return {"ranks": comm.size, "dofs": n_dofs, "steps": n_steps,
            "cells": comm.allreduce(solver.n_owned_cells, MPI.SUM),
            "mdof_steps_per_s": n_dofs * n_steps / t_project / 1e6,
            "baseline_mdof_steps_per_s": n_dofs * n_steps / t_baseline / 1e6,
            "speedup": t_baseline / t_project,
            "force_max_rel_difference": diff / scale, "plastic_cells_at_check": plastic_cells}


def step_traffic(solver) -> dict:
    """Bytes one LinearElastic P1 step streams, per kernel, from the sizes of the arrays it uses: kick
    (v read and written, force, the inverse mass: per node when both components agree), drift (u read
    and written, v), forces (per cell: cell_nodes, the two stored gradients, area; per dof: u read,
    force zeroed then accumulated); ``working_set`` the distinct arrays the step touches, and
    ``stored_stress`` the cell stress array the step no longer writes."""
    nodal = solver.u.x.array.nbytes
    inv_mass = solver._inv_node_mass if solver._inv_node_mass is not None else solver.inv_mass
    grad = solver._grad01 if solver._grad01 is not None else solver.grad
    cells = solver.cell_nodes.nbytes + grad.nbytes + solver.area.nbytes
    kick = 3 * nodal + inv_mass.nbytes
    drift = 3 * nodal
    forces = cells + 4 * nodal
    dofs = solver.u.x.array.size
    return {"kick": kick, "drift": drift, "forces": forces, "per_dof": (kick + drift + forces) / dofs,
            "working_set": cells + 3 * nodal + inv_mass.nbytes, "per_cell_arrays": cells / solver.n_owned_cells,
            "stored_stress": solver.n_owned_cells * 4 * 8}


def cache_flush(quick: bool = False, repeats: int = 3, flush_mb: float = 40.0) -> dict:
    """The FE step of ``hybrid.bench.coupled_step`` (same mesh, material and boundary conditions, no
    MCA) timed ``repeats`` times alone (back to back) and after a write of ``flush_mb`` MB before each
    step (only the step timed): ms per step, median and range over the repetitions, and
    :func:`step_traffic` of the step."""
    from continuum.loads import Ricker
    from continuum.solver import ExplicitSolid
    from continuum.verification import ROCK
    from meshes.builders import rectangle

    comm = MPI.COMM_WORLD
    width, height = (40.0, 100.0) if quick else (100.0, 520.0)
    n_steps = 10 if quick else 50
    tm = rectangle(width, height, 1.0, comm, origin=(0.0, -height), names={"top": "interface"}, structured=True)
    wavelet = Ricker(ROCK.c_p / 20.0)
    solid = ExplicitSolid(tm, ROCK, bcs=[PrescribedVelocity("bottom", 1, lambda t: 1e-3 * wavelet(t)),
                                         Fixed("left", 0), Fixed("right", 0)])
    for _ in range(5):
        solid.step()
    flush = np.zeros(int(flush_mb * 1e6 / 8))
    alone, flushed = [], []
    for _ in range(repeats):
        comm.Barrier()
        t0 = time.perf_counter()
        for _ in range(n_steps):
            solid.step()
        alone.append(comm.allreduce((time.perf_counter() - t0) / n_steps, MPI.MAX))
        total = 0.0
        for _ in range(n_steps):
            flush += 1.0
            comm.Barrier()
            t0 = time.perf_counter()
            solid.step()
            total += time.perf_counter() - t0
        flushed.append(comm.allreduce(total / n_steps, MPI.MAX))
    traffic = step_traffic(solid)
    ms = [1e3 * a for a in alone], [1e3 * f for f in flushed]
    return {"fe_cache_dofs": comm.allreduce(2 * solid.n_owned_nodes, MPI.SUM), "fe_cache_steps": n_steps,
            "fe_cache_flush_mb": flush_mb, "fe_cache_step_ms": statistics.median(ms[0]),
            "fe_cache_step_ms_range": [min(ms[0]), max(ms[0])],
            "fe_cache_flushed_step_ms": statistics.median(ms[1]),
            "fe_cache_flushed_step_ms_range": [min(ms[1]), max(ms[1])],
            "fe_cache_flush_penalty_ms": statistics.median(ms[1]) - statistics.median(ms[0]),
            "fe_step_bytes": {k: traffic[k] for k in ("kick", "drift", "forces")},
            "fe_step_bytes_per_dof": traffic["per_dof"], "fe_step_working_set_mb": traffic["working_set"] / 1e6,
            "fe_step_cell_bytes": traffic["per_cell_arrays"],
            "fe_step_stress_not_written_mb": traffic["stored_stress"] / 1e6}


def measure_to_file(path: str, h: float, n_steps: int) -> None:
    result = measure(h, n_steps)
    if MPI.COMM_WORLD.rank == 0:
        with open(path, "w") as fh:
            json.dump(result, fh)


def run(quick: bool = False) -> dict:
    """Figures on 1 rank (this process) and 2 ranks (``mpirun -n 2`` subprocess)."""
    from continuum.verification import mpirun

    h, n_steps = (1 / 120, 20) if quick else (1 / 390, 100)
    one = measure(h, n_steps)
    with tempfile.TemporaryDirectory() as tmp:
        path = os.path.join(tmp, "bench2.json")
        proc = mpirun(2, f"from continuum.bench import measure_to_file as m; m({path!r}, {h!r}, {n_steps})")
        two = json.load(open(path)) if proc.returncode == 0 else {"error": proc.stderr[-2000:]}
    out = {"fe_dofs": one["dofs"], "fe_cells": one["cells"], "fe_steps": n_steps,
           "fe_mdof_steps_per_s": {"1": one["mdof_steps_per_s"], "2": two.get("mdof_steps_per_s")},
           "fe_baseline_mdof_steps_per_s": {"1": one["baseline_mdof_steps_per_s"],
                                            "2": two.get("baseline_mdof_steps_per_s")},
           "fe_speedup_over_baseline": {"1": one["speedup"], "2": two.get("speedup")},
           "fe_force_max_rel_difference": {"1": one["force_max_rel_difference"],
                                           "2": two.get("force_max_rel_difference")},
           "fe_plastic_cells": one["plastic_cells_at_check"]}
    if "error" in two:
        out["fe_2_ranks_error"] = two["error"]
    out.update(cache_flush(quick))
    return out
