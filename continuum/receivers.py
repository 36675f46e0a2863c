"""Point receivers: P1 (barycentric) or Q1 (bilinear) interpolation weights for points located in
the owned cells of each rank."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from mpi4py import MPI
from scipy.spatial import cKDTree


@dataclass
class Receivers:
    """Receivers owned by this rank: ``index`` into the global list, ``nodes`` and ``weights`` (nr, nodes per cell)."""

    points: np.ndarray
    index: np.ndarray
    nodes: np.ndarray
    weights: np.ndarray

    def sample(self, x: np.ndarray) -> np.ndarray:
        """Interpolated 2-vectors (n_owned_receivers, 2) of an interleaved nodal array."""
        xs = x.reshape(-1, 2)[self.nodes]
        return np.einsum("rk,rkc->rc", self.weights, xs)


def _bilinear_weights(xy: np.ndarray, p: np.ndarray, iterations: int = 30) -> np.ndarray:
    """Q1 shape values at p in ccw cells xy (n, 4, 2): Newton on x(xi, eta) = p; (n, 4), outside < 0."""
    sx = np.array([-1.0, 1.0, 1.0, -1.0])
    sy = np.array([-1.0, -1.0, 1.0, 1.0])
    xi = np.zeros((len(xy), 2))
    for _ in range(iterations):
        n = 0.25 * (1 + sx * xi[:, :1]) * (1 + sy * xi[:, 1:])
        dn_dxi = 0.25 * sx * (1 + sy * xi[:, 1:])
        dn_deta = 0.25 * sy * (1 + sx * xi[:, :1])
        r = np.einsum("ck,ckd->cd", n, xy) - p
        jac = np.stack([np.einsum("ck,ckd->cd", dn_dxi, xy), np.einsum("ck,ckd->cd", dn_deta, xy)], axis=2)
        xi = np.clip(xi - np.linalg.solve(jac, r[:, :, None])[:, :, 0], -2.0, 2.0)
    return 0.25 * (1 + sx * xi[:, :1]) * (1 + sy * xi[:, 1:])


def _bbox_candidates(points: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> list[np.ndarray]:
    """Per point, the ascending indices of the boxes [lo, hi] containing it: a KD-tree of the box
    centres queried within the largest half-diagonal, then the exact box test (O((n + m) log n))."""
    if len(lo) == 0:
        return [np.zeros(0, np.int64) for _ in points]
    centre = 0.5 * (lo + hi)
    radius = float(np.max(np.linalg.norm(hi - lo, axis=1))) * 0.5
    near = cKDTree(centre).query_ball_point(points, radius * (1.0 + 1e-9) + 1e-300)
    out = []
    for p, idx in zip(points, near):
        idx = np.sort(np.asarray(idx, dtype=np.int64))
        out.append(idx[np.all((lo[idx] <= p) & (p <= hi[idx]), axis=1)])
    return out


def locate(points: np.ndarray, cell_nodes: np.ndarray, node_xy: np.ndarray, comm: MPI.Comm,
           tol: float = 1e-10) -> Receivers:
    """Find each point in an owned cell (barycentric or bilinear weights >= -tol); one rank owns each point:
    the one whose cell has the largest least weight (the cell that holds the point, not a neighbour
    within tol of it), the lowest such rank on a tie.
    Candidate cells are those whose bounding box (padded by tol x the largest box side) holds the
    point, found through a KD-tree of the box centres, so the cost is O((cells + points) log cells)."""
    points = np.atleast_2d(np.asarray(points, dtype=float))[:, :2]
    nv = cell_nodes.shape[1]
    if points.size == 0:
        return Receivers(points, np.zeros(0, np.int64), np.zeros((0, nv), np.int32), np.zeros((0, nv)))
    xy = node_xy[cell_nodes]
    lo, hi = xy.min(axis=1), xy.max(axis=1)
    pad = tol * (hi - lo).max() if len(xy) else 0.0
    candidates = _bbox_candidates(points, lo - pad, hi + pad)
    found_cell = np.full(len(points), -1, dtype=np.int64)
    found_w = np.zeros((len(points), nv))
    for r, (p, cand) in enumerate(zip(points, candidates)):
        if cand.size == 0:
            continue
        if nv == 4:
            lam = _bilinear_weights(xy[cand], p)
            inside = np.flatnonzero(lam.min(axis=1) >= -tol)
            if inside.size:
                k = inside[np.argmax(lam[inside].min(axis=1))]
                found_cell[r] = cand[k]
                found_w[r] = lam[k]
            continue
        x0, x1, x2 = xy[cand, 0], xy[cand, 1], xy[cand, 2]
        det = (x1[:, 0] - x0[:, 0]) * (x2[:, 1] - x0[:, 1]) - (x2[:, 0] - x0[:, 0]) * (x1[:, 1] - x0[:, 1])
        l1 = ((p[0] - x0[:, 0]) * (x2[:, 1] - x0[:, 1]) - (x2[:, 0] - x0[:, 0]) * (p[1] - x0[:, 1])) / det
        l2 = ((x1[:, 0] - x0[:, 0]) * (p[1] - x0[:, 1]) - (p[0] - x0[:, 0]) * (x1[:, 1] - x0[:, 1])) / det
        l0 = 1.0 - l1 - l2
        lam = np.stack([l0, l1, l2], axis=1)
        inside = np.flatnonzero(lam.min(axis=1) >= -tol)
        if inside.size:
            k = inside[np.argmax(lam[inside].min(axis=1))]
            found_cell[r] = cand[k]
            found_w[r] = lam[k]
    score = np.where(found_cell >= 0, found_w.min(axis=1), -np.inf)
    best = np.empty_like(score)
    comm.Allreduce(score, best, op=MPI.MAX)
    mine = np.where((found_cell >= 0) & (score == best), comm.rank, comm.size)
    owner = np.empty_like(mine)
    comm.Allreduce(mine, owner, op=MPI.MIN)
    missing = np.flatnonzero(owner == comm.size)
    if missing.size:
        gxy = np.array([comm.allreduce(node_xy[:, k].min() if len(node_xy) else np.inf, MPI.MIN) for k in (0, 1)]
                       + [comm.allreduce(node_xy[:, k].max() if len(node_xy) else -np.inf, MPI.MAX) for k in (0, 1)])
        bad = ", ".join(f"({points[i, 0]:g}, {points[i, 1]:g})" for i in missing)
        raise ValueError(f"receiver point(s) outside the mesh: {bad}; mesh bounding box "
                         f"x in [{gxy[0]:g}, {gxy[2]:g}], y in [{gxy[1]:g}, {gxy[3]:g}]")
    index = np.flatnonzero(owner == comm.rank)
    return Receivers(points, index, cell_nodes[found_cell[index]].astype(np.int32), found_w[index])


class History:
    """Samples of a fixed shape appended one at a time into a preallocated buffer that doubles when
    full (amortised O(1) per sample, no per-sample array objects); :meth:`array` is a view of the
    ``len(self)`` samples so far, shape (n, *shape)."""

    def __init__(self, shape: tuple[int, ...] = (), capacity: int = 256):
        if capacity < 1:
            raise ValueError(f"History capacity must be >= 1, got {capacity}")
        self.shape = tuple(int(k) for k in shape)
        self._data = np.zeros((capacity,) + self.shape)
        self._n = 0

    def __len__(self) -> int:
        return self._n

    def append(self, sample) -> None:
        if self._n == len(self._data):
            grown = np.zeros((2 * len(self._data),) + self.shape)
            grown[: self._n] = self._data
            self._data = grown
        self._data[self._n] = sample
        self._n += 1

    def array(self) -> np.ndarray:
        return self._data[: self._n]

    def truncate(self, n: int) -> None:
        """Keep the first ``n`` samples."""
        self._n = min(self._n, max(int(n), 0))

    def clear(self) -> None:
        """Drop every sample (the buffer is kept for the next ones)."""
        self._n = 0

    def reset(self, samples: np.ndarray) -> None:
        """Replace the content by ``samples`` (n, *shape); n given by the leading axis (a shape with a
        zero extent, e.g. no receivers on this rank, cannot infer it)."""
        samples = np.asarray(samples, dtype=float)
        lead = samples.shape[0] if samples.ndim == len(self.shape) + 1 else -1
        samples = samples.reshape((lead,) + self.shape)
        self._n = 0
        if len(samples) > len(self._data):
            self._data = np.zeros((len(samples),) + self.shape)
        self._data[: len(samples)] = samples
        self._n = len(samples)


class ReceiverRecord:
    """Per-step receiver samples (t, u (nr, 2), v (nr, 2)) kept in :class:`History` buffers."""

    def __init__(self, n_receivers: int):
        self.t = History(())
        self.u = History((n_receivers, 2))
        self.v = History((n_receivers, 2))

    def __len__(self) -> int:
        return len(self.t)

    def append(self, t: float, u: np.ndarray, v: np.ndarray) -> None:
        self.t.append(t)
        self.u.append(u)
        self.v.append(v)

    def truncate(self, n: int) -> None:
        for h in (self.t, self.u, self.v):
            h.truncate(n)

    def clear(self) -> None:
        for h in (self.t, self.u, self.v):
            h.clear()

    def times(self) -> np.ndarray:
        return self.t.array().copy()

    def fields(self) -> tuple[np.ndarray, np.ndarray]:
        """u, v as (nr, nt, 2) arrays (copies)."""
        return (np.ascontiguousarray(self.u.array().transpose(1, 0, 2)),
                np.ascontiguousarray(self.v.array().transpose(1, 0, 2)))

    def reset(self, t: np.ndarray, u: np.ndarray, v: np.ndarray) -> None:
        """Replace the content: t (nt,), u and v (nr, nt, 2)."""
        self.t.reset(t)
        self.u.reset(np.asarray(u).transpose(1, 0, 2))
        self.v.reset(np.asarray(v).transpose(1, 0, 2))
