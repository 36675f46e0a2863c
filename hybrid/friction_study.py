"""The rough friction study (issue 10, "Studies and notebooks"): one run of two rough bodies sliding
under pressure (``hybrid.rough_sliding``'s model) with every output of the study, and a parameter
sweep over the pressure or the sliding velocity.

One run (:func:`study`, or step by step :func:`run`, :func:`analyse`, :func:`plot_all`,
:func:`write_outputs`) writes into ``out``:

- ``interface.csv`` (streamed, InterfaceMonitor C7: time, N, F_t, mu = |F_t|/N, A_r, spots,
  contacts, slip_fraction, ...), ``contact.csv`` (streamed: mean contact pressure p_mean = N / A_r
  and the largest contact normal stress p_max), ``wear.csv`` (streamed, WearMonitor C13: debris
  particles, worn mass and volume against the sliding distance, third-body thickness, bulk
  masses), each with its ``.npz`` at close;
- the model's histories, written every ``stream_every`` steps and dropped from memory
  (hybrid/streams.py, docs/OUTPUT.md "Time series"): ``ledger.csv`` (energy rows),
  ``spring_top.csv`` (the drive: t, force, x_d, u_mean, every step), ``seismograms.csv`` +
  ``receivers.csv`` (u, v at one point inside each FE block, every step; ``seismograms.npz`` at
  close), ``breaks.csv`` + ``break_steps.csv`` (bond-break log C14); so the memory of a run does not
  grow with its length (the post-run analysis reads them back);
- ``breaks.npz`` (the break log), ``receivers.npz`` (the receivers' t, points, u, v), ``profiles.npz``
  (surface profiles before and after), written at the end;
- ``fields.xdmf`` (FE fields, ParaView) and ``mca.xdmf`` + ``mca.h5`` (automata, binary, with ``body``
  and ``state`` = 0 linked, 1 broken (a bulk automaton with a broken bond), 2 debris);
- PNG plots: mu(t), A_r(t), worn mass against distance, AE event rate, energy distribution and
  spectrum, spectrogram, contact-spot snapshot, surface PSDs, wavefield of both domains with the
  automata coloured by body and by state (``wavefield.png``, matplotlib, and
  ``bodies_pyvista.png``, PyVista off-screen through :mod:`hybrid.render`);
- ``summary.json``: mu mean/std (drive reaction and interface), wear rate, Archard K, AE peak
  frequency, power-law exponent, timings, and ``rough_metrics`` of the case.

Archard K = V_worn H / (N s) (discrete/THEORY.md C13) with H the hardness measured by
``contact-punch-plastic`` (discrete/contact_verification.py ``case_punch_plastic``: plateau of the
mean punch pressure against Prandtl's (2 + pi) sigma_y / sqrt 3, sigma_y = 200 MPa; measured
+3.8% at b = 12 d), as used by ``rough-area-plastic``: ``discrete.rough_verification.punch_hardness``
(1.038 (2 + pi) 200 MPa / sqrt 3 = 616 MPa). The automata of the rough-sliding case are elastic
steel; H is the reference hardness of the steel of the verification cases, stated, not measured
here.

Sweep: ``python -m hybrid.friction_study --parameter pressure --values 10e6 20e6 40e6 --size tiny
--out DIR`` (also ``--parameter velocity``; under ``mpirun -n 2`` the MCA runs on rank 0, with
``--mca-parallel distributed`` over all ranks (hybrid.distributed_coupling, node automata on their FE
node's rank); only rank 0 writes): ``sweep.csv`` (one row per run) and ``sweep.png`` (mu and wear rate against the
parameter), every run's outputs in ``DIR/<parameter>_<value>/``.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

from discrete.acoustic import ae_spectrogram, ae_spectrum, ccdf, event_rate, power_law_fit
from discrete.contact_output import SERIES as INTERFACE_SERIES
from discrete.output import XDMFSeries, automaton_fields, xdmf_fields
from discrete.rough_verification import punch_hardness
from discrete.roughness import describe_profile
from discrete.series import SeriesWriter
from discrete.wear import archard_coefficient
from hybrid.progress import Progress
from hybrid.rough_sliding import SIZES, rough_metrics, rough_run
from hybrid.sliding import MCA_PARALLEL, check_mca_parallel

PARAMETERS = {"pressure": "pressure (Pa)", "velocity": "sliding velocity (m/s)"}
STEADY = 0.4
"""The steady window: the last 60% of the slide (as rough_metrics)."""
LINKED, BROKEN, DEBRIS = 0, 1, 2
CONTACT_SERIES = ("time", "sliding_distance", "p_mean", "p_max")


def hardness() -> float:
    """H (Pa) of ``contact-punch-plastic`` (full), module docstring."""
    return punch_hardness(False)


def _comm():
    from mpi4py import MPI
    return MPI.COMM_WORLD


def automaton_state(sim, wear_monitor, debris: np.ndarray | None = None) -> np.ndarray:
    """Per automaton of the serial ``sim``: 2 debris (``debris``, default WearMonitor.debris), 1
    broken (not debris, at least one broken bond), 0 linked."""
    fields = automaton_fields(sim)
    state = np.where(fields["broken_pairs"] > 0, BROKEN, LINKED).astype(np.int32)
    state[wear_monitor.debris()["automata"] if debris is None else debris] = DEBRIS
    return state


def serial_copy(sim, cache: dict, root: int = 0):
    """The MCA as a serial ``discrete.simulation.Simulation`` for output (fields, XDMF frames):
    ``sim`` itself if it is one; of a ``DistributedSimulation`` (collective) a serial replica on
    ``root`` loaded with its state in the serial layout (``discrete.distributed.serial_state``) and
    its interface laws, None on the other ranks; the replica is built once and kept in ``cache``."""
    from discrete.distributed import DistributedSimulation, serial_state
    if not isinstance(sim, DistributedSimulation):
        return sim
    state = sim.state(root=root)
    if sim.comm.rank != root:
        return None
    replica = cache.get("replica")
    if replica is None:
        from discrete.friction import assign_interface_laws
        from discrete.simulation import Simulation
        replica = Simulation(sim.packing, sim.materials, dt=sim.dt, mean_stress=sim.mean_stress_mode,
                             mass_damping=sim.mass_damping, surface_cells=sim.surface_cells)
        replica.interface_laws = dict(sim.interface_laws)
        assign_interface_laws(replica)
        cache["replica"] = replica
    replica.load_state(serial_state(state)[0])
    return replica


def restore_sigint() -> None:
    """Python's KeyboardInterrupt on SIGINT again (main thread): gmsh's initialize, called while the
    mesh is built, resets SIGINT to the default action, which would kill the run without a word."""
    import signal
    import threading

    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGINT, signal.default_int_handler)


def receiver_points(geom: dict) -> np.ndarray:
    """One sensor in the middle of each FE block: lower block y = -H_l / 2, upper y_top + H_u / 2."""
    x = 0.5 * geom["width"]
    return np.array([[x, -0.5 * geom["fe_lower"]], [x, geom["slider_top_row"] + 0.5 * geom["fe_upper"]]])


def _profiles(wear_monitor) -> dict:
    return {"layer": wear_monitor.profile("layer", "top"), "slider": wear_monitor.profile("slider", "bottom")}


def run(size: str = "tiny", out=None, *, pressure: float = 20e6, velocity: float | None = None,
        progress: bool | None = None, force_progress: bool = False, frames: int = 3, paraview: bool = True,
        flush_every: int = 1, callback=None, every: int = 10, wear_every: int | None = None,
        stream_every: int = 100, mca_parallel: str = "rank0") -> dict:
    """One rough-sliding run with the study's outputs streamed into ``out`` (module docstring).

    progress: a :class:`hybrid.progress.Progress` on stderr (default: when stderr is a TTY);
    frames: XDMF / VTU frames (end of the press, then evenly over the slide, the last at the
    end); callback(state): also called with ``rough_run``'s state (after the study's own hook);
    stream_every: steps between writes of the streamed histories (with ``out``; the memory bound).
    A KeyboardInterrupt stops the run; the result then has ``interrupted`` True and holds what
    was computed. mca_parallel (hybrid.sliding.MCA_PARALLEL): "rank0" the MCA serial on rank 0,
    "distributed" over all ranks (``rough_run``; the outputs read the gathered automata, the XDMF
    frames and the wavefield a serial copy on rank 0, :func:`serial_copy`). Collective under MPI;
    the series live on rank 0 (with "distributed" also on the other ranks), only rank 0 writes."""
    check_mca_parallel(mca_parallel, "run")
    if size not in SIZES:
        raise ValueError(f"run: size {size!r} is not one of {sorted(SIZES)}")
    if not (math.isfinite(pressure) and pressure > 0.0):
        raise ValueError(f"run: pressure {pressure!r} must be > 0 (Pa)")
    if velocity is not None and not (math.isfinite(velocity) and velocity > 0.0):
        raise ValueError(f"run: velocity {velocity!r} must be > 0 (m/s)")
    if int(frames) < 0:
        raise ValueError(f"run: frames {frames!r} must be >= 0")
    comm = _comm()
    root = comm.rank == 0
    out = Path(out) if out is not None else None
    if out is not None and root:
        out.mkdir(parents=True, exist_ok=True)
    overrides = {} if velocity is None else {"speed": float(velocity)}
    wear_every = wear_every or 10 * every
    t_wall = time.perf_counter()
    timings: dict = {}
    writers = {}
    if out is not None and root:
        writers = {"interface": SeriesWriter(out / "interface.csv", INTERFACE_SERIES, flush_every=flush_every),
                   "contact": SeriesWriter(out / "contact.csv", CONTACT_SERIES, flush_every=flush_every)}
    field_writer = automata_writer = None
    keep: dict = {"profiles_before": None, "frames_at": None, "bar": None, "best_area": 0.0, "spots": None,
                  "serial": {}}

    def write_frame(state) -> None:
        nonlocal field_writer, automata_writer
        model = state["model"]
        if field_writer is None:
            from continuum.output import FieldWriter
            field_writer = FieldWriter(model.solid, out / "fields.xdmf")
        field_writer.write(model.t)
        sim = model.mca
        if sim is not None:
            wear = state["wear_monitor"]
            debris = wear.debris()["automata"]
            serial = serial_copy(sim, keep["serial"])
            if serial is not None:
                if automata_writer is None:
                    automata_writer = XDMFSeries(out, "mca", fields=lambda s: {
                        **xdmf_fields(s), "state": automaton_state(s, wear, keep["debris"])})
                keep["debris"] = debris
                automata_writer.write(serial)

    def hook(state) -> None:
        model = state["model"]
        if keep["frames_at"] is None:
            timings["build"] = time.perf_counter() - t_wall
            restore_sigint()
            t0, t1 = model.solid.drives[0].delay, state["slide_time"]
            keep["frames_at"] = list(np.linspace(t0, t1, int(frames))) if int(frames) > 1 else \
                ([t1] if int(frames) == 1 else [])
            if progress or (progress is None and sys.stderr.isatty()) or force_progress:
                keep["bar"] = Progress(t1, force=force_progress)
            if state["wear_monitor"] is not None:
                keep["profiles_before"] = _profiles(state["wear_monitor"])
        row = state["interface"]
        if row is not None and state["phase"] == "slide" and out is not None:
            snap = state["interface_monitor"].snapshot()
            p_max = float(np.max(snap["sigma_n"])) if len(snap["sigma_n"]) else 0.0
            p_mean = row["N"] / row["A_r"] if row["A_r"] > 0.0 else 0.0
            if writers:
                writers["contact"].write((row["time"], state["sliding_distance"], p_mean, p_max))
            if row["A_r"] > keep["best_area"]:
                a = model.mca.output_view(("x", "size", "body"), ()).aut
                keep["best_area"] = row["A_r"]
                keep["spots"] = {**snap, "automata_x": a.x.copy(), "automata_size": a.size.copy(),
                                 "automata_body": a.body.copy(), "A_r": row["A_r"], "spots": row["spots"]}
        if paraview and out is not None and keep["frames_at"] and model.t >= keep["frames_at"][0] - 0.5 * model.dt:
            keep["frames_at"].pop(0)
            write_frame(state)
        if keep["bar"] is not None:
            keep["bar"](state)
        if callback is not None:
            callback(state)

    wear_path = out / "wear.csv" if (out is not None and root) else None
    res = rough_run(size, every=every, wear_every=wear_every, callback=hook,
                    interface_writer=writers.get("interface"), wear_writer=wear_path,
                    receivers=receiver_points, interruptible=True, all_ranks=True, pressure=pressure,
                    stream_to=out, stream_every=stream_every, mca_parallel=mca_parallel, **overrides)
    for w in writers.values():
        w.close()
    timings["run"] = time.perf_counter() - t_wall - timings.get("build", 0.0)
    interrupted = bool(comm.allreduce(int(res["interrupted"]), op=_mpi_max()))
    res["interrupted"] = interrupted
    t_post = time.perf_counter()
    if paraview and out is not None and keep["frames_at"] is not None and keep["frames_at"]:
        write_frame({"model": res["model"], "wear_monitor": res["wear_monitor"]})
    if field_writer is not None:
        field_writer.close()
    if keep["bar"] is not None:
        ser = res["interface"]
        keep["bar"].close(res["model"].t, res["model"].solid.drives[0].position(res["model"].t),
                          float(ser["mu"][-1]) if ser is not None and len(ser["mu"]) else math.nan)
    res["wavefield"] = wavefield_snapshot(res["model"], res["wear_monitor"], keep["serial"])
    if res["wear_monitor"] is not None:
        res["profiles_before"] = keep["profiles_before"]
        res["profiles_after"] = _profiles(res["wear_monitor"])
        res["contact_snapshot"] = keep["spots"]
        res["contact"] = writers["contact"].series() if writers else None
    timings["outputs_during_run"] = time.perf_counter() - t_post
    res["timings"] = timings
    res["size"], res["out"] = size, out
    return res


def _mpi_max():
    from mpi4py import MPI
    return MPI.MAX


def wavefield_snapshot(model, wear_monitor, cache: dict | None = None) -> dict:
    """FE v_y over the owned cells of all ranks (triangles, continuum.output.gather_cells, reference
    positions) and the automata (position, x wrapped into the period, size, v_y, body, state), on
    rank 0 (collective; a distributed MCA through :func:`serial_copy`, ``cache`` its replica)."""
    from continuum.output import gather_cells

    g = gather_cells(model.solid, model.solid.v.x.array[1::2])
    snap = {"t": model.t}
    sim = model.mca
    debris = None
    if sim is not None:
        debris = wear_monitor.debris()["automata"]
        sim = serial_copy(sim, {} if cache is None else cache)
    if sim is not None and g is not None:
        x = sim.aut.x.copy()
        if sim.period_x > 0.0:
            x[:, 0] = np.mod(x[:, 0], sim.period_x)
        snap.update(cells=g[0], v_cells=g[1], automata=x, size=sim.aut.size.copy(),
                    v_automata=sim.aut.v[:, 1].copy(), body=sim.aut.body.copy(),
                    state=automaton_state(sim, wear_monitor, debris))
    return snap


def _slope(x: np.ndarray, y: np.ndarray) -> float:
    if len(x) < 2 or np.ptp(x) <= 0.0:
        return math.nan
    xc = x - x.mean()
    return float(np.sum(xc * (y - y.mean())) / np.sum(xc * xc))


def _finite(v):
    return float(v) if v is not None and math.isfinite(v) else math.nan


def analyse(res: dict) -> dict:
    """The study's numbers (rank 0): steady mu (rough_metrics: drive reaction / mean N, and the
    interface's mean |F_t| / mean N with std |F_t| / mean N: the row-wise |F_t| / N diverges
    where the contact opens), A_r, pressures,
    wear rate d m_worn / ds (kg/m per m, least squares over the slide), Archard K = H dV / (N s)
    (C13, H from :func:`hardness`, N the mean interface normal force over the slide: the contact
    is intermittent, the instantaneous N of a wear row may be zero), AE event statistics (C14:
    event rate, power-law exponent of the positive break energies) and receiver spectra (peak
    frequency above two Welch bins), surface descriptions before and after, timings."""
    geom = res["geometry"]
    t0, t1 = res["slide_start"], res["slide_end"]
    steady_from = t0 + STEADY * (t1 - t0)
    ser, w = res["interface"], res["wear"]
    s: dict = {"size": res["size"], "interrupted": bool(res["interrupted"]), "pressure": geom["pressure"],
               "velocity": geom["speed"], "width": geom["width"], "automata": geom["automata"],
               "fe_nodes": geom["fe_nodes"], "coupled_dt": res["model"].dt, "steps": res["model"].step_count,
               "slide_start": t0, "slide_end": t1, "steady_from": steady_from,
               "sliding_distance": float(res["model"].solid.drives[0].position(t1)),
               "hardness": hardness(),
               "hardness_source": "contact-punch-plastic (discrete/contact_verification.py case_punch_plastic), "
                                  "discrete.rough_verification.punch_hardness(False) = 1.038 (2 + pi) sigma_y / "
                                  "sqrt 3, sigma_y = 200 MPa"}
    try:
        s["rough_metrics"] = rough_metrics(res)
    except (ValueError, IndexError, TypeError, ZeroDivisionError, KeyError) as exc:
        s["rough_metrics"] = None
        s["rough_metrics_error"] = f"{type(exc).__name__}: {exc}"
    rm = s["rough_metrics"] or {}
    s["mu_mean"], s["mu_std"] = _finite(rm.get("mu_mean")), _finite(rm.get("mu_std"))
    sel = ser["time"] >= steady_from
    s["normal_force_mean"] = float(np.mean(ser["N"][sel])) if sel.any() else math.nan
    ft = np.abs(ser["F_t"][sel])
    ok = sel.any() and s["normal_force_mean"] > 0.0
    s["mu_interface_mean"] = float(np.mean(ft)) / s["normal_force_mean"] if ok else math.nan
    s["mu_interface_std"] = float(np.std(ft)) / s["normal_force_mean"] if ok else math.nan
    s["real_contact_fraction_mean"] = float(np.mean(ser["A_r"][sel])) / geom["width"] if sel.any() else math.nan
    s["spots_mean"] = float(np.mean(ser["spots"][sel])) if sel.any() else math.nan
    s["slip_fraction_mean"] = float(np.mean(ser["slip_fraction"][sel])) if sel.any() else math.nan
    c = res.get("contact")
    if c is not None and len(c["time"]):
        cs = c["time"] >= steady_from
        s["p_mean_mean"] = float(np.mean(c["p_mean"][cs])) if cs.any() else math.nan
        s["p_max_max"] = float(np.max(c["p_max"]))
    slide = w["time"] >= t0
    dist, mass, vol = (w[k][slide] for k in ("sliding_distance", "worn_mass", "worn_volume"))
    s["worn_mass_end"] = float(w["worn_mass"][-1]) if len(w["worn_mass"]) else math.nan
    s["debris_particles_end"] = int(w["particles"][-1]) if len(w["particles"]) else 0
    s["third_body_thickness_end"] = float(w["layer_thickness"][-1]) if len(w["layer_thickness"]) else math.nan
    s["wear_rate"] = _slope(dist, mass)
    s["wear_rate_volume"] = _slope(dist, vol)
    s["wear_rate_unit"] = "kg/m (per m of thickness) per m of sliding; volume: m^2/m per m"
    s["archard_K"] = s["archard_K_slope"] = math.nan
    on_slide = ser["time"] >= t0
    s["archard_normal_force"] = float(np.mean(ser["N"][on_slide])) if on_slide.any() else math.nan
    if len(dist) >= 2 and np.ptp(dist) > 0.0 and s["archard_normal_force"] > 0.0:
        a = archard_coefficient(dist, vol, s["archard_normal_force"], s["hardness"])
        s["archard_K"], s["archard_K_slope"] = a["K"], _finite(a["K_slope"])
    br = res["breaks"]
    s["bond_breaks"] = int(len(br["time"]))
    s["bond_breaks_during_slide"] = int(np.sum(br["time"] >= t0))
    pos = br["energy"][br["energy"] > 0.0]
    s["break_energy_total"] = float(np.sum(br["energy"]))
    s["power_law_alpha"] = s["power_law_alpha_stderr"] = s["power_law_xmin"] = math.nan
    s["power_law_n_tail"] = 0
    if len(pos) >= 10:
        fit = power_law_fit(pos, min_tail=min(10, len(pos)))
        s.update(power_law_alpha=fit["alpha"], power_law_alpha_stderr=fit["alpha_stderr"],
                 power_law_xmin=fit["xmin"], power_law_n_tail=fit["n_tail"], power_law_ks=fit["ks_distance"])
    s["event_rate_bin"] = (t1 - t0) / 20.0 if t1 > t0 else math.nan
    s["event_rate_mean"] = s["bond_breaks_during_slide"] / (t1 - t0) if t1 > t0 else math.nan
    seis = res["seismogram"]
    s["ae_peak_frequency"] = {}
    s["ae_spectrum_resolution"] = math.nan
    ts = seis["t"] >= t0
    if ts.sum() >= 64:
        nseg = int(min(ts.sum(), 2048))
        for r, name in enumerate(("lower_block", "upper_block")):
            spec = ae_spectrum(seis["t"][ts], seis["v"][r][ts], nperseg=nseg)
            spec = ae_spectrum(seis["t"][ts], seis["v"][r][ts], nperseg=nseg, fmin=2.0 * spec["resolution"])
            s["ae_peak_frequency"][name] = spec["peak_frequency"]
            s["ae_spectrum_resolution"] = spec["resolution"]
    s["ae_peak_frequency_max"] = max(s["ae_peak_frequency"].values()) if s["ae_peak_frequency"] else math.nan
    for when in ("before", "after"):
        prof = res.get(f"profiles_{when}")
        if prof is None:
            continue
        for body, p in prof.items():
            d = describe_profile(p["x"], p["height"], period=geom["width"])
            s[f"profile_{body}_{when}"] = {k: d[k] for k in ("rms_height", "rms_slope", "hurst", "hurst_std_error",
                                                             "fit_points")}
    s["timings"] = dict(res["timings"])
    return s


def _plt():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def plot_all(res: dict, summary: dict, out) -> list[Path]:
    """The study's PNG plots into ``out`` (rank 0); returns their paths."""
    plt = _plt()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    ser, w, geom = res["interface"], res["wear"], res["geometry"]
    t0 = res["slide_start"]
    written = []

    def save(fig, name):
        fig.tight_layout()
        fig.savefig(out / name, dpi=110)
        plt.close(fig)
        written.append(out / name)

    fig, ax = plt.subplots(figsize=(7, 4))
    hist = res["drive"]
    n_mean = summary["normal_force_mean"] if math.isfinite(summary["normal_force_mean"]) else np.nan
    ax.plot(hist["t"], hist["force"] / n_mean, lw=0.8, label="drive reaction / N")
    ax.plot(ser["time"], ser["mu"], lw=0.5, alpha=0.5, label="|F_t| / N (interface)")
    if len(ser["time"]) >= 40:
        k = np.ones(20) / 20.0
        num, den = np.convolve(np.abs(ser["F_t"]), k, "valid"), np.convolve(ser["N"], k, "valid")
        ax.plot(ser["time"][19:], np.divide(num, den, out=np.full_like(num, np.nan), where=den > 0.0),
                "C3", lw=1.2, label="interface, 20-row running means (no contact: gap)")
    ax.axvline(summary["steady_from"], color="k", ls=":", lw=0.8, label="steady window")
    ax.set_xlim(t0, res["slide_end"])
    late = (hist["t"] >= summary["steady_from"]) & (hist["t"] <= res["slide_end"])
    top = np.nanpercentile(hist["force"][late] / n_mean, 99) if late.any() and math.isfinite(n_mean) else 1.0
    ax.set_ylim(0.0, max(1.0, 1.5 * top) if math.isfinite(top) else 1.0)
    ax.set(xlabel="t (s)", ylabel="mu", title=f"mu(t): mean {summary['mu_mean']:.3f} +- {summary['mu_std']:.3f}")
    ax.legend(fontsize=8)
    save(fig, "mu.png")

    fig, ax = plt.subplots(figsize=(7, 4))
    ax.plot(ser["time"], ser["A_r"] / geom["width"], lw=0.8, label="A_r / A_0")
    ax.set(xlabel="t (s)", ylabel="A_r / A_0", title="real contact area")
    ax2 = ax.twinx()
    ax2.plot(ser["time"], ser["spots"], "C1", lw=0.6, label="spots")
    ax2.set_ylabel("contact spots")
    save(fig, "contact_area.png")

    fig, ax = plt.subplots(figsize=(7, 4))
    sl = w["time"] >= t0
    ax.plot(w["sliding_distance"][sl] * 1e3, w["worn_mass"][sl] * 1e3, "o-", ms=3, label="worn mass")
    ax.set(xlabel="sliding distance (mm)", ylabel="worn mass (g per m thickness)",
           title=f"wear rate {summary['wear_rate']:.3g} kg/m per m, Archard K = {summary['archard_K']:.3g}")
    ax2 = ax.twinx()
    ax2.plot(w["sliding_distance"][sl] * 1e3, w["layer_thickness"][sl] * 1e6, "C2", lw=0.8)
    ax2.set_ylabel("third-body thickness (um)", color="C2")
    save(fig, "wear.png")

    br = res["breaks"]
    fig, axes = plt.subplots(1, 3, figsize=(14, 4))
    if len(br["time"]):
        rate = event_rate(br["time"], summary["event_rate_bin"], t_start=t0, t_end=res["slide_end"]) \
            if math.isfinite(summary["event_rate_bin"]) else event_rate(br["time"], 1e-6)
        axes[0].step(rate["t"], rate["rate"], where="mid")
    axes[0].set(xlabel="t (s)", ylabel="bond breaks per s", title="AE event rate (slide)")
    pos = br["energy"][br["energy"] > 0.0]
    if len(pos):
        xs, cc = ccdf(pos)
        axes[1].loglog(xs, cc, ".", label="events")
        if math.isfinite(summary["power_law_alpha"]):
            xm, a = summary["power_law_xmin"], summary["power_law_alpha"]
            xx = np.geomspace(xm, xs.max(), 20)
            frac = summary["power_law_n_tail"] / len(pos)
            axes[1].loglog(xx, frac * (xx / xm) ** (1.0 - a), "k--", label=f"alpha = {a:.2f}")
        axes[1].legend(fontsize=8)
    axes[1].set(xlabel="released energy E (J/m)", ylabel="P(>= E)", title="event energies")
    seis = res["seismogram"]
    ts = seis["t"] >= t0
    if ts.sum() >= 64:
        nseg = int(min(ts.sum(), 2048))
        for r, name in enumerate(("lower FE block", "upper FE block")):
            spec = ae_spectrum(seis["t"][ts], seis["v"][r][ts], nperseg=nseg)
            axes[2].loglog(spec["f"][1:], spec["psd"][1:], lw=0.8, label=name)
        axes[2].legend(fontsize=8)
    axes[2].set(xlabel="f (Hz)", ylabel="PSD ((m/s)^2/Hz)",
                title=f"AE spectrum, peak {summary['ae_peak_frequency_max']:.3g} Hz")
    save(fig, "acoustic_emission.png")

    if ts.sum() >= 64:
        fig, ax = plt.subplots(figsize=(7, 4))
        sg = ae_spectrogram(seis["t"][ts], seis["v"][1][ts], nperseg=int(min(ts.sum() // 8 // 4 * 4, 1024)))
        ax.pcolormesh(sg["t"], sg["f"], np.log10(np.maximum(sg["Sxx"], 1e-300)), shading="auto")
        ax.set(xlabel="t (s)", ylabel="f (Hz)", title="spectrogram of v at the upper-block sensor (log10 PSD)")
        save(fig, "spectrogram.png")

    snap = res["contact_snapshot"]
    if snap is not None:
        from matplotlib.collections import EllipseCollection
        fig, axes = plt.subplots(2, 1, figsize=(9, 6), sharex=True, gridspec_kw={"height_ratios": [2, 1]})
        width = geom["width"]
        xa = snap["automata_x"].copy()
        xa[:, 0] = np.mod(xa[:, 0], width)
        near = np.abs(xa[:, 1] - geom["layer_top"]) < 4.0 * geom["d_layer"]
        coll = EllipseCollection(snap["automata_size"][near] * 1e3, snap["automata_size"][near] * 1e3,
                                 np.zeros(int(near.sum())), offsets=xa[near] * 1e3, units="x",
                                 offset_transform=axes[0].transData, array=snap["automata_body"][near].astype(float),
                                 cmap="coolwarm", alpha=0.45)
        axes[0].add_collection(coll)
        if len(snap["x"]):
            px = np.mod(snap["x"][:, 0], width)
            sc = axes[0].scatter(px * 1e3, snap["x"][:, 1] * 1e3, s=40, c=snap["sigma_n"] / 1e6, cmap="magma_r",
                                 marker="s", edgecolors="k", linewidths=0.4, zorder=3)
            fig.colorbar(sc, ax=axes, label="sigma_n (MPa)", shrink=0.6)
            axes[1].vlines(px * 1e3, 0.0, snap["sigma_n"] / 1e6)
        axes[0].set_xlim(0.0, width * 1e3)
        axes[0].set_ylim((xa[near, 1].min() - geom["d_layer"]) * 1e3, (xa[near, 1].max() + geom["d_layer"]) * 1e3)
        axes[0].set_aspect("equal")
        axes[0].set(ylabel="y (mm)", title=f"contact spots at t = {snap['time']:.3e} s (largest A_r of the slide: "
                                           f"{snap['A_r'] / width:.3f} A_0, {int(snap['spots'])} spots)")
        axes[1].set(xlabel="x (mm, modulo W)", ylabel="sigma_n (MPa)")
        fig.savefig(out / "contact_spots.png", dpi=110)
        plt.close(fig)
        written.append(out / "contact_spots.png")

    before, after = res.get("profiles_before"), res.get("profiles_after")
    if before is not None and after is not None:
        fig, axes = plt.subplots(1, 2, figsize=(12, 4))
        for k, body in enumerate(("layer", "slider")):
            for when, prof, style in (("before", before, "-"), ("after", after, "--")):
                p = prof[body]
                axes[0].plot(p["x"] * 1e3, p["height"] * 1e3, style, label=f"{body} {when}")
                d = describe_profile(p["x"], p["height"], period=geom["width"])
                axes[1].loglog(d["q"], d["C"], style, marker=".",
                               label=f"{body} {when}: H = {d['hurst']:.2f}")
        axes[0].set(xlabel="x (mm)", ylabel="surface height (mm)", title="surface profiles")
        axes[1].set(xlabel="q (1/m)", ylabel="C(q) (m^3)", title="profile PSD")
        for ax in axes:
            ax.legend(fontsize=7)
        save(fig, "profiles.png")

    wf = res["wavefield"]
    if "cells" in wf:
        written.append(plot_wavefield(wf, out / "wavefield.png"))
        pv_path = render_wavefield(wf, out / "bodies_pyvista.png")
        if pv_path is not None:
            written.append(pv_path)
    return written


def render_wavefield(wf: dict, path) -> Path | None:
    """:func:`wavefield_snapshot` as a PyVista off-screen PNG (hybrid.render): three panels, each the
    FE v_y of both blocks with the automata (discs of radius d/2) coloured by body, by state (linked /
    broken / debris) and by v_y on the FE scale; None (reason on stderr) without PyVista or a display."""
    from hybrid import render

    vmax = max(np.abs(wf["v_cells"]).max(), np.abs(wf["v_automata"]).max(), 1e-30)
    scene = render.Scene(wf["cells"], wf["v_cells"], "v_y (m/s)", wf["automata"], 0.5 * np.asarray(wf["size"]),
                         {"body": wf["body"], "state": wf["state"], "v_y": wf["v_automata"]},
                         {"body": ("layer", "slider"), "state": ("linked", "broken", "debris")}, time=wf["t"],
                         labels={"v_y": "v_y"})
    try:
        return render.render_scene(scene, path, window_size=(800, None), fe_clim=(-vmax, vmax), shared=("v_y",),
                                   title="rough sliding: FE blocks (v_y) and automata")
    except render.RenderUnavailable as e:
        print(f"friction_study: {Path(path).name} not written: {e}", file=sys.stderr)
        return None


def plot_wavefield(wf: dict, path) -> Path:
    """Three panels over both FE blocks and the automata: v_y of FE and automata; automata by body;
    automata by state (linked / broken / debris)."""
    plt = _plt()
    import matplotlib.tri as mtri
    from matplotlib.collections import EllipseCollection
    from matplotlib.colors import ListedColormap

    pts = wf["cells"].reshape(-1, 2)
    tri = mtri.Triangulation(pts[:, 0], pts[:, 1], np.arange(len(pts)).reshape(-1, 3))
    vmax = max(np.abs(wf["v_cells"]).max(), np.abs(wf["v_automata"]).max(), 1e-30)
    fig, axes = plt.subplots(1, 3, figsize=(15, 6))
    panels = [("v_y (m/s)", wf["v_automata"], "seismic", (-vmax, vmax), None),
              ("body", wf["body"], ListedColormap(["tab:blue", "tab:orange"]), (-0.5, 1.5), ["layer", "slider"]),
              ("state", wf["state"], ListedColormap(["tab:green", "tab:red", "k"]), (-0.5, 2.5),
               ["linked", "broken", "debris"])]
    for ax, (label, val, cmap, (lo, hi), ticks) in zip(axes, panels):
        pc = ax.tripcolor(tri, wf["v_cells"].reshape(-1), shading="gouraud", cmap="seismic", vmin=-vmax, vmax=vmax,
                          alpha=1.0 if ticks is None else 0.35)
        coll = EllipseCollection(wf["size"], wf["size"], np.zeros(len(val)), offsets=wf["automata"], units="x",
                                 offset_transform=ax.transData, array=np.asarray(val, float), cmap=cmap,
                                 edgecolors="none")
        coll.set_clim(lo, hi)
        ax.add_collection(coll)
        ax.set_aspect("equal")
        ax.set_xlim(pts[:, 0].min(), pts[:, 0].max())
        ax.set_ylim(pts[:, 1].min(), pts[:, 1].max())
        ax.set(xlabel="x (m)", title=f"{label}, t = {wf['t']:.3e} s")
        cb = fig.colorbar(coll if ticks is not None else pc, ax=ax, shrink=0.7)
        if ticks is not None:
            cb.set_ticks(range(len(ticks)))
            cb.set_ticklabels(ticks)
    axes[0].set_ylabel("y (m)")
    fig.suptitle("wavefield of both FE blocks (v_y) and the automata")
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _jsonable(v):
    if isinstance(v, dict):
        return {k: _jsonable(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_jsonable(x) for x in v]
    if isinstance(v, (np.integer,)):
        return int(v)
    if isinstance(v, (float, np.floating)):
        return float(v) if math.isfinite(v) else None
    if isinstance(v, np.ndarray):
        return _jsonable(v.tolist())
    return v


def write_outputs(res: dict, summary: dict, out) -> None:
    """breaks.npz, receivers.npz, profiles.npz and summary.json (NaN written as null) into ``out``."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    np.savez(out / "breaks.npz", **res["breaks"])
    seis = res["seismogram"]
    np.savez(out / "receivers.npz", t=seis["t"], points=seis["points"], u=seis["u"], v=seis["v"])
    prof = {}
    for when in ("before", "after"):
        for body, p in (res.get(f"profiles_{when}") or {}).items():
            prof.update({f"{body}_{when}_x": p["x"], f"{body}_{when}_height": p["height"]})
    np.savez(out / "profiles.npz", **prof)
    (out / "summary.json").write_text(json.dumps(_jsonable(summary), indent=2) + "\n")


def study(size: str = "tiny", out="results/rough_friction", *, plots: bool = True, **kw) -> dict:
    """run + analyse + plot_all + write_outputs; the summary on every rank (timings included)."""
    comm = _comm()
    t_start = time.perf_counter()
    res = run(size, out, **kw)
    summary = None
    if comm.rank == 0:
        t = time.perf_counter()
        summary = analyse(res)
        summary["timings"]["analysis"] = time.perf_counter() - t
        if out is not None:
            t = time.perf_counter()
            if plots:
                plot_all(res, summary, out)
            summary["timings"]["plots"] = time.perf_counter() - t
            summary["timings"]["total"] = time.perf_counter() - t_start
            write_outputs(res, summary, out)
    return comm.bcast(summary, root=0)


SWEEP_COLUMNS = ("value", "mu_mean", "mu_std", "mu_interface_mean", "mu_interface_std", "wear_rate", "archard_K",
                 "worn_mass_end", "debris_particles_end", "bond_breaks", "power_law_alpha", "ae_peak_frequency_max",
                 "real_contact_fraction_mean", "normal_force_mean", "sliding_distance", "wall_time")


def run_sweep(parameter: str, values, size: str = "tiny", out="results/friction_sweep", *, callback=None,
              progress: bool | None = None, paraview: bool = False, mca_parallel: str = "rank0") -> dict:
    """Runs of :func:`study` at every value of ``parameter`` ("pressure", Pa, or "velocity", m/s),
    each into ``out/<parameter>_<value>``; ``out/sweep.csv`` (SWEEP_COLUMNS, one row per run) and
    ``out/sweep.png`` (mu and wear rate against the parameter). Returns {"parameter", "values",
    "rows" (dicts), "summaries", "csv", "plot"} on every rank; only rank 0 writes. ``mca_parallel``:
    :func:`run`'s."""
    if parameter not in PARAMETERS:
        raise ValueError(f"run_sweep: parameter {parameter!r} is not one of {sorted(PARAMETERS)}")
    check_mca_parallel(mca_parallel, "run_sweep")
    vals = [float(v) for v in values]
    if not vals or not all(math.isfinite(v) and v > 0.0 for v in vals):
        raise ValueError(f"run_sweep: values {list(values)!r} must be a non-empty list of positive numbers")
    comm = _comm()
    out = Path(out)
    summaries, rows = [], []
    for v in vals:
        t = time.perf_counter()
        kw = {"pressure": v} if parameter == "pressure" else {"velocity": v}
        s = study(size, out / f"{parameter}_{v:g}", callback=callback, progress=progress, paraview=paraview,
                  mca_parallel=mca_parallel, **kw)
        wall = time.perf_counter() - t
        summaries.append(s)
        rows.append({"value": v, **{k: s.get(k, math.nan) for k in SWEEP_COLUMNS[1:-1]}, "wall_time": wall})
        if s["interrupted"]:
            break
    result = {"parameter": parameter, "values": vals[:len(rows)], "rows": rows, "summaries": summaries,
              "csv": out / "sweep.csv", "plot": out / "sweep.png"}
    if comm.rank == 0:
        out.mkdir(parents=True, exist_ok=True)
        with SeriesWriter(out / "sweep.csv", SWEEP_COLUMNS, npz=False) as wr:
            for r in rows:
                wr.write(r)
        plt = _plt()
        fig, axes = plt.subplots(1, 2, figsize=(11, 4))
        x = np.array([r["value"] for r in rows])
        axes[0].errorbar(x, [r["mu_mean"] for r in rows], yerr=[r["mu_std"] for r in rows], fmt="o-",
                         label="drive reaction / N")
        axes[0].plot(x, [r["mu_interface_mean"] for r in rows], "s--", label="|F_t| / N (interface)")
        axes[0].set(xlabel=PARAMETERS[parameter], ylabel="steady mu")
        axes[0].legend(fontsize=8)
        axes[1].plot(x, [r["wear_rate"] for r in rows], "o-")
        axes[1].set(xlabel=PARAMETERS[parameter], ylabel="wear rate (kg/m per m)")
        fig.suptitle(f"rough friction sweep over the {parameter} ({size})")
        fig.tight_layout()
        fig.savefig(out / "sweep.png", dpi=110)
        plt.close(fig)
    return result


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m hybrid.friction_study",
                                     description="rough friction parameter sweep (pressure or velocity)")
    parser.add_argument("--parameter", choices=sorted(PARAMETERS), required=True)
    parser.add_argument("--values", type=float, nargs="+", required=True, help="Pa (pressure) or m/s (velocity)")
    parser.add_argument("--size", choices=sorted(SIZES), default="tiny")
    parser.add_argument("--out", default="results/friction_sweep")
    parser.add_argument("--paraview", action="store_true", help="also XDMF / VTU of every run")
    parser.add_argument("--mca-parallel", choices=MCA_PARALLEL, default="rank0",
                        help="under mpirun: the MCA serial on rank 0 (rank0) or over all ranks (distributed)")
    args = parser.parse_args(argv)
    res = run_sweep(args.parameter, args.values, args.size, args.out, paraview=args.paraview,
                    mca_parallel=args.mca_parallel)
    if _comm().rank == 0:
        for r in res["rows"]:
            print(f"{args.parameter} = {r['value']:g}: mu = {r['mu_mean']:.4f} +- {r['mu_std']:.4f}, "
                  f"wear rate = {r['wear_rate']:.4g} kg/m per m, K = {r['archard_K']:.3g}, "
                  f"wall {r['wall_time']:.1f} s")
        print(f"wrote {res['csv']} and {res['plot']}")
        if res["summaries"] and res["summaries"][-1]["interrupted"]:
            print("interrupted: the sweep stopped after the run above", file=sys.stderr)
            return 130
    return 0


if __name__ == "__main__":
    sys.exit(main())
