"""Bodies, contact law, rigid surfaces, drives and interface outputs of the MCA engine; bad input."""
import dataclasses
import math

import numpy as np
import pytest

from discrete import packing as P
from discrete.bodies import combine, define_group, set_contact_law
from discrete.contact_output import InterfaceMonitor
from discrete.drives import ForceDrive, SpringDrive, VelocityDrive
from discrete.friction import ContactLaw, stick_slip
from discrete.materials import Material
from discrete.rigid import RigidSurface, surface_distance
from discrete.simulation import Simulation

D = 1e-3
MAT = Material(young=200e9, poisson=0.25)


def _two_blocks(gap=0.0, width=12):
    low = P.box(width * D, 5 * D, D, periodic_x=True)
    up = P.box(width * D, 5 * D, D, periodic_x=True)
    up = up.shifted(0.0, low.centres[:, 1].max() - up.centres[:, 1].min() + D + gap)
    return combine(low, up)


def _layer(width=16, rows=6):
    return P.box(width * D, rows * 0.5 * math.sqrt(3) * D + D, D, periodic_x=True)


def test_bodies_link_inside_and_start_unlinked_between():
    pk = _two_blocks()
    assert set(np.unique(pk.body)) == {0, 1}
    sim = Simulation(pk, [MAT])
    p, b = sim.pairs, sim.aut.body
    between = b[p.pi] != b[p.pj]
    assert between.any() and np.all(p.linked[between] == 0)
    touching = np.hypot(*(sim.aut.x[p.pj] - sim.aut.x[p.pi]).T) < 1.01 * D
    assert np.all(p.linked[~between & touching] == 1)
    with pytest.raises(ValueError, match="disconnected"):
        Simulation(P.concatenate(P.box(0.005, 0.005, D), P.box(0.005, 0.005, D).shifted(0.02, 0.0)), [MAT])


def test_overlapping_bodies_refused_with_automata_and_overlap():
    pk = _two_blocks(gap=-0.1 * D)
    with pytest.raises(ValueError, match=r"bodies 0 and 1 overlap.*automata \d+ \(body 0\) and \d+ \(body 1\) "
                                         r"overlap by 0.0001 m"):
        Simulation(pk, [MAT])


def test_contact_law_validation():
    with pytest.raises(ValueError, match="mu_static = 0.2 is below the kinetic friction mu_kinetic = 0.3"):
        ContactLaw(mu_static=0.2, mu_kinetic=0.3)
    with pytest.raises(ValueError, match="'mu_kinetic' = -0.1 must be a finite number >= 0"):
        ContactLaw(mu_static=0.2, mu_kinetic=-0.1)
    with pytest.raises(ValueError, match="'weakening_velocity'"):
        ContactLaw(0.3, 0.2, weakening_velocity=-1.0)
    law = ContactLaw(0.5, 0.3, weakening_velocity=0.1)
    assert math.isclose(float(law.kinetic(0.0)), 0.5) and float(law.kinetic(10.0)) < 0.30001


def test_stick_slip_return_mapping():
    kt, fn = 2.0, 1.0
    u, s, e = stick_slip(0.0, 0.2, kt, fn, 0.5, 0.3, 0.0, 1.0, 0)
    assert (u, s, e) == (0.2, 0, 0.0)                      # stick below mu_s
    u, s, e = stick_slip(0.2, 0.3, kt, fn, 0.5, 0.3, 0.0, 1.0, 0)
    assert math.isclose(u, 0.15) and s == 1                # breaks loose at mu_s, slides at mu_k
    assert math.isclose(e, 0.5 * kt * (0.2 + 0.15) * (0.3 - 0.15))  # mean spring force x slip (C3)
    u2, s2, e2 = stick_slip(u, u + 0.01, kt, fn, 0.5, 0.3, 0.0, 1.0, s)
    assert math.isclose(u2, 0.15) and s2 == 1              # keeps sliding at mu_k
    assert math.isclose(e2, 0.3 * fn * 0.01)               # steady slip: mu_k F_n times the slip
    u3, s3, e3 = stick_slip(u2, u2 - 0.01, kt, fn, 0.5, 0.3, 0.0, -1.0, s2)
    assert math.isclose(u3, 0.14) and s3 == 0 and e3 == 0.0  # reversal: sticks again


def test_interface_law_and_adhesion_between_bodies():
    sim = Simulation(_two_blocks(), [MAT])
    set_contact_law(sim, ContactLaw(0.6, 0.4, adhesion_stress=1e6))
    p, b = sim.pairs, sim.aut.body
    between = b[p.pi] != b[p.pj]
    assert np.all(p.mus[between] == 0.6) and np.all(p.mu[between] == 0.4) and np.all(p.mus[~between] == 0.0)
    y = sim.aut.x[:, 1]
    sim.fix(np.flatnonzero(y < y.min() + 0.25 * D))
    top = np.flatnonzero(y > y.max() - 0.25 * D)
    sim.add_interaction(ForceDrive(pressure=lambda t: 50e6 * min(1.0, t / 2e-6), automata=top))
    sim.run(200)
    assert np.any(sim.pairs.linked[sim.aut.body[sim.pairs.pi] != sim.aut.body[sim.pairs.pj]] == 1)
    with pytest.raises(ValueError, match=r"body 5 does not exist; the bodies are \[0, 1\]"):
        set_contact_law(sim, ContactLaw(0.3), bodies=(0, 5))


def test_drive_targets_and_spring_validation():
    sim = Simulation(_two_blocks(), [MAT])
    with pytest.raises(ValueError, match=r"spring stiffness k = 0.0 must be > 0"):
        SpringDrive(0.0, 1.0, body=1)
    with pytest.raises(ValueError, match=r"k = -5.0 must be > 0"):
        SpringDrive(-5.0, 1.0, body=1)
    with pytest.raises(ValueError, match=r"body 3 does not exist; the bodies are \[0, 1\]"):
        sim.add_interaction(SpringDrive(1e8, 1.0, body=3))
    define_group(sim, "top", sim.select(lambda x, y: y > y.max() - 0.25 * D))
    with pytest.raises(ValueError, match=r"group 'bottom' does not exist; the groups are \['top'\]"):
        sim.add_interaction(ForceDrive(force=(0.0, -1.0), group="bottom"))
    with pytest.raises(ValueError, match="exactly one of body, group, automata"):
        sim.add_interaction(VelocityDrive(vx=1.0, body=0, group="top"))


def test_rigid_surface_inside_packing_refused():
    sim = Simulation(_layer(), [MAT])
    ytop = sim.aut.x[:, 1].max()
    with pytest.raises(ValueError, match=r"rigid surface 'line' starts inside the packing: \d+ automata .* "
                                         r"deepest automaton \d+ \(body 0\) by 0.0003 m"):
        sim.add_interaction(RigidSurface.line((0.0, ytop + 0.2 * D), (0.0, -1.0), ContactLaw(0.3)))
    with pytest.raises(ValueError, match="starts inside the packing"):
        sim.add_interaction(RigidSurface.circle((4 * D, ytop + 2 * D), 2 * D, ContactLaw(0.3)))


def test_surface_distance_shapes():
    geom = np.array([0.0, 0.0, 1.0, 0.0, 0.0])
    d, nx, ny = surface_distance(1, np.array([0.0, 0.0, 1.0]), 0.0, 0.0, 0.0, 3.0, 0.0)
    assert math.isclose(d, 2.0) and (nx, ny) == (0.0, 1.0)
    punch = RigidSurface.polyline([(-1.0, 2.0), (-1.0, 0.0), (1.0, 0.0), (1.0, 2.0)], ContactLaw(0.3))
    for p, dist, n in (((0.0, -0.5), 0.5, (0.0, -1.0)), ((0.0, 0.5), -0.5, (0.0, -1.0)),
                       ((2.0, 1.0), 1.0, (1.0, 0.0)), ((-1.0 - 0.3, -0.4), 0.5, (-0.6, -0.8))):
        d, nx, ny = surface_distance(punch.kind, punch.geom, 0.0, 0.0, p[0], p[1], 0.0)
        assert math.isclose(d, dist, abs_tol=1e-12) and np.allclose((nx, ny), n), (p, d, nx, ny)
    assert geom is not None


def _pressed_layer(law, surface_kind="line", width=16, rows=8, pressure=20e6, radius=20 * D):
    law = dataclasses.replace(law, damping_normal=1e7)
    sim = Simulation(_layer(width, rows), [MAT], mass_damping=2e5)
    y = sim.aut.x[:, 1]
    sim.fix(np.flatnonzero(y < y.min() + 0.25 * D))
    top = y.max() + 0.5 * D
    if surface_kind == "line":
        s = RigidSurface.line((0.0, top), (0.0, -1.0), law, mass=0.05)
    else:
        s = RigidSurface.circle((width * D / 2, top + radius), radius, law, mass=0.05)
    sim.add_interaction(s)
    sim.add_interaction(ForceDrive(force=(0.0, lambda t: -pressure * width * D * min(1.0, t / 3e-5)), surface=s))
    return sim, s


def test_rigid_line_reaction_equals_applied_force_and_monitor_outputs(tmp_path):
    sim, s = _pressed_layer(ContactLaw(0.3))
    mon = InterfaceMonitor(sim, 0, s, normal=(0.0, -1.0))
    for _ in range(12):
        sim.run(100)
        mon.record()
    normal = 20e6 * 16 * D
    assert math.isclose(s.contact_force[1], normal, rel_tol=0.01)
    row = mon.current()
    assert math.isclose(row["N"], normal, rel_tol=0.01)
    assert row["contacts"] == 16 and row["spots"] == 1 and math.isclose(row["A_r"], 16 * D)
    snap = mon.snapshot()
    assert np.allclose(snap["sigma_n"], 20e6, rtol=0.02)
    mon.save_csv(tmp_path / "i.csv")
    mon.save_npz(tmp_path / "i.npz")
    mon.save_snapshot(tmp_path / "s.npz")
    assert len(np.load(tmp_path / "i.npz")["N"]) == 12
    assert (tmp_path / "i.csv").read_text().splitlines()[0].startswith("time,N,F_t,mu")


def test_partial_slip_under_a_cylinder_and_energy_balance():
    """A rigid cylinder pressed on a layer and pulled tangentially by a spring: the contact
    edges slip while the centre sticks (partial slip); energy ledger balanced."""
    sim, s = _pressed_layer(ContactLaw(0.3, 0.3), surface_kind="circle", width=30, rows=10, pressure=5e8,
                            radius=100 * D)
    sim.run(1500)
    sp = sim.add_interaction(SpringDrive(1e11, 0.6, surface=s))
    mon = InterfaceMonitor(sim, 0, s, normal=(0.0, -1.0), drive=sp)
    fractions = []
    for _ in range(40):
        sim.run(20)
        fractions.append(mon.record()["slip_fraction"])
    partial = [f for f in fractions if 0.0 < f < 1.0]
    assert partial, (fractions, mon.series()["contacts"])
    e = sim.energy()
    assert e["dissipated"]["friction"] > 0.0
    assert abs(e["total"]) < 0.01 * e["external_work"]


def test_spring_and_velocity_drive_reactions():
    sim = Simulation(_layer(), [MAT])
    y = sim.aut.x[:, 1]
    bottom = np.flatnonzero(y < y.min() + 0.25 * D)
    vd = sim.add_interaction(VelocityDrive(vx=0.0, vy=0.0, automata=bottom))
    sp = sim.add_interaction(SpringDrive(1e7, 2.0, body=0))
    sim.run(300)
    assert math.isclose(sp.reaction, sp.stiffness * sp.extension, rel_tol=0.02)
    assert sp.reaction > 0.0
    assert math.isclose(vd.reaction[0], -sp.reaction, rel_tol=0.5)
    e = sim.energy()
    assert abs(e["total"]) < 1e-3 * e["external_work"]


def test_velocity_weakening_limit():
    kt, fn, mus, muk, vw = 1.0, 1.0, 0.5, 0.3, 0.2
    for v in (0.05, 0.2, 1.0):
        u, s, _ = stick_slip(0.0, 1.0, kt, fn, mus, muk, vw, v, 1)
        assert s == 1 and math.isclose(u, muk + (mus - muk) * math.exp(-v / vw))


def test_two_body_sliding_energy_ledger_balanced():
    """Body 1 pressed on body 0 and pulled by a spring drive: inter-body friction with a
    velocity-weakening law; the ledger closes."""
    mat = Material(young=200e9, poisson=0.25, damping_normal=(0.1 * 7800 * 5500, 0.0),
                   damping_shear=(0.1 * 7800 * 3200, 0.0))
    sim = Simulation(_two_blocks(width=16), [mat])
    set_contact_law(sim, ContactLaw(0.4, 0.3, weakening_velocity=0.5))
    b, y = sim.aut.body, sim.aut.x[:, 1]
    sim.fix(np.flatnonzero((b == 0) & (y < y.min() + 0.25 * D)))
    define_group(sim, "top", np.flatnonzero((b == 1) & (y > y.max() - 0.25 * D)))
    sim.add_interaction(ForceDrive(pressure=lambda t: 20e6 * min(1.0, t / 2e-5), group="top"))
    sim.run(800)
    spring = sim.add_interaction(SpringDrive(2e9, 2.0, damping=5e4, group="top"))
    mon = InterfaceMonitor(sim, 0, 1, drive=spring)
    for _ in range(40):
        sim.run(100)
        mon.record()
    ser = mon.series()
    late = ser["time"] > ser["time"][20]
    assert ser["slip_fraction"][-1] == 1.0 and math.isclose(ser["N"][late].mean(), 20e6 * 16 * D, rel_tol=0.1)
    assert np.all(np.abs(ser["F_t"][late]) <= 0.4 * ser["N"][late] * 1.05 + 1e-9) and spring.reaction != 0.0
    e = sim.energy()
    assert e["dissipated"]["friction"] > 0.0 and abs(e["total"]) < 1e-3 * e["external_work"]


def test_escaped_automaton_is_named_by_the_contact_search():
    """An automaton flung far from the packing stops the contact search with its index and position
    instead of allocating a huge cell grid."""
    import pytest
    from discrete.contacts import ContactSearchError, candidate_pairs
    x = np.column_stack([np.arange(50, dtype=float) * 1e-3, np.zeros(50)])
    x[17] = (0.01, 1e6)
    with pytest.raises(ContactSearchError, match=r"automaton 17 at \(0.01, 1e\+06\)"):
        candidate_pairs(x, np.full(50, 1e-3), 3e-4)


def test_rigid_contact_dashpot_work_booked_with_the_leapfrog_kinetic_energy():
    """A block pressed and pushed sideways onto a fixed rigid line through a damped, sticking
    contact (normal and tangential dashpots) vibrates and is damped: after the loading transient
    the ledger balance changes by less than 1e-5 of the damping work when the contact dashpot
    work is booked half with v^(n-1/2) and half with v^(n+1/2) (THEORY.md T15); booking it all
    with v^(n-1/2) overstates it by 0.9% here."""
    sim = Simulation(_layer(12, 5), [MAT])
    y = sim.aut.x[:, 1]
    law = ContactLaw(0.3, damping_normal=4e7, damping_tangential=1e7)
    surface = sim.add_interaction(RigidSurface.line((0.0, float(y.min()) - 0.5 * D), (0.0, 1.0), law))
    top = np.flatnonzero(y > y.max() - 0.25 * D)
    sim.apply_force(top, fx=2e6 * 12 * D, fy=-20e6 * 12 * D)
    sim.aut.v[:] = 1e-3 * np.random.default_rng(3).standard_normal(sim.aut.v.shape)
    sim.run(200)
    e0 = sim.energy()
    sim.run(600)
    e = sim.energy()
    damping = e["dissipated"]["damping"] - e0["dissipated"]["damping"]
    assert np.all(surface.in_contact()) and not np.any(surface.slip)
    assert damping > 0.3 * e["dissipated"]["damping"] and e["kinetic"] > 0.5 * e0["kinetic"]
    assert abs(e["total"] - e0["total"]) < 1e-5 * damping
