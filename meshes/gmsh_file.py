"""Geometry from a gmsh ``.geo`` or ``.msh`` file whose physical groups say what is what.

Roles (given by the study, not by the file): FE surfaces (meshed, become the DOLFINx mesh),
MCA surfaces (their mesh only delimits them: the closed loops of their boundary edges carve
a lattice, discrete.packing.carve), interface curves (shared by an FE and an MCA surface) and
boundary curves. The file is read and meshed on rank 0 (``Mesh.RecombineAll`` / transfinite
settings of the file decide triangles or quadrilaterals); the FE part is distributed by
DOLFINx as continuum.mesh.from_gmsh_model does, the curve and loop coordinates are broadcast.
All checks raise :class:`GeometryError` on every rank (rank 0 decides and broadcasts).
"""
from __future__ import annotations

import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

import gmsh
import numpy as np
from mpi4py import MPI

from continuum.mesh import TaggedMesh, from_gmsh_model

LINE_TYPES = {1}
CELL_TYPES = {2: "triangle", 3: "quadrilateral"}
CELL_EDGES = {2: ((0, 1), (1, 2), (2, 0)), 3: ((0, 1), (1, 2), (2, 3), (3, 0))}


class GeometryError(ValueError):
    """A geometry file inconsistent with the roles a study gives its physical groups."""


@dataclass
class GmshGeometry:
    """What a study needs of the file: the FE :class:`TaggedMesh` (None without FE surfaces), the
    physical groups of the file (name -> (dim, tag)), every curve group as its line segments
    (k, 2, 2) with the surface groups on either side of them, and every surface group's boundary
    loops (closed polylines (n, 2), the first the longest)."""

    tm: TaggedMesh | None
    groups: dict[str, tuple[int, int]]
    curves: dict[str, np.ndarray] = field(default_factory=dict)
    curve_sides: dict[str, list[str]] = field(default_factory=dict)
    loops: dict[str, list[np.ndarray]] = field(default_factory=dict)
    cell: str = "triangle"

    def names(self, dim: int) -> list[str]:
        return sorted(n for n, (d, _) in self.groups.items() if d == dim)


_STARTED = [False]


def _ensure_gmsh() -> None:
    """gmsh 4.8 has no isInitialized; initialise once per process (a second initialize is harmless
    after meshes.builders started gmsh: it keeps the session)."""
    if not _STARTED[0]:
        gmsh.initialize()
        _STARTED[0] = True


def _open(path: Path, parameters: dict[str, float]) -> None:
    """Open a .geo (numbers of ``parameters`` defined first: the file's ``DefineConstant[...]``
    keep them) or a .msh file into a fresh gmsh model."""
    _ensure_gmsh()
    gmsh.option.setNumber("General.Terminal", 0)
    gmsh.clear()
    if path.suffix == ".geo" and parameters:
        with tempfile.TemporaryDirectory() as tmp:
            wrapper = Path(tmp) / "study_parameters.geo"
            defs = "".join(f"{k} = {float(v)!r};\n" for k, v in parameters.items())
            wrapper.write_text(defs + f'Include "{path.resolve()}";\n')
            gmsh.open(str(wrapper))
    else:
        gmsh.open(str(path))


def _elements(dim: int, entity: int) -> tuple[int, np.ndarray]:
    types, _, nodes = gmsh.model.mesh.getElements(dim, entity)
    if len(types) == 0:
        return 0, np.zeros((0, 0), np.int64)
    if len(types) > 1:
        raise GeometryError(f"entity ({dim}, {entity}) holds several element types {list(types)}")
    n = gmsh.model.mesh.getElementProperties(int(types[0]))[3]
    return int(types[0]), np.asarray(nodes[0], np.int64).reshape(-1, n)


def _chain_loops(edges: np.ndarray) -> list[np.ndarray]:
    """Closed loops (node tag sequences) of a set of boundary edges (each node of degree 2)."""
    nbr: dict[int, list[int]] = {}
    for a, b in edges:
        nbr.setdefault(int(a), []).append(int(b))
        nbr.setdefault(int(b), []).append(int(a))
    bad = [n for n, v in nbr.items() if len(v) != 2]
    if bad:
        raise GeometryError(f"surface boundary is not a set of closed loops ({len(bad)} nodes where the boundary "
                            f"branches or ends)")
    loops, seen = [], set()
    for start in nbr:
        if start in seen:
            continue
        loop, prev, cur = [start], None, start
        seen.add(start)
        while True:
            nxt = nbr[cur][0] if nbr[cur][0] != prev else nbr[cur][1]
            if nxt == start:
                break
            loop.append(nxt)
            seen.add(nxt)
            prev, cur = cur, nxt
        loops.append(np.asarray(loop, np.int64))
    return loops


def _scan(fe_surfaces: Sequence[str], required: dict[str, int]) -> dict:
    """Rank 0: groups, curves, loops, cell type; trims the model to the FE part. Raises GeometryError."""
    groups = {}
    for dim, tag in gmsh.model.getPhysicalGroups():
        groups[gmsh.model.getPhysicalName(dim, tag) or f"{dim}:{tag}"] = (int(dim), int(tag))
    missing = [(n, d) for n, d in required.items() if n not in groups or groups[n][0] != d]
    if missing:
        kinds = {1: "curve", 2: "surface"}
        have = ", ".join(f"{n} ({kinds.get(d, d)})" for n, (d, _) in sorted(groups.items())) or "none"
        raise GeometryError("physical group(s) named in the study but missing from the file: "
                            + ", ".join(f"{n!r} ({kinds.get(d, d)})" for n, d in missing) + f"; present: {have}")
    tags, coords, _ = gmsh.model.mesh.getNodes()
    xy = np.zeros((int(tags.max()) + 1 if len(tags) else 1, 2))
    xy[np.asarray(tags, np.int64)] = np.asarray(coords).reshape(-1, 3)[:, :2]
    edge_owner: dict[tuple[int, int], set[str]] = {}
    loops, cell_types = {}, {}
    surface_entities = {}
    for name, (dim, tag) in groups.items():
        if dim != 2:
            continue
        surface_entities[name] = [int(e) for e in gmsh.model.getEntitiesForPhysicalGroup(2, tag)]
        edges_all, types = [], set()
        for ent in surface_entities[name]:
            etype, cells = _elements(2, ent)
            if etype == 0:
                continue
            if etype not in CELL_TYPES:
                raise GeometryError(f"surface {name!r} holds gmsh elements of type {etype}; only linear triangles "
                                    f"(2) and quadrilaterals (3) are supported")
            types.add(etype)
            for a, b in CELL_EDGES[etype]:
                edges_all.append(np.sort(cells[:, [a, b]], axis=1))
        if not edges_all:
            raise GeometryError(f"surface {name!r} has no mesh")
        e = np.concatenate(edges_all)
        uniq, count = np.unique(e, axis=0, return_counts=True)
        for a, b in uniq:
            edge_owner.setdefault((int(a), int(b)), set()).add(name)
        boundary = uniq[count == 1]
        node_loops = _chain_loops(boundary)
        node_loops.sort(key=lambda lp: -len(lp))
        loops[name] = [xy[lp] for lp in node_loops]
        cell_types[name] = types
    curves, sides = {}, {}
    for name, (dim, tag) in groups.items():
        if dim != 1:
            continue
        segs = []
        for ent in gmsh.model.getEntitiesForPhysicalGroup(1, tag):
            etype, lines = _elements(1, int(ent))
            if etype == 0:
                continue
            if etype not in LINE_TYPES:
                raise GeometryError(f"curve {name!r} holds gmsh elements of type {etype}; only 2-node lines")
            segs.append(lines)
        seg = np.concatenate(segs) if segs else np.zeros((0, 2), np.int64)
        curves[name] = xy[seg]
        owners = set()
        for a, b in np.sort(seg, axis=1):
            owners |= edge_owner.get((int(a), int(b)), set())
        sides[name] = sorted(owners)
    fe_types = set().union(*(cell_types[s] for s in fe_surfaces)) if fe_surfaces else set()
    if len(fe_types) > 1:
        raise GeometryError(f"the FE surfaces {list(fe_surfaces)} mix triangles and quadrilaterals; one cell type "
                            f"per FE mesh (set Mesh.RecombineAll or recombine every FE surface)")
    _trim_to_fe(groups, fe_surfaces, edge_owner)
    return {"groups": groups, "curves": curves, "sides": sides, "loops": loops,
            "cell": CELL_TYPES[fe_types.pop()] if fe_types else "triangle"}


def _trim_to_fe(groups: dict, fe_surfaces: Sequence[str], edge_owner: dict) -> None:
    """Keep in the gmsh model only what DOLFINx must see: the FE surface groups and, of every curve
    group, the curve entities bounding an FE surface."""
    fe = set(fe_surfaces)
    fe_ents = [(2, int(e)) for name in fe for e in gmsh.model.getEntitiesForPhysicalGroup(2, groups[name][1])]
    keep_curves = {abs(int(t)) for _, t in gmsh.model.getBoundary(fe_ents, combined=False, oriented=False)}
    keep_points = {abs(int(t)) for _, t in gmsh.model.getBoundary([(1, c) for c in keep_curves], combined=False,
                                                                 oriented=False)}
    drop = ([(2, int(t)) for _, t in gmsh.model.getEntities(2) if (2, int(t)) not in fe_ents]
            + [(1, int(t)) for _, t in gmsh.model.getEntities(1) if int(t) not in keep_curves]
            + [(0, int(t)) for _, t in gmsh.model.getEntities(0) if int(t) not in keep_points])
    add_back = []
    for name, (dim, tag) in groups.items():
        ents = [int(e) for e in gmsh.model.getEntitiesForPhysicalGroup(dim, tag)]
        if dim == 2 and name in fe:
            add_back.append((2, ents, tag, name))
        elif dim == 1:
            keep = []
            for ent in ents:
                etype, lines = _elements(1, ent)
                if etype and any(fe & edge_owner.get((int(min(a, b)), int(max(a, b))), set()) for a, b in lines):
                    keep.append(ent)
            if keep:
                add_back.append((1, keep, tag, name))
    gmsh.model.removePhysicalGroups()
    for dim, ents, tag, name in add_back:
        gmsh.model.addPhysicalGroup(dim, ents, tag)
        gmsh.model.setPhysicalName(dim, tag, name)
    if drop:
        gmsh.model.mesh.clear(drop)
        gmsh.model.mesh.renumberNodes()
        gmsh.model.mesh.renumberElements()


def read(path: str | Path, fe_surfaces: Sequence[str] = (), required: dict[str, int] | None = None,
         parameters: dict[str, float] | None = None, refinements: int = 0,
         comm: MPI.Comm = MPI.COMM_WORLD) -> GmshGeometry:
    """Read ``path`` on rank 0, mesh it in 2D if it holds no 2D mesh yet (a .geo), split every cell
    ``refinements`` times, and distribute the FE surfaces. ``required``: physical group name ->
    dimension (1 curve, 2 surface) the study refers to; a missing one is an error listing those
    present."""
    path = Path(path)
    info, error = None, None
    if comm.rank == 0:
        try:
            if not path.is_file():
                raise GeometryError(f"geometry file {str(path)!r} does not exist")
            _open(path, dict(parameters or {}))
            if not any(len(_elements(2, t)[1]) for _, t in gmsh.model.getEntities(2)):
                gmsh.model.mesh.generate(2)
            for _ in range(refinements):
                gmsh.model.mesh.refine()
            info = _scan(list(fe_surfaces), dict(required or {}))
        except GeometryError as exc:
            error = f"{path}: {exc}"
        except Exception as exc:  # gmsh parse errors
            error = f"{path}: gmsh could not read the file: {exc}"
    error = comm.bcast(error, root=0)
    if error:
        raise GeometryError(error)
    info = comm.bcast(info, root=0)
    tm = from_gmsh_model(gmsh.model, comm, 0, gdim=2) if fe_surfaces else None
    if comm.rank == 0:
        gmsh.clear()
    return GmshGeometry(tm, info["groups"], info["curves"], info["sides"], info["loops"], info["cell"])


def check_roles(geo: GmshGeometry, fe_surfaces: Sequence[str], mca_surfaces: Sequence[str],
                interfaces: Sequence[str], coupled: Sequence[str] = ()) -> dict[str, tuple[str, str]]:
    """Every interface curve separates one FE surface from one MCA surface along all its
    segments, and every MCA surface in ``coupled`` has an interface. Returns interface ->
    (FE surface, MCA surface)."""
    fe, mca = set(fe_surfaces), set(mca_surfaces)
    pairs = {}
    for name in interfaces:
        sides = set(geo.curve_sides.get(name, []))
        f, m = sorted(sides & fe), sorted(sides & mca)
        if len(f) != 1 or len(m) != 1:
            raise GeometryError(f"interface curve {name!r} does not separate an FE from an MCA surface: it borders "
                                f"{sorted(sides) or 'no surface'} (FE surfaces {sorted(fe)}, MCA surfaces {sorted(mca)})")
        segs = geo.curves[name]
        pairs[name] = (f[0], m[0])
        _check_on_both(geo, name, segs, f[0], m[0])
    for s in coupled:
        if not any(m == s for _, m in pairs.values()):
            raise GeometryError(f"MCA surface {s!r} has no interface to any FE surface (interfaces "
                                f"{list(interfaces) or 'none'}); name its shared curve in coupling.interfaces or set "
                                f"coupled = false for it")
    return pairs


def _check_on_both(geo: GmshGeometry, name: str, segs: np.ndarray, fe: str, mca: str) -> None:
    """Each segment of the curve lies on the boundary of both surfaces (not only one of them)."""
    for surface in (fe, mca):
        loop_segs = np.concatenate([np.stack([lp, np.roll(lp, -1, axis=0)], axis=1) for lp in geo.loops[surface]])
        scale = float(np.ptp(loop_segs.reshape(-1, 2), axis=0).max()) or 1.0
        mids = loop_segs.mean(axis=1)
        for s in segs:
            m = s.mean(axis=0)
            if np.min(np.linalg.norm(mids - m, axis=1)) > 1e-9 * scale:
                raise GeometryError(f"interface curve {name!r} does not separate an FE from an MCA surface: its "
                                    f"segment ({s[0, 0]:.6g}, {s[0, 1]:.6g})-({s[1, 0]:.6g}, {s[1, 1]:.6g}) is not on "
                                    f"the boundary of {surface!r}")


def check_commensurate(geo: GmshGeometry, interface: str, d: float, tol: float = 1e-3) -> int:
    """Every mesh step along the interface is a whole number k >= 1 of automaton sizes; returns the
    largest k."""
    segs = geo.curves[interface]
    length = np.linalg.norm(segs[:, 1] - segs[:, 0], axis=1)
    k = length / d
    bad = np.flatnonzero((np.abs(k - np.round(k)) > tol) | (np.round(k) < 1))
    if len(bad):
        j = int(bad[0])
        raise GeometryError(f"mesh step along interface {interface!r} not commensurate with the automaton size: "
                            f"step {length[j]:.6g} m (segment at ({segs[j, 0, 0]:.6g}, {segs[j, 0, 1]:.6g})), "
                            f"automaton size {d:.6g} m, ratio {k[j]:.4f} (must be a whole number >= 1); "
                            f"{len(bad)} of {len(segs)} segments")
    return int(np.round(k).max()) if len(k) else 0


def near_curve(points: np.ndarray, segs: np.ndarray, radius: float) -> np.ndarray:
    """Mask of the points within ``radius`` of the polyline segments (k, 2, 2)."""
    pts = np.asarray(points, float).reshape(-1, 2)
    out = np.zeros(len(pts), bool)
    if not segs.size:
        return out
    a, b = segs[None, :, 0], segs[None, :, 1]
    ab = b - a
    ab2 = np.maximum(np.sum(ab * ab, axis=-1), 1e-300)
    chunk = max(1, 2 ** 22 // max(len(segs), 1))
    for s in range(0, len(pts), chunk):
        p = pts[s:s + chunk, None, :]
        t = np.clip(np.sum((p - a) * ab, axis=-1) / ab2, 0.0, 1.0)
        out[s:s + chunk] = np.linalg.norm(p - (a + t[..., None] * ab), axis=-1).min(axis=1) <= radius
    return out
