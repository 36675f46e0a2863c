"""Hertz line contact of two elastic bodies, each an MCA layer on its own FE part, in one coupled
model with two interfaces (discrete/THEORY.md C1; hybrid/coupling.py).

Plane strain, two elastically similar bodies (the flat one of radius R2 = infinity):

    1/E* = (1 - nu1^2)/E1 + (1 - nu2^2)/E2 = 2 (1 - nu^2)/E,   1/R = 1/R1 + 1/R2 = 1/R1,
    a = sqrt(4 P R / (pi E*)),   p(x) = p0 sqrt(1 - x^2 / a^2),   p0 = 2 P / (pi a).

Model, bottom to top: FE block [0, W] x [-H_fe, 0] (P1, h = d), glued (k = 1) to a periodic
hexagonal MCA layer (body 0, flat top row at y = H_mca); the counterbody (body 1): an MCA layer
whose bottom row follows the profile y = y_0 + g(x), nested in the hexagonal lattice of body 0
(its automata above the gaps of the row below, so that the contact pairs are the lattice's +-60
degree neighbours), glued by its flat top row to a second FE block. The profile is the parabola
g = s^2 / (2 R) of the distance s from the axis up to s_1 = ``parabolic_a`` a and its tangent
beyond (the gap outside the contact never closes, C9); lattice rows r = 0 .. n-1 of body 1 sit at
y_0 + r sqrt(3)/2 d + g(x) (1 - r / (n - 1)): the lattice is bent, not cut, its bonds keep their
initial lengths (stress free; ``bond_tolerance`` and ``overlap_tolerance`` of the MCA cover the
largest bond distortion, a few per cent far from the contact). One FE
mesh with two disconnected parts (meshes/builders.py ``blocks``): bottom fixed, rollers
u_x = 0 on the sides of both parts (the symmetry planes of the periodic MCA), and the top of the
upper part moved down at a constant speed until the contact force reaches P, then held.
Contact forces are the inter-body pair forces (contact_output.py C7); the pressure of a surface
automaton of body 0 is the vertical force of its contact pairs divided by d.
"""
from __future__ import annotations

import math

import numpy as np

from continuum.loads import Fixed, PrescribedVelocity
from continuum.materials import LinearElastic
from continuum.solver import ExplicitSolid
from discrete.bodies import combine, set_contact_law
from discrete.contact_verification import D, STEEL
from discrete.friction import ContactLaw
from discrete.packing import Packing, lattice_points
from hybrid.coupling import CoupledModel
from meshes.builders import blocks

ROW = 0.5 * math.sqrt(3.0)


def profile_height(x: np.ndarray, centre_x: float, radius: float, period: float, parabolic_to: float) -> np.ndarray:
    """g(s) = s^2 / (2 R) for s <= s_1, s_1^2 / (2 R) + (s_1 / R)(s - s_1) beyond; s the periodic
    distance from the axis."""
    s = np.abs(np.mod(x - centre_x + 0.5 * period, period) - 0.5 * period)
    s1 = parabolic_to
    return np.where(s <= s1, s ** 2 / (2.0 * radius), s1 ** 2 / (2.0 * radius) + s1 / radius * (s - s1))


def bent_layer(d: float, width: float, n_rows: int, y0: float, centre_x: float, radius: float,
               parabolic_to: float) -> np.ndarray:
    """Centres of a hexagonal layer of ``n_rows`` rows (n_rows - 1 odd), row 0 offset by d/2, its
    bottom row on y0 + g(x) and its top row flat (module docstring)."""
    if n_rows < 2 or (n_rows - 1) % 2 == 0:
        raise ValueError(f"bent_layer: n_rows - 1 must be odd (top row on the FE nodes), got n_rows = {n_rows}")
    n_x = int(round(width / d))
    pts = []
    for r in range(n_rows):
        x = (0.5 * d if r % 2 == 0 else 0.0) + d * np.arange(n_x)
        g = profile_height(x, centre_x, radius, width, parabolic_to)
        pts.append(np.column_stack([x, y0 + r * ROW * d + g * (1.0 - r / (n_rows - 1))]))
    return np.concatenate(pts)


def max_bond_distortion(points: np.ndarray, d: float, period: float) -> float:
    """Largest |r / d - 1| over the nearest-neighbour bonds (r < 1.3 d) of a point set."""
    from scipy.spatial import cKDTree
    box = [period, 1e9 * d] if period > 0 else None
    q = points - np.array([0.0, points[:, 1].min()]) if box else points
    tree = cKDTree(np.mod(q, box) if box else q, boxsize=box)
    pairs = tree.query_pairs(1.3 * d, output_type="ndarray")
    r = tree.data[pairs[:, 1]] - tree.data[pairs[:, 0]]
    if box:
        r[:, 0] -= period * np.round(r[:, 0] / period)
    return float(np.max(np.abs(np.hypot(r[:, 0], r[:, 1]) / d - 1.0)))


def two_body_model(a_d: float, width_a: float, mca_a: float, fe_a: float, fe_material: LinearElastic,
                   radius_a: float = 50.0,
                   parabolic_a: float = 1.6, gap_d: float = 0.01, d: float = D,
                   approach_speed=None, **options) -> tuple[CoupledModel, dict]:
    """The two-body model of the module docstring sized in units of the target half-width
    a = a_d d (width, MCA thickness of each body, FE thickness of each part, cylinder radius);
    ``approach_speed()`` gives the downward speed of the upper FE top (m/s) at any time.
    Returns the model and its geometry."""
    a = a_d * d
    radius = radius_a * a
    n_x = 2 * int(math.ceil(0.5 * width_a * a / d))
    width = n_x * d
    centre_x = 0.5 * width
    n_low = int(math.ceil((mca_a * a - 0.5 * d) / (ROW * d))) + 1
    n_low += (n_low - 1) % 2
    low_h = (n_low - 1) * ROW * d
    n_up = n_low + 1
    fe_h = d * math.ceil(fe_a * a / d)
    lower = lattice_points("hex", d, 0.0, width - 0.5 * d, 0.0, low_h + 1e-9 * d)
    y0 = low_h + ROW * d + gap_d * d
    upper = bent_layer(d, width, n_up, y0, centre_x, radius, parabolic_a * a)
    y_top = y0 + (n_up - 1) * ROW * d
    distortion = max_bond_distortion(upper, d, width)
    options.setdefault("mca_options", {})
    for name in ("bond_tolerance", "overlap_tolerance"):
        options["mca_options"].setdefault(name, max(0.02, 1.5 * distortion))
    speed = approach_speed or (lambda: 0.0)
    mesh = blocks([(0.0, -fe_h, width, 0.0, {"top": "interface_lower"}),
                   (0.0, y_top, width, y_top + fe_h, {"bottom": "interface_upper"})], d, structured=True)
    solid = ExplicitSolid(mesh, fe_material, bcs=[
        Fixed("bottom"), Fixed("left", 0), Fixed("right", 0),
        PrescribedVelocity("top", 1, lambda t: -speed())])
    packing = combine(Packing(lower, d, 0, "hex", period_x=width), Packing(upper, d, 0, "hex", period_x=width))
    model = CoupledModel(solid, packing, [STEEL], ["interface_lower", "interface_upper"], **options)
    if model.mca is not None:
        set_contact_law(model.mca, ContactLaw(0.0), (0, 1))
    geom = {"width": width, "fe_height_each": fe_h, "lower_mca_rows": n_low, "upper_mca_rows": n_up,
            "lower_mca_thickness": low_h + 0.5 * d, "upper_mca_thickness": (n_up - 1) * ROW * d + 0.5 * d,
            "centre_x": centre_x, "radius": radius, "parabolic_to": parabolic_a * a, "initial_gap": gap_d * d,
            "depth": y_top + fe_h + fe_h, "d": d, "max_bond_distortion": distortion,
            "bond_tolerance": options["mca_options"]["bond_tolerance"]}
    return model, geom


def contact_state(sim, body: int = 0) -> dict:
    """Inter-body pairs in compression: contact points (k, 2), force on ``body`` (k, 2) and its
    automaton (k,) per pair (contact_output.py C7)."""
    p, aut = sim.pairs, sim.aut
    bi, bj = aut.body[p.pi], aut.body[p.pj]
    k = np.flatnonzero((bi != bj) & (p.h < p.hp))
    f_on_i = p.S[k, None] * np.column_stack([p.sig[k] * p.nx[k] - p.tau[k] * p.ny[k],
                                             p.sig[k] * p.ny[k] + p.tau[k] * p.nx[k]])
    mine = bi[k] == body
    force = np.where(mine[:, None], f_on_i, -f_on_i)
    owner = np.where(mine, p.pi[k], p.pj[k])
    point = aut.x[p.pi[k]] + p.qi[k, None] * np.column_stack([p.nx[k], p.ny[k]])
    return {"pairs": k, "point": point, "force": force, "automaton": owner}


def two_body_hertz_profile(model: CoupledModel, geom: dict, load: float, speed: dict, e_star: float,
                           load_time: float, relax_time: float, ramp_time: float) -> dict:
    """Press the upper part down (speed ramped up over ``ramp_time``, then constant) until the
    contact force on body 0 reaches ``load`` (N/m), ramp the speed down to zero over ``ramp_time``
    (the load goes on rising by a few per cent), hold for ``relax_time``; returns the
    :func:`discrete.contact_verification.hertz_profile` result keys: ``x``, ``p``, ``tau`` (pressure and
    shear traction of the surface automata of body 0 against their offset from the axis), ``load``, ``a_first_touch`` /
    ``load_first_touch`` (for each surface automaton of body 0, the offset of its first closing
    contact point and the force then), ``a_count`` (half the span of the closed contact points plus
    d/4, half their spacing)."""
    sim = model.mca
    radius, centre, d = geom["radius"], geom["centre_x"], geom["d"]
    a_guess = math.sqrt(4.0 * load * radius / (math.pi * e_star))
    approach = geom["initial_gap"] + 2.0 * load / (math.pi * e_star) * math.log(2.0 * geom["depth"] / a_guess)
    v0 = approach / load_time
    n = len(sim.aut)
    first_x, first_load = np.full(n, -1.0), np.zeros(n)
    n_max = int(4.0 * load_time / model.dt)
    steps, N, t0, t_stop = 0, 0.0, model.t, None
    while steps < n_max:
        t = model.t - t0
        speed["v"] = v0 * (min(1.0, t / ramp_time) if t_stop is None else max(0.0, 1.0 - (t - t_stop) / ramp_time))
        model.step()
        steps += 1
        c = contact_state(sim)
        N = -float(c["force"][:, 1].sum())
        new = first_x[c["automaton"]] < 0.0
        first_x[c["automaton"][new]] = np.abs(c["point"][new, 0] - centre)
        first_load[c["automaton"][new]] = N
        if t_stop is None and N >= load:
            t_stop = t
        if t_stop is not None and speed["v"] == 0.0:
            break
    speed["v"] = 0.0
    for _ in range(int(relax_time / model.dt)):
        model.step()
    c = contact_state(sim)
    top = np.flatnonzero((sim.aut.body == 0) & (sim.packing.centres[:, 1] > geom["lower_mca_thickness"] - d))
    f = np.zeros((len(sim.aut), 2))
    np.add.at(f, c["automaton"], c["force"])
    x_rel = sim.aut.x[top, 0] - centre
    p = -f[top, 1] / d
    touched = first_x >= 0.0
    span = c["point"][:, 0]
    return {"x": x_rel, "p": p, "tau": f[top, 0] / d, "load": -float(c["force"][:, 1].sum()),
            "a_first_touch": first_x[touched],
            "load_first_touch": first_load[touched],
            "a_count": float(0.5 * (np.ptp(span) + 0.5 * d)) if len(span) else 0.0,
            "loading_steps": steps, "contact": c}


ELASTIC_SIZES = {"quick": {"a_d": 18.0, "width_a": 10.0, "mca_a": 3.3, "fe_a": 2.0, "load_transits": 12.0,
                           "relax_transits": 3.0, "ramp_transits": 1.0},
                 "full": {"a_d": 22.0, "width_a": 10.0, "mca_a": 3.3, "fe_a": 3.0, "load_transits": 20.0,
                          "relax_transits": 5.0, "ramp_transits": 1.5}}
"""Target half-width ``a_d`` (automata: the first-touch edge of MCA-MCA contact lies ~0.7 d outside
Hertz's, so 5% needs a >= ~16 d), width, MCA and FE thickness of each body (in a: the MCA 3.3 a so
that it stays >= 3 a after the load overshoot of the stop ramp, ~8%), loading and
hold times and the speed ramps at start and stop (in transit times 2 H / c_p of the whole stack)."""


def two_body_hertz_run(fe_material: LinearElastic, size: str = "quick", **overrides) -> dict:
    """Press the two-body model (R = 50 a, P from the target a with E* = E'/2) and measure the
    profile (:func:`two_body_hertz_profile`); then the ledger over one transit (residual kinetic
    energy)."""
    cfg = {**ELASTIC_SIZES[size], **overrides}
    e_star = 0.5 * STEEL.plane_strain_modulus
    speed = {"v": 0.0}
    model, geom = two_body_model(cfg["a_d"], cfg["width_a"], cfg["mca_a"], cfg["fe_a"], fe_material,
                                 approach_speed=lambda: speed["v"])
    if model.mca is None:
        raise RuntimeError("the two-body Hertz case runs on one rank (the MCA lives on rank 0)")
    a_target = cfg["a_d"] * geom["d"]
    load = math.pi * a_target ** 2 * e_star / (4.0 * geom["radius"])
    transit = 2.0 * geom["depth"] / STEEL.c_p
    res = two_body_hertz_profile(model, geom, load, speed, e_star, cfg["load_transits"] * transit,
                                 cfg["relax_transits"] * transit, cfg["ramp_transits"] * transit)
    every = 5
    n_rec = max(int(transit / model.dt), every)
    model.run(model.t + n_rec * model.dt, energy_every=every)
    e = model.energy_array()
    return {**res, "model": model, "geometry": geom, "config": cfg, "radius": geom["radius"], "e_star": e_star,
            "target_load": load, "transit": transit, "ledger": e,
            "kinetic_fraction_max": float(np.max(e[:, 1] / e[:, 2]))}
