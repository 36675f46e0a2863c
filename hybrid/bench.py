"""Coupled-model performance for ``python -m hybrid bench`` (JSON, one run, ratios in-run).

``hybrid_step_ms``: one coupled step on an FE block (>= 100k dofs) under an MCA block
(>= 50k automata); ``coupling_overhead_fraction`` = (coupled step - FE step - MCA step) /
coupled step, the FE and MCA steps timed alone on the same objects in the same run
(five interleaved repetitions, the fastest of each kept; also the median and range of the
repetitions' own ratios). ``scale`` (hybrid/scale.py, ``--only scale``, opt-in): the 10^6-automata
coupled run at three sizes. ``dcouple`` / ``dcouple4x`` (opt-in): the distributed coupled step at the
bench size / 4x, 2 ranks against 1; ``weak`` (hybrid/weak.py, opt-in): weak scaling on 1, 2, 4 ranks. ``subcycling_*``: sub-cycling
against the common step; ``sliding_*``: two bodies in sliding contact (:func:`sliding_contact`);
``output_*`` (``--only output``): binary automata frame against the ASCII VTU writer (:func:`output`).
"""
from __future__ import annotations

import time

from mpi4py import MPI

from continuum.loads import Fixed, PrescribedVelocity, Ricker
from continuum.solver import ExplicitSolid
from continuum.verification import ROCK
from discrete.packing import Packing, lattice_points
from hybrid.coupling import CoupledModel
from hybrid.verification import mca_material
from meshes.builders import rectangle


def _timed(fn, n: int, comm: MPI.Comm) -> float:
    comm.Barrier()
    t0 = time.perf_counter()
    for _ in range(n):
        fn()
    comm.Barrier()
    return (time.perf_counter() - t0) / n


def _timed_after(fn, before, n: int, comm: MPI.Comm) -> float:
    """Mean wall time of ``fn`` over ``n`` calls, each preceded by an untimed ``before`` (so that
    ``fn`` starts with the caches ``before`` left)."""
    comm.Barrier()
    total = 0.0
    for _ in range(n):
        before()
        t0 = time.perf_counter()
        fn()
        total += time.perf_counter() - t0
    comm.Barrier()
    return total / n


def run(quick: bool = False) -> dict:
    return {**coupled_step(quick), **subcycling_speedup(quick), **sliding_contact(quick), **rough_sliding_rate(quick)}


def coupled_step(quick: bool = False, repeats: int = 5) -> dict:
    """The coupled bench step (module docstring), ``repeats`` interleaved repetitions of coupled,
    FE-alone and MCA-alone runs: ``coupling_overhead_fraction`` from the fastest of each,
    ``coupling_overhead_fraction_median`` / ``_range`` over the repetitions (each repetition's
    own ratio); ``hybrid_exchange_ms`` the coupled step's time outside the FE and MCA steps
    (gather, interpolation, restriction, force scatter; ``model.timing``) and
    ``hybrid_fe_in_coupled_ms`` / ``hybrid_mca_in_coupled_ms`` their times inside the coupled
    step (the rest of the overhead: cache reloads of each model's arrays after the other ran).
    ``hybrid_fe_step_after_mca_ms`` / ``hybrid_mca_step_after_fe_ms``: each model's step alone
    but timed right after an untimed step of the other (rank 0's times), its caches as inside the
    coupled step; ``coupling_overhead_fraction_after_other`` the overhead over those (what the
    coupling adds beyond the two steps and their cache reloads)."""
    import statistics
    comm = MPI.COMM_WORLD
    n_steps = 10 if quick else 50
    model = _bench_model(quick, comm, CoupledModel)
    solid, packing = model.solid, model.packing
    for _ in range(5):
        model.step()
    times = {"coupled": [], "fe": [], "mca": [], "exchange": [], "fe_in_coupled": [], "mca_in_coupled": [],
             "fe_after_mca": [], "mca_after_fe": []}
    mca_step = model.mca.step if model.mca is not None else (lambda: None)
    for _ in range(repeats):
        before = dict(model.timing)
        times["coupled"].append(_timed(model.step, n_steps, comm))
        for key, part in (("exchange", "exchange"), ("fe_in_coupled", "fe"), ("mca_in_coupled", "mca")):
            times[key].append(comm.allreduce((model.timing[part] - before[part]) / n_steps, MPI.MAX))
        times["fe"].append(_timed(solid.step, n_steps, comm))
        mca_t = _timed(model.mca.step, n_steps, MPI.COMM_SELF) if model.mca is not None else None
        times["mca"].append(model.comm.bcast(mca_t, root=0))
        times["fe_after_mca"].append(comm.bcast(_timed_after(solid.step, mca_step, n_steps, comm), root=0))
        times["mca_after_fe"].append(comm.bcast(_timed_after(mca_step, solid.step, n_steps, comm), root=0))
    coupled, fe, mca, fe_cold, mca_cold = (min(times[k]) for k in ("coupled", "fe", "mca", "fe_after_mca",
                                                                     "mca_after_fe"))
    per_rep = [(c - f - m) / c for c, f, m in zip(times["coupled"], times["fe"], times["mca"])]
    per_rep_cold = [(c - f - m) / c for c, f, m in zip(times["coupled"], times["fe_after_mca"], times["mca_after_fe"])]
    dofs = comm.allreduce(2 * solid.n_owned_nodes, MPI.SUM)
    return {"hybrid_fe_dofs": dofs, "hybrid_automata": len(packing), "hybrid_interface_nodes": model.map.n_slots,
            "hybrid_steps_timed": n_steps, "hybrid_ranks": comm.size, "hybrid_repeats": repeats,
            "hybrid_step_ms": 1e3 * coupled, "hybrid_fe_step_ms": 1e3 * fe, "hybrid_mca_step_ms": 1e3 * mca,
            "coupling_overhead_fraction": (coupled - fe - mca) / coupled,
            "coupling_overhead_fraction_median": statistics.median(per_rep),
            "coupling_overhead_fraction_range": [min(per_rep), max(per_rep)],
            "hybrid_exchange_ms": 1e3 * min(times["exchange"]),
            "coupling_exchange_fraction": min(times["exchange"]) / coupled,
            "hybrid_fe_in_coupled_ms": 1e3 * min(times["fe_in_coupled"]),
            "hybrid_mca_in_coupled_ms": 1e3 * min(times["mca_in_coupled"]),
            "hybrid_fe_step_after_mca_ms": 1e3 * fe_cold, "hybrid_mca_step_after_fe_ms": 1e3 * mca_cold,
            "coupling_overhead_fraction_after_other": (coupled - fe_cold - mca_cold) / coupled,
            "coupling_overhead_fraction_after_other_median": statistics.median(per_rep_cold),
            "coupling_overhead_fraction_after_other_range": [min(per_rep_cold), max(per_rep_cold)]}


def _bench_model(quick: bool, comm: MPI.Comm, cls=CoupledModel, width_factor: int = 1,
                 x_strips: bool = False) -> CoupledModel:
    """The coupled bench geometry: FE block (bottom driven by a Ricker velocity pulse, rollers at
    the sides) under a periodic MCA block, mesh step = automaton size, on ``comm``; ``width_factor``
    widens it (as hybrid/scale.py does: automata, FE dofs and interface grow with the factor);
    ``x_strips``: the FE partitioned in vertical strips (meshes.builders.x_strip_owner)."""
    if not (isinstance(width_factor, int) and not isinstance(width_factor, bool) and width_factor >= 1):
        raise ValueError(f"bench model: width_factor must be a positive integer, got {width_factor!r}")
    d = 1.0
    width, fe_height, mca_height = (40.0, 100.0, 100.0) if quick else (100.0, 520.0, 450.0)
    width *= width_factor
    tm = rectangle(width, fe_height, d, comm, origin=(0.0, -fe_height), names={"top": "interface"}, structured=True,
                   x_strips=x_strips)
    wavelet = Ricker(ROCK.c_p / (20 * d))
    solid = ExplicitSolid(tm, ROCK, bcs=[PrescribedVelocity("bottom", 1, lambda t: 1e-3 * wavelet(t)),
                                         Fixed("left", 0), Fixed("right", 0)])
    packing = Packing(lattice_points("hex", d, 0.0, width - 0.5 * d, 0.0, mca_height), d, 0, "hex", period_x=width)
    return cls(solid, packing, [mca_material(ROCK)], "interface")


def distributed_coupled_step_4x(quick: bool = False, repeats: int = 3) -> dict:
    """:func:`distributed_coupled_step` at 4x the bench size (the bench geometry 4x as wide: 4x the
    automata, FE dofs and interface nodes, the FE cut in vertical strips); keys ``dcouple4x_*``."""
    return distributed_coupled_step(quick, repeats, size_factor=4)


def distributed_coupled_step(quick: bool = False, repeats: int = 3, size_factor: int = 1) -> dict:
    """The coupled bench step (:func:`coupled_step` geometry, ``size_factor`` times as wide; keys
    ``dcouple_*`` at factor 1, ``dcouple{size_factor}x_*`` otherwise; above factor 1 the FE is cut
    in vertical strips, meshes.builders.x_strip_owner, which keeps the periodic seam on one rank as
    DistributedCoupledModel requires, else DOLFINx's graph partition) with the distributed MCA
    (hybrid/distributed_coupling.py) on all ranks of COMM_WORLD, and (when run on 2 ranks) the same
    model on one rank (rank 0, COMM_SELF, the other rank idle at a barrier), ``repeats``
    interleaved repetitions: ms per step, 2-rank parallel efficiency T1 / (2 T2) (median and range
    of the repetitions' own ratios), the MCA imbalance and the exchange time of the 2-rank step;
    The 1-rank model runs inside the same ``mpirun``, so its MCA has the thread count of one rank
    there (``discrete.threads``: cores / local ranks = 1 on 2 cores): 1 core against 2 cores.
    ``dcouple_cpu_*``: the same from CPU seconds (the busiest rank's), a figure less sensitive to
    other load on a shared machine (MPI waits busy-poll, so waiting still counts)."""
    import statistics

    from hybrid.distributed_coupling import DistributedCoupledModel
    world = MPI.COMM_WORLD
    n_steps = 10 if quick else 50
    strips = size_factor > 1
    model = _bench_model(quick, world, DistributedCoupledModel, size_factor, x_strips=strips)
    single = (_bench_model(quick, MPI.COMM_SELF, DistributedCoupledModel, size_factor, x_strips=strips)
              if world.size > 1 and world.rank == 0 else None)
    for m in (model, single):
        if m is not None:
            for _ in range(5):
                m.step()
    t_world, t_single, exch, cpu_world, cpu_single = [], [], [], [], []
    for _ in range(repeats):
        if world.size > 1:
            world.Barrier()
            c0 = time.process_time()
            t1 = _timed(single.step, n_steps, MPI.COMM_SELF) if single is not None else None
            c1 = (time.process_time() - c0) / n_steps
            world.Barrier()
            t_single.append(world.bcast(t1, root=0))
            cpu_single.append(world.bcast(c1, root=0))
        before = model.timing["exchange"]
        c0 = time.process_time()
        t_world.append(_timed(model.step, n_steps, world))
        cpu_world.append(world.allreduce((time.process_time() - c0) / n_steps, MPI.MAX))
        exch.append(world.allreduce((model.timing["exchange"] - before) / n_steps, MPI.MAX))
    out = {"dcouple_size_factor": size_factor, "dcouple_fe_partition": "x strips" if strips else "graph",
           "dcouple_ranks": world.size, "dcouple_fe_dofs": world.allreduce(2 * model.solid.n_owned_nodes, MPI.SUM),
           "dcouple_automata": len(model.packing), "dcouple_interface_nodes": model.map.n_slots,
           "dcouple_steps_timed": n_steps, "dcouple_repeats": repeats,
           "dcouple_step_ms": 1e3 * statistics.median(t_world),
           "dcouple_step_ms_range": [1e3 * min(t_world), 1e3 * max(t_world)],
           "dcouple_exchange_ms": 1e3 * statistics.median(exch), "dcouple_mca_imbalance": model.mca.imbalance(),
           "dcouple_cpu_ms_max_rank": 1e3 * statistics.median(cpu_world)}
    if t_single:
        eff = [a / (world.size * b) for a, b in zip(t_single, t_world)]
        eff_cpu = [a / (world.size * b) for a, b in zip(cpu_single, cpu_world)]
        out.update({"dcouple_cpu_ms_1rank": 1e3 * statistics.median(cpu_single),
                    "dcouple_cpu_efficiency": statistics.median(eff_cpu),
                    "dcouple_cpu_efficiency_range": [min(eff_cpu), max(eff_cpu)]})
        out.update({"dcouple_step_ms_1rank": 1e3 * statistics.median(t_single),
                    "dcouple_step_ms_1rank_range": [1e3 * min(t_single), 1e3 * max(t_single)],
                    "dcouple_parallel_efficiency": statistics.median(eff),
                    "dcouple_parallel_efficiency_range": [min(eff), max(eff)]})
    if size_factor != 1:
        out = {f"dcouple{size_factor}x" + k[len("dcouple"):]: v for k, v in out.items()}
    return out


def subcycling_speedup(quick: bool = False, k: int = 4, repeats: int = 3) -> dict:
    """Sub-cycling against the common step on a thin layer (10 automata of MCA on an FE bulk 20
    times thicker, 50 FE cells wide, mesh step k automata): wall time per simulated second of
    each, measured in the same run, ``repeats`` interleaved repetitions (median and range of
    the ratio), and the ideal ratio from the FE and MCA steps timed alone:
    ideal = (t_FE + t_MCA) / dt_common / (t_FE / dt + n t_MCA' / dt), t_MCA' = t_MCA."""
    import statistics

    from hybrid import subcycling_cases as sc
    comm = MPI.COMM_WORLD
    n_columns, fe_h, mca_h = (20, 100.0, 5.0) if quick else (50, 200.0, 10.0)
    thin = {"n_columns": n_columns, "fe_height_d": fe_h, "mca_height_d": mca_h}
    n_steps = 20 if quick else 200
    common = sc.layered_model(ROCK, k, thin, substeps=1)
    sub = sc.layered_model(ROCK, k, thin, substeps="auto")
    for m in (common, sub):
        for _ in range(5):
            m.step()
    per_sim, fe_t, mca_t = {"common": [], "subcycled": []}, [], []
    for _ in range(repeats):
        per_sim["common"].append(_timed(common.step, n_steps, comm) / common.dt)
        per_sim["subcycled"].append(_timed(sub.step, n_steps, comm) / sub.dt)
        fe_t.append(_timed(common.solid.step, n_steps, comm))
        mca = _timed(common.mca.step, n_steps, MPI.COMM_SELF) if common.mca is not None else None
        mca_t.append(comm.bcast(mca, root=0))
    ratios = [c / s for c, s in zip(per_sim["common"], per_sim["subcycled"])]
    t_fe, t_mca = min(fe_t), min(mca_t)
    ideal = ((t_fe + t_mca) / common.dt) / (t_fe / sub.dt + sub.substeps * t_mca / sub.dt)
    return {"subcycling_k": k, "subcycling_fe_dofs": comm.allreduce(2 * common.solid.n_owned_nodes, MPI.SUM),
            "subcycling_automata": len(common.packing), "subcycling_substeps": sub.substeps,
            "subcycling_dt_common": common.dt, "subcycling_dt": sub.dt,
            "subcycling_wall_per_simulated_s_common": statistics.median(per_sim["common"]),
            "subcycling_wall_per_simulated_s": statistics.median(per_sim["subcycled"]),
            "subcycling_speedup_median": statistics.median(ratios),
            "subcycling_speedup_range": [min(ratios), max(ratios)],
            "subcycling_speedup_ideal": ideal, "subcycling_fe_share_common": t_fe / (t_fe + t_mca),
            "subcycling_repeats": repeats, "subcycling_steps_timed": n_steps}


def sliding_contact(quick: bool = False, speed: float = 20.0, repeats: int = 3) -> dict:
    """Two bodies in sliding contact, each an MCA layer on its FE block (the friction-sliding model
    of hybrid/sliding.py, periodic), >= 100k automata: the slider (FE block and automata) set moving
    at ``speed`` under the pressure, then ``repeats`` timed runs of the coupled step: automata-steps
    per second (median, range) and the share of the contact search (cell-list rebuilds) in the MCA
    step, the rebuilds counted."""
    import statistics

    from hybrid.sliding import sliding_model
    comm = MPI.COMM_WORLD
    columns, layer_rows, fe_d, n_steps = (100, 25, 6, 40) if quick else (400, 125, 10, 300)
    model, geom = sliding_model(columns, layer_rows, layer_rows + 1, fe_d, speed=speed, press_transits=0.5)
    s = model.solid
    slider_nodes = s.node_xy[:, 1] > 0.0
    s.v.x.array.reshape(-1, 2)[slider_nodes, 0] = speed
    if model.mca is not None:
        model.mca.aut.v[model.mca.aut.body == 1, 0] = speed
    for _ in range(5):
        model.step()
    rates, shares, rebuilds = [], [], []
    for _ in range(repeats):
        before = dict(model.mca.timing) if model.mca is not None else None
        n0 = model.mca.rebuilds if model.mca is not None else 0
        t = _timed(model.step, n_steps, comm)
        rates.append(geom["automata"] / t)
        if model.mca is not None:
            dt = {k: model.mca.timing[k] - before[k] for k in before}
            shares.append(dt["contact_search"] / sum(dt.values()))
            rebuilds.append(model.mca.rebuilds - n0)
    shares = comm.bcast(shares, root=0)
    rebuilds = comm.bcast(rebuilds, root=0)
    return {"sliding_automata": geom["automata"], "sliding_fe_dofs": comm.allreduce(2 * s.n_owned_nodes, MPI.SUM),
            "sliding_speed": speed, "sliding_steps_timed": n_steps, "sliding_repeats": repeats,
            "sliding_automata_steps_per_s_median": statistics.median(rates),
            "sliding_automata_steps_per_s_range": [min(rates), max(rates)],
            "sliding_contact_search_share_median": statistics.median(shares),
            "sliding_contact_search_share_range": [min(shares), max(shares)],
            "sliding_rebuilds_per_run": rebuilds}


def output(quick: bool = False, repeats: int = 3) -> dict:
    """One automata frame written by ``discrete.output.XDMFSeries`` (HDF5 + XDMF) against the ASCII
    VTU writer it replaces (``write_vtu``, as ``VTKSeries``), on the 200k-automata block of
    ``discrete.bench`` (20k with ``quick``): writer wall time per frame with the fields computed
    once (``automaton_fields`` / ``xdmf_fields``, timed apart), bytes per frame (the .vtu file;
    the growth of the .h5 and .xdmf files), ``repeats`` interleaved repetitions, the ratio
    ASCII / binary of each repetition (median and range); ``output_binary32_*`` the same with
    ``XDMFSeries(single=True)`` (float32). Rank 0 only."""
    import os
    import statistics
    import tempfile
    from pathlib import Path

    from discrete.bench import build_problem
    from discrete.output import XDMFSeries, automaton_fields, write_vtu, xdmf_fields
    comm = MPI.COMM_WORLD
    result = None
    if comm.rank == 0:
        sim = build_problem(20_000 if quick else 200_000)
        sim.run(3)
        t0 = time.perf_counter()
        fields = automaton_fields(sim)
        t_fields = time.perf_counter() - t0
        bin_fields = xdmf_fields(sim)
        times = {"ascii": [], "binary": [], "binary32": []}
        sizes = {"ascii": [], "binary": [], "binary32": []}
        with tempfile.TemporaryDirectory() as tmp:
            series = {"binary": XDMFSeries(tmp, "mca"), "binary32": XDMFSeries(tmp, "mca32", single=True)}
            for k in range(repeats):
                vtu = Path(tmp) / f"mca_{k:05d}.vtu"
                t0 = time.perf_counter()
                write_vtu(vtu, sim.aut.x, fields, sim.aut.size)
                times["ascii"].append(time.perf_counter() - t0)
                sizes["ascii"].append(vtu.stat().st_size)
                for key, ser in series.items():
                    before = ser.h5_path.stat().st_size + os.path.getsize(ser.xdmf_path)
                    t0 = time.perf_counter()
                    ser.write_frame(sim.time, sim.aut.x, bin_fields)
                    times[key].append(time.perf_counter() - t0)
                    sizes[key].append(ser.h5_path.stat().st_size + os.path.getsize(ser.xdmf_path) - before)
        result = {"output_automata": len(sim.aut), "output_repeats": repeats, "output_fields_s": t_fields,
                  "output_ascii_frame_s_median": statistics.median(times["ascii"]),
                  "output_ascii_frame_s_range": [min(times["ascii"]), max(times["ascii"])],
                  "output_ascii_bytes_per_frame": statistics.median(sizes["ascii"])}
        for key in ("binary", "binary32"):
            ratios = [a / b for a, b in zip(times["ascii"], times[key])]
            byte_ratios = [a / b for a, b in zip(sizes["ascii"], sizes[key])]
            result.update({f"output_{key}_frame_s_median": statistics.median(times[key]),
                           f"output_{key}_frame_s_range": [min(times[key]), max(times[key])],
                           f"output_{key}_time_ratio_median": statistics.median(ratios),
                           f"output_{key}_time_ratio_range": [min(ratios), max(ratios)],
                           f"output_{key}_bytes_per_frame": statistics.median(sizes[key]),
                           f"output_{key}_bytes_ratio_median": statistics.median(byte_ratios),
                           f"output_{key}_bytes_ratio_range": [min(byte_ratios), max(byte_ratios)]})
    return comm.bcast(result, root=0)


def rough_sliding_rate(quick: bool = False, repeats: int = 3) -> dict:
    """Rough sliding (the rough-sliding model of hybrid/rough_sliding.py at bench size: two rough
    breakable MCA layers on periodic FE blocks, the slider set moving at V = 0.002 c_s under the
    pressure, interface series every 10 steps and the wear census every 200 as in the case) at
    about 100k and 400k automata: automata-steps per second (median, range of ``repeats`` timed
    runs), sliding distance per hour of wall time at V, and the cost per automaton of a rough step
    over that of the plain MCA bench step (discrete/bench.py, same automata count, timed in the
    same run, interleaved)."""
    import statistics

    from discrete import bench as mca_bench
    from discrete.contact_output import InterfaceMonitor
    from discrete.wear import WearMonitor, anchors
    from hybrid.rough_sliding import rough_model, wear_material
    comm = MPI.COMM_WORLD
    speed = 0.002 * wear_material().c_s
    sizes = {"100k": (400, 125, 126, 10), "400k": (800, 249, 250, 12)}
    if quick:
        sizes = {"10k": (100, 49, 50, 6)}
    n_steps = 20 if quick else 100
    out: dict = {"rough_speed": speed, "rough_steps_timed": n_steps, "rough_repeats": repeats}
    for label, (columns, layer_rows, slider_rows, fe_d) in sizes.items():
        t0 = time.perf_counter()
        model, geom, _, _ = rough_model("full", columns=columns, layer_rows=layer_rows, slider_rows=slider_rows,
                                        fe_d=fe_d, speed=speed, press_transits=0.5)
        setup = time.perf_counter() - t0
        s, sim = model.solid, model.mca
        s.v.x.array.reshape(-1, 2)[s.node_xy[:, 1] > geom["slider_base"], 0] = speed
        monitor = wear = None
        if sim is not None:
            sim.aut.v[sim.aut.body == 1, 0] = speed
            monitor = InterfaceMonitor(sim, 0, 1, normal=(0.0, 1.0))
            wear = WearMonitor(sim, {"layer": anchors(sim, body=0, flag="coupled"),
                                     "slider": anchors(sim, body=1, flag="coupled")})
        count = [0]

        def rough_step():
            model.step()
            count[0] += 1
            if monitor is not None and count[0] % 10 == 0:
                row = monitor.record()
                if count[0] % 200 == 0:
                    wear.record(count[0] * model.dt * speed, row["N"])

        for _ in range(20):
            rough_step()
        plain = mca_bench.build_problem(geom["automata"]) if comm.rank == 0 else None
        if plain is not None:
            plain.run(3)
        rough_t, plain_t = [], []
        for _ in range(repeats):
            rough_t.append(_timed(rough_step, n_steps, comm))
            pt = _timed(plain.step, n_steps, MPI.COMM_SELF) if plain is not None else None
            plain_t.append(comm.bcast(pt, root=0))
        n_plain = comm.bcast(len(plain.aut) if plain is not None else 0, root=0)
        per_aut = [r / geom["automata"] / (p / n_plain) for r, p in zip(rough_t, plain_t)]
        rates = [geom["automata"] / t for t in rough_t]
        metres_per_hour = [speed * model.dt / t * 3600.0 for t in rough_t]
        out.update({f"rough_{label}_automata": geom["automata"],
                    f"rough_{label}_fe_dofs": comm.allreduce(2 * s.n_owned_nodes, MPI.SUM),
                    f"rough_{label}_setup_s": setup, f"rough_{label}_dt": model.dt,
                    f"rough_{label}_automata_steps_per_s_median": statistics.median(rates),
                    f"rough_{label}_automata_steps_per_s_range": [min(rates), max(rates)],
                    f"rough_{label}_sliding_m_per_hour_median": statistics.median(metres_per_hour),
                    f"rough_{label}_sliding_m_per_hour_range": [min(metres_per_hour), max(metres_per_hour)],
                    f"rough_{label}_step_per_automaton_over_plain_mca_median": statistics.median(per_aut),
                    f"rough_{label}_step_per_automaton_over_plain_mca_range": [min(per_aut), max(per_aut)],
                    f"rough_{label}_plain_mca_automata": n_plain,
                    f"rough_{label}_rebuilds": comm.bcast(sim.rebuilds if sim is not None else 0, root=0)})
        del model, plain
    return out


def checkpoint(quick: bool = False, repeats: int = 3) -> dict:
    """Checkpoint write and read of the MCA bench packing (200k automata; quick 20k), uncompressed
    and lzf, ``repeats`` times (median and range): seconds and bytes per million automata
    (hybrid.checkpoint.checkpoint_bench)."""
    import statistics

    from hybrid.checkpoint import checkpoint_bench
    if MPI.COMM_WORLD.rank != 0:
        return {}
    n = 20_000 if quick else 200_000
    out: dict = {}
    for comp in (None, "lzf"):
        runs = [checkpoint_bench(n, compression=comp) for _ in range(repeats)]
        tag = f"checkpoint_{comp or 'raw'}"
        out[f"{tag}_automata"] = runs[0]["automata"]
        out[f"{tag}_bytes_per_automaton"] = runs[0]["bytes_per_automaton"]
        out[f"{tag}_bitwise_roundtrip"] = all(r["bitwise_roundtrip"] for r in runs)
        for key in ("write_s_per_million", "read_s_per_million"):
            vals = [r[key] for r in runs]
            out[f"{tag}_{key}_median"] = statistics.median(vals)
            out[f"{tag}_{key}_range"] = [min(vals), max(vals)]
    return out
