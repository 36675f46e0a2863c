"""The ``hybrid-subcycling`` case: long undamped vibration and plane waves with MCA sub-cycling.

Vibration (MULTISTEP.md M5): an FE column under an MCA layer (case a, mesh step k automata),
released from a smooth displacement, run for at least 100 000 FE steps (and 50 periods of the
slowest mode); the energy record must stay within 1% of its initial value and show no trend.
Waves: a plane P or S packet crossing the interface from the FE side, at normal incidence and
at 30 degrees, against the same run with the MCA region replaced by FE cells (all-FE
reference, same time step): reflected at most 1% of the incident, transmitted within 2%.

``hybrid-subcycling-mpi``: the small-column vibration with the rank-0 ``CoupledModel`` on one rank
and the ``DistributedCoupledModel`` (rank-local band, MULTISTEP.md M3) on two ranks, 100 000 FE
steps (quick: 10 000): the same energy bounds for both, and ledgers equal to round-off.
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
from mpi4py import MPI

from continuum.loads import Fixed
from continuum.materials import LinearElastic
from continuum.solver import ExplicitSolid
from discrete.packing import Packing, lattice_points
from hybrid.coupling import CoupledModel
from discrete.materials import Material
from meshes.builders import rectangle

GEOMETRIES = {"column": {"n_columns": 4, "fe_height_d": 40.0, "mca_height_d": 40.0},
              "thin-layer": {"n_columns": 4, "fe_height_d": 200.0, "mca_height_d": 10.0},
              "small": {"n_columns": 2, "fe_height_d": 12.0, "mca_height_d": 12.0}}
"""``column``: the hybrid-energy column (FE and MCA 40 automata high); ``thin-layer``: an MCA
layer 10 automata thick on an FE bulk 20 times thicker; ``small``: the quick variant's model.
MCA periodic along x, FE rollers at the sides, bottom fixed."""

VIBRATION_IC = ("u_y = A sin(pi (y + H) / (2 (H + H_mca))), u_x = A/4 sin(2 pi x / W) "
                "sin(pi (y + H) / (2 (H + H_mca))), A = 1e-4 m (H: FE height)")


def _material(mat: LinearElastic) -> Material:
    return Material(density=mat.rho, young=mat.E, poisson=mat.nu)


def layered_model(mat: LinearElastic, k: int, geometry: str | dict, d: float = 1.0, model_class=CoupledModel,
                  **options) -> CoupledModel:
    """FE block [0, W] x [-H, 0] under a periodic MCA layer [0, W) x [0, H_mca], mesh step k d;
    ``geometry`` a name of :data:`GEOMETRIES` or a dict of the same keys; ``model_class``
    ``CoupledModel`` or ``hybrid.distributed_coupling.DistributedCoupledModel``."""
    g = GEOMETRIES[geometry] if isinstance(geometry, str) else geometry
    h = k * d
    width = g["n_columns"] * h
    fe_h, mca_h = g["fe_height_d"] * d, g["mca_height_d"] * d
    tm = rectangle(width, fe_h, h, origin=(0.0, -fe_h), names={"top": "interface"}, structured=True)
    solid = ExplicitSolid(tm, mat, bcs=[Fixed("bottom"), Fixed("left", 0), Fixed("right", 0)])
    packing = Packing(lattice_points("hex", d, 0.0, width - 0.5 * d, 0.0, mca_h), d, 0, "hex", period_x=width)
    return model_class(solid, packing, [_material(mat)], "interface", **options)


def vibration_record(mat: LinearElastic, k: int, geometry: str, n_steps: int, every: int = 50,
                     **options) -> dict:
    """Free vibration from :data:`VIBRATION_IC`; energy ledger every ``every`` steps."""
    model = layered_model(mat, k, geometry, **options)
    g = GEOMETRIES[geometry]
    fe_h, total = g["fe_height_d"], g["fe_height_d"] + g["mca_height_d"]
    width = g["n_columns"] * k

    def field(xy: np.ndarray) -> np.ndarray:
        shape = np.sin(np.pi * (xy[:, 1] + fe_h) / (2 * total))
        return 1e-4 * np.stack([0.25 * np.sin(2 * np.pi * xy[:, 0] / width) * shape, shape], axis=1)

    s = model.solid
    s.set_initial_displacement(field(s.node_xy))
    if model.mca is not None:
        free = np.setdiff1d(np.arange(len(model.packing)), model.map.automata)
        model.mca.set_displacement(free, field(model.packing.centres[free]))
        model.mca.rebuild_contacts()
    slowest = 4.0 * total / mat.c_p
    n_steps = max(n_steps, int(math.ceil(50 * slowest / model.dt)))
    model.run(n_steps * model.dt, energy_every=every)
    e = model.energy_array()
    scale = float(np.max(e[:, 1] + e[:, 2]))
    tenth = max(len(e) // 10, 1)
    total_e = e[:, -1]
    return {"energy_max_deviation": float(np.max(np.abs(total_e - total_e[0])) / scale),
            "secular_drift": float(abs(np.mean(total_e[-tenth:]) - np.mean(total_e[:tenth])) / scale),
            "kinetic_max_fraction": float(np.max(e[:, 1]) / scale), "steps": n_steps,
            "slowest_periods": n_steps * model.dt / slowest, "dissipated_fraction": float(np.max(np.abs(e[:, 3])) / scale),
            "scheme": dict(model.scheme), "automata": len(model.packing),
            "fe_nodes": s.comm.allreduce(s.n_owned_nodes, MPI.SUM), "ledger": e}


def _packet(xy: np.ndarray, t: float, pol: str, theta: float, lam: float, y0: float, sigma: float,
            c: float) -> tuple[np.ndarray, np.ndarray]:
    """Displacement and velocity of two plane packets at +-theta (standing along x, travelling
    up), Gaussian envelope along y: P the gradient of phi, S the curl (d/dy, -d/dx) of psi, with
    phi = psi = (2/k) cos(k_x x) sin(k_y y - omega t) env. The leading terms are the plane waves
    (P polarised along the propagation direction, S across it); the envelope terms keep P
    curl-free and S divergence-free. Writing the polarisation directly (without them) gave an
    oblique S packet the dilatation 2 sin(theta) sin(k_x x) sin(phase) env', a P part that
    travels up and down at up to c_p and came back from the free top inside the record."""
    kw = 2 * np.pi / lam
    kx, ky = kw * math.sin(theta), kw * math.cos(theta)
    omega, cy = c * kw, c * math.cos(theta)
    x, y = xy[:, 0], xy[:, 1]
    s = y - y0 - cy * t
    env = np.exp(-(s / sigma) ** 2)
    env_s = -2 * s / sigma ** 2 * env
    env_ss = (4 * s ** 2 / sigma ** 4 - 2 / sigma ** 2) * env
    phase = ky * y - omega * t
    sp, cp = np.sin(phase), np.cos(phase)
    cx, sx = np.cos(kx * x), np.sin(kx * x)
    a = 2.0 / kw
    g_y = ky * cp * env + sp * env_s
    g_t = -omega * cp * env - cy * sp * env_s
    g_yt = ky * (omega * sp * env - cy * cp * env_s) - omega * cp * env_s - cy * sp * env_ss
    if pol == "P":
        ux, uy = -a * kx * sx * sp * env, a * cx * g_y
        vx, vy = -a * kx * sx * g_t, a * cx * g_yt
    else:
        ux, uy = a * cx * g_y, a * kx * sx * sp * env
        vx, vy = a * cx * g_yt, a * kx * sx * g_t
    amp = 1e-5
    return amp * np.stack([ux, uy], axis=1), amp * np.stack([vx, vy], axis=1)


def oblique_wave_run(mat: LinearElastic, pol: str, k: int, theta_deg: float, per_wavelength: int = 20,
                     d: float = 1.0, substeps="auto", band_step_fraction: float = 0.5) -> dict:
    """Packet at ``theta_deg`` through the interface (module docstring), hybrid and all-FE.

    Strip width = one horizontal wavelength lam / sin(theta) (normal incidence: 4 cells), FE
    sides: rollers u_x = 0 (P) or u_y = 0 (S) with the MCA periodic; FE bottom fixed, MCA top
    free, far enough that nothing comes back to the receivers before the end: the packet's front
    starts at the lower receivers, climbs at most at its own speed c and an S wave converted to P
    at the free top comes down at up to c_p, so the top row (the top of the body, one row below
    ``mca_h`` at most) is at least ``t_end / (1/c + 1/c_p)`` above them. Receivers across
    the strip at lam below (incident, reflected) and lam above (transmitted) the interface.
    Reflection: L2 norm of (hybrid - all-FE) velocity at the lower receivers over the whole
    record / that of the all-FE record; transmission: ratio of the L2 norms at the upper ones."""
    theta = math.radians(theta_deg)
    h = k * d
    c = mat.c_p if pol == "P" else mat.c_s
    lam = max(per_wavelength * h, 20 * d)
    lam_y = lam / max(math.cos(theta), 1e-12)
    width = lam / math.sin(theta) if theta > 0 else 4 * h
    width = h * max(1, round(width / h))
    if theta > 0:
        lam = width * math.sin(theta)
        lam_y = lam / math.cos(theta)
    sigma = 0.6 * lam_y
    y_rec = -lam
    y0 = y_rec - 3.5 * sigma
    fe_h = h * math.ceil((-y0 + 3.5 * sigma + lam) / h)
    cy = c * math.cos(theta)
    t_end = (-y0 + lam + 3.0 * sigma) / cy
    no_return = t_end / (1.0 / c + 1.0 / mat.c_p) + y_rec + d
    mca_h = d * math.ceil(max(lam + 3.5 * sigma, no_return) / d)
    side = [Fixed("left", 0 if pol == "P" else 1), Fixed("right", 0 if pol == "P" else 1), Fixed("bottom")]
    xs = np.linspace(0.5 * h, width - 0.5 * h, max(4, int(round(width / h))))
    low = [(x, y_rec) for x in xs]
    high = [(x, lam) for x in xs]

    def start(solid: ExplicitSolid, dt: float) -> None:
        u, _ = _packet(solid.node_xy, 0.0, pol, theta, lam, y0, sigma, c)
        _, v = _packet(solid.node_xy, -0.5 * dt, pol, theta, lam, y0, sigma, c)
        solid.set_initial_displacement(u)
        solid.v.x.array[:] = v.reshape(-1)

    tm = rectangle(width, fe_h, h, origin=(0.0, -fe_h), names={"top": "interface"}, structured=True)
    solid = ExplicitSolid(tm, mat, bcs=side)
    packing = Packing(lattice_points("hex", d, 0.0, width - 0.5 * d, 0.0, mca_h), d, 0, "hex", period_x=width)
    model = CoupledModel(solid, packing, [_material(mat)], "interface", substeps=substeps,
                         band_step_fraction=band_step_fraction)
    dt = model.dt
    start(solid, dt)
    model.add_receivers(low + high)
    model.run(t_end, energy_every=0)
    hyb = model.seismogram()
    ref_tm = rectangle(width, fe_h + mca_h, h, origin=(0.0, -fe_h), structured=True)
    ref = ExplicitSolid(ref_tm, mat, bcs=side, dt=dt)
    start(ref, dt)
    ref.add_receivers(low + high)
    ref.run(t_end, energy_every=0)
    fe = ref.seismogram()
    nlow = len(low)
    nt = min(hyb["v"].shape[1], fe["v"].shape[1])
    vh, vf = hyb["v"][:, :nt], fe["v"][:, :nt]
    return {"polarisation": pol, "theta_deg": theta_deg, "k": k,
            "reflected_over_incident": float(np.linalg.norm(vh[:nlow] - vf[:nlow]) / np.linalg.norm(vf[:nlow])),
            "transmitted_over_incident": float(np.linalg.norm(vh[nlow:]) / np.linalg.norm(vf[nlow:])),
            "wavelength": lam, "width": width, "dt": dt, "substeps": model.substeps, "steps": nt,
            "automata": len(packing), "scheme": model.scheme["scheme"]}


VIBRATION_STEPS = 100_000
VIBRATION_KS = (2, 3, 4, 8)
WAVE_KS = (2, 4, 8)
WAVE_PER_WAVELENGTH = 30
TOLERANCES = {"max_energy_deviation": 0.01, "max_secular_drift": 5e-4, "max_reflected": 0.01,
              "max_transmission_error": 0.02}
REASONS = {
    "max_energy_deviation": "issue bound (1% over 100 000 FE steps); measured up to 0.85% (k = 4, column): the "
                            "FE (coarse) and band (fine) leapfrog energy estimates differ by O((omega dt)^2) for the "
                            "under-resolved u_x component (4 FE cells per wavelength), MULTISTEP.md M4",
    "max_secular_drift": "|mean of the last tenth - mean of the first tenth| of a 100 000-step record: measured "
                         "<= 1e-4; the legacy r-RESPA reaches > 1e-2 (growth) within 4e4 steps",
    "max_reflected": "issue bound; case (a) alone (common step) reflects 0.3% of a P wave at 30 deg with 30 FE "
                     "cells per wavelength and 1.3% with 20, so the waves are resolved with 30. The S wave at 30 deg "
                     "reflected 2.1% (k = 1, common step) while its packet had a P part coming back from the free "
                     "top inside the record; with the divergence-free packet 0.18% (MULTISTEP.md M5)",
    "max_transmission_error": "issue bound; |L2 ratio - 1| of the transmitted packet, hybrid vs all-FE",
}


def hybrid_subcycling(quick: bool = False, out: Path | None = None) -> dict:
    """MCA sub-cycling (nodal partition with a transition band, substeps="auto"): undamped
    vibration over 100 000 FE steps, energy within 1% and no trend, k = 2, 3, 4, 8 on the column
    and the thin layer (quick: k = 2 on a small column, same steps); P and S packets at 0 and 30
    deg, k = 2, 4, 8: reflection <= 1%, transmission within 2% of the all-FE run (quick: k = 2, P at 0
    and 30 deg, S at 30 deg)."""
    from continuum.verification import ROCK
    from hybrid.verification import _report, within
    geometries = ("small",) if quick else ("column", "thin-layer")
    ks = (2,) if quick else VIBRATION_KS
    waves = [("P", 0.0, 2), ("P", 30.0, 2), ("S", 30.0, 2)] if quick else \
        [(pol, th, k) for k in WAVE_KS for pol in ("P", "S") for th in (0.0, 30.0)]
    metrics: dict = {}
    params: dict = {"material": ROCK.as_dict(), "initial_displacement": VIBRATION_IC, "steps": VIBRATION_STEPS,
                    "geometries": {g: GEOMETRIES[g] for g in geometries}, "per_wavelength": WAVE_PER_WAVELENGTH,
                    "schemes": {}}
    dev, drift = [], []
    for g in geometries:
        for k in ks:
            r = vibration_record(ROCK, k, g, VIBRATION_STEPS, substeps="auto")
            key = f"{g}_k{k}"
            metrics[f"{key}_energy_max_deviation"] = r["energy_max_deviation"]
            metrics[f"{key}_secular_drift"] = r["secular_drift"]
            metrics[f"{key}_kinetic_max_fraction"] = r["kinetic_max_fraction"]
            params["schemes"][key] = {**r["scheme"], "steps": r["steps"], "slowest_periods": r["slowest_periods"],
                                      "automata": r["automata"], "fe_nodes": r["fe_nodes"]}
            dev.append(r["energy_max_deviation"])
            drift.append(r["secular_drift"])
            if out is not None and MPI.COMM_WORLD.rank == 0:
                out.mkdir(parents=True, exist_ok=True)
                np.savetxt(out / f"energy_{key}.csv", r["ledger"], delimiter=",",
                           header="t,kinetic,elastic,dissipated,external_work,total", comments="")
    refl, terr = [], []
    for pol, theta, k in waves:
        w = oblique_wave_run(ROCK, pol, k, theta, per_wavelength=WAVE_PER_WAVELENGTH)
        key = f"k{k}_{pol}{int(theta)}"
        metrics[f"{key}_reflected"] = w["reflected_over_incident"]
        metrics[f"{key}_transmitted"] = w["transmitted_over_incident"]
        params["schemes"][key] = {kk: w[kk] for kk in ("substeps", "dt", "steps", "automata", "width",
                                                       "wavelength", "scheme")}
        refl.append(w["reflected_over_incident"])
        terr.append(abs(w["transmitted_over_incident"] - 1.0))
    metrics.update(max_energy_deviation=max(dev), max_secular_drift=max(drift), max_reflected=max(refl),
                   max_transmission_error=max(terr))
    tol = dict(TOLERANCES)
    return _report("hybrid-subcycling", params, metrics, tol, within(metrics, tol), REASONS)


MPI_STEPS = {"full": VIBRATION_STEPS, "quick": 10_000}
MPI_TOLERANCES = {"max_energy_deviation": 0.01, "max_secular_drift": 5e-4, "total_energy_rel_diff": 1e-12,
                  "kinetic_energy_rel_diff": 1e-8}
MPI_REASONS = {
    "max_energy_deviation": "hybrid-subcycling's bound, for both runs",
    "max_secular_drift": "hybrid-subcycling's bound, for both runs",
    "total_energy_rel_diff": "the two models are the same scheme with the band forces summed in another order: "
                             "round-off only; measured 2.3e-14 over 1e5 steps (MULTISTEP.md M3)",
    "kinetic_energy_rel_diff": "round-off that grows as a phase error of the vibration (kinetic and elastic "
                               "exchange energy); measured 1.4e-11 over 1e5 steps",
}


def vibration_energy_to_file(path: str, kind: str, n_steps: int) -> None:
    """``vibration_record`` of the small column, k = 2, substeps "auto", with the rank-0 model
    (``kind`` "rank0") or the distributed one ("distributed"), ledger and metrics saved on rank 0."""
    from continuum.verification import ROCK
    from hybrid.distributed_coupling import DistributedCoupledModel
    cls = {"rank0": CoupledModel, "distributed": DistributedCoupledModel}[kind]
    r = vibration_record(ROCK, 2, "small", n_steps, every=500, substeps="auto", model_class=cls)
    if MPI.COMM_WORLD.rank == 0:
        np.savez(path, ledger=r["ledger"], deviation=r["energy_max_deviation"], drift=r["secular_drift"],
                 substeps=r["scheme"]["substeps"], steps=r["steps"])


def hybrid_subcycling_mpi(quick: bool = False, out: Path | None = None) -> dict:
    """The sub-cycled small-column vibration, rank-0 model on 1 rank against the distributed model
    on 2 ranks (module docstring)."""
    import os
    import tempfile
    from continuum.verification import mpirun
    from hybrid.verification import _report, within
    n_steps = MPI_STEPS["quick" if quick else "full"]
    runs = {}
    with tempfile.TemporaryDirectory() as tmp:
        for kind, ranks in (("rank0", 1), ("distributed", 2)):
            path = os.path.join(tmp, f"{kind}.npz")
            proc = mpirun(ranks, f"from hybrid.subcycling_cases import vibration_energy_to_file as f; "
                                 f"f({path!r}, {kind!r}, {n_steps})", timeout=7200.0)
            if proc.returncode != 0:
                raise RuntimeError(f"mpirun -n {ranks} ({kind}) failed ({proc.returncode}):\n{proc.stderr[-3000:]}")
            with np.load(path) as d:
                runs[kind] = {k: d[k] for k in d.files}
    a, b = runs["rank0"], runs["distributed"]
    scale = float(np.max(a["ledger"][:, 1] + a["ledger"][:, 2]))
    same_shape = a["ledger"].shape == b["ledger"].shape
    diff = np.abs(a["ledger"] - b["ledger"]) / scale if same_shape else np.full((1, 6), np.inf)
    metrics = {"max_energy_deviation": max(float(a["deviation"]), float(b["deviation"])),
               "max_secular_drift": max(float(a["drift"]), float(b["drift"])),
               "total_energy_rel_diff": float(np.max(diff[:, 5])), "kinetic_energy_rel_diff": float(np.max(diff[:, 1])),
               "rank0_energy_max_deviation": float(a["deviation"]), "distributed_energy_max_deviation": float(b["deviation"]),
               "steps": int(a["steps"]), "substeps": [int(a["substeps"]), int(b["substeps"])]}
    params = {"model": "small column, k = 2, substeps auto", "steps": n_steps, "ranks": {"rank0": 1, "distributed": 2}}
    passed = within(metrics, MPI_TOLERANCES) and same_shape and metrics["substeps"][0] == metrics["substeps"][1] > 1
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        for kind, r in runs.items():
            np.savetxt(out / f"energy_{kind}.csv", r["ledger"], delimiter=",",
                       header="t,kinetic,elastic,dissipated,external_work,total", comments="")
    return _report("hybrid-subcycling-mpi", params, metrics, dict(MPI_TOLERANCES), passed, MPI_REASONS)


CASES = {"hybrid-subcycling": hybrid_subcycling, "hybrid-subcycling-mpi": hybrid_subcycling_mpi}


def subcycled_seismogram_to_file(path: str, k: int = 2, steps: int = 300) -> None:
    """Receivers in both domains and the ledger of a sub-cycled small-column vibration, saved on
    rank 0 (the 1 vs 2 rank comparison of tests/test_subcycling.py)."""
    from continuum.verification import ROCK
    model = layered_model(ROCK, k, "small", substeps="auto")
    g = GEOMETRIES["small"]
    width = g["n_columns"] * k
    s = model.solid
    xy = s.node_xy
    shape = np.sin(np.pi * (xy[:, 1] + g["fe_height_d"]) / (2 * (g["fe_height_d"] + g["mca_height_d"])))
    s.set_initial_displacement(1e-4 * np.stack([0.25 * np.sin(2 * np.pi * xy[:, 0] / width) * shape, shape], axis=1))
    model.add_receivers([(0.3 * width, -0.5 * g["fe_height_d"]), (0.5 * width, -1.0), (0.5 * width, 0.5 * g["mca_height_d"])])
    model.run(steps * model.dt, energy_every=10)
    seis = model.seismogram()
    if model.comm.rank == 0:
        np.savez(path, u=seis["u"], v=seis["v"], ledger=model.energy_array(), substeps=model.substeps)
