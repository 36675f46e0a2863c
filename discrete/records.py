"""Typed records of the arrays the pair kernels read and write (issue 11, "code shape").

The pair kernels of :mod:`discrete.forces` take three records instead of some forty positional
arrays: :class:`PairArrays` (every per-pair array of :class:`discrete.state.Pairs`),
:class:`AutomatonArrays` (the per-automaton arrays the pair geometry and forces read) and
:class:`ForceSums` (what the force kernel adds to, per automaton). They are named tuples of
NumPy arrays, which Numba types field by field (``nopython`` code reads ``pairs.kn[k]`` at the
cost of a plain array argument), so a kernel's signature says which record it touches and the
record's field names are those of the physics (docstrings of ``Pairs`` and ``Automata``).
Building a record copies no array: its fields are the arrays themselves.
"""
from __future__ import annotations

from collections import namedtuple

import numpy as np
from numba import njit

from .state import PAIR_CONSTANTS, PAIR_STATE

PAIR_FIELDS = ("pi", "pj") + PAIR_CONSTANTS + PAIR_STATE
AUTOMATON_FIELDS = ("x_ref", "u", "v", "omg", "size", "theta", "lam_eff", "vol", "gmod", "damage",
                    "return_factor", "mean_stress", "stress_intensity")
FORCE_FIELDS = ("force", "torque", "dash_force", "dash_torque", "tsum")

PairArrays = namedtuple("PairArrays", PAIR_FIELDS)
PairArrays.__doc__ = """Every per-pair array of a ``discrete.state.Pairs`` (ends ``pi < pj``, constants, state)."""

AutomatonArrays = namedtuple("AutomatonArrays", AUTOMATON_FIELDS)
AutomatonArrays.__doc__ = """The per-automaton arrays of the pair kernels: reference position and displacement
``x_ref``, ``u`` (n, 2), velocity ``v`` (n, 2), angular velocity ``omg``, size ``size``, areal strain
``theta``, mean-stress modulus ``lam_eff`` and volume ``vol``, shear modulus ``gmod``, damage, plastic
return factor ``return_factor``, mean stress ``mean_stress`` (the return centre in the return pass,
discrete/plasticity.py) and stress intensity ``stress_intensity``."""

ForceSums = namedtuple("ForceSums", FORCE_FIELDS)
ForceSums.__doc__ = """Per-automaton sums of the force kernel: force (n, 2), torque (n,), their dashpot parts
``dash_force`` (n, 2), ``dash_torque`` (n,) (THEORY.md T15), and the Love-Weber sums ``tsum``
(n, 4) (``(0, 4)`` when no pass needs them)."""


def _fields(kind: str, fields: tuple, source, replaced: dict) -> list:
    unknown = set(replaced) - set(fields)
    if unknown:
        raise ValueError(f"{kind}: {sorted(unknown)} are not among its fields {fields}")
    return [replaced[name] if name in replaced else getattr(source, name) for name in fields]


def pair_arrays(pairs, **replaced: np.ndarray) -> PairArrays:
    """The :class:`PairArrays` of a ``Pairs`` (its own arrays, not copies), with the fields named
    in ``replaced`` taken from there instead (scratch copies of state a pass must not change)."""
    return PairArrays(*_fields("pair_arrays", PAIR_FIELDS, pairs, replaced))


def automaton_arrays(aut, **replaced: np.ndarray) -> AutomatonArrays:
    """The :class:`AutomatonArrays` of an ``Automata`` (its own arrays), with the fields named in
    ``replaced`` taken from there instead (a rank's own ``theta``, the return centres as
    ``mean_stress``)."""
    return AutomatonArrays(*_fields("automaton_arrays", AUTOMATON_FIELDS, aut, replaced))


def force_sums(force: np.ndarray, torque: np.ndarray, dash_force: np.ndarray, dash_torque: np.ndarray,
               tsum: np.ndarray | None = None) -> ForceSums:
    """A :class:`ForceSums`; ``tsum`` None: an empty (0, 4) array (no Love-Weber sums)."""
    return ForceSums(force, torque, dash_force, dash_torque, np.zeros((0, 4)) if tsum is None else tsum)


Adjacency = namedtuple("Adjacency", ("start", "pairs"))
Adjacency.__doc__ = """CSR list of the pairs of every automaton (``state.adjacency``): the pairs of automaton i
are ``pairs[start[i]:start[i + 1]]``, ascending."""


@njit(inline="always")
def pair_end(k, i, pi, pj, ci, cj):
    """(the other automaton, ``c_ik``) of pair k seen from its end i: the loops over "the linked
    pairs of automaton i" (many-body weights, areal strain, stiffness bound) read both through here."""
    if pi[k] == i:
        return pj[k], ci[k]
    return pi[k], cj[k]
