"""Rate-and-state friction option of ContactLaw (THEORY.md C10): validation, the return kernel,
the aging law, bad input and the quick form of ``friction-rate-state``."""
import math

import numpy as np
import pytest

from discrete import packing as P
from discrete.bodies import combine, set_contact_law
from discrete.friction import ContactLaw, RateState, rate_state_slip
from discrete.materials import Material
from discrete.rate_state_verification import CASES, rate_state_run
from discrete.simulation import Simulation

LAW = RateState(mu0=0.6, a=0.01, b=0.015, d_c=1e-5, v0=1e-6)


@pytest.mark.parametrize("kw, match", [
    (dict(a=0.0), r"'a' = 0.0 must be a finite number > 0 and <= 1"),
    (dict(a=-0.01), r"'a' = -0.01 must be a finite number > 0"),
    (dict(b=-0.1), r"'b' = -0.1 must be a finite number >= 0 and <= 1"),
    (dict(d_c=0.0), r"'d_c' = 0.0 must be a finite number > 0"),
    (dict(v0=float("inf")), r"'v0' = inf must be a finite number > 0"),
    (dict(mu0=12.0), r"'mu0' = 12.0 must be a finite number > 0 and <= 10"),
    (dict(theta0=-1.0), r"'theta0' = -1.0 must be a finite number > 0"),
])
def test_rate_state_parameters_validated(kw, match):
    with pytest.raises(ValueError, match=match):
        RateState(**kw)


def test_contact_law_with_rate_state():
    assert math.isclose(LAW.theta0, LAW.d_c / LAW.v0) and RateState(b=0.0).b == 0.0
    law = ContactLaw(rate_state=LAW)
    assert law.friction_params()[0] == 1.0 and ContactLaw(0.3).friction_params()[0] == 0.0
    assert law.as_dict()["rate_state"]["a"] == 0.01
    with pytest.raises(ValueError, match="weakening_velocity > 0 and rate_state are two velocity laws"):
        ContactLaw(0.4, 0.3, weakening_velocity=0.1, rate_state=LAW)
    with pytest.raises(ValueError, match="'rate_state' is dict, expected discrete.friction.RateState"):
        ContactLaw(rate_state={"a": 0.01})


def test_regularised_law_and_steady_state():
    v = np.array([1e-3, 1.0])
    mu_ss = LAW.friction(v, LAW.d_c / v)
    assert np.allclose(mu_ss, LAW.steady_state(v), rtol=1e-12)
    assert math.isclose(float(LAW.steady_state(1e-6 * math.e)), 0.6 - 0.005)
    assert float(LAW.friction(0.0, 1.0)) == 0.0 and float(LAW.friction(1e-40, 1.0)) > 0.0  # linear through V = 0
    assert math.isclose(float(LAW.state_at(0.0, 2.0, 7.0)), 7.0) and math.isclose(
        float(LAW.state_at(1e9, 2.0, 7.0)), LAW.d_c / 2.0)


def test_return_kernel_consistent_with_the_law():
    kt, fn, dt, theta = 3e11, 1e4, 4e-8, LAW.d_c / 0.5
    u0 = 0.55 * fn / kt
    args = (LAW.mu0, LAW.a, LAW.b, LAW.d_c, LAW.v0)
    u, slip, e, th, V = rate_state_slip(u0, u0 + 0.5 * dt, kt, fn, dt, theta, *args)
    assert math.isclose(kt * u, fn * float(LAW.friction(V, theta)), rel_tol=1e-10)
    assert slip == 1 and e > 0.0 and 0.0 < V < 1.0
    x = V * dt / LAW.d_c
    assert math.isclose(th, float(LAW.state_at(dt, V, theta)), rel_tol=1e-12) and x > 0
    u, slip, e, th, V = rate_state_slip(0.0, 1e-12, kt, fn, dt, theta, *args)     # far below mu F_n: elastic
    assert slip == 0 and abs(V) < 1e-20 and math.isclose(u, 1e-12, rel_tol=1e-9) and e >= 0.0
    assert math.isclose(th, theta + dt, rel_tol=1e-12)                            # aging at rest
    u, slip, e, th, V = rate_state_slip(1e-9, -1e-7, kt, fn, dt, theta, *args)    # reversal: odd in V
    assert u < 0.0 and V < 0.0 and e >= 0.0
    u, slip, e, th, V = rate_state_slip(1e-9, 2e-9, kt, 0.0, dt, theta, *args)
    # no normal force: free; D = released spring energy kt u0^2/2 + leapfrog work of the mean force
    # kt (u0 + u)/2 over the trial motion 1e-9 (THEORY.md C3)
    assert u == 0.0 and math.isclose(V, 2e-9 / dt) and math.isclose(e, 0.5 * kt * 1e-18 + 0.5 * kt * 1e-9 * 1e-9)


def test_rate_state_between_bodies_refused():
    d = 1e-3
    low = P.box(12 * d, 4 * d, d, periodic_x=True)
    up = P.box(12 * d, 4 * d, d, periodic_x=True)
    up = up.shifted(0.0, low.centres[:, 1].max() - up.centres[:, 1].min() + d)
    sim = Simulation(combine(low, up), [Material(young=200e9, poisson=0.25)])
    with pytest.raises(ValueError, match="implemented for rigid-surface contacts only"):
        set_contact_law(sim, ContactLaw(rate_state=LAW))


@pytest.mark.parametrize("kw, match", [
    (dict(v1=0.0), r"v1 = 0.0 must be a slip velocity > 0"),
    (dict(v1=1.0, v2=1.0), "a velocity step needs v1 != v2"),
    (dict(hold=(8.0, 1.0, 8.0)), "must be three durations >= 3"),
])
def test_rate_state_run_refuses_bad_input(kw, match):
    with pytest.raises(ValueError, match=match):
        rate_state_run(True, **kw)


def test_quick_case():
    r = CASES["friction-rate-state"](quick=True)
    assert set(r["tolerances"]) <= set(r["metrics"]) and set(r["tolerance_reasons"]) == set(r["tolerances"])
    assert r["passed"], {k: r["metrics"][k] for k in r["tolerances"]}
