"""Quick forms of the MCA verification cases, same tolerances as ``python -m hybrid verify``."""
import pytest

from discrete.verification import CASES, rayleigh_run


def test_case_registry():
    assert set(CASES) == {"mca-elastic", "mca-wave-speed", "mca-rayleigh", "mca-energy", "mca-plastic",
                          "mca-fracture", "mca-friction"}
    for fn in CASES.values():
        assert fn.__doc__.strip().splitlines()[0]


@pytest.mark.parametrize("name", ["mca-elastic", "mca-wave-speed", "mca-rayleigh", "mca-energy",
                                  "mca-plastic", "mca-fracture", "mca-friction"])
def test_quick_case(name):
    report = CASES[name](quick=True)
    assert report["passed"], report["metrics"]


def test_rayleigh_speed_coarse_packing_clipped_surface_cells():
    """lambda_R = 12 d: with the body-clipped surface cells (default) the Rayleigh pulse speed
    is within 2% of the Rayleigh root and the P speed within 3% of c_p (full surface cells:
    -4.6%, THEORY.md T12)."""
    a = rayleigh_run(quick=True, wavelength_d=12)
    assert a["params"]["surface_cells"] == "clipped"
    assert abs(a["c_R_measured"] / a["c_R_theory"] - 1) < 0.02
    assert abs(a["c_p_measured"] / a["c_p_theory"] - 1) < 0.03
