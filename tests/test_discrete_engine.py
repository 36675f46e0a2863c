"""MCA engine: Hooke's law from the many-body term, patch test at a free surface, bad input."""
import math

import numpy as np
import pytest

from discrete import packing as P
from discrete.materials import Material
from discrete.simulation import NonFiniteStateError, Simulation

D = 1e-3


def _affine(sim, eps):
    x0 = sim.packing.centres
    c = x0.mean(axis=0)
    sim.aut.x[:] = c + (x0 - c) @ (np.eye(2) + eps).T
    sim.aut.v[:] = ((x0 - c) @ eps.T) / sim.dt
    sim.pairs.ut[:] = 0.0
    sim.compute_forces()


@pytest.mark.parametrize("nu", [0.2, 0.3, 0.4])
def test_bulk_stress_is_plane_strain_hooke(nu):
    mat = Material(young=200e9, poisson=nu)
    sim = Simulation(P.box(0.016, 0.016, D), [mat])
    eps = np.array([[1e-5, 0.4e-5], [0.4e-5, -0.3e-5]])
    _affine(sim, eps)
    x0 = sim.packing.centres
    lo, hi = x0.min(axis=0) + 3 * D, x0.max(axis=0) - 3 * D
    interior = np.all((x0 > lo) & (x0 < hi), axis=1)
    s = sim.automaton_stress()[interior].mean(axis=0)
    G, lam = mat.shear_modulus, mat.lame_lambda
    tr = np.trace(eps)
    expected = np.array([2 * G * eps[0, 0] + lam * tr, 2 * G * eps[1, 1] + lam * tr, 2 * G * eps[0, 1]])
    assert np.allclose(s, expected, rtol=2e-3, atol=2e-3 * np.abs(expected).max())


def test_flat_free_surface_patch_test():
    """Uniaxial stress along a flat free surface is an equilibrium with the correction."""
    mat = Material(young=200e9, poisson=0.3)
    sim = Simulation(P.box(0.03, 0.02, D), [mat])
    E, nu = mat.young, mat.poisson
    s = 1e8
    eps = np.diag([(1 - nu ** 2) * s / E, -nu * (1 + nu) * s / E])
    _affine(sim, eps)
    x0 = sim.packing.centres
    y, x = x0[:, 1], x0[:, 0]
    edge = (np.isclose(y, y.max()) | np.isclose(y, y.min())) & (x > x.min() + 2 * D) & (x < x.max() - 2 * D)
    assert np.abs(sim.aut.force[edge]).max() < 1e-3 * s * D


def test_overlapping_packing_refused():
    pk = P.box(0.01, 0.01, D)
    pk.centres[5] = pk.centres[4] + [0.5 * D, 0.0]
    with pytest.raises(ValueError, match="overlap"):
        Simulation(pk, [Material()])


def test_disconnected_packing_refused():
    a = P.box(0.005, 0.005, D)
    b = a.shifted(0.02, 0.0)
    with pytest.raises(ValueError, match="disconnected"):
        Simulation(P.concatenate(a, b), [Material()])


def test_invalid_size_and_material():
    pk = P.box(0.005, 0.005, D)
    pk.sizes[3] = -1.0
    with pytest.raises(ValueError, match="automaton 3 has invalid size"):
        Simulation(pk, [Material()])
    pk = P.box(0.005, 0.005, D, material=2)
    with pytest.raises(ValueError, match="material id 2"):
        Simulation(pk, [Material()])
    with pytest.raises(ValueError, match="'poisson'.*\\[0, 0.5\\)"):
        Material(poisson=0.7)
    with pytest.raises(ValueError, match="automaton size"):
        P.box(0.01, 0.01, 0.0)


def test_empty_velocity_set_refused():
    sim = Simulation(P.box(0.005, 0.005, D), [Material()])
    with pytest.raises(ValueError, match="names no automata"):
        sim.prescribe_velocity(sim.select(lambda x, y: x > 1.0), vx=1.0)


def test_unstable_time_step_refused_with_stable_value():
    sim = Simulation(P.box(0.005, 0.005, D), [Material()])
    with pytest.raises(ValueError, match=f"{sim.dt_stable:.6g}"):
        sim.set_time_step(1.5 * sim.dt_stable)
    with pytest.raises(ValueError, match="stable step"):
        Simulation(P.box(0.005, 0.005, D), [Material()], dt=1.0)


def test_nonfinite_state_stops_and_keeps_last_good_state():
    sim = Simulation(P.box(0.005, 0.005, D), [Material()])
    sim.run(3)
    bad = [False]
    sim.apply_force([0], fx=lambda t: math.inf if bad[0] else 0.0)
    sim.run(2)
    x_good = sim.aut.x.copy()
    bad[0] = True
    sim.aut.force_ext[:] = 0.0
    with pytest.raises(NonFiniteStateError, match="step 6"):
        sim.step()
    assert sim.step_count == 5
    assert np.array_equal(sim.aut.x, x_good)


def test_coupled_automata_not_integrated_and_forces_read_back():
    sim = Simulation(P.box(0.008, 0.008, D), [Material()])
    idx = sim.select(lambda x, y: y < y.min() + 0.25 * D)
    sim.set_coupled(idx)
    target = sim.aut.x[idx] + [0.0, 1e-7]
    sim.set_coupled_state(x=target, v=np.zeros((len(idx), 2)))
    f, _ = sim.compute_forces()
    assert np.all(f[idx, 1] < 0)            # pulled back by the packing
    sim.step()
    assert np.array_equal(sim.aut.x[idx], target)


def test_growing_period_keeps_affine_stretch_homogeneous():
    """A periodic strip stretched by growing its period with the affine velocity field: the
    images across the period move with v_j + dP/dt, so the uniaxial plane-strain stress state
    stays homogeneous (no net force) and the interior bonds along x carry E/(1-nu^2) eps."""
    mat = Material(young=200e9, poisson=0.25)
    pk = P.box(0.012, 10 * 0.5 * math.sqrt(3) * D, D, periodic_x=True)
    sim = Simulation(pk, [mat])
    x0 = pk.centres
    c = x0.mean(axis=0)
    n = 200
    rate = 1e-4 / (n * sim.dt)
    sim.aut.v[:, 0] = rate * (x0[:, 0] - c[0])
    sim.aut.v[:, 1] = -mat.poisson / (1 - mat.poisson) * rate * (x0[:, 1] - c[1])
    period0 = pk.period_x
    sim.set_period_x(lambda t: period0 * (1 + rate * t))
    sim.run(n)
    eps = rate * (sim.time - sim.dt)  # forces of the last step were computed at t - dt
    s = mat.plane_strain_modulus * eps
    assert np.abs(sim.aut.force).max() < 2e-3 * s * D
    p = sim.pairs
    y = x0[:, 1]
    inner = (y > y.min() + 2 * D) & (y < y.max() - 2 * D)
    hor = (np.abs(p.ny) < 1e-6) & inner[p.pi] & inner[p.pj]
    wrapped = hor & (p.wrap != 0)
    assert wrapped.any()
    assert np.allclose(p.sig[hor], s, rtol=2e-3)
    assert np.allclose(p.sig[wrapped], s, rtol=2e-3)
    with pytest.raises(ValueError, match="not periodic"):
        Simulation(P.box(0.01, 0.01, D), [mat]).set_period_x(0.02)


def test_clipped_surface_cells_area_and_surface_stress():
    """Clipped cells: the cell areas add up to the area of the body spanned by the lattice
    triangles (counted independently), a flat-surface automaton has half its cell and the
    bonds along the surface half the contact width, and under uniaxial stress parallel to
    the surface those bonds carry the bulk stress (full cells: the many-body part is halved)."""
    mat = Material(young=200e9, poisson=0.3)
    pk = P.box(0.03, 0.02, D)
    sim = Simulation(pk, [mat])
    p = sim.pairs
    lk = p.linked == 1
    nbr = [set() for _ in range(len(pk))]
    for i, j in zip(p.pi[lk], p.pj[lk]):
        nbr[i].add(j)
        nbr[j].add(i)
    triangles = sum(1 for i in range(len(pk)) for j in nbr[i] if j > i for k in nbr[i] & nbr[j] if k > j)
    assert math.isclose(sim.aut.area.sum(), triangles * math.sqrt(3) / 4 * D ** 2, rel_tol=1e-12)
    assert math.isclose(sim.aut.mass.sum(), mat.density * sim.aut.area.sum(), rel_tol=1e-12)
    x0 = pk.centres
    y, x = x0[:, 1], x0[:, 0]
    top = np.isclose(y, y.max()) & (x > x.min() + 2 * D) & (x < x.max() - 2 * D)
    assert np.allclose(sim.cell_fraction[top], 0.5)
    E, nu = mat.young, mat.poisson
    s = 1e8
    eps = np.diag([(1 - nu ** 2) * s / E, -nu * (1 + nu) * s / E])
    _affine(sim, eps)
    hor = (np.abs(p.ny) < 1e-9) & lk
    surf = hor & top[p.pi] & top[p.pj]
    assert np.allclose(p.S[surf], 0.5 * D / math.sqrt(3))
    assert np.allclose(p.sig[surf], s, rtol=1e-3)
    inner = (y > y.min() + 3 * D) & (y < y.max() - 3 * D) & (x > x.min() + 3 * D) & (x < x.max() - 3 * D)
    assert np.allclose(p.sig[hor & inner[p.pi] & inner[p.pj]], s, rtol=1e-3)
    assert np.abs(sim.aut.force[top]).max() < 1e-3 * s * D


def test_shear_displacement_is_a_function_of_the_configuration():
    """THEORY.md T3a: the shear displacement of a linked pair is r0 (phi - phi0) - q0_i rot_i -
    q0_j rot_j (total formulation, objective), so kt ut^2/2 is the potential of the shear forces:
    an undamped free block that vibrates and spins keeps it to round-off (1e-10; the former
    incremental update with the end-of-step tangent and the stress-dependent contact points
    departed from it by 7e-4 of ut in 2000 steps and pumped energy, ~dt^2 t^2)."""
    mat = Material(young=200e9, poisson=0.3)
    pk = P.box(0.012, 0.012, D)
    sim = Simulation(pk, [mat])
    x = pk.centres - pk.centres.mean(axis=0)
    L = np.ptp(pk.centres[:, 0])
    v0 = 1e-3 * mat.c_s
    sim.aut.v[:, 0] = v0 * np.sin(math.pi * x[:, 1] / L) - 0.3 * v0 * x[:, 1] / L
    sim.aut.v[:, 1] = 0.5 * v0 * np.sin(math.pi * x[:, 0] / L) + 0.3 * v0 * x[:, 0] / L
    p, a = sim.pairs, sim.aut
    lk = p.linked == 1

    def angle():
        dx = a.x[p.pj] - a.x[p.pi]
        return np.arctan2(dx[:, 1], dx[:, 0])

    # ut after a step belongs to the positions and rotations before it (ut^n at x^n, rot^n)
    last = angle()
    sim.step()
    ut0 = p.ut.copy()
    phi = np.zeros(len(p))
    for s in range(2000):
        cur = angle()
        phi += np.angle(np.exp(1j * (cur - last)))
        last = cur
        rot = a.rot.copy()
        sim.step()
    total = p.r0 * (phi - (p.wi * rot[p.pi] + (1.0 - p.wi) * rot[p.pj]))
    du = (p.ut - ut0)[lk]
    assert np.abs(du).max() > 1e-7 * D
    assert np.abs(du - total[lk]).max() < 1e-9 * np.abs(du).max()
    assert abs(np.mean(a.rot)) > 1e-4


def test_dashpot_work_booked_with_the_leapfrog_kinetic_energy():
    """Damped free vibration of a block (pair dashpots normal and shear, small amplitude): the
    ledger balance kinetic + elastic + dissipated stays constant to round-off when the dashpot
    work is booked half with v^(n-1/2) and half with v^(n+1/2) (THEORY.md T15); booking it all
    with v^(n-1/2) overstates the damping of this block by 4%."""
    rho, young = 7800.0, 200e9
    base = Material(density=rho, young=young, poisson=0.25)
    mat = Material(density=rho, young=young, poisson=0.25, damping_normal=(0.05 * rho * base.c_p, 0.0),
                   damping_shear=(0.05 * rho * base.c_s, 0.0))
    sim = Simulation(P.box(0.008, 0.008, D), [mat])
    rng = np.random.default_rng(3)
    sim.aut.v[:] = 1e-3 * rng.standard_normal(sim.aut.v.shape)
    sim.aut.omg[:] = rng.standard_normal(sim.aut.omg.shape)
    sim.run(1)
    e0 = sim.energy()
    sim.run(4000)
    e = sim.energy()
    damping = e["dissipated"]["damping"]
    assert damping > 0.9 * e0["kinetic"]                      # most of the motion is damped out
    assert abs(e["total"] - e0["total"]) < 1e-6 * damping


def test_round_off_scales_with_the_displacement_not_the_position():
    """A block 1 km from the origin vibrating at a tiny amplitude (velocities 1e-6 m/s,
    displacements ~1e-11 m) responds linearly: doubling the velocities doubles the displacements
    to 1e-6 of their size, because positions are kept as reference + displacement and a bond's
    stretch is computed from the displacement difference (THEORY.md T17). From absolute
    coordinates (ulp(1e3 m) = 1.1e-13 m) they are quantised: the same check fails by 75%."""
    mat = Material(young=200e9, poisson=0.25)
    v0 = None
    runs = []
    for factor in (1.0, 2.0):
        sim = Simulation(P.box(0.008, 0.008, D).shifted(1e3, 1e3), [mat])
        if v0 is None:
            v0 = 1e-6 * np.random.default_rng(7).standard_normal(sim.aut.v.shape)
        sim.aut.v[:] = factor * v0
        sim.run(200)
        runs.append(sim.displacement())
    scale = np.max(np.abs(runs[0]))
    assert 1e-13 < scale < 1e-9
    assert np.max(np.abs(runs[1] - 2.0 * runs[0])) < 1e-6 * scale


def test_positions_written_between_steps_are_taken_over():
    """A position written into ``aut.x`` between steps becomes the displacement ``x - x_ref``
    used by the pair kinematics: the same forces as ``set_displacement`` (to the round-off of
    ``x_ref + u``), not the forces of the unmoved block (zero)."""
    mat = Material(young=200e9, poisson=0.25)
    forces = []
    for how in ("x", "set_displacement"):
        sim = Simulation(P.box(0.006, 0.006, D), [mat])
        idx = np.arange(5)
        u = np.full((5, 2), 1e-7)
        if how == "x":
            sim.aut.x[idx] = sim.aut.x_ref[idx] + u
        else:
            sim.set_displacement(idx, u)
        f, _ = sim.compute_forces()
        forces.append(f.copy())
    assert np.max(np.abs(forces[0])) > 0.0
    assert np.allclose(forces[0], forces[1], rtol=1e-6, atol=1e-6 * np.max(np.abs(forces[1])))


def test_dashpot_power_from_the_automaton_sums_equals_the_pair_sum():
    """The second half of the dashpot work (THEORY.md T15) from the dashpot forces and torques that
    ``pair_forces`` sums on the automata equals the pair sum ``sum_k (f_dn w_n + f_dt w_t)`` computed
    here pair by pair (linear and quadratic dashpots, a periodic x with a changing period: pairs across
    the boundary see the image velocity ``-wrap dP/dt``), old and new velocities random."""
    from discrete import forces as K
    from discrete.dashpots import dashpot_power
    from discrete.records import automaton_arrays, force_sums, pair_arrays
    rho, young = 7800.0, 200e9
    base = Material(density=rho, young=young, poisson=0.25)
    mat = Material(density=rho, young=young, poisson=0.25, damping_normal=(0.05 * rho * base.c_p, 3e3),
                   damping_shear=(0.05 * rho * base.c_s, 2e3))
    sim = Simulation(P.box(0.012, 0.006, D, periodic_x=True), [mat])
    rng = np.random.default_rng(5)
    sim.aut.v[:] = 1e-2 * rng.standard_normal(sim.aut.v.shape)
    sim.run(3)
    p, a = sim.pairs, sim.aut
    n = len(a)
    v0, w0 = rng.standard_normal((n, 2)), rng.standard_normal(n) * 1e3
    v1, w1 = rng.standard_normal((n, 2)), rng.standard_normal(n) * 1e3
    rate = 7.0
    qi, qj, slip = p.qi.copy(), p.qj.copy(), p.slip.copy()
    dash = np.zeros((n, 3))
    fd, td = dash[:, :2], dash[:, 2]
    pairs = pair_arrays(p, hp=p.hp.copy(), ut=p.ut.copy(), sig=p.sig.copy(), tau=p.tau.copy(), qi=qi, qj=qj, slip=slip)
    wrap_term = K.pair_forces(3, automaton_arrays(a, v=v0, omg=w0), pairs, force_sums(np.zeros((n, 2)), np.zeros(n), fd, td),
                              sim.dt, rate, np.zeros(K.N_LEDGER))
    k = np.flatnonzero((p.linked == 1) | (p.h < 0.0))
    i, j = p.pi[k], p.pj[k]
    ex, ey = p.nx[k], p.ny[k]

    def pair_velocities(v, w):
        dvx = v[j, 0] - v[i, 0] - p.wrap[k] * rate
        dvy = v[j, 1] - v[i, 1]
        return dvx * ex + dvy * ey, -dvx * ey + dvy * ex - (w[i] * qi[k] + w[j] * qj[k])

    vn, vt = pair_velocities(v0, w0)
    fdn = p.S[k] * (p.eta1[k] * vn + p.eta2[k] * vn * np.abs(vn))
    fdt = np.where((p.linked[k] == 0) & (slip[k] == 1), 0.0, p.S[k] * (p.zeta1[k] * vt + p.zeta2[k] * vt * np.abs(vt)))
    wn, wt = pair_velocities(v1, w1)
    terms = fdn * wn + fdt * wt
    got = dashpot_power(fd, td, v1, w1, rate, wrap_term)
    assert np.sum(p.wrap[k] != 0) > 0 and abs(rate * wrap_term) > 1e-3 * np.abs(terms).sum()
    assert abs(got - terms.sum()) < 1e-12 * np.abs(terms).sum()


def test_small_angle_series_equals_atan2():
    """The shear increment's angle (THEORY.md T17): within |y| <= 1e-2 x the series is atan2 to
    2 ulp (truncation below 1.2e-17 relative); outside it (large angles, x <= 0) it is atan2."""
    from discrete.forces import small_angle
    rng = np.random.default_rng(2)
    x = 10.0 ** rng.uniform(-12, 3, 2000)
    z = np.concatenate([rng.uniform(-1e-2, 1e-2, 1000), 10.0 ** rng.uniform(-18, -2, 1000)])
    for xi, zi in zip(x, z):
        ref = math.atan2(zi * xi, xi)
        assert abs(small_angle(zi * xi, xi) - ref) <= 2.0 * np.spacing(abs(ref))
    for y, xi in ((0.3, 1.0), (-2.0, 0.5), (1e-3, -1.0), (-1e-3, 0.0)):
        assert small_angle(y, xi) == math.atan2(y, xi)


def test_kernel_records_are_views_and_name_an_unknown_field():
    """The typed records of the pair kernels (discrete/records.py) hold the engine's own arrays
    (a kernel writing ``pairs.h`` writes the simulation's), and a replaced field that is not a
    field of the record is refused by name."""
    from discrete.records import PAIR_FIELDS, automaton_arrays, pair_arrays
    sim = Simulation(P.box(0.006, 0.004, D), [Material(density=7800.0, young=200e9, poisson=0.25)])
    pairs, aut = pair_arrays(sim.pairs), automaton_arrays(sim.aut)
    assert all(getattr(pairs, name) is getattr(sim.pairs, name) for name in PAIR_FIELDS)
    assert aut.theta is sim.aut.theta and aut.x_ref is sim.aut.x_ref
    centre = np.zeros(len(sim.aut))
    assert automaton_arrays(sim.aut, mean_stress=centre).mean_stress is centre
    with pytest.raises(ValueError, match="mean_stres"):
        automaton_arrays(sim.aut, mean_stres=centre)
