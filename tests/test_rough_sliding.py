"""The ``rough-sliding`` case (hybrid/rough_sliding.py): two rough breakable bodies, MCA on FE,
periodic, sliding under pressure."""
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from hybrid.cli import available_cases
from hybrid.rough_sliding import rough_sliding

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def quick_report(tmp_path_factory):
    assert available_cases()["rough-sliding"] is rough_sliding
    out = tmp_path_factory.mktemp("rough")
    return rough_sliding(quick=True, out=out), out


def test_rough_sliding_quick_conservation(quick_report):
    """Over 3 periods of sliding: automata count and mass conserved, the debris and bulk masses adding
    up, debris produced; mu and the contact summary reported."""
    r, out = quick_report
    m = r["metrics"]
    assert m["automata_count_change"] == 0
    assert m["automata_mass_rel_change"] <= 1e-12
    assert m["bulk_plus_debris_mass_rel_error"] <= 1e-12
    assert m["slide_over_period"] >= 3.0
    assert m["debris_particles_end"] > 0 and m["bond_breaks"] > 0
    assert 0.0 < m["real_contact_fraction_mean"] < 1.0
    assert m["mean_normal_force"] == pytest.approx(m["pressure_times_width"], rel=0.2)
    assert (out / "rough_sliding_mu.png").stat().st_size > 0


def test_rough_sliding_quick_energy_balance(quick_report):
    """External work = kinetic + elastic + friction + fracture + damping over 3 periods within 1% (the
    dashpot and friction work booked with the leapfrog kinetic energy, discrete/THEORY.md T15, C3);
    both bodies rough; the case passes."""
    r, _ = quick_report
    assert abs(r["metrics"]["energy_balance_rel_error"]) <= 0.01
    assert r["metrics"]["relief_rows_min"] >= 1
    assert r["passed"]


@pytest.mark.mpi
def test_rough_sliding_one_vs_two_ranks(tmp_path):
    """The first 1000 steps (pressing, then sliding) on 1 and 2 ranks: mu(t) equal within 1e-8
    relative while in contact."""
    env = {**os.environ, "OMPI_ALLOW_RUN_AS_ROOT": "1", "OMPI_ALLOW_RUN_AS_ROOT_CONFIRM": "1",
           "PYTHONPATH": str(ROOT)}
    out = {}
    for n in (1, 2):
        path = tmp_path / f"r{n}.npz"
        code = f"from hybrid.rough_sliding import mu_history_to_file as f; f({str(path)!r})"
        proc = subprocess.run(["mpirun", "-n", str(n), "--oversubscribe", sys.executable, "-c", code], env=env,
                              capture_output=True, text=True, timeout=900)
        assert proc.returncode == 0, proc.stderr[-2000:]
        out[n] = np.load(path)
    assert int(out[2]["ranks"]) == 2
    N1, N2 = out[1]["N"], out[2]["N"]
    touching = N1 > 0.05 * N1.max()
    assert touching.sum() > 200 and out[1]["drive_start_step"] < 900
    mu1, mu2 = out[1]["F_t"][touching] / N1[touching], out[2]["F_t"][touching] / N2[touching]
    assert np.max(np.abs(mu1)) > 0.05
    assert np.max(np.abs(mu1 - mu2)) <= 1e-8 * np.max(np.abs(mu1))
    assert np.max(np.abs(N1 - N2)) <= 1e-8 * np.max(N1)
