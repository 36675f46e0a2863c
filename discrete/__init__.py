"""Movable cellular automata (MCA) engine in Numba; never imports DOLFINx."""
