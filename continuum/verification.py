"""Verification cases of the continuum solver (DESIGN.md 6); each returns a JSON-able report."""
from __future__ import annotations

import math
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
from mpi4py import MPI

from continuum import analysis
from continuum.loads import Absorbing, Fixed, PointSource, PrescribedVelocity, Ricker
from continuum.materials import LinearElastic, WilkinsPlastic
from continuum.solver import ExplicitSolid

ROCK = LinearElastic.from_wave_speeds(c_p=math.sqrt(3.0) * 1000.0, c_s=1000.0, rho=2000.0)
"""nu = 0.25 solid with c_s = 1000 m/s, c_p = 1732 m/s, used by the wave cases."""


def _report(case: str, params: dict, metrics: dict, tolerances: dict, passed: bool) -> dict:
    return {"case": case, "passed": bool(passed), "params": params, "metrics": metrics, "tolerances": tolerances}


def _mesh_params(solver: ExplicitSolid, h: float) -> dict:
    comm = solver.comm
    return {"h": h, "h_min": solver.h_min, "dt": solver.dt, "dt_stable": solver.dt_stable,
            "cells": comm.allreduce(solver.n_owned_cells, MPI.SUM),
            "nodes": comm.allreduce(solver.n_owned_nodes, MPI.SUM), "ranks": comm.size}


def fe_wave_speed(quick: bool = False, out: Path | None = None) -> dict:
    """P and S plane-wave pulse speeds along a strip within 1% of sqrt((lambda+2mu)/rho), sqrt(mu/rho)."""
    from meshes.builders import strip

    mat = ROCK
    f0 = 10.0
    lam_s = mat.c_s / f0
    h = lam_s / 30.0
    x1, x2 = (1.0, 3.0) if quick else (1.0, 4.0)
    x1, x2 = x1 * mat.c_p / f0, x2 * mat.c_p / f0
    length, width = x2 + 2.0 * mat.c_p / f0, lam_s / 2.0
    wavelet = Ricker(f0)
    amplitude = 1e-3
    metrics, params = {}, {"material": mat.as_dict(), "amplitude_m_per_s": amplitude, **wavelet.as_dict(),
                           "strip_length": length, "strip_width": width, "receivers_x": [x1, x2]}
    tm = strip(length, width, h)
    for wave, comp, speed in (("P", 0, mat.c_p), ("S", 1, mat.c_s)):
        bcs = [PrescribedVelocity("left", comp, lambda t: amplitude * wavelet(t)),
               PrescribedVelocity("left", 1 - comp, 0.0),
               Fixed("top", 1 - comp), Fixed("bottom", 1 - comp), Absorbing("right")]
        solver = ExplicitSolid(tm, mat, bcs=bcs)
        solver.add_receivers([(x1, width / 2), (x2, width / 2)])
        solver.run(wavelet.delay + 1.5 / f0 + x2 / speed, energy_every=0)
        seis = solver.seismogram()
        delay = analysis.cross_correlation_delay(seis["v"][0, :, comp], seis["v"][1, :, comp], solver.dt)
        measured = (x2 - x1) / delay
        metrics[f"c_{wave.lower()}_measured"] = measured
        metrics[f"c_{wave.lower()}_analytic"] = speed
        metrics[f"c_{wave.lower()}_rel_error"] = abs(measured - speed) / speed
        params.update(_mesh_params(solver, h))
    tol = {"c_p_rel_error": 0.01, "c_s_rel_error": 0.01}
    passed = all(metrics[k] <= v for k, v in tol.items())
    return _report("fe-wave-speed", params, metrics, tol, passed)


CASES = {
    "fe-wave-speed": fe_wave_speed,
}
