"""Study files (hybrid/study.py, hybrid/study_run.py, meshes/gmsh_file.py): validation errors before
any computation, the geometry checks, and the three example studies of demos/studies/ run small."""
from __future__ import annotations

import dataclasses
import inspect
import math
import subprocess
import sys
import textwrap
import tomllib
from pathlib import Path

import numpy as np
import pytest

from hybrid import study
from hybrid.study import StudyError

ROOT = Path(__file__).resolve().parents[1]
STUDIES = ROOT / "demos" / "studies"


def _data(name: str) -> dict:
    return tomllib.loads((STUDIES / name).read_text())


def _error(data: dict) -> str:
    with pytest.raises(StudyError) as exc:
        study.validate(data, "x.toml")
    return str(exc.value)


# ------------------------------------------------------------------ schema against the API
def _params(obj, skip=()) -> set[str]:
    if dataclasses.is_dataclass(obj):
        names = {f.name for f in dataclasses.fields(obj)}
    else:
        names = set(inspect.signature(obj).parameters) - {"self"}
    return names - set(skip)


def _keys(cls, skip=()) -> set[str]:
    return {f.name for f in dataclasses.fields(cls)} - set(skip)


def test_every_constructor_keyword_is_a_study_key():
    """Each keyword of the API objects a study builds is a key of its schema table."""
    from continuum.loads import PointSource, Ricker, SpringDrive
    from continuum.materials import LinearElastic, WilkinsPlastic
    from continuum.periodic import Periodic
    from continuum.solver import ExplicitSolid
    from discrete.drives import ForceDrive as DForce, SpringDrive as DSpring, VelocityDrive as DVelocity
    from discrete.friction import ContactLaw, RateState
    from discrete.materials import Material
    from discrete.rigid import RigidSurface
    from discrete.simulation import Simulation
    from hybrid.coupling import CoupledModel
    S = study
    checks = [
        (LinearElastic, S.LinearElasticMaterial, ()), (WilkinsPlastic, S.WilkinsMaterial, ()),
        (Material, S.MCAMaterial, ()), (ExplicitSolid.__init__, S.FE, ("tm", "material", "bcs", "sources")),
        (Simulation.__init__, S.MCA, ("packing", "materials")),
        (CoupledModel.__init__, S.Coupling, ("solid", "packing", "materials", "interface", "mca_options", "dt")),
        (SpringDrive, S.BoundaryCondition, ()), (PointSource, S.Source, ()), (Periodic, S.Periodicity, ()),
        (ContactLaw, S.ContactLawTable, ()), (RateState, S.RateStateLaw, ()), (Ricker, S.TimeFunction, ()),
        (RigidSurface.__init__, S.Rigid, ("kind", "geometry", "velocity")),
        (DSpring, S.MCADrive, ("automata",)), (DVelocity, S.MCADrive, ("automata",)),
        (DForce, S.MCADrive, ("automata",)),
    ]
    for api, schema, skip in checks:
        missing = _params(api, skip) - _keys(schema)
        assert not missing, f"{schema.__name__} lacks {sorted(missing)} of {api}"
    assert "dt" in _keys(S.Time) and {"vx", "vy"} <= _keys(S.Rigid)


def test_print_defaults_is_complete_toml():
    text = study.defaults_text()
    data = tomllib.loads(text)
    assert set(data) >= {"study", "geometry", "materials", "fe", "mca", "coupling", "time", "bcs", "sources",
                         "receivers", "contacts", "rigid", "output"}
    for cls in (study.MCAMaterial, study.FE, study.MCA, study.Coupling, study.Rigid, study.Output):
        for f in dataclasses.fields(cls):
            assert f"{f.name} =" in text or f".{f.name}]" in text, (cls.__name__, f.name)
    assert "[Pa]" in text and "one of \"hex\" | \"square\"" in text
    proc = subprocess.run([sys.executable, "-m", "hybrid", "run", "--print-defaults"], capture_output=True,
                          text=True, cwd=ROOT, timeout=120)
    assert proc.returncode == 0 and proc.stdout == text


# ------------------------------------------------------------------ validation errors
def test_unknown_key_suggests_nearest():
    data = _data("lamb_hybrid.toml")
    data["materials"]["rock_mca"]["youngs"] = 1e9
    msg = _error(data)
    assert "x.toml: materials.rock_mca.youngs = 1000000000.0: unknown key; did you mean 'young'?" in msg


def test_wrong_type():
    data = _data("lamb_hybrid.toml")
    data["materials"]["rock"]["E"] = "stiff"
    msg = _error(data)
    assert "x.toml: materials.rock.E = 'stiff': must be a number" in msg


def test_negative_size():
    data = _data("lamb_hybrid.toml")
    data["mca"]["surfaces"][0]["size"] = -1.0
    msg = _error(data)
    assert "x.toml: mca.surfaces[0].size = -1.0: must be > 0 m" in msg


def test_unknown_material_kind():
    data = _data("lamb_hybrid.toml")
    data["materials"]["rock"]["kind"] = "linear-elastic"
    msg = _error(data)
    assert "materials.rock.kind = 'linear-elastic': unknown material kind (did you mean 'linear_elastic'?)" in msg
    assert "allowed: linear_elastic, wilkins_plastic, mca" in msg


def test_bad_choice_and_expression():
    data = _data("lamb_hybrid.toml")
    data["mca"]["surfaces"][0]["lattice"] = "hexagonal"
    data["time"]["duration"] = "=t_final"
    msg = _error(data)
    assert "mca.surfaces[0].lattice = 'hexagonal': not allowed (did you mean 'hex'?)" in msg
    assert "time.duration = '=t_final': bad expression: unknown name 't_final'" in msg


def test_load_names_file(tmp_path):
    p = tmp_path / "s.toml"
    p.write_text("[time]\nduration = -1.0\n")
    with pytest.raises(StudyError) as exc:
        study.load(p)
    assert f"{p}: time.duration = -1.0: must be > 0 s" in str(exc.value)


# ------------------------------------------------------------------ geometry checks
GEO = """
DefineConstant[ d = 1.0, n = 4, gap = 0 ];
Point(1) = {0, -n*d, 0, d}; Point(2) = {n*d, -n*d, 0, d}; Point(3) = {n*d, 0, 0, d}; Point(4) = {0, 0, 0, d};
Point(5) = {n*d, n*d, 0, d}; Point(6) = {0, n*d, 0, d};
Line(1) = {1, 2}; Line(2) = {2, 3}; Line(3) = {3, 4}; Line(4) = {4, 1};
Line(5) = {3, 5}; Line(6) = {5, 6}; Line(7) = {6, 4};
Transfinite Curve{1, 3, 6} = n + 1; Transfinite Curve{2, 4, 5, 7} = n + 1;
Curve Loop(1) = {1, 2, 3, 4}; Plane Surface(1) = {1}; Transfinite Surface{1};
Curve Loop(2) = {-3, 5, 6, 7}; Plane Surface(2) = {2}; Transfinite Surface{2};
Physical Surface("fe") = {1}; Physical Surface("mca") = {2};
Physical Curve("interface") = {3}; Physical Curve("bottom") = {1}; Physical Curve("side") = {2};
Physical Curve("top") = {6};
"""


def _square_study(tmp_path, **changes) -> dict:
    (tmp_path / "sq.geo").write_text(GEO)
    data = {"geometry": {"file": "sq.geo", "parameters": {"d": 1.0, "n": 4}},
            "materials": {"m": {"kind": "linear_elastic", "E": 1e9, "nu": 0.25, "rho": 1000.0},
                          "a": {"kind": "mca", "density": 1000.0, "young": 1e9, "poisson": 0.25}},
            "fe": {"surfaces": ["fe"], "material": "m"},
            "mca": {"surfaces": [{"name": "mca", "material": "a", "size": 1.0, "lattice": "square"}]},
            "coupling": {"interfaces": ["interface"]}, "time": {"duration": 1e-4},
            "bcs": [{"kind": "fixed", "group": "bottom"}]}
    for k, v in changes.items():
        study.set_path(data, k, v)
    return data


def _build_error(tmp_path, data) -> str:
    from hybrid import study_run
    from meshes.gmsh_file import GeometryError
    s = study.validate(data, "sq.toml")
    with pytest.raises((GeometryError, StudyError)) as exc:
        study_run.build(s, tmp_path)
    return str(exc.value)


def test_square_study_builds_and_couples(tmp_path):
    """Triangles and transfinite quadrilaterals (Recombine) of the same file both build: automata on
    every interface node, the carved square lattice fills the MCA square (boundary included)."""
    from hybrid import study_run
    for recombine in (False, True):
        geo = GEO + ("Recombine Surface{1, 2};\n" if recombine else "")
        (tmp_path / "sq.geo").write_text(geo)
        data = _square_study(tmp_path)
        (tmp_path / "sq.geo").write_text(geo)
        built = study_run.build(study.validate(data, "sq.toml"), tmp_path)
        assert built.info["cell"] == ("quadrilateral" if recombine else "triangle")
        assert built.solid.element == ("q1" if recombine else "p1")
        assert built.info["automata"] == 25
        assert len(built.model.map.node_automata) == 5


def test_msh_file_builds_like_geo(tmp_path):
    """The same square written as a .msh (meshed by gmsh in a subprocess) gives the same model."""
    from hybrid import study_run
    (tmp_path / "sq.geo").write_text(GEO)
    code = (f"import gmsh; gmsh.initialize(); gmsh.option.setNumber('General.Terminal', 0); "
            f"gmsh.open({str(tmp_path / 'sq.geo')!r}); gmsh.model.mesh.generate(2); "
            f"gmsh.write({str(tmp_path / 'sq.msh')!r})")
    subprocess.run([sys.executable, "-c", code], check=True, timeout=120)
    data = _square_study(tmp_path, **{"geometry.file": "sq.msh", "geometry.parameters": {}})
    built = study_run.build(study.validate(data, "sq.toml"), tmp_path)
    assert built.info["automata"] == 25 and len(built.model.map.node_automata) == 5
    assert built.info["fe_cells"] == 32


def test_missing_group_lists_present(tmp_path):
    msg = _build_error(tmp_path, _square_study(tmp_path, **{"bcs": [{"kind": "fixed", "group": "botom"}]}))
    assert "missing from the file: 'botom' (curve)" in msg
    assert "present: bottom (curve), fe (surface), interface (curve), mca (surface), side (curve), top (curve)" in msg


def test_interface_not_between_fe_and_mca(tmp_path):
    msg = _build_error(tmp_path, _square_study(tmp_path, **{"coupling.interfaces": ["interface", "bottom"]}))
    assert "interface curve 'bottom' does not separate an FE from an MCA surface: it borders ['fe']" in msg


def test_mca_surface_without_interface(tmp_path):
    msg = _build_error(tmp_path, _square_study(tmp_path, **{"coupling.interfaces": []}))
    assert "MCA surface 'mca' has no interface to any FE surface" in msg


def test_incommensurate_interface_step(tmp_path):
    msg = _build_error(tmp_path, _square_study(tmp_path, **{"mca.surfaces": [
        {"name": "mca", "material": "a", "size": 0.3, "lattice": "square"}]}))
    assert "mesh step along interface 'interface' not commensurate with the automaton size: step 1 m" in msg
    assert "automaton size 0.3 m, ratio 3.3333" in msg


# ------------------------------------------------------------------ the example studies, small
LAMB_SIZE = 8


@pytest.fixture(scope="module")
def lamb_one_rank(tmp_path_factory):
    from hybrid import study_run
    out = tmp_path_factory.mktemp("lamb1")
    s, base = study.load(STUDIES / "lamb_hybrid.toml", {"study.variables.size": LAMB_SIZE})
    res = study_run.run(s, base, out)
    return s, res, out


def test_lamb_study_p_arrival(lamb_one_rank):
    """P onsets (10% of the P-window peak of u_x, continuum.verification.lamb_picks) at 2 and 3 S
    wavelengths on each side fit a speed within 5% of c_p = sqrt(3) c_s (8 automata per S
    wavelength: the pick and the lattice dispersion; measured -3.2% FE, -0.8% MCA); the ledger is
    finite and the source did work."""
    from continuum.verification import ROCK, lamb_picks
    s, res, out = lamb_one_rank
    v = s.study.variables
    seis = np.load(out / "seismograms.npz")
    t, u = seis["t"], seis["u"]
    offsets = np.array([2.0, 3.0]) * LAMB_SIZE * v["d"]
    assert np.allclose(np.abs(seis["points"][:, 0]), np.tile(offsets, 2))
    for rows, sign in (([0, 1], -1.0), ([2, 3], 1.0)):
        picks = lamb_picks(t, offsets, sign * u[rows, :, 0], -u[rows, :, 1], v["f0"], ROCK, v["c_r"])
        assert abs(picks["c_p"] / ROCK.c_p - 1.0) < 0.05, picks
    ledger = np.loadtxt(out / "ledger.csv", delimiter=",", skiprows=1)
    assert np.all(np.isfinite(ledger)) and ledger[-1, 4] > 0


@pytest.mark.mpi
def test_lamb_study_two_ranks_equal_one(lamb_one_rank, tmp_path):
    """The Lamb study on 2 ranks gives the 1-rank seismograms (both domains) up to the round-off of
    the absolute automaton coordinates, as tests/test_hybrid.py's main-demo check: 8 ulp of the
    model's extent in u (1.1e-13 m here, about 1.6e-9 of the peak; measured 1.1e-14 m), 8 ulp / dt in v.
    The 2-rank run checkpoints at its middle; that checkpoint restarted on 1 rank continues the
    streamed files (the first half restored from the checkpoint) to the same tolerance."""
    from continuum.verification import mpirun
    from hybrid import study_run
    from hybrid.streams import read_seismograms
    s, res, out = lamb_one_rank
    every = res["steps"] // 2
    code = textwrap.dedent(f"""
        from hybrid import study, study_run
        s, base = study.load({str(STUDIES / 'lamb_hybrid.toml')!r}, {{"study.variables.size": {LAMB_SIZE}}})
        study_run.run(s, base, __import__("pathlib").Path({str(tmp_path)!r}), checkpoint_every={every})
    """)
    proc = mpirun(2, code, timeout=900)
    assert proc.returncode == 0, proc.stderr[-3000:]
    middle = tmp_path / "checkpoints" / f"step_{every:08d}.h5"
    study_run.run(s, STUDIES, tmp_path / "restarted", restart=middle)
    one = np.load(out / "seismograms.npz")
    v = s.study.variables
    ulp = np.spacing(math.hypot(v["half_width"], (v["rows"] - 1) * 0.8660254037844386 * v["d"]))
    dt = one["t"][1] - one["t"][0]
    assert np.abs(one["u"]).max() > 1e6 * ulp
    for two in (np.load(tmp_path / "seismograms.npz"), read_seismograms(tmp_path / "restarted")):
        assert one["u"].shape == two["u"].shape
        np.testing.assert_array_equal(one["t"], two["t"])
        assert np.max(np.abs(one["u"] - two["u"])) <= 8 * ulp
        assert np.max(np.abs(one["v"] - two["v"])) <= 8 * ulp / dt
    assert '"ranks": 2' in (tmp_path / "summary.json").read_text()
    led1 = np.loadtxt(out / "ledger.csv", delimiter=",", skiprows=1)
    led2 = np.loadtxt(tmp_path / "restarted" / "ledger.csv", delimiter=",", skiprows=1)
    assert led1.shape == led2.shape and np.array_equal(led1[:, 0], led2[:, 0])
    assert np.max(np.abs(led1[:, 1:] - led2[:, 1:])) <= 1e-10 * np.abs(led1[:, 1:]).max()


def test_mca_parallel_is_validated():
    """coupling.mca_parallel: a misspelt value names the allowed ones; "distributed" refuses what
    DistributedCoupledModel does not support before anything is built."""
    data = _data("lamb_hybrid.toml")
    data["coupling"]["mca_parallel"] = "distribute"
    msg = _error(data)
    assert "x.toml: coupling.mca_parallel = 'distribute': not allowed" in msg
    assert "allowed: 'rank0', 'distributed'" in msg
    data["coupling"].update(mca_parallel="distributed", substeps=2, subcycling="respa")
    data["output"]["automata_every"] = 5
    msg = _error(data)
    assert ("x.toml: coupling.subcycling = 'respa': must be \"band\" with substeps = 2 (not supported with "
            "coupling.mca_parallel = \"distributed\"") in msg
    assert "x.toml: output.automata_every = 5: must be 0 (automata output is not supported" in msg
    data["coupling"]["subcycling"], data["output"]["automata_every"] = "band", 0
    assert study.validate(data, "x.toml").coupling.mca_parallel == "distributed"


@pytest.mark.mpi
def test_lamb_study_distributed_mca_two_ranks(lamb_one_rank, tmp_path):
    """The Lamb study with coupling.mca_parallel = "distributed" on 2 ranks (DistributedCoupledModel):
    its ledger and seismograms equal the 1-rank rank-0-MCA run within 1e-12 relative (max |a - b| /
    max |a| per energy column and per field; the total, a balance residual 1e-6 of the energies, over
    the largest energy column); summary.json's MCA mass is the whole MCA's. Measured: ledger 4e-17 to
    3.4e-15, seismograms 2.5e-15 to 6.3e-15 over 146 runs (DOLFINx 0.5's partition varies from run to
    run); before receivers went to the rank whose cell holds them (continuum.receivers.locate), 2 of
    73 partitions put the far FE receiver 1.0e-11 off."""
    from continuum.verification import mpirun
    s, res, out = lamb_one_rank
    code = textwrap.dedent(f"""
        import numpy as np
        from mpi4py import MPI
        from hybrid import study, study_run
        s, base = study.load({str(STUDIES / 'lamb_hybrid.toml')!r},
                             {{"study.variables.size": {LAMB_SIZE}, "coupling.mca_parallel": "distributed"}})
        res = study_run.run(s, base, __import__("pathlib").Path({str(tmp_path / 'two')!r}))
        if MPI.COMM_WORLD.rank == 0:
            np.savez({str(tmp_path / 'two.npz')!r}, ledger=res["ledger"], u=res["seismogram"]["u"],
                     v=res["seismogram"]["v"], model=type(res["built"].model).__name__)
    """)
    proc = mpirun(2, code, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    two = np.load(tmp_path / "two.npz")
    assert str(two["model"]) == "DistributedCoupledModel"
    one = res["ledger"]
    assert one.shape == two["ledger"].shape and len(one) > 10
    np.testing.assert_array_equal(one[:, 0], two["ledger"][:, 0])
    energy_scale = np.max(np.abs(one[:, 1:5]))
    measured = {}
    for c in range(1, one.shape[1]):
        scale = np.max(np.abs(one[:, c])) if c < 5 else energy_scale
        measured[c] = np.max(np.abs(one[:, c] - two["ledger"][:, c])) / scale
        assert measured[c] <= 1e-12, (c, measured)
    where = {}
    for key in ("u", "v"):
        a = res["seismogram"][key]
        diff = np.abs(a - two[key])
        measured[key] = np.max(diff) / np.max(np.abs(a))
        where[key] = tuple(int(i) for i in np.unravel_index(np.argmax(diff), diff.shape))
    print("lamb study, distributed on 2 ranks vs rank-0 MCA on 1:", measured, "largest at (receiver, sample, "
          "component):", where)
    for key in ("u", "v"):
        assert measured[key] <= 1e-12, (key, measured, where)
    import json
    mass = [json.loads((d / "summary.json").read_text())["mca_mass"] for d in (out, tmp_path / "two")]
    assert mass[0] == mass[1] > 0


def test_hertz_study_half_width():
    """Rigid cylinder on the MCA layer (size = a / d = 5): the contact half-width (half the span of
    the automata in contact + d/2) within 10% of Hertz's a = sqrt(4 P R / (pi E*)) at the measured
    final load P (bound: the count resolves the edge to about d/2 = 10% of a; measured -0.3%), and
    P within 50% of the target load (the study presses at a fixed speed, no force control)."""
    from hybrid import study_run
    s, base = study.load(STUDIES / "hertz_contact.toml", {"study.variables.size": 5.0})
    res = study_run.run(s, base, None)
    v, built = s.study.variables, res["built"]
    cyl, aut = built.rigid[0], built.sim.aut
    load = float(cyl.contact_force[1])
    a_hertz = math.sqrt(4.0 * load * v["R"] / (math.pi * v["E_star"]))
    touching = cyl.cand[cyl.in_contact()]
    x = aut.x[touching, 0] - (cyl.geom[0] + cyl.offset[0])
    a_count = 0.5 * (np.ptp(x) + v["d"])
    assert abs(a_count / a_hertz - 1.0) < 0.10, (a_count, a_hertz)
    assert abs(load / v["P"] - 1.0) < 0.5, (load, v["P"])
    assert 2.0 * a_hertz / v["d"] >= 8


def test_rough_sliding_study_conserves_automata(tmp_path):
    """Rough sliding at 16 columns: every automaton kept (count and mass exact), the drive pulls
    (positive mean reaction while sliding; the instantaneous one
    oscillates with the stick-slip), the ledger finite and balanced within 5% of the external work
    over the short slide."""
    from hybrid import study_run
    s, base = study.load(STUDIES / "rough_sliding.toml", {"study.variables.size": 16, "study.variables.layer_rows": 5,
                                                          "study.variables.slider_rows": 6, "study.variables.fe_d": 4})
    built = study_run.build(s, base)
    n0, m0 = len(built.sim.aut), float(built.sim.aut.mass.sum())
    assert set(int(b) for b in built.sim.aut.body) == {0, 1}
    res = study_run.run(s, base, tmp_path)
    sim = res["built"].sim
    assert len(sim.aut) == n0 and abs(float(sim.aut.mass.sum()) - m0) <= 1e-12 * m0
    ledger = np.loadtxt(tmp_path / "ledger.csv", delimiter=",", skiprows=1)
    assert np.all(np.isfinite(ledger))
    work = ledger[-1, 4]
    assert work > 0 and abs(ledger[-1, 5] - ledger[0, 5]) < 0.05 * work
    from discrete.series import read_series
    drive = read_series(tmp_path / "spring_top.csv")
    assert len(drive["t"]) == res["steps"]
    sliding = drive["x_d"] > 0.0
    assert np.any(sliding) and np.mean(drive["force"][sliding]) > 0     # friction resists on average (stick-slip)


# ------------------------------------------------------------------ run loop features on the square
def test_square_outputs_and_mca_conditions(tmp_path):
    """Outputs at their intervals (ledger, seismograms of an FE and an MCA receiver, XDMF fields,
    automata VTU/PVD, summary), an mca_fixed curve holding its automata at rest, sub-steps passed."""
    import json
    from hybrid import study_run
    data = _square_study(tmp_path, **{
        "bcs": [{"kind": "fixed", "group": "bottom"}, {"kind": "mca_fixed", "group": "top"},
                {"kind": "velocity", "group": "side", "component": 0, "value": {"kind": "ramp", "value": 0.1,
                                                                                 "ramp": 1e-3}}],
        "receivers.points": [[2.0, -2.0], [2.0, 2.0]],
        "output": {"ledger_every": 2, "fields_every": 3, "automata_every": 3}, "time.duration": 3e-3})
    s = study.validate(data, "sq.toml")
    res = study_run.run(s, tmp_path, tmp_path / "out")
    out = tmp_path / "out"
    n = res["steps"]
    assert n == math.ceil(3e-3 / res["dt"] - 1e-9) and n >= 6
    for name in ("ledger.csv", "seismograms.npz", "fields.xdmf", "fields.h5", "mca.xdmf", "mca.h5",
                 "summary.json"):
        assert (out / name).exists(), name
    import h5py
    with h5py.File(out / "mca.h5", "r") as h5:
        assert len([g for g in h5 if g.startswith("step_")]) == n // 3
    ledger = np.loadtxt(out / "ledger.csv", delimiter=",", skiprows=1)
    assert len(ledger) == (n + 1) // 2
    seis = np.load(out / "seismograms.npz")
    assert seis["u"].shape == (2, n, 2) and np.abs(seis["u"]).max() > 0
    sim = res["built"].sim
    top = np.flatnonzero(np.isclose(sim.packing.centres[:, 1], 4.0))
    assert len(top) == 5 and np.all(sim.aut.v[top] == 0.0) and np.allclose(sim.aut.x[top], sim.packing.centres[top])
    assert json.loads((out / "summary.json").read_text())["automata"] == 25
    s2 = study.validate(_square_study(tmp_path, **{"coupling.substeps": 2}), "sq.toml")
    assert study_run.build(s2, tmp_path).model.substeps == 2


def test_profile_file_carves(tmp_path):
    """A two-column profile file h(x) = 1 + x/2 (side top) keeps the square sites with y <= h(x)."""
    from hybrid import study_run
    np.savetxt(tmp_path / "h.txt", np.array([[0.0, 1.0], [4.0, 3.0]]))
    data = _square_study(tmp_path, **{"mca.surfaces": [
        {"name": "mca", "material": "a", "size": 1.0, "lattice": "square",
         "profile": {"side": "top", "file": "h.txt"}}]})
    built = study_run.build(study.validate(data, "sq.toml"), tmp_path)
    c = built.sim.packing.centres
    assert len(c) == 2 + 2 + 3 + 3 + 4 and np.all(c[:, 1] <= 1.0 + c[:, 0] / 2 + 1e-9)


def test_checkpoint_flags_write_and_restart(tmp_path):
    """--checkpoint-every N writes OUT/checkpoints/step_{n:08d}.h5 every N steps (their step and time
    attributes those of the run), and --restart from the last one runs the remaining steps to the same
    end time."""
    from hybrid import study_run
    from hybrid.checkpoint import checkpoint_info
    s = study.validate(_square_study(tmp_path, **{"time.duration": 3e-3}), "sq.toml")
    res = study_run.run(s, tmp_path, tmp_path / "out", checkpoint_every=3)
    n = res["steps"]
    files = sorted((tmp_path / "out" / "checkpoints").glob("step_*.h5"))
    assert [int(f.stem[5:]) for f in files] == list(range(3, n + 1, 3))
    info = checkpoint_info(files[-1])
    assert info["step"] == 3 * len(files) and info["time"] == pytest.approx(3 * len(files) * res["dt"], rel=1e-12)
    res2 = study_run.run(s, tmp_path, tmp_path / "out2", restart=files[-1])
    assert res2["steps"] == n - 3 * len(files)
    assert res2["t"] == pytest.approx(res["t"], rel=1e-12)


def test_rank0_study_checkpoint_restarts_with_the_distributed_mca(tmp_path):
    """A checkpoint of the square study (MCA on rank 0, its top pushed down) restarted with
    coupling.mca_parallel = "distributed" (DistributedCoupledModel, the same state layout) ends with
    the uninterrupted run's ledger bitwise (one rank: the two models' steps are bitwise alike)."""
    from hybrid import study_run
    from hybrid.distributed_coupling import DistributedCoupledModel
    push = {"time.duration": 3e-3, "output.ledger_every": 1,
            "bcs": [{"kind": "fixed", "group": "bottom"},
                    {"kind": "mca_velocity", "group": "top", "component": 1, "value": {"value": -0.1}}]}
    s = study.validate(_square_study(tmp_path, **push), "sq.toml")
    res = study_run.run(s, tmp_path, tmp_path / "out", checkpoint_every=4)
    files = sorted((tmp_path / "out" / "checkpoints").glob("step_*.h5"))
    dist = study.validate(_square_study(tmp_path, **push, **{"coupling.mca_parallel": "distributed"}), "sq.toml")
    res2 = study_run.run(dist, tmp_path, tmp_path / "out2", restart=files[0])
    assert isinstance(res2["built"].model, DistributedCoupledModel)
    assert res2["steps"] == res["steps"] - 4 and res["steps"] > 8
    assert np.abs(res["ledger"][:, 1]).max() > 0
    np.testing.assert_array_equal(res["ledger"], res2["ledger"])


def test_builder_fe_only_study(tmp_path):
    """A builder geometry (FE only): a block pressed on its top by a ramped traction over a fixed
    bottom; [time].dt is the FE step and the ledger balances (total within 2% of the work)."""
    from hybrid import study_run
    data = {"geometry": {"builder": "rectangle", "arguments": {"lx": 1.0, "ly": 1.0, "h": 0.25}},
            "materials": {"m": {"kind": "linear_elastic", "E": 1e9, "nu": 0.25, "rho": 1000.0}},
            "fe": {"surfaces": ["domain"], "material": "m"}, "time": {"duration": 5e-3, "dt": 5e-5},
            "bcs": [{"kind": "fixed", "group": "bottom"},
                    {"kind": "traction", "group": "top", "vector": [0.0, -1e6],
                     "value": {"kind": "ramp", "value": 1.0, "ramp": 2e-3}}],
            "output": {"ledger_every": 1}}
    res = study_run.run(study.validate(data, "fe.toml"), tmp_path, tmp_path / "out")
    assert res["dt"] == 5e-5 and res["steps"] == 100 and res["built"].sim is None
    led = np.loadtxt(tmp_path / "out" / "ledger.csv", delimiter=",", skiprows=1)
    work = led[-1, 6]
    assert work > 0 and abs(led[-1, -1] - led[0, -1]) < 0.02 * work


def test_cli_invalid_study_exit_code(tmp_path):
    p = tmp_path / "bad.toml"
    p.write_text('[time]\nduration = 1.0\n[fe]\nmaterial = "m"\nsurfacs = ["a"]\n')
    proc = subprocess.run([sys.executable, "-m", "hybrid", "run", str(p), "--out", str(tmp_path / "o")],
                          capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert proc.returncode == 2
    assert f"{p}: fe.surfacs = ['a']: unknown key; did you mean 'surfaces'?" in proc.stderr
    assert not (tmp_path / "o").exists()


def test_lamb_study_restart_equals_uninterrupted(lamb_one_rank, tmp_path):
    """`--checkpoint-every` / `--restart` with hybrid/checkpoint.py: the Lamb study run to its end in
    one go, and restarted from its middle checkpoint, give bitwise-equal seismograms (both domains)
    and energy ledgers, and byte-identical streamed files (one rank)."""
    from hybrid import study_run
    s, res, out = lamb_one_rank
    n = res["steps"]
    every = n // 2
    first = study_run.run(s, STUDIES, tmp_path / "a", checkpoint_every=every)
    middle = tmp_path / "a" / "checkpoints" / f"step_{every:08d}.h5"
    assert middle.exists()
    second = study_run.run(s, STUDIES, tmp_path / "b", restart=middle)
    assert second["steps"] == n - every and second["t"] == first["t"]
    for key in ("u", "v"):
        assert np.array_equal(first["seismogram"][key], second["seismogram"][key])
        assert np.array_equal(first["seismogram"][key], res["seismogram"][key])
    assert np.array_equal(first["ledger"], second["ledger"])
    for name in ("ledger.csv", "seismograms.csv", "receivers.csv"):
        assert (tmp_path / "a" / name).read_bytes() == (tmp_path / "b" / name).read_bytes(), name


# ------------------------------------------------------------------ MCA drives
def test_mca_drive_validation_errors():
    data = _data("lamb_hybrid.toml")
    data["mca_drives"] = [{"kind": "spring", "group": "x", "body": 0, "velocity": {"value": 1.0}},
                          {"kind": "velocity", "body": 0, "stiffness": 1.0},
                          {"kind": "force", "surface": "wheel", "pressure": {"value": 1.0}, "force": [1.0, 0.0]},
                          {"kind": "sprung", "body": 0}]
    msg = _error(data)
    assert "x.toml: mca_drives[3].kind = 'sprung': not allowed (did you mean 'spring'?); allowed: 'spring', " \
           "'velocity', 'force'" in msg
    data["mca_drives"] = data["mca_drives"][:3]
    msg = _error(data)
    assert "mca_drives[0].group = ['body', 'group']: give exactly one target: body, group" in msg
    assert "mca_drives[0].stiffness = None: a spring drive needs stiffness and velocity" in msg
    assert "mca_drives[1].vx = None: a velocity drive needs vx or vy" in msg
    assert "mca_drives[1].stiffness = 1.0: not used by a velocity drive" in msg
    assert "mca_drives[2].surface = 'wheel': not a [[rigid]] name; defined: none" in msg
    assert "mca_drives[2].force = [1.0, 0.0]: a force drive needs exactly one of force and pressure" in msg
    assert "[[mca_drives]]" in study.defaults_text()


def test_mca_spring_drive_reaction_and_ledger(tmp_path):
    """An [[mca_drives]] spring on the automata of the top curve of the square study (point moving
    up at V, k = 2e8 N/m per m) pulls with k (V t - s_G), s_G the mass-weighted mean displacement of
    the group measured from the automata positions (before each step; within 1e-9 of the force),
    the force grows while the block stretches, the drive's CSV holds it (R_y of a step = k x the extension
    after the step before), and the ledger balances
    within 2% of the external work."""
    from hybrid import study_run
    k, V = 2e8, 0.05
    data = _square_study(tmp_path, **{
        "mca_drives": [{"kind": "spring", "name": "pull", "group": "top", "stiffness": k, "direction": [0.0, 1.0],
                        "velocity": {"kind": "constant", "value": V}}],
        "output": {"ledger_every": 1, "drives_every": 1}, "time.duration": 2e-3})
    s = study.validate(data, "sq.toml")
    built = study_run.build(s, tmp_path)
    sim, (drive,) = built.sim, built.drives
    idx = sim.groups["top"]
    assert len(idx) == 5 and np.allclose(sim.aut.x[idx, 1], 4.0)
    m = sim.aut.mass[idx] / sim.aut.mass[idx].sum()
    y0 = sim.aut.x[idx, 1].copy()
    worst = 0.0
    for _ in range(60):
        expected = k * (V * built.model.t - m @ (sim.aut.x[idx, 1] - y0))
        built.model.step()
        worst = max(worst, abs(drive.reaction - expected) / abs(expected) if expected else abs(drive.reaction))
    assert worst < 1e-9 and drive.reaction > 0
    res = study_run.run(s, tmp_path, tmp_path / "out")
    rows = np.loadtxt(tmp_path / "out" / "drive_pull.csv", delimiter=",", skiprows=1)
    assert rows.shape == (res["steps"], 4) and np.all(rows[:, 1] == 0.0)
    assert np.allclose(rows[1:, 2], k * rows[:-1, 3], rtol=1e-9)     # force of step n+1: extension after n
    assert rows[-1, 2] > rows[len(rows) // 2, 2] > 0
    led = np.loadtxt(tmp_path / "out" / "ledger.csv", delimiter=",", skiprows=1)
    work = led[-1, 4]
    assert work > 0 and abs(led[-1, 5] - led[0, 5]) < 0.02 * work


# ------------------------------------------------------------------ random packing of a gmsh surface
def test_random_packing_surface_builds_couples_and_runs(tmp_path):
    """``lattice = "random"`` fills the MCA square of the gmsh file with a random dense packing
    (discrete.packing.random_fill, seed from the study: the same automata twice): automata on every
    interface node (the coupling map holds 5 nodes), none closer than d (up to the round-off of the
    gmsh node coordinates the boundary points sit on), the engine's clipped cells
    adding up to the square's area within one hexagonal cell per corner, and a short coupled run
    pushing the side stays finite with the ledger balanced within 2% of the work; keys that do not
    apply to a random packing are refused."""
    from scipy.spatial import cKDTree
    from hybrid import study_run
    surf = {"name": "mca", "material": "a", "size": 1.0, "lattice": "random", "seed": 4}
    data = _square_study(tmp_path, **{"mca.surfaces": [surf], "output": {"ledger_every": 1}, "time.duration": 3e-3,
                                      "bcs": [{"kind": "fixed", "group": "bottom"},
                                              {"kind": "velocity", "group": "side", "component": 0,
                                               "value": {"kind": "ramp", "value": 0.5, "ramp": 1e-3}}]})
    s = study.validate(data, "sq.toml")
    built = study_run.build(s, tmp_path)
    pk = built.sim.packing
    assert pk.kind == "random" and len(built.model.map.node_automata) == 5
    assert np.array_equal(pk.centres, study_run.build(s, tmp_path).sim.packing.centres)
    assert len(cKDTree(pk.centres).query_pairs(1.0 - 1e-9)) == 0     # gmsh node coordinates: 1e-12 round-off
    assert abs(built.sim.aut.area.sum() / 16.0 - 1.0) < 4 * 0.5 * math.sqrt(3) / 16.0
    res = study_run.run(s, tmp_path, tmp_path / "out")
    led = np.loadtxt(tmp_path / "out" / "ledger.csv", delimiter=",", skiprows=1)
    assert np.all(np.isfinite(led)) and led[-1, 4] > 0 and abs(led[-1, 5] - led[0, 5]) < 0.02 * led[-1, 4]
    bad = dict(surf, periodic_x=True, origin=[0.0, 0.0])
    msg = _error(_square_study(tmp_path, **{"mca.surfaces": [bad]}))
    assert "mca.surfaces[0].periodic_x = True: a random packing is not periodic" in msg
    assert "mca.surfaces[0].origin = [0.0, 0.0]: not used by a random packing" in msg


def test_mca_drive_restart_equals_uninterrupted(tmp_path):
    """A study with an [[mca_drives]] spring (its point position, work and dissipation are drive
    state in the checkpoint): run to the end in one go and restarted from its middle checkpoint,
    the drive's reaction history (the part before the checkpoint restored from it), the streamed
    files and the automata positions are bitwise equal (one rank)."""
    from hybrid import study_run
    data = _square_study(tmp_path, **{
        "mca_drives": [{"kind": "spring", "name": "pull", "group": "top", "stiffness": 2e8, "damping": 1e3,
                        "direction": [0.3, 1.0], "velocity": {"kind": "ramp", "value": 0.05, "ramp": 1e-3}}],
        "output": {"ledger_every": 1, "drives_every": 1}, "time.duration": 2e-3})
    s = study.validate(data, "sq.toml")
    first = study_run.run(s, tmp_path, tmp_path / "a", checkpoint_every=4)
    n = first["steps"]
    files = sorted((tmp_path / "a" / "checkpoints").glob("step_*.h5"))
    middle = files[len(files) // 2]
    second = study_run.run(s, tmp_path, tmp_path / "b", restart=middle)
    k = n - second["steps"]
    assert 0 < k < n and second["t"] == first["t"]
    assert len(first["drives"][0]) == n and np.array_equal(first["drives"][0], second["drives"][0])
    for name in ("ledger.csv", "drive_pull.csv"):
        assert (tmp_path / "a" / name).read_bytes() == (tmp_path / "b" / name).read_bytes(), name
    assert np.array_equal(first["built"].sim.aut.x, second["built"].sim.aut.x)
    assert first["drives"][0][-1, 2] > 0


@pytest.mark.mpi
def test_random_packing_and_drive_two_ranks_equal_one(tmp_path):
    """The square study with a random MCA packing and an MCA spring drive on 2 ranks gives the
    1-rank drive history exactly (the MCA is advanced on rank 0 from the same packing: the fill
    is deterministic per seed) and the seismograms within 1e-12 of their peak (measured 1.3e-19)."""
    from continuum.verification import mpirun
    from hybrid import study_run
    surf = {"name": "mca", "material": "a", "size": 1.0, "lattice": "random", "seed": 4}
    data = _square_study(tmp_path, **{
        "mca.surfaces": [surf], "time.duration": 3e-3, "receivers.points": [[2.0, -2.0], [2.0, 2.0]],
        "mca_drives": [{"kind": "spring", "name": "pull", "group": "top", "stiffness": 2e8,
                        "direction": [0.0, 1.0], "velocity": {"kind": "constant", "value": 0.05}}],
        "output": {"ledger_every": 1, "drives_every": 1}})
    one = study_run.run(study.validate(data, "sq.toml"), tmp_path, tmp_path / "one")
    code = textwrap.dedent(f"""
        from pathlib import Path
        from hybrid import study, study_run
        study_run.run(study.validate({data!r}, "sq.toml"), Path({str(tmp_path)!r}), Path({str(tmp_path / 'two')!r}))
    """)
    proc = mpirun(2, code, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    rows = [np.loadtxt(tmp_path / o / "drive_pull.csv", delimiter=",", skiprows=1) for o in ("one", "two")]
    assert rows[0].shape == (one["steps"], 4) and np.array_equal(rows[0], rows[1])
    u1, u2 = one["seismogram"]["u"], np.load(tmp_path / "two" / "seismograms.npz")["u"]
    assert np.abs(u1).max() > 0 and np.max(np.abs(u1 - u2)) <= 1e-12 * np.abs(u1).max()


GEO_PART = """
DefineConstant[ d = 1.0 ];
Point(1) = {0, -4, 0, d}; Point(2) = {4, -4, 0, d}; Point(3) = {4, 0, 0, d}; Point(4) = {0, 0, 0, d};
Point(5) = {5.5, 0, 0, d}; Point(6) = {5.5, 4, 0, d}; Point(7) = {0, 4, 0, d};
Line(1) = {1, 2}; Line(2) = {2, 3}; Line(3) = {3, 4}; Line(4) = {4, 1};
Line(5) = {3, 5}; Line(6) = {5, 6}; Line(7) = {6, 7}; Line(8) = {7, 4};
Transfinite Curve{1, 2, 3, 4} = 5;
Curve Loop(1) = {1, 2, 3, 4}; Plane Surface(1) = {1}; Transfinite Surface{1};
Curve Loop(2) = {-3, 5, 6, 7, 8}; Plane Surface(2) = {2};
Physical Surface("fe") = {1}; Physical Surface("mca") = {2};
Physical Curve("interface") = {3}; Physical Curve("bottom") = {1};
"""


def test_random_packing_anchored_on_a_partial_interface(tmp_path):
    """The interface covers only part of a straight edge of the random MCA surface (total length
    5.5 d, not a whole number of d): the interface's FE nodes anchor the boundary points, so every
    interface node carries an automaton and the model couples (5 nodes)."""
    from hybrid import study_run
    (tmp_path / "part.geo").write_text(GEO_PART)
    data = _square_study(tmp_path, **{"geometry": {"file": "part.geo"},
                                      "mca.surfaces": [{"name": "mca", "material": "a", "size": 1.0,
                                                        "lattice": "random", "seed": 1}]})
    built = study_run.build(study.validate(data, "part.toml"), tmp_path)
    c = built.sim.packing.centres
    for x in range(5):
        assert np.min(np.hypot(c[:, 0] - x, c[:, 1])) < 1e-9
    assert len(built.model.map.node_automata) == 5


# ------------------------------------------------------------------ streamed time series
def test_streams_bound_memory_and_match_in_memory_records(tmp_path):
    """hybrid/streams.py on the coupled square (an FE and an MCA receiver, ledger every step):
    with flush_every = 3 the model never holds more than 3 steps of history, the files are readable
    mid-run with every row of the drained steps, and at the end they equal, bit for bit, the
    records of the same run kept in memory."""
    from discrete.series import read_series
    from hybrid import study_run
    from hybrid.streams import RunStreams, read_seismograms
    data = _square_study(tmp_path, **{"bcs": [{"kind": "fixed", "group": "bottom"},
                                              {"kind": "velocity", "group": "side", "component": 0,
                                               "value": {"kind": "ramp", "value": 0.1, "ramp": 1e-3}}],
                                      "receivers.points": [[2.0, -2.0], [2.0, 2.0]]})
    s = study.validate(data, "sq.toml")
    columns = ("t", "kinetic", "elastic", "dissipated", "external_work", "total")
    kept, streamed = study_run.build(s, tmp_path).model, study_run.build(s, tmp_path).model
    out = tmp_path / "series"
    streams = RunStreams(out, streamed, ledger_columns=columns, seismograms=True, flush_every=3)
    n = 11
    for k in range(1, n + 1):
        for m in (kept, streamed):
            m.step(record_energy=True)
        streams.step_done()
        assert len(streamed.ledger) < 3 and len(streamed.solid.seismogram()["t"]) < 3
        assert len(read_series(out / "ledger.csv")["t"]) == 3 * (k // 3)
        assert len(read_seismograms(out)["t"]) == 3 * (k // 3)
    streams.close()
    ledger = read_series(out / "ledger.csv")
    assert np.array_equal(np.column_stack([ledger[c] for c in columns]), kept.energy_array())
    seis, ref = read_seismograms(out), kept.seismogram()
    assert seis["u"].shape == (2, n, 2) and np.abs(seis["u"][1]).max() > 0
    for key in ("t", "points", "u", "v"):
        assert np.array_equal(seis[key], ref[key]), key
    npz = np.load(out / "seismograms.npz")
    assert np.array_equal(npz["u"], ref["u"])


def test_series_writer_append_checks_columns(tmp_path):
    """SeriesWriter(append=True) continues a file with the same columns and refuses other ones."""
    from discrete.series import SeriesWriter, read_series
    with SeriesWriter(tmp_path / "a.csv", ("t", "x"), npz=False) as w:
        w.write((0.0, 0.1))
    with SeriesWriter(tmp_path / "a.csv", ("t", "x"), npz=False, append=True) as w:
        w.write((1.0, 1.0 / 3.0))
    got = read_series(tmp_path / "a.csv")
    assert list(got["x"]) == [0.1, 1.0 / 3.0]
    with pytest.raises(ValueError, match=r"cannot append to .*a.csv: its columns \['t', 'x'\] are not \['t', 'y'\]"):
        SeriesWriter(tmp_path / "a.csv", ("t", "y"), append=True)
