"""Wear particles, worn mass, Archard coefficient, third-body layer and surface profiles (THEORY.md C13).

The bulk of a body is the set of automata connected by linked pairs (bonds, and welds between
bodies) to its anchor set (automata coupled to FE, fixed or driven, a named group); a debris
particle is a connected component of linked automata that holds no anchor of any bulk:

    V_worn = sum of the cell areas of the debris automata (m^2 per m of thickness),
    K = V_worn H / (N s)  (Archard; for a varying N: K = H dV / d(int N ds)),
    layer thickness t_3 = V_worn / L (L the interface length, the period of a periodic model),
    layer extent = max(y + d/2) - min(y - d/2) over the debris automata.

The interface runs along x; profiles are heights along y. Every output reads the model through
``sim.output_view()``: the serial engine itself, or the automata and canonical pairs of all ranks
of a ``DistributedSimulation`` gathered in the serial layout (collective, an output gather), so
the outputs are those of the serial engine for any rank count.
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from .integrate import COUPLED, FIXED, VELOCITY
from .periodic import minimum_image
from .series import RecordedSeries, SeriesWriter, as_writer

FLAGS = {"fixed": (FIXED,), "velocity": (VELOCITY,), "coupled": (COUPLED,),
         "constrained": (FIXED, VELOCITY, COUPLED)}
BASE_SERIES = ("time", "sliding_distance", "normal_force", "particles", "debris_automata", "worn_mass",
               "worn_volume", "layer_thickness", "layer_extent", "largest_particle_mass")


def anchors(sim, body: int | None = None, flag: str = "constrained") -> np.ndarray:
    """Indices of the automata of ``body`` (all bodies if None) whose boundary flag is ``flag``:
    ``fixed``, ``velocity`` (prescribed velocity), ``coupled`` (driven by FE) or ``constrained``
    (any of the three)."""
    if flag not in FLAGS:
        raise ValueError(f"anchors: flag {flag!r} is not one of {sorted(FLAGS)}")
    sim = sim.output_view()
    sel = np.isin(sim.aut.flag, FLAGS[flag])
    if body is not None:
        if int(body) not in set(np.unique(sim.aut.body).tolist()):
            raise ValueError(f"anchors: body {body!r} does not exist; the bodies are "
                             f"{sorted(np.unique(sim.aut.body).tolist())}")
        sel &= sim.aut.body == int(body)
    idx = np.flatnonzero(sel)
    if len(idx) == 0:
        raise ValueError(f"anchors: no {flag} automata" + (f" in body {body}" if body is not None else ""))
    return idx


def linked_components(sim) -> tuple[int, np.ndarray]:
    """Number and labels (n,) of the connected components of the automata over the linked pairs
    (scipy.sparse.csgraph); ``sim``: an engine's ``output_view()``."""
    n = len(sim.aut)
    p = sim.pairs
    lk = p.linked == 1
    g = coo_matrix((np.ones(int(lk.sum()), np.int8), (p.pi[lk], p.pj[lk])), shape=(n, n))
    return connected_components(g, directed=False)


def archard_coefficient(sliding_distance, worn_volume, normal_force, hardness: float) -> dict:
    """Archard coefficient of a wear series (THEORY.md C13).

    sliding_distance s (m, non-decreasing), worn_volume V (m^2 per m of thickness), normal_force N
    (N/m, > 0; a scalar or one per row), hardness H (Pa). With the load-distance integral
    ``W(s) = int_{s_0}^{s} N ds`` (trapezoidal; ``N s`` for a constant N):
    ``K`` = H (V_end - V_0) / W_end, ``K_series`` = H (V - V_0) / W (NaN at W = 0), ``K_slope`` =
    H x the least-squares slope of V against W with an intercept (the steady wear rate after
    running-in) and ``K_slope_stderr`` its standard error (NaN with fewer than 3 rows)."""
    s = np.asarray(sliding_distance, dtype=np.float64).ravel()
    v = np.asarray(worn_volume, dtype=np.float64).ravel()
    nf = np.broadcast_to(np.asarray(normal_force, dtype=np.float64), s.shape).astype(np.float64)
    if len(v) != len(s):
        raise ValueError(f"archard_coefficient: {len(s)} sliding distances but {len(v)} worn volumes")
    if len(s) < 2:
        raise ValueError("archard_coefficient: need at least 2 rows")
    if not (math.isfinite(hardness) and hardness > 0.0):
        raise ValueError(f"archard_coefficient: hardness {hardness!r} must be > 0 (Pa)")
    if not (np.all(np.isfinite(s)) and np.all(np.isfinite(v)) and np.all(np.isfinite(nf))):
        raise ValueError("archard_coefficient: non-finite sliding distance, worn volume or normal force")
    if np.any(np.diff(s) < 0.0):
        raise ValueError("archard_coefficient: the sliding distance must be non-decreasing")
    if np.any(nf <= 0.0):
        raise ValueError("archard_coefficient: the normal force must be > 0 (N/m, compression)")
    w = np.concatenate([[0.0], np.cumsum(0.5 * (nf[1:] + nf[:-1]) * np.diff(s))])
    if w[-1] <= 0.0:
        raise ValueError("archard_coefficient: zero sliding distance")
    dv = v - v[0]
    with np.errstate(invalid="ignore", divide="ignore"):
        series = np.where(w > 0.0, hardness * dv / w, np.nan)
    slope, err = math.nan, math.nan
    if len(s) >= 2 and np.ptp(w) > 0.0:
        wc = w - w.mean()
        slope = float(np.sum(wc * (v - v.mean())) / np.sum(wc * wc))
        if len(s) >= 3:
            res = v - v.mean() - slope * wc
            err = float(math.sqrt(np.sum(res * res) / (len(s) - 2) / np.sum(wc * wc)))
    return {"K": float(hardness * dv[-1] / w[-1]), "K_series": series, "K_slope": hardness * slope,
            "K_slope_stderr": hardness * err, "load_distance": w}


class WearMonitor:
    """Debris and wear of a model whose bodies are held by anchor sets (THEORY.md C13).

    bulks: ``{name: anchors}`` or a sequence of anchors (names "0", "1", ...); anchors are a named
    group (``discrete.bodies.define_group``), an index array or a boolean mask (n,), fixed at
    construction (e.g. ``anchors(sim, body=0, flag="coupled")``). hardness: H (Pa) for
    ``archard``. interface_length: L of the layer thickness (m; default the x period, else the x
    extent of the packing plus one automaton size). min_automata: smallest debris particle counted.
    ``record(s, N)`` appends a row: time, sliding_distance (m) and normal_force (N/m) as given,
    particles, debris_automata, worn_mass (kg/m), worn_volume V (m^2/m), layer_thickness V/L (m),
    layer_extent (m), largest_particle_mass (kg/m), ``bulk_mass:<name>`` (kg/m, the components
    holding the bulk's anchors; a component welded to two bulks counts in both) and
    ``debris_mass:body<b>`` (kg/m, debris automata of body b). ``series``/``save_npz``/``save_csv``
    as ``InterfaceMonitor``; ``debris()`` and ``profile()`` the snapshots, kept with
    ``record(..., snapshot=True)`` (``save_snapshots``). ``writer``: a ``discrete.series.SeriesWriter``
    of ``columns`` or a CSV path: every recorded row is streamed to it as well (``close()``).
    """

    def __init__(self, sim, bulks, *, hardness: float | None = None, interface_length: float | None = None,
                 min_automata: int = 1, name: str = "wear", writer=None):
        self.sim = sim
        view = sim.output_view()
        n = len(view.aut)
        items = list(bulks.items()) if isinstance(bulks, dict) else [(str(k), b) for k, b in enumerate(bulks)]
        if not items:
            raise ValueError("WearMonitor: give at least one bulk anchor set")
        self.anchors: dict[str, np.ndarray] = {}
        for key, spec in items:
            key = str(key)
            if isinstance(spec, str):
                if spec not in sim.groups:
                    raise ValueError(f"WearMonitor: bulk {key!r}: group {spec!r} does not exist; the groups "
                                     f"are {sorted(sim.groups)}")
                idx = np.asarray(sim.groups[spec], dtype=np.int64)
            else:
                idx = np.asarray(spec)
                if idx.dtype == bool:
                    if idx.shape != (n,):
                        raise ValueError(f"WearMonitor: bulk {key!r}: mask of shape {idx.shape}, "
                                         f"expected ({n},)")
                    idx = np.flatnonzero(idx)
                idx = idx.astype(np.int64).ravel()
            if len(idx) == 0:
                raise ValueError(f"WearMonitor: bulk {key!r}: the anchor set is empty")
            if idx.min() < 0 or idx.max() >= n:
                raise ValueError(f"WearMonitor: bulk {key!r}: anchor index out of range 0..{n - 1}")
            self.anchors[key] = np.unique(idx)
        if hardness is not None and not (math.isfinite(hardness) and hardness > 0.0):
            raise ValueError(f"WearMonitor: hardness {hardness!r} must be > 0 (Pa)")
        if int(min_automata) < 1:
            raise ValueError(f"WearMonitor: min_automata {min_automata!r} must be >= 1")
        if interface_length is None and sim.period_x <= 0.0:
            interface_length = float(np.ptp(sim.packing.centres[:, 0]) + view.aut.size.mean())
        elif interface_length is not None and not (math.isfinite(interface_length) and interface_length > 0.0):
            raise ValueError(f"WearMonitor: interface_length {interface_length!r} must be > 0 (m)")
        self.interface_length = interface_length
        self.hardness = hardness
        self.min_automata = int(min_automata)
        self.name = name
        self.bodies = sorted(int(b) for b in np.unique(view.aut.body))
        self.x_origin = float(sim.packing.centres[:, 0].min())
        self.columns = (BASE_SERIES + tuple(f"bulk_mass:{k}" for k in self.anchors)
                        + tuple(f"debris_mass:body{b}" for b in self.bodies))
        self.snapshots: list[dict] = []
        self.writer = as_writer(writer, self.columns, "WearMonitor")
        self.rows = RecordedSeries(self.columns, self.writer)
        self.initial_bulk_mass = {k: float(m) for k, m in zip(self.anchors, self._classify(view)[2])}

    # ---------------------------------------------------------------- classification
    def _classify(self, view):
        """Component labels, bulk membership (nb, n), bulk masses, debris mask of ``view``."""
        a = view.aut
        ncomp, labels = linked_components(view)
        member = np.zeros((len(self.anchors), ncomp), bool)
        for r, idx in enumerate(self.anchors.values()):
            member[r, labels[idx]] = True
        in_bulk = member[:, labels]
        comp_mass = np.bincount(labels, weights=a.mass, minlength=ncomp)
        bulk_mass = member @ comp_mass
        free = ~member.any(axis=0)
        count = np.bincount(labels, minlength=ncomp)
        free &= count >= self.min_automata
        return labels, in_bulk, bulk_mass, free[labels]

    def length(self) -> float:
        """Interface length L (m) of the layer thickness."""
        return float(self.sim.period_x) if self.interface_length is None else float(self.interface_length)

    def debris(self) -> dict:
        """Debris particles now: ``automata`` (indices), ``particle`` (particle id of each of them),
        per particle ``count``, ``mass`` (kg/m), ``area`` (m^2/m), ``diameter`` = 2 sqrt(area/pi) (m),
        ``centre`` (m, 2; mass centre, minimum image along a periodic x), ``velocity`` (m/s, 2),
        ``automata_by_body`` (particles, bodies) counts of automata of every body."""
        return self._debris(self.sim.output_view())

    def _debris(self, sim) -> dict:
        a = sim.aut
        labels, _, _, deb = self._classify(sim)
        idx = np.flatnonzero(deb)
        uniq, pid = np.unique(labels[idx], return_inverse=True)
        m = len(uniq)
        mass = np.bincount(pid, weights=a.mass[idx], minlength=m)
        area = np.bincount(pid, weights=a.area[idx], minlength=m)
        count = np.bincount(pid, minlength=m)
        ref = a.x[idx[np.unique(pid, return_index=True)[1]]] if m else np.zeros((0, 2))
        dx = a.x[idx] - ref[pid]
        dx[:, 0] = minimum_image(dx[:, 0], sim.period_x)
        centre = np.zeros((m, 2))
        vel = np.zeros((m, 2))
        inv = 1.0 / np.maximum(mass, 1e-300)
        for c in range(2):
            centre[:, c] = ref[:, c] + np.bincount(pid, weights=a.mass[idx] * dx[:, c], minlength=m) * inv
            vel[:, c] = np.bincount(pid, weights=a.mass[idx] * a.v[idx, c], minlength=m) * inv
        body_col = np.searchsorted(self.bodies, a.body[idx])
        by_body = np.zeros((m, len(self.bodies)), np.int64)
        np.add.at(by_body, (pid, body_col), 1)
        return {"time": sim.time, "automata": idx, "particle": pid.astype(np.int64), "count": count,
                "mass": mass, "area": area, "diameter": 2.0 * np.sqrt(area / math.pi), "centre": centre,
                "velocity": vel, "automata_by_body": by_body, "bodies": np.array(self.bodies)}

    def size_distribution(self, bins=None, quantity: str = "diameter") -> dict:
        """Histogram of the debris particles by ``diameter`` (m), ``area`` (m^2), ``mass`` (kg/m) or
        ``count`` (automata): ``edges``, ``number`` and ``mass`` per bin. bins: edges or a number
        (default: one bin per automaton count for ``count``, else 10 logarithmic bins)."""
        if quantity not in ("diameter", "area", "mass", "count"):
            raise ValueError(f"size_distribution: quantity {quantity!r} is not diameter, area, mass or count")
        d = self.debris()
        q = d[quantity].astype(np.float64)
        if bins is None:
            if quantity == "count":
                bins = np.arange(0.5, (q.max() if len(q) else 1.0) + 1.0)
            elif len(q) and q.min() < q.max():
                bins = np.geomspace(q.min(), q.max() * (1.0 + 1e-12), 11)
            else:
                bins = 10
        number, edges = np.histogram(q, bins=bins)
        mass, _ = np.histogram(q, bins=edges, weights=d["mass"])
        return {"edges": edges, "number": number, "mass": mass}

    def profile(self, bulk: str, side: str = "top", spacing: float | None = None) -> dict:
        """Surface profile of a bulk: the top (``side="top"``, max y) or bottom (min y) automaton of
        the bulk in every x bin of width ``spacing`` (default the mean automaton size). Periodic: the
        period is split into round(P / spacing) equal bins starting a quarter bin below the smallest
        packing x, so that both rows of a hexagonal lattice (offset d/2) fall inside the bins, not on
        their edges; else the bins start a quarter bin below the smallest x of the bulk. ``x`` bin
        centres (m, uniform), ``height`` centre y of that automaton (m; the body surface of T12),
        ``automaton`` its index, ``empty`` bins without a bulk automaton, filled by linear
        interpolation (periodic if the model is)."""
        return self._profile(self.sim.output_view(), bulk, side, spacing)

    def _profile(self, sim, bulk: str, side: str, spacing: float | None) -> dict:
        if bulk not in self.anchors:
            raise ValueError(f"profile: bulk {bulk!r} does not exist; the bulks are {list(self.anchors)}")
        if side not in ("top", "bottom"):
            raise ValueError(f"profile: side {side!r} must be 'top' or 'bottom'")
        a = sim.aut
        w = float(a.size.mean()) if spacing is None else float(spacing)
        if not (math.isfinite(w) and w > 0.0):
            raise ValueError(f"profile: spacing {spacing!r} must be > 0 (m)")
        _, in_bulk, _, _ = self._classify(sim)
        idx = np.flatnonzero(in_bulk[list(self.anchors).index(bulk)])
        if len(idx) == 0:
            raise ValueError(f"profile: bulk {bulk!r} holds no automata")
        periodic = sim.period_x > 0.0
        if periodic:
            nbin = max(int(round(sim.period_x / w)), 1)
            w = sim.period_x / nbin
            x0 = self.x_origin - 0.25 * w
            xr = np.mod(a.x[idx, 0] - x0, sim.period_x)
        else:
            x0 = float(a.x[idx, 0].min()) - 0.25 * w
            xr = a.x[idx, 0] - x0
            nbin = int(math.floor(float(xr.max()) / w)) + 1
        b = np.minimum((xr / w).astype(np.int64), nbin - 1)
        y = a.x[idx, 1]
        key = y if side == "top" else -y
        order = np.lexsort((key, b))
        bs = b[order]
        last = np.flatnonzero(np.r_[bs[1:] != bs[:-1], True])
        top = np.full(nbin, -1, np.int64)
        top[bs[last]] = idx[order[last]]
        xc = x0 + (np.arange(nbin) + 0.5) * w
        height = np.full(nbin, np.nan)
        have = top >= 0
        height[have] = a.x[top[have], 1]
        if not np.all(have) and np.any(have):
            period = nbin * w if periodic else None
            height[~have] = np.interp(xc[~have], xc[have], height[have], period=period)
        return {"x": xc, "height": height, "automaton": top, "empty": ~have, "spacing": w}

    # ---------------------------------------------------------------- series
    def current(self, sliding_distance: float, normal_force: float = math.nan) -> dict:
        """One row of the series as a dict (columns in the class doc)."""
        return self._current(self.sim.output_view(), sliding_distance, normal_force)

    def _current(self, sim, sliding_distance: float, normal_force: float) -> dict:
        a = sim.aut
        labels, _, bulk_mass, deb = self._classify(sim)
        idx = np.flatnonzero(deb)
        area = float(a.area[idx].sum())
        mass = float(a.mass[idx].sum())
        parts = np.unique(labels[idx])
        largest = float(np.bincount(labels[idx], weights=a.mass[idx])[parts].max()) if len(idx) else 0.0
        ext = (float(np.max(a.x[idx, 1] + 0.5 * a.size[idx]) - np.min(a.x[idx, 1] - 0.5 * a.size[idx]))
               if len(idx) else 0.0)
        row = {"time": sim.time, "sliding_distance": float(sliding_distance),
               "normal_force": float(normal_force), "particles": len(parts), "debris_automata": len(idx),
               "worn_mass": mass, "worn_volume": area,
               "layer_thickness": area / self.length(), "layer_extent": ext, "largest_particle_mass": largest}
        for k, m in zip(self.anchors, bulk_mass):
            row[f"bulk_mass:{k}"] = float(m)
        by_body = np.bincount(np.searchsorted(self.bodies, a.body[idx]), weights=a.mass[idx],
                              minlength=len(self.bodies))
        for b, m in zip(self.bodies, by_body):
            row[f"debris_mass:body{b}"] = float(m)
        return row

    def record(self, sliding_distance: float, normal_force: float = math.nan, snapshot: bool = False) -> dict:
        """Append a row at sliding distance s (m) under the normal force N (N/m, for ``archard``);
        with ``snapshot`` also keep ``debris()`` and the top and bottom profiles of every bulk."""
        if not math.isfinite(sliding_distance):
            raise ValueError(f"record: sliding distance {sliding_distance!r} must be finite (m)")
        view = self.sim.output_view()
        row = self._current(view, sliding_distance, normal_force)
        self.rows.append(tuple(row[k] for k in self.columns))
        if snapshot:
            snap = {"sliding_distance": float(sliding_distance), "debris": self._debris(view)}
            for k in self.anchors:
                for side in ("top", "bottom"):
                    snap[f"profile:{k}:{side}"] = self._profile(view, k, side, None)
            self.snapshots.append(snap)
        return row

    def series(self) -> dict:
        return self.rows.series()

    def close(self) -> None:
        """Close the streaming writer, if any (flush, ``.npz``)."""
        if self.writer is not None:
            self.writer.close()

    def archard(self, hardness: float | None = None) -> dict:
        """``archard_coefficient`` of the recorded worn volume, sliding distance and normal force."""
        h = self.hardness if hardness is None else hardness
        if h is None:
            raise ValueError("archard: give the hardness H (Pa) here or to WearMonitor")
        s = self.series()
        return archard_coefficient(s["sliding_distance"], s["worn_volume"], s["normal_force"], h)

    def save_npz(self, path) -> Path:
        return self.rows.save_npz(path)

    def save_csv(self, path) -> Path:
        return self.rows.save_csv(path)

    def save_snapshots(self, path) -> Path:
        """The kept snapshots in one npz: keys ``s<k>/debris/<field>`` and
        ``s<k>/profile:<bulk>:<side>/<field>`` for snapshot k, and ``sliding_distance`` (one per
        snapshot)."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        out = {"sliding_distance": np.array([s["sliding_distance"] for s in self.snapshots])}
        for k, snap in enumerate(self.snapshots):
            for part, fields in snap.items():
                if isinstance(fields, dict):
                    for f, val in fields.items():
                        out[f"s{k}/{part}/{f}"] = np.asarray(val)
        np.savez(path, **out)
        return path
