"""The ``rough-sliding`` case and the rough friction study: two rough bodies, each an MCA layer on its
FE block, periodic, sliding under pressure (hybrid/sliding.py model; discrete/THEORY.md C11-C14).

The layer (body 0) is carved below a self-affine periodic profile h_0(x), the slider (body 1) above
h_1(x) (discrete.roughness, SurfaceTopography's Fourier synthesis), both elastic and breakable
(bonds break on the stress-intensity criterion, broken pairs become frictional contacts: wear
particles are the automata no longer linked to either bulk, discrete.wear). The slider's top
carries the pressure p and the FE spring drive pulling it at V over ``periods`` periods W.

Checks (physics, not a target value of mu): steady mu = F_d / N reported with its fluctuation;
the energy balance of the whole coupled model over the slide (external work = change of kinetic
and elastic energy + frictional + fracture + damping dissipation (+ plastic, zero here)) within 1%; the
automata never vanish (count and total mass unchanged, bulk + debris mass = total); and, as a
separate MPI test, the same run on 1 and 2 ranks gives the same mu(t).
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from discrete.contact_output import InterfaceMonitor
from discrete.friction import ContactLaw
from discrete.materials import Material
from discrete.output import save_plot
from discrete.roughness import self_affine_profile
from discrete.wear import WearMonitor, anchors
from hybrid.report import report, within
from hybrid.sliding import MCA_PARALLEL, check_mca_parallel, sliding_model
from hybrid.streams import LEDGER as LEDGER_FILE, RunStreams, file_stem

LEDGER_COLUMNS = ("t", "kinetic", "elastic", "dissipated", "external_work", "total")
"""Columns of ``CoupledModel.energy_array`` (the ledger file of a streamed run)."""

D = 1e-3

SIZES = {"tiny": {"columns": 12, "layer_rows": 5, "slider_rows": 6, "fe_d": 3, "periods": 1.0, "speed": 50.0,
                  "press_transits": 5.0},
         "quick": {"columns": 24, "layer_rows": 9, "slider_rows": 10, "fe_d": 6, "periods": 3.0, "speed": 50.0},
         "full": {"columns": 32, "layer_rows": 11, "slider_rows": 12, "fe_d": 8, "periods": 5.0, "speed": 50.0}}
"""Columns n (W = n d), MCA rows of each layer, FE thickness (in d), slide (in periods W), drive
speed (m/s, about 0.016 c_s); ``tiny`` (demos and their tests, not a verification size) also a
short press of 5 transit times (default 20)."""


def wear_material(pair_damping: float = 0.3, break_stress: float = 0.8e9) -> Material:
    """Steel automata, elastic, bonds breaking at a stress intensity of ``break_stress`` (Pa), with
    pair damping ``pair_damping`` x rho c (normal and shear). Elastic: the case's gates were set
    for elastic automata; elastic-plastic ones run and balance too (discrete/THEORY.md T9a, T16,
    reported by the case's params)."""
    base = Material(density=7800.0, young=200e9, poisson=0.25)
    return Material(name="breakable steel", density=7800.0, young=200e9, poisson=0.25,
                    break_criterion="intensity", break_threshold=break_stress,
                    damping_normal=(pair_damping * 7800.0 * base.c_p, 0.0),
                    damping_shear=(pair_damping * 7800.0 * base.c_s, 0.0))


RMS_SLOPE = 0.2
"""rms slope of both profiles. With the short cutoff 4 d and W = 24-32 d, 0.1 gives peak-to-valley
heights of 0.56-1.05 d: the slider's relief (0.56 d) is below its row spacing (0.87 d) and its
carved surface is flat (one complete row); 0.2 gives 1.1-2.1 d, at least two rows on each body
(the case checks it: ``relief_rows_min``)."""


def rough_profiles(width: float, d: float, rms_slope: float = RMS_SLOPE, hurst: float = 0.8, seeds=(1, 2)):
    """Self-affine profiles of the two bodies: period W, short cutoff 4 d, long cutoff W."""
    return [self_affine_profile(width, hurst, 4.0 * d, rms_slope=rms_slope, seed=s) for s in seeds]


def rough_model(size: str = "quick", *, pressure: float = 20e6, mu: float = 0.3, press_transits: float | None = None,
                mca_parallel: str = "rank0", **overrides):
    """The two rough bodies on their FE blocks (module docstring); returns model, geometry, profiles.
    ``press_transits`` default: the size's, else 20. ``mca_parallel`` (hybrid.sliding.MCA_PARALLEL):
    ``"rank0"`` a CoupledModel (MCA serial on rank 0), ``"distributed"`` a DistributedCoupledModel
    (MCA over all ranks, discrete/THEORY.md T-mpi)."""
    check_mca_parallel(mca_parallel, "rough_model")
    if size not in SIZES:
        raise ValueError(f"rough_model: size {size!r} is not one of {sorted(SIZES)}")
    cfg = {**SIZES[size], **overrides}
    press_transits = cfg.pop("press_transits", 20.0) if press_transits is None else press_transits
    width = cfg["columns"] * D
    p0, p1 = rough_profiles(width, D)
    h0 = p0.height

    def h1(x):
        return p1.height(x) - float(np.min(p1.height(np.linspace(0.0, width, 64 * cfg["columns"]))))

    model, geom = sliding_model(cfg["columns"], cfg["layer_rows"], cfg["slider_rows"], cfg["fe_d"],
                                pressure=pressure, speed=cfg["speed"], material=wear_material(),
                                lower_profile=h0, upper_profile=h1, contact_law=ContactLaw(mu, mu),
                                press_transits=press_transits, mca_parallel=mca_parallel)
    geom.update(periods=cfg["periods"], profile_rms_slope=[p0.rms_slope, p1.rms_slope],
                profile_rms_height=[p0.rms_height, p1.rms_height])
    return model, geom, (p0, p1), cfg


def rough_run(size: str = "quick", every: int = 10, wear_every: int = 200, *, callback=None,
              interface_writer=None, wear_writer=None, receivers=None, interruptible: bool = False,
              all_ranks: bool = False, stream_to=None, stream_every: int = 100, mca_parallel: str = "rank0",
              **overrides) -> dict:
    """Press, then slide ``periods`` periods; interface series every ``every`` steps, wear every
    ``wear_every``.

    Optional hooks (they do not change the run): ``callback(state)`` after every interface record
    (and every ``every`` steps of the press) on every rank, ``state`` = {"phase" ("press" or
    "slide"), "model", "interface" (the row, None off rank 0), "wear" (the row when recorded, else
    None), "sliding_distance" (m), "slide_time" (s, the end of the slide), "interface_monitor",
    "wear_monitor"}; ``interface_writer`` / ``wear_writer``: a ``discrete.series.SeriesWriter`` or
    a CSV path the monitors stream their rows to; ``receivers``: points (m), or a function of the
    geometry returning them, recording u and v every step (``CoupledModel.add_receivers``, in the
    result as ``seismogram``); ``interruptible``: a
    KeyboardInterrupt stops the run and the result so far is returned with ``interrupted`` True;
    ``all_ranks``: ranks without the MCA step along and return the FE part (series None);
    ``stream_to``: a directory the model's histories (ledger, drive, receivers, bond-break log) are
    written to every ``stream_every`` steps and dropped from memory (hybrid/streams.py
    ``RunStreams``), the result's ``ledger``, ``drive``, ``seismogram`` and ``breaks`` then read back
    from the files on rank 0 (None elsewhere); ``mca_parallel``: :func:`rough_model`'s. With
    ``"distributed"`` the MCA steps on every rank, the monitors are collective (they read the
    gathered ``sim.output_view()``), so ``interface``, ``wear``, the callback's rows and the
    in-memory break log are on every rank (the streamed histories on rank 0)."""
    check_mca_parallel(mca_parallel, "rough_run")
    model, geom, profiles, cfg = rough_model(size, mca_parallel=mca_parallel, **overrides)
    sim, solid = model.mca, model.solid
    if sim is None and not all_ranks:
        raise RuntimeError("rough-sliding runs the MCA on rank 0; run the case on one rank")
    if receivers is not None:
        model.add_receivers(receivers(geom) if callable(receivers) else receivers)
    interface = wear = None
    mass0 = count0 = relief = None
    if sim is not None:
        sim.enable_break_log()
    streams = None
    if stream_to is not None:
        streams = RunStreams(stream_to, model, ledger_columns=LEDGER_COLUMNS, seismograms=receivers is not None,
                             breaks=True, flush_every=stream_every, comm=model.comm)
    if sim is not None:
        interface = InterfaceMonitor(sim, 0, 1, normal=(0.0, 1.0), writer=interface_writer)
        wear = WearMonitor(sim, {"layer": anchors(sim, body=0, flag="coupled"),
                                 "slider": anchors(sim, body=1, flag="coupled")}, writer=wear_writer)
        view = sim.output_view()
        mass0, count0 = float(view.aut.mass.sum()), len(view.aut)
        relief = {name: float(np.ptp(wear.profile(name, side)["height"])) for name, side in
                  (("layer", "top"), ("slider", "bottom"))}
    slide_time = cfg["periods"] * geom["width"] / geom["speed"] + 0.5 * geom["drive_ramp"]
    state = {"phase": "press", "model": model, "interface": None, "wear": None, "sliding_distance": 0.0,
             "slide_time": geom["drive_start"] + slide_time, "interface_monitor": interface, "wear_monitor": wear}

    def pressing(m) -> None:
        if streams is not None:
            streams.step_done()
        if callback is not None and m.step_count % every == 0:
            state["interface"] = interface.current() if interface is not None else None
            callback(state)

    drive = next(d for d in solid.drives if d.group == "top")
    interrupted = False
    e_start = mca_start = None
    try:
        model.run(geom["drive_start"], energy_every=every,
                  callback=pressing if (callback is not None or streams is not None) else None,
                  callback_every=1 if streams is not None else every)
        if streams is not None:
            streams.drain()
            ledger = streams.series(LEDGER_FILE)
            e_start = np.array([ledger[c][-1] for c in LEDGER_COLUMNS]) if ledger is not None else None
        else:
            e_start = model.energy_array()[-1]
        mca_start = sim.energy() if sim is not None else None
        state["phase"] = "slide"
        n = int(math.ceil(slide_time / model.dt))
        for s in range(n):
            model.step(record_energy=s % every == 0)
            if s % every == 0:
                state["wear"] = None
                if sim is not None:
                    row = interface.record()
                    state["interface"] = row
                    if s % wear_every == 0:
                        x_d = solid.drive_history("top")["x_d"][-1]
                        state["wear"] = wear.record(x_d, row["N"])
                state["sliding_distance"] = drive.position(model.t - model.dt)
                if callback is not None:
                    callback(state)
            if streams is not None:
                streams.step_done()
    except KeyboardInterrupt:
        if not interruptible:
            raise
        interrupted = True
    finally:
        for mon in (interface, wear):
            if mon is not None:
                mon.close()
    if streams is not None:
        streams.close()
        ledger = streams.series(LEDGER_FILE)
        ledger = np.column_stack([ledger[c] for c in LEDGER_COLUMNS]) if ledger is not None else None
        if e_start is None and ledger is not None and len(ledger):
            e_start = ledger[-1]
        histories = {"ledger": ledger, "drive": streams.series(f"spring_{file_stem(drive.group)}.csv"),
                     "seismogram": streams.seismogram(), "breaks": streams.break_log()}
    else:
        if e_start is None:
            e_start = model.energy_array()[-1] if len(model.ledger) else None
        histories = {"ledger": model.energy_array(), "drive": solid.drive_history("top"),
                     "seismogram": model.seismogram() if receivers is not None else None,
                     "breaks": sim.break_log() if sim is not None else None}
    end = sim.output_view() if sim is not None else None
    return {"model": model, "geometry": geom, "config": cfg, "profiles": profiles, "mca_parallel": mca_parallel,
            "interface": interface.series() if interface is not None else None,
            "wear": wear.series() if wear is not None else None, "wear_monitor": wear, "interface_monitor": interface,
            "drive": histories["drive"], "ledger": histories["ledger"], "ledger_start": e_start,
            "mca_start": mca_start, "mca_end": sim.energy() if sim is not None else None,
            "slide_start": geom["drive_start"], "slide_end": model.t, "mass_start": mass0, "count_start": count0,
            "mass_end": float(end.aut.mass.sum()) if end is not None else None,
            "count_end": len(end.aut) if end is not None else None,
            "relief": relief, "breaks": histories["breaks"], "seismogram": histories["seismogram"],
            "interrupted": interrupted}


def rough_metrics(res: dict) -> dict:
    """Steady mu (last 60% of the slide) with its standard deviation, energy balance over the slide,
    automata count and mass conservation, wear and contact summaries."""
    ser, hist, geom = res["interface"], res["drive"], res["geometry"]
    t0, t1 = res["slide_start"], res["slide_end"]
    steady = ser["time"] >= t0 + 0.4 * (t1 - t0)
    hs = (hist["t"] >= t0 + 0.4 * (t1 - t0)) & (hist["t"] <= t1)
    normal = float(np.mean(ser["N"][steady]))
    mu_t = hist["force"][hs] / normal
    e, e0 = res["ledger"][-1], res["ledger_start"]
    d_kin, d_el, d_dis, d_work = (e[c] - e0[c] for c in (1, 2, 3, 4))
    end, start = res["mca_end"]["dissipated"], res["mca_start"]["dissipated"]
    channels = {k: end[k] - start.get(k, 0.0) for k in end}
    w = res["wear"]
    total_mass = res["mass_end"]
    bulk_plus_debris = float(w["bulk_mass:layer"][-1] + w["bulk_mass:slider"][-1] + w["worn_mass"][-1])
    return {"mu_mean": float(np.mean(mu_t)), "mu_std": float(np.std(mu_t)),
            "mu_interface_mean": float(np.mean(np.abs(ser["F_t"][steady])) / normal),
            "energy_balance_rel_error": (d_work - d_kin - d_el - d_dis) / d_work,
            "external_work_during_slide": d_work,
            **{f"dissipated_{k}": v for k, v in channels.items()},
            "automata_count_change": res["count_end"] - res["count_start"],
            "automata_mass_rel_change": abs(total_mass - res["mass_start"]) / res["mass_start"],
            "bulk_plus_debris_mass_rel_error": abs(bulk_plus_debris - total_mass) / total_mass,
            "slide_over_period": (t1 - t0 - 0.5 * geom["drive_ramp"]) * geom["speed"] / geom["width"],
            "relief_rows_min": min(round(res["relief"]["layer"] / (0.5 * math.sqrt(3.0) * geom["d_layer"])),
                                   round(res["relief"]["slider"] / (0.5 * math.sqrt(3.0) * geom["d_slider"]))),
            "relief_layer": res["relief"]["layer"], "relief_slider": res["relief"]["slider"],
            "mean_normal_force": normal, "pressure_times_width": geom["pressure"] * geom["width"],
            "real_contact_fraction_mean": float(np.mean(ser["A_r"][steady])) / geom["width"],
            "contact_spots_mean": float(np.mean(ser["spots"][steady])),
            "debris_particles_end": int(w["particles"][-1]), "worn_mass_end": float(w["worn_mass"][-1]),
            "bond_breaks": int(len(res["breaks"]["time"]))}


TOLERANCES = {"relief_rows_min": 1.0, "energy_balance_rel_error": 0.01, "automata_count_change": 0, "automata_mass_rel_change": 1e-12,
              "bulk_plus_debris_mass_rel_error": 1e-12, "slide_over_period": 5.0}
REASONS = {
    "relief_rows_min": "lower bound: both bodies rough, the carved surface of each spans at least two lattice "
                       "rows (peak-to-valley of its initial surface profile, in row spacings, rounded: >= 1; with "
                       "rms slope 0.1 the slider's was flat, RMS_SLOPE)",
    "energy_balance_rel_error": "issue bound 1%: external work (drive + pressure) = change of kinetic + elastic "
                                "energy + frictional + fracture + damping dissipation, whole coupled model over the "
                                "slide. Needs the dashpot and friction work booked with the leapfrog kinetic energy "
                                "(discrete/THEORY.md T15, C3): booked at the old velocity alone the damping of the "
                                "rattling debris was over-counted and the balance drifted to -1.9% (quick) / -2.2% "
                                "(full)",
    "automata_count_change": "issue: the wear particles are conserved in mass (automata never vanish): exact",
    "automata_mass_rel_change": "as automata_count_change, the total MCA mass: round-off",
    "bulk_plus_debris_mass_rel_error": "the bulks (components holding the FE-coupled automata) and the debris "
                                       "account for every automaton: round-off",
    "slide_over_period": "issue requirement (lower bound): at least 5 periods of sliding (full); the quick variant "
                         "slides 3 periods of a smaller model and checks the same balances",
}


def rough_sliding(quick: bool = False, out: Path | None = None) -> dict:
    """Two rough elastic, breakable bodies (MCA on FE, periodic) sliding under pressure:
    energy balance within 1%, automata conserved, steady mu and its fluctuation reported."""
    res = rough_run("quick" if quick else "full")
    m = rough_metrics(res)
    geom = res["geometry"]
    tol = dict(TOLERANCES)
    lower = ["slide_over_period", "relief_rows_min"]
    if quick:
        tol["slide_over_period"] = 3.0
    params = {**geom, "sizes": res["config"], "material": wear_material().as_dict(),
              "profiles": [p.info for p in res["profiles"]], "coupled_dt": res["model"].dt,
              "checks": "energy balance and conservation of the automata; mu is reported, not gated",
              "not_plastic": "elastic automata: with response='elastic-plastic' (yield 0.6 GPa, hardening 10 GPa) the "
                             "quick case runs and balances within 0.21%, plastic channel +2.4% and broken-bond "
                             "channel +0.6% of the work (discrete/THEORY.md T9a, T16); not gated here",
              "steady_window": "last 60% of the slide"}
    ser = res["interface"]
    save_plot(out, "rough_sliding_mu.png", lambda ax: (
        ax.plot(res["drive"]["t"], res["drive"]["force"] / m["mean_normal_force"], label="drive reaction / N"),
        ax.plot(ser["time"], ser["mu"], label="|F_t| / N (interface)"),
        ax.set_xlim(res["slide_start"], res["slide_end"]), ax.set_xlabel("t (s)"), ax.set_ylabel("mu"), ax.legend()))
    if out is not None:
        np.savez(Path(out) / "rough_sliding.npz", **{f"interface_{k}": v for k, v in ser.items()},
                 **{f"wear_{k.replace(':', '_')}": v for k, v in res["wear"].items()}, ledger=res["ledger"])
    return report("rough-sliding", params, m, tol, within(m, tol, lower), REASONS, lower)


CASES = {"rough-sliding": rough_sliding}


def mu_history_to_file(path: str, n_steps: int = 1000) -> None:
    """The first ``n_steps`` coupled steps of the quick model with a short press (the drive starts
    at step ~300): N, F_t and mu of the interface every step, written by rank 0 (the MPI check)."""
    from mpi4py import MPI
    model, geom, _, _ = rough_model("quick", press_transits=1.0)
    monitor = InterfaceMonitor(model.mca, 0, 1, normal=(0.0, 1.0)) if model.mca is not None else None
    rows = []
    for _ in range(n_steps):
        model.step()
        if monitor is not None:
            r = monitor.current()
            rows.append((r["time"], r["N"], r["F_t"]))
    if MPI.COMM_WORLD.rank == 0:
        a = np.array(rows)
        np.savez(path, t=a[:, 0], N=a[:, 1], F_t=a[:, 2], drive_start_step=geom["drive_start"] / model.dt,
                 ranks=MPI.COMM_WORLD.size)
