"""Quick variants of the continuum verification cases (the full ones: ``python -m hybrid verify CASE``)."""
import json
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("dolfinx")

from continuum import verification

ROOT = Path(__file__).resolve().parents[1]


def _check(report: dict) -> None:
    failed = {k: report["metrics"].get(k) for k in report["tolerances"]}
    assert report["passed"], f"{report['case']} failed: {failed} vs {report['tolerances']}"


def test_fe_wave_speed_quick():
    r = verification.fe_wave_speed(quick=True)
    _check(r)
    assert r["metrics"]["c_p_rel_error"] < 0.01 and r["metrics"]["c_s_rel_error"] < 0.01


def test_fe_energy_quick():
    _check(verification.fe_energy(quick=True))


def test_fe_plastic_quick():
    r = verification.fe_plastic(quick=True)
    _check(r)
    assert r["metrics"]["unloading_slope_rel_error"] < 0.01


def test_fe_lamb_quick(tmp_path):
    r = verification.fe_lamb(quick=True, out=tmp_path)
    _check(r)
    with __import__("numpy").load(tmp_path / "seismograms.npz") as d:
        assert set(d.files) == {"t", "points", "u", "v"}
        nr, nt = len(d["points"]), len(d["t"])
        assert d["u"].shape == (nr, nt, 2) and d["v"].shape == (nr, nt, 2)
    assert (tmp_path / "wavefield.png").stat().st_size > 10_000
    assert (tmp_path / "seismograms.png").stat().st_size > 10_000


@pytest.mark.mpi
def test_fe_mpi_one_vs_two_ranks():
    _check(verification.fe_mpi())


def test_cli_verify_writes_report_and_exit_code(tmp_path):
    out = tmp_path / "r.json"
    proc = subprocess.run([sys.executable, "-m", "hybrid", "verify", "fe-energy", "--quick", "--json", str(out)],
                          cwd=ROOT, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr[-2000:]
    report = json.loads(out.read_text())
    assert set(report) == {"case", "passed", "params", "metrics", "tolerances"}
    assert proc.stdout.startswith("PASS fe-energy")
    listing = subprocess.run([sys.executable, "-m", "hybrid", "verify", "--list"], cwd=ROOT,
                             capture_output=True, text=True)
    for case in ("fe-wave-speed", "fe-energy", "fe-lamb", "fe-plastic", "fe-mpi"):
        assert case in listing.stdout
    bad = subprocess.run([sys.executable, "-m", "hybrid", "verify", "no-such-case"], cwd=ROOT,
                         capture_output=True, text=True)
    assert bad.returncode == 2 and "known cases" in bad.stderr


def test_cli_exits_1_on_failed_case(tmp_path, monkeypatch):
    from hybrid import cli
    monkeypatch.setattr(cli, "available_cases",
                        lambda: {"always-fails": lambda quick, out: {"case": "always-fails", "passed": False,
                                                                     "params": {}, "metrics": {"x": 1.0},
                                                                     "tolerances": {"x": 0.5}}})
    assert cli.main(["verify", "always-fails", "--json", str(tmp_path / "f.json")]) == 1
    assert json.loads((tmp_path / "f.json").read_text())["passed"] is False
