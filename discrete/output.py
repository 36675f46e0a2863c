"""Output: ``.npz`` time series, point-cloud VTK (``.vtu`` + ``.pvd`` for ParaView), binary
HDF5 + XDMF series (:class:`XDMFSeries`, docs/OUTPUT.md), PNG snapshots."""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np


def automaton_fields(sim) -> dict:
    """Fields per automaton: displacement, velocity, rotation, stress, intensity, damage,
    plastic strain, and per-automaton counts of linked / broken pairs."""
    a, p = sim.aut, sim.pairs
    sim.automaton_stress()
    n = len(a)
    linked = np.bincount(p.pi[p.linked == 1], minlength=n) + np.bincount(p.pj[p.linked == 1], minlength=n)
    brk = (p.linked == 0) & (p.ever_linked == 1)
    broken = np.bincount(p.pi[brk], minlength=n) + np.bincount(p.pj[brk], minlength=n)
    return {"displacement": sim.displacement(), "velocity": a.v.copy(), "rotation": a.rot.copy(),
            "stress": a.stress.copy(), "stress_intensity": a.stress_intensity.copy(),
            "mean_stress": a.mean_stress.copy(), "damage": a.damage.copy(),
            "plastic_strain": a.plastic_strain.copy(), "linked_pairs": linked.astype(np.int32),
            "broken_pairs": broken.astype(np.int32), "material": a.material.copy()}


class TimeSeries:
    """Collects frames (time, positions, fields) and writes them to one ``.npz`` file."""

    def __init__(self):
        self.frames: list[dict] = []

    def record(self, sim):
        frame = {"time": sim.time, "step": sim.step_count, "x": sim.aut.x.copy()}
        frame.update(automaton_fields(sim))
        frame.update({f"pairs_{k}": v for k, v in sim.pair_counts().items()})
        self.frames.append(frame)

    def save(self, path):
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        keys = self.frames[0].keys()
        np.savez_compressed(path, **{k: np.stack([np.asarray(f[k]) for f in self.frames]) for k in keys})
        return path


def write_vtu(path, x: np.ndarray, fields: dict, sizes: np.ndarray | None = None):
    """Point cloud (VTK XML UnstructuredGrid, ascii) with one vertex cell per automaton."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    n = len(x)
    pts = np.column_stack([x, np.zeros(n)])
    lines = ['<?xml version="1.0"?>',
             '<VTKFile type="UnstructuredGrid" version="0.1" byte_order="LittleEndian">',
             "<UnstructuredGrid>", f'<Piece NumberOfPoints="{n}" NumberOfCells="{n}">', "<PointData>"]
    data = dict(fields)
    if sizes is not None:
        data["diameter"] = sizes
    for name, val in data.items():
        val = np.asarray(val)
        if val.ndim == 2 and val.shape[1] == 2:
            val = np.column_stack([val, np.zeros(n)])
        ncomp = 1 if val.ndim == 1 else val.shape[1]
        typ = "Int32" if np.issubdtype(val.dtype, np.integer) else "Float64"
        body = " ".join(str(int(v)) for v in val.ravel()) if typ == "Int32" else \
            " ".join(f"{v:.9g}" for v in val.ravel())
        lines.append(f'<DataArray type="{typ}" Name="{name}" NumberOfComponents="{ncomp}" '
                     f'format="ascii">{body}</DataArray>')
    lines += ["</PointData>", "<Points>",
              '<DataArray type="Float64" NumberOfComponents="3" format="ascii">'
              + " ".join(f"{v:.12g}" for v in pts.ravel()) + "</DataArray>", "</Points>", "<Cells>",
              '<DataArray type="Int32" Name="connectivity" format="ascii">'
              + " ".join(map(str, range(n))) + "</DataArray>",
              '<DataArray type="Int32" Name="offsets" format="ascii">'
              + " ".join(map(str, range(1, n + 1))) + "</DataArray>",
              '<DataArray type="UInt8" Name="types" format="ascii">' + " ".join(["1"] * n) + "</DataArray>",
              "</Cells>", "</Piece>", "</UnstructuredGrid>", "</VTKFile>"]
    path.write_text("\n".join(lines) + "\n")
    return path


def write_pvd(path, entries: list[tuple[float, str]]):
    """ParaView collection of (time, vtu file name) entries."""
    path = Path(path)
    rows = "\n".join(f'<DataSet timestep="{t:.9g}" part="0" file="{f}"/>' for t, f in entries)
    path.write_text('<?xml version="1.0"?>\n<VTKFile type="Collection" version="0.1">\n<Collection>\n'
                    f"{rows}\n</Collection>\n</VTKFile>\n")
    return path


class VTKSeries:
    """Writes ``name_00000.vtu`` files and the ``name.pvd`` collection into a directory."""

    def __init__(self, directory, name="mca"):
        self.dir = Path(directory)
        self.name = name
        self.entries: list[tuple[float, str]] = []

    def write(self, sim):
        fname = f"{self.name}_{len(self.entries):05d}.vtu"
        fields = automaton_fields(sim)
        write_vtu(self.dir / fname, sim.aut.x, fields, sim.aut.size)
        self.entries.append((sim.time, fname))
        write_pvd(self.dir / f"{self.name}.pvd", self.entries)


STATE_INTACT, STATE_DAMAGED, STATE_FREE = 0, 1, 2


def automaton_state(sim) -> np.ndarray:
    """Per-automaton bond state (int32): 0 intact (no broken pair), 1 damaged (some pair broken,
    still linked to a neighbour), 2 free (no linked pair: detached, debris or contact-only)."""
    a, p = sim.aut, sim.pairs
    n = len(a)
    lk = p.linked == 1
    linked = np.bincount(p.pi[lk], minlength=n) + np.bincount(p.pj[lk], minlength=n)
    brk = (p.linked == 0) & (p.ever_linked == 1)
    broken = np.bincount(p.pi[brk], minlength=n) + np.bincount(p.pj[brk], minlength=n)
    state = np.where(broken > 0, STATE_DAMAGED, STATE_INTACT).astype(np.int32)
    state[linked == 0] = STATE_FREE
    return state


def xdmf_fields(sim) -> dict:
    """The fields :class:`XDMFSeries` writes per automaton: ``automaton_fields`` with the stress
    split into ``stress_xx``, ``stress_yy``, ``stress_xy`` (Pa), plus ``body``, ``state``
    (:func:`automaton_state`) and ``radius`` = d / 2 (m)."""
    f = automaton_fields(sim)
    s = f.pop("stress")
    f.update({"stress_xx": s[:, 0].copy(), "stress_yy": s[:, 1].copy(), "stress_xy": s[:, 2].copy(),
              "body": np.asarray(sim.aut.body, np.int32), "state": automaton_state(sim),
              "radius": 0.5 * sim.aut.size})
    return f


_XDMF_TYPES = {"f": ("Float", 8), "i": ("Int", 4), "u": ("UInt", 4)}


def _hdf_item(h5name: str, dset: str, shape: tuple, kind: str, precision: int) -> str:
    dims = " ".join(str(int(s)) for s in shape)
    return (f'<DataItem Dimensions="{dims}" NumberType="{kind}" Precision="{precision}" Format="HDF">'
            f"{h5name}:{dset}</DataItem>")


class XDMFSeries:
    """Automata frames as binary HDF5 (``name.h5``) + one XDMF 3 file (``name.xdmf``) for ParaView.

    Every :meth:`write` appends a group ``/step_<k>`` (``position`` (n, 2) and one dataset per
    field), flushes and closes the ``.h5`` file, then appends the frame's Uniform grid to the
    ``.xdmf`` text: the file ends with the fixed closing tags :attr:`TAIL`, the new grid is
    written over them and the tags after it, so a frame costs O(1) in the number of frames (the
    same bytes for every frame of the same automata count and fields). The text is a Temporal
    collection of Uniform grids, Polyvertex topology (``/topology/<n>``, written once per automaton
    count), XY geometry, node-centred attributes. Both files are valid after each frame, so the
    series can be opened while the run goes on; nothing is held in memory but the frame count and
    the last time. 2-component vectors are padded to 3 as ParaView's glyphs expect; the point
    positions are also an attribute ``position`` (meshio's ``TimeSeriesReader`` takes the points
    of the first grid only). ``fields(sim) -> dict`` chooses the fields (default
    :func:`xdmf_fields`); float arrays are stored as float64 unless ``single=True`` (float32),
    optionally compressed (``compression="gzip"``)."""

    TAIL = b"</Grid>\n</Domain>\n</Xdmf>\n"

    def __init__(self, directory, name: str = "mca", fields=None, single: bool = False,
                 compression: str | None = None):
        if not name or "/" in name:
            raise ValueError(f"XDMFSeries: name must be a non-empty file stem without '/', got {name!r}")
        self.dir = Path(directory)
        self.name = name
        self.h5_path = self.dir / f"{name}.h5"
        self.xdmf_path = self.dir / f"{name}.xdmf"
        self.fields = fields or xdmf_fields
        self.single = bool(single)
        self.compression = compression
        self.n_frames = 0
        self.last_time: float | None = None
        self._topologies: set[int] = set()
        self.dir.mkdir(parents=True, exist_ok=True)
        import h5py

        with h5py.File(self.h5_path, "w"):
            pass
        head = ('<?xml version="1.0"?>\n<Xdmf Version="3.0" xmlns:xi="http://www.w3.org/2001/XInclude">\n'
                f'<Domain>\n<Grid Name="{name}" GridType="Collection" CollectionType="Temporal">\n')
        tmp = self.xdmf_path.with_name(self.xdmf_path.name + ".tmp")
        tmp.write_bytes(head.encode() + self.TAIL)
        os.replace(tmp, self.xdmf_path)

    def write(self, sim) -> int:
        """Append the current frame of Simulation ``sim``; returns its index."""
        return self.write_frame(sim.time, sim.aut.x, self.fields(sim))

    def write_frame(self, time: float, x: np.ndarray, fields: dict) -> int:
        """Append one frame: positions ``x`` (n, 2) and per-automaton ``fields`` (n,) or (n, c)."""
        import h5py

        x = np.asarray(x, dtype=np.float64)
        if x.ndim != 2 or x.shape[1] != 2:
            raise ValueError(f"XDMFSeries.write_frame: positions must have shape (n, 2), got {x.shape}")
        n = len(x)
        k = self.n_frames
        step = f"step_{k:05d}"
        arrays = {}
        for fname, val in fields.items():
            val = np.asarray(val)
            if val.shape[:1] != (n,) or val.ndim > 2:
                raise ValueError(f"XDMFSeries.write_frame: field {fname!r} has shape {val.shape}, "
                                 f"expected ({n},) or ({n}, c) for {n} automata")
            if val.ndim == 2 and val.shape[1] == 2:
                val = np.column_stack([val, np.zeros(n, val.dtype)])
            if val.dtype.kind == "b":
                val = val.astype(np.int8)
            if val.dtype.kind == "f":
                val = val.astype(np.float32 if self.single else np.float64, copy=False)
            elif val.dtype.kind in "iu" and val.dtype.itemsize > 4:
                val = val.astype(np.int32)
            if val.dtype.kind not in _XDMF_TYPES:
                raise ValueError(f"XDMFSeries.write_frame: field {fname!r} has dtype {val.dtype}; "
                                 "numbers only (float, int, bool)")
            arrays[fname] = val
        opts = {"compression": self.compression} if self.compression else {}
        with h5py.File(self.h5_path, "a") as h5:
            if n not in self._topologies:
                h5.create_dataset(f"topology/{n}", data=np.arange(n, dtype=np.int32).reshape(n, 1), **opts)
                self._topologies.add(n)
            g = h5.create_group(step)
            g.create_dataset("position", data=x.astype(np.float32) if self.single else x, **opts)
            for fname, val in arrays.items():
                g.create_dataset(fname, data=val, **opts)
            h5.flush()
        items = [(f, v.shape, _XDMF_TYPES[v.dtype.kind][0], v.dtype.itemsize) for f, v in arrays.items()]
        self._append_grid(self._grid_text(float(time), step, n, items))
        self.n_frames += 1
        self.last_time = float(time)
        return k

    def _grid_text(self, time: float, step: str, n: int, items) -> bytes:
        h5name = self.h5_path.name
        fprec = 4 if self.single else 8
        rows = [f'<Grid Name="{step}" GridType="Uniform">', f'<Time Value="{time:.17e}"/>',
                f'<Topology TopologyType="Polyvertex" NumberOfElements="{n}" NodesPerElement="1">',
                _hdf_item(h5name, f"/topology/{n}", (n, 1), "Int", 4), "</Topology>",
                '<Geometry GeometryType="XY">', _hdf_item(h5name, f"/{step}/position", (n, 2), "Float", fprec),
                "</Geometry>",
                '<Attribute Name="position" AttributeType="Matrix" Center="Node">',
                _hdf_item(h5name, f"/{step}/position", (n, 2), "Float", fprec), "</Attribute>"]
        for fname, shape, kind, prec in items:
            atype = "Scalar" if len(shape) == 1 else ("Vector" if shape[1] == 3 else "Matrix")
            rows += [f'<Attribute Name="{fname}" AttributeType="{atype}" Center="Node">',
                     _hdf_item(h5name, f"/{step}/{fname}", shape, kind, prec), "</Attribute>"]
        rows.append("</Grid>\n")
        return "\n".join(rows).encode()

    def _append_grid(self, grid: bytes) -> None:
        """Write ``grid`` over the closing tags at the end of the XDMF file, then the tags again."""
        tail = self.TAIL
        with open(self.xdmf_path, "r+b") as f:
            f.seek(-len(tail), os.SEEK_END)
            if f.read(len(tail)) != tail:
                raise ValueError(f"XDMFSeries: {self.xdmf_path} does not end with the closing tags "
                                 f"{tail!r} (changed by someone else?); cannot append frame {self.n_frames}")
            f.seek(-len(tail), os.SEEK_END)
            f.write(grid + tail)
            f.flush()


def snapshot_png(path, sim, field: str = "stress_intensity", title: str | None = None, dpi=120):
    """Scatter plot of the automata coloured by a field, discs to scale."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.collections import EllipseCollection

    fields = automaton_fields(sim)
    val = np.asarray(fields[field])
    if val.ndim == 2:
        val = np.hypot(val[:, 0], val[:, 1])
    x = sim.aut.x
    fig, ax = plt.subplots(figsize=(7, 5))
    d = sim.aut.size
    coll = EllipseCollection(d, d, np.zeros_like(d), offsets=x, units="x", offset_transform=ax.transData,
                             array=val, cmap="viridis")
    ax.add_collection(coll)
    ax.set_xlim(x[:, 0].min() - d.max(), x[:, 0].max() + d.max())
    ax.set_ylim(x[:, 1].min() - d.max(), x[:, 1].max() + d.max())
    ax.set_aspect("equal")
    fig.colorbar(coll, ax=ax, label=field)
    ax.set_title(title or f"t = {sim.time:.4g} s")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
    return path


def save_plot(out, fname: str, draw) -> None:
    """``draw(ax)`` on a new figure saved as ``out/fname`` (PNG); nothing when ``out`` is None."""
    if out is None:
        return
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    fig, ax = plt.subplots(figsize=(7, 4.5))
    draw(ax)
    fig.tight_layout()
    fig.savefig(out / fname, dpi=110)
    plt.close(fig)
