"""Structure-of-arrays state of automata and pairs, and its construction from a packing."""
from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np
from numba import njit

from . import materials as M
from .contacts import candidate_pairs
from .packing import Packing
from .periodic import images, minimum_image


@dataclass
class Automata:
    """Per-automaton arrays (n rows). Positions/velocities (n, 2), rotation/angular velocity,
    mass, moment of inertia, size d, cell area, material id, boundary flag, the areal strain
    theta, mean-stress volume, damage, accumulated plastic strain, stress (sxx, syy, sxy),
    stress intensity and mean stress; ``body`` the body id of every automaton. Positions are kept
    as reference position ``x_ref`` (the build's centre, constant) plus displacement ``u``: the
    pair geometry is computed from reference differences plus displacement differences, so that
    its round-off scales with the displacement (THEORY.md T17); ``x = x_ref + u`` is kept by the
    integrator, and a position written into ``x`` between steps is taken over into ``u``."""

    x: np.ndarray
    v: np.ndarray
    rot: np.ndarray
    omg: np.ndarray
    mass: np.ndarray
    inertia: np.ndarray
    size: np.ndarray
    area: np.ndarray
    material: np.ndarray
    flag: np.ndarray
    gmod: np.ndarray
    lam_eff: np.ndarray
    theta: np.ndarray
    vol: np.ndarray
    coverage: np.ndarray
    finv: np.ndarray
    damage: np.ndarray
    plastic_strain: np.ndarray
    stress: np.ndarray
    stress_intensity: np.ndarray
    mean_stress: np.ndarray
    return_factor: np.ndarray
    force: np.ndarray
    torque: np.ndarray
    force_ext: np.ndarray
    cons: np.ndarray
    vpres: np.ndarray
    body: np.ndarray = None
    x_ref: np.ndarray = None
    u: np.ndarray = None

    def __post_init__(self):
        if self.body is None:
            self.body = np.zeros(len(self.x), np.int32)
        if self.x_ref is None:
            self.x_ref = np.array(self.x, dtype=np.float64)
        if self.u is None:
            self.u = np.asarray(self.x, dtype=np.float64) - self.x_ref

    def __len__(self):
        return len(self.x)


PAIR_CONSTANTS = ("r0", "r_ref", "S", "wi", "kn", "kt", "kc", "mu", "eta1", "eta2", "zeta1", "zeta2",
                  "crit", "thr", "scomp", "adh", "mus", "vw")
PAIR_STATE = ("linked", "ever_linked", "hp", "ut", "sig", "tau", "qi", "qj", "ci", "cj", "nx", "ny", "h",
              "wrap", "slip")


@dataclass
class Pairs:
    """Per-pair arrays: ends i, j; state linked (1) / unlinked (0); constants (reference
    distance r0, reference length ``r_ref = |D|`` of the pair's reference difference D (THEORY.md
    T17), contact width S, compliance weight of i, normal / shear / contact stiffness,
    kinetic friction ``mu``, static friction ``mus``, weakening velocity ``vw`` (THEORY.md C2),
    damping, break criterion); state (plastic normal displacement hp, elastic
    tangential displacement ut, stresses sigma and tau, contact-point distances q_ij, q_ji,
    many-body weights, current normal and overlap h, ``slip`` (1 while an unlinked contact
    slips) and ``wrap``: along a periodic x the pair joins i to the image
    ``x_j - wrap * period`` of j)."""

    pi: np.ndarray
    pj: np.ndarray
    r0: np.ndarray
    S: np.ndarray
    wi: np.ndarray
    kn: np.ndarray
    kt: np.ndarray
    kc: np.ndarray
    mu: np.ndarray
    eta1: np.ndarray
    eta2: np.ndarray
    zeta1: np.ndarray
    zeta2: np.ndarray
    crit: np.ndarray
    thr: np.ndarray
    scomp: np.ndarray
    adh: np.ndarray
    linked: np.ndarray
    ever_linked: np.ndarray
    hp: np.ndarray
    ut: np.ndarray
    sig: np.ndarray
    tau: np.ndarray
    qi: np.ndarray
    qj: np.ndarray
    ci: np.ndarray
    cj: np.ndarray
    nx: np.ndarray
    ny: np.ndarray
    h: np.ndarray
    wrap: np.ndarray = None
    mus: np.ndarray = None
    vw: np.ndarray = None
    slip: np.ndarray = None
    r_ref: np.ndarray = None

    def __post_init__(self):
        if self.r_ref is None:
            raise ValueError("Pairs: r_ref (reference lengths |D|, state.pair_constants) is required")
        if self.wrap is None:
            self.wrap = np.zeros(len(self.pi))
        if self.mus is None:
            self.mus = self.mu.copy()
        if self.vw is None:
            self.vw = np.zeros(len(self.pi))
        if self.slip is None:
            self.slip = np.zeros(len(self.pi), np.int8)

    def __len__(self):
        return len(self.pi)

    @property
    def strain(self) -> np.ndarray:
        """Pair normal strain h / r0."""
        return self.h / self.r0


def reference_lengths(pi, pj, x_ref, wrap, period_x) -> np.ndarray:
    """``|D|`` of every pair, ``D = x_ref_j - x_ref_i - wrap (P, 0)`` its reference difference (the
    expression of the kernel, THEORY.md T17)."""
    rx = x_ref[pj, 0] - x_ref[pi, 0]
    if period_x > 0:
        rx = rx - period_x * np.asarray(wrap, dtype=np.float64)
    ry = x_ref[pj, 1] - x_ref[pi, 1]
    return np.sqrt(rx * rx + ry * ry)


def pair_constants(pi, pj, x, d, mat, table, width_factor, period_x, r0=None, S=None, x_ref=None) -> dict:
    """Constants of pairs (i, j): r0 (given, else (d_i + d_j)/2), S (given per pair, else
    width_factor min(d_i, d_j)), weights and stiffnesses of the equal-stress series split
    (THEORY.md T1); the image ``wrap`` of j along a periodic x from the positions ``x`` (the
    pair's initial state) and the reference length ``r_ref = |D|`` of the wrapped reference
    difference from ``x_ref`` (default ``x``: at the build x is the reference, T17)."""
    x_ref = x if x_ref is None else x_ref
    wrap = images(x[pj, 0] - x[pi, 0], period_x)
    r_ref = reference_lengths(pi, pj, x_ref, wrap, period_x)
    di, dj = d[pi], d[pj]
    if r0 is None:
        r0 = 0.5 * (di + dj)
    r0 = np.asarray(r0, dtype=np.float64)
    S = width_factor * np.minimum(di, dj) if S is None else np.asarray(S, dtype=np.float64)
    q0i = r0 * di / (di + dj)
    q0j = r0 - q0i
    mi, mj = mat[pi], mat[pj]
    gi, gj = table[mi, M.G], table[mj, M.G]
    ki, kj = table[mi, M.KMOD], table[mj, M.KMOD]
    comp_i, comp_j = q0i / (2.0 * gi), q0j / (2.0 * gj)
    kn = S / (comp_i + comp_j)
    wi = comp_i / (comp_i + comp_j)
    kc = S / (q0i / ki + q0j / kj)
    weaker = table[mi, M.THR] <= table[mj, M.THR]
    crit = np.where(weaker, table[mi, M.CRIT], table[mj, M.CRIT]).astype(np.int8)
    thr = np.minimum(table[mi, M.THR], table[mj, M.THR])
    scomp = np.where(weaker, table[mi, M.SC], table[mj, M.SC])
    avg = lambda col: 0.5 * (table[mi, col] + table[mj, col])
    mu = avg(M.MU)
    return dict(r0=r0, r_ref=r_ref, wrap=wrap, S=S, wi=wi, kn=kn, kt=kn.copy(), kc=kc, mu=mu, eta1=avg(M.ETA1),
                eta2=avg(M.ETA2), zeta1=avg(M.ZETA1), zeta2=avg(M.ZETA2), crit=crit, thr=thr,
                scomp=scomp, adh=avg(M.ADH), mus=mu.copy(), vw=np.zeros(len(mu)))


def new_pairs(pi, pj, const: dict, linked) -> Pairs:
    npair = len(pi)
    z = lambda: np.zeros(npair)
    linked = np.asarray(linked, dtype=np.int8)
    r0, wi = const["r0"], const["wi"]
    return Pairs(pi=pi.astype(np.int32), pj=pj.astype(np.int32), **const, linked=linked.copy(),
                 ever_linked=linked.copy(), hp=z(), ut=z(), sig=z(), tau=z(), qi=r0 * wi,
                 qj=r0 * (1.0 - wi), ci=z(), cj=z(), nx=z(), ny=z(), h=z())


STATE_DTYPES = dict(linked=np.int8, ever_linked=np.int8, slip=np.int8)
"""Dtypes of the pair state arrays that are not float64 (as ``new_pairs`` makes them)."""


@njit(cache=True)
def _merge_sorted_keys(key_new, key_old, keep, n_aut):
    """Linear merge of two sorted pair-key lists: the keys of ``key_new`` (strictly increasing)
    and the keys of ``key_old`` (non-decreasing) with ``keep`` set; ``src`` the first row of
    ``key_old`` holding the key (for every key found there, kept or not), -1 for a new pair."""
    na = key_new.shape[0]
    nb = key_old.shape[0]
    pi = np.empty(na + nb, np.int32)
    pj = np.empty(na + nb, np.int32)
    src = np.empty(na + nb, np.int64)
    a = 0
    b = 0
    m = 0
    while a < na or b < nb:
        if b >= nb or (a < na and key_new[a] < key_old[b]):
            k = key_new[a]
            s = -1
            a += 1
            take = True
        else:
            k = key_old[b]
            s = b
            take = False
            while b < nb and key_old[b] == k:
                take = take or keep[b]
                b += 1
            if a < na and key_new[a] == k:
                a += 1
                take = True
        if take:
            pi[m] = k // n_aut
            pj[m] = k % n_aut
            src[m] = s
            m += 1
    return pi[:m], pj[:m], src[:m]


@njit(cache=True)
def _is_increasing(key, strict):
    for k in range(1, key.shape[0]):
        if key[k] < key[k - 1] or (strict and key[k] == key[k - 1]):
            return False
    return True


@njit(cache=True)
def _merge_column(out, old, fresh, src):
    """``out[k] = old[src[k]]`` where ``src[k] >= 0``, else the next entry of ``fresh``."""
    q = 0
    for k in range(src.shape[0]):
        s = src[k]
        if s >= 0:
            out[k] = old[s]
        else:
            out[k] = fresh[q]
            q += 1


def merge_pairs(old: Pairs, pi, pj, x, d, mat, table, width_factor, period_x, n_aut, x_ref=None) -> Pairs:
    """Pair list (pi, pj) ∪ the linked pairs of ``old``, sorted by key ``pi n_aut + pj``, keeping
    the constants and state of pairs in ``old`` (linked or not); constants of the new pairs from
    :func:`pair_constants` (reference lengths from ``x_ref``, default ``x``), their state as
    :func:`new_pairs` sets it (the image ``wrap`` from ``x``). A linear merge when both key
    lists are sorted (as ``candidate_pairs`` and ``merge_pairs`` make them), else sorted first.
    The arrays of one dtype are the rows of one block (one allocation: a few large pages instead
    of the page faults of some 30 fresh arrays, which dominated the copies)."""
    n_aut = int(n_aut)
    key_new = pi.astype(np.int64) * n_aut + pj
    key_old = old.pi.astype(np.int64) * n_aut + old.pj
    keep = old.linked == 1
    if not _is_increasing(key_new, True):
        key_new = np.unique(key_new)
    order = None
    if not _is_increasing(key_old, False):
        order = np.argsort(key_old, kind="stable")
        key_old, keep = key_old[order], keep[order]
    npi, npj, src = _merge_sorted_keys(key_new, key_old, keep, n_aut)
    if order is not None:
        src = np.where(src >= 0, order[np.maximum(src, 0)], -1)
    fresh = np.flatnonzero(src < 0)
    const = pair_constants(npi[fresh], npj[fresh], x, d, mat, table, width_factor, period_x, x_ref=x_ref)
    m, nf = len(src), len(fresh)
    init = dict(qi=const["r0"] * const["wi"], qj=const["r0"] * (1.0 - const["wi"]))
    fresh_values = {}
    for name in PAIR_CONSTANTS + PAIR_STATE:
        value = const.get(name, init.get(name))
        fresh_values[name] = np.zeros(nf, STATE_DTYPES.get(name, np.float64)) if value is None else value
    cols = {"pi": npi, "pj": npj}
    for dtype in dict.fromkeys(v.dtype for v in fresh_values.values()):
        names = [name for name, v in fresh_values.items() if v.dtype == dtype]
        block = np.empty((len(names), m), dtype)
        for row, name in zip(block, names):
            _merge_column(row, getattr(old, name), fresh_values[name], src)
            cols[name] = row
    return Pairs(**cols)


def adjacency(pi, pj, n):
    """CSR list of the pairs of every automaton: ``adj_pairs[adj_start[i]:adj_start[i+1]]``."""
    ends = np.concatenate([pi, pj]).astype(np.int64)
    ids = np.concatenate([np.arange(len(pi)), np.arange(len(pj))]).astype(np.int64)
    order = np.argsort(ends, kind="stable")
    counts = np.bincount(ends, minlength=n)
    start = np.zeros(n + 1, np.int64)
    np.cumsum(counts, out=start[1:])
    return start, ids[order]


@njit(cache=True)
def _components(n, pi, pj):
    parent = np.arange(n)
    for k in range(pi.shape[0]):
        a = pi[k]
        while parent[a] != a:
            parent[a] = parent[parent[a]]
            a = parent[a]
        b = pj[k]
        while parent[b] != b:
            parent[b] = parent[parent[b]]
            b = parent[b]
        if a != b:
            parent[max(a, b)] = min(a, b)
    for i in range(n):
        a = i
        while parent[a] != a:
            a = parent[a]
        parent[i] = a
    return parent


def connected_components(n, pi, pj) -> np.ndarray:
    """Component label (smallest automaton index) of every automaton over the given pairs."""
    return _components(n, pi.astype(np.int64), pj.astype(np.int64))


def check_packing(packing: Packing, n_materials: int):
    """Refuse invalid sizes, material ids and positions with a message naming the automaton."""
    if len(packing) == 0:
        raise ValueError("the packing holds no automata")
    bad = np.flatnonzero(~np.isfinite(packing.sizes) | (packing.sizes <= 0))
    if len(bad):
        i = bad[0]
        raise ValueError(f"automaton {i} has invalid size d = {packing.sizes[i]!r} (must be a positive "
                         f"finite length in m); {len(bad)} automata affected")
    bad = np.flatnonzero((packing.material < 0) | (packing.material >= n_materials))
    if len(bad):
        i = bad[0]
        raise ValueError(f"automaton {i} has material id {packing.material[i]} but only "
                         f"{n_materials} materials (ids 0..{n_materials - 1}) are given")
    bad = np.flatnonzero(~np.all(np.isfinite(packing.centres), axis=1))
    if len(bad):
        raise ValueError(f"automaton {bad[0]} has a non-finite centre {packing.centres[bad[0]]}")


def build(packing: Packing, materials, bond_tolerance=0.02, overlap_tolerance=0.02,
          allow_disconnected=False, skin=0.3):
    """Automata and pairs of a packing: neighbours closer than ``(d_i+d_j)/2 (1 + bond_tolerance)``
    (or, if the packing has its own ``links``, those pairs with their ``widths`` as contact widths
    S) are linked with r0 = their distance (stress free); a pair closer than
    ``(1 - overlap_tolerance) (d_i+d_j)/2`` is an overlap and refused; several linked
    components are refused unless ``allow_disconnected``."""
    table = M.material_table(materials)
    check_packing(packing, len(table))
    x = packing.centres.copy()
    d = packing.sizes.copy()
    n = len(x)
    mat = packing.material.astype(np.int32)
    period = float(packing.period_x)
    dmin = float(d.min())
    skin_abs = skin * dmin
    pi, pj = candidate_pairs(x, d, max(skin_abs, bond_tolerance * float(d.max())), period)
    if packing.links is not None and len(packing.links):
        keys = np.union1d(pi.astype(np.int64) * n + pj, packing.links[:, 0] * n + packing.links[:, 1])
        pi, pj = (keys // n).astype(np.int32), (keys % n).astype(np.int32)
    dx = x[pj] - x[pi]
    dx[:, 0] = minimum_image(dx[:, 0], period)
    r = np.hypot(dx[:, 0], dx[:, 1])
    contact = 0.5 * (d[pi] + d[pj])
    body = packing.body.astype(np.int32)
    between = body[pi] != body[pj]
    over = np.flatnonzero(between & (r < (1.0 - overlap_tolerance) * contact))
    if len(over):
        k = over[np.argmin(r[over] / contact[over])]
        raise ValueError(f"bodies {body[pi[k]]} and {body[pj[k]]} overlap at the start: automata {pi[k]} "
                         f"(body {body[pi[k]]}) and {pj[k]} (body {body[pj[k]]}) overlap by "
                         f"{contact[k] - r[k]:.6g} m (centre distance {r[k]:.6g} m, contact distance "
                         f"{contact[k]:.6g} m, tolerance {overlap_tolerance:g} x contact distance); "
                         f"{len(over)} overlapping inter-body pairs")
    over = np.flatnonzero(r < (1.0 - overlap_tolerance) * contact)
    if len(over):
        k = over[np.argmin(r[over] / contact[over])]
        raise ValueError(f"automata {pi[k]} and {pj[k]} overlap: centre distance {r[k]:.6g} m is below "
                         f"{1.0 - overlap_tolerance:g} x the contact distance {contact[k]:.6g} m "
                         f"({len(over)} overlapping pairs)")
    S = None
    if packing.links is not None:
        key = pi.astype(np.int64) * n + pj
        key_l = packing.links[:, 0] * n + packing.links[:, 1]
        pos = np.searchsorted(key, key_l)
        own = np.zeros(len(pi), bool)
        own[pos] = True
        linked = (own & ~between).astype(np.int8)
        S = packing.width_factor * np.minimum(d[pi], d[pj])
        S[pos] = packing.widths
    else:
        linked = ((r <= (1.0 + bond_tolerance) * contact) & ~between).astype(np.int8)
    lk = linked == 1
    labels = connected_components(n, pi[lk], pj[lk])
    n_comp = len(np.unique(labels))
    n_bodies = len(np.unique(body))
    if n_comp > n_bodies and not allow_disconnected:
        sizes = np.bincount(np.unique(labels, return_inverse=True)[1])
        iso = int(np.sum(sizes == 1))
        raise ValueError(f"the packing is disconnected: {n_comp} linked components (sizes "
                         f"{sorted(sizes.tolist(), reverse=True)[:5]}...), {iso} isolated automata; "
                         f"({n_bodies} bodies); give separate bodies their own body id "
                         f"(discrete.bodies.combine) or pass allow_disconnected=True")
    r0 = np.where(lk, r, contact)
    const = pair_constants(pi, pj, x, d, mat, table, packing.width_factor, period, r0=r0, S=S)
    const["adh"] = np.where(between, 0.0, const["adh"])
    pairs = new_pairs(pi, pj, const, linked)
    area = packing.cell_area.copy()
    rho = table[mat, M.RHO]
    mass = rho * area
    inertia = mass * d ** 2 / 8.0
    z = lambda: np.zeros(n)
    aut = Automata(x=x, v=np.zeros((n, 2)), rot=z(), omg=z(), mass=mass, inertia=inertia, size=d,
                   area=area, material=mat, flag=np.zeros(n, np.int8), gmod=table[mat, M.G].copy(),
                   lam_eff=table[mat, M.LAM].copy(), theta=z(), vol=area.copy(), coverage=np.ones(n),
                   finv=np.zeros((n, 3)), damage=z(), plastic_strain=z(), stress=np.zeros((n, 3)),
                   stress_intensity=z(), mean_stress=z(), return_factor=np.ones(n),
                   force=np.zeros((n, 2)), torque=z(), force_ext=np.zeros((n, 2)),
                   cons=np.zeros((n, 3), np.int8), vpres=np.zeros((n, 3)), body=body)
    return aut, pairs, table, n_comp


@njit(cache=True)
def _linked_to(start, nbrs, a, b):
    for s in range(start[a], start[a + 1]):
        if nbrs[s] == b:
            return True
    return False


@njit(cache=True)
def _clip_sectors(n, start, nbrs, angs, pids, npair, frac, side, count):
    tol = 1e-6
    for i in range(n):
        s0 = start[i]
        m = start[i + 1] - s0
        if m == 0:
            continue
        inside = np.zeros(m)
        for q in range(m):
            a = nbrs[s0 + q]
            b = nbrs[s0 + (q + 1) % m]
            gap = angs[s0 + (q + 1) % m] - angs[s0 + q]
            if q == m - 1:
                gap += 2.0 * math.pi
            if m < 2 or gap >= math.pi - tol:
                continue
            # a closed lattice face between i, a and b: triangle (a-b linked) or square
            # (a and b share a linked neighbour other than i)
            closed = _linked_to(start, nbrs, a, b)
            if not closed:
                for sa in range(start[a], start[a + 1]):
                    c = nbrs[sa]
                    if c != i and _linked_to(start, nbrs, b, c):
                        closed = True
                        break
            if closed:
                inside[q] = 1.0
                frac[i] += gap / (2.0 * math.pi)
        for q in range(m):
            k = pids[s0 + q]
            before = inside[(q - 1) % m]
            side[k] += 0.5 * (inside[q] + before)
            count[k] += 1.0


def clipped_cell_fractions(x, pi, pj, linked, period_x=0.0, floor_area=1.0 / 6.0, floor_width=0.5):
    """Body-clipped Voronoi cells of a lattice packing (THEORY.md T12).

    The body is the union of the closed lattice faces (triangles of the hexagonal lattice,
    squares of the square one) of linked automata; an automaton on a free surface represents
    only the part of its Voronoi cell inside the body. Returns the area fraction of every
    automaton (sum of the angles of its sectors that lie in a closed face / 2 pi: 1/2 on a flat
    surface, 1 in the bulk) and the contact-width fraction of every pair (half per side of the
    bond that lies in a closed face, averaged over the two ends; 1/2 along a flat surface row),
    floored at ``floor_area`` / ``floor_width`` for automata and bonds outside every face.
    """
    n = len(x)
    lk = np.flatnonzero(linked == 1)
    dx = x[pj[lk]] - x[pi[lk]]
    dx[:, 0] = minimum_image(dx[:, 0], period_x)
    ang = np.arctan2(dx[:, 1], dx[:, 0])
    ends = np.concatenate([pi[lk], pj[lk]]).astype(np.int64)
    others = np.concatenate([pj[lk], pi[lk]]).astype(np.int64)
    angs = np.mod(np.concatenate([ang, ang + math.pi]), 2.0 * math.pi)
    pids = np.concatenate([lk, lk]).astype(np.int64)
    order = np.lexsort((angs, ends))
    ends, others, angs, pids = ends[order], others[order], angs[order], pids[order]
    start = np.searchsorted(ends, np.arange(n + 1)).astype(np.int64)
    frac = np.zeros(n)
    side = np.zeros(len(linked))
    count = np.zeros(len(linked))
    _clip_sectors(n, start, others, angs, pids, len(linked), frac, side, count)
    width = np.ones(len(linked))
    has = count > 0
    width[has] = side[has] / count[has]
    return np.maximum(frac, floor_area), np.maximum(width, floor_width)


def _is_state_value(value) -> bool:
    return isinstance(value, (np.ndarray, np.generic, float, int)) and not isinstance(value, bool)


def attribute_state(obj, skip: tuple[str, ...] = ()) -> dict[str, np.ndarray]:
    """Every numeric attribute of ``obj`` (arrays, numbers; not callables, objects, None, bools)
    as arrays, for checkpoints; ``skip`` names attributes left out (constants rebuilt identically)."""
    return {name: np.array(value) for name, value in vars(obj).items()
            if name not in skip and _is_state_value(value)}


def load_attribute_state(obj, state: dict, what: str) -> None:
    """Inverse of :func:`attribute_state`: arrays of an unchanged shape and dtype are copied in place
    (views held elsewhere stay valid), others replaced, numbers restored with their Python type;
    ValueError naming ``what`` and the attribute if ``obj`` has no such attribute."""
    have = vars(obj)
    for name, value in state.items():
        if name not in have and not name.startswith("_"):
            raise ValueError(f"{what}: the state has attribute {name!r}, this object has none")
        old = have.get(name)
        value = np.asarray(value)
        if isinstance(old, np.ndarray):
            if old.shape == value.shape and old.dtype == value.dtype:
                np.copyto(old, value)
            else:
                setattr(obj, name, value.astype(old.dtype, copy=True))
        elif isinstance(old, float) or (old is None and value.dtype.kind == "f" and value.ndim == 0):
            setattr(obj, name, float(value))
        elif isinstance(old, int) or (old is None and value.dtype.kind in "iu" and value.ndim == 0):
            setattr(obj, name, int(value))
        elif isinstance(old, np.generic):
            setattr(obj, name, value.astype(old.dtype)[()])
        else:
            setattr(obj, name, value.copy())


def dataclass_state(obj) -> dict[str, np.ndarray]:
    """Every array field of an :class:`Automata` or :class:`Pairs` (copies)."""
    return {f.name: np.array(getattr(obj, f.name)) for f in fields(obj)}


def pairs_from_state(state: dict) -> Pairs:
    """Pairs with the arrays of a :func:`dataclass_state` (dtypes kept)."""
    missing = [f.name for f in fields(Pairs) if f.name not in state]
    if missing:
        raise ValueError(f"pair state lacks the arrays {missing}")
    return Pairs(**{f.name: np.array(state[f.name]) for f in fields(Pairs)})
