"""Plain-text progress line of a sliding run on stderr: simulated time, sliding distance, current mu.

Rank 0 only (MPI.COMM_WORLD), at most ``max_rate`` updates per second (default 2), silent when the
stream is not a terminal unless ``force`` (then one line per update instead of a rewritten line).
No dependency beyond the standard library; an instance is a ``hybrid.rough_sliding.rough_run``
callback (it reads ``model.t``, ``sliding_distance``, ``slide_time`` and the interface row's mu).
"""
from __future__ import annotations

import math
import sys
import time
from typing import TextIO


def _rank() -> int:
    try:
        from mpi4py import MPI
    except ImportError:
        return 0
    return MPI.COMM_WORLD.rank


class Progress:
    """``update(t, distance, mu)`` writes ``[####      ]  42%  t = ... s / ... s  s = ... mm  mu = ...
    elapsed ... s  eta ... s`` when at least 1 / ``max_rate`` s passed since the last line.

    t_end: simulated time at the end (s, > 0); t_start: at the start (s, default 0); stream:
    default sys.stderr; force: write even when the stream is not a TTY; enabled: False silences
    it (default: rank 0 and (TTY or force)); clock: a monotonic clock (seconds; for tests)."""

    def __init__(self, t_end: float, *, t_start: float = 0.0, stream: TextIO | None = None, force: bool = False,
                 max_rate: float = 2.0, enabled: bool | None = None, width: int = 24, clock=time.monotonic):
        if not (math.isfinite(t_end) and math.isfinite(t_start) and t_end > t_start):
            raise ValueError(f"Progress: t_end {t_end!r} must be finite and > t_start {t_start!r} (s)")
        if not (math.isfinite(max_rate) and max_rate > 0.0):
            raise ValueError(f"Progress: max_rate {max_rate!r} must be > 0 (updates per second)")
        self.stream = sys.stderr if stream is None else stream
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        if enabled is None:
            enabled = _rank() == 0 and (self.tty or force)
        self.enabled = bool(enabled)
        self.t_start, self.t_end = float(t_start), float(t_end)
        self.min_interval = 1.0 / float(max_rate)
        self.width = int(width)
        self.clock = clock
        self.started = clock()
        self.last_write = -math.inf
        self.lines = 0
        self.last_line = ""

    def format(self, t: float, distance: float, mu: float) -> str:
        frac = min(max((t - self.t_start) / (self.t_end - self.t_start), 0.0), 1.0)
        fill = int(round(frac * self.width))
        elapsed = self.clock() - self.started
        eta = elapsed * (1.0 - frac) / frac if frac > 0.0 else math.nan
        mu_s = f"{mu:6.3f}" if math.isfinite(mu) else "   -  "
        return (f"[{'#' * fill}{' ' * (self.width - fill)}] {100.0 * frac:5.1f}%  t = {t:.4e} s / "
                f"{self.t_end:.4e} s  s = {distance * 1e3:8.4f} mm  mu = {mu_s}  elapsed {elapsed:6.1f} s  "
                f"eta {eta:6.1f} s")

    def update(self, t: float, distance: float = 0.0, mu: float = math.nan, final: bool = False) -> bool:
        """Write the line if enabled and due (or ``final``); True when written."""
        if not self.enabled:
            return False
        now = self.clock()
        if not final and now - self.last_write < self.min_interval:
            return False
        self.last_write = now
        self.last_line = self.format(t, distance, mu)
        self.stream.write(("\r" + self.last_line) if self.tty else (self.last_line + "\n"))
        self.stream.flush()
        self.lines += 1
        return True

    def __call__(self, state: dict) -> None:
        """``rough_run`` callback: reads ``state["model"].t``, ``state["sliding_distance"]`` and the mu of
        ``state["interface"]`` (None off rank 0)."""
        row = state.get("interface")
        mu = float(row["mu"]) if row is not None else math.nan
        self.update(float(state["model"].t), float(state.get("sliding_distance", 0.0)), mu)

    def close(self, t: float | None = None, distance: float = 0.0, mu: float = math.nan) -> None:
        """The final line (with ``t`` given) and a newline on a TTY."""
        if not self.enabled:
            return
        if t is not None:
            self.update(t, distance, mu, final=True)
        if self.tty:
            self.stream.write("\n")
            self.stream.flush()
