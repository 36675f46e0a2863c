"""The FE time step's reduced working set changes no result bit (continuum/kernels.py, ExplicitSolid.step).

LinearElastic P1 steps no longer store the cell stress (``ExplicitSolid.stress`` recomputes it from u),
and the roll-back checkpoint copies into preallocated buffers only the arrays the material evolves.
References: the stress-storing kernel :func:`continuum.kernels.elastic_forces` and the ledger's
:func:`continuum.kernels.strain_energy` on its stress.
"""
import numpy as np
import pytest

pytest.importorskip("dolfinx")

from continuum import kernels
from continuum.loads import Fixed, PointSource, PrescribedVelocity, Ricker
from continuum.materials import LinearElastic, WilkinsPlastic
from continuum.solver import ExplicitSolid, NonFiniteStateError
from meshes.builders import rectangle

STEEL = LinearElastic(E=200e9, nu=0.3, rho=7800.0)


@pytest.fixture(scope="module")
def block():
    return rectangle(1.0, 0.5, 0.05)


def _loaded(block, material, **kw):
    wavelet = Ricker(4000.0)
    s = ExplicitSolid(block, material, bcs=[Fixed("bottom"), PrescribedVelocity("top", 1, lambda t: 2.0 * wavelet(t))],
                      sources=[PointSource((0.5, 0.5), (1, -1), 1e6, wavelet)], **kw)
    rng = np.random.default_rng(3)
    s.set_initial_displacement(1e-6 * rng.standard_normal((s.n_nodes, 2)))
    return s


def test_elastic_step_forces_and_stress_are_bitwise_the_stored_stress_kernel(block):
    """After every step: force == elastic_forces(u) and stress == its stored stress, bit for bit; the
    ledger's strain energy at t_n == strain_energy of the stored stress of u^n."""
    s = _loaded(block, STEEL)
    mat = STEEL
    ref_stress = np.zeros((s.n_owned_cells, 4))
    ref_force = np.zeros_like(s.force)
    for k in range(40):
        kernels.elastic_forces(s.u.x.array, s.cell_nodes, s.grad, s.area, mat.lam, mat.mu, ref_stress, ref_force)
        energy_n = kernels.strain_energy(ref_stress, s.area, mat.lam, mat.mu, s.n_owned_cells)
        s.step(record_energy=True)
        assert s.ledger.column("strain")[-1] == energy_n
        kernels.elastic_forces(s.u.x.array, s.cell_nodes, s.grad, s.area, mat.lam, mat.mu, ref_stress, ref_force)
        assert np.array_equal(s.force, ref_force), k
        assert np.array_equal(s.stress, ref_stress), k
    assert np.abs(ref_stress).max() > 0.0 and np.abs(s.v.x.array).max() > 0.0


def test_elastic_stress_follows_u_written_between_steps(block):
    """The recomputed stress is C : eps of the current u (here u scaled by 2 -> stress doubled exactly)."""
    s = _loaded(block, STEEL)
    s.step()
    before = s.stress.copy()
    s.u.x.array[:] *= 2.0
    assert np.array_equal(s.stress, 2.0 * before)


@pytest.mark.parametrize("material", [STEEL, WilkinsPlastic(E=200e9, nu=0.3, rho=7800.0, yield_stress=2e6,
                                                             hardening=1e9)])
def test_roll_back_restores_the_last_good_state_bitwise(block, material):
    """A non-finite step rolls u, v, force, stress and the plastic state back to the last check (step 30):
    the continued run then repeats an uninterrupted run bit for bit."""
    a, b = _loaded(block, material, check_every=10), _loaded(block, material, check_every=10)
    for s in (a, b):
        for _ in range(30):
            s.step(record_energy=True)
    for _ in range(4):
        a.step(record_energy=True)
    a.v.x.array[5] = np.nan
    with pytest.raises(NonFiniteStateError):
        for _ in range(10):
            a.step(record_energy=True)
    assert a.step_count == 30
    for s in (a, b):
        for _ in range(15):
            s.step(record_energy=True)
    for name in ("force", "stress", "eps_p", "plastic_work", "viscous_work"):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name
    assert np.array_equal(a.u.x.array, b.u.x.array) and np.array_equal(a.v.x.array, b.v.x.array)
    assert np.array_equal(a.ledger.array(), b.ledger.array())
    if isinstance(material, WilkinsPlastic):
        assert a.eps_p.max() > 0.0


@pytest.mark.parametrize("n", [0, 1, 7, 8, 9, 127, 128, 129, 1000, 8192, 8193, 20001])
def test_prescribed_velocity_kernel_is_bitwise_the_numpy_expression(n):
    """prescribe_velocity: r = m (target - v_old)/dt - f, sums of r v_old and r target == np.sum, v = target."""
    rng = np.random.default_rng(n)
    n_dofs = n + 5
    v = rng.standard_normal(2 * n_dofs)
    force = 1e3 * rng.standard_normal(2 * n_dofs)
    mass = rng.uniform(0.5, 2.0, 2 * n_dofs) * 10.0 ** rng.integers(-3, 3, 2 * n_dofs)
    dofs = rng.permutation(2 * n_dofs)[:n_dofs].astype(np.int64)
    v_old = v[dofs]
    target, dt = 0.37, 1.3e-6
    reaction = mass[dofs[:n]] * (target - v_old[:n]) / dt - force[dofs[:n]]
    w_old, w_new = kernels.prescribe_velocity(v, force, mass, dofs, n, v_old, target, dt)
    assert w_old == np.sum(reaction * v_old[:n]) and w_new == np.sum(reaction * target)
    assert np.all(v[dofs] == target)


def test_p1_gradients_sum_to_zero_exactly_and_stay_within_3_ulp(block):
    """grad N_2 = -(grad N_0 + grad N_1) (what lets the step stream two gradients per cell): the sum is
    bitwise zero, and grad N_2 is within 3 ulp of max_a |grad N_a| of the quotient (y0 - y1, x1 - x0) / det
    the solver used before (on an unstructured mesh, where they differ)."""
    s = ExplicitSolid(block, STEEL)
    assert np.array_equal(s.grad.sum(axis=1), np.zeros((s.n_owned_cells, 2)))
    xy = s.node_xy[s.cell_nodes]
    det = ((xy[:, 1, 0] - xy[:, 0, 0]) * (xy[:, 2, 1] - xy[:, 0, 1])
           - (xy[:, 2, 0] - xy[:, 0, 0]) * (xy[:, 1, 1] - xy[:, 0, 1]))
    quotient = np.stack([(xy[:, 0, 1] - xy[:, 1, 1]) / det, (xy[:, 1, 0] - xy[:, 0, 0]) / det], axis=1)
    scale = np.abs(s.grad).max(axis=(1, 2))[:, None]
    assert np.all(np.abs(s.grad[:, 2] - quotient) <= 3 * np.finfo(float).eps / 2 * scale)
    assert np.count_nonzero(s.grad[:, 2] - quotient) > 0


def test_loaded_stress_is_kept_until_the_next_step(block):
    """load_state restores the stored stress verbatim (a state written on another partition carries its own
    round-off); the next step's stress is C : eps(u) again."""
    s = _loaded(block, STEEL)
    s.step()
    state = s.state()
    state["stress"] = state["stress"] * (1.0 + 1e-3)
    s.load_state(state)
    assert np.array_equal(s.state()["stress"], state["stress"])
    s.step()
    ref_stress, ref_force = np.zeros((s.n_owned_cells, 4)), np.zeros_like(s.force)
    kernels.elastic_forces(s.u.x.array, s.cell_nodes, s.grad, s.area, STEEL.lam, STEEL.mu, ref_stress, ref_force)
    assert np.array_equal(s.stress, ref_stress)
