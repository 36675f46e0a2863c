"""hybrid.render: off-screen PyVista PNG of the FE field and the automata (P1 and Q1), gathered on
rank 0 under MPI; clear errors."""
import numpy as np
import pytest

pytest.importorskip("pyvista", reason="PyVista not installed (hybrid/render.py INSTALL_HINT)")

from continuum.loads import Fixed
from continuum.solver import ExplicitSolid
from continuum.verification import ROCK
from discrete.packing import Packing, lattice_points
from hybrid import render
from hybrid import verification as hv
from hybrid.coupling import CoupledModel
from meshes.builders import rectangle

D, WIDTH, HEIGHT = 1.0, 6.0, 6.0


def _model(cell: str) -> CoupledModel:
    tm = rectangle(WIDTH, HEIGHT, D, origin=(0.0, -HEIGHT), names={"top": "interface"}, structured=True, cell=cell)
    solid = ExplicitSolid(tm, ROCK, bcs=[Fixed("bottom")])
    pts = lattice_points("hex", D, 0.0, WIDTH - 0.5 * D, 0.0, HEIGHT)
    packing = Packing(pts, D, 0, "hex", period_x=WIDTH)
    model = CoupledModel(solid, packing, [hv.mca_material(ROCK)], "interface")
    y = solid.node_xy[:, 1]
    solid.v.x.array[1::2] = y + 0.5 * HEIGHT           # v_y < 0 in the lower half, > 0 in the upper
    solid.v.x.array[0::2] = 0.0
    return model


def _png(path):
    from PIL import Image
    return np.asarray(Image.open(path).convert("RGB")).astype(np.int32)


def _count(img, rgb):
    return int(np.all(img == np.asarray(rgb), axis=-1).sum())


@pytest.mark.parametrize("cell", ["triangle", "quadrilateral"])
def test_fe_field_and_bodies_drawn(tmp_path, cell):
    """PNG of the requested size, not blank; the FE v_y shows both signs (red and blue of 'seismic');
    the two bodies appear in their colours with pixel areas in the ratio of their automaton counts
    (equal discs of radius d/2)."""
    model = _model(cell)
    sim = model.mca
    body = (sim.aut.x[:, 0] < WIDTH / 3.0).astype(sim.aut.body.dtype)
    sim.aut.body[:] = body
    n1, n0 = int(body.sum()), int(len(body) - body.sum())
    path = render.render_model(model, tmp_path / "scene.png", "velocity_y", ("body",), window_size=(500, 420),
                               scalar_bars=False)
    img = _png(path)
    assert img.shape == (420, 500, 3)
    assert img.std() > 20.0
    red = (img[..., 0] > img[..., 1] + 80) & (img[..., 0] > img[..., 2] + 80)
    blue = (img[..., 2] > img[..., 0] + 80) & (img[..., 2] > img[..., 1] + 80)
    assert red.sum() > 500 and blue.sum() > 500
    c0, c1 = _count(img, render.CATEGORY_COLORS[0]), _count(img, render.CATEGORY_COLORS[1])
    assert c0 > 1000 and c1 > 500
    assert c1 / c0 == pytest.approx(n1 / n0, rel=0.15)
    assert _count(img, render.CATEGORY_COLORS[2]) == 0


def test_state_panel_and_continuous_panel(tmp_path):
    """Two panels (bond state, |v| of the automata) stacked: twice the height; every automaton intact
    -> only the 'linked' colour of the state categories. The scene is taller than wide: by default
    ("auto") the panels stand side by side."""
    model = _model("triangle")
    path = render.render_model(model, tmp_path / "side.png", "velocity", ("state", "velocity"),
                               window_size=(300, 240), scalar_bars=False)
    assert _png(path).shape == (240, 600, 3)
    path = render.render_model(model, tmp_path / "two.png", "velocity", ("state", "velocity"),
                               window_size=(300, 240), scalar_bars=False, layout="rows")
    img = _png(path)
    assert img.shape == (480, 300, 3)
    top, bottom = img[:240], img[240:]
    assert _count(top, render.CATEGORY_COLORS[0]) > 300
    assert _count(top, render.CATEGORY_COLORS[1]) == 0 and _count(top, render.CATEGORY_COLORS[2]) == 0
    assert _count(bottom, render.CATEGORY_COLORS[0]) == 0


def test_bad_input_and_missing_display(monkeypatch, tmp_path):
    tri = np.zeros((2, 3, 2))
    with pytest.raises(ValueError, match="cell_values"):
        render.Scene(tri, np.zeros((2, 4)), "v", np.zeros((1, 2)), 0.5)
    with pytest.raises(ValueError, match="automaton field 'body'"):
        render.Scene(tri, np.zeros((2, 3)), "v", np.zeros((3, 2)), 0.5, {"body": np.zeros(2)})
    with pytest.raises(ValueError, match="radius"):
        render.Scene(tri, np.zeros((2, 3)), "v", np.zeros((1, 2)), 0.0)
    scene = render.Scene(tri, np.zeros((2, 3)), "v", np.zeros((1, 2)), 0.5, {"body": np.zeros(1)})
    with pytest.raises(ValueError, match="panel 'state'"):
        render.render_scene(scene, tmp_path / "x.png", panels=["state"])
    with pytest.raises(ValueError, match="field 'pressure'"):
        render.fe_nodal_field(None, "pressure")
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.setenv("PATH", str(tmp_path))
    with pytest.raises(render.RenderUnavailable, match="xvfb"):
        render.ensure_display()


@pytest.mark.mpi
def test_two_ranks_gather_every_cell(tmp_path):
    """mpirun -n 2: rank 0's scene holds every owned cell of both ranks once (total area = the
    rectangle's), the vertex values are the prescribed v_y(y), and rank 0 writes the PNG."""
    from continuum.verification import mpirun
    code = f"""
import numpy as np, sys
sys.path.insert(0, {str(__file__.rsplit('/', 1)[0])!r})
from test_render import _model, WIDTH, HEIGHT
from hybrid import render
model = _model("quadrilateral")
scene = render.model_scene(model.solid, model.mca, "velocity_y", ("body",))
path = render.render_model(model, {str(tmp_path / 'mpi.png')!r}, "velocity_y", ("body",), window_size=(200, 160))
if model.comm.rank == 0:
    xy = scene.cells_xy
    x, y = xy[..., 0], xy[..., 1]
    area = 0.5 * np.sum(x * np.roll(y, -1, 1) - np.roll(x, -1, 1) * y, axis=1)
    assert abs(area.sum() - WIDTH * HEIGHT) < 1e-9, area.sum()
    assert np.max(np.abs(scene.cell_values - (y + 0.5 * HEIGHT))) < 1e-12
    assert path is not None and path.stat().st_size > 1000
    print("OK", len(xy))
else:
    assert scene is None and path is None
"""
    proc = mpirun(2, code, timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "OK 36" in proc.stdout
