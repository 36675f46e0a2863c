"""Outputs per contact interface (THEORY.md C7): time series and per-contact snapshots.

An interface is a pair of bodies (a, b) or a body and a rigid surface. With the unit normal
``e_n`` pointing from a (or the surface) into b and ``e_t = (e_n,y, -e_n,x)``, F the sum of
the inter-body pair forces on b (pair stresses times contact width, or the rigid contact
forces on the automata):

    N = F . e_n (compression positive),  F_t = F . e_t,  mu = |F_t| / N,
    A_r = sum of the contact widths S of the contacts in compression,

contact spots = connected clusters of contacting automata (joined by contacting inter-body
pairs and by the bonds between contacting automata of one body), slipping fraction = share of
the contacts in slip, mean slip velocity = mean |v_t| over the slipping contacts. The monitor
reads the model through ``sim.output_view()`` and a surface's ``contacts()`` (on a
``DistributedSimulation``: the arrays of all ranks gathered in the serial layout, collective).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from .bodies import check_body
from .rigid import LINE, RigidSurface
from .series import RecordedSeries, SeriesWriter, as_writer
from .state import connected_components

SERIES = ("time", "N", "F_t", "mu", "drive_reaction", "A_r", "spots", "contacts", "slip_fraction",
          "slip_velocity")
AUT_FIELDS = ("x", "v", "omg", "size", "body")
PAIR_FIELDS = ("S", "sig", "tau", "nx", "ny", "h", "hp", "linked", "slip", "wrap", "qi", "qj")


def _spots(n, contact_pi, contact_pj, bond_pi, bond_pj, touching) -> int:
    if not np.any(touching):
        return 0
    pi = np.concatenate([contact_pi, bond_pi])
    pj = np.concatenate([contact_pj, bond_pj])
    labels = connected_components(n, pi, pj)
    return int(len(np.unique(labels[touching])))


class InterfaceMonitor:
    """Records the interface between body ``a`` and ``b`` (a body id, or a RigidSurface).

    ``normal``: e_n from a into b (default (0, 1)); for a rigid surface from the surface into the
    body (default: the normal of a line, else (0, 1)). ``drive``: a drive (``discrete.drives``) or rigid surface whose
    reaction is recorded alongside (the component along e_t). ``record()`` appends one row;
    ``save_npz`` / ``save_csv`` write the series, ``snapshot()`` the per-contact profiles.
    ``writer``: a ``discrete.series.SeriesWriter`` of the columns ``SERIES`` or a CSV path: every
    recorded row is streamed to it as well (``close()`` closes it and writes its ``.npz``).
    """

    def __init__(self, sim, a, b, normal=None, drive=None, name: str | None = None, writer=None):
        self.sim = sim
        if isinstance(a, RigidSurface):
            a, b = b, a
        self.a = check_body(sim, a, "InterfaceMonitor")
        self.surface = b if isinstance(b, RigidSurface) else None
        if self.surface is None:
            self.b = check_body(sim, b, "InterfaceMonitor")
            if self.b == self.a:
                raise ValueError(f"InterfaceMonitor: an interface joins two different bodies, got ({a}, {b})")
        elif self.surface not in sim.interactions:
            raise ValueError(f"InterfaceMonitor: rigid surface {self.surface.name!r} is not part of this simulation")
        if normal is None:
            line = self.surface is not None and self.surface.kind == LINE
            normal = self.surface.geom[2:4] if line else (0.0, 1.0)
        e = np.asarray(normal, dtype=np.float64)
        if not (e.shape == (2,) and np.all(np.isfinite(e)) and np.hypot(*e) > 0.0):
            raise ValueError(f"InterfaceMonitor: normal {normal!r} must be a non-zero vector (x, y)")
        self.e_n = e / np.hypot(*e)
        self.e_t = np.array([self.e_n[1], -self.e_n[0]])
        self.drive = drive
        self.name = name or (f"body{self.a}-{self.surface.name}" if self.surface is not None
                             else f"body{self.a}-body{self.b}")
        self.writer = as_writer(writer, SERIES, "InterfaceMonitor")
        self.rows = RecordedSeries(SERIES, self.writer)

    def _drive_reaction(self) -> float:
        d = self.drive
        if d is None:
            return float("nan")
        r = d.reaction if not isinstance(d, RigidSurface) else d.drive_force
        if np.ndim(r) == 0:
            return float(r)
        return float(np.asarray(r) @ self.e_t)

    def _view(self):
        return self.sim.output_view(AUT_FIELDS, PAIR_FIELDS)

    def _pair_contacts(self, sim):
        p, body = sim.pairs, sim.aut.body
        bi, bj = body[p.pi], body[p.pj]
        sel = ((bi == self.a) & (bj == self.b)) | ((bi == self.b) & (bj == self.a))
        k = np.flatnonzero(sel & ((p.h < p.hp) | (p.linked == 1)))
        sign = np.where(body[p.pi[k]] == self.b, 1.0, -1.0)
        return k, sign

    def current(self) -> dict:
        """The interface quantities now (one row of the series as a dict)."""
        sim = self._view()
        a = sim.aut
        n = len(a)
        if self.surface is None:
            p = sim.pairs
            k, sign = self._pair_contacts(sim)
            fx = sign * p.S[k] * (p.sig[k] * p.nx[k] - p.tau[k] * p.ny[k])
            fy = sign * p.S[k] * (p.sig[k] * p.ny[k] + p.tau[k] * p.nx[k])
            width = p.S[k]
            slipping = p.slip[k] == 1
            dvx = a.v[p.pj[k], 0] - a.v[p.pi[k], 0] - p.wrap[k] * sim.period_rate
            dvy = a.v[p.pj[k], 1] - a.v[p.pi[k], 1]
            vt = (-dvx * p.ny[k] + dvy * p.nx[k] - (a.omg[p.pi[k]] * p.qi[k] + a.omg[p.pj[k]] * p.qj[k]))
            touching = np.zeros(n, bool)
            touching[p.pi[k]] = True
            touching[p.pj[k]] = True
            lk = (p.linked == 1) & touching[p.pi] & touching[p.pj]
            spots = _spots(n, p.pi[k], p.pj[k], p.pi[lk], p.pj[lk], touching)
        else:
            s = self.surface.contacts()
            c = np.flatnonzero(s["gap"] < 0.0)
            idx = s["cand"][c]
            nrm = s["normal"][c]
            fx = s["fn"][c] * nrm[:, 0] - s["ft"][c] * nrm[:, 1]
            fy = s["fn"][c] * nrm[:, 1] + s["ft"][c] * nrm[:, 0]
            width = a.size[idx]
            slipping = s["slip"][c] == 1
            vt = s["vt"][c]
            touching = np.zeros(n, bool)
            touching[idx] = True
            p = sim.pairs
            lk = (p.linked == 1) & touching[p.pi] & touching[p.pj]
            spots = _spots(n, np.zeros(0, np.int32), np.zeros(0, np.int32), p.pi[lk], p.pj[lk], touching)
        F = np.array([fx.sum(), fy.sum()]) if len(fx) else np.zeros(2)
        N = float(F @ self.e_n)
        Ft = float(F @ self.e_t)
        m = len(width)
        return {"time": sim.time, "N": N, "F_t": Ft, "mu": abs(Ft) / N if N > 0 else float("nan"),
                "drive_reaction": self._drive_reaction(), "A_r": float(width.sum()), "spots": spots,
                "contacts": m, "slip_fraction": float(slipping.mean()) if m else 0.0,
                "slip_velocity": float(np.abs(vt[slipping]).mean()) if np.any(slipping) else 0.0}

    def record(self) -> dict:
        row = self.current()
        self.rows.append(tuple(row[k] for k in SERIES))
        return row

    def close(self) -> None:
        """Close the streaming writer, if any (flush, ``.npz``)."""
        if self.writer is not None:
            self.writer.close()

    def series(self) -> dict:
        return self.rows.series()

    def save_npz(self, path) -> Path:
        return self.rows.save_npz(path)

    def save_csv(self, path) -> Path:
        return self.rows.save_csv(path)

    def snapshot(self) -> dict:
        """Per contact: contact point x (m), normal stress sigma_n (Pa, compression positive),
        tangential stress tau (Pa, along e_t on b), stick (0) / slip (1), automata ends."""
        sim = self._view()
        a = sim.aut
        if self.surface is None:
            p = sim.pairs
            k, sign = self._pair_contacts(sim)
            ex, ey = p.nx[k], p.ny[k]
            point = a.x[p.pi[k]] + p.qi[k][:, None] * np.column_stack([ex, ey])
            tx = sign * (p.sig[k] * ex - p.tau[k] * ey)
            ty = sign * (p.sig[k] * ey + p.tau[k] * ex)
            ends = np.column_stack([p.pi[k], p.pj[k]])
            slip = p.slip[k].astype(np.int8)
        else:
            s = self.surface.contacts()
            c = np.flatnonzero(s["gap"] < 0.0)
            idx = s["cand"][c]
            nrm = s["normal"][c]
            point = a.x[idx] - 0.5 * a.size[idx][:, None] * nrm
            w = a.size[idx]
            tx = (s["fn"][c] * nrm[:, 0] - s["ft"][c] * nrm[:, 1]) / w
            ty = (s["fn"][c] * nrm[:, 1] + s["ft"][c] * nrm[:, 0]) / w
            ends = np.column_stack([idx, np.full(len(idx), -1)])
            slip = s["slip"][c].astype(np.int8)
        traction = np.column_stack([tx, ty]) if len(tx) else np.zeros((0, 2))
        return {"time": sim.time, "x": point, "sigma_n": traction @ self.e_n, "tau": traction @ self.e_t,
                "slip": slip, "automata": ends}

    def save_snapshot(self, path) -> Path:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        np.savez(path, **self.snapshot())
        return path
