"""Command line: ``python -m hybrid verify ...``, ``python -m hybrid bench ...`` and
``python -m hybrid run STUDY.toml [--out DIR]`` (hybrid/study.py, hybrid/study_run.py).

A verification case is a function ``case(quick: bool, out: Path | None) -> dict`` returning
``{"case", "passed", "params", "metrics", "tolerances"}``; packages list theirs in a
``CASES`` dict of their ``verification`` module. Cases are imported lazily so that the MCA
cases run without DOLFINx installed.
"""
from __future__ import annotations

import argparse
import importlib
import json
import sys
from pathlib import Path
from typing import Callable

CASE_MODULES = ("continuum.verification", "discrete.verification", "discrete.contact_verification", "hybrid.verification",
                "hybrid.subcycling_cases", "hybrid.contact_cases", "hybrid.sliding",
                "discrete.cattaneo", "discrete.rate_state_verification", "hybrid.rough_sliding",
                "discrete.rough_verification")
BENCH_MODULES = {"fe": "continuum.bench", "mca": "discrete.bench", "hybrid": "hybrid.bench", "output": "hybrid.bench:output",
                 "checkpoint": "hybrid.bench:checkpoint", "lammps": "discrete.lammps:bench", "scale": "hybrid.scale",
                 "dcouple": "hybrid.bench:distributed_coupled_step",
                 "dcouple4x": "hybrid.bench:distributed_coupled_step_4x", "weak": "hybrid.weak"}
BENCH_OPT_IN = ("scale", "dcouple4x", "weak")
"""Bench entries run only when named with ``--only`` (``scale``: the 10^6-automata coupled run;
``dcouple4x``: the distributed step at 4x the bench size; ``weak``: weak scaling on 1, 2, 4 ranks,
its own ``mpirun`` per rank count; minutes each)."""


def _rank() -> int:
    try:
        from mpi4py import MPI
    except ImportError:
        return 0
    return MPI.COMM_WORLD.rank


def available_cases() -> dict[str, Callable]:
    """Map case name -> case function over every package whose verification module imports."""
    cases: dict[str, Callable] = {}
    for name in CASE_MODULES:
        try:
            module = importlib.import_module(name)
        except ModuleNotFoundError as err:
            if err.name and (err.name == name or name.startswith(err.name + ".")):
                continue
            raise
        cases.update(module.CASES)
    return cases


def _summary(report: dict) -> str:
    verdict = "PASS" if report["passed"] else "FAIL"
    parts = []
    for key, value in report["metrics"].items():
        if isinstance(value, float):
            parts.append(f"{key}={value:.4g}")
        elif isinstance(value, (int, bool)):
            parts.append(f"{key}={value}")
    return f"{verdict} {report['case']}: " + ", ".join(parts[:8])


def _write_json(data: dict, path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(data, indent=2, default=float) + "\n")


def cmd_verify(args: argparse.Namespace) -> int:
    cases = available_cases()
    if args.list:
        for name in sorted(cases):
            doc = (cases[name].__doc__ or "").strip().splitlines()
            print(f"{name:20s} {doc[0] if doc else ''}")
        return 0
    if args.case is None:
        print("verify: give a CASE or --list", file=sys.stderr)
        return 2
    if args.case not in cases:
        print(f"verify: unknown case {args.case!r}; known cases: {', '.join(sorted(cases))}",
              file=sys.stderr)
        return 2
    out = Path(args.out) if args.out else None
    report = cases[args.case](quick=args.quick, out=out)
    if _rank() == 0:
        print(_summary(report))
        if args.json:
            _write_json(report, Path(args.json))
        if out is not None:
            _write_json(report, out / "report.json")
    return 0 if report["passed"] else 1


def cmd_bench(args: argparse.Namespace) -> int:
    which = args.only or [k for k in BENCH_MODULES if k not in BENCH_OPT_IN]
    results: dict = {}
    for key in which:
        try:
            module = importlib.import_module(BENCH_MODULES[key].partition(":")[0])
        except ModuleNotFoundError as err:
            results[key] = {"skipped": f"module not available: {err.name}"}
            continue
        results.update(getattr(module, BENCH_MODULES[key].partition(":")[2] or "run")(quick=args.quick))
    if _rank() == 0:
        print(json.dumps(results, indent=2, default=float))
        if args.json:
            _write_json(results, Path(args.json))
    return 0


def cmd_run(args: argparse.Namespace) -> int:
    from hybrid import study
    if args.print_defaults:
        if _rank() == 0:
            print(study.defaults_text(), end="")
        return 0
    if args.study is None:
        print("run: give a STUDY.toml or --print-defaults", file=sys.stderr)
        return 2
    from hybrid import study_run
    from meshes.gmsh_file import GeometryError
    try:
        overrides = {}
        for item in args.set or []:
            name, sep, text = item.partition("=")
            if not sep:
                raise study.StudyError(f"--set {item!r}: expected KEY.PATH=VALUE (a TOML value)")
            import tomllib
            try:
                overrides[name.strip()] = tomllib.loads(f"v = {text}")["v"]
            except tomllib.TOMLDecodeError:
                overrides[name.strip()] = text
        s, base = study.load(args.study, overrides)
        out = Path(args.out) if args.out else Path("results") / Path(args.study).stem
        res = study_run.run(s, base, out, checkpoint_every=args.checkpoint_every, restart=args.restart)
    except (study.StudyError, GeometryError) as exc:
        if _rank() == 0:
            print(f"run: {exc}", file=sys.stderr)
        return 2
    if _rank() == 0:
        print(f"run {s.study.name}: {res['steps']} steps of {res['dt']:.4g} s to t = {res['t']:.6g} s in "
              f"{res['wall']:.1f} s; outputs in {out}/")
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m hybrid",
                                     description="Hybrid FE + MCA framework: verification and benchmarks")
    sub = parser.add_subparsers(dest="command", required=True)
    verify = sub.add_parser("verify", help="run a verification case, write a JSON report")
    verify.add_argument("case", nargs="?")
    verify.add_argument("--list", action="store_true", help="list the cases")
    verify.add_argument("--quick", action="store_true", help="small, fast variant")
    verify.add_argument("--json", help="write the JSON report to this path")
    verify.add_argument("--out", help="directory for report.json, seismograms and pictures")
    verify.set_defaults(func=cmd_verify)
    bench = sub.add_parser("bench", help="performance figures as JSON")
    bench.add_argument("--json", help="write the figures to this path")
    bench.add_argument("--only", action="append", choices=sorted(BENCH_MODULES),
                       help="run only this entry (repeatable); 'scale' (10^6 automata, minutes) runs only when named")
    bench.add_argument("--quick", action="store_true", help="smaller problems (smoke run)")
    bench.set_defaults(func=cmd_bench)
    run = sub.add_parser("run", help="run a study file (TOML)")
    run.add_argument("study", nargs="?", help="the study file")
    run.add_argument("--out", help="output directory (default results/<study name>)")
    run.add_argument("--print-defaults", action="store_true", help="print a complete commented study and exit")
    run.add_argument("--checkpoint-every", type=int, default=0, metavar="N",
                     help="write OUT/checkpoints/step_NNNNNNNN.h5 every N steps (hybrid.checkpoint)")
    run.add_argument("--restart", metavar="FILE", help="continue from a checkpoint (the model is rebuilt first)")
    run.add_argument("--set", action="append", metavar="KEY=VALUE",
                     help="override a key before validation, e.g. --set study.variables.size=5")
    run.set_defaults(func=cmd_run)
    args = parser.parse_args(argv)
    return args.func(args)
