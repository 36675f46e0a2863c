"""Every DOLFINx call whose spelling differs between DOLFINx 0.5 (Debian 12) and 0.9+.

The rest of the project imports these helpers instead of calling version-specific API.
Importing it also quiets the FFCx/DOLFINx JIT build log (:func:`quiet_jit`, docs/OUTPUT.md):
``HYBRID_VERBOSE=1`` in the environment shows it again.
"""
from __future__ import annotations

import contextlib
import functools
import logging
import os

import numpy as np
import dolfinx
import dolfinx.fem
import dolfinx.la
import ufl

DOLFINX_VERSION = tuple(int(p) for p in dolfinx.__version__.split(".")[:2])
LEGACY = DOLFINX_VERSION < (0, 7)


def vector_space(mesh, degree: int = 1):
    """Vector Lagrange space of the mesh's geometric dimension."""
    gdim = mesh.geometry.dim
    if LEGACY:
        return dolfinx.fem.VectorFunctionSpace(mesh, ("CG", degree))
    return dolfinx.fem.functionspace(mesh, ("Lagrange", degree, (gdim,)))


def scalar_space(mesh, family: str = "DG", degree: int = 0):
    if LEGACY:
        return dolfinx.fem.FunctionSpace(mesh, (family, degree))
    return dolfinx.fem.functionspace(mesh, (family, degree))


def tensor_space(mesh, family: str = "DG", degree: int = 0):
    """Cellwise tensor space (gdim x gdim) for stresses."""
    gdim = mesh.geometry.dim
    if LEGACY:
        return dolfinx.fem.TensorFunctionSpace(mesh, (family, degree))
    return dolfinx.fem.functionspace(mesh, (family, degree, (gdim, gdim)))


def cell_dofs(V) -> np.ndarray:
    """Cell -> block-dof (node) table as a (num_cells, dofs_per_cell) int32 array."""
    dl = V.dofmap.list
    if hasattr(dl, "array"):
        arr = dl.array
        return np.asarray(arr, dtype=np.int32).reshape(-1, V.dofmap.dof_layout.num_dofs)
    return np.asarray(dl, dtype=np.int32)


def geometry_dofmap(mesh) -> np.ndarray:
    """Cell -> geometry node table as a (num_cells, nodes_per_cell) int32 array (rows of ``mesh.geometry.x``)."""
    dm = mesh.geometry.dofmap
    if hasattr(dm, "array"):
        return np.asarray(dm.array, dtype=np.int32).reshape(mesh.topology.index_map(mesh.topology.dim).size_local
                                                           + mesh.topology.index_map(mesh.topology.dim).num_ghosts, -1)
    return np.asarray(dm, dtype=np.int32)


def connectivity(topology, d0: int, d1: int) -> np.ndarray:
    """Connectivity d0 -> d1 as a 2D array (fixed number of entities per row)."""
    topology.create_connectivity(d0, d1)
    c = topology.connectivity(d0, d1)
    n = c.num_nodes
    return np.asarray(c.array, dtype=np.int32).reshape(n, -1)


def scatter_add(x) -> None:
    """Accumulate ghost contributions on owners, then refresh ghosts (la.Vector)."""
    if LEGACY:
        x.scatter_reverse(dolfinx.la.ScatterMode.add)
    else:
        x.scatter_reverse(dolfinx.la.InsertMode.add)
    x.scatter_forward()


def scatter_forward(x) -> None:
    x.scatter_forward()


def global_indices(imap) -> np.ndarray:
    """Global index of every local entry of an index map (owned, then ghosts), int64."""
    start = imap.local_range[0]
    owned = np.arange(start, start + imap.size_local, dtype=np.int64)
    return np.concatenate([owned, np.asarray(imap.ghosts, dtype=np.int64)])



def assemble_vector_petsc(form):
    """Assemble a linear form into a new ghosted PETSc vector, ghosts accumulated."""
    from petsc4py import PETSc
    import dolfinx.fem.petsc
    b = dolfinx.fem.petsc.assemble_vector(form)
    b.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
    b.ghostUpdate(addv=PETSc.InsertMode.INSERT, mode=PETSc.ScatterMode.FORWARD)
    return b


def assemble_vector_into(b, form) -> None:
    """Re-assemble a linear form into an existing PETSc vector (zeroed first)."""
    from petsc4py import PETSc
    import dolfinx.fem.petsc
    with b.localForm() as loc:
        loc.set(0.0)
    dolfinx.fem.petsc.assemble_vector(b, form)
    b.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)


def assemble_into(f, form) -> None:
    """Assemble a linear form into Function ``f`` (owned + ghost entries), ghosts accumulated."""
    b = dolfinx.fem.assemble_vector(form)
    f.x.array[:] = b if isinstance(b, np.ndarray) else b.array
    scatter_add(f.x)


def compile_form(expr):
    return dolfinx.fem.form(expr)


def model_to_mesh(model, comm, rank: int, gdim: int, cell_owner=None):
    """gmsh model -> (mesh, cell_tags, facet_tags). ``cell_owner(centroids, n_ranks) -> rank of each
    cell`` (called on ``rank`` with the (n_cells, gdim) cell centroids) replaces DOLFINx's graph
    partitioner; each cell is also ghosted to the owners of the cells sharing a facet with it (for
    quadrilaterals, any two vertices), as GhostMode.shared_facet does. On DOLFINx 0.5 the partitioner
    is handed to ``create_mesh`` (0.5's gmshio takes none), on 0.9+ to ``gmshio.model_to_mesh``."""
    from dolfinx.io import gmshio
    if cell_owner is None:
        out = gmshio.model_to_mesh(model, comm, rank, gdim=gdim)
    elif LEGACY:
        real = gmshio.create_mesh

        def create_mesh(comm_, cells, x, domain, *args, **kwargs):
            return real(comm_, cells, x, domain, *args, partitioner=_owner_partitioner(x, cell_owner), **kwargs)

        gmshio.create_mesh = create_mesh
        try:
            out = gmshio.model_to_mesh(model, comm, rank, gdim=gdim)
        finally:
            gmshio.create_mesh = real
    else:
        x = gmshio.extract_geometry(model)[:, :gdim] if comm.rank == rank else np.zeros((0, gdim))
        out = gmshio.model_to_mesh(model, comm, rank, gdim=gdim, partitioner=_owner_partitioner(x, cell_owner))
    if isinstance(out, tuple) and not hasattr(out, "mesh"):
        return out[0], out[1], out[2]
    return out.mesh, out.cell_tags, out.facet_tags


def _owner_partitioner(x: np.ndarray, cell_owner):
    """Cell partitioner: owner of each local cell from ``cell_owner`` at its centroid (vertex mean of
    ``x`` rows), then the ghost ranks (owners of the cells sharing two vertices with it). Signature
    ``(comm, n_parts, tdim, cells, ghost_mode)`` on DOLFINx 0.5 (``cells`` an AdjacencyList),
    ``(comm, n_parts, cell_types, cells)`` on 0.9+ (``cells`` one flat vertex array per cell type)."""
    from dolfinx import cpp

    def destinations(conn: np.ndarray, n_parts: int):
        n = conn.shape[0]
        if n == 0:
            return cpp.graph.AdjacencyList_int32(np.zeros(0, np.int32), np.zeros(1, np.int32))
        owner = np.asarray(cell_owner(x[conn].mean(axis=1), n_parts), dtype=np.int32)
        if owner.shape != (n,) or n_parts < 1 or owner.min() < 0 or owner.max() >= n_parts:
            raise ValueError(f"cell_owner must give one rank in [0, {n_parts}) per cell")
        pairs = [(i, j) for i in range(conn.shape[1]) for j in range(i + 1, conn.shape[1])]
        edges = np.concatenate([np.sort(conn[:, [i, j]], axis=1) for i, j in pairs])
        cell = np.tile(np.arange(n), len(pairs))
        order = np.lexsort((edges[:, 1], edges[:, 0]))
        edges, cell = edges[order], cell[order]
        same = np.flatnonzero(np.all(edges[1:] == edges[:-1], axis=1))
        a, b = cell[same], cell[same + 1]
        cut = owner[a] != owner[b]
        ghost_cell = np.concatenate([a[cut], b[cut]])
        ghost_rank = np.concatenate([owner[b[cut]], owner[a[cut]]])
        rows = np.concatenate([np.arange(n), ghost_cell])
        ranks = np.concatenate([owner, ghost_rank])
        first = np.concatenate([np.zeros(n, np.int8), np.ones(len(ghost_cell), np.int8)])
        key = np.unique(np.stack([rows, first, ranks], axis=1), axis=0)
        offsets = np.zeros(n + 1, np.int32)
        np.cumsum(np.bincount(key[:, 0], minlength=n), out=offsets[1:])
        return cpp.graph.AdjacencyList_int32(np.ascontiguousarray(key[:, 2], dtype=np.int32), offsets)

    if LEGACY:
        def partition(comm, n_parts, tdim, cells, ghost_mode):
            n = cells.num_nodes
            conn = np.asarray(cells.array, dtype=np.int64).reshape(n, -1) if n else np.zeros((0, 1), np.int64)
            return destinations(conn, n_parts)
        return partition

    def partition(comm, n_parts, cell_types, cells):
        if len(cell_types) != 1:
            raise ValueError(f"cell_owner partition: one cell type expected, got {list(cell_types)}")
        n_vertices = cpp.mesh.cell_num_vertices(cell_types[0])
        return destinations(np.asarray(cells[0], dtype=np.int64).reshape(-1, n_vertices), n_parts)
    return partition


def points_in_cells(mesh, points: np.ndarray) -> np.ndarray:
    """For each point (n, 2 or 3), True if it lies in (or on) a local cell of the mesh."""
    import dolfinx.geometry as geom
    pts = np.zeros((len(points), 3))
    pts[:, : points.shape[1]] = points
    tdim = mesh.topology.dim
    if hasattr(geom, "bb_tree"):
        tree = geom.bb_tree(mesh, tdim)
        candidates = geom.compute_collisions_points(tree, pts)
    else:
        tree = geom.BoundingBoxTree(mesh, tdim)
        candidates = geom.compute_collisions(tree, pts)
    cells = geom.compute_colliding_cells(mesh, candidates, pts)
    offsets = np.asarray(cells.offsets)
    return np.diff(offsets) > 0


def xdmf_file(comm, path: str, mode: str = "w"):
    from dolfinx.io import XDMFFile
    return XDMFFile(comm, str(path), mode)


def verbose() -> bool:
    """True when the environment asks for the JIT build log: ``HYBRID_VERBOSE`` set to 1/true/yes/on."""
    return os.environ.get("HYBRID_VERBOSE", "").strip().lower() in ("1", "true", "yes", "on")


class _BelowWarning(logging.Filter):
    def filter(self, record: logging.LogRecord) -> bool:
        return record.levelno >= logging.WARNING


@contextlib.contextmanager
def jit_log_scope():
    """Scope of one JIT compile: records below WARNING logged on the root logger itself (cffi's
    distutils log: "running build_ext", the gcc command lines) are dropped, and the root logger's
    level, which that log raises to INFO, is restored afterwards. Named loggers (the user's,
    ``ffcx``) and warnings are untouched. With ``HYBRID_VERBOSE=1`` nothing is changed."""
    if verbose():
        yield
        return
    root = logging.getLogger()
    level, filt = root.level, _BelowWarning()
    root.addFilter(filt)
    try:
        yield
    finally:
        root.removeFilter(filt)
        root.setLevel(level)


def quiet_jit() -> None:
    """Run every ``dolfinx.jit.ffcx_jit`` call (forms, elements, expressions) inside
    :func:`jit_log_scope`; idempotent."""
    import dolfinx.jit as jit

    if getattr(jit.ffcx_jit, "hybrid_quiet", False):
        return
    original = jit.ffcx_jit

    @functools.wraps(original)
    def ffcx_jit(*args, **kwargs):
        with jit_log_scope():
            return original(*args, **kwargs)

    ffcx_jit.hybrid_quiet = True
    jit.ffcx_jit = ffcx_jit


quiet_jit()

__all__ = [name for name in dir() if not name.startswith("_")] + ["ufl"]
