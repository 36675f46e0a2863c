"""Study files: the schema of a ``python -m hybrid run STUDY.toml`` input, its validation and the
commented defaults printout (README "Study files").

The schema is defined once, as dataclasses whose fields carry ``metadata`` (unit, help text,
allowed values, sign constraint); :func:`validate` checks a parsed TOML table against it and
:func:`defaults_text` prints it. Every keyword of the Python constructors a study uses
(ExplicitSolid, Simulation, CoupledModel, the materials, loads, drives, contact laws and rigid
surfaces) is a key here; ``tests/test_study.py`` compares the two sets of names.

An invalid study raises :class:`StudyError` before anything is built, naming the file, the key
path (``materials.bulk.young``), the value and what is allowed.
"""
from __future__ import annotations

import difflib
import math
import tomllib
import types
import typing
from dataclasses import MISSING, dataclass, field, fields, is_dataclass
from pathlib import Path
from typing import Any, Optional, Union


class StudyError(ValueError):
    """An invalid study file: every problem found, one per line."""


def key(default=MISSING, unit: str = "", help: str = "", choices: tuple = (), sign: str = "",
        factory=None):
    """A schema field: ``sign`` is ``"positive"`` (> 0) or ``"nonnegative"`` (>= 0)."""
    meta = {"unit": unit, "help": help, "choices": tuple(choices), "sign": sign}
    if factory is not None:
        return field(default_factory=factory, metadata=meta)
    return field(default=default, metadata=meta)


# ---------------------------------------------------------------------------- time functions
@dataclass(kw_only=True)
class TimeFunction:
    """f(t): ``constant`` (value), ``ramp`` (0 -> value linearly over ramp after delay, then held),
    ``ricker`` (f0, t0: (1 - 2a) exp(-a), a = (pi f0 (t - t0))^2), ``table`` (piecewise linear
    through (t, values), held beyond the ends)."""

    kind: str = key("constant", help="shape of f(t)", choices=("constant", "ramp", "ricker", "table"))
    value: float = key(1.0, help="constant / ramp end value")
    ramp: float = key(0.0, "s", "ramp duration (0: a step)", sign="nonnegative")
    delay: float = key(0.0, "s", "ramp start", sign="nonnegative")
    f0: float = key(1.0, "Hz", "Ricker peak frequency", sign="positive")
    t0: Optional[float] = key(None, "s", "Ricker delay (default 1.2 / f0)")
    t: list[float] = key(factory=list, unit="s", help="table times, increasing")
    values: list[float] = key(factory=list, help="table values (same length as t)")


# ---------------------------------------------------------------------------- materials
@dataclass(kw_only=True)
class LinearElasticMaterial:
    """continuum.materials.LinearElastic (FE)."""

    kind: str = key("linear_elastic", help="material model", choices=("linear_elastic",))
    E: float = key(MISSING, "Pa", "Young's modulus", sign="positive")
    nu: float = key(MISSING, "", "Poisson ratio, (-1, 0.5)")
    rho: float = key(MISSING, "kg/m^3", "density", sign="positive")


@dataclass(kw_only=True)
class WilkinsMaterial:
    """continuum.materials.WilkinsPlastic (FE, incremental elastic-plastic)."""

    kind: str = key("wilkins_plastic", help="material model", choices=("wilkins_plastic",))
    E: float = key(MISSING, "Pa", "Young's modulus", sign="positive")
    nu: float = key(MISSING, "", "Poisson ratio, (-1, 0.5)")
    rho: float = key(MISSING, "kg/m^3", "density", sign="positive")
    yield_stress: float = key(math.inf, "Pa", "von Mises yield stress", sign="positive")
    hardening: float = key(0.0, "Pa", "linear hardening modulus", sign="nonnegative")


@dataclass(kw_only=True)
class MCAMaterial:
    """discrete.materials.Material (automata)."""

    kind: str = key("mca", help="material model", choices=("mca",))
    name: str = key("material", help="label")
    density: float = key(7800.0, "kg/m^3", "density", sign="positive")
    young: float = key(210e9, "Pa", "Young's modulus", sign="positive")
    poisson: float = key(0.3, "", "3D Poisson ratio, [0, 0.5)", sign="nonnegative")
    response: str = key("elastic", help="response function (docs/METHOD.md fig. 1.6)",
                        choices=("elastic", "elastic-degradation", "elastic-plastic", "plastic-degradation"))
    yield_stress: float = key(math.inf, "Pa", "yield of the stress intensity", sign="positive")
    hardening: float = key(0.0, "Pa", "linear hardening modulus", sign="nonnegative")
    degradation_stress: float = key(math.inf, "Pa", "intensity where the modulus starts to drop", sign="positive")
    degradation_slope: float = key(0.0, "Pa", "slope beyond degradation_stress", sign="nonnegative")
    damping_normal: list[float] = key(factory=lambda: [0.0, 0.0], unit="Pa s/m, Pa s^2/m^2",
                                      help="(eta1, eta2) of the normal pair damping")
    damping_shear: list[float] = key(factory=lambda: [0.0, 0.0], unit="Pa s/m, Pa s^2/m^2",
                                     help="(eta1, eta2) of the shear pair damping")
    friction: float = key(0.0, "", "Coulomb coefficient of unlinked pairs", sign="nonnegative")
    break_criterion: str = key("none", help="bond break criterion",
                               choices=("none", "distance", "normal-stress", "intensity", "drucker-prager"))
    break_threshold: float = key(math.inf, "Pa or 1", "threshold of break_criterion", sign="positive")
    compressive_strength: float = key(math.inf, "Pa", "Drucker-Prager sigma_c", sign="positive")
    adhesion_stress: float = key(0.0, "Pa", "re-linking pair stress (0: off)", sign="nonnegative")


MATERIAL_KINDS = {"linear_elastic": LinearElasticMaterial, "wilkins_plastic": WilkinsMaterial, "mca": MCAMaterial}


# ---------------------------------------------------------------------------- geometry
@dataclass(kw_only=True)
class Geometry:
    """The mesh: a gmsh ``file`` (.geo or .msh, relative to the study file) or a ``builder`` of
    meshes/builders.py with its keyword ``arguments``."""

    file: str = key("", help=".geo or .msh file (relative to the study)")
    builder: str = key("", help="meshes.builders function name instead of a file",
                       choices=("", "rectangle", "blocks", "strip", "half_space", "polygon", "zigzag_block",
                                "structured_half_space"))
    arguments: dict = key(factory=dict, help="builder keyword arguments")
    parameters: dict[str, float] = key(factory=dict, help=".geo numbers set before the file is read "
                                                          "(the file uses DefineConstant[...])")
    refinements: int = key(0, help="uniform splits of every cell after meshing", sign="nonnegative")


@dataclass(kw_only=True)
class Periodicity:
    """continuum.periodic.Periodic: the nodes of ``slave`` follow those of ``master`` at x - offset."""

    master: str = key(MISSING, help="facet group")
    slave: str = key(MISSING, help="facet group")
    offset: list[float] = key(MISSING, "m", "period vector")
    tol: Optional[float] = key(None, "m", "matching tolerance (default 1e-6 h_min)", sign="positive")


@dataclass(kw_only=True)
class FE:
    """continuum.solver.ExplicitSolid over the FE surfaces."""

    surfaces: list[str] = key(factory=list, help="physical surfaces meshed by FE (one material)")
    material: str = key(MISSING, help="name of a [materials] entry (linear_elastic or wilkins_plastic)")
    cfl: float = key(0.9, "", "stable-step fraction, (0, 1]", sign="positive")
    dt: Optional[float] = key(None, "s", "FE step (default [time].dt without MCA; a coupled run takes [time].dt)", sign="positive")
    check_every: int = key(50, "steps", "finite-state check interval", sign="positive")
    large_deformation: bool = key(False, help="updated Lagrangian (wilkins_plastic only)")
    hourglass: Optional[float] = key(None, "", "Q1 hourglass eps_hg (default 0.5)", sign="nonnegative")
    viscosity: Optional[list[float]] = key(None, "", "artificial viscosity (c_quad, c_lin), wilkins only")
    periodic: list[Periodicity] = key(factory=list, help="periodic node pairs")


@dataclass(kw_only=True)
class Profile:
    """A rough surface carving an MCA surface: ``file`` (two columns x [m], h [m]) or a
    self-affine profile generated by keys (discrete.roughness.self_affine_profile, period = the
    surface width). ``side = "top"`` keeps automata below y = base + h(x), ``"bottom"`` above."""

    side: str = key("top", help="which side of the surface the profile cuts", choices=("top", "bottom"))
    file: str = key("", help="two-column text file x h (relative to the study)")
    base: float = key(0.0, "m", "height added to h(x)")
    scale: float = key(1.0, "", "factor on h(x)")
    hurst: float = key(0.8, "", "Hurst exponent of a generated profile", sign="positive")
    rms_slope: float = key(0.1, "", "rms slope of a generated profile", sign="positive")
    short_cutoff: float = key(0.0, "m", "short-wavelength cutoff (0: 4 automaton sizes)", sign="nonnegative")
    seed: int = key(1, help="random seed of a generated profile", sign="nonnegative")
    subtract_min: bool = key(False, help="shift h so that its minimum is 0")


@dataclass(kw_only=True)
class MCASurface:
    """An MCA surface: lattice sites inside the surface's boundary (carved, boundary included:
    the boundary passes through the centres of the surface automata, whose cells are clipped), or
    ``lattice = "random"``: a random dense packing of the surface (automata on its boundary at
    steps of d, Voronoi cells and contact widths; ``origin``, ``angle``, ``periodic_x`` and
    ``profile`` do not apply)."""

    name: str = key(MISSING, help="physical surface")
    material: str = key(MISSING, help="name of an [materials] entry of kind mca")
    size: float = key(MISSING, "m", "automaton size d", sign="positive")
    lattice: str = key("hex", help="packing lattice, or a random dense packing (discrete.packing.random_fill)",
                       choices=("hex", "square", "random"))
    seed: int = key(0, help="random packing: seed (the same seed gives the same packing)", sign="nonnegative")
    origin: Optional[list[float]] = key(None, "m", "a lattice site (default: first node of its first interface)")
    angle: float = key(0.0, "rad", "lattice rotation")
    body: Optional[int] = key(None, help="body id (default: order of the surface)", sign="nonnegative")
    coupled: bool = key(True, help="must share an interface with an FE surface")
    periodic_x: bool = key(False, help="periodic in x with the surface's width (sites at the right edge dropped)")
    profile: Optional[Profile] = key(None, help="rough carving")


@dataclass(kw_only=True)
class MCA:
    """discrete.simulation.Simulation options and the MCA surfaces."""

    surfaces: list[MCASurface] = key(factory=list, help="[[mca.surfaces]] tables")
    cfl: float = key(0.9, "", "stable-step fraction", sign="positive")
    mean_stress: str = key("corrected", help="many-body mean stress", choices=("corrected", "published"))
    mass_damping: float = key(0.0, "1/s", "global -alpha m v damping", sign="nonnegative")
    skin: float = key(0.3, "", "Verlet skin / smallest automaton size, (0, 0.7)", sign="positive")
    bond_tolerance: float = key(0.02, "", "relative distance below which neighbours bond", sign="nonnegative")
    overlap_tolerance: float = key(0.02, "", "relative initial overlap accepted", sign="nonnegative")
    allow_disconnected: bool = key(False, help="accept automata without bonds")
    surface_cells: str = key("clipped", help="surface automata cells", choices=("clipped", "full"))
    dt: Optional[float] = key(None, "s", "Simulation's own step: refused in coupled runs (use time.dt)", sign="positive")


@dataclass(kw_only=True)
class Coupling:
    """hybrid.coupling.CoupledModel."""

    interfaces: list[str] = key(factory=list, help="physical curves between an FE and an MCA surface")
    substeps: Union[int, str] = key(1, "", "MCA steps per FE step, or \"auto\"")
    subcycling: str = key("band", help="sub-cycling scheme", choices=("band", "respa", "interpolation"))
    band_layers: int = key(1, "cells", "transition band thickness", sign="positive")
    band_step_fraction: float = key(0.5, "", "common step / FE stable step with sub-cycling", sign="positive")
    half_interface_pairs: bool = key(True, help="halve pairs along the interface row (full cells only)")
    rotation: bool = key(True, help="couple the automata spins")
    mca_parallel: str = key("rank0", help="where the MCA runs: on rank 0 (hybrid.coupling.CoupledModel) or "
                                          "distributed over the ranks, node-automata on their FE nodes' ranks "
                                          "(hybrid.distributed_coupling.DistributedCoupledModel: sub-cycling "
                                          "only with subcycling = \"band\", no [[rigid]], [[mca_drives]] "
                                          "or automata output)", choices=("rank0", "distributed"))


@dataclass(kw_only=True)
class Time:
    """Duration and step control."""

    duration: float = key(MISSING, "s", "simulated time", sign="positive")
    dt: Optional[float] = key(None, "s", "common step (default: the stable one)", sign="positive")
    rigid_stiffness_step: bool = key(False, help="reduce the step for stiff rigid-surface contacts "
                                                 "(hybrid.contact_cases.cylinder_time_step)")


@dataclass(kw_only=True)
class BoundaryCondition:
    """FE conditions on a facet group: ``fixed`` / ``velocity`` (PrescribedVelocity: component,
    value), ``traction`` (vector x value(t)), ``absorbing`` (Lysmer dashpots), ``spring_drive``
    (continuum.loads.SpringDrive); MCA conditions on a curve (the automata within d/2 of it):
    ``mca_fixed``, ``mca_velocity`` (component, value)."""

    kind: str = key(MISSING, help="condition", choices=("fixed", "velocity", "traction", "absorbing",
                                                         "spring_drive", "mca_fixed", "mca_velocity"))
    group: str = key(MISSING, help="physical curve")
    component: Optional[int] = key(None, "", "0 (x), 1 (y) or unset (both)")
    value: Optional[TimeFunction] = key(None, "m/s or Pa", "time function (velocity / traction factor)")
    vector: list[float] = key(factory=lambda: [0.0, 0.0], unit="Pa", help="traction vector, times value(t)")
    stiffness: float = key(1.0, "N/m", "spring_drive stiffness k", sign="positive")
    velocity: float = key(0.0, "m/s", "spring_drive point speed")
    damping: float = key(0.0, "N s/m", "spring_drive dashpot c", sign="nonnegative")
    start: float = key(0.0, "m", "spring_drive point start")
    delay: float = key(0.0, "s", "spring_drive start time", sign="nonnegative")
    ramp: float = key(0.0, "s", "spring_drive speed ramp", sign="nonnegative")


@dataclass(kw_only=True)
class Source:
    """continuum.loads.PointSource (a mesh node must sit at ``point``)."""

    point: list[float] = key(MISSING, "m", "position")
    direction: list[float] = key(MISSING, "", "force direction")
    amplitude: float = key(MISSING, "N/m", "line-load amplitude")
    wavelet: TimeFunction = key(factory=lambda: TimeFunction(kind="ricker"), help="time function")


@dataclass(kw_only=True)
class RateStateLaw:
    """discrete.friction.RateState."""

    mu0: float = key(0.6, "", "reference friction, (0, 10]", sign="positive")
    a: float = key(0.01, "", "direct-effect coefficient, (0, 1]", sign="positive")
    b: float = key(0.015, "", "evolution coefficient, [0, 1]", sign="nonnegative")
    d_c: float = key(1e-5, "m", "state evolution distance", sign="positive")
    v0: float = key(1e-6, "m/s", "reference slip rate", sign="positive")
    theta0: Optional[float] = key(None, "s", "initial state", sign="positive")


@dataclass(kw_only=True)
class ContactLawTable:
    """discrete.friction.ContactLaw."""

    mu_static: float = key(0.3, "", "static friction", sign="nonnegative")
    mu_kinetic: Optional[float] = key(None, "", "kinetic friction (default mu_static)", sign="nonnegative")
    weakening_velocity: float = key(0.0, "m/s", "velocity weakening scale (0: step law)", sign="nonnegative")
    adhesion_stress: float = key(0.0, "Pa", "micro-welding pair stress (0: off)", sign="nonnegative")
    damping_normal: float = key(0.0, "Pa s/m", "rigid-contact normal damping", sign="nonnegative")
    damping_tangential: float = key(0.0, "Pa s/m", "rigid-contact tangential damping", sign="nonnegative")
    rate_state: Optional[RateStateLaw] = key(None, help="rate-and-state friction instead of Coulomb")


@dataclass(kw_only=True)
class Contact:
    """Contact law between two MCA bodies (discrete.bodies.set_contact_law)."""

    bodies: list[int] = key(MISSING, help="the two body ids")
    law: ContactLawTable = key(factory=ContactLawTable, help="[contacts.law]")


@dataclass(kw_only=True)
class Rigid:
    """discrete.rigid.RigidSurface: a ``circle`` (centre, radius) or a ``line`` (point, normal
    towards the automata); ``vx``, ``vy`` per component (unset: held at 0, or free when ``mass`` is set).
    ``gap`` (if set) moves a circle vertically until its clearance to the automata is ``gap``."""

    shape: str = key("circle", help="shape", choices=("circle", "line"))
    name: str = key("rigid", help="label")
    centre: list[float] = key(factory=lambda: [0.0, 0.0], unit="m", help="circle centre / line point")
    radius: float = key(1.0, "m", "circle radius", sign="positive")
    normal: list[float] = key(factory=lambda: [0.0, 1.0], help="line normal")
    gap: Optional[float] = key(None, "m", "initial clearance (circle placed above the automata)", sign="nonnegative")
    vx: Optional[TimeFunction] = key(None, "m/s", "prescribed x velocity")
    vy: Optional[TimeFunction] = key(None, "m/s", "prescribed y velocity")
    mass: Optional[float] = key(None, "kg/m", "mass of free components", sign="positive")
    overlap_tolerance: float = key(0.02, "", "accepted initial overlap", sign="nonnegative")
    stiffness_scale: float = key(1.0, "", "contact stiffness factor", sign="positive")
    contact_arm: float = key(0.5, "d", "tangential contact point arm, [0, 0.5]", sign="nonnegative")
    law: ContactLawTable = key(factory=lambda: ContactLawTable(mu_static=0.0), help="[rigid.law]")


@dataclass(kw_only=True)
class MCADrive:
    """A drive of automata or of a rigid surface (discrete.drives, THEORY.md C6). Target: exactly
    one of ``body`` (a body id), ``group`` (a physical curve: the automata within d/2 of it, a
    group of that name) or ``surface`` (the name of a [[rigid]] entry). ``kind = "spring"``
    (SpringDrive: a point moving at ``velocity`` (t) along ``direction`` pulls the target's
    mass-weighted mean through a spring ``stiffness`` and a dashpot ``damping``), ``"velocity"``
    (VelocityDrive: prescribed ``vx`` / ``vy`` (t), unset components free) or ``"force"``
    (ForceDrive: ``force`` (fx, fy) times ``value`` (t), or a ``pressure`` (t) on a face of
    ``length`` pushing along ``direction``)."""

    kind: str = key(MISSING, help="drive", choices=("spring", "velocity", "force"))
    name: str = key("", help="label (default: mca_drives[k])")
    body: Optional[int] = key(None, help="target body id", sign="nonnegative")
    group: str = key("", help="target: physical curve (automata within d/2)")
    surface: str = key("", help="target: name of a [[rigid]] entry")
    direction: Optional[list[float]] = key(None, help="spring / force direction (default (1, 0) spring, "
                                                      "(0, -1) force)")
    stiffness: Optional[float] = key(None, "N/m", "spring stiffness k (spring: required)", sign="positive")
    velocity: Optional[TimeFunction] = key(None, "m/s", "spring point speed V(t) (spring: required)")
    damping: float = key(0.0, "N s/m", "spring dashpot c", sign="nonnegative")
    vx: Optional[TimeFunction] = key(None, "m/s", "velocity drive x component (unset: free)")
    vy: Optional[TimeFunction] = key(None, "m/s", "velocity drive y component (unset: free)")
    force: Optional[list[float]] = key(None, "N/m", "force drive vector (fx, fy), times value(t)")
    value: Optional[TimeFunction] = key(None, "", "factor of force (default 1)")
    pressure: Optional[TimeFunction] = key(None, "Pa", "force drive pressure p(t) instead of force")
    length: Optional[float] = key(None, "m", "pressure face length (default: the x period, or the "
                                             "target's extent across direction + d)", sign="positive")


@dataclass(kw_only=True)
class Output:
    """What is written to the output directory and how often (in coupled steps; 0: off)."""

    ledger_every: int = key(10, "steps", "energy ledger row interval -> ledger.csv", sign="nonnegative")
    seismograms: bool = key(True, help="receivers -> seismograms.csv (streamed) + receivers.csv, seismograms.npz")
    fields_every: int = key(0, "steps", "FE fields -> fields.xdmf", sign="nonnegative")
    automata_every: int = key(0, "steps", "automata -> mca.xdmf + mca.h5 (binary, ParaView)", sign="nonnegative")
    rigid_every: int = key(0, "steps", "rigid surface forces -> rigid_<name>.csv", sign="nonnegative")
    drives_every: int = key(0, "steps", "MCA drive reactions -> drive_<name>.csv", sign="nonnegative")
    summary: bool = key(True, help="summary.json")
    flush_every: int = key(100, "steps", "time series (ledger, seismograms, rigid, drives, spring_<group>.csv) "
                           "written out and dropped from memory every this many steps", sign="positive")


@dataclass(kw_only=True)
class Receivers:
    """Receivers anywhere (FE cells or automata), hybrid.coupling.CoupledModel.add_receivers."""

    points: list[list[float]] = key(factory=list, unit="m", help="(x, y) pairs")


@dataclass(kw_only=True)
class Meta:
    """Label, and ``variables``: numbers any value can use through a string expression starting
    with ``=`` (e.g. ``f0 = "=c_s / (per_wavelength * d)"``; + - * / ** and math functions)."""

    name: str = key("study", help="label")
    description: str = key("", help="free text")
    variables: dict[str, float] = key(factory=dict, help="numbers for \"=expression\" values")


@dataclass(kw_only=True)
class Study:
    """A complete study."""

    study: Meta = key(factory=Meta, help="")
    geometry: Geometry = key(factory=Geometry, help="")
    materials: dict[str, Union[LinearElasticMaterial, WilkinsMaterial, MCAMaterial]] = key(
        factory=dict, help="[materials.NAME] with kind = linear_elastic | wilkins_plastic | mca")
    fe: FE = key(factory=lambda: FE(material=""), help="")
    mca: MCA = key(factory=MCA, help="")
    coupling: Coupling = key(factory=Coupling, help="")
    time: Time = key(factory=lambda: Time(duration=0.0), help="")
    bcs: list[BoundaryCondition] = key(factory=list, help="[[bcs]]")
    sources: list[Source] = key(factory=list, help="[[sources]]")
    receivers: Receivers = key(factory=Receivers, help="")
    contacts: list[Contact] = key(factory=list, help="[[contacts]]")
    rigid: list[Rigid] = key(factory=list, help="[[rigid]]")
    mca_drives: list[MCADrive] = key(factory=list, help="[[mca_drives]]")
    output: Output = key(factory=Output, help="")


# ---------------------------------------------------------------------------- validation
class _Errors:
    def __init__(self, source: str):
        self.source, self.items = source, []

    def add(self, path: str, value, allowed: str) -> None:
        self.items.append(f"{self.source}: {path} = {value!r}: {allowed}")


def _type_name(tp) -> str:
    origin = typing.get_origin(tp)
    if origin in (Union, types.UnionType):
        return " or ".join(_type_name(a) for a in typing.get_args(tp) if a is not type(None))
    if origin is list:
        return f"a list of {_type_name(typing.get_args(tp)[0])}"
    if origin is dict or tp is dict:
        return "a table"
    if is_dataclass(tp):
        return "a table"
    return {float: "a number", int: "an integer", str: "a string", bool: "true/false"}.get(tp, str(tp))


def _convert(tp, value, path: str, err: _Errors):
    """``value`` as type ``tp`` (dataclass, list, dict, scalar); errors go to ``err``."""
    origin = typing.get_origin(tp)
    if origin in (Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        material_union = all(a in MATERIAL_KINDS.values() for a in args)
        if material_union:
            if not isinstance(value, dict):
                err.add(path, value, "must be a table with a 'kind'")
                return None
            kind = value.get("kind", MISSING)
            if kind not in MATERIAL_KINDS:
                near = difflib.get_close_matches(str(kind), MATERIAL_KINDS, n=1)
                hint = f" (did you mean {near[0]!r}?)" if near else ""
                err.add(f"{path}.kind", None if kind is MISSING else kind,
                        f"unknown material kind{hint}; allowed: {', '.join(MATERIAL_KINDS)}")
                return None
            return _convert(MATERIAL_KINDS[kind], value, path, err)
        for a in args:
            if _matches(a, value):
                return _convert(a, value, path, err)
        err.add(path, value, f"must be {_type_name(tp)}")
        return None
    if is_dataclass(tp):
        if not isinstance(value, dict):
            err.add(path, value, "must be a table")
            return None
        return _build(tp, value, path, err)
    if origin is list:
        if not isinstance(value, list):
            err.add(path, value, f"must be {_type_name(tp)}")
            return None
        (inner,) = typing.get_args(tp)
        return [_convert(inner, v, f"{path}[{k}]", err) for k, v in enumerate(value)]
    if origin is dict:
        if not isinstance(value, dict):
            err.add(path, value, "must be a table")
            return None
        args = typing.get_args(tp)
        if not args:
            return dict(value)
        return {k: _convert(args[1], v, f"{path}.{k}", err) for k, v in value.items()}
    if _matches(tp, value):
        return float(value) if tp is float else value
    err.add(path, value, f"must be {_type_name(tp)}")
    return None


def _matches(tp, value) -> bool:
    if tp is float:
        return isinstance(value, (int, float)) and not isinstance(value, bool)
    if tp is int:
        return isinstance(value, int) and not isinstance(value, bool)
    if tp in (str, bool):
        return isinstance(value, tp)
    if is_dataclass(tp) or tp is dict or typing.get_origin(tp) is dict:
        return isinstance(value, dict)
    if typing.get_origin(tp) is list:
        return isinstance(value, list)
    return False


def _build(cls, table: dict, path: str, err: _Errors):
    hints = typing.get_type_hints(cls)
    names = [f.name for f in fields(cls)]
    prefix = f"{path}." if path else ""
    kwargs = {}
    for name, value in table.items():
        if name not in names:
            near = difflib.get_close_matches(name, names, n=1, cutoff=0.5)
            hint = f"did you mean {near[0]!r}? " if near else ""
            err.add(f"{prefix}{name}", value, f"unknown key; {hint}valid keys: {', '.join(names)}")
            continue
    for f in fields(cls):
        p = f"{prefix}{f.name}"
        if f.name not in table:
            if f.default is MISSING and f.default_factory is MISSING:
                err.add(p, None, f"required key missing ({_type_name(hints[f.name])}"
                                 f"{', ' + f.metadata['unit'] if f.metadata.get('unit') else ''})")
            continue
        value = _convert(hints[f.name], table[f.name], p, err)
        if value is None:
            continue
        meta = f.metadata
        if meta.get("choices") and value not in meta["choices"]:
            near = difflib.get_close_matches(str(value), [str(c) for c in meta["choices"]], n=1, cutoff=0.4)
            hint = f" (did you mean {near[0]!r}?)" if near else ""
            err.add(p, value, f"not allowed{hint}; allowed: {', '.join(repr(c) for c in meta['choices'])}")
        _check_sign(p, value, meta.get("sign", ""), meta.get("unit", ""), err)
        kwargs[f.name] = value
    missing = [f.name for f in fields(cls) if f.name not in kwargs and f.default is MISSING
               and f.default_factory is MISSING]
    if missing:
        return None
    return cls(**kwargs)


def _check_sign(path: str, value, sign: str, unit: str, err: _Errors) -> None:
    if not sign or isinstance(value, (bool, str)) or not isinstance(value, (int, float)):
        return
    unit = f" {unit}" if unit else ""
    if isinstance(value, float) and math.isnan(value):
        err.add(path, value, "must be a number, not nan")
    elif sign == "positive" and not value > 0:
        err.add(path, value, f"must be > 0{unit}")
    elif sign == "nonnegative" and not value >= 0:
        err.add(path, value, f"must be >= 0{unit}")


def _cross_checks(study: Study, err: _Errors) -> None:
    """Consistency the types cannot express: names that must refer to [materials] entries, the
    kinds they must have, a geometry source, substeps."""
    g = study.geometry
    if bool(g.file) == bool(g.builder):
        err.add("geometry.file", g.file, "give exactly one of geometry.file and geometry.builder")
    if g.file and not g.file.endswith((".geo", ".msh")):
        err.add("geometry.file", g.file, "must be a .geo or .msh file")
    fe_kinds, mca_kinds = ("linear_elastic", "wilkins_plastic"), ("mca",)
    if study.fe.surfaces or study.fe.material:
        m = study.materials.get(study.fe.material)
        if m is None:
            err.add("fe.material", study.fe.material,
                    f"not a [materials] entry; defined: {', '.join(study.materials) or 'none'}")
        elif m.kind not in fe_kinds:
            err.add("fe.material", study.fe.material, f"is of kind {m.kind!r}; FE needs one of {fe_kinds}")
    for k, s in enumerate(study.mca.surfaces):
        if s.lattice == "random":
            for name in ("origin", "profile"):
                if getattr(s, name) is not None:
                    value = getattr(s, name)
                    err.add(f"mca.surfaces[{k}].{name}", _fmt(value) if is_dataclass(value) else value,
                            "not used by a random packing (lattice = \"random\")")
            if s.periodic_x:
                err.add(f"mca.surfaces[{k}].periodic_x", True, "a random packing is not periodic")
            if s.angle != 0.0:
                err.add(f"mca.surfaces[{k}].angle", s.angle, "not used by a random packing (lattice = \"random\")")
        m = study.materials.get(s.material)
        if m is None:
            err.add(f"mca.surfaces[{k}].material", s.material,
                    f"not a [materials] entry; defined: {', '.join(study.materials) or 'none'}")
        elif m.kind not in mca_kinds:
            err.add(f"mca.surfaces[{k}].material", s.material, f"is of kind {m.kind!r}; automata need kind 'mca'")
    s = study.coupling.substeps
    if isinstance(s, str) and s != "auto" or isinstance(s, int) and s < 1:
        err.add("coupling.substeps", s, "must be an integer >= 1 or \"auto\"")
    if study.mca.dt is not None:
        err.add("mca.dt", study.mca.dt, "not used by a coupled run: set the common step time.dt")
    if study.coupling.mca_parallel == "distributed":
        why = 'not supported with coupling.mca_parallel = "distributed"'
        if s != 1 and study.coupling.subcycling != "band":
            err.add("coupling.subcycling", study.coupling.subcycling,
                    f'must be "band" with substeps = {s!r} ({why}: the legacy sub-cycling schemes)')
        if study.rigid:
            err.add("rigid[0].name", study.rigid[0].name, f"rigid surfaces are {why}")
        if study.mca_drives:
            err.add("mca_drives[0].kind", study.mca_drives[0].kind, f"MCA drives are {why}")
        if study.output.automata_every:
            err.add("output.automata_every", study.output.automata_every, f"must be 0 (automata output is {why})")
        if study.coupling.half_interface_pairs and study.mca.surface_cells == "full":
            err.add("mca.surface_cells", "full", f'must be "clipped" with half_interface_pairs ({why})')
    for k, bc in enumerate(study.bcs):
        if bc.component not in (None, 0, 1):
            err.add(f"bcs[{k}].component", bc.component, "must be 0 (x), 1 (y) or unset (both)")
        if bc.kind == "spring_drive" and bc.component is None:
            err.add(f"bcs[{k}].component", None, "a spring_drive needs component 0 (x) or 1 (y)")
    for k, c in enumerate(study.contacts):
        if len(c.bodies) != 2:
            err.add(f"contacts[{k}].bodies", c.bodies, "must be two body ids")
    rigid_names = [r.name for r in study.rigid]
    for k, dr in enumerate(study.mca_drives):
        p = f"mca_drives[{k}]"
        targets = [t for t, given in (("body", dr.body is not None), ("group", bool(dr.group)),
                                      ("surface", bool(dr.surface))) if given]
        if len(targets) != 1:
            err.add(f"{p}.{targets[1] if len(targets) > 1 else 'body'}", None if not targets else targets,
                    "give exactly one target: body, group (a physical curve) or surface (a [[rigid]] name)")
        if dr.surface and dr.surface not in rigid_names:
            err.add(f"{p}.surface", dr.surface, f"not a [[rigid]] name; defined: {', '.join(rigid_names) or 'none'}")
        if dr.surface and dr.kind == "velocity":
            err.add(f"{p}.surface", dr.surface, "a velocity drive acts on automata (body or group); "
                                                 "prescribe a rigid surface's velocity with its vx, vy")
        if not study.mca.surfaces:
            err.add(f"{p}.kind", dr.kind, "MCA drives need [[mca.surfaces]]")
        if dr.direction is not None and (len(dr.direction) != 2 or not any(dr.direction)):
            err.add(f"{p}.direction", dr.direction, "must be a non-zero (x, y) pair")
        if dr.kind == "spring":
            for name in ("stiffness", "velocity"):
                if getattr(dr, name) is None:
                    err.add(f"{p}.{name}", None, "a spring drive needs stiffness and velocity")
        elif dr.kind == "velocity":
            if dr.vx is None and dr.vy is None:
                err.add(f"{p}.vx", None, "a velocity drive needs vx or vy (or both)")
        elif (dr.force is None) == (dr.pressure is None):
            err.add(f"{p}.force", dr.force, "a force drive needs exactly one of force and pressure")
        elif dr.force is not None and len(dr.force) != 2:
            err.add(f"{p}.force", dr.force, "must be an (fx, fy) pair")
        unused = {"spring": ("vx", "vy", "force", "value", "pressure", "length"),
                  "velocity": ("stiffness", "velocity", "force", "value", "pressure", "length", "direction"),
                  "force": ("stiffness", "velocity", "vx", "vy")}[dr.kind]
        for name in unused:
            if getattr(dr, name) is not None:
                value = getattr(dr, name)
                err.add(f"{p}.{name}", _fmt(value) if is_dataclass(value) else value, f"not used by a {dr.kind} drive")
    for k, p in enumerate(study.receivers.points):
        if p is not None and len(p) != 2:
            err.add(f"receivers.points[{k}]", p, "must be an (x, y) pair")
    for k, src in enumerate(study.sources):
        for name in ("point", "direction"):
            if len(getattr(src, name)) != 2:
                err.add(f"sources[{k}].{name}", getattr(src, name), "must be an (x, y) pair")
    for path, tf in _time_functions(study):
        if tf.kind == "table" and (len(tf.t) != len(tf.values) or len(tf.t) < 1
                                   or any(b <= a for a, b in zip(tf.t, tf.t[1:]))):
            err.add(f"{path}.t", tf.t, "a table needs increasing times and as many values")


def _time_functions(study: Study):
    for k, bc in enumerate(study.bcs):
        if bc.value is not None:
            yield f"bcs[{k}].value", bc.value
    for k, src in enumerate(study.sources):
        yield f"sources[{k}].wavelet", src.wavelet
    for k, r in enumerate(study.rigid):
        for c in ("vx", "vy"):
            if getattr(r, c) is not None:
                yield f"rigid[{k}].{c}", getattr(r, c)
    for k, dr in enumerate(study.mca_drives):
        for c in ("velocity", "vx", "vy", "value", "pressure"):
            if getattr(dr, c) is not None:
                yield f"mca_drives[{k}].{c}", getattr(dr, c)


_FUNCS = {n: getattr(math, n) for n in ("sqrt", "ceil", "floor", "sin", "cos", "tan", "exp", "log", "pi", "inf")}
_FUNCS.update(min=min, max=max, round=round, abs=abs, int=int, float=float)


def _eval(expr: str, names: dict):
    """Arithmetic expression over ``names`` and a few math functions (no attributes, no strings)."""
    import ast
    import operator as op
    ops = {ast.Add: op.add, ast.Sub: op.sub, ast.Mult: op.mul, ast.Div: op.truediv, ast.Pow: op.pow,
           ast.FloorDiv: op.floordiv, ast.Mod: op.mod, ast.USub: op.neg, ast.UAdd: op.pos}

    def ev(node):
        if isinstance(node, ast.Expression):
            return ev(node.body)
        if isinstance(node, ast.Constant) and isinstance(node.value, (int, float)):
            return node.value
        if isinstance(node, ast.Name):
            if node.id not in names:
                raise ValueError(f"unknown name {node.id!r}; defined: {', '.join(sorted(names))}")
            return names[node.id]
        if isinstance(node, ast.BinOp) and type(node.op) in ops:
            return ops[type(node.op)](ev(node.left), ev(node.right))
        if isinstance(node, ast.UnaryOp) and type(node.op) in ops:
            return ops[type(node.op)](ev(node.operand))
        if isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and callable(names.get(node.func.id)):
            return names[node.func.id](*[ev(a) for a in node.args])
        raise ValueError(f"unsupported expression element {type(node).__name__}")

    return ev(ast.parse(expr, mode="eval"))


def _substitute(data, names: dict, path: str, err: _Errors):
    """Replace every ``"=expr"`` string by its value."""
    if isinstance(data, dict):
        return {k: _substitute(v, names, f"{path}.{k}" if path else k, err) for k, v in data.items()}
    if isinstance(data, list):
        return [_substitute(v, names, f"{path}[{i}]", err) for i, v in enumerate(data)]
    if isinstance(data, str) and data.startswith("="):
        try:
            return _eval(data[1:], names)
        except (ValueError, SyntaxError, TypeError, ZeroDivisionError) as exc:
            err.add(path, data, f"bad expression: {exc}")
            return data
    return data


def variables(data: dict, err: _Errors) -> dict:
    """[study.variables], evaluated in order (later ones may use earlier ones)."""
    names = dict(_FUNCS)
    raw = data.get("study", {}).get("variables", {}) if isinstance(data.get("study"), dict) else {}
    if not isinstance(raw, dict):
        return names
    for k, v in raw.items():
        v = _substitute(v, names, f"study.variables.{k}", err)
        if isinstance(v, (int, float)) and not isinstance(v, bool):
            names[k] = v
        else:
            err.add(f"study.variables.{k}", v, "must be a number or an \"=expression\"")
    return names


def validate(data: dict, source: str = "<study>") -> Study:
    """A :class:`Study` from a parsed TOML table (``"=expr"`` values evaluated over
    [study.variables] first); :class:`StudyError` listing every problem."""
    err = _Errors(source)
    names = variables(data, err)
    data = _substitute(data, names, "", err)
    if isinstance(data.get("study"), dict) and "variables" in data["study"]:
        data["study"]["variables"] = {k: names[k] for k in data["study"]["variables"] if k in names}
    study = _build(Study, data, "", err)
    if study is not None and not err.items:
        _cross_checks(study, err)
    if err.items:
        raise StudyError("invalid study:\n  " + "\n  ".join(err.items))
    return study


def set_path(data: dict, dotted: str, value) -> None:
    """``data["a"]["b"] = value`` for ``dotted = "a.b"`` (overrides of a loaded study)."""
    parts = dotted.split(".")
    node = data
    for p in parts[:-1]:
        node = node.setdefault(p, {})
    node[parts[-1]] = value


def load(path: str | Path, overrides: dict | None = None) -> tuple[Study, Path]:
    """Read and validate a study file; ``overrides`` maps dotted key paths to values (applied
    before validation). Returns the study and the file's directory (relative paths start there)."""
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise StudyError(f"{path}: no such study file") from None
    except tomllib.TOMLDecodeError as exc:
        raise StudyError(f"{path}: not valid TOML: {exc}") from None
    for dotted, value in (overrides or {}).items():
        set_path(data, dotted, value)
    return validate(data, str(path)), path.resolve().parent


# ---------------------------------------------------------------------------- defaults
def _fmt(value) -> str:
    if value is None or value is MISSING:
        return ""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        if math.isinf(value):
            return "inf" if value > 0 else "-inf"
        return repr(value)
    if isinstance(value, str):
        return '"' + value + '"'
    if isinstance(value, list):
        return "[" + ", ".join(_fmt(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{" + ", ".join(f"{k} = {_fmt(v)}" for k, v in value.items()) + "}"
    if is_dataclass(value):
        return "{" + ", ".join(f"{f.name} = {_fmt(getattr(value, f.name))}" for f in fields(value)
                               if getattr(value, f.name) not in (None, [], {})) + "}"
    return str(value)


def _comment(f, tp) -> str:
    meta = f.metadata
    parts = [meta.get("help", "")]
    if meta.get("unit"):
        parts.append(f"[{meta['unit']}]")
    if meta.get("choices"):
        parts.append("one of " + " | ".join(_fmt(c) if c != "" else '""' for c in meta["choices"]))
    else:
        parts.append(_type_name(tp))
    if meta.get("sign") == "positive":
        parts.append("> 0")
    elif meta.get("sign") == "nonnegative":
        parts.append(">= 0")
    return "  # " + "; ".join(p for p in parts if p)


def _section(cls, header: str, lines: list[str], array: bool = False) -> None:
    doc = " ".join((cls.__doc__ or "").split())
    lines.append("")
    if doc:
        import textwrap
        lines.extend("# " + row for row in textwrap.wrap(doc, 96))
    lines.append(f"[[{header}]]" if array else f"[{header}]")
    hints = typing.get_type_hints(cls)
    sub = []
    for f in fields(cls):
        tp = hints[f.name]
        inner = [a for a in typing.get_args(tp) if a is not type(None)] or [tp]
        base = inner[0]
        if typing.get_origin(tp) is list and is_dataclass(typing.get_args(tp)[0]):
            sub.append((typing.get_args(tp)[0], f"{header}.{f.name}", True))
            continue
        if is_dataclass(base) and base is not TimeFunction:
            sub.append((base, f"{header}.{f.name}", False))
            continue
        if f.default is not MISSING:
            default = f.default
        elif f.default_factory is not MISSING:
            default = f.default_factory()
        else:
            default = MISSING
        comment = _comment(f, tp)
        if default is MISSING:
            lines.append(f"# {f.name} = <required>{comment}")
        elif default is None:
            lines.append(f"# {f.name} = <unset>{comment}")
        else:
            lines.append(f"{f.name} = {_fmt(default)}{comment}")
    for c, h, arr in sub:
        _section(c, h, lines, arr)


def defaults_text() -> str:
    """The complete commented study: every key with its default, unit and allowed values
    (``python -m hybrid run --print-defaults``); required keys without a default are comments."""
    lines = ["# hybrid-mca study file (TOML). Every key with its default; required keys are commented.",
             "# Lengths m, times s, stresses Pa, forces per unit thickness N/m. Run: python -m hybrid run FILE",
             "# Time functions (value, wavelet, vx, vy) are tables:",
             *("#   " + row for row in __import__("textwrap").wrap(" ".join((TimeFunction.__doc__ or "").split()), 94))]
    for f in fields(TimeFunction):
        shown = ("[]" if f.default is MISSING else "<unset>" if f.default is None else _fmt(f.default))
        lines.append(f"#   {f.name} = {shown}{_comment(f, typing.get_type_hints(TimeFunction)[f.name])[1:]}")
    hints = typing.get_type_hints(Study)
    for f in fields(Study):
        if f.name == "materials":
            for name, cls in MATERIAL_KINDS.items():
                _section(cls, f"materials.{name.replace('_', '-')}-example", lines)
            continue
        tp = hints[f.name]
        if typing.get_origin(tp) is list:
            _section(typing.get_args(tp)[0], f.name, lines, array=True)
        else:
            _section(tp, f.name, lines)
    return "\n".join(lines) + "\n"
