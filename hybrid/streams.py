"""Time series of a run streamed to CSV files while it goes on (docs/OUTPUT.md, "Time series").

The model records its ledger rows, receiver samples and SpringDrive rows in memory;
:class:`RunStreams` writes them out every ``flush_every`` steps and drops them from the model
(``clear_histories``), so memory holds at most ``flush_every`` steps of history and every file is
readable while the run goes on (:func:`discrete.series.read_series`, :func:`read_seismograms`).
Rank 0 writes; collecting the receiver samples is collective.

Files in ``out``: ``ledger.csv``; ``seismograms.csv`` (``t``, then ``u_x_k, u_y_k, v_x_k, v_y_k``
of receiver k) with the points in ``receivers.csv`` (``k, x, y``), and ``seismograms.npz`` (``t``,
``points``, ``u``, ``v`` (nr, nt, 2)) written from the CSV at close; ``spring_<group>.csv`` (t,
force, x_d, u_mean of an FE SpringDrive, one row per step); with ``breaks``, the MCA's bond-break
log (discrete/THEORY.md C14) as ``breaks.csv`` (one row per break: time, step, i, j, x, y, energy,
dh, ut) and ``break_steps.csv`` (one row per step with switches: time, step, many_body, breaks,
links), read back by :func:`read_break_log` in the layout of ``Simulation.break_log``; and the series
the caller samples itself (:meth:`RunStreams.add` / :meth:`RunStreams.write`). Every value is written with ``repr``
and reads back bit for bit. A checkpoint stores the bytes of every file so far
(:meth:`RunStreams.snapshot`, under ``streams/<file>`` of the checkpoint's ``extra``); a restart
writes them back (:meth:`RunStreams.restore`) and appends, so a run restarted from a checkpoint
leaves files byte-identical to those of the same run done in one go.
"""
from __future__ import annotations

import signal
import threading
from contextlib import contextmanager
from pathlib import Path
from typing import Sequence

import numpy as np
from mpi4py import MPI

from discrete.series import SeriesWriter, read_series

SNAPSHOT_PREFIX = "streams/"
LEDGER = "ledger.csv"
SEISMOGRAMS = "seismograms.csv"
RECEIVERS = "receivers.csv"
SPRING_COLUMNS = ("t", "force", "x_d", "u_mean")
BREAKS = "breaks.csv"
BREAK_STEPS = "break_steps.csv"
BREAK_COLUMNS = ("time", "step", "i", "j", "x", "y", "energy", "dh", "ut")
BREAK_STEP_COLUMNS = ("time", "step", "many_body", "breaks", "links")


def seismogram_columns(n_receivers: int) -> tuple[str, ...]:
    """``t`` and ``u_x_k, u_y_k, v_x_k, v_y_k`` for k = 0 .. n_receivers - 1."""
    return ("t",) + tuple(f"{q}_{c}_{k}" for k in range(n_receivers) for q in ("u", "v") for c in ("x", "y"))


def seismogram_rows(seis: dict) -> np.ndarray:
    """(nt, 1 + 4 nr) rows of ``seismogram_columns`` from {'t', 'u', 'v' (nr, nt, 2)}."""
    u, v = np.asarray(seis["u"]), np.asarray(seis["v"])
    nr, nt = u.shape[0], u.shape[1]
    uv = np.concatenate([u.transpose(1, 0, 2), v.transpose(1, 0, 2)], axis=2)
    return np.concatenate([np.asarray(seis["t"]).reshape(nt, 1), uv.reshape(nt, 4 * nr)], axis=1)


def read_seismograms(out) -> dict[str, np.ndarray]:
    """{'t', 'points', 'u' (nr, nt, 2), 'v' (nr, nt, 2)} from ``out/seismograms.csv`` and
    ``out/receivers.csv``, also while the run is still writing them."""
    out = Path(out)
    pts = read_series(out / RECEIVERS)
    points = np.column_stack([pts["x"], pts["y"]])
    cols = read_series(out / SEISMOGRAMS)
    nr = len(points)
    t = cols["t"]
    u = np.stack([np.column_stack([cols[f"u_x_{k}"], cols[f"u_y_{k}"]]) for k in range(nr)]).reshape(nr, len(t), 2)
    v = np.stack([np.column_stack([cols[f"v_x_{k}"], cols[f"v_y_{k}"]]) for k in range(nr)]).reshape(nr, len(t), 2)
    return {"t": t, "points": points, "u": u, "v": v}


def break_rows(log: dict) -> tuple[np.ndarray, np.ndarray]:
    """(rows of ``BREAK_COLUMNS``, rows of ``BREAK_STEP_COLUMNS``) of a ``Simulation.break_log``."""
    events = np.column_stack([log["time"], log["step"], log["i"], log["j"], log["x"][:, 0], log["x"][:, 1],
                              log["energy"], log["dh"], log["ut"]]).reshape(-1, len(BREAK_COLUMNS))
    steps = np.column_stack([log["step_time"], log["step_index"], log["step_many_body"], log["step_breaks"],
                             log["step_links"]]).reshape(-1, len(BREAK_STEP_COLUMNS))
    return events, steps


def read_break_log(out) -> dict[str, np.ndarray]:
    """The break log streamed into ``out`` (``breaks.csv``, ``break_steps.csv``) in the layout of
    ``Simulation.break_log``, also while the run is still writing it."""
    out = Path(out)
    ev, st = read_series(out / BREAKS), read_series(out / BREAK_STEPS)
    whole = lambda v: np.asarray(v).astype(np.int64)
    return {"time": ev["time"], "step": whole(ev["step"]), "i": whole(ev["i"]), "j": whole(ev["j"]),
            "x": np.column_stack([ev["x"], ev["y"]]).reshape(-1, 2), "energy": ev["energy"], "dh": ev["dh"],
            "ut": ev["ut"], "step_time": st["time"], "step_index": whole(st["step"]),
            "step_many_body": st["many_body"], "step_breaks": whole(st["breaks"]), "step_links": whole(st["links"])}


@contextmanager
def deferred_interrupt():
    """Hold a SIGINT (KeyboardInterrupt) that arrives inside the block until its end, so that a drain
    is never cut between writing rows and dropping them from the model (which would write them twice
    at the next drain). Outside the main thread: no effect."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    held = []
    previous = signal.signal(signal.SIGINT, lambda signum, frame: held.append(signum))
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous if previous is not None else signal.default_int_handler)
        if held:
            raise KeyboardInterrupt


def file_stem(name: str) -> str:
    """``name`` with every character but letters, digits, '-' and '_' replaced by '_'."""
    return "".join(c if c.isalnum() or c in "-_" else "_" for c in name)


class RunStreams:
    """The streamed time series of ``model`` (an ``ExplicitSolid`` or a ``CoupledModel``) in ``out``.

    ``ledger_columns``: the ledger's columns, or None for no ledger file; ``seismograms``: stream the
    receivers' samples (the model must have receivers); ``springs``: stream the FE SpringDrive
    histories; ``breaks``: stream the bond-break log of the model's MCA (``model.mca``, its
    ``enable_break_log`` on; drained with ``break_log`` + ``clear_break_log``); ``flush_every`` >= 1:
    steps between writes (the memory bound); ``restore``: the ``extra`` of the checkpoint a restart
    starts from (files written back, then appended to).
    """

    def __init__(self, out, model, *, ledger_columns: Sequence[str] | None, seismograms: bool,
                 springs: bool = True, breaks: bool = False, flush_every: int = 1, restore: dict | None = None,
                 comm: MPI.Comm = MPI.COMM_WORLD):
        if int(flush_every) < 1:
            raise ValueError(f"RunStreams: flush_every = {flush_every!r} must be >= 1 (steps)")
        self.out, self.model, self.comm = Path(out), model, comm
        self.flush_every = int(flush_every)
        self.root = comm.rank == 0
        self._solid = getattr(model, "solid", model)
        self._ledger_rows = model.ledger if hasattr(model, "solid") else model.ledger.rows
        points = getattr(model, "receiver_points", None)
        self._seismograms = bool(seismograms) and points is not None
        groups = [d.group for d in self._solid.drives] if springs else []
        self._springs = [(k, f"spring_{file_stem(g)}.csv") for k, g in enumerate(groups)]
        self._breaks = bool(breaks)
        sim = getattr(model, "mca", None)
        if self._breaks and sim is not None and not sim.break_log_enabled:
            raise ValueError("RunStreams: breaks=True but the model's MCA logs no breaks (call mca.enable_break_log())")
        self.writers: dict[str, SeriesWriter] = {}
        self._restored: set[str] = set()
        self._since = 0
        if restore is not None and self.root:
            self.restore(restore)
        if self.root:
            self.out.mkdir(parents=True, exist_ok=True)
            if ledger_columns is not None:
                self.add(LEDGER, ledger_columns)
            if self._seismograms:
                with SeriesWriter(self.out / RECEIVERS, ("k", "x", "y"), npz=False) as w:
                    w.write_rows(np.column_stack([np.arange(len(points)), points[:, :2]]))
                self.add(SEISMOGRAMS, seismogram_columns(len(points)))
            for _, name in self._springs:
                self.add(name, SPRING_COLUMNS)
            if self._breaks:
                self.add(BREAKS, BREAK_COLUMNS)
                self.add(BREAK_STEPS, BREAK_STEP_COLUMNS)
        self.drain()

    # -------------------------------------------------------------- files
    def add(self, name: str, columns: Sequence[str]) -> None:
        """Root: a series ``out/name`` (.csv) written by :meth:`write`: a new file, or the restored one
        continued."""
        if self.root and name not in self.writers:
            self.writers[name] = SeriesWriter(self.out / name, columns, flush_every=1 << 30, npz=False,
                                              append=name in self._restored)

    def write(self, name: str, row) -> None:
        """Root: one row of the series ``name`` (on disk at the next :meth:`drain` or :meth:`flush`)."""
        if self.root:
            self.writers[name].write(row)

    def flush(self) -> None:
        for w in self.writers.values():
            w.flush()

    # -------------------------------------------------------------- model histories
    def step_done(self) -> None:
        """Collective, after every model step: drain every ``flush_every`` steps."""
        self._since += 1
        if self._since >= self.flush_every:
            self.drain()

    def drain(self) -> None:
        """Collective: write what the model recorded since the last drain, clear it, flush (an
        interrupt waits for the end, ``deferred_interrupt``)."""
        with deferred_interrupt():
            self._drain()

    def _drain(self) -> None:
        seis = self.model.seismogram() if self._seismograms else None
        sim = getattr(self.model, "mca", None) if self._breaks else None
        log = sim.break_log() if sim is not None else None
        if sim is not None:
            sim.clear_break_log()
        if self.root:
            if log is not None:
                events, steps = break_rows(log)
                if len(events):
                    self.writers[BREAKS].write_rows(events)
                if len(steps):
                    self.writers[BREAK_STEPS].write_rows(steps)
            if LEDGER in self.writers and self._ledger_rows:
                self.writers[LEDGER].write_rows(np.asarray(self._ledger_rows, dtype=float))
            if seis is not None and len(seis["t"]):
                self.writers[SEISMOGRAMS].write_rows(seismogram_rows(seis))
            for k, name in self._springs:
                h = self._solid.drive_history(k)
                if len(h["t"]):
                    self.writers[name].write_rows(np.column_stack([h[c] for c in SPRING_COLUMNS]))
        self.model.clear_histories()
        self._since = 0
        self.flush()

    # -------------------------------------------------------------- checkpoint / restart
    def snapshot(self) -> dict[str, np.ndarray]:
        """Collective: drain, then {``streams/<file>``: the file's bytes (uint8)} on rank 0 ({} elsewhere),
        for the ``extra`` of a checkpoint."""
        self.drain()
        if not self.root:
            return {}
        files = list(self.writers) + ([RECEIVERS] if self._seismograms else [])
        return {SNAPSHOT_PREFIX + name: np.frombuffer((self.out / name).read_bytes(), dtype=np.uint8)
                for name in files}

    def restore(self, extra: dict) -> None:
        """Root: write the files stored by :meth:`snapshot` back into ``out`` (before they are opened)."""
        self.out.mkdir(parents=True, exist_ok=True)
        for key, data in extra.items():
            if key.startswith(SNAPSHOT_PREFIX):
                name = Path(key[len(SNAPSHOT_PREFIX):]).name
                (self.out / name).write_bytes(np.asarray(data, dtype=np.uint8).tobytes())
                self._restored.add(name)

    def close(self) -> None:
        """Collective: drain, close the files and write ``seismograms.npz`` from the CSV."""
        self.drain()
        for w in self.writers.values():
            w.close()
        if self.root and self._seismograms:
            np.savez(self.out / "seismograms.npz", **read_seismograms(self.out))

    def seismogram(self) -> dict[str, np.ndarray] | None:
        """The whole seismogram so far, read back from the files (rank 0; None elsewhere)."""
        if not (self.root and self._seismograms):
            return None
        self.flush()
        return read_seismograms(self.out)

    def break_log(self) -> dict[str, np.ndarray] | None:
        """The whole break log so far, read back from the files (rank 0 with ``breaks``; None elsewhere)."""
        if not (self.root and self._breaks):
            return None
        self.flush()
        return read_break_log(self.out)

    def series(self, name: str) -> dict[str, np.ndarray] | None:
        """The series ``name`` so far, read back from its file (rank 0; None elsewhere)."""
        if not self.root:
            return None
        self.flush()
        return read_series(self.out / name)
