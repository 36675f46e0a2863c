"""Off-screen PyVista pictures of a coupled model: the FE mesh coloured by a nodal field and the
automata as discs of radius d/2 coloured by an automaton field, in one PNG (issues 10 and 12).

Data flow: :func:`fe_scene_part` (collective: the owned cells of every rank gathered on rank 0,
P1 triangles or Q1 quadrilaterals kept as such) + :func:`automaton_values` (rank 0, where the MCA
lives) -> :class:`Scene` (plain arrays) -> :func:`render_scene` (rank 0: PNG).
:func:`render_fields` does all three. Debian's VTK 9 (python3-vtk9) draws through X only (no EGL or
OSMesa build), so without a ``DISPLAY`` :func:`ensure_display` starts a private ``Xvfb`` on a free
display number and stops it when the process exits.

The FE picture is linear (P1) or bilinear (Q1) interpolation of the nodal values over each cell
(VTK triangle / quad), i.e. the FE solution itself; the discs are drawn at the current automaton
centres (docs/DESIGN.md: automata are discs in 2D, of size d), above the FE plane.
"""
from __future__ import annotations

import atexit
import os
import select
import shutil
import subprocess
from dataclasses import dataclass, field as dc_field
from pathlib import Path
from typing import Sequence

import numpy as np

INSTALL_HINT = ("Debian 12/13: apt-get install python3-vtk9 xvfb, then "
                ".ci/pypi.sh .venv/bin/python /usr/bin/python3 pyvista==0.44.2 (./bootstrap.sh does both)")

FE_FIELDS = ("velocity", "velocity_x", "velocity_y", "displacement", "displacement_x", "displacement_y")
AUTOMATON_FIELDS = ("body", "state", "stress_intensity", "velocity", "velocity_x", "velocity_y", "damage")
STATE_LABELS = ("linked", "broken", "free")
"""Labels of :func:`discrete.output.automaton_state` 0 / 1 / 2 (intact, some pair broken, no linked pair)."""
CATEGORY_COLORS = ((31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189),
                   (140, 86, 75), (227, 119, 194), (127, 127, 127))
"""RGB of category k (body k, state k): matplotlib's tab10, drawn unlit so that a PNG pixel has it exactly."""


class RenderUnavailable(RuntimeError):
    """PyVista, VTK or an X display (or Xvfb) is missing; the message says what to install."""


@dataclass
class Scene:
    """What one picture shows, as plain arrays on the rendering rank.

    cells_xy: (n_cells, k, 2) vertex coordinates, k = 3 (triangles) or 4 (ccw quadrilaterals);
    cell_values: (n_cells, k) nodal field at those vertices; fe_label: its name and unit;
    automata_xy: (n, 2) centres; automata_radius: (n,) = d / 2; automata: {name: (n,) values}, one
    panel per entry; categories: {name: labels} for the integer fields (body, state);
    interface_xy: (m, 2) points drawn in black, or None; labels: {name: colour-bar title}.
    """
    cells_xy: np.ndarray
    cell_values: np.ndarray
    fe_label: str
    automata_xy: np.ndarray
    automata_radius: np.ndarray
    automata: dict[str, np.ndarray] = dc_field(default_factory=dict)
    categories: dict[str, Sequence[str]] = dc_field(default_factory=dict)
    interface_xy: np.ndarray | None = None
    time: float | None = None
    labels: dict[str, str] = dc_field(default_factory=dict)

    def __post_init__(self):
        self.cells_xy = np.asarray(self.cells_xy, float)
        self.cell_values = np.asarray(self.cell_values, float)
        if self.cells_xy.ndim != 3 or self.cells_xy.shape[1] not in (3, 4) or self.cells_xy.shape[2] != 2:
            raise ValueError(f"Scene: cells_xy has shape {self.cells_xy.shape}, expected (n_cells, 3 or 4, 2)")
        if self.cell_values.shape != self.cells_xy.shape[:2]:
            raise ValueError(f"Scene: cell_values has shape {self.cell_values.shape}, expected "
                             f"{self.cells_xy.shape[:2]} (one value per cell vertex)")
        self.automata_xy = np.asarray(self.automata_xy, float).reshape(-1, 2)
        n = len(self.automata_xy)
        self.automata_radius = np.broadcast_to(np.asarray(self.automata_radius, float), (n,)).copy()
        if n and not np.all(self.automata_radius > 0.0):
            raise ValueError("Scene: automata_radius must be positive (d / 2 of every automaton)")
        for name, val in self.automata.items():
            if np.shape(val) != (n,):
                raise ValueError(f"Scene: automaton field {name!r} has shape {np.shape(val)}, expected ({n},)")
        for name in self.categories:
            if name not in self.automata:
                raise ValueError(f"Scene: categories given for {name!r}, which is not among the automaton "
                                 f"fields {sorted(self.automata)}")


# --- data on rank 0 ------------------------------------------------------------------------------

def fe_nodal_field(solid, field: str = "velocity") -> tuple[np.ndarray, str]:
    """Per FE node of this rank (local numbering of ``solid.node_xy``): |v|, v_x, v_y, |u|, u_x or u_y,
    with its label."""
    if field not in FE_FIELDS:
        raise ValueError(f"fe_nodal_field: field {field!r} is not one of {FE_FIELDS}")
    kind, _, comp = field.partition("_")
    f = (solid.v if kind == "velocity" else solid.u).x.array.reshape(-1, 2)
    sym, unit = ("v", "m/s") if kind == "velocity" else ("u", "m")
    if comp:
        return f[:, "xy".index(comp)].copy(), f"{sym}_{comp} ({unit})"
    return np.hypot(f[:, 0], f[:, 1]), f"|{sym}| ({unit})"


def fe_scene_part(solid, values: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """(cells_xy, cell_values) of the owned cells of all ranks on rank 0 (None elsewhere;
    collective). ``values``: one per local node of ``solid`` (``solid.node_xy`` numbering)."""
    values = np.asarray(values, float)
    if values.shape != (len(solid.node_xy),):
        raise ValueError(f"fe_scene_part: values has shape {values.shape}, expected ({len(solid.node_xy)},) "
                         "(one per local node)")
    cells = solid.cell_nodes
    parts = solid.comm.gather((solid.node_xy[cells], values[cells]), root=0)
    if solid.comm.rank != 0:
        return None
    return np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts])


def automaton_values(sim, field: str = "body") -> tuple[np.ndarray, Sequence[str] | None, str]:
    """(values per automaton, category labels or None, label) of ``field`` (AUTOMATON_FIELDS): body
    index, bond state (:func:`discrete.output.automaton_state`), stress intensity (Pa), damage,
    |v|, v_x or v_y (m/s)."""
    from discrete.output import automaton_fields, automaton_state

    if field not in AUTOMATON_FIELDS:
        raise ValueError(f"automaton_values: field {field!r} is not one of {AUTOMATON_FIELDS}")
    a = sim.aut
    if field == "body":
        body = np.asarray(a.body, np.int64)
        return body, tuple(f"body {k}" for k in range(int(body.max(initial=0)) + 1)), "body"
    if field == "state":
        return automaton_state(sim), STATE_LABELS, "bond state"
    if field in ("stress_intensity", "damage"):
        f = automaton_fields(sim)
        return f[field].astype(float), None, "stress intensity (Pa)" if field == "stress_intensity" else "damage"
    v = np.asarray(a.v, float)
    if field == "velocity":
        return np.hypot(v[:, 0], v[:, 1]), None, "|v| automata (m/s)"
    c = "xy".index(field[-1])
    return v[:, c].copy(), None, f"v_{field[-1]} automata (m/s)"


def model_scene(solid, sim, field: str = "velocity", automaton_fields: Sequence[str] = ("body",), *,
                interface_xy: np.ndarray | None = None, time: float | None = None) -> Scene | None:
    """:class:`Scene` of ``solid`` (FE ``field``) and ``sim`` (one panel per automaton field) on rank 0,
    None elsewhere (collective over ``solid.comm``; ``sim`` is only read on rank 0, where it may not be
    None)."""
    values, fe_label = fe_nodal_field(solid, field)
    fe = fe_scene_part(solid, values)
    if fe is None:
        return None
    if sim is None:
        raise ValueError("model_scene: no MCA simulation on rank 0 (sim is None)")
    autos, cats, titles = {}, {}, {}
    for name in automaton_fields:
        val, labels, titles[name] = automaton_values(sim, name)
        autos[name] = val
        if labels is not None:
            cats[name] = labels
    return Scene(fe[0], fe[1], fe_label, sim.aut.x.copy(), 0.5 * np.asarray(sim.aut.size, float), autos, cats,
                 interface_xy, time, titles)


# --- off-screen display and PyVista --------------------------------------------------------------

_XVFB: list[subprocess.Popen] = []


def _display_usable(display: str) -> bool:
    host, _, rest = display.partition(":")
    if not rest:
        return False
    if host not in ("", "unix"):
        return True
    return Path(f"/tmp/.X11-unix/X{rest.split('.')[0]}").exists()


def _die_with_parent() -> None:
    """In the Xvfb child before exec: SIGTERM when the parent dies (Linux prctl PR_SET_PDEATHSIG), so
    that a killed run leaves no X server behind."""
    try:
        import ctypes
        import signal
        ctypes.CDLL(None, use_errno=True).prctl(1, int(signal.SIGTERM), 0, 0, 0)
    except (OSError, AttributeError):
        pass


def _stop_xvfb() -> None:
    while _XVFB:
        p = _XVFB.pop()
        p.terminate()
        try:
            p.wait(5)
        except subprocess.TimeoutExpired:
            p.kill()


def ensure_display(timeout: float = 10.0) -> str:
    """The X display VTK will use: ``$DISPLAY`` if it names a live local (or any remote) display,
    else a private ``Xvfb -displayfd`` started now (stopped at exit) and exported as ``DISPLAY``."""
    display = os.environ.get("DISPLAY", "")
    if display and _display_usable(display):
        return display
    xvfb = shutil.which("Xvfb")
    if xvfb is None:
        raise RenderUnavailable(f"no usable X display (DISPLAY={display!r}) and no Xvfb on PATH: Debian's VTK "
                                f"renders through X only; {INSTALL_HINT}, or run under xvfb-run")
    r, w = os.pipe()
    proc = subprocess.Popen([xvfb, "-displayfd", str(w), "-screen", "0", "2400x1600x24", "-nolisten", "tcp"],
                            pass_fds=(w,), stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL, start_new_session=True, preexec_fn=_die_with_parent)
    os.close(w)
    number = b""
    try:
        while not number.endswith(b"\n"):
            ready, _, _ = select.select([r], [], [], timeout)
            chunk = os.read(r, 16) if ready else b""
            if not chunk:
                break
            number += chunk
    finally:
        os.close(r)
    if not number.strip().isdigit():
        proc.kill()
        raise RenderUnavailable(f"Xvfb ({xvfb}) did not report a display within {timeout} s (exit status "
                                f"{proc.poll()}); {INSTALL_HINT}")
    if not _XVFB:
        atexit.register(_stop_xvfb)
    _XVFB.append(proc)
    os.environ["DISPLAY"] = f":{int(number)}"
    return os.environ["DISPLAY"]


def _pyvista():
    try:
        import pyvista
    except ImportError as e:
        raise RenderUnavailable(f"PyVista is not importable ({e}); {INSTALL_HINT}") from e
    return pyvista


# --- rendering -----------------------------------------------------------------------------------

def _fe_grid(pv, scene: Scene):
    n, k = scene.cells_xy.shape[:2]
    pts = np.zeros((n * k, 3))
    pts[:, :2] = scene.cells_xy.reshape(-1, 2)
    cells = np.column_stack([np.full(n, k), np.arange(n * k).reshape(n, k)]).ravel()
    ctype = pv.CellType.TRIANGLE if k == 3 else pv.CellType.QUAD
    grid = pv.UnstructuredGrid(cells, np.full(n, ctype, np.uint8), pts)
    grid.point_data["fe"] = scene.cell_values.reshape(-1)
    return grid


def _discs(pv, scene: Scene, values: np.ndarray, z: float, resolution: int):
    pts = np.zeros((len(scene.automata_xy), 3))
    pts[:, :2] = scene.automata_xy
    pts[:, 2] = z
    cloud = pv.PolyData(pts)
    cloud.point_data["radius"] = scene.automata_radius
    cloud.point_data["value"] = np.asarray(values, float)
    disc = pv.Circle(radius=1.0, resolution=resolution)
    return cloud.glyph(geom=disc, scale="radius", orient=False, factor=1.0)


_FRAC_W, _FRAC_W_BARE, _FRAC_H = 0.62, 0.94, 0.84


def _frame(plotter, lo: np.ndarray, hi: np.ndarray, w: int, h: int, bars: bool) -> None:
    """Parallel top view of the box [lo, hi], fitted into the panel between the colour bars (x) and
    below the title line (y)."""
    frac_w, frac_h = (_FRAC_W if bars else _FRAC_W_BARE), _FRAC_H
    per_pixel = max((hi[0] - lo[0]) / (frac_w * w), (hi[1] - lo[1]) / (frac_h * h), 1e-300)
    cx, cy = 0.5 * (lo[0] + hi[0]), 0.5 * (lo[1] + hi[1]) + 0.05 * h * per_pixel
    cam = plotter.camera
    cam.parallel_projection = True
    cam.focal_point = (cx, cy, 0.0)
    cam.position = (cx, cy, 1.0 + 10.0 * max(hi[0] - lo[0], hi[1] - lo[1]))
    cam.up = (0.0, 1.0, 0.0)
    cam.parallel_scale = 0.5 * h * per_pixel
    plotter.renderer.ResetCameraClippingRange()


def _range(values: np.ndarray) -> tuple[float, float]:
    """Colour range: symmetric (-max|f|, max|f|) for a signed field, (min, max) otherwise; a constant
    field c gets (c - |c|, c + |c|), zero (-1, 1)."""
    if values.size == 0:
        return -1.0, 1.0
    lo, hi = float(values.min()), float(values.max())
    if lo < 0.0 < hi:
        m = max(-lo, hi)
        return -m, m
    if hi > lo:
        return lo, hi
    d = abs(lo) if lo != 0.0 else 1.0
    return lo - d, lo + d


def render_scene(scene: Scene, path: str | Path, *, panels: Sequence[str] | None = None,
                 window_size: tuple[int, int | None] = (1600, None), fe_clim: tuple[float, float] | None = None,
                 fe_cmap: str | None = None, automata_cmap: str | None = None, title: str | None = None,
                 disc_resolution: int = 16, scalar_bars: bool = True, shared: Sequence[str] = (),
                 layout: str = "auto") -> Path:
    """Write ``path`` (PNG): one panel per automaton field in ``panels`` (default all of
    ``scene.automata``), each the FE mesh coloured by ``scene.cell_values`` (boundary outlined in grey)
    with the automata on top as discs of radius d/2 and the interface points in black. Categorical
    fields are drawn in CATEGORY_COLORS, continuous ones with a colour bar (``scalar_bars=False``: no
    bars); signed fields get a symmetric range and 'seismic' by default; the automaton fields in
    ``shared`` (the FE field's quantity, e.g. v_y in both domains) use the FE colour map and range
    ``fe_clim``. ``window_size``: pixels per panel; a height None follows the scene's aspect ratio
    (240 to 2 x width). ``layout``: panels stacked ("rows"), side by side ("columns"), or "auto": side
    by side when the scene is taller than wide."""
    pv = _pyvista()
    panels = list(scene.automata) if panels is None else list(panels)
    for name in panels:
        if name not in scene.automata:
            raise ValueError(f"render_scene: panel {name!r} is not an automaton field of the scene "
                             f"({sorted(scene.automata)})")
    if not panels:
        panels = [None]
    w = int(window_size[0])
    xy = np.concatenate([scene.cells_xy.reshape(-1, 2), scene.automata_xy])
    if len(scene.automata_xy):
        r = scene.automata_radius[:, None]
        xy = np.concatenate([xy, scene.automata_xy - r, scene.automata_xy + r])
    lo, hi = xy.min(axis=0), xy.max(axis=0)
    if window_size[1] is None:
        aspect = (hi[1] - lo[1]) / max(hi[0] - lo[0], 1e-300)
        h = int(min(max(w * (_FRAC_W if scalar_bars else _FRAC_W_BARE) * aspect / _FRAC_H, 240), 2 * w))
    else:
        h = int(window_size[1])
    if w < 64 or h < 64:
        raise ValueError(f"render_scene: window_size {window_size} must be at least 64 x 64 pixels per panel")
    ensure_display()
    fe_clim = _range(scene.cell_values) if fe_clim is None else fe_clim
    fe_cmap = fe_cmap or ("seismic" if fe_clim[0] < 0.0 < fe_clim[1] else "viridis")
    grid = _fe_grid(pv, scene)
    outline = grid.extract_surface().clean().extract_feature_edges(
        boundary_edges=True, feature_edges=False, manifold_edges=False, non_manifold_edges=False)
    span = float(np.max(hi - lo))
    z_discs = 1e-3 * span

    if layout not in ("auto", "rows", "columns"):
        raise ValueError(f"render_scene: layout {layout!r} is not 'auto', 'rows' or 'columns'")
    side = layout == "columns" or (layout == "auto" and hi[1] - lo[1] > hi[0] - lo[0])
    n = len(panels)
    plotter = pv.Plotter(off_screen=True, shape=(1, n) if side else (n, 1),
                         window_size=(w * n, h) if side else (w, h * n), border=False)
    try:
        plotter.set_background("white")
        for row, name in enumerate(panels):
            plotter.subplot(*((0, row) if side else (row, 0)))
            plotter.add_mesh(grid.copy(), scalars="fe", cmap=fe_cmap, clim=fe_clim, lighting=False,
                             show_scalar_bar=scalar_bars and row == 0,
                             scalar_bar_args={"title": scene.fe_label, "color": "black", "vertical": True,
                                              "position_x": 0.9, "position_y": 0.1, "height": 0.8, "width": 0.04})
            plotter.add_mesh(outline.copy(), color=(0.35, 0.35, 0.35), line_width=1.0, lighting=False)
            label = "FE: " + scene.fe_label
            if name is not None and len(scene.automata_xy):
                val = np.asarray(scene.automata[name], float)
                discs = _discs(pv, scene, val, z_discs, disc_resolution)
                name_label = scene.labels.get(name, name)
                bar = {"title": name_label + " " * row, "color": "black", "vertical": True, "position_x": 0.12,
                       "position_y": 0.1, "height": 0.8, "width": 0.04}
                if name in scene.categories:
                    labels = list(scene.categories[name])
                    ncat = len(labels)
                    if ncat > len(CATEGORY_COLORS):
                        raise ValueError(f"render_scene: {name!r} has {ncat} categories, at most "
                                         f"{len(CATEGORY_COLORS)} colours are defined")
                    from matplotlib.colors import ListedColormap
                    cmap = ListedColormap(np.array(CATEGORY_COLORS[:ncat]) / 255.0)
                    bar.update(n_labels=0)
                    plotter.add_mesh(discs, scalars="value", cmap=cmap, clim=(-0.5, ncat - 0.5), n_colors=ncat,
                                     lighting=False, scalar_bar_args=bar, show_scalar_bar=scalar_bars,
                                     annotations={float(k): labels[k] for k in range(ncat)})
                elif name in shared:
                    plotter.add_mesh(discs, scalars="value", cmap=fe_cmap, clim=fe_clim, lighting=False,
                                     show_scalar_bar=False)
                else:
                    clim = _range(val)
                    cmap = automata_cmap or ("seismic" if clim[0] < 0.0 < clim[1] else "viridis")
                    plotter.add_mesh(discs, scalars="value", cmap=cmap, clim=clim, lighting=False,
                                     scalar_bar_args=bar, show_scalar_bar=scalar_bars)
                label += f" | automata: {name_label}"
            if scene.interface_xy is not None and len(scene.interface_xy):
                ipts = np.zeros((len(scene.interface_xy), 3))
                ipts[:, :2] = scene.interface_xy
                ipts[:, 2] = 2.0 * z_discs
                plotter.add_mesh(pv.PolyData(ipts), color="black", point_size=3.0, lighting=False)
            head = title if (title and row == 0) else ""
            if scene.time is not None:
                label += f", t = {scene.time:.4g} s"
            plotter.add_text((head + "\n" if head else "") + label, position="upper_edge", font_size=10,
                             color="black")
            _frame(plotter, lo, hi, w, h, scalar_bars)
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        plotter.screenshot(str(path))
    finally:
        plotter.close()
    return path


def render_fields(solid, sim, path: str | Path, field: str = "velocity",
                  automaton_fields: Sequence[str] = ("body",), *, interface_xy: np.ndarray | None = None,
                  time: float | None = None, **options) -> Path | None:
    """Collective: :func:`model_scene` + :func:`render_scene` on rank 0 (returns the PNG path there,
    None on the other ranks). ``options`` go to :func:`render_scene`."""
    scene = model_scene(solid, sim, field, automaton_fields, interface_xy=interface_xy, time=time)
    if scene is None:
        return None
    return render_scene(scene, path, **options)


def render_model(model, path: str | Path, field: str = "velocity", automaton_fields: Sequence[str] = ("body",),
                 **options) -> Path | None:
    """:func:`render_fields` of a :class:`hybrid.coupling.CoupledModel` at its current time, the
    interface automata (``model.map.automata``) marked."""
    iface = None
    if model.comm.rank == 0:
        iface = np.asarray(model.mca.aut.x)[model.map.automata]
    return render_fields(model.solid, model.mca, path, field, automaton_fields, interface_xy=iface,
                         time=model.t, **options)
