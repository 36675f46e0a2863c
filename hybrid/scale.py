"""Large coupled runs for ``python -m hybrid bench --only scale``: the coupled bench geometry
(hybrid/bench.py ``coupled_step``: an FE block 520 d high under a periodic hex MCA layer 450 d
high, d = 1 m, structured P1 mesh of step d) widened to ``width`` d, so that the automata count,
the FE dofs and the interface all grow linearly with the width. ``FULL_WIDTH`` = 1936 d gives
1 006 720 automata on 2.0 M FE dofs; the bench runs it at 1/16, 1/4 and 1, each size in its own
process (its own peak RSS), and reports the set-up time split into its parts, the peak RSS, the
bytes per automaton and the coupled, FE-alone and MCA-alone step times.
"""
from __future__ import annotations

import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from mpi4py import MPI

FULL_WIDTH = 1936
FE_HEIGHT = 520.0
MCA_HEIGHT = 450.0


def rss_bytes() -> int:
    """Current resident set size of this process [bytes] (Linux /proc/self/statm)."""
    with open("/proc/self/statm") as fh:
        return int(fh.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")


def peak_rss_bytes() -> int:
    """Peak resident set size of this process so far [bytes] (getrusage, ru_maxrss in KiB on Linux)."""
    return int(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss) * 1024


def build(width: float, fe_height: float = FE_HEIGHT, mca_height: float = MCA_HEIGHT, d: float = 1.0):
    """The widened bench model; returns (model, set-up wall seconds per part, CPU seconds per part,
    RSS after each part)."""
    from continuum.loads import Fixed, PrescribedVelocity, Ricker
    from continuum.solver import ExplicitSolid
    from continuum.verification import ROCK
    from discrete.packing import Packing, lattice_points
    from hybrid.coupling import CoupledModel
    from hybrid.verification import mca_material
    from meshes.builders import rectangle

    if not (width >= 4 * d and fe_height >= d and mca_height >= d):
        raise ValueError(f"scale.build: width >= 4 d and heights >= d needed, got width {width}, fe_height "
                         f"{fe_height}, mca_height {mca_height} (d = {d})")
    comm = MPI.COMM_WORLD
    setup, cpu, rss = {}, {}, {"start": rss_bytes()}
    clock = [time.perf_counter(), time.process_time()]

    def lap(name: str) -> None:
        now = (time.perf_counter(), time.process_time())
        setup[name], cpu[name] = now[0] - clock[0], now[1] - clock[1]
        clock[:] = now

    tm = rectangle(width, fe_height, d, origin=(0.0, -fe_height), names={"top": "interface"}, structured=True)
    lap("mesh")
    wavelet = Ricker(ROCK.c_p / (20 * d))
    solid = ExplicitSolid(tm, ROCK, bcs=[PrescribedVelocity("bottom", 1, lambda t: 1e-3 * wavelet(t)),
                                         Fixed("left", 0), Fixed("right", 0)])
    lap("fe_solid")
    rss["fe"] = rss_bytes()
    packing = Packing(lattice_points("hex", d, 0.0, width - 0.5 * d, 0.0, mca_height), d, 0, "hex", period_x=width)
    lap("packing")
    rss["packing"] = rss_bytes()
    model = CoupledModel(solid, packing, [mca_material(ROCK)], "interface")
    lap("coupled_model")
    setup.update({f"coupled_model/{k}": v for k, v in model.setup_timing.items()})
    cpu.update({f"coupled_model/{k}": v for k, v in model.setup_cpu.items()})
    rss["model"] = rss_bytes()
    comm.Barrier()
    return model, setup, cpu, rss


def measure(width: float, n_steps: int = 10, repeats: int = 3) -> dict:
    """Build at ``width`` after a JIT warm-up on a small model, then ``repeats`` interleaved timings of
    ``n_steps`` coupled, FE-alone and MCA-alone steps (the fastest of each); figures of rank 0's
    process (the MCA lives there). Memory: ``bytes_per_automaton`` = (peak RSS - RSS before the
    build) / automata, everything of the model (FE included) charged to the automata; meaningful in
    a fresh process (:func:`run_sizes`), where the peak is this model's; ``mca_bytes_per_automaton``
    the RSS growth over the CoupledModel construction (MCA state and coupling maps) per automaton."""
    from hybrid.bench import _timed
    comm = MPI.COMM_WORLD
    t0 = time.perf_counter()
    warm = build(16.0, 20.0, 10.0)[0]
    warm.step()
    warm.solid.step()
    if warm.mca is not None:
        warm.mca.step()
    del warm
    jit = time.perf_counter() - t0
    rss_before = rss_bytes()
    peak_before = peak_rss_bytes()
    model, setup, cpu, rss = build(float(width))
    n_aut = len(model.packing)
    model.step()
    times = {"coupled": [], "fe": [], "mca": []}
    for _ in range(repeats):
        times["coupled"].append(_timed(model.step, n_steps, comm))
        times["fe"].append(_timed(model.solid.step, n_steps, comm))
        mca_t = _timed(model.mca.step, n_steps, MPI.COMM_SELF) if model.mca is not None else None
        times["mca"].append(comm.bcast(mca_t, root=0))
    coupled, fe, mca = (min(times[k]) for k in ("coupled", "fe", "mca"))
    peak, rss_after = peak_rss_bytes(), rss_bytes()
    dofs = comm.allreduce(2 * model.solid.n_owned_nodes, MPI.SUM)
    setup_total = sum(v for k, v in setup.items() if "/" not in k)
    return {"width": float(width), "automata": n_aut, "fe_dofs": dofs, "interface_nodes": model.map.n_slots,
            "ranks": comm.size, "jit_warmup_s": jit, "setup_s": setup_total, "setup_parts_s": setup,
            "setup_cpu_s": sum(v for k, v in cpu.items() if "/" not in k), "setup_parts_cpu_s": cpu,
            "peak_rss_bytes": peak, "peak_rss_before_model_bytes": peak_before, "rss_before_model_bytes": rss_before,
            "rss_after_steps_bytes": rss_after,
            "bytes_per_automaton": (peak - rss_before) / n_aut,
            "resident_bytes_per_automaton": (rss_after - rss_before) / n_aut,
            "mca_bytes_per_automaton": (rss["model"] - rss["packing"]) / n_aut,
            "fe_bytes_per_dof": (rss["fe"] - rss["start"]) / dofs,
            "steps_timed": n_steps, "repeats": repeats,
            "coupled_step_ms": 1e3 * coupled, "fe_step_ms": 1e3 * fe, "mca_step_ms": 1e3 * mca,
            "coupling_overhead_fraction": (coupled - fe - mca) / coupled,
            "steps_ms_all": {k: [1e3 * t for t in v] for k, v in times.items()}}


def measure_to_file(path: str, width: float, n_steps: int, repeats: int) -> None:
    result = measure(width, n_steps, repeats)
    if MPI.COMM_WORLD.rank == 0:
        Path(path).write_text(json.dumps(result))


def run_sizes(widths, n_steps: int, repeats: int, timeout: float = 3600.0) -> dict:
    """:func:`measure` at each width in a fresh single-rank process; ``scale_growth_over_linear``:
    for each pair of consecutive sizes, the growth of each set-up part (wall, and CPU under
    ``cpu/``: less disturbed on a shared machine), of the step time and of the model's peak
    memory divided by the automata ratio (1 = linear)."""
    root = str(Path(__file__).resolve().parents[1])
    env = {k: v for k, v in os.environ.items() if not k.startswith(("OMPI_", "PMIX_", "PRTE_"))}
    env["PYTHONPATH"] = root + os.pathsep + env.get("PYTHONPATH", "")
    out: dict = {"scale_widths_d": [float(w) for w in widths], "scale_runs": []}
    with tempfile.TemporaryDirectory() as tmp:
        for w in widths:
            path = os.path.join(tmp, f"scale_{w}.json")
            code = f"from hybrid.scale import measure_to_file as m; m({path!r}, {float(w)!r}, {n_steps}, {repeats})"
            proc = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                                  timeout=timeout)
            if proc.returncode != 0:
                out["scale_runs"].append({"width": float(w), "error": proc.stderr[-2000:]})
                continue
            out["scale_runs"].append(json.loads(Path(path).read_text()))
    ok = [r for r in out["scale_runs"] if "error" not in r]
    growth = {}
    for small, large in zip(ok[:-1], ok[1:]):
        ratio = large["automata"] / small["automata"]
        g = {k: large["setup_parts_s"][k] / small["setup_parts_s"][k] / ratio
             for k in large["setup_parts_s"] if small["setup_parts_s"].get(k, 0.0) > 0.0}
        g["setup_s"] = large["setup_s"] / small["setup_s"] / ratio
        g.update({f"cpu/{k}": large["setup_parts_cpu_s"][k] / small["setup_parts_cpu_s"][k] / ratio
                  for k in large["setup_parts_cpu_s"] if small["setup_parts_cpu_s"].get(k, 0.0) > 0.0})
        g["cpu/setup_s"] = large["setup_cpu_s"] / small["setup_cpu_s"] / ratio
        g["coupled_step_ms"] = large["coupled_step_ms"] / small["coupled_step_ms"] / ratio
        g["peak_rss_bytes"] = (large["peak_rss_bytes"] - large["rss_before_model_bytes"]) / (
            small["peak_rss_bytes"] - small["rss_before_model_bytes"]) / ratio
        growth[f"{small['automata']}->{large['automata']}"] = {"automata_ratio": ratio, **g}
    if growth:
        out["scale_growth_over_linear"] = growth
    return out


def run(quick: bool = False) -> dict:
    """The bench entry: widths FULL_WIDTH x (1/16, 1/4, 1) (quick: 1/64, 1/16), 10 steps x 3 repeats."""
    if MPI.COMM_WORLD.size > 1:
        return {"scale_skipped": "run the scale bench on one rank (it starts its own processes)"}
    fractions = (1 / 64, 1 / 16) if quick else (1 / 16, 1 / 4, 1.0)
    widths = [max(8, round(FULL_WIDTH * f)) for f in fractions]
    return run_sizes(widths, n_steps=5 if quick else 10, repeats=3)
