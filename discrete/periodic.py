"""The periodic minimum image along x (THEORY.md T17): the one expression every kernel and array
routine uses, so that all of them pick the same image of a pair."""
from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(nogil=True, cache=True)
def image(dx: float, period_x: float) -> float:
    """Periods ``w = floor(dx / P + 0.5)`` to take off an x difference ``dx`` for its minimum image
    ``dx - w P``; 0 when ``period_x`` <= 0 (not periodic)."""
    if period_x > 0.0:
        return math.floor(dx / period_x + 0.5)
    return 0.0


def images(dx, period_x: float) -> np.ndarray:
    """:func:`image` of every entry of ``dx`` (float64 array of its shape)."""
    dx = np.asarray(dx, dtype=np.float64)
    if period_x <= 0:
        return np.zeros(dx.shape)
    return np.floor(dx / period_x + 0.5)


def minimum_image(dx, period_x: float) -> np.ndarray:
    """``dx - images(dx) P``: the x differences brought to their minimum image (a copy)."""
    dx = np.array(dx, dtype=np.float64)
    if period_x > 0:
        dx -= period_x * np.floor(dx / period_x + 0.5)
    return dx
