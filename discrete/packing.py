"""Packings of equal automata: hexagonal close packing and square packing.

2D, unit thickness. Per automaton of size d the packing defines the cell area (the Voronoi
cell: ``sqrt(3)/2 d^2`` hexagonal, ``d^2`` square) and the contact width
(``S = d / sqrt(3)`` hexagonal, ``S = d`` square); docs/DESIGN.md section 4.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Callable, Sequence

import numpy as np

KINDS = ("hex", "square")


@dataclass
class Packing:
    """Automata centres (n, 2), sizes d (n,), material ids (n,), lattice kind and body ids.

    ``period_x`` > 0 makes the packing periodic along x with that period. ``body`` (n,) is the
    body every automaton belongs to (default 0): pairs inside a body link by the distance
    rule, pairs between bodies start unlinked (contact only, THEORY.md C1); see
    ``discrete.bodies.combine``.
    """

    centres: np.ndarray
    sizes: np.ndarray
    material: np.ndarray
    kind: str = "hex"
    period_x: float = 0.0
    body: np.ndarray | None = None

    def __post_init__(self):
        self.centres = np.ascontiguousarray(self.centres, dtype=np.float64).reshape(-1, 2)
        n = len(self.centres)
        self.sizes = np.broadcast_to(np.asarray(self.sizes, dtype=np.float64), (n,)).copy()
        self.material = np.broadcast_to(np.asarray(self.material, dtype=np.int32), (n,)).copy()
        body = 0 if self.body is None else self.body
        self.body = np.broadcast_to(np.asarray(body, dtype=np.int32), (n,)).copy()
        if self.kind not in KINDS:
            raise ValueError(f"packing kind {self.kind!r} is not one of {KINDS}")

    def __len__(self) -> int:
        return len(self.centres)

    @property
    def cell_area(self) -> np.ndarray:
        if self.kind == "hex":
            return 0.5 * math.sqrt(3.0) * self.sizes ** 2
        return self.sizes ** 2

    @property
    def width_factor(self) -> float:
        """Contact width / automaton size."""
        return 1.0 / math.sqrt(3.0) if self.kind == "hex" else 1.0

    def select(self, mask: np.ndarray) -> "Packing":
        mask = np.asarray(mask, dtype=bool)
        return replace(self, centres=self.centres[mask], sizes=self.sizes[mask],
                       material=self.material[mask], body=self.body[mask])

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
    return Packing(np.vstack([p.centres for p in packings]), np.concatenate([p.sizes for p in packings]),
                   np.concatenate([p.material for p in packings]), kinds.pop(), period_x=periods.pop(),
                   body=np.concatenate([p.body for p in packings]))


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
