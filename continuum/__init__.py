"""Explicit dynamic finite-element continuum on DOLFINx (never imports discrete/).

The FFCx/DOLFINx JIT build log (gcc command lines on a first run) is hidden by
``continuum.compat``; set ``HYBRID_VERBOSE=1`` to show it (docs/OUTPUT.md).
"""
