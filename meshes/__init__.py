"""gmsh geometry builders returning DOLFINx meshes with named physical groups."""
