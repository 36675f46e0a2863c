"""Quick forms of the MCA verification cases, same tolerances as ``python -m hybrid verify``."""
import pytest

from discrete.verification import CASES, rayleigh_run


def test_case_registry():
    assert set(CASES) == {"mca-elastic", "mca-wave-speed", "mca-rayleigh", "mca-energy", "mca-plastic",
                          "mca-fracture", "mca-friction"}
    for fn in CASES.values():
        assert fn.__doc__.strip().splitlines()[0]


@pytest.mark.parametrize("name", ["mca-elastic", "mca-wave-speed", "mca-energy", "mca-plastic", "mca-fracture",
                                  "mca-friction"])
def test_quick_case(name):
    report = CASES[name](quick=True)
    assert report["passed"], report["metrics"]


def test_rayleigh_speed_converges_to_rayleigh_root():
    """Two packings (lambda_R = 12 d and 16 d): P speed within 3%; the Rayleigh speed
    extrapolated in d/lambda (the surface-row error is first order) within 2% of c_R."""
    a = rayleigh_run(quick=True, wavelength_d=12)
    b = rayleigh_run(quick=True, wavelength_d=16)
    assert abs(b["c_p_measured"] / b["c_p_theory"] - 1) < 0.03
    c_inf = (16 * b["c_R_measured"] - 12 * a["c_R_measured"]) / 4
    assert abs(c_inf / a["c_R_theory"] - 1) < 0.02
