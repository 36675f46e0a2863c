"""The rough friction study: streamed series (discrete/series.py), the progress line
(hybrid/progress.py), the demo, its notebook and the parameter sweep at the ``tiny`` size
(hybrid/friction_study.py)."""
import io
import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from discrete.series import SeriesWriter, read_series

ROOT = Path(__file__).resolve().parents[1]
ENV = {**os.environ, "PYTHONPATH": str(ROOT), "OMPI_ALLOW_RUN_AS_ROOT": "1", "OMPI_ALLOW_RUN_AS_ROOT_CONFIRM": "1"}


# ---------------------------------------------------------------- series writer
def test_series_writer_streams_rows_and_keeps_them_on_interrupt(tmp_path):
    """Rows are on disk (bit for bit) as soon as written with flush_every=1, every k rows otherwise;
    an exception inside the writer's context keeps every row and writes the npz."""
    path = tmp_path / "s.csv"
    values = np.random.default_rng(0).normal(size=(7, 3))
    with pytest.raises(KeyboardInterrupt):
        with SeriesWriter(path, ("time", "mu", "n")) as w:
            for k, r in enumerate(values):
                w.write(r if k % 2 else {"time": r[0], "mu": r[1], "n": r[2]})
                on_disk = read_series(path)
                assert np.array_equal(np.column_stack([on_disk[c] for c in ("time", "mu", "n")]), values[:k + 1])
            raise KeyboardInterrupt
    assert w.closed
    npz = np.load(tmp_path / "s.npz")
    assert np.array_equal(np.column_stack([npz[c] for c in ("time", "mu", "n")]), values)
    w2 = SeriesWriter(tmp_path / "k.csv", ("a",), flush_every=3)
    for v in range(4):
        w2.write([v])
    assert len(read_series(tmp_path / "k.csv")["a"]) == 3
    w2.close()
    assert list(read_series(tmp_path / "k.csv")["a"]) == [0.0, 1.0, 2.0, 3.0]


def test_series_writer_rejects_bad_input(tmp_path):
    with pytest.raises(ValueError, match="duplicate"):
        SeriesWriter(tmp_path / "a.csv", ("t", "t"))
    with pytest.raises(ValueError, match="flush_every"):
        SeriesWriter(tmp_path / "a.csv", ("t",), flush_every=0)
    with pytest.raises(ValueError, match=r"\.csv"):
        SeriesWriter(tmp_path / "a.txt", ("t",))
    w = SeriesWriter(tmp_path / "a.csv", ("t", "mu"))
    with pytest.raises(ValueError, match="expected 2"):
        w.write([1.0])
    with pytest.raises(ValueError, match="lacks"):
        w.write({"t": 1.0})
    w.close()
    with pytest.raises(ValueError, match="closed"):
        w.write([1.0, 2.0])


# ---------------------------------------------------------------- progress
class _Clock:
    def __init__(self):
        self.t = 0.0

    def __call__(self):
        return self.t


def test_progress_rate_limited_and_silent_off_a_terminal():
    from hybrid.progress import Progress

    clock = _Clock()
    stream = io.StringIO()
    assert not Progress(1.0, stream=stream).enabled
    bar = Progress(1.0, stream=stream, force=True, clock=clock)
    written = 0
    for k in range(41):
        clock.t = 0.05 * k
        written += bar.update(k / 40, 1e-6 * k, 0.3)
    assert written == 5
    lines = stream.getvalue().splitlines()
    assert len(lines) == 5 and "mu =  0.300" in lines[-1] and "100.0%" in lines[-1] and "s =   0.0400 mm" in lines[-1]

    class Model:
        t = 0.5
    bar({"model": Model(), "sliding_distance": 2e-3, "interface": None})
    clock.t += 1.0
    bar({"model": Model(), "sliding_distance": 2e-3, "interface": {"mu": 0.25}})
    assert "50.0%" in stream.getvalue().splitlines()[-1] and "0.250" in stream.getvalue().splitlines()[-1]
    with pytest.raises(ValueError, match="t_end"):
        Progress(0.0)


# ---------------------------------------------------------------- demo (tiny)
def _check_outputs(out: Path) -> dict:
    """Values, not only files: streamed CSV = the series at close, mass conservation, worn mass
    non-decreasing, summary consistent with the series."""
    s = json.loads((out / "summary.json").read_text())
    inter = read_series(out / "interface.csv")
    npz = np.load(out / "interface.npz")
    for k in ("time", "N", "F_t", "mu", "A_r", "spots", "slip_fraction"):
        assert np.array_equal(inter[k], npz[k], equal_nan=True), k
    ok = inter["N"] > 0
    assert np.allclose(inter["mu"][ok], np.abs(inter["F_t"][ok]) / inter["N"][ok], rtol=1e-14)
    wear = read_series(out / "wear.csv")
    assert len(wear["time"]) >= 5
    wear_npz = np.load(out / "wear.npz")
    assert all(np.array_equal(wear[k], wear_npz[k], equal_nan=True) for k in wear)
    total = wear["bulk_mass:layer"] + wear["bulk_mass:slider"] + wear["worn_mass"]
    assert np.max(np.abs(total / total[0] - 1.0)) <= 1e-12
    assert np.all(np.diff(wear["worn_mass"]) >= 0.0)
    assert np.all(np.diff(wear["sliding_distance"]) > 0.0)
    assert s["worn_mass_end"] == wear["worn_mass"][-1] and s["debris_particles_end"] == wear["particles"][-1]
    steady = inter["time"] >= s["steady_from"]
    assert s["mu_interface_mean"] == pytest.approx(np.mean(np.abs(inter["F_t"][steady])) / np.mean(inter["N"][steady]),
                                                   rel=1e-12)
    assert s["mu_interface_mean"] == pytest.approx(s["rough_metrics"]["mu_interface_mean"], rel=1e-12)
    assert s["wear_rate"] == pytest.approx(np.polyfit(wear["sliding_distance"], wear["worn_mass"], 1)[0], rel=1e-9)
    n_slide = np.mean(inter["N"][inter["time"] >= s["slide_start"]])
    k_archard = s["hardness"] * (wear["worn_volume"][-1] - wear["worn_volume"][0]) / (
        n_slide * (wear["sliding_distance"][-1] - wear["sliding_distance"][0]))
    assert s["archard_K"] == pytest.approx(k_archard, rel=1e-12)
    assert s["hardness"] == pytest.approx(1.038 * (2.0 + math.pi) * 200e6 / math.sqrt(3.0), rel=1e-12)
    breaks = np.load(out / "breaks.npz")
    assert s["bond_breaks"] == len(breaks["time"]) > 0
    rm = s["rough_metrics"]
    assert rm["automata_count_change"] == 0 and rm["bulk_plus_debris_mass_rel_error"] <= 1e-12
    assert s["normal_force_mean"] == pytest.approx(s["pressure"] * s["width"], rel=0.2)
    for k in ("mu_mean", "mu_std", "mu_interface_mean", "wear_rate", "archard_K", "ae_peak_frequency_max",
              "power_law_alpha", "real_contact_fraction_mean"):
        assert s[k] is not None and math.isfinite(s[k]), k
    assert 0.0 < s["real_contact_fraction_mean"] < 1.0 and s["power_law_alpha"] > 1.0
    rec = np.load(out / "receivers.npz")
    assert 2.0 * s["ae_spectrum_resolution"] < s["ae_peak_frequency_max"] < 0.5 / np.mean(np.diff(rec["t"]))
    assert s["timings"]["run"] > 0.0
    return s


def test_demo_tiny(tmp_path):
    out = tmp_path / "demo"
    t = time.perf_counter()
    proc = subprocess.run([sys.executable, str(ROOT / "demos" / "rough_friction.py"), "--size", "tiny", "--out",
                           str(out), "--frames", "2"], cwd=ROOT, env=ENV, capture_output=True, text=True, timeout=300)
    wall = time.perf_counter() - t
    assert proc.returncode == 0, proc.stderr[-3000:]
    s = _check_outputs(out)
    assert not s["interrupted"]
    for name in ("mu", "contact_area", "wear", "acoustic_emission", "spectrogram", "contact_spots", "profiles",
                 "wavefield"):
        assert (out / f"{name}.png").stat().st_size > 10_000, name
    assert (out / "fields.xdmf").exists() and (out / "fields.h5").exists()
    import h5py
    assert (out / "mca.xdmf").read_text().count('GridType="Uniform"') == 2
    with h5py.File(out / "mca.h5", "r") as h5:
        frames = sorted(g for g in h5 if g.startswith("step_"))
        assert len(frames) == 2 and set(np.unique(h5[frames[-1]]["state"][()])) <= {0, 1, 2}
        assert "body" in h5[frames[-1]]
    print(f"tiny demo wall time {wall:.1f} s")


def test_demo_interrupted_keeps_what_it_computed(tmp_path):
    """SIGINT once the interface series is on disk: exit code 130, the rows kept, the summary
    written and marked interrupted."""
    out = tmp_path / "int"
    proc = subprocess.Popen([sys.executable, str(ROOT / "demos" / "rough_friction.py"), "--size", "tiny", "--out",
                             str(out), "--frames", "0"], cwd=ROOT, env=ENV, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    seen, deadline = 0, time.time() + 240
    while time.time() < deadline and proc.poll() is None:
        path = out / "interface.csv"
        seen = len(read_series(path)["time"]) if path.exists() else 0
        if seen >= 50:
            break
        time.sleep(0.05)
    assert seen >= 50 and proc.poll() is None
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err[-3000:]
    assert "Traceback" not in err
    s = json.loads((out / "summary.json").read_text())
    assert s["interrupted"]
    inter = read_series(out / "interface.csv")
    assert len(inter["time"]) >= seen
    assert np.array_equal(inter["mu"], np.load(out / "interface.npz")["mu"], equal_nan=True)
    from hybrid.rough_sliding import SIZES
    assert 0.0 < s["sliding_distance"] < 0.95 * SIZES["tiny"]["periods"] * s["width"]


# ---------------------------------------------------------------- notebook (tiny)
def test_notebook_tiny(tmp_path, monkeypatch):
    """The notebook top to bottom at the tiny size, in a kernel of this interpreter (the system's
    python3 kernelspec would run /usr/bin/python3 without the venv's SurfaceTopography)."""
    nbformat = pytest.importorskip("nbformat")
    nbclient = pytest.importorskip("nbclient")
    spec = tmp_path / "jupyter" / "kernels" / "rough-friction-venv"
    spec.mkdir(parents=True)
    (spec / "kernel.json").write_text(json.dumps({"argv": [sys.executable, "-m", "ipykernel_launcher", "-f",
                                                           "{connection_file}"],
                                                  "display_name": "venv", "language": "python"}))
    monkeypatch.setenv("JUPYTER_PATH", str(tmp_path / "jupyter"))
    monkeypatch.setenv("PYTHONPATH", str(ROOT))
    nb = nbformat.read(ROOT / "demos" / "rough_friction.ipynb", as_version=4)
    params = [c for c in nb.cells if "parameters" in c.get("metadata", {}).get("tags", [])]
    assert len(params) == 1
    params[0].source = f'size = "tiny"\nout = {str(tmp_path / "nb")!r}\npressure = 20e6\nvelocity = None\n'
    client = nbclient.NotebookClient(nb, timeout=600, kernel_name="rough-friction-venv",
                                     resources={"metadata": {"path": str(ROOT)}})
    client.execute()
    outputs = [o for cell in nb.cells if cell.cell_type == "code" for o in cell.get("outputs", [])]
    assert not [o for o in outputs if o.get("output_type") == "error"]
    assert len([o for o in outputs if "image/png" in o.get("data", {})]) >= 6
    _check_outputs(tmp_path / "nb")


# ---------------------------------------------------------------- sweep (tiny)
def test_sweep_two_pressures_tiny(tmp_path):
    """Two pressures: one table row each (equal to each run's summary), N = p W, and the interface
    CSV readable while the run goes on (rows present mid-run, equal to the in-memory series)."""
    from hybrid.friction_study import SWEEP_COLUMNS, run_sweep

    peeks = []

    def peek(state):
        mon = state["interface_monitor"]
        if state["phase"] == "slide" and mon is not None and len(mon.rows) in (20, 60):
            csv_path = mon.writer.path
            on_disk = read_series(csv_path)
            peeks.append((len(on_disk["mu"]), np.array_equal(on_disk["mu"], mon.series()["mu"], equal_nan=True)))

    res = run_sweep("pressure", [10e6, 40e6], "tiny", tmp_path, callback=peek)
    assert peeks == [(20, True), (60, True)] * 2
    table = read_series(tmp_path / "sweep.csv")
    assert list(table) == list(SWEEP_COLUMNS) and list(table["value"]) == [10e6, 40e6]
    assert (tmp_path / "sweep.png").stat().st_size > 10_000
    for k, p in enumerate((10e6, 40e6)):
        s = json.loads((tmp_path / f"pressure_{p:g}" / "summary.json").read_text())
        assert s["pressure"] == p and table["mu_mean"][k] == s["mu_mean"] and table["wear_rate"][k] == s["wear_rate"]
        assert s["normal_force_mean"] == pytest.approx(p * s["width"], rel=0.2)
        assert res["rows"][k]["archard_K"] == s["archard_K"]
    assert table["normal_force_mean"][1] / table["normal_force_mean"][0] == pytest.approx(4.0, rel=0.2)


# ---------------------------------------------------------------- streamed histories (tiny)
def test_streamed_histories_bound_memory_and_equal_the_in_memory_run(tmp_path):
    """With an output directory the run's histories (ledger, drive, receivers, bond-break log) go
    to files every ``stream_every`` steps: the model never holds more than that many steps of the
    drive or receiver records, the files are readable mid-run, and the result read back from them
    equals, bit for bit, the same run kept in memory."""
    from hybrid import friction_study as F
    from hybrid.streams import read_break_log, read_seismograms
    peak = {"drive": 0, "seismogram": 0, "rows_mid_run": 0}
    out = tmp_path / "streamed"

    def watch(state):
        model = state["model"]
        peak["drive"] = max(peak["drive"], len(model.solid.drive_history(0)["t"]))
        peak["seismogram"] = max(peak["seismogram"], len(model.solid.seismogram()["t"]))
        if state["phase"] == "slide" and not peak["rows_mid_run"] and (out / "seismograms.csv").exists():
            peak["rows_mid_run"] = len(read_seismograms(out)["t"])

    streamed = F.run("tiny", out, frames=0, paraview=False, stream_every=7, callback=watch)
    kept = F.run("tiny", None, frames=0, paraview=False)
    assert 0 < peak["drive"] <= 7 and 0 < peak["seismogram"] <= 7
    assert 0 < peak["rows_mid_run"] < len(kept["drive"]["t"])
    assert np.array_equal(streamed["ledger"], kept["ledger"]) and len(kept["ledger"]) > 100
    assert np.array_equal(streamed["ledger_start"], kept["ledger_start"])
    for key in ("drive", "seismogram", "breaks"):
        assert set(streamed[key]) == set(kept[key]), key
        for name, value in kept[key].items():
            assert np.array_equal(streamed[key][name], value), (key, name)
    assert len(kept["breaks"]["time"]) > 10 and len(kept["drive"]["t"]) > 1000
    assert np.array_equal(read_break_log(out)["energy"], kept["breaks"]["energy"])
