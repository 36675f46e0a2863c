"""A DOLFINx mesh with its gmsh physical groups addressed by name."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from mpi4py import MPI

from continuum import compat


@dataclass
class TaggedMesh:
    """DOLFINx mesh + cell/facet tags + ``groups``: physical name -> (dim, tag)."""

    mesh: object
    cell_tags: object
    facet_tags: object
    groups: dict[str, tuple[int, int]] = field(default_factory=dict)

    @property
    def comm(self) -> MPI.Comm:
        return self.mesh.comm

    def group(self, name: str, dim: int | None = None) -> tuple[int, int]:
        """(dim, tag) of a physical group; KeyError listing the existing names if missing."""
        if name not in self.groups or (dim is not None and self.groups[name][0] != dim):
            have = sorted(n for n, (d, _) in self.groups.items() if dim is None or d == dim)
            kind = {1: "facet", 2: "cell"}.get(dim, "")
            raise KeyError(f"no {kind} physical group named {name!r}; existing: {', '.join(have) or 'none'}")
        return self.groups[name]

    def facets(self, name: str) -> np.ndarray:
        """Local facet indices (owned and ghost) of a facet physical group."""
        dim, tag = self.group(name, self.mesh.topology.dim - 1)
        return np.asarray(self.facet_tags.indices[self.facet_tags.values == tag], dtype=np.int32)

    def cells(self, name: str) -> np.ndarray:
        dim, tag = self.group(name, self.mesh.topology.dim)
        return np.asarray(self.cell_tags.indices[self.cell_tags.values == tag], dtype=np.int32)


def from_gmsh_model(model, comm: MPI.Comm = MPI.COMM_WORLD, rank: int = 0, gdim: int = 2,
                    cell_owner=None) -> TaggedMesh:
    """Distribute the gmsh model held on ``rank`` and keep its physical group names; ``cell_owner``
    (centroids, n_ranks) -> rank per cell replaces the graph partitioner (compat.model_to_mesh)."""
    groups = {}
    if comm.rank == rank:
        for dim, tag in model.getPhysicalGroups():
            name = model.getPhysicalName(dim, tag) or f"{dim}:{tag}"
            groups[name] = (int(dim), int(tag))
    groups = comm.bcast(groups, root=rank)
    mesh, cell_tags, facet_tags = compat.model_to_mesh(model, comm, rank, gdim, cell_owner)
    return TaggedMesh(mesh, cell_tags, facet_tags, groups)
