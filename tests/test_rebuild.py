"""Contact rebuild (issue 11): the linear ``merge_pairs`` equals the former union1d version bitwise;
the sparse cell grid of ``candidate_pairs`` stays bounded when an automaton is far away.
The reference ``bench.merge_pairs_union1d`` is the former ``state.merge_pairs``, unchanged."""
import math

import numpy as np
import pytest

from discrete import packing as P
from discrete.bench import merge_pairs_union1d
from discrete.bodies import combine
from discrete.contacts import ESCAPE_SPREADS, ContactSearchError, candidate_pairs, cell_grid
from discrete.materials import Material
from discrete.simulation import Simulation
from discrete.state import PAIR_CONSTANTS, PAIR_STATE, Pairs, merge_pairs

D = 1e-3


def _assert_bitwise(a: Pairs, b: Pairs):
    for name in ("pi", "pj") + PAIR_CONSTANTS + PAIR_STATE:
        u, v = getattr(a, name), getattr(b, name)
        assert u.dtype == v.dtype and u.shape == v.shape, name
        assert u.tobytes() == v.tobytes(), name


def _sheared_bodies():
    """Two periodic blocks, the upper one pressed down and sheared: bonds break (normal stress),
    contacts between the bodies open and close."""
    mat = Material(young=200e9, poisson=0.25, break_criterion="normal-stress", break_threshold=150e6,
                   friction=0.3)
    low = P.box(16 * D, 5 * D, D, periodic_x=True, jitter=0.01)
    up = P.box(16 * D, 5 * D, D, periodic_x=True, jitter=0.01)
    up = up.shifted(0.0, low.centres[:, 1].max() - up.centres[:, 1].min() + D)
    sim = Simulation(combine(low, up), [mat], skin=0.1)
    b, y = sim.aut.body, sim.aut.x[:, 1]
    sim.fix(np.flatnonzero((b == 0) & (y < y.min() + 0.25 * D)))
    sim.prescribe_velocity(np.flatnonzero((b == 1) & (y > y.max() - 0.25 * D)), vx=20.0, vy=-5.0)
    return sim


def test_merge_pairs_equals_the_union1d_merge_bitwise():
    """At successive states of a sheared, breaking two-body periodic run, and with positions
    jittered by up to 0.3 d (new and lost contacts), ``merge_pairs`` returns the same pair order,
    constants and state, bit for bit, as the former implementation."""
    sim = _sheared_bodies()
    a = sim.aut
    rng = np.random.default_rng(3)
    seen = dict(new=0, dropped_unlinked=0, kept_stretched=0, broken=0, kept_unlinked=0)
    for _ in range(4):
        sim.run(150)
        for shake in (0.0, 0.3 * D):
            x = a.x + rng.uniform(-shake, shake, a.x.shape)
            pi, pj = candidate_pairs(x, a.size, sim.skin_abs, sim.period_x)
            args = (sim.pairs, pi, pj, x, a.size, a.material, sim.table, sim.width_factor, sim.period_x, len(a))
            ref, got = merge_pairs_union1d(*args), merge_pairs(*args)
            _assert_bitwise(ref, got)
            n = len(a)
            k_old = sim.pairs.pi.astype(np.int64) * n + sim.pairs.pj
            k_cand = pi.astype(np.int64) * n + pj
            k_out = got.pi.astype(np.int64) * n + got.pj
            lk = sim.pairs.linked == 1
            seen["new"] += int(np.sum(~np.isin(k_out, k_old)))
            seen["dropped_unlinked"] += int(np.sum(~lk & ~np.isin(k_old, k_cand)))
            seen["kept_stretched"] += int(np.sum(lk & ~np.isin(k_old, k_cand)))
            seen["kept_unlinked"] += int(np.sum(~lk & np.isin(k_old, k_cand)))
            seen["broken"] += int(np.sum((sim.pairs.ever_linked == 1) & ~lk))
    assert sim.period_x > 0 and all(v > 0 for v in seen.values()), seen


def test_merge_pairs_order_of_the_old_list_does_not_matter():
    """The old pairs in a shuffled order (not what the callers give, sorted by key) merge to the
    same result as sorted."""
    sim = _sheared_bodies()
    sim.run(300)
    a, p = sim.aut, sim.pairs
    pi, pj = candidate_pairs(a.x, a.size, sim.skin_abs, sim.period_x)
    perm = np.random.default_rng(0).permutation(len(p))
    shuffled = Pairs(**{name: getattr(p, name)[perm] for name in ("pi", "pj") + PAIR_CONSTANTS + PAIR_STATE})
    args = (pi, pj, a.x, a.size, a.material, sim.table, sim.width_factor, sim.period_x, len(a))
    _assert_bitwise(merge_pairs(p, *args), merge_pairs(shuffled, *args))


def _brute_force_pairs(x, d, skin, period_x):
    """Every pair i < j with squared centre distance below ((d_i + d_j)/2 + skin)^2, the same
    floating-point expression as the cell scan, over all n (n - 1)/2 pairs."""
    i, j = np.triu_indices(len(x), 1)
    dx = x[j, 0] - x[i, 0]
    if period_x > 0:
        dx -= period_x * np.floor(dx / period_x + 0.5)
    dy = x[j, 1] - x[i, 1]
    cut = 0.5 * (d[i] + d[j]) + skin
    near = dx * dx + dy * dy < cut * cut
    return i[near].astype(np.int32), j[near].astype(np.int32)


@pytest.mark.parametrize("periodic", [False, True])
def test_far_automaton_costs_one_cell(periodic):
    """A packing plus one automaton 1e4 d away (diagonally; straight up along a periodic x): the
    grid stores only occupied cells (at most one per automaton, against about 3e7 cells of the
    bounding box), and the pair list equals the all-pairs search bit for bit, as it does without
    the far automaton (a table covering the box: direct-mapped)."""
    pk = P.box(20 * D, 15 * D, D, jitter=0.05, periodic_x=periodic)
    n = len(pk)
    x = np.vstack([pk.centres, pk.centres[:1] + (0.0 if periodic else 1e4 * D / math.sqrt(2.0),
                                                 1e4 * D / (1.0 if periodic else math.sqrt(2.0)))])
    d = np.append(pk.sizes, D)
    skin = 0.3 * D
    g = cell_grid(x, d, skin, pk.period_x)
    box_cells = float(g.ncx) * float(g.ncy)
    assert box_cells > (1e5 if periodic else 2e7) and g.n_cells <= n + 1 and g.neighbours.shape == (g.n_cells, 9)
    assert g.n_cells == len(np.unique(g.cell_of)) and np.sum(g.cell_of == g.cell_of[-1]) == 1
    for xs, ds in ((x, d), (x[:n], d[:n])):
        got = candidate_pairs(xs, ds, skin, pk.period_x)
        ref = _brute_force_pairs(xs, ds, skin, pk.period_x)
        assert len(ref[0]) > 2 * n and all(u.tobytes() == v.tobytes() and u.dtype == v.dtype for u, v in zip(got, ref))


def test_escaped_and_non_finite_automata_are_named():
    """Beyond ESCAPE_SPREADS x (spread + cell) from the median the automaton is refused by index; a
    non-finite position too; just inside the limit the search runs."""
    pk = P.box(20 * D, 15 * D, D)
    x, d, skin = pk.centres.copy(), pk.sizes, 0.3 * D
    centre = np.median(x, axis=0)
    spread = float(np.max(np.median(np.abs(x - centre), axis=0)))
    limit = ESCAPE_SPREADS * (spread + float(d.max()) + skin)
    x[7] = centre + (0.0, 0.99 * limit)
    assert len(candidate_pairs(x, d, skin)[0]) > 0
    x[7] = centre + (0.0, 1.01 * limit)
    with pytest.raises(ContactSearchError, match=r"automaton 7 at .* from the packing's median position"):
        candidate_pairs(x, d, skin)
    x[7] = centre
    x[11, 1] = np.nan
    with pytest.raises(ContactSearchError, match=r"automaton 11 at .* non-finite"):
        candidate_pairs(x, d, skin)


def test_merge_pairs_with_empty_lists_equals_the_union1d_merge():
    """No old pairs (all new: constants and initial state of every pair), no candidates (the old
    linked pairs only), neither: the same as the former implementation."""
    sim = _sheared_bodies()
    sim.run(300)
    a, p = sim.aut, sim.pairs
    pi, pj = candidate_pairs(a.x, a.size, sim.skin_abs, sim.period_x)
    empty = Pairs(**{name: getattr(p, name)[:0] for name in ("pi", "pj") + PAIR_CONSTANTS + PAIR_STATE})
    for old, ci, cj in ((empty, pi, pj), (p, pi[:0], pj[:0]), (empty, pi[:0], pj[:0])):
        args = (old, ci, cj, a.x, a.size, a.material, sim.table, sim.width_factor, sim.period_x, len(a))
        _assert_bitwise(merge_pairs_union1d(*args), merge_pairs(*args))


def test_run_with_the_former_merge_ends_in_the_same_state(monkeypatch):
    """The sheared two-body run over several contact rebuilds ends in the same automaton and pair
    state, bit for bit, as with the former merge substituted in ``Simulation``."""
    import discrete.simulation as simulation

    def final_state():
        sim = _sheared_bodies()
        sim.run(600)
        return sim
    new = final_state()
    monkeypatch.setattr(simulation, "merge_pairs", merge_pairs_union1d)
    ref = final_state()
    assert new.rebuilds == ref.rebuilds >= 3
    _assert_bitwise(ref.pairs, new.pairs)
    for name in ("x", "v", "rot", "omg", "theta", "force", "torque", "stress"):
        assert getattr(ref.aut, name).tobytes() == getattr(new.aut, name).tobytes(), name
    assert np.array_equal(ref.ledger, new.ledger)


def test_pairs_created_at_rebuilds_get_the_wrapped_reference_length():
    """The sheared periodic two-body run with the upper body then displaced by 0.37 periods along x
    (new contacts between the bodies, many across the periodic boundary): right after the rebuild
    every pair's image ``wrap`` is the minimum image of its current centre difference and its
    reference length ``r_ref`` is ``|D|`` of the wrapped reference difference
    ``D = x_ref_j - x_ref_i - wrap (P, 0)`` (THEORY.md T17; with wrap = 0 a pair across the boundary
    would get about the period); the next step's ``h`` of every pair equals ``|x_j - x_i - wrap P| - r0``."""
    sim = _sheared_bodies()
    n = len(sim.aut)
    start = sim.pairs.pi.astype(np.int64) * n + sim.pairs.pj
    sim.run(50)
    up = np.flatnonzero(sim.aut.body == 1)
    sim.set_displacement(up, sim.aut.u[up] + np.array([0.37 * sim.period_x, 0.0]))
    sim.rebuild_contacts()
    p, a, period = sim.pairs, sim.aut, sim.period_x
    dx = a.x[p.pj] - a.x[p.pi]
    wrap = np.floor(dx[:, 0] / period + 0.5)
    ref = a.x_ref[p.pj] - a.x_ref[p.pi]
    ref[:, 0] -= wrap * period
    new = ~np.isin(p.pi.astype(np.int64) * n + p.pj, start)
    assert np.sum(new & (wrap != 0)) > 0 and np.sum(new & (wrap == 0)) > 0
    assert np.array_equal(p.wrap, wrap)
    assert np.max(np.abs(p.r_ref / np.hypot(ref[:, 0], ref[:, 1]) - 1.0)) <= 4e-16
    x = a.x.copy()
    sim.step()
    assert sim.pairs is p
    dx = x[p.pj] - x[p.pi]
    dx[:, 0] -= p.wrap * period
    assert np.sum((p.linked == 1) & (p.wrap != 0)) > 0
    assert np.max(np.abs(p.h - (np.hypot(dx[:, 0], dx[:, 1]) - p.r0))) < 1e-12 * D
