"""Explicit dynamic finite-element continuum on DOLFINx (never imports discrete/)."""
