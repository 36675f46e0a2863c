"""Unit checks of the continuum solver against independent values (DOLFINx assembly, analytic limits)."""
import math

import numpy as np
import pytest

pytest.importorskip("dolfinx")

from continuum import compat
from continuum.loads import Absorbing, Fixed, PointSource, PrescribedVelocity, Ricker
from continuum.materials import ArtificialViscosity, LinearElastic, WilkinsPlastic
from continuum.solver import ExplicitSolid, NonFiniteStateError, UnstableTimeStepError
from meshes.builders import half_space, rectangle

STEEL = LinearElastic(E=200e9, nu=0.3, rho=7800.0)


@pytest.fixture(scope="module")
def block():
    return rectangle(1.0, 0.5, 0.1)


def test_lumped_mass_is_total_mass(block):
    s = ExplicitSolid(block, STEEL)
    n = 2 * s.n_owned_nodes
    assert s.mass[:n:2].sum() == pytest.approx(STEEL.rho * 0.5, rel=1e-12)
    assert np.allclose(s.mass[0::2], s.mass[1::2])


@pytest.mark.parametrize("material", [STEEL, WilkinsPlastic(E=200e9, nu=0.3, rho=7800.0, yield_stress=1e12)])
def test_nodal_forces_equal_dolfinx_assembly(block, material):
    """Kernel force == -assemble(inner(sigma, grad w) dx) with sigma a DG0 tensor (eq. 1.26)."""
    ufl = compat.ufl
    s = ExplicitSolid(block, material)
    rng = np.random.default_rng(1)
    u0 = 1e-4 * rng.standard_normal((s.n_nodes, 2))
    s.set_initial_displacement(u0)
    if isinstance(material, WilkinsPlastic):
        s.v.x.array[:] = rng.standard_normal(s.v.x.array.size) * 1e-2
        s._internal_forces()
    T = compat.tensor_space(block.mesh, "DG", 0)
    sigma = compat.dolfinx.fem.Function(T)
    dofs = compat.cell_dofs(T)[: s.n_owned_cells, 0]
    arr = sigma.x.array.reshape(-1, 4)
    arr[dofs] = s.stress[:, [0, 3, 3, 1]]
    w = ufl.TestFunction(s.V)
    ref = compat.dolfinx.fem.Function(s.V)
    compat.assemble_into(ref, compat.compile_form(ufl.inner(sigma, ufl.grad(w)) * ufl.dx))
    assert np.allclose(s.force, -ref.x.array, rtol=1e-12, atol=1e-12 * np.abs(ref.x.array).max())


def test_stable_step_is_below_true_limit(block):
    """dt_stable(cfl=1) = h_min / c_p stays below 2 / omega_max of the lumped system."""
    s = ExplicitSolid(block, STEEL, cfl=1.0)
    omega = s.max_frequency(300)
    assert s.dt_stable < 2.0 / omega
    assert s.dt_stable > 0.5 * 2.0 / omega


def test_unstable_step_is_refused_with_stable_value(block):
    s = ExplicitSolid(block, STEEL)
    with pytest.raises(UnstableTimeStepError, match=f"{s.dt_stable:.6g}"):
        ExplicitSolid(block, STEEL, dt=2 * s.dt_stable)


def test_missing_group_lists_existing(block):
    with pytest.raises(KeyError, match="existing: bottom, left, right, top"):
        ExplicitSolid(block, STEEL, bcs=[Fixed("clamp")])


@pytest.mark.parametrize("kwargs, field", [
    (dict(E=-1.0, nu=0.3, rho=1.0), "E"), (dict(E=1.0, nu=0.5, rho=1.0), "nu"),
    (dict(E=1.0, nu=0.3, rho=0.0), "rho"), (dict(E=float("nan"), nu=0.3, rho=1.0), "E")])
def test_invalid_material(kwargs, field):
    with pytest.raises(ValueError, match=rf"LinearElastic\.{field}"):
        LinearElastic(**kwargs)


def test_invalid_plastic_material():
    with pytest.raises(ValueError, match="yield_stress must be > 0"):
        WilkinsPlastic(E=1.0, nu=0.3, rho=1.0, yield_stress=-5.0)
    with pytest.raises(ValueError, match="hardening"):
        WilkinsPlastic(E=1.0, nu=0.3, rho=1.0, yield_stress=5.0, hardening=-1.0)
    with pytest.raises(ValueError, match="coefficients must be >= 0"):
        ArtificialViscosity(c_quad=-1.0)


def test_receiver_outside_mesh(block):
    s = ExplicitSolid(block, STEEL)
    with pytest.raises(ValueError, match=r"outside the mesh: \(2, 0.25\)"):
        s.add_receivers([(0.5, 0.25), (2.0, 0.25)])


def test_point_source_off_node():
    tm = half_space(200.0, 100.0, 20.0)
    with pytest.raises(ValueError, match="not on a mesh node"):
        ExplicitSolid(tm, STEEL, sources=[PointSource((3.3, 0.0), (0, -1), 1.0, Ricker(10.0))])


def test_non_finite_state_stops_and_keeps_last_good_state(block):
    s = ExplicitSolid(block, STEEL, bcs=[Fixed("bottom")], check_every=10)
    x = s.node_xy
    s.set_initial_displacement(np.stack([1e-5 * x[:, 1], 0 * x[:, 1]], axis=1))
    s.run(25 * s.dt, energy_every=0)
    good_u = s.u.x.array.copy()
    s.u.x.array[7] = np.nan
    with pytest.raises(NonFiniteStateError, match=r"non-finite state at step 26 .* finite step 25") as err:
        s.run(s.t + 20 * s.dt, energy_every=0)
    assert err.value.step == 26 and err.value.last_good_step == 25
    assert s.step_count == 25 and np.array_equal(s.u.x.array, good_u)


def test_rigid_rotation_keeps_wilkins_stress_objective():
    """Jaumann rate: a pre-stressed cell spun rigidly by 90 degrees has its stress tensor rotated."""
    from continuum import kernels
    cell = np.array([[0, 1, 2]], dtype=np.int32)
    xy = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]])
    area, grad, _ = kernels.p1_geometry(cell, xy)
    omega, steps = 1.0, 20000
    dt = (math.pi / 2) / omega / steps
    stress = np.array([[100.0, 0.0, 0.0, 0.0]])
    force = np.zeros(6)
    z = np.zeros(1)
    for k in range(steps):
        theta = (k + 0.5) * dt * omega
        c, s_ = math.cos(theta), math.sin(theta)
        rot = np.array([[c, -s_], [s_, c]])
        pos = xy @ rot.T
        v = (pos @ np.array([[0.0, 1.0], [-1.0, 0.0]]) * omega).ravel()
        _, grad_k, _ = kernels.p1_geometry(cell, pos)
        kernels.wilkins_update(v, dt, cell, grad_k, area, 1e3, 1e3, 1.0, 1.0, 1e30, 0.0, 0.0, 0.0,
                               stress, z, z.copy(), z.copy(), force, False, grad_k, area)
    assert stress[0, 0] == pytest.approx(0.0, abs=0.02)
    assert stress[0, 1] == pytest.approx(100.0, rel=2e-4)
    assert stress[0, 3] == pytest.approx(0.0, abs=0.02)


def test_absorbing_boundary_takes_plane_p_wave_energy():
    """A P pulse into a Lysmer boundary: the energy left in the strip is < 1% of the work input."""
    from meshes.builders import strip
    mat = LinearElastic.from_wave_speeds(c_p=math.sqrt(3) * 1000.0, c_s=1000.0, rho=2000.0)
    tm = strip(400.0, 20.0, 5.0)
    w = Ricker(20.0)
    s = ExplicitSolid(tm, mat, bcs=[PrescribedVelocity("left", 0, lambda t: 1e-3 * w(t)),
                                    PrescribedVelocity("left", 1, 0.0), Fixed("top", 1), Fixed("bottom", 1),
                                    Absorbing("right")])
    s.run(2 * w.delay + 2 * 400.0 / mat.c_p, energy_every=20)
    a = s.ledger.array()
    work = a[:, 6].max()
    left = a[-1, 1] + a[-1, 2]
    assert a[-1, 5] > 0.95 * work
    assert left < 0.01 * work
    assert s.ledger.relative_drift() < 1e-10


def test_updated_lagrangian_spins_a_free_block_rigidly():
    """A free block given the velocity of a rigid spin and turned by 60 degrees. Updated
    Lagrangian: the stress supplies the centripetal force, the corners stay on their circle
    and turn by 60 degrees. Fixed mesh (small strain): the spin field has no strain rate on the
    reference mesh, so nothing pulls the nodes inward and the corners fly off on tangents
    (radius x sqrt(1 + (pi/3)^2) = 1.43, stress-free), the small-strain limitation."""
    mat = WilkinsPlastic(E=200e9, nu=0.3, rho=7800.0, yield_stress=1e15)
    tm = rectangle(1.0, 1.0, 0.1, origin=(-0.5, -0.5))
    modulus = mat.lam + 2 * mat.mu
    radius, turn, peak = {}, {}, {}
    for large in (False, True):
        s = ExplicitSolid(tm, mat, large_deformation=large)
        omega = (math.pi / 3) / (1500 * s.dt)
        x = s.node_xy
        s.v.x.array[:] = (omega * np.stack([-x[:, 1], x[:, 0]], axis=1)).ravel()
        s.run(1500 * s.dt, energy_every=0)
        corner = int(np.argmax(np.hypot(x[:, 0], x[:, 1])))
        now = x[corner] + s.u.x.array[2 * corner: 2 * corner + 2]
        radius[large] = float(np.hypot(*now) / np.hypot(*x[corner]))
        turn[large] = float(np.angle(complex(*now) / complex(*x[corner])))
        peak[large] = float(np.abs(s.stress).max() / modulus)
    centrifugal = mat.rho * (omega * 0.5 * math.sqrt(2)) ** 2 / modulus
    assert radius[True] == pytest.approx(1.0, abs=0.01)
    assert turn[True] == pytest.approx(math.pi / 3, abs=0.01)
    assert peak[True] < 5 * centrifugal
    assert radius[False] == pytest.approx(math.sqrt(1 + (math.pi / 3) ** 2), rel=1e-3)
    assert peak[False] < 1e-12


def test_large_deformation_needs_wilkins(block):
    with pytest.raises(ValueError, match="large_deformation"):
        ExplicitSolid(block, STEEL, large_deformation=True)
