"""The pair-level plastic return is dissipative on automata with inhomogeneous pair states
(discrete/plasticity.py, discrete/THEORY.md T9a)."""
from __future__ import annotations

import dataclasses

import numpy as np
from scipy.spatial import cKDTree

from discrete import packing as P
from discrete.materials import Material
from discrete.simulation import Simulation

D = 1e-3
STEEL = Material(density=7800.0, young=200e9, poisson=0.25, response="elastic-plastic", yield_stress=50e6,
                 hardening=1e9)


def _indented(seed: int) -> Simulation:
    """A 6 x 6 d hex block with 12% of its bonds missing (automata with incomplete, uneven fabric),
    displaced by a random radial swelling or indentation plus noise: pair stresses far from
    homogeneous, many-body terms varying from automaton to automaton."""
    base = P.box(6 * D, 6 * D, D)
    pairs = np.array(sorted(cKDTree(base.centres).query_pairs(1.01 * D)))
    rng = np.random.default_rng(seed)
    keep = rng.random(len(pairs)) > 0.12
    pk = dataclasses.replace(base, links=pairs[keep], widths=np.full(int(keep.sum()), D / np.sqrt(3.0)))
    sim = Simulation(pk, [STEEL], allow_disconnected=True)
    c = pk.centres
    x0, y0 = rng.uniform(1, 5, size=2) * D
    r2 = ((c[:, 0] - x0) ** 2 + (c[:, 1] - y0) ** 2) / (rng.uniform(0.5, 2.0) * D) ** 2
    u = 1e-2 * np.exp(-r2)[:, None] * np.column_stack([c[:, 0] - x0, c[:, 1] - y0]) * rng.uniform(-1, 1)
    u += 2e-3 * D * rng.standard_normal(c.shape) * rng.uniform(0, 1)
    sim.set_displacement(np.arange(len(pk)), u)
    return sim


def test_plastic_return_never_releases_negative_work():
    """One return step on 100 random inhomogeneous states: the plastic channel (the drop of the
    pair springs' stored energy) is >= 0 in every one and positive in most. With the automaton mean
    stress as the return centre (before T9a) 2 of these 100 states gave a negative plastic work (down
    to -2.0 J/m), i.e. the return created energy."""
    works = []
    for seed in range(100):
        sim = _indented(seed)
        sim.compute_forces()
        works.append(sim.energy()["dissipated"]["plasticity"])
    works = np.array(works)
    assert np.all(works >= 0.0), (np.flatnonzero(works < 0), works.min())
    assert np.mean(works > 0.0) > 0.5 and works.max() > 1.0


def test_broken_compressed_bond_keeps_its_plastic_compression():
    """A bond with a plastic compression hp < 0 that breaks becomes a contact of overlap h - hp
    (THEORY.md T16): its contact energy kc (h - hp)^2 / 2 comes from the bond's elastic stretch,
    not kc h^2 / 2 from the total compression, and the broken-bond ledger books exactly the
    difference of the stored energies (pair spring and many-body term before, contact after)."""
    mat = Material(density=7800.0, young=200e9, poisson=0.25, break_criterion="distance", break_threshold=0.01)
    pk = P.box(2 * D, D, D, kind="square")
    sim = Simulation(pk, [mat])
    p = sim.pairs
    assert len(p.pi) == 1 and p.linked[0] == 1
    h, hp = -2e-3 * D, -1.9e-3 * D
    e_bond = 0.5 * p.kn[0] * (h - hp) ** 2
    sim.set_displacement([0, 1], np.array([[0.0, 0.0], [h, 0.0]]))
    p.hp[0] = hp
    sim.compute_forces()
    e_vol = sim.energy_vol
    p.thr[0] = -1.0
    before = sim.energy()["dissipated"]["broken_bonds"]
    sim.compute_forces()
    assert p.linked[0] == 0 and p.hp[0] == hp
    hc = p.h[0] - p.hp[0]
    assert abs(hc - (h - hp)) < 1e-9 * D
    released = sim.energy()["dissipated"]["broken_bonds"] - before
    e_contact = 0.5 * p.kc[0] * hc ** 2
    assert e_vol > 0 and sim.energy_vol == 0.0
    assert abs(released - (e_bond + e_vol - e_contact)) <= 1e-9 * (e_bond + e_vol)
    assert abs(sim.aut.force[1, 0] - (-p.kc[0] * hc)) <= 1e-9 * p.kc[0] * abs(hc)
    assert e_contact < 0.01 * 0.5 * p.kc[0] * h ** 2
