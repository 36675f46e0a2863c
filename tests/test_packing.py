"""Random dense packing (discrete.packing.random_fill): determinism per seed, the minimum centre
distance, Voronoi cell areas against the filled area, bonds and widths in the engine, and the
effective elastic constants of a randomly packed block under quasi-static uniaxial compression."""
import math

import numpy as np
import pytest
from scipy.spatial import cKDTree

from discrete import packing as P
from discrete.materials import Material
from discrete.simulation import Simulation

D = 1e-3
HEX_CELL = 0.5 * math.sqrt(3.0) * D * D


def _square(n: int) -> list[np.ndarray]:
    w = n * D
    return [np.array([[0.0, 0.0], [w, 0.0], [w, w], [0.0, w]])]


# an L-shaped region with a square hole (even-odd: the hole is a loop inside the outer loop)
L_SHAPE = [np.array([[0.0, 0.0], [14.0, 0.0], [14.0, 6.0], [6.0, 6.0], [6.0, 14.0], [0.0, 14.0]]) * D,
           np.array([[2.0, 2.0], [4.0, 2.0], [4.0, 4.0], [2.0, 4.0]]) * D]


def test_same_seed_same_packing_other_seed_other():
    a, b = P.random_fill(_square(10), D, seed=5), P.random_fill(_square(10), D, seed=5)
    for name in ("centres", "area", "links", "widths"):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name
    c = P.random_fill(_square(10), D, seed=6)
    assert len(c) != len(a) or not np.array_equal(c.centres, a.centres)


def test_no_overlap_inside_and_boundary_on_the_loops():
    """Every centre distance >= d; every centre inside the region or on its boundary; the boundary
    carries automata at steps of d (the corners included), the hole stays empty."""
    pk = P.random_fill(L_SHAPE, D, seed=2)
    assert pk.kind == "random" and np.all(pk.sizes == D)
    assert len(cKDTree(pk.centres).query_pairs(D * (1.0 - 1e-12))) == 0
    assert np.all(P.inside_loops(pk.centres, L_SHAPE, 1e-9 * D))
    hole = np.all((pk.centres > 2 * D + 1e-9 * D) & (pk.centres < 4 * D - 1e-9 * D), axis=1)
    assert not hole.any()
    on_bottom = np.isclose(pk.centres[:, 1], 0.0, atol=1e-12)
    assert np.allclose(np.sort(pk.centres[on_bottom, 0]) / D, np.arange(15))
    for corner in ([6.0, 6.0], [14.0, 6.0], [2.0, 2.0], [4.0, 4.0]):
        assert np.min(np.hypot(*(pk.centres - np.array(corner) * D).T)) < 1e-12


def test_dense_and_coordinated():
    """Dense (close to the hexagonal count; measured 0.944-0.955 of it, seeds 1-4) with interior
    coordination near 6 (measured 5.99-6.02) and most bonds short (median distance <= 1.06 d;
    measured 1.042-1.046 d; 5.45-5.53 bonds per interior automaton are shorter than 1.2 d)."""
    n = 20
    pk = P.random_fill(_square(n), D, seed=3)
    x = pk.centres
    interior = np.all((x > 3 * D) & (x < (n - 3) * D), axis=1)
    assert 0.85 < len(pk) * HEX_CELL / (n * D) ** 2 < 1.0
    assert P.coordination(pk, interior) > 5.7
    r = np.hypot(*(x[pk.links[:, 1]] - x[pk.links[:, 0]]).T)
    assert r.min() >= D * (1 - 1e-12) and np.median(r) <= 1.06 * D


def test_cell_areas_sum_to_the_filled_area():
    """The engine's clipped cells (Simulation, surface_cells = "clipped") add up to the area of the
    region within the clipping error: on straight edges the mirror-symmetric full cell halved is the
    cell's inside part exactly, only the corner cells are approximate (a convex corner's cell takes
    the hexagonal cell, a reflex corner's angular fraction misses its true share), so the bound is
    one hexagonal cell per corner (square: 4 corners, 1.8%, measured 0.0%; L with a hole: 10
    corners, 6.8%, measured 3.6%); the same for the interior cells + half the full surface cells
    (measured 0.5%, 2.1%). Every linked pair of the engine is a packing bond."""
    mat = Material(young=200e9, poisson=0.25)
    for loops, seed in ((_square(14), 1), (L_SHAPE, 2)):
        pk = P.random_fill(loops, D, seed=seed)
        area = P.region_area(loops)
        corners = sum(len(lp) for lp in loops)
        bound = corners * HEX_CELL / area
        sim = Simulation(pk, [mat])
        assert abs(sim.aut.area.sum() / area - 1.0) < bound, (sim.aut.area.sum() / area, bound)
        on_boundary = np.zeros(len(pk), bool)
        on_boundary[:sum(len(P.loop_points(lp, D)) for lp in loops)] = True
        half = pk.area[~on_boundary].sum() + 0.5 * pk.area[on_boundary].sum()
        assert abs(half / area - 1.0) < bound, (half / area, bound)
        p = sim.pairs
        lk = np.flatnonzero(p.linked == 1)
        key = p.pi[lk].astype(np.int64) * len(pk) + p.pj[lk]
        assert np.array_equal(np.sort(key), np.sort(pk.links[:, 0] * len(pk) + pk.links[:, 1]))
        assert np.isclose(sim.aut.mass.sum(), mat.density * sim.aut.area.sum(), rtol=1e-12)
    full = Simulation(pk, [mat], surface_cells="full")
    order = np.argsort(pk.links[:, 0] * len(pk) + pk.links[:, 1])
    lk = full.pairs.linked == 1
    assert np.allclose(full.pairs.S[lk], pk.widths[order])


def _uniaxial(pk, mat, sigma=1e7, steps=4000):
    """Quasi-static uniaxial compression: bottom row on rollers (one automaton pinned), the top row
    pressed by sigma (total force sigma x width shared by mass), sides free, mass damping; returns
    the plane-strain E' = -sigma / eps_yy and nu' = -eps_xx / eps_yy from the mean displacements of
    the top row and of the side columns."""
    sim = Simulation(pk, [mat])
    x0 = pk.centres
    tol = 1e-6 * D
    lo, hi = x0.min(axis=0), x0.max(axis=0)
    bottom, top = np.flatnonzero(x0[:, 1] < lo[1] + tol), np.flatnonzero(x0[:, 1] > hi[1] - tol)
    left, right = np.flatnonzero(x0[:, 0] < lo[0] + tol), np.flatnonzero(x0[:, 0] > hi[0] - tol)
    width, height = hi - lo
    sim.prescribe_velocity(bottom, vy=0.0)
    sim.prescribe_velocity([bottom[np.argmin(np.abs(x0[bottom, 0] - x0[:, 0].mean()))]], vx=0.0, vy=0.0)
    sim.apply_force(top, fy=-sigma * width, total=True)
    sim.mass_damping = math.pi * mat.c_s / height
    sim.run(steps)
    u = sim.aut.x - x0
    eyy = u[top, 1].mean() / height
    exx = (u[right, 0].mean() - u[left, 0].mean()) / width
    assert np.abs(sim.aut.v).max() < 1e-4 * sigma / mat.p_wave_modulus * mat.c_p, "not quasi-static"
    return -sigma / eyy, -exx / eyy


def test_random_block_elastic_constants():
    """A 20 d x 20 d random block under quasi-static uniaxial compression gives the material's plane-strain
    modulus E / (1 - nu^2) within 15% and Poisson ratio nu / (1 - nu) within 15% (the accuracy the MCA with
    Voronoi-weighted pairs reaches on a random packing; measured -5.2% and +7.9% here, seeds 1-4:
    E' -2.6..-5.2%, nu' +3.6..+7.9%; 30 d blocks -1.3..-4.6%, +1.6..+7.3%). The same procedure on the hexagonal box of the same size
    gives -2.9% and -0.5% (within 5%: the procedure's own error, surface rows and finite size)."""
    mat = Material(young=200e9, poisson=0.25, density=7800.0)
    e_th, nu_th = mat.young / (1 - mat.poisson ** 2), mat.poisson / (1 - mat.poisson)
    e_hex, nu_hex = _uniaxial(P.box(20 * D, 20 * D, D), mat)
    assert abs(e_hex / e_th - 1) < 0.05 and abs(nu_hex / nu_th - 1) < 0.05
    e, nu = _uniaxial(P.random_fill(_square(20), D, seed=3), mat)
    assert abs(e / e_th - 1) < 0.15, e / e_th
    assert abs(nu / nu_th - 1) < 0.15, nu / nu_th


def test_bad_arguments_named():
    with pytest.raises(ValueError, match="density|start = 1.5"):
        P.random_fill(_square(5), D, start=1.5)
    with pytest.raises(ValueError, match="bond = 3.0 must be in \\(1, 2\\]"):
        P.random_fill(_square(5), D, bond=3.0)
    with pytest.raises(ValueError, match="automaton size d = -1.0"):
        P.random_fill(_square(5), -1.0)
    with pytest.raises(ValueError, match="'random' packing needs its cell areas"):
        P.Packing(np.zeros((2, 2)), D, 0, "random")
    with pytest.raises(ValueError, match="links must be pairs"):
        P.Packing(np.zeros((2, 2)), D, 0, "hex", links=[[1, 0]], widths=[D])


def test_combine_keeps_cell_areas_and_links_of_random_packings():
    """discrete.bodies.combine of two random packings keeps every cell area and link (with its
    width), the second packing's links renumbered, and gives each packing its body id."""
    from discrete.bodies import combine

    a = P.random_fill(_square(8), D, seed=1)
    b = P.random_fill(_square(8), D, seed=2).shifted(0.0, 12 * D)
    both = combine(a, b, bodies=[3, 5])
    assert np.array_equal(both.area, np.concatenate([a.area, b.area]))
    assert np.array_equal(both.links, np.vstack([a.links, b.links + len(a)]))
    assert np.array_equal(both.widths, np.concatenate([a.widths, b.widths]))
    assert np.array_equal(both.body, np.repeat([3, 5], [len(a), len(b)]))
