"""Packings of equal automata: hexagonal close packing, square packing, random dense packing.

2D, unit thickness. Per automaton of size d the packing defines the cell area (the Voronoi
cell: ``sqrt(3)/2 d^2`` hexagonal, ``d^2`` square) and the contact width
(``S = d / sqrt(3)`` hexagonal, ``S = d`` square); docs/DESIGN.md section 4. A ``random``
packing (:func:`random_fill`) carries its own per-automaton Voronoi cell areas and its bonded
pairs (``links``) with their Voronoi edge lengths (``widths``) as contact widths.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Callable, Sequence

import numpy as np

KINDS = ("hex", "square", "random")


@dataclass
class Packing:
    """Automata centres (n, 2), sizes d (n,), material ids (n,), lattice kind and body ids.

    ``period_x`` > 0 makes the packing periodic along x with that period. ``body`` (n,) is the
    body every automaton belongs to (default 0): pairs inside a body link by the distance
    rule, pairs between bodies start unlinked (contact only, THEORY.md C1); see
    ``discrete.bodies.combine``.

    ``area`` (n,): per-automaton cell areas (default the lattice cell of ``kind``); ``links``
    (m, 2) with ``widths`` (m,): the pairs (i < j) that start linked and their contact widths S
    (default: the distance rule of ``state.build`` and the lattice width factor). A ``random``
    packing needs all three.
    """

    centres: np.ndarray
    sizes: np.ndarray
    material: np.ndarray
    kind: str = "hex"
    period_x: float = 0.0
    body: np.ndarray | None = None
    area: np.ndarray | None = None
    links: np.ndarray | None = None
    widths: np.ndarray | None = None

    def __post_init__(self):
        self.centres = np.ascontiguousarray(self.centres, dtype=np.float64).reshape(-1, 2)
        n = len(self.centres)
        self.sizes = np.broadcast_to(np.asarray(self.sizes, dtype=np.float64), (n,)).copy()
        self.material = np.broadcast_to(np.asarray(self.material, dtype=np.int32), (n,)).copy()
        body = 0 if self.body is None else self.body
        self.body = np.broadcast_to(np.asarray(body, dtype=np.int32), (n,)).copy()
        if self.kind not in KINDS:
            raise ValueError(f"packing kind {self.kind!r} is not one of {KINDS}")
        if self.area is not None:
            self.area = np.broadcast_to(np.asarray(self.area, dtype=np.float64), (n,)).copy()
        if (self.links is None) != (self.widths is None):
            raise ValueError("packing: give links and widths together (the bonded pairs and their contact widths)")
        if self.links is not None:
            self.links = np.asarray(self.links, dtype=np.int64).reshape(-1, 2)
            self.widths = np.asarray(self.widths, dtype=np.float64).reshape(-1)
            if len(self.widths) != len(self.links):
                raise ValueError(f"packing: {len(self.links)} links but {len(self.widths)} widths")
            if len(self.links) and (self.links.min() < 0 or self.links.max() >= n
                                    or np.any(self.links[:, 0] >= self.links[:, 1])):
                raise ValueError(f"packing: links must be pairs (i, j) with 0 <= i < j < {n}")
        if self.kind == "random" and (self.area is None or self.links is None):
            raise ValueError("a 'random' packing needs its cell areas (area), links and widths "
                             "(build it with discrete.packing.random_fill)")

    def __len__(self) -> int:
        return len(self.centres)

    @property
    def cell_area(self) -> np.ndarray:
        if self.area is not None:
            return self.area.copy()
        if self.kind == "hex":
            return 0.5 * math.sqrt(3.0) * self.sizes ** 2
        return self.sizes ** 2

    @property
    def width_factor(self) -> float:
        """Contact width / automaton size (of the pairs without a width of their own: all of a
        lattice, the later contacts of a random packing, which takes the hexagonal value)."""
        return 1.0 if self.kind == "square" else 1.0 / math.sqrt(3.0)

    def select(self, mask: np.ndarray) -> "Packing":
        mask = np.asarray(mask, dtype=bool)
        extra = {}
        if self.area is not None:
            extra["area"] = self.area[mask]
        if self.links is not None:
            new = np.cumsum(mask) - 1
            both = mask[self.links[:, 0]] & mask[self.links[:, 1]]
            extra.update(links=new[self.links[both]], widths=self.widths[both])
        return replace(self, centres=self.centres[mask], sizes=self.sizes[mask],
                       material=self.material[mask], body=self.body[mask], **extra)

    def assign_material(self, region: Callable[[np.ndarray, np.ndarray], np.ndarray],
                        material_id: int) -> "Packing":
        """Set ``material_id`` where ``region(x, y)`` is true (several materials by region)."""
        mask = np.asarray(region(self.centres[:, 0], self.centres[:, 1]), dtype=bool)
        material = self.material.copy()
        material[mask] = material_id
        return replace(self, material=material)

    def below_profile(self, profile: Callable[[np.ndarray], np.ndarray]) -> "Packing":
        """Keep automata whose centre lies below the height profile ``y = profile(x)`` (rough top)."""
        x, y = self.centres[:, 0], self.centres[:, 1]
        return self.select(y <= np.asarray(profile(x), dtype=np.float64) + 1e-9 * self.sizes)

    def shifted(self, dx: float, dy: float) -> "Packing":
        return replace(self, centres=self.centres + np.array([dx, dy]))


def _check_size(d: float, width: float, height: float):
    if not (math.isfinite(d) and d > 0):
        raise ValueError(f"automaton size d = {d!r} must be a positive finite length (m)")
    if not (width >= d and height >= d):
        raise ValueError(f"box {width!r} x {height!r} m cannot hold an automaton of size {d!r} m")


def lattice_points(kind: str, d: float, xmin: float, xmax: float, ymin: float, ymax: float,
                   angle: float = 0.0, origin=(0.0, 0.0)) -> np.ndarray:
    """Lattice sites of a hexagonal or square lattice (spacing d, rotated by ``angle`` rad
    about ``origin``) inside the rectangle [xmin, xmax] x [ymin, ymax]."""
    if kind == "hex":
        a1 = np.array([d, 0.0])
        a2 = np.array([0.5 * d, 0.5 * math.sqrt(3.0) * d])
    elif kind == "square":
        a1 = np.array([d, 0.0])
        a2 = np.array([0.0, d])
    else:
        raise ValueError(f"packing kind {kind!r} is not one of {KINDS}")
    c, s = math.cos(angle), math.sin(angle)
    rot = np.array([[c, -s], [s, c]])
    a1, a2 = rot @ a1, rot @ a2
    corners = np.array([[xmin, ymin], [xmax, ymin], [xmin, ymax], [xmax, ymax]]) - np.asarray(origin)
    basis_inv = np.linalg.inv(np.column_stack([a1, a2]))
    ij = corners @ basis_inv.T
    i0, j0 = np.floor(ij.min(axis=0)).astype(int) - 1
    i1, j1 = np.ceil(ij.max(axis=0)).astype(int) + 1
    jj, ii = np.meshgrid(np.arange(j0, j1 + 1), np.arange(i0, i1 + 1), indexing="ij")
    pts = np.asarray(origin) + ii.reshape(-1, 1) * a1 + jj.reshape(-1, 1) * a2
    tol = 1e-9 * d
    keep = ((pts[:, 0] >= xmin - tol) & (pts[:, 0] <= xmax + tol)
            & (pts[:, 1] >= ymin - tol) & (pts[:, 1] <= ymax + tol))
    pts = pts[keep]
    order = np.lexsort((pts[:, 0], pts[:, 1]))
    return np.ascontiguousarray(pts[order])


def _jitter(pts: np.ndarray, d: float, jitter: float, seed: int) -> np.ndarray:
    if jitter == 0.0:
        return pts
    if not (0.0 <= jitter <= 0.2):
        raise ValueError(f"jitter = {jitter!r} must be in [0, 0.2] (fraction of the automaton size)")
    rng = np.random.default_rng(seed)
    return pts + rng.uniform(-0.5, 0.5, pts.shape) * jitter * d


def box(width: float, height: float, d: float, kind: str = "hex", origin=(0.0, 0.0),
        angle: float = 0.0, jitter: float = 0.0, seed: int = 0, material: int = 0,
        periodic_x: bool = False) -> Packing:
    """Fill the box [x0, x0+width] x [y0, y0+height] with automata of size d.

    Disc centres stay d/2 inside the box. ``periodic_x`` makes the x period ``round(width/d) d``
    (lattice rows along x, ``angle`` must be 0).
    """
    _check_size(d, width, height)
    x0, y0 = origin
    if periodic_x:
        if angle != 0.0:
            raise ValueError("a periodic packing needs lattice rows along x (angle = 0)")
        nx = int(round(width / d))
        period = nx * d
        pts = lattice_points(kind, d, x0, x0 + period - 0.5 * d, y0 + 0.5 * d, y0 + height - 0.5 * d,
                             origin=(x0, y0 + 0.5 * d))
        if kind == "hex":
            nrow = np.round((pts[:, 1] - (y0 + 0.5 * d)) / (0.5 * math.sqrt(3.0) * d)).astype(int)
            pts[:, 0] = x0 + np.mod(pts[:, 0] - x0, period)
            pts = pts[np.lexsort((pts[:, 0], nrow))]
        pts = _jitter(pts, d, jitter, seed)
        return Packing(pts, d, material, kind, period_x=period)
    pts = lattice_points(kind, d, x0 + 0.5 * d, x0 + width - 0.5 * d, y0 + 0.5 * d,
                         y0 + height - 0.5 * d, angle=angle, origin=(x0 + 0.5 * d, y0 + 0.5 * d))
    return Packing(_jitter(pts, d, jitter, seed), d, material, kind)


def polygon(vertices: Sequence[Sequence[float]], d: float, kind: str = "hex", angle: float = 0.0,
            jitter: float = 0.0, seed: int = 0, material: int = 0) -> Packing:
    """Fill a closed polygon (vertices in order, e.g. the boundary of a gmsh surface) with
    automata whose centres lie inside it."""
    from matplotlib.path import Path

    verts = np.asarray(vertices, dtype=np.float64)
    if verts.ndim != 2 or verts.shape[1] != 2 or len(verts) < 3:
        raise ValueError("polygon needs at least 3 vertices given as (x, y) pairs")
    xmin, ymin = verts.min(axis=0)
    xmax, ymax = verts.max(axis=0)
    _check_size(d, xmax - xmin, ymax - ymin)
    pts = lattice_points(kind, d, xmin, xmax, ymin, ymax, angle=angle, origin=(xmin + 0.5 * d, ymin + 0.5 * d))
    inside = Path(verts).contains_points(pts, radius=-1e-9 * d)
    pts = pts[inside]
    if len(pts) == 0:
        raise ValueError("the polygon holds no automaton of this size")
    return Packing(_jitter(pts, d, jitter, seed), d, material, kind)


def concatenate(*packings: Packing) -> Packing:
    """Join packings of the same kind keeping their body ids (``discrete.bodies.combine``
    gives every packing its own body)."""
    kinds = {p.kind for p in packings}
    if len(kinds) != 1:
        raise ValueError(f"cannot join packings of different kinds {sorted(kinds)}")
    periods = {p.period_x for p in packings}
    if len(periods) != 1:
        raise ValueError("cannot join packings with different x periods")
    extra = {}
    if any(p.area is not None for p in packings):
        extra["area"] = np.concatenate([p.cell_area for p in packings])
    if any(p.links is not None for p in packings):
        if not all(p.links is not None for p in packings):
            raise ValueError("cannot join packings with and without their own links")
        offsets = np.cumsum([0] + [len(p) for p in packings[:-1]])
        extra["links"] = np.vstack([p.links + o for p, o in zip(packings, offsets)])
        extra["widths"] = np.concatenate([p.widths for p in packings])
    return Packing(np.vstack([p.centres for p in packings]), np.concatenate([p.sizes for p in packings]),
                   np.concatenate([p.material for p in packings]), kinds.pop(), period_x=periods.pop(),
                   body=np.concatenate([p.body for p in packings]), **extra)


def inside_loops(points: np.ndarray, loops: Sequence[np.ndarray], tol: float) -> np.ndarray:
    """Points inside the region bounded by closed polylines (even-odd rule: holes are loops
    inside loops) or within ``tol`` of a boundary segment."""
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    inside = np.zeros(len(pts), bool)
    near = np.zeros(len(pts), bool)
    for loop in loops:
        a = np.asarray(loop, dtype=np.float64)
        b = np.roll(a, -1, axis=0)
        for s in range(0, len(pts), 4096):
            p = pts[s:s + 4096, None, :]
            ya, yb = a[None, :, 1], b[None, :, 1]
            cross = (ya > p[..., 1]) != (yb > p[..., 1])
            with np.errstate(divide="ignore", invalid="ignore"):
                xc = a[None, :, 0] + (p[..., 1] - ya) * (b[None, :, 0] - a[None, :, 0]) / (yb - ya)
            inside[s:s + 4096] ^= (np.sum(cross & (p[..., 0] < xc), axis=1) % 2).astype(bool)
            ab = (b - a)[None]
            t = np.clip(np.sum((p - a[None]) * ab, axis=-1) / np.maximum(np.sum(ab * ab, axis=-1), 1e-300), 0.0, 1.0)
            dist = np.linalg.norm(p - (a[None] + t[..., None] * ab), axis=-1)
            near[s:s + 4096] |= dist.min(axis=1) <= tol
    return inside | near


def carve(loops: Sequence[np.ndarray], d: float, kind: str = "hex", origin=(0.0, 0.0), angle: float = 0.0,
          material: int = 0, periodic_x: bool = False, keep=None) -> Packing:
    """Lattice sites (spacing d, a site at ``origin``, rotated by ``angle``) inside the region of
    the closed polylines ``loops`` (e.g. a gmsh surface's boundary) or on its boundary (within
    1e-6 d): the boundary passes through the centres of the surface automata, whose cells the
    engine clips (THEORY.md T12). ``periodic_x``: the packing is periodic with the region's width
    (its x extent, a whole number of d), the sites on its right edge dropped (they are the left
    edge's images). ``keep(x, y)``: an extra mask (e.g. below a rough profile)."""
    if not (math.isfinite(d) and d > 0):
        raise ValueError(f"automaton size d = {d!r} must be a positive finite length (m)")
    if not loops:
        raise ValueError("carve needs at least one closed loop")
    allpts = np.concatenate([np.asarray(lp, dtype=np.float64) for lp in loops])
    xmin, ymin = allpts.min(axis=0)
    xmax, ymax = allpts.max(axis=0)
    _check_size(d, xmax - xmin + d, ymax - ymin + d)
    tol = 1e-6 * d
    pts = lattice_points(kind, d, xmin - tol, xmax + tol, ymin - tol, ymax + tol, angle=angle, origin=origin)
    pts = pts[inside_loops(pts, loops, tol)]
    period = 0.0
    if periodic_x:
        if angle != 0.0:
            raise ValueError("a periodic packing needs lattice rows along x (angle = 0)")
        period = float(xmax - xmin)
        if abs(period / d - round(period / d)) > 1e-6:
            raise ValueError(f"periodic_x: the region's width {period:.6g} m is not a whole number of automaton "
                             f"sizes {d:.6g} m")
        pts = pts[pts[:, 0] < xmax - 0.5 * tol - 1e-3 * d]
    if keep is not None:
        pts = pts[np.asarray(keep(pts[:, 0], pts[:, 1]), dtype=bool)]
    if len(pts) == 0:
        raise ValueError("the region holds no automaton of this size")
    return Packing(pts, d, material, kind, period_x=period)


def loop_points(loop: np.ndarray, d: float, corner_angle: float = math.radians(15.0),
                anchors: np.ndarray | None = None) -> np.ndarray:
    """Points along a closed polyline: its corners (direction change above ``corner_angle``) and the
    vertices at ``anchors`` (e.g. the FE nodes of an interface), and on every run between two of
    them equal arc-length steps ``L / floor(L / d)`` (>= d, = d on a run that is a whole number of d
    long, as the interface commensurability check requires)."""
    a = np.asarray(loop, dtype=np.float64).reshape(-1, 2)
    if len(a) > 1 and np.allclose(a[0], a[-1]):
        a = a[:-1]
    m = len(a)
    if m < 3:
        raise ValueError(f"a closed loop needs at least 3 vertices, got {m}")
    e_in = a - np.roll(a, 1, axis=0)
    e_out = np.roll(a, -1, axis=0) - a
    turn = np.abs(np.arctan2(e_in[:, 0] * e_out[:, 1] - e_in[:, 1] * e_out[:, 0], np.sum(e_in * e_out, axis=1)))
    brk = turn > corner_angle
    if anchors is not None and len(anchors):
        from scipy.spatial import cKDTree
        dist, _ = cKDTree(np.asarray(anchors, dtype=np.float64).reshape(-1, 2)).query(a)
        brk |= dist <= 1e-9 * max(d, float(np.ptp(a)))
    corners = np.flatnonzero(brk)
    if len(corners) == 0:
        corners = np.array([0])
    pts = []
    for c0, c1 in zip(corners, np.roll(corners, -1)):
        steps = int((c1 - c0) % m) or m
        run = a[(c0 + np.arange(steps + 1)) % m]
        arc = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(run, axis=0).T))])
        k = max(1, int(math.floor(arc[-1] / d + 1e-9)))
        s = arc[-1] * np.arange(k) / k
        pts.append(np.column_stack([np.interp(s, arc, run[:, 0]), np.interp(s, arc, run[:, 1])]))
    return np.vstack(pts)


def _signed_area(a: np.ndarray) -> float:
    x, y = a[:, 0], a[:, 1]
    return 0.5 * float(x @ np.roll(y, -1) - y @ np.roll(x, -1))


def region_area(loops: Sequence[np.ndarray]) -> float:
    """Area of the region bounded by closed polylines (even-odd rule, as :func:`inside_loops`)."""
    loops = [np.asarray(lp, dtype=np.float64) for lp in loops]
    total = 0.0
    for k, lp in enumerate(loops):
        depth = sum(bool(inside_loops(lp[:1], [o], 0.0)[0]) for q, o in enumerate(loops) if q != k)
        total += (-1.0) ** depth * abs(_signed_area(lp))
    return total


def _mirror_images(x: np.ndarray, loops, d: float, reach: float) -> np.ndarray:
    """Images of the points within ``reach`` of a boundary segment reflected across its line, kept
    when they fall outside the region (they bound the Voronoi cells of the surface automata)."""
    images = []
    for lp in loops:
        a = np.asarray(lp, dtype=np.float64)
        b = np.roll(a, -1, axis=0)
        for p, q in zip(a, b):
            ab = q - p
            L2 = float(ab @ ab)
            if L2 == 0.0:
                continue
            t = (x - p) @ ab / L2
            foot = p + np.outer(t, ab)
            off = x - foot
            dist = np.hypot(off[:, 0], off[:, 1])
            near = (t > -reach / math.sqrt(L2)) & (t < 1.0 + reach / math.sqrt(L2)) & (dist < reach) & (dist > 1e-6 * d)
            if near.any():
                images.append(x[near] - 2.0 * off[near])
    if not images:
        return np.zeros((0, 2))
    img = np.vstack(images)
    img = img[~inside_loops(img, loops, 1e-6 * d)]
    key = np.round(img / (1e-7 * d)).astype(np.int64)
    _, first = np.unique(key, axis=0, return_index=True)
    return img[np.sort(first)]


def _cells(x: np.ndarray, loops, d: float):
    """scipy Voronoi of ``x`` with the mirror images and a far frame; per point its cell area,
    centroid and whether the cell is open."""
    from scipy.spatial import Voronoi

    n = len(x)
    img = _mirror_images(x, loops, d, 2.5 * d)
    lo, hi = x.min(axis=0) - 20.0 * d, x.max(axis=0) + 20.0 * d
    frame = np.array([[lo[0], lo[1]], [hi[0], lo[1]], [hi[0], hi[1]], [lo[0], hi[1]]])
    vor = Voronoi(np.vstack([x, img, frame]))
    regions = [vor.regions[r] for r in vor.point_region[:n]]
    lens = np.array([len(r) for r in regions])
    owner = np.repeat(np.arange(n), lens)
    vid = np.concatenate([np.asarray(r, dtype=np.int64) for r in regions]) if n else np.zeros(0, np.int64)
    open_cell = np.zeros(n, bool)
    np.logical_or.at(open_cell, owner, vid < 0)
    open_cell |= lens < 3
    v = vor.vertices[np.maximum(vid, 0)]
    ang = np.arctan2(v[:, 1] - x[owner, 1], v[:, 0] - x[owner, 0])
    order = np.lexsort((ang, owner))
    v, owner_s = v[order], owner[order]
    start = np.concatenate([[0], np.cumsum(lens)])
    nxt = np.arange(len(v)) + 1
    nxt[start[1:][lens > 0] - 1] = start[:-1][lens > 0]
    cross = v[:, 0] * v[nxt, 1] - v[:, 1] * v[nxt, 0]
    area = 0.5 * np.bincount(owner_s, weights=cross, minlength=n)
    with np.errstate(divide="ignore", invalid="ignore"):
        cx = np.bincount(owner_s, weights=(v[:, 0] + v[nxt, 0]) * cross, minlength=n) / (6.0 * area)
        cy = np.bincount(owner_s, weights=(v[:, 1] + v[nxt, 1]) * cross, minlength=n) / (6.0 * area)
    return vor, area, np.column_stack([cx, cy]), open_cell


def voronoi_cells(x: np.ndarray, loops, d: float, bond: float = 2.0):
    """Voronoi cells of the points ``x`` in the region of ``loops``, the region's boundary made a
    mirror plane (the points near it reflected across it): per point the area of its cell (a
    surface point on a straight boundary gets the full, mirror-symmetric cell: twice the part inside,
    which the engine's surface clipping, THEORY.md T12, halves again), and the Delaunay neighbours
    (i < j) closer than ``bond`` d with the length of their common Voronoi edge. A cell or edge the
    mirrors leave unbounded or larger than 3 hexagonal cells (convex corners) takes the hexagonal
    cell sqrt(3)/2 d^2 or width d / sqrt(3). Returns (area, links, widths, n_fallback)."""
    x = np.asarray(x, dtype=np.float64)
    n = len(x)
    vor, area, _, open_cell = _cells(x, loops, d)
    hex_area = 0.5 * math.sqrt(3.0) * d * d
    bad = open_cell | ~(area > 0) | (area > 3.0 * hex_area)
    area[bad] = hex_area
    rp = vor.ridge_points
    rv = np.array([rv if len(rv) == 2 else [-1, -1] for rv in vor.ridge_vertices], dtype=np.int64).reshape(-1, 2)
    real = (rp[:, 0] < n) & (rp[:, 1] < n)
    rp, rv = np.sort(rp[real], axis=1), rv[real]
    r = np.hypot(*(x[rp[:, 1]] - x[rp[:, 0]]).T)
    keep = r <= bond * d * (1.0 + 1e-12)
    rp, rv = rp[keep], rv[keep]
    width = np.hypot(*(vor.vertices[np.maximum(rv[:, 1], 0)] - vor.vertices[np.maximum(rv[:, 0], 0)]).T)
    wbad = np.any(rv < 0, axis=1) | (width > 2.0 * d)
    width[wbad] = d / math.sqrt(3.0)
    order = np.lexsort((rp[:, 1], rp[:, 0]))
    return area, rp[order], width[order], int(bad.sum() + wbad.sum())


def _relax(bnd: np.ndarray, xi: np.ndarray, loops, spacing: float, sweeps: int, d: float) -> np.ndarray:
    """``sweeps`` sweeps of pairwise repulsion: every pair closer than ``spacing`` is pushed apart by
    its deficit (shared by two free points; the fixed boundary points ``bnd`` do not move); moves
    that leave the region are undone."""
    from scipy.spatial import cKDTree

    nb = len(bnd)
    n = nb + len(xi)
    bnd_tree = cKDTree(bnd)
    near = np.zeros(len(xi), bool)
    for sweep in range(sweeps):
        if sweep % 8 == 0:
            near = bnd_tree.query(xi, distance_upper_bound=4.0 * d)[0] < 4.0 * d
        x = np.vstack([bnd, xi])
        pr = cKDTree(x).query_pairs(spacing, output_type="ndarray")
        if len(pr) == 0:
            break
        dx = x[pr[:, 1]] - x[pr[:, 0]]
        r = np.maximum(np.hypot(dx[:, 0], dx[:, 1]), 1e-9 * d)
        if float(np.max(spacing - r)) < 1e-9 * d:
            break
        free_i, free_j = pr[:, 0] >= nb, pr[:, 1] >= nb
        share = np.where(free_i & free_j, 0.5, 1.0)
        push = ((spacing - r) * share / r)[:, None] * dx
        disp = np.empty_like(x)
        for c in range(2):
            disp[:, c] = (np.bincount(pr[:, 1], push[:, c] * free_j, n)
                          - np.bincount(pr[:, 0], push[:, c] * free_i, n))
        moved = xi + 0.5 * disp[nb:]
        out = np.zeros(len(xi), bool)
        out[near] = ~inside_loops(moved[near], loops, 0.0)
        moved[out] = xi[out]
        xi = moved
    return xi


def _void_centres(x: np.ndarray, loops, clearance: float) -> np.ndarray:
    """Circumcentres of the Delaunay triangles of ``x`` inside the region whose circumradius is at
    least ``clearance`` (holes a new point fits in), largest first, at least ``clearance`` apart."""
    from scipy.spatial import Delaunay, cKDTree

    tri = Delaunay(x).simplices
    a, b, c = x[tri[:, 0]], x[tri[:, 1]], x[tri[:, 2]]
    ab, ac = b - a, c - a
    den = 2.0 * (ab[:, 0] * ac[:, 1] - ab[:, 1] * ac[:, 0])
    ok = np.abs(den) > 1e-300
    ab2, ac2 = np.sum(ab * ab, axis=1), np.sum(ac * ac, axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        ux = (ac[:, 1] * ab2 - ab[:, 1] * ac2) / den
        uy = (ab[:, 0] * ac2 - ac[:, 0] * ab2) / den
    R = np.hypot(ux, uy)
    cand = (a + np.column_stack([ux, uy]))[ok & (R >= clearance)]
    R = R[ok & (R >= clearance)]
    if len(cand) == 0:
        return cand
    keep = inside_loops(cand, loops, 0.0)
    cand, R = cand[keep], R[keep]
    order = np.lexsort((cand[:, 1], cand[:, 0], -R))
    cand = cand[order]
    taken = np.zeros(len(cand), bool)
    blocked = np.zeros(len(cand), bool)
    near = cKDTree(cand).query_ball_point(cand, clearance) if len(cand) else []
    for k in range(len(cand)):
        if blocked[k]:
            continue
        taken[k] = True
        blocked[near[k]] = True
    return cand[taken]


def random_fill(loops: Sequence[np.ndarray], d: float, seed: int = 0, material: int = 0, start: float = 0.5,
                cycles: int = 8, insert: float = 0.8, margin: float = 0.06, sweeps: int = 40,
                lloyd: int = 20, bond: float = 2.0, anchors: np.ndarray | None = None) -> Packing:
    """A random dense packing of equal automata (size d) in the region of closed polylines ``loops``.

    Points on the boundary (:func:`loop_points`: corners, the loop vertices at ``anchors``, and
    steps >= d between them, d on runs of whole d) stay fixed. ``start`` x the hexagonal number of automata (area / (sqrt(3)/2 d^2)) are placed
    uniformly at random (``numpy.random.default_rng(seed)``: the same seed gives the same packing);
    then ``cycles`` times: ``sweeps`` sweeps of pairwise repulsion to the spacing (1 + ``margin``) d
    (:func:`_relax`) and a new point in every hole (Delaunay circumcentre with circumradius >=
    ``insert`` d, :func:`_void_centres`); then ``lloyd`` Lloyd sweeps (every interior point moved
    to the centroid of its Voronoi cell, each followed by a relaxation) even out the spacing.
    Interior points still closer than d to any point are removed, and every hole that holds a
    point at distance >= d from all others (circumradius >= d) gets one, so every centre distance
    is >= d (except between boundary points of a curved run).

    Bonds (``links``): the Delaunay neighbours (of the points with the boundary as a mirror plane)
    closer than ``bond`` d, contact width their Voronoi edge (``widths``); cell areas the Voronoi
    cells (``area``, :func:`voronoi_cells`). The default ``bond = 2`` keeps every Delaunay edge of
    the relaxed packing (Voronoi cells and edges are then a consistent dual: the cell is the sum
    of the triangles S r / 4 of its bonds); a cut at 1.2 d leaves faces the engine's surface
    clipping (THEORY.md T12) takes for free surface and drops rigidity (measured in the report)."""
    from scipy.spatial import cKDTree

    if not (math.isfinite(d) and d > 0):
        raise ValueError(f"automaton size d = {d!r} must be a positive finite length (m)")
    if not (0.0 <= start <= 0.9):
        raise ValueError(f"random packing start = {start!r} must be in [0, 0.9] (fraction of the hexagonal count)")
    if not (0.5 <= insert <= 1.2):
        raise ValueError(f"random packing insert = {insert!r} must be in [0.5, 1.2] (hole radius / d)")
    if not (0.0 <= margin <= 0.2):
        raise ValueError(f"random packing margin = {margin!r} must be in [0, 0.2] (fraction of d)")
    if not (1.0 < bond <= 2.0):
        raise ValueError(f"random packing bond = {bond!r} must be in (1, 2] (bond distance / d)")
    if not loops:
        raise ValueError("random_fill needs at least one closed loop")
    loops = [np.asarray(lp, dtype=np.float64).reshape(-1, 2) for lp in loops]
    rng = np.random.default_rng(seed)
    bnd = np.vstack([loop_points(lp, d, anchors=anchors) for lp in loops])
    bnd_tree = cKDTree(bnd)
    n_int = max(0, int(round(start * region_area(loops) / (0.5 * math.sqrt(3.0) * d * d))))
    allpts = np.vstack(loops)
    lo, hi = allpts.min(axis=0), allpts.max(axis=0)
    xi = np.zeros((0, 2))
    for _ in range(200):
        if len(xi) >= n_int:
            break
        c = rng.uniform(lo, hi, (max(2 * (n_int - len(xi)), 16), 2))
        c = c[inside_loops(c, loops, 0.0) & (bnd_tree.query(c)[0] > 0.5 * d)]
        xi = np.vstack([xi, c])
    xi = xi[:n_int]
    nb = len(bnd)
    spacing = (1.0 + margin) * d
    for _ in range(cycles):
        xi = _relax(bnd, xi, loops, spacing, sweeps, d)
        holes = _void_centres(np.vstack([bnd, xi]), loops, insert * d)
        if len(holes) == 0:
            break
        xi = np.vstack([xi, holes])
    xi = _relax(bnd, xi, loops, spacing, 3 * sweeps, d)
    for _ in range(lloyd):
        _, _, centroid, open_cell = _cells(np.vstack([bnd, xi]), loops, d)
        c = centroid[nb:]
        ok = ~open_cell[nb:] & np.all(np.isfinite(c), axis=1)
        ok[ok] = inside_loops(c[ok], loops, 0.0)
        xi = _relax(bnd, np.where(ok[:, None], c, xi), loops, spacing, sweeps, d)
    while len(xi):
        x = np.vstack([bnd, xi])
        pr = cKDTree(x).query_pairs(d * (1.0 - 1e-12), output_type="ndarray")
        pr = pr[(pr[:, 0] >= nb) | (pr[:, 1] >= nb)] if len(pr) else pr
        if len(pr) == 0:
            break
        count = np.bincount(pr.ravel(), minlength=len(x))
        count[:nb] = 0
        xi = np.delete(xi, int(np.argmax(count)) - nb, axis=0)
    for _ in range(10):
        holes = _void_centres(np.vstack([bnd, xi]), loops, d * (1.0 + 1e-9))
        if len(holes) == 0:
            break
        xi = np.vstack([xi, holes])
    x = np.vstack([bnd, xi])
    cell, links, widths, _ = voronoi_cells(x, loops, d, bond)
    return Packing(x, d, material, "random", area=cell, links=links, widths=widths)


def coordination(packing: Packing, interior: np.ndarray | None = None) -> float:
    """Mean number of bonded neighbours (``packing.links``) per automaton, over ``interior`` (a mask)
    if given."""
    if packing.links is None:
        raise ValueError("coordination: the packing has no links of its own (a lattice packing)")
    z = np.bincount(packing.links.ravel(), minlength=len(packing))
    return float(z[interior].mean() if interior is not None else z.mean())
