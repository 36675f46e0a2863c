"""Bodies and automata groups (THEORY.md C1).

Every automaton belongs to a body (``Packing.body``, ``Automata.body``). Pairs inside a body
link by the distance rule of ``state.build``; pairs between bodies are created unlinked
(contact only) and link only through the adhesion criterion of their interface law
(``ContactLaw.adhesion_stress`` > 0). Groups are named automata sets for drives and outputs.
"""
from __future__ import annotations

import dataclasses
from typing import Sequence

import numpy as np

from .friction import ContactLaw, assign_interface_laws
from .packing import Packing, concatenate


def combine(*packings: Packing, bodies: Sequence[int] | None = None) -> Packing:
    """Join packings (same lattice kind and period), packing k becoming body ``bodies[k]``
    (default k)."""
    if not packings:
        raise ValueError("combine: give at least one packing")
    ids = list(range(len(packings))) if bodies is None else [int(b) for b in bodies]
    if len(ids) != len(packings):
        raise ValueError(f"combine: {len(packings)} packings but {len(ids)} body ids")
    if min(ids) < 0:
        raise ValueError(f"combine: body ids must be >= 0, got {ids}")
    tagged = [dataclasses.replace(p, body=np.full(len(p), b, np.int32)) for p, b in zip(packings, ids)]
    return concatenate(*tagged)


def body_ids(sim) -> list[int]:
    """The body ids of the model (of its packing: every automaton, on any engine)."""
    return sorted(int(b) for b in np.unique(sim.packing.body))


def check_body(sim, body: int, what: str) -> int:
    """The body id if ``sim`` has it, else a ValueError listing the bodies that exist."""
    ids = body_ids(sim)
    if int(body) not in ids:
        raise ValueError(f"{what}: body {body!r} does not exist; the bodies are {ids}")
    return int(body)


def set_contact_law(sim, law: ContactLaw, bodies: tuple[int, int] | None = None):
    """Contact law of the interface between two bodies (``bodies=(a, b)``), or of every
    inter-body interface without its own law (``bodies=None``)."""
    if not isinstance(law, ContactLaw):
        raise ValueError(f"set_contact_law: law is {type(law).__name__}, expected discrete.friction.ContactLaw")
    if bodies is None:
        key = (None, None)
    else:
        a, b = (check_body(sim, x, "set_contact_law") for x in bodies)
        if a == b:
            raise ValueError(f"set_contact_law: an interface joins two different bodies, got ({a}, {b})")
        key = (min(a, b), max(a, b))
    sim.interface_laws[key] = law
    assign_interface_laws(sim)


def define_group(sim, name: str, indices) -> np.ndarray:
    """Name an automata set (indices or boolean mask) for drives and outputs."""
    idx = sim._indices(indices, f"group {name!r}")
    sim.groups[str(name)] = idx
    return idx


def automata_of(sim, body: int | None = None, group: str | None = None, automata=None,
                what: str = "drive") -> tuple[np.ndarray, str]:
    """Global indices (the packing's order) and a label of exactly one of a body, a named group or
    an automata set."""
    given = [x is not None for x in (body, group, automata)]
    if sum(given) != 1:
        raise ValueError(f"{what}: give exactly one of body, group, automata")
    if body is not None:
        b = check_body(sim, body, what)
        return np.flatnonzero(sim.packing.body == b).astype(np.int64), f"body {b}"
    if group is not None:
        if group not in sim.groups:
            raise ValueError(f"{what}: group {group!r} does not exist; the groups are {sorted(sim.groups)}")
        return sim.groups[group], f"group {group}"
    return sim._indices(automata, what), "automata"
