"""Incremental time-series output: rows streamed to a CSV file as they are recorded, an ``.npz``
of the same columns at close.

The CSV has one header line (the column names) and one line per row, every value written with
``repr`` (17 significant digits: the file reads back bit for bit). The file is flushed every
``flush_every`` rows, so another process (or a callback of the running simulation) can read the
rows written so far while the run goes on; ``close`` flushes the rest and writes ``<stem>.npz``.
Used as a context manager (or closed in a ``finally``), a run stopped by an exception or a
KeyboardInterrupt keeps every row it recorded.
"""
from __future__ import annotations

import csv
import math
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np


class SeriesWriter:
    """Streams rows of the columns ``columns`` to the CSV file ``path``.

    ``write(row)`` takes a sequence in column order or a mapping holding every column;
    ``flush_every`` >= 1 rows between flushes (1: every row is on disk when ``write`` returns);
    ``npz``: also write ``path.with_suffix(".npz")`` at close (one array per column, read back
    from the CSV); ``append``: continue an existing file written with the same columns (a restart),
    or start a new one if there is none. The rows live in the file only (:meth:`series` reads them
    back), so memory does not grow with the series.
    """

    def __init__(self, path, columns: Sequence[str], *, flush_every: int = 1, npz: bool = True,
                 append: bool = False):
        cols = tuple(str(c) for c in columns)
        if not cols:
            raise ValueError("SeriesWriter: give at least one column")
        if len(set(cols)) != len(cols):
            dup = sorted({c for c in cols if cols.count(c) > 1})
            raise ValueError(f"SeriesWriter: duplicate column names {dup}")
        if int(flush_every) < 1:
            raise ValueError(f"SeriesWriter: flush_every {flush_every!r} must be >= 1 (rows)")
        self.path = Path(path)
        if self.path.suffix.lower() != ".csv":
            raise ValueError(f"SeriesWriter: path {str(path)!r} must end in .csv")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.columns = cols
        self.flush_every = int(flush_every)
        self.npz = bool(npz)
        self.n_rows = 0
        self._pending = 0
        if append and self.path.exists() and self.path.stat().st_size:
            with self.path.open(newline="") as fh:
                header = tuple(next(csv.reader([fh.readline()])))
            if header != cols:
                raise ValueError(f"SeriesWriter: cannot append to {self.path}: its columns {list(header)} are "
                                 f"not {list(cols)}")
            self.n_rows = len(read_series(self.path)[cols[0]])
            self._fh = self.path.open("a", newline="")
            self._csv = csv.writer(self._fh)
        else:
            self._fh = self.path.open("w", newline="")
            self._csv = csv.writer(self._fh)
            self._csv.writerow(self.columns)
            self._fh.flush()

    @property
    def closed(self) -> bool:
        return self._fh is None

    @property
    def npz_path(self) -> Path:
        return self.path.with_suffix(".npz")

    def write(self, row) -> None:
        """Append one row (sequence in column order, or a mapping with every column)."""
        if self._fh is None:
            raise ValueError(f"SeriesWriter: {self.path} is closed")
        if isinstance(row, Mapping):
            missing = [c for c in self.columns if c not in row]
            if missing:
                raise ValueError(f"SeriesWriter: row lacks the columns {missing}")
            vals = tuple(row[c] for c in self.columns)
        else:
            vals = tuple(row)
            if len(vals) != len(self.columns):
                raise ValueError(f"SeriesWriter: row of {len(vals)} values, expected {len(self.columns)} "
                                 f"({', '.join(self.columns)})")
        self._csv.writerow([repr(float(v)) for v in vals])
        self.n_rows += 1
        self._pending += 1
        if self._pending >= self.flush_every:
            self.flush()

    def flush(self) -> None:
        if self._fh is not None:
            self._fh.flush()
            self._pending = 0

    def write_rows(self, rows: np.ndarray) -> None:
        """Append the rows of a 2-D array (n, len(columns)), flushing as :meth:`write` does."""
        rows = np.asarray(rows, dtype=np.float64)
        if rows.ndim != 2 or rows.shape[1] != len(self.columns):
            raise ValueError(f"SeriesWriter: rows of shape {rows.shape}, expected (n, {len(self.columns)})")
        for r in rows:
            self.write(r)

    def series(self) -> dict:
        """The rows written so far, one array per column, read back from the file."""
        self.flush()
        return read_series(self.path)

    def close(self) -> None:
        """Flush, close the CSV and write the ``.npz`` (idempotent)."""
        if self._fh is None:
            return
        self._fh.flush()
        self._fh.close()
        self._fh = None
        if self.npz:
            np.savez(self.npz_path, **self.series())

    def __enter__(self) -> "SeriesWriter":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __del__(self):
        try:
            self.close()
        except Exception:
            pass


class RecordedSeries:
    """The rows of a monitor: with a :class:`SeriesWriter` they go to its file only, without one
    they are kept in memory; :meth:`series` gives them back either way."""

    def __init__(self, columns: Sequence[str], writer: SeriesWriter | None = None):
        self.columns = tuple(columns)
        self.writer = writer
        self._rows: list[tuple] = []

    def __len__(self) -> int:
        return self.writer.n_rows if self.writer is not None else len(self._rows)

    def append(self, row: tuple) -> None:
        if self.writer is not None:
            self.writer.write(row)
        else:
            self._rows.append(tuple(float(v) for v in row))

    def series(self) -> dict:
        if self.writer is not None:
            return self.writer.series()
        arr = np.array(self._rows, dtype=np.float64).reshape(-1, len(self.columns))
        return {k: arr[:, c] for c, k in enumerate(self.columns)}

    def save_npz(self, path) -> Path:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        np.savez(path, **self.series())
        return path

    def save_csv(self, path) -> Path:
        ser = self.series()
        with SeriesWriter(path, self.columns, flush_every=1 << 30, npz=False) as w:
            w.write_rows(np.column_stack([ser[c] for c in self.columns]).reshape(-1, len(self.columns)))
        return Path(path)


def as_writer(target, columns: Sequence[str], what: str) -> SeriesWriter | None:
    """``None``, a ``SeriesWriter`` (its columns must be ``columns``) or a CSV path (a new writer)."""
    if target is None:
        return None
    if isinstance(target, SeriesWriter):
        if target.columns != tuple(columns):
            raise ValueError(f"{what}: the writer's columns {list(target.columns)} are not the monitor's "
                             f"{list(columns)}")
        return target
    if isinstance(target, (str, Path)):
        return SeriesWriter(target, columns)
    raise TypeError(f"{what}: writer must be None, a SeriesWriter or a .csv path, got {type(target).__name__}")


def read_series(path) -> dict:
    """The columns of a CSV written by ``SeriesWriter`` (or the monitors' ``save_csv``), as float
    arrays; readable while the writer is still open (a partly written last line is dropped)."""
    path = Path(path)
    with path.open(newline="") as fh:
        text = fh.read()
    lines = text.split("\n")
    if not lines or not lines[0]:
        raise ValueError(f"read_series: {path} has no header line")
    complete = lines[:-1] if not text.endswith("\n") else lines
    reader = csv.reader([ln for ln in complete if ln])
    header = next(reader)
    rows = []
    for r in reader:
        if len(r) != len(header):
            raise ValueError(f"read_series: {path}: a row of {len(r)} values under {len(header)} columns")
        rows.append([float(v) if v else math.nan for v in r])
    arr = np.array(rows, dtype=np.float64).reshape(-1, len(header))
    return {k: arr[:, c] for c, k in enumerate(header)}
