"""Build the model of a validated study (hybrid.study) and run it: ``python -m hybrid run``.

Geometry (meshes.gmsh_file or a meshes.builders function) -> FE solid (continuum.solver) on the FE
surfaces, automata carved in the MCA surfaces (discrete.packing.carve) -> CoupledModel glued on the
interfaces (hybrid.coupling), or the FE solid alone without MCA surfaces. Every check of the
geometry (roles of the groups, commensurate mesh steps) runs before any time step.
"""
from __future__ import annotations

import json
import math
import tempfile
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np
from mpi4py import MPI

from hybrid.study import MCAMaterial, Study, StudyError, TimeFunction, WilkinsMaterial


def time_function(tf: TimeFunction) -> Callable[[float], float]:
    """f(t) of a :class:`hybrid.study.TimeFunction` table."""
    if tf.kind == "constant":
        value = float(tf.value)
        return lambda t: value
    if tf.kind == "ramp":
        value, ramp, delay = float(tf.value), float(tf.ramp), float(tf.delay)
        return lambda t: 0.0 if t < delay else value * (min(1.0, (t - delay) / ramp) if ramp > 0 else 1.0)
    if tf.kind == "ricker":
        from continuum.loads import Ricker
        return Ricker(tf.f0, tf.t0)
    ts, vs = np.asarray(tf.t, float), np.asarray(tf.values, float)
    return lambda t: float(np.interp(t, ts, vs))


def fe_material(m):
    from continuum.materials import LinearElastic, WilkinsPlastic
    if isinstance(m, WilkinsMaterial):
        return WilkinsPlastic(E=m.E, nu=m.nu, rho=m.rho, yield_stress=m.yield_stress, hardening=m.hardening)
    return LinearElastic(E=m.E, nu=m.nu, rho=m.rho)


def mca_material(m: MCAMaterial):
    from discrete.materials import Material
    kw = {k: v for k, v in asdict(m).items() if k != "kind"}
    kw["damping_normal"], kw["damping_shear"] = tuple(kw["damping_normal"]), tuple(kw["damping_shear"])
    return Material(**kw)


def contact_law(t):
    from discrete.friction import ContactLaw, RateState
    kw = {k: getattr(t, k) for k in ("mu_static", "mu_kinetic", "weakening_velocity", "adhesion_stress",
                                     "damping_normal", "damping_tangential")}
    if t.rate_state is not None:
        kw["rate_state"] = RateState(**{k: v for k, v in asdict(t.rate_state).items() if v is not None})
    return ContactLaw(**kw)


def _required_groups(study: Study) -> dict[str, int]:
    req = {s: 2 for s in study.fe.surfaces}
    req.update({s.name: 2 for s in study.mca.surfaces})
    req.update({c: 1 for c in study.coupling.interfaces})
    req.update({bc.group: 1 for bc in study.bcs})
    req.update({dr.group: 1 for dr in study.mca_drives if dr.group})
    for p in study.fe.periodic:
        req.update({p.master: 1, p.slave: 1})
    return req


def _profile_mask(prof, d: float, loops, base_dir: Path, periodic: bool):
    """keep(x, y) of a rough profile: below (side top) or above (side bottom) base + scale h(x);
    a profile file is interpolated linearly, periodically (period: the surface width) on a periodic
    surface, else held beyond its ends."""
    pts = np.concatenate(loops)
    x0, x1 = float(pts[:, 0].min()), float(pts[:, 0].max())
    if prof.file:
        data = np.loadtxt(base_dir / prof.file, ndmin=2)
        if data.shape[1] < 2:
            raise StudyError(f"{base_dir / prof.file}: a profile needs two columns x h")
        xs, hs = data[:, 0], data[:, 1]

        def height(x):
            return np.interp(x, xs, hs, period=(x1 - x0)) if periodic else np.interp(x, xs, hs)
    else:
        from discrete.roughness import self_affine_profile
        p = self_affine_profile(x1 - x0, prof.hurst, prof.short_cutoff or 4.0 * d, rms_slope=prof.rms_slope,
                                seed=prof.seed)

        def height(x):
            return p.height(np.asarray(x) - x0)
    shift = float(np.min(height(np.linspace(x0, x1, 4096)))) if prof.subtract_min else 0.0

    def keep(x, y):
        h = prof.base + prof.scale * (height(x) - shift)
        return y <= h + 1e-9 * d if prof.side == "top" else y >= h - 1e-9 * d
    return keep


@dataclass
class Built:
    """The model of a study and what the run loop needs."""

    model: object
    solid: object
    sim: object | None
    geometry: object
    rigid: list = field(default_factory=list)
    drives: list = field(default_factory=list)
    info: dict = field(default_factory=dict)


def packing_of(study: Study, geo, base_dir: Path, interface_of: dict):
    """The carved packing of all MCA surfaces (body per surface), and the list of their materials."""
    from dataclasses import replace
    from discrete.packing import carve, concatenate, random_fill
    names = list(dict.fromkeys(s.material for s in study.mca.surfaces))
    packs, bodies = [], []
    for k, s in enumerate(study.mca.surfaces):
        loops = geo.loops[s.name]
        origin = s.origin
        if origin is None:
            mine = [c for c, (_, m) in interface_of.items() if m == s.name]
            origin = geo.curves[mine[0]][0, 0] if mine else loops[0][0]
        keep = _profile_mask(s.profile, s.size, loops, base_dir, s.periodic_x) if s.profile is not None else None
        try:
            if s.lattice == "random":
                mine = [c for c, (_, m) in interface_of.items() if m == s.name]
                nodes = np.concatenate([geo.curves[c].reshape(-1, 2) for c in mine]) if mine else None
                packs.append(random_fill(loops, s.size, s.seed, names.index(s.material), anchors=nodes))
            else:
                packs.append(carve(loops, s.size, s.lattice, tuple(origin), s.angle, names.index(s.material),
                                   s.periodic_x, keep))
        except ValueError as exc:
            raise StudyError(f"mca.surfaces[{k}] ({s.name!r}): {exc}") from None
        bodies.append(k if s.body is None else s.body)
    try:
        packing = concatenate(*(replace(p, body=np.full(len(p), b, np.int32)) for p, b in zip(packs, bodies)))
    except ValueError as exc:
        raise StudyError(f"mca.surfaces: {exc}") from None
    return packing, [mca_material(study.materials[n]) for n in names]


def _geometry(study: Study, base_dir: Path, comm):
    from meshes import gmsh_file
    g = study.geometry
    if g.builder:
        if study.mca.surfaces:
            raise StudyError("geometry.builder gives an FE mesh only; MCA surfaces need a geometry.file")
        import meshes.builders as builders
        try:
            tm = getattr(builders, g.builder)(**g.arguments, comm=comm)
        except TypeError as exc:
            raise StudyError(f"geometry.arguments for builder {g.builder!r}: {exc}") from None
        missing = [n for n in _required_groups(study) if n not in tm.groups]
        if missing:
            raise StudyError(f"physical group(s) named in the study but missing from builder {g.builder!r}: "
                             f"{missing}; present: {sorted(tm.groups)}")
        return gmsh_file.GmshGeometry(tm, dict(tm.groups), cell=tm.mesh.topology.cell_name())
    return gmsh_file.read(base_dir / g.file, study.fe.surfaces, _required_groups(study), g.parameters,
                          g.refinements, comm)


def build(study: Study, base_dir: Path, comm: MPI.Comm = MPI.COMM_WORLD) -> Built:
    """The model of ``study`` (geometry checks first: group roles, commensurate interface steps)."""
    from continuum.loads import Absorbing, PointSource, PrescribedVelocity, SpringDrive, Traction
    from continuum.materials import ArtificialViscosity
    from continuum.periodic import Periodic
    from continuum.solver import ExplicitSolid
    from meshes import gmsh_file

    geo = _geometry(study, base_dir, comm)
    mca_names = [s.name for s in study.mca.surfaces]
    if not study.fe.surfaces:
        raise StudyError("fe.surfaces is empty: a study needs at least one FE surface")
    interface_of = {}
    if mca_names or study.coupling.interfaces:
        interface_of = gmsh_file.check_roles(geo, study.fe.surfaces, mca_names, study.coupling.interfaces,
                                             [s.name for s in study.mca.surfaces if s.coupled])
        size_of = {s.name: s.size for s in study.mca.surfaces}
        for c, (_, m) in interface_of.items():
            gmsh_file.check_commensurate(geo, c, size_of[m])
    fe_groups, mca_bcs = [], []
    for k, bc in enumerate(study.bcs):
        value = time_function(bc.value) if bc.value is not None else (lambda t: 0.0)
        if bc.kind.startswith("mca_"):
            mca_bcs.append(bc)
        elif bc.kind == "fixed":
            fe_groups.append(PrescribedVelocity(bc.group, bc.component, 0.0))
        elif bc.kind == "velocity":
            fe_groups.append(PrescribedVelocity(bc.group, bc.component, value))
        elif bc.kind == "traction":
            vec = np.asarray(bc.vector, float)
            fe_groups.append(Traction(bc.group, lambda t, f=value, v=vec: tuple(v * f(t))))
        elif bc.kind == "absorbing":
            fe_groups.append(Absorbing(bc.group))
        elif bc.kind == "spring_drive":
            fe_groups.append(SpringDrive(bc.group, bc.component, bc.stiffness, bc.velocity, damping=bc.damping,
                                         start=bc.start, delay=bc.delay, ramp=bc.ramp))
    sources = [PointSource(tuple(s.point), tuple(s.direction), s.amplitude, time_function(s.wavelet))
               for s in study.sources]
    fe = study.fe
    fe_dt = fe.dt if fe.dt is not None or mca_names else study.time.dt
    solid = ExplicitSolid(geo.tm, fe_material(study.materials[fe.material]), bcs=fe_groups, sources=sources,
                          viscosity=ArtificialViscosity(*fe.viscosity) if fe.viscosity else None, dt=fe_dt,
                          cfl=fe.cfl, check_every=fe.check_every, large_deformation=fe.large_deformation,
                          hourglass=fe.hourglass,
                          periodic=[Periodic(p.master, p.slave, tuple(p.offset), p.tol) for p in fe.periodic] or None)
    info = {"fe_cells": comm.allreduce(solid.n_owned_cells, MPI.SUM), "cell": geo.cell,
            "interfaces": {c: list(v) for c, v in interface_of.items()}}
    if not mca_names:
        if study.receivers.points:
            solid.add_receivers(np.asarray(study.receivers.points, float))
        return Built(solid, solid, None, geo, [], [], info)
    from hybrid.coupling import CoupledModel
    from hybrid.distributed_coupling import DistributedCoupledModel
    packing, materials = packing_of(study, geo, base_dir, interface_of)
    m = study.mca
    mca_options = {"cfl": m.cfl, "mean_stress": m.mean_stress, "mass_damping": m.mass_damping, "skin": m.skin,
                   "bond_tolerance": m.bond_tolerance, "overlap_tolerance": m.overlap_tolerance,
                   "allow_disconnected": m.allow_disconnected, "surface_cells": m.surface_cells}
    dt = study.time.dt
    if dt is None and study.time.rigid_stiffness_step and study.rigid:
        dt = rigid_time_step(packing, materials, max(r.stiffness_scale for r in study.rigid), m.cfl, mca_options)
    c = study.coupling
    distributed = c.mca_parallel == "distributed"
    model = (DistributedCoupledModel if distributed else CoupledModel)(
        solid, packing, materials, list(c.interfaces), dt=dt, substeps=c.substeps, subcycling=c.subcycling,
        band_layers=c.band_layers, band_step_fraction=c.band_step_fraction,
        half_interface_pairs=c.half_interface_pairs, rotation=c.rotation, mca_options=mca_options)
    sim = model.mca
    rigid, drives = [], []
    if sim is not None:
        from discrete.bodies import set_contact_law
        for ct in study.contacts:
            if distributed:
                sim.set_contact_law(contact_law(ct.law), tuple(ct.bodies))
            else:
                set_contact_law(sim, contact_law(ct.law), tuple(ct.bodies))
        for bc in mca_bcs:
            d = float(np.min(packing.sizes))
            idx = np.flatnonzero(gmsh_file.near_curve(packing.centres, geo.curves[bc.group], 0.5 * d + 1e-9 * d))
            if not len(idx):
                raise StudyError(f"bcs: no automaton within d/2 of curve {bc.group!r}")
            if bc.kind == "mca_fixed":
                sim.fix(idx)
            else:
                f = time_function(bc.value) if bc.value is not None else (lambda t: 0.0)
                comps = (0, 1) if bc.component is None else (bc.component,)
                sim.prescribe_velocity(idx, vx=f if 0 in comps else None, vy=f if 1 in comps else None)
        for r in study.rigid:
            rigid.append(_rigid(r, sim))
        for k, dr in enumerate(study.mca_drives):
            drives.append(_mca_drive(dr, k, sim, geo, packing, {r.name: s for r, s in zip(study.rigid, rigid)}))
    info.update(automata=len(packing), bodies=sorted(set(int(b) for b in packing.body)))
    if study.receivers.points:
        model.add_receivers(np.asarray(study.receivers.points, float))
    return Built(model, solid, sim, geo, rigid, drives, info)


def drive_reaction(drive) -> tuple[float, float]:
    """The force (N/m) a drive of discrete.drives applies to its target, as an (x, y) vector."""
    r = drive.reaction
    if np.ndim(r) == 0:
        return tuple(float(r) * drive.direction)
    return float(r[0]), float(r[1])


def _mca_drive(dr, k: int, sim, geo, packing, surfaces: dict):
    """A discrete.drives object of an [[mca_drives]] entry, added to ``sim``."""
    from discrete import drives as D
    from discrete.bodies import define_group
    from meshes import gmsh_file
    name = dr.name or f"mca_drives[{k}]"
    target = {}
    if dr.body is not None:
        target["body"] = dr.body
    elif dr.group:
        d = float(np.min(packing.sizes))
        idx = np.flatnonzero(gmsh_file.near_curve(sim.aut.x, geo.curves[dr.group], 0.5 * d + 1e-9 * d))
        if not len(idx):
            raise StudyError(f"mca_drives[{k}].group = {dr.group!r}: no automaton within d/2 of the curve")
        define_group(sim, dr.group, idx)
        target["group"] = dr.group
    else:
        target["surface"] = surfaces[dr.surface]
    fn = lambda tf: time_function(tf) if tf is not None else None
    try:
        if dr.kind == "spring":
            drive = D.SpringDrive(dr.stiffness, fn(dr.velocity), tuple(dr.direction or (1.0, 0.0)), dr.damping,
                                  name=name, **target)
        elif dr.kind == "velocity":
            drive = D.VelocityDrive(fn(dr.vx), fn(dr.vy), name=name, **target)
        elif dr.force is not None:
            f = fn(dr.value) or (lambda t: 1.0)
            fx, fy = (float(c) for c in dr.force)
            drive = D.ForceDrive(force=(lambda t: fx * f(t), lambda t: fy * f(t)),
                                 direction=tuple(dr.direction or (0.0, -1.0)), length=dr.length, name=name, **target)
        else:
            drive = D.ForceDrive(pressure=fn(dr.pressure), direction=tuple(dr.direction or (0.0, -1.0)),
                                 length=dr.length, name=name, **target)
        sim.add_interaction(drive)
    except ValueError as exc:
        raise StudyError(f"mca_drives[{k}] ({name!r}): {exc}") from None
    return drive


def rigid_time_step(packing, materials, stiffness_scale: float, cfl: float, mca_options: dict) -> float:
    """cfl x the stable step of the packing with the rigid-contact stiffness stiffness_scale x
    (2 M + 12 G) of its stiffest material added to every automaton (hybrid/contact_cases.py)."""
    from discrete.simulation import Simulation
    sim = Simulation(packing, materials, **mca_options)
    sim.extra_wall_stiffness = stiffness_scale * max(2.0 * m.p_wave_modulus + 12.0 * m.shear_modulus
                                                     for m in materials)
    return cfl * sim.stable_time_step()


def _rigid(r, sim):
    from discrete.rigid import RigidSurface
    vel = tuple(time_function(v) if v is not None else (None if r.mass is not None else 0.0) for v in (r.vx, r.vy))
    kw = dict(velocity=vel, mass=r.mass, name=r.name, overlap_tolerance=r.overlap_tolerance,
              stiffness_scale=r.stiffness_scale, contact_arm=r.contact_arm)
    law = contact_law(r.law)
    if r.shape == "line":
        surf = RigidSurface.line(tuple(r.centre), tuple(r.normal), law, **kw)
    else:
        cx, cy = r.centre
        if r.gap is not None:
            a = sim.aut
            near = np.abs(a.x[:, 0] - cx) < r.radius
            if not near.any():
                raise StudyError(f"rigid {r.name!r}: no automaton below the circle at x = {cx:g}")
            top = a.x[near, 1] + 0.5 * a.size[near]
            cy = float(np.max(top + np.sqrt(np.maximum(r.radius ** 2 - (a.x[near, 0] - cx) ** 2, 0.0)))) + r.gap
        surf = RigidSurface.circle((cx, cy), r.radius, law, **kw)
    sim.add_interaction(surf)
    return surf


RIGID_COLUMNS = ("t", "F_x", "F_y", "u_x", "u_y")
DRIVE_COLUMNS = ("t", "R_x", "R_y", "extension")


def _stacked(series: dict | None, columns) -> np.ndarray | None:
    return None if series is None else np.column_stack([series[c] for c in columns]).reshape(-1, len(columns))


def run(study: Study, base_dir: Path, out: Path | None = None, *, checkpoint_every: int = 0,
        restart: str | Path | None = None, comm: MPI.Comm = MPI.COMM_WORLD, progress: bool = False) -> dict:
    """Build and run the study; write its outputs into ``out``. The time series are streamed
    (hybrid/streams.py: written and dropped from memory every ``output.flush_every`` steps, into a
    temporary directory when ``out`` is None) and read back for the result: {"built", "steps", "dt",
    "seismogram" (receivers and ``output.seismograms``), "ledger", "rigid" (rows t, F_x, F_y, u_x,
    u_y per surface), "drives" (rows t, R_x, R_y, spring extension per [[mca_drives]] entry),
    "wall"}, on every rank."""
    if checkpoint_every < 0:
        raise StudyError(f"--checkpoint-every = {checkpoint_every} must be >= 0")
    from hybrid import checkpoint
    ck = checkpoint if (checkpoint_every or restart) else None
    wall0 = time.perf_counter()
    built = build(study, base_dir, comm)
    model, solid, sim = built.model, built.solid, built.sim
    o = study.output
    root = comm.rank == 0
    if out is not None and root:
        Path(out).mkdir(parents=True, exist_ok=True)
        if checkpoint_every:
            (Path(out) / "checkpoints").mkdir(exist_ok=True)
    comm.Barrier()
    step0, extra = 0, None
    if restart is not None:
        extra = ck.read_checkpoint(model, Path(restart))
        step0 = int(extra["step"])
    n_total = int(math.ceil(study.time.duration / model.dt - 1e-9))
    fields = automata = streams = None
    if out is not None and o.fields_every:
        from continuum.output import FieldWriter
        fields = FieldWriter(solid, Path(out) / "fields.xdmf")
    if out is not None and o.automata_every and sim is not None:
        from discrete.output import XDMFSeries
        automata = XDMFSeries(Path(out), "mca")
    ledger_columns = ("t", "kinetic", "elastic", "dissipated", "external_work", "total") if sim is not None \
        else solid.ledger.columns
    from hybrid.streams import RunStreams, file_stem
    rigid_names = [f"rigid_{file_stem(r.name)}.csv" for r in built.rigid] if o.rigid_every else []
    drive_names = [f"drive_{file_stem(dr.name)}.csv" for dr in built.drives] if o.drives_every else []
    scratch = tempfile.TemporaryDirectory(prefix="hybrid-series-") if out is None and root else None
    series_dir = Path(out) if out is not None else (Path(scratch.name) if root else Path("."))
    streams = RunStreams(series_dir, model, ledger_columns=ledger_columns if o.ledger_every else None,
                         seismograms=o.seismograms and bool(study.receivers.points),
                         flush_every=o.flush_every, restore=extra, comm=comm)
    for name in rigid_names:
        streams.add(name, RIGID_COLUMNS)
    for name in drive_names:
        streams.add(name, DRIVE_COLUMNS)
    t_loop = time.perf_counter()
    for n in range(step0, n_total):
        model.step(record_energy=bool(o.ledger_every) and n % o.ledger_every == 0)
        done = n + 1
        if fields is not None and done % o.fields_every == 0:
            fields.write(model.t)
        if automata is not None and done % o.automata_every == 0:
            automata.write(sim)
        if o.rigid_every and done % o.rigid_every == 0:
            for k, r in enumerate(built.rigid):
                row = (model.t, *r.contact_force, *r.displacement)
                streams.write(rigid_names[k], row)
        if o.drives_every and done % o.drives_every == 0:
            for k, dr in enumerate(built.drives):
                row = (model.t, *drive_reaction(dr), getattr(dr, "extension", 0.0))
                streams.write(drive_names[k], row)
        streams.step_done()
        if ck is not None and checkpoint_every and done % checkpoint_every == 0 and out is not None:
            ck.write_checkpoint(model, Path(out) / "checkpoints" / f"step_{done:08d}.h5",
                                {"step": done, "t": float(model.t), **streams.snapshot()})
    loop_time = time.perf_counter() - t_loop
    if fields is not None:
        fields.close()
    res = {"built": built, "steps": n_total - step0, "dt": model.dt, "t": model.t,
           "ledger_columns": ledger_columns}
    streams.close()
    res["rigid"] = comm.bcast([_stacked(streams.series(name), RIGID_COLUMNS) for name in rigid_names]
                              if root else None, root=0)
    res["drives"] = comm.bcast([_stacked(streams.series(name), DRIVE_COLUMNS) for name in drive_names]
                               if root else None, root=0)
    if study.receivers.points and o.seismograms:
        res["seismogram"] = comm.bcast(streams.seismogram(), root=0)
    res["ledger"] = comm.bcast(_stacked(streams.series("ledger.csv"), ledger_columns) if o.ledger_every and root
                               else np.zeros((0, len(ledger_columns))), root=0)
    if scratch is not None:
        scratch.cleanup()
    mca_mass = None
    if sim is not None:
        masses = sim.gather(("mass",)) if hasattr(sim, "gather") else {"mass": sim.aut.mass}
        mca_mass = float(np.sum(masses["mass"])) if masses is not None else None
    res["wall"] = time.perf_counter() - wall0
    if out is not None and root:
        out = Path(out)
        if o.summary:
            summary = {"study": study.study.name, "steps": res["steps"], "dt": model.dt, "t_end": model.t,
                       "loop_seconds": loop_time, "wall_seconds": res["wall"], "ranks": comm.size, **built.info}
            if sim is not None:
                summary["mca_mass"] = mca_mass
            (out / "summary.json").write_text(json.dumps(summary, indent=2, default=float) + "\n")
    return res
