"""The ``friction-sliding`` case: an elastic block (MCA layer on FE) under pressure p sliding on a
flat MCA layer on FE, periodic along the slide (discrete/THEORY.md C3, C7; continuum/THEORY.md 7-8).

Model, bottom to top: FE block [0, W] x [-H, 0] (P1, h = d, bottom fixed) glued (k = 1) to a flat
hexagonal MCA layer (body 0, automaton size d); the slider (body 1): a flat hexagonal MCA layer of
automaton size d_1 = W / (n + 1) (n = W / d), incommensurate with the layer below so that the two
surface rows do not interlock (a commensurate pair of rows would add a geometric washboard to
the Coulomb friction of the contacts), glued by its top row to a second FE block (h = d_1). Both
FE blocks are periodic in x (``Periodic("left", "right", (W, 0))``: one set of unknowns for the
left and right nodes), the MCA packing has the period W. The slider's top carries the pressure p
(a Traction ramped over ``press_time``) and a spring drive in x (continuum.loads.SpringDrive:
stiffness k, a critical dashpot c = 2 sqrt(k M) of the slider mass M, the drive point starting
after the pressing with a speed ramp) that pulls it over ``slide_d`` automaton sizes. Contact
between the bodies: Coulomb friction mu_s = mu_k (discrete.friction.ContactLaw), the MCA pair
damping of the material damps the slip waves (the FE is undamped).

Measured over the steady part of the slide (last 60% of the drive time, time averages):
mu from the drive reaction F_d / N, N and F_t the interface normal and tangential force
(contact_output.py C7), F_d against -F_t, and the energy balance of the whole coupled model over
the slide: drive work = change of kinetic + elastic energy + dissipation (friction, pair damping,
drive dashpot) - work of the pressure.
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from continuum.loads import Fixed, SpringDrive, Traction
from continuum.materials import LinearElastic
from continuum.periodic import Periodic
from continuum.solver import ExplicitSolid
from discrete.bodies import combine, set_contact_law
from discrete.contact_output import InterfaceMonitor
from discrete.friction import ContactLaw
from discrete.materials import Material
from discrete.output import save_plot
from discrete.packing import Packing, lattice_points
from hybrid.coupling import CoupledModel
from hybrid.distributed_coupling import DistributedCoupledModel
from hybrid.report import report, within
from meshes.builders import blocks, x_strip_owner

MCA_PARALLEL = ("rank0", "distributed")
"""Where the MCA of the sliding models runs under MPI: ``"rank0"`` (serial on rank 0,
:class:`hybrid.coupling.CoupledModel`) or ``"distributed"`` (over all ranks, node automata on their FE
node's rank, :class:`hybrid.distributed_coupling.DistributedCoupledModel`, discrete/THEORY.md T-mpi)."""
FE_PARTITIONS = ("x_strips", "graph")
"""FE partitions of the sliding models (:func:`sliding_model`'s ``fe_partition``)."""

ROW = 0.5 * math.sqrt(3.0)
D = 1e-3

SIZES = {"quick": {"columns": 16, "layer_rows": 5, "slider_rows": 6, "fe_d": 6, "slide_d": 10.0},
         "full": {"columns": 24, "layer_rows": 7, "slider_rows": 8, "fe_d": 10, "slide_d": 14.0}}
"""Columns n (W = n d), MCA rows of the layer (odd) and of the slider (even), FE thickness of each
block (in d), slide distance (in d)."""


def slider_material(pair_damping: float = 0.3) -> Material:
    """Steel automata with pair damping ``pair_damping`` x rho c_p (normal) and x rho c_s (shear)."""
    base = Material(name="steel", density=7800.0, young=200e9, poisson=0.25)
    return Material(name="steel", density=7800.0, young=200e9, poisson=0.25,
                    damping_normal=(pair_damping * 7800.0 * base.c_p, 0.0),
                    damping_shear=(pair_damping * 7800.0 * base.c_s, 0.0))


def check_mca_parallel(value, where: str) -> str:
    """``value`` if it is one of :data:`MCA_PARALLEL`, else a ValueError naming ``where``."""
    if value not in MCA_PARALLEL:
        raise ValueError(f"{where}: mca_parallel = {value!r} is not one of {list(MCA_PARALLEL)} ('rank0': the MCA "
                         f"serial on rank 0, 'distributed': over all ranks)")
    return value


def closing_gap(lower: np.ndarray, upper: np.ndarray, contact: float, period: float) -> float:
    """Smallest vertical translation that brings a point of ``upper`` to the contact distance of a
    point of ``lower`` (x periodic): min over |dx| < c of (y_u - y_l) - sqrt(c^2 - dx^2), over the surface
    bands of both (the relief of each surface plus 3 c)."""
    from scipy.spatial import cKDTree

    def relief(y: np.ndarray, x: np.ndarray) -> float:
        bins = np.floor(np.mod(x, period) / contact).astype(np.int64)
        ext = np.full(bins.max() + 1, -np.inf)
        np.maximum.at(ext, bins, y)
        ext = ext[np.isfinite(ext)]
        return float(np.ptp(ext))

    top = lower[lower[:, 1] > lower[:, 1].max() - relief(lower[:, 1], lower[:, 0]) - 3.0 * contact]
    low = upper[upper[:, 1] < upper[:, 1].min() + relief(-upper[:, 1], upper[:, 0]) + 3.0 * contact]
    tree = cKDTree(np.column_stack([np.mod(top[:, 0], period), np.zeros(len(top))]), boxsize=[period, 1e30])
    gap = np.inf
    for j, hits in enumerate(tree.query_ball_point(np.column_stack([np.mod(low[:, 0], period),
                                                                    np.zeros(len(low))]), contact)):
        if hits:
            dx = low[j, 0] - top[hits, 0]
            dx -= period * np.round(dx / period)
            gap = min(gap, float(np.min(low[j, 1] - top[hits, 1] - np.sqrt(np.maximum(contact ** 2 - dx ** 2, 0.0)))))
    if not np.isfinite(gap):
        raise ValueError("closing_gap: no point of the upper body lies within the contact distance of the lower "
                         "body's surface horizontally")
    return gap


def sliding_model(columns: int, layer_rows: int, slider_rows: int, fe_d: int, *, mu: float = 0.3,
                  pressure: float = 20e6, speed: float = 5.0, spring_k: float = 2e9, d: float = D,
                  press_transits: float = 20.0, pair_damping: float = 0.3, material: Material | None = None,
                  lower_profile=None, upper_profile=None, contact_law: ContactLaw | None = None,
                  mca_parallel: str = "rank0", fe_partition: str = "x_strips") -> tuple[CoupledModel, dict]:
    """The model of the module docstring; returns it and its geometry and loading.

    Rough surfaces: ``lower_profile(x)`` is the height of the layer's top above its flat top row
    (the lattice is carved below it, THEORY.md T12: stress free, surface cells clipped);
    ``upper_profile(x) >= 0`` the height of the slider's bottom surface above its lowest row; the
    rough slider is lowered until its first automaton is 0.01 d from contact (:func:`closing_gap`). ``material`` (default
    :func:`slider_material`) is that of both layers, the FE blocks elastic with its E, nu, rho.
    ``mca_parallel`` (:data:`MCA_PARALLEL`): ``"distributed"`` builds a
    :class:`DistributedCoupledModel` (``model.mca`` on every rank). ``fe_partition``: ``"x_strips"``
    (default: vertical strips, :func:`meshes.builders.x_strip_owner`, the periodic seam on one rank,
    the same partition on every run) or ``"graph"`` (DOLFINx's graph partitioner; on DOLFINx 0.5 its
    PT-SCOTCH partition varies from run to run, and with it the round-off of a multi-rank run)."""
    check_mca_parallel(mca_parallel, "sliding_model")
    if fe_partition not in FE_PARTITIONS:
        raise ValueError(f"sliding_model: fe_partition = {fe_partition!r} is not one of {list(FE_PARTITIONS)}")
    if layer_rows % 2 == 0 or slider_rows % 2 == 1:
        raise ValueError(f"layer_rows must be odd and slider_rows even (top rows on the FE nodes), got "
                         f"{layer_rows} and {slider_rows}")
    width = columns * d
    d1 = width / (columns + 1)
    mat = material or slider_material(pair_damping)
    fe = LinearElastic(E=mat.young, nu=mat.poisson, rho=mat.density)
    low_h = (layer_rows - 1) * ROW * d
    xs = np.linspace(0.0, width, 8 * columns + 1)
    rise = float(np.max(lower_profile(xs))) if lower_profile is not None else 0.0
    lower = lattice_points("hex", d, 0.0, width - 0.5 * d, 0.0, low_h + max(rise, 0.0) + 1e-9 * d)
    if lower_profile is not None:
        if np.min(lower_profile(xs)) < -0.5 * low_h:
            raise ValueError(f"lower_profile dips {-np.min(lower_profile(xs)):.3g} m below the layer's top row, more "
                             f"than half the layer ({0.5 * low_h:.3g} m): add layer_rows")
        lower = lower[lower[:, 1] <= low_h + lower_profile(lower[:, 0]) + 1e-9 * d]
    y0 = low_h + max(rise, 0.0) + 0.5 * (d + d1)
    x = [(0.5 * d1 if r % 2 == 0 else 0.0) + d1 * np.arange(columns + 1) for r in range(slider_rows)]
    upper = np.concatenate([np.column_stack([xr, np.full(len(xr), y0 + r * ROW * d1)]) for r, xr in enumerate(x)])
    if upper_profile is not None:
        if np.min(upper_profile(xs)) < 0.0:
            raise ValueError("upper_profile must be >= 0 (height of the slider's surface above its lowest row)")
        if np.max(upper_profile(xs)) > 0.5 * (slider_rows - 1) * ROW * d1:
            raise ValueError(f"upper_profile rises {np.max(upper_profile(xs)):.3g} m, more than half the slider "
                             f"layer ({0.5 * (slider_rows - 1) * ROW * d1:.3g} m): add slider_rows")
        upper = upper[upper[:, 1] >= y0 + upper_profile(upper[:, 0]) - 1e-9 * d1]
    if lower_profile is not None or upper_profile is not None:
        drop = closing_gap(lower, upper, 0.5 * (d + d1), width) - 0.01 * d
        upper[:, 1] -= drop
        y0 -= drop
    y_top = y0 + (slider_rows - 1) * ROW * d1
    fe_low, fe_up = fe_d * d, d1 * round(fe_d * d / d1)
    slider_mass = mat.density * (len(upper) * ROW * d1 ** 2 + width * fe_up)
    damping = 2.0 * math.sqrt(spring_k * slider_mass)
    transit = 2.0 * (y_top + fe_up + fe_low) / fe.c_p
    press_time = press_transits * transit
    mesh = blocks([(0.0, -fe_low, width, 0.0, {"top": "interface_lower"}, d),
                   (0.0, y_top, width, y_top + fe_up, {"bottom": "interface_upper"}, d1)], d, structured=True,
                  cell_owner=x_strip_owner(0.0, width) if fe_partition == "x_strips" else None)
    drive = SpringDrive("top", 0, spring_k, speed, damping=damping, delay=1.5 * press_time, ramp=0.2 * press_time)
    solid = ExplicitSolid(mesh, fe, bcs=[Fixed("bottom"),
                                         Traction("top", lambda t: (0.0, -pressure * min(1.0, t / press_time))),
                                         drive],
                          periodic=Periodic("left", "right", (width, 0.0)))
    packing = combine(Packing(lower, d, 0, "hex", period_x=width), Packing(upper, d1, 0, "hex", period_x=width))
    cls = DistributedCoupledModel if mca_parallel == "distributed" else CoupledModel
    model = cls(solid, packing, [mat], ["interface_lower", "interface_upper"])
    law = contact_law or ContactLaw(mu, mu)
    if mca_parallel == "distributed":
        model.mca.set_contact_law(law, (0, 1))
    elif model.mca is not None:
        set_contact_law(model.mca, law, (0, 1))
    geom = {"width": width, "d_layer": d, "d_slider": d1, "layer_rows": layer_rows, "slider_rows": slider_rows,
            "fe_lower": fe_low, "fe_upper": fe_up, "slider_mass": slider_mass, "transit": transit,
            "press_time": press_time, "drive_start": drive.delay, "drive_ramp": drive.ramp, "pressure": pressure,
            "speed": speed, "spring_k": spring_k, "dashpot_c": damping, "mu": mu, "pair_damping": pair_damping,
            "automata": len(packing), "fe_nodes": int(solid.n_owned_nodes), "layer_top": low_h,
            "slider_base": y0, "slider_top_row": y_top}
    return model, geom


def sliding_run(size: str = "quick", every: int = 5, **overrides) -> dict:
    """Press, then drive the slider over ``slide_d`` d; the interface series every ``every`` steps."""
    cfg = {**SIZES[size], **overrides}
    model, geom = sliding_model(cfg["columns"], cfg["layer_rows"], cfg["slider_rows"], cfg["fe_d"])
    if model.mca is None:
        raise RuntimeError("friction-sliding runs on one rank (the MCA lives on rank 0)")
    sim, solid = model.mca, model.solid
    monitor = InterfaceMonitor(sim, 0, 1, normal=(0.0, 1.0))
    t_drive = geom["drive_start"]
    model.run(t_drive, energy_every=every)
    e_start = model.energy_array()[-1]
    mca_start = sim.energy()
    slide_time = cfg["slide_d"] * geom["d_layer"] / geom["speed"] + 0.5 * geom["drive_ramp"]
    n = int(math.ceil(slide_time / model.dt))
    rows = []
    for s in range(n):
        record = s % every == 0
        model.step(record_energy=record)
        if record:
            rows.append(monitor.record())
    e = model.energy_array()
    hist = solid.drive_history("top")
    return {"model": model, "geometry": geom, "config": cfg, "series": monitor.series(), "drive": hist,
            "ledger": e, "ledger_start": e_start, "mca_start": mca_start, "mca_end": sim.energy(),
            "slide_start": t_drive, "slide_end": model.t}


def sliding_metrics(res: dict) -> dict:
    """Steady-window averages (last 60% of the drive time) and the energy balance over the slide."""
    ser, hist, geom = res["series"], res["drive"], res["geometry"]
    t0, t1 = res["slide_start"], res["slide_end"]
    steady = ser["time"] >= t0 + 0.4 * (t1 - t0)
    normal = float(np.mean(ser["N"][steady]))
    interface_ft = float(np.mean(-ser["F_t"][steady]))
    hs = (hist["t"] >= t0 + 0.4 * (t1 - t0)) & (hist["t"] <= t1)
    reaction = float(np.mean(hist["force"][hs]))
    e, e0 = res["ledger"], res["ledger_start"]
    last = e[-1]
    cols = {"kinetic": 1, "elastic": 2, "dissipated": 3, "work": 4, "total": 5}
    d_kin = last[cols["kinetic"]] - e0[cols["kinetic"]]
    d_el = last[cols["elastic"]] - e0[cols["elastic"]]
    d_dis = last[cols["dissipated"]] - e0[cols["dissipated"]]
    d_work = last[cols["work"]] - e0[cols["work"]]
    friction = res["mca_end"]["dissipated"]["friction"] - res["mca_start"]["dissipated"]["friction"]
    return {"mu_from_drive": reaction / normal, "mu_k": geom["mu"], "mu_rel_error": reaction / normal / geom["mu"] - 1.0,
            "reaction_over_interface_force_error": reaction / interface_ft - 1.0,
            "energy_balance_rel_error": (d_work - d_kin - d_el - d_dis) / d_work,
            "external_work_during_slide": d_work, "kinetic_change": d_kin, "elastic_change": d_el,
            "dissipated_during_slide": d_dis, "frictional_during_slide": friction,
            "frictional_share_of_dissipation": friction / d_dis if d_dis else float("nan"),
            "mean_normal_force": normal, "pressure_times_width": geom["pressure"] * geom["width"],
            "slide_over_d": (t1 - t0 - 0.5 * geom["drive_ramp"]) * geom["speed"] / geom["d_layer"],
            "slip_fraction_steady": float(np.mean(ser["slip_fraction"][steady]))}


TOLERANCES = {"mu_rel_error": 0.02, "reaction_over_interface_force_error": 0.01, "energy_balance_rel_error": 0.01,
              "slide_over_d": 10.0}
REASONS = {
    "mu_rel_error": "issue bound 2%: steady mu = time-averaged drive reaction / N against mu_k; measured +0.48% "
                    "(quick) / +0.48% (full)",
    "reaction_over_interface_force_error": "issue bound 1%: time-averaged drive reaction against the summed "
                                           "inter-body tangential force; measured 0.09% / 0.07%",
    "energy_balance_rel_error": "issue bound 1%: (external work - change of kinetic and elastic energy - "
                                "dissipation) / external work over the slide, whole coupled model; measured "
                                "1.1e-5 / 3.4e-5",
    "slide_over_d": "issue requirement (lower bound): a slide of at least 10 automaton sizes",
}


def friction_sliding(quick: bool = False, out: Path | None = None) -> dict:
    """Elastic block (MCA on FE) under pressure sliding on a flat MCA layer on FE, periodic, >= 10 d:
    steady mu from the drive within 2% of mu_k, drive reaction = interface tangential force within 1%,
    energy balance within 1%."""
    res = sliding_run("quick" if quick else "full")
    metrics = sliding_metrics(res)
    model, geom, ser, hist = res["model"], res["geometry"], res["series"], res["drive"]
    params = {**geom, "sizes": res["config"], "scheme": dict(model.scheme), "coupled_dt": model.dt,
              "fe_boundaries": "bottom fixed; both FE blocks periodic in x (Periodic('left', 'right', (W, 0))); "
                               "pressure and spring drive on the slider's top; FE undamped",
              "contact_law": {"mu_s": geom["mu"], "mu_k": geom["mu"]},
              "steady_window": "last 60% of the drive time", "sampling_every_steps": 5}
    save_plot(out, "friction_sliding.png", lambda ax: (
        ax.plot(hist["t"], hist["force"] / metrics["mean_normal_force"], label="drive reaction / N"),
        ax.plot(ser["time"], ser["mu"], label="|F_t| / N (interface)"), ax.axhline(geom["mu"], color="k", ls="--"),
        ax.set_xlim(res["slide_start"], res["slide_end"]), ax.set_xlabel("t (s)"), ax.set_ylabel("mu"), ax.legend()))
    if out is not None:
        np.savez(Path(out) / "friction_sliding.npz", **{f"interface_{k}": v for k, v in ser.items()},
                 **{f"drive_{k}": v for k, v in hist.items()}, ledger=res["ledger"])
    lower = ["slide_over_d"]
    return report("friction-sliding", params, metrics, TOLERANCES, within(metrics, TOLERANCES, lower), REASONS, lower)


CASES = {"friction-sliding": friction_sliding}
