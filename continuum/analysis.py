"""Signal measures used by the verification cases: delays, onsets, speeds, misfits."""
from __future__ import annotations

import numpy as np


def cross_correlation_delay(a: np.ndarray, b: np.ndarray, dt: float) -> float:
    """Delay of ``b`` relative to ``a`` [s] from the cross-correlation peak, parabolic sub-sample fit."""
    n = len(a)
    corr = np.correlate(b, a, mode="full")
    k = int(np.argmax(corr))
    shift = 0.0
    if 0 < k < len(corr) - 1:
        y0, y1, y2 = corr[k - 1], corr[k], corr[k + 1]
        denom = y0 - 2 * y1 + y2
        shift = 0.5 * (y0 - y2) / denom if denom != 0 else 0.0
    return (k - (n - 1) + shift) * dt


def peak_time(t: np.ndarray, y: np.ndarray) -> float:
    """Time of the largest |y| with a parabolic sub-sample fit."""
    k = int(np.argmax(np.abs(y)))
    if 0 < k < len(y) - 1:
        y0, y1, y2 = np.abs(y[k - 1 : k + 2])
        denom = y0 - 2 * y1 + y2
        if denom != 0:
            return float(t[k] + 0.5 * (y0 - y2) / denom * (t[1] - t[0]))
    return float(t[k])


def onset_time(t: np.ndarray, y: np.ndarray, fraction: float, reference: float) -> float:
    """First time |y| reaches ``fraction * reference``, linearly interpolated."""
    level = fraction * reference
    above = np.flatnonzero(np.abs(y) >= level)
    if above.size == 0:
        return float("nan")
    k = int(above[0])
    if k == 0:
        return float(t[0])
    y0, y1 = abs(y[k - 1]), abs(y[k])
    return float(t[k - 1] + (level - y0) / (y1 - y0) * (t[k] - t[k - 1]))


def fit_speed(distances: np.ndarray, times: np.ndarray) -> float:
    """Speed from the least-squares slope of arrival time against distance."""
    slope = np.polyfit(np.asarray(distances, float), np.asarray(times, float), 1)[0]
    return float(1.0 / slope)


def relative_l2(numerical: np.ndarray, reference: np.ndarray) -> float:
    """||numerical - reference||_2 / ||reference||_2 along the last axis."""
    return float(np.linalg.norm(numerical - reference) / np.linalg.norm(reference))
