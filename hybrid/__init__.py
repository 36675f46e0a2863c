"""Coupling layer, verification registry and command line of the hybrid FE + MCA framework."""
