"""gmsh builders for the verification geometries; each returns a :class:`TaggedMesh`.

Physical groups: the surface is ``domain``; the sides are ``bottom``, ``right``, ``top``,
``left``. Geometry is built on rank 0 and distributed by DOLFINx. ``cell="quadrilateral"``
recombines the triangulation into quadrilaterals (gmsh Blossom full-quad; transfinite meshes
become structured quadrilaterals), the mesh of the Q1 element.
"""
from __future__ import annotations

from typing import Sequence

import numpy as np
import gmsh
from mpi4py import MPI

from continuum.mesh import TaggedMesh, from_gmsh_model

_GMSH_READY = False
CELLS = ("triangle", "quadrilateral")
_GMSH_TYPES = {"triangle": 2, "quadrilateral": 3}


def _start(name: str, cell: str = "triangle") -> None:
    if cell not in CELLS:
        raise ValueError(f"cell must be one of {CELLS}, got {cell!r}")
    global _GMSH_READY
    if not _GMSH_READY:
        gmsh.initialize()
        _GMSH_READY = True
    gmsh.option.setNumber("General.Terminal", 0)
    gmsh.clear()
    gmsh.option.setNumber("Mesh.MeshSizeExtendFromBoundary", 1)
    gmsh.option.setNumber("Mesh.MeshSizeFromPoints", 1)
    gmsh.option.setNumber("Mesh.Algorithm", 6)
    gmsh.option.setNumber("Mesh.RecombineAll", 1 if cell == "quadrilateral" else 0)
    gmsh.option.setNumber("Mesh.RecombinationAlgorithm", 3 if cell == "quadrilateral" else 1)
    gmsh.model.add(name)


def _finish(comm: MPI.Comm, refinements: int = 0, cell: str = "triangle", cell_owner=None) -> TaggedMesh:
    """Mesh (rank 0), split every cell into four ``refinements`` times, distribute (``cell_owner``:
    continuum.mesh.from_gmsh_model)."""
    if refinements < 0:
        raise ValueError(f"refinements must be >= 0, got {refinements}")
    if comm.rank == 0:
        gmsh.model.mesh.generate(2)
        for _ in range(refinements):
            gmsh.model.mesh.refine()
        found = sorted(int(t) for t in gmsh.model.mesh.getElementTypes(2))
        if found != [_GMSH_TYPES[cell]]:
            names = {v: k for k, v in _GMSH_TYPES.items()}
            raise RuntimeError(f"gmsh produced 2D elements {[names.get(t, t) for t in found]}, "
                               f"expected only {cell} cells")
    tm = from_gmsh_model(gmsh.model, comm, 0, gdim=2, cell_owner=cell_owner)
    gmsh.clear()
    return tm


def _box(x0: float, y0: float, x1: float, y1: float, h: float, top_points: list[float],
         names: dict[str, str] | None = None, structured: bool = False,
         cell: str = "triangle", physical: bool = True) -> dict[str, list[int]]:
    """Rectangle by the built-in kernel; the top side is split at ``top_points`` (x values).

    ``names`` renames sides (e.g. ``{"top": "interface"}``); ``structured`` makes a transfinite
    mesh of ~h squares split by alternating diagonals, or kept whole for ``cell="quadrilateral"``
    (exact node spacing on every side). ``physical=False`` returns the renamed sides and the
    surface (key ``domain``) without tagging them."""
    geo = gmsh.model.geo
    p_bl, p_br = geo.addPoint(x0, y0, 0, h), geo.addPoint(x1, y0, 0, h)
    tops = [geo.addPoint(x1, y1, 0, h)]
    for x in sorted(top_points, reverse=True):
        if not x0 < x < x1:
            raise ValueError(f"top point x={x} is not inside the top side ({x0}, {x1})")
        tops.append(geo.addPoint(x, y1, 0, h))
    tops.append(geo.addPoint(x0, y1, 0, h))
    bottom = [geo.addLine(p_bl, p_br)]
    right = [geo.addLine(p_br, tops[0])]
    top = [geo.addLine(a, b) for a, b in zip(tops[:-1], tops[1:])]
    left = [geo.addLine(tops[-1], p_bl)]
    loop = geo.addCurveLoop(bottom + right + top + left)
    surface = geo.addPlaneSurface([loop])
    geo.synchronize()
    sides = {"bottom": bottom, "right": right, "top": top, "left": left}
    if structured:
        if top_points:
            raise ValueError("a structured rectangle cannot split its top side")
        nx = max(int(round((x1 - x0) / h)), 1) + 1
        ny = max(int(round((y1 - y0) / h)), 1) + 1
        for curve, n in ((bottom[0], nx), (top[0], nx), (left[0], ny), (right[0], ny)):
            geo.mesh.setTransfiniteCurve(curve, n)
        geo.mesh.setTransfiniteSurface(surface, "Alternate")
        if cell == "quadrilateral":
            geo.mesh.setRecombine(2, surface)
        geo.synchronize()
    names = names or {}
    unknown = set(names) - set(sides)
    if unknown:
        raise ValueError(f"cannot rename {sorted(unknown)}: the sides are {sorted(sides)}")
    renamed = {names.get(name, name): curves for name, curves in sides.items()}
    if not physical:
        return {**renamed, "domain": [surface]}
    for name, curves in renamed.items():
        _physical(1, curves, name)
    _physical(2, [surface], "domain")
    return renamed


def rectangle(lx: float, ly: float, h: float, comm: MPI.Comm = MPI.COMM_WORLD,
              origin: tuple[float, float] = (0.0, 0.0), names: dict[str, str] | None = None,
              structured: bool = False, cell: str = "triangle", x_strips: bool = False) -> TaggedMesh:
    """Rectangle [x0, x0+lx] x [y0, y0+ly], cells of size ``h``, four sides tagged
    (``names`` renames sides, e.g. ``{"top": "interface"}``; ``structured``: transfinite);
    ``x_strips``: partitioned by :func:`x_strip_owner` instead of the graph partitioner."""
    _check_sizes(lx=lx, ly=ly, h=h)
    _start("rectangle", cell)
    if comm.rank == 0:
        _box(origin[0], origin[1], origin[0] + lx, origin[1] + ly, h, [], names, structured, cell)
    return _finish(comm, cell=cell, cell_owner=x_strip_owner(origin[0], lx) if x_strips else None)


def x_strip_owner(x0: float, lx: float):
    """Cell owner ``(centroids, n) -> rank``: n vertical strips of width lx / n, rank 0's centred on
    x0 and wrapped across to x0 + lx, so that a periodic seam x0 = x0 + lx lies within one rank."""
    def owner(centroids: np.ndarray, n: int) -> np.ndarray:
        s = np.mod((centroids[:, 0] - x0) / lx + 0.5 / n, 1.0)
        return np.minimum((s * n).astype(np.int32), n - 1)
    return owner


def blocks(boxes, h: float, comm: MPI.Comm = MPI.COMM_WORLD, structured: bool = False,
           cell: str = "triangle", cell_owner=None) -> TaggedMesh:
    """Disjoint rectangles in one mesh (the FE parts of several bodies): ``boxes`` is a list of
    ``(x0, y0, x1, y1, names)`` or ``(x0, y0, x1, y1, names, h_box)``, ``names`` renaming that box's
    sides, ``h_box`` its cell size (default ``h``); sides of the same name in several boxes form one
    group (e.g. ``left`` of every box), the surfaces are ``domain``; ``cell_owner`` (e.g.
    :func:`x_strip_owner`) replaces the graph partitioner."""
    if not boxes:
        raise ValueError("blocks: give at least one box (x0, y0, x1, y1, names)")
    boxes = [tuple(b) + (h,) if len(b) == 5 else tuple(b) for b in boxes]
    for k, (x0, y0, x1, y1, _, hb) in enumerate(boxes):
        _check_sizes(**{f"box {k} width": x1 - x0, f"box {k} height": y1 - y0, f"box {k} cell size": hb})
    for i in range(len(boxes)):
        for j in range(i):
            a, b = boxes[i], boxes[j]
            if a[0] < b[2] and b[0] < a[2] and a[1] < b[3] and b[1] < a[3]:
                raise ValueError(f"blocks: boxes {j} and {i} overlap: {tuple(b[:4])} and {tuple(a[:4])}")
    _start("blocks", cell)
    if comm.rank == 0:
        groups: dict[str, list[int]] = {}
        for x0, y0, x1, y1, names, hb in boxes:
            for name, ents in _box(x0, y0, x1, y1, hb, [], names, structured, cell, physical=False).items():
                groups.setdefault(name, []).extend(ents)
        for name, ents in groups.items():
            _physical(2 if name == "domain" else 1, ents, name)
    return _finish(comm, cell=cell, cell_owner=cell_owner)


def strip(length: float, width: float, h: float, comm: MPI.Comm = MPI.COMM_WORLD,
          cell: str = "triangle") -> TaggedMesh:
    """Long strip [0, length] x [0, width] for plane-wave tests (``left`` is the source side)."""
    if length < 4 * width:
        raise ValueError(f"strip length {length} should be at least 4x its width {width}")
    return rectangle(length, width, h, comm, cell=cell)


def half_space(width: float, depth: float, h: float, comm: MPI.Comm = MPI.COMM_WORLD,
               source_x: float = 0.0, refine_radius: float = 0.0, refine_factor: float = 1.0,
               refinements: int = 0, cell: str = "triangle") -> TaggedMesh:
    """Block [-width/2, width/2] x [-depth, 0] with a mesh node at the surface source (source_x, 0).

    ``refinements`` splits every cell into four that many times after meshing (a
    self-similar family h, h/2, ... for convergence studies; final size h / 2**refinements).
    Within ``refine_radius`` of the source the element size is ``h / refine_factor``
    (a gmsh Distance + Threshold field), growing back to ``h`` over another radius.
    """
    _check_sizes(width=width, depth=depth, h=h)
    if refine_factor < 1.0:
        raise ValueError(f"refine_factor must be >= 1, got {refine_factor}")
    _start("half_space", cell)
    if comm.rank == 0:
        geo_h = h / refine_factor if refine_radius > 0 else h
        _box(-width / 2, -depth, width / 2, 0.0, h, [source_x], cell=cell)
        if refine_radius > 0 and refine_factor > 1:
            src = [tag for dim, tag in gmsh.model.getEntities(0)
                   if abs(gmsh.model.getValue(0, tag, [])[0] - source_x) < 1e-12 * width
                   and abs(gmsh.model.getValue(0, tag, [])[1]) < 1e-12 * width]
            f_dist = gmsh.model.mesh.field.add("Distance")
            gmsh.model.mesh.field.setNumbers(f_dist, "PointsList", src)
            f_thr = gmsh.model.mesh.field.add("Threshold")
            gmsh.model.mesh.field.setNumber(f_thr, "InField", f_dist)
            gmsh.model.mesh.field.setNumber(f_thr, "SizeMin", geo_h)
            gmsh.model.mesh.field.setNumber(f_thr, "SizeMax", h)
            gmsh.model.mesh.field.setNumber(f_thr, "DistMin", refine_radius)
            gmsh.model.mesh.field.setNumber(f_thr, "DistMax", 2 * refine_radius)
            gmsh.model.mesh.field.setAsBackgroundMesh(f_thr)
            gmsh.option.setNumber("Mesh.MeshSizeExtendFromBoundary", 0)
            gmsh.option.setNumber("Mesh.MeshSizeFromPoints", 0)
    return _finish(comm, refinements, cell)


def _physical(dim: int, entities: list[int], name: str) -> int:
    """Named physical group (gmsh 4.8 has no ``name=`` keyword)."""
    tag = gmsh.model.addPhysicalGroup(dim, entities)
    gmsh.model.setPhysicalName(dim, tag, name)
    return tag


def polygon(vertices, edge_names, h: float, comm: MPI.Comm = MPI.COMM_WORLD,
            surface_name: str = "domain", cell: str = "triangle") -> TaggedMesh:
    """Plane polygon (vertices in counter-clockwise order) meshed with triangles of size h;
    edge k (vertex k -> k+1) goes to the facet group ``edge_names[k]`` (equal names merge), so
    a polyline interface (e.g. the zig-zag row of a hexagonal packing) is one named group.
    Every vertex is a mesh node."""
    verts = [tuple(map(float, v)) for v in vertices]
    if len(edge_names) != len(verts):
        raise ValueError(f"{len(verts)} vertices need {len(verts)} edge names, got {len(edge_names)}")
    _check_sizes(h=h)
    _start("polygon", cell)
    if comm.rank == 0:
        geo = gmsh.model.geo
        pts = [geo.addPoint(x, y, 0, h) for x, y in verts]
        lines = [geo.addLine(pts[k], pts[(k + 1) % len(pts)]) for k in range(len(pts))]
        surface = geo.addPlaneSurface([geo.addCurveLoop(lines)])
        geo.synchronize()
        groups: dict[str, list[int]] = {}
        for line, name in zip(lines, edge_names):
            groups.setdefault(name, []).append(line)
        for name, curves in groups.items():
            _physical(1, curves, name)
        _physical(2, [surface], surface_name)
    return _finish(comm, cell=cell)


def zigzag_block(right: Sequence[Sequence[float]], x_left: float, h: float, comm: MPI.Comm = MPI.COMM_WORLD,
                 cell: str = "quadrilateral") -> TaggedMesh:
    """Transfinite block between the vertical line x = ``x_left`` and the polyline ``right`` (top to
    bottom, e.g. the zig-zag column of a hexagonal packing): one cell row per polyline segment,
    columns of about ``h``, the polyline vertices the nodes of its side; the grid lines blend
    linearly from the straight side to the polyline. Groups ``interface`` (the polyline), ``top``,
    ``left``, ``bottom``, surface ``domain``; quadrilaterals (``cell="quadrilateral"``) or each
    quadrilateral split in two triangles."""
    pts = [tuple(map(float, p[:2])) for p in right]
    if len(pts) < 2:
        raise ValueError("zigzag_block: the polyline needs at least two points")
    if not x_left < min(p[0] for p in pts):
        raise ValueError(f"zigzag_block: x_left = {x_left} must lie left of the polyline (min x "
                         f"{min(p[0] for p in pts)})")
    _check_sizes(h=h)
    _start("zigzag_block", cell)
    if comm.rank == 0:
        geo = gmsh.model.geo
        zz = [geo.addPoint(x, y, 0, h) for x, y in pts]
        top_left = geo.addPoint(x_left, pts[0][1], 0, h)
        bottom_left = geo.addPoint(x_left, pts[-1][1], 0, h)
        interface = [geo.addLine(zz[k + 1], zz[k]) for k in range(len(zz) - 1)][::-1]
        top = geo.addLine(zz[0], top_left)
        left = geo.addLine(top_left, bottom_left)
        bottom = geo.addLine(bottom_left, zz[-1])
        surface = geo.addPlaneSurface([geo.addCurveLoop([bottom] + interface + [top, left])])
        n_x = max(int(round((pts[0][0] - x_left) / h)), 1) + 1
        for line in interface:
            geo.mesh.setTransfiniteCurve(line, 2)
        geo.mesh.setTransfiniteCurve(top, n_x)
        geo.mesh.setTransfiniteCurve(bottom, n_x)
        geo.mesh.setTransfiniteCurve(left, len(pts))
        geo.mesh.setTransfiniteSurface(surface, "Left", [bottom_left, zz[-1], zz[0], top_left])
        if cell == "quadrilateral":
            geo.mesh.setRecombine(2, surface)
        geo.synchronize()
        _physical(1, interface, "interface")
        _physical(1, [top], "top")
        _physical(1, [left], "left")
        _physical(1, [bottom], "bottom")
        _physical(2, [surface], "domain")
    return _finish(comm, cell=cell)


def structured_half_space(width: float, depth: float, h: float, comm: MPI.Comm = MPI.COMM_WORLD,
                          source_x: float = 0.0, cell: str = "triangle") -> TaggedMesh:
    """Block [-width/2, width/2] x [-depth, 0] of two transfinite halves split at x = source_x.

    Triangles from squares of side ~h with alternating diagonals (or the squares themselves for
    ``cell="quadrilateral"``); groups ``top``, ``bottom``,
    ``left``, ``right`` (sides), ``midline`` (the vertical line x = source_x), and the cell
    groups ``left_half`` and ``right_half`` (a cell belongs to exactly one cell group).
    """
    _check_sizes(width=width, depth=depth, h=h)
    x0, x1 = -width / 2, width / 2
    if not x0 < source_x < x1:
        raise ValueError(f"source_x={source_x} is not inside ({x0}, {x1})")
    _start("structured_half_space", cell)
    if comm.rank == 0:
        geo = gmsh.model.geo
        p = [geo.addPoint(x, y, 0, h) for x, y in
             ((x0, -depth), (source_x, -depth), (x1, -depth), (x1, 0.0), (source_x, 0.0), (x0, 0.0))]
        b_left, b_right = geo.addLine(p[0], p[1]), geo.addLine(p[1], p[2])
        right = geo.addLine(p[2], p[3])
        t_right, t_left = geo.addLine(p[3], p[4]), geo.addLine(p[4], p[5])
        left = geo.addLine(p[5], p[0])
        mid = geo.addLine(p[1], p[4])
        s_left = geo.addPlaneSurface([geo.addCurveLoop([b_left, mid, t_left, left])])
        s_right = geo.addPlaneSurface([geo.addCurveLoop([b_right, right, t_right, -mid])])
        n_depth = max(int(round(depth / h)), 1) + 1
        n_left = max(int(round((source_x - x0) / h)), 1) + 1
        n_right = max(int(round((x1 - source_x) / h)), 1) + 1
        for curve, n in ((b_left, n_left), (t_left, n_left), (b_right, n_right), (t_right, n_right),
                         (left, n_depth), (right, n_depth), (mid, n_depth)):
            geo.mesh.setTransfiniteCurve(curve, n)
        for surface in (s_left, s_right):
            geo.mesh.setTransfiniteSurface(surface, "Alternate")
            if cell == "quadrilateral":
                geo.mesh.setRecombine(2, surface)
        geo.synchronize()
        for name, curves in (("bottom", [b_left, b_right]), ("right", [right]), ("top", [t_right, t_left]),
                             ("left", [left]), ("midline", [mid])):
            _physical(1, curves, name)
        _physical(2, [s_left], "left_half")
        _physical(2, [s_right], "right_half")
    return _finish(comm, cell=cell)


def _check_sizes(**sizes: float) -> None:
    for name, value in sizes.items():
        if not value > 0:
            raise ValueError(f"{name} must be > 0, got {value}")
