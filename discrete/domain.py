"""MPI domain decomposition of the MCA (THEORY.md T-mpi): partition, ghost plans, exchange, routing.

The automata are split by recursive coordinate bisection (RCB) of their centres, weighted by
automaton count: every cut halves (in proportion to the ranks on each side) the automata of its
box along the box's longer extent, so each rank owns an axis-aligned box of the plane. A rank keeps
ghost copies of other ranks' automata; a :class:`GhostPlan` lists, per neighbour rank, the owned
rows it sends and the ghost rows it receives (both sorted by global id, so the two sides agree
without exchanging indices). ``exchange`` moves contiguous float64 blocks with Isend/Irecv;
``route`` sends record rows (dicts of arrays) to given ranks at rebuilds (migration, halo).
mpi4py is imported here only.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np
from mpi4py import MPI

COMM_WORLD = MPI.COMM_WORLD


def world():
    """The MPI world communicator."""
    return MPI.COMM_WORLD


def self_comm():
    """A one-rank communicator (a serial run of the distributed code)."""
    return MPI.COMM_SELF


@dataclass
class Partition:
    """RCB boxes, one per rank: row ``(x_lo, x_hi, y_lo, y_hi)`` (infinite on the outer sides);
    a point belongs to the box with ``lo <= x < hi`` on both axes."""

    boxes: np.ndarray

    def __post_init__(self):
        self.boxes = np.asarray(self.boxes, dtype=np.float64).reshape(-1, 4)

    @property
    def n_parts(self) -> int:
        return len(self.boxes)

    def locate(self, x: np.ndarray) -> np.ndarray:
        """Rank owning each point (n, 2)."""
        x = np.asarray(x, dtype=np.float64).reshape(-1, 2)
        out = np.full(len(x), -1, np.int64)
        for r, (x0, x1, y0, y1) in enumerate(self.boxes):
            inside = (x[:, 0] >= x0) & (x[:, 0] < x1) & (x[:, 1] >= y0) & (x[:, 1] < y1)
            out[inside & (out < 0)] = r
        if np.any(out < 0):
            k = int(np.flatnonzero(out < 0)[0])
            raise ValueError(f"point {k} at {x[k]} lies in no partition box (non-finite position?)")
        return out

    def distance(self, x: np.ndarray, rank: int) -> np.ndarray:
        """Euclidean distance of each point (n, 2) to the box of ``rank`` (0 inside)."""
        x0, x1, y0, y1 = self.boxes[rank]
        dx = np.maximum(np.maximum(x0 - x[:, 0], x[:, 0] - x1), 0.0)
        dy = np.maximum(np.maximum(y0 - x[:, 1], x[:, 1] - y1), 0.0)
        return np.hypot(dx, dy)


def _count_below(comm, values: np.ndarray, cut: float) -> int:
    return comm.allreduce(int(np.count_nonzero(values < cut)), op=MPI.SUM)


def _weighted_cut(comm, values: np.ndarray, target: int, lo: float, hi: float) -> float:
    """Coordinate c with count(values < c) over all ranks as close to ``target`` as the ties allow
    (bisection on c; every iteration one Allreduce)."""
    a, b = lo, np.nextafter(hi, math.inf)
    for _ in range(200):
        c = 0.5 * (a + b)
        if not (a < c < b):
            break
        if _count_below(comm, values, c) < target:
            a = c
        else:
            b = c
    ka, kb = _count_below(comm, values, a), _count_below(comm, values, b)
    return a if abs(ka - target) < abs(kb - target) else b


def rcb(x_local: np.ndarray, comm, n_parts: int | None = None) -> Partition:
    """Recursive coordinate bisection of the points held by all ranks (each passes its share
    ``x_local``; the result is the same on every rank). A box of ranks [r0, r1) is cut along its
    longer extent (of the points in it) so that ``floor((r1 - r0)/2) / (r1 - r0)`` of its points lie
    on the low side; recursion until one rank per box."""
    n_parts = comm.size if n_parts is None else int(n_parts)
    if n_parts < 1:
        raise ValueError(f"rcb: n_parts = {n_parts} must be >= 1")
    x_local = np.asarray(x_local, dtype=np.float64).reshape(-1, 2)
    inf = math.inf
    boxes = {}
    work = [(0, n_parts, (-inf, inf, -inf, inf))]
    while work:
        r0, r1, box = work.pop(0)
        if r1 - r0 == 1:
            boxes[r0] = box
            continue
        x0, x1, y0, y1 = box
        pts = x_local[(x_local[:, 0] >= x0) & (x_local[:, 0] < x1) & (x_local[:, 1] >= y0) & (x_local[:, 1] < y1)]
        n = comm.allreduce(len(pts), op=MPI.SUM)
        lo = np.full(2, inf) if len(pts) == 0 else pts.min(axis=0)
        hi = np.full(2, -inf) if len(pts) == 0 else pts.max(axis=0)
        comm.Allreduce(MPI.IN_PLACE, lo, op=MPI.MIN)
        comm.Allreduce(MPI.IN_PLACE, hi, op=MPI.MAX)
        if n == 0:
            lo, hi = np.zeros(2), np.ones(2)
        axis = 0 if (hi[0] - lo[0]) >= (hi[1] - lo[1]) else 1
        n_low = (r1 - r0) // 2
        target = int(round(n * n_low / (r1 - r0)))
        cut = _weighted_cut(comm, pts[:, axis], target, float(lo[axis]), float(hi[axis])) if n else 0.5
        if axis == 0:
            low, high = (x0, cut, y0, y1), (cut, x1, y0, y1)
        else:
            low, high = (x0, x1, y0, cut), (x0, x1, cut, y1)
        work.append((r0, r0 + n_low, low))
        work.append((r0 + n_low, r1, high))
    return Partition(np.array([boxes[r] for r in range(n_parts)]))


def imbalance(comm, n_owned: int) -> float:
    """Load imbalance ``max / mean - 1`` of the owned automaton counts over the ranks."""
    counts = np.array(comm.allgather(int(n_owned)), dtype=np.float64)
    return float(counts.max() / counts.mean() - 1.0) if counts.sum() > 0 else 0.0


@dataclass
class GhostPlan:
    """Forward exchange plan: for neighbour ``neighbours[k]``, the local rows ``send[k]`` (owned,
    ghosts there) and ``recv[k]`` (ghosts here, owned there), both in increasing global id."""

    neighbours: np.ndarray
    send: list
    recv: list

    @property
    def n_ghost(self) -> int:
        return int(sum(len(r) for r in self.recv))


def ghost_plan(comm, gid: np.ndarray, ghost_rows: np.ndarray, ghost_owner: np.ndarray) -> GhostPlan:
    """Plan from the ghosts of every rank: ``ghost_rows`` (local rows of the ghosts), their owners
    ``ghost_owner``; ``gid`` (local global ids, increasing). One alltoall of the requested ids."""
    size, rank = comm.size, comm.rank
    ghost_rows = np.asarray(ghost_rows, np.int64)
    ghost_owner = np.asarray(ghost_owner, np.int64)
    if np.any(ghost_owner == rank):
        raise ValueError("ghost_plan: a ghost is owned by this rank")
    requests, recv = [], []
    for q in range(size):
        rows = ghost_rows[ghost_owner == q]
        rows = rows[np.argsort(gid[rows], kind="stable")]
        recv.append(rows)
        requests.append(gid[rows])
    incoming = comm.alltoall(requests)
    send = []
    for q in range(size):
        want = np.asarray(incoming[q], np.int64)
        rows = np.searchsorted(gid, want)
        if len(want) and (np.any(rows >= len(gid)) or np.any(gid[np.minimum(rows, len(gid) - 1)] != want)):
            raise ValueError(f"ghost_plan: rank {q} asks for automata this rank {rank} does not hold")
        send.append(rows.astype(np.int64))
    nb = np.array([q for q in range(size) if len(send[q]) or len(recv[q])], np.int64)
    return GhostPlan(nb, [send[q] for q in nb], [recv[q] for q in nb])


def exchange_blocks(comm, neighbours: Sequence[int], send_bufs: Sequence[np.ndarray],
                    recv_bufs: Sequence[np.ndarray], tag: int = 11) -> None:
    """Send ``send_bufs[k]`` to and receive ``recv_bufs[k]`` (preallocated, contiguous float64)
    from ``neighbours[k]`` (Isend/Irecv, all completed on return)."""
    reqs = []
    for q, buf in zip(neighbours, recv_bufs):
        reqs.append(comm.Irecv([buf, MPI.DOUBLE], source=int(q), tag=tag))
    for q, buf in zip(neighbours, send_bufs):
        reqs.append(comm.Isend([buf, MPI.DOUBLE], dest=int(q), tag=tag))
    MPI.Request.Waitall(reqs)


def refresh(comm, plan: GhostPlan, arrays: Sequence[np.ndarray], tag: int = 12) -> None:
    """Copy the owners' values of ``arrays`` (float64, (n,) or (n, k), local rows) into the ghost
    rows: one contiguous block per neighbour holding all arrays' columns."""
    cols = [a.reshape(len(a), int(np.prod(a.shape[1:], dtype=np.int64))) for a in arrays]
    width = sum(c.shape[1] for c in cols)
    send = [np.ascontiguousarray(np.hstack([c[rows] for c in cols])) for rows in plan.send]
    recv = [np.empty((len(rows), width)) for rows in plan.recv]
    exchange_blocks(comm, plan.neighbours, send, recv, tag)
    for rows, buf in zip(plan.recv, recv):
        s = 0
        for a, c in zip(arrays, cols):
            w = c.shape[1]
            if a.ndim == 1:
                a[rows] = buf[:, s]
            else:
                a[rows] = buf[:, s:s + w].reshape((len(rows),) + a.shape[1:])
            s += w


def route(comm, records: dict, rows: np.ndarray, dests: np.ndarray) -> dict:
    """Send record rows to ranks: row ``rows[m]`` of every array in ``records`` goes to ``dests[m]``
    (a row may go to several ranks). Returns the received rows of every array, concatenated in
    source-rank order (pickled alltoall; used at rebuilds only)."""
    rows = np.asarray(rows, np.int64)
    dests = np.asarray(dests, np.int64)
    out = []
    for q in range(comm.size):
        sel = rows[dests == q]
        out.append({k: np.ascontiguousarray(v[sel]) for k, v in records.items()})
    got = comm.alltoall(out)
    return {k: np.concatenate([g[k] for g in got]) for k in records}


def sum_in_rank_order(comm, values: np.ndarray) -> np.ndarray:
    """Sum of a float array over the ranks, added in rank order (the same on every rank and
    independent of the MPI reduction algorithm)."""
    parts = comm.allgather(np.asarray(values, dtype=np.float64))
    total = np.zeros_like(parts[0])
    for p in parts:
        total = total + p
    return total


def allmax(comm, value: float) -> float:
    return comm.allreduce(float(value), op=MPI.MAX)


def allsum_int(comm, value: int) -> int:
    return comm.allreduce(int(value), op=MPI.SUM)


def global_order_statistic(comm, values: np.ndarray, q: int) -> int:
    """The q-th smallest (0-based) of the non-negative integers ``values`` of all ranks together,
    from a histogram summed over the ranks (no rank gathers the values)."""
    values = np.asarray(values, dtype=np.int64)
    top = comm.allreduce(int(values.max()) if len(values) else 0, op=MPI.MAX)
    local = np.bincount(values, minlength=top + 1).astype(np.int64)
    hist = np.zeros_like(local)
    comm.Allreduce(local, hist, op=MPI.SUM)
    return int(np.searchsorted(np.cumsum(hist), q + 1))
