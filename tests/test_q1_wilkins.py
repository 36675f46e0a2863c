"""The Wilkins Q1 element (continuum/THEORY.md) against the finite-difference node force of docs/METHOD.md
(fig. 1.8, (2 phi x'')_O, eq. 1.26), DOLFINx assembly and the hourglass-control properties."""
import math

import numpy as np
import pytest

pytest.importorskip("dolfinx")

from continuum import compat, q1
from continuum.loads import Fixed
from continuum.materials import LinearElastic, WilkinsPlastic
from continuum.solver import ExplicitSolid
from meshes.builders import rectangle

STEEL = LinearElastic(E=200e9, nu=0.3, rho=7800.0)
NX, NY, H = 8, 6, 0.125


def _node_ij(s: ExplicitSolid, tm_x: np.ndarray, ij: np.ndarray) -> np.ndarray:
    """(i, j) of each solver node, matched to the mesh geometry points by position."""
    d = np.linalg.norm(s.node_xy[:, None, :] - tm_x[None, :, :2], axis=2)
    return ij[np.argmin(d, axis=1)]


def _grid(distorted: bool):
    tm = rectangle(NX * H, NY * H, H, structured=True, cell="quadrilateral")
    x = tm.mesh.geometry.x
    ij = np.rint(x[:, :2] / H).astype(int)
    if distorted:
        i, j = ij[:, 0], ij[:, 1]
        inner = (i > 0) & (i < NX) & (j > 0) & (j < NY)
        x[inner, 0] += 0.2 * H * np.sin(2.3 * i[inner] + 5.1 * j[inner] ** 2)
        x[inner, 1] += 0.2 * H * np.cos(1.7 * i[inner] ** 2 - 3.3 * j[inner])
    s = ExplicitSolid(tm, STEEL)
    return s, _node_ij(s, x, ij)


def _seed_template(X: np.ndarray, Y: np.ndarray, S: np.ndarray, rho_area: np.ndarray):
    """The node force and mass of docs/METHOD.md fig. 1.8 on an (NX+1) x (NY+1) grid, cells (i, j) with nodes
    1 = (i, j), 2 = (i+1, j), 3 = (i+1, j+1), 4 = (i, j+1) (fig. 1.8): around node O = (i, j) the
    cells I = (i, j), II = (i-1, j), III = (i-1, j-1), IV = (i, j-1), and
    (2 phi x'')_O = -(sxx^I y24^I + sxx^II y31^II + sxx^III y42^III + sxx^IV y13^IV)
                    + (sxy^I x24^I + sxy^II x31^II + sxy^III x42^III + sxy^IV x13^IV),
    (2 phi y'')_O =  (syy^I x24^I + ...) - (sxy^I y24^I + ...), phi_O = 1/4 sum_k (rho A)_k;
    cells missing at the boundary contribute nothing (eq. 1.26 with N < 4)."""
    F = np.zeros((NX + 1, NY + 1, 2))
    phi = np.zeros((NX + 1, NY + 1))

    def corner(ci, cj, k):
        return [(ci, cj), (ci + 1, cj), (ci + 1, cj + 1), (ci, cj + 1)][k - 1]

    pairs = {"I": ((0, 0), 2, 4), "II": ((-1, 0), 3, 1), "III": ((-1, -1), 4, 2), "IV": ((0, -1), 1, 3)}
    for i in range(NX + 1):
        for j in range(NY + 1):
            for (di, dj), m, n in pairs.values():
                ci, cj = i + di, j + dj
                if not (0 <= ci < NX and 0 <= cj < NY):
                    continue
                xm, xn = X[corner(ci, cj, m)], X[corner(ci, cj, n)]
                ym, yn = Y[corner(ci, cj, m)], Y[corner(ci, cj, n)]
                sxx, syy, sxy = S[ci, cj, 0], S[ci, cj, 1], S[ci, cj, 3]
                F[i, j, 0] += -sxx * (ym - yn) + sxy * (xm - xn)
                F[i, j, 1] += syy * (xm - xn) - sxy * (ym - yn)
                phi[i, j] += 0.25 * rho_area[ci, cj]
    return F, phi


@pytest.mark.parametrize("distorted", [False, True], ids=["structured", "distorted"])
def test_q1_force_is_the_seed_finite_difference_node_force(distorted):
    """2 f_a (Q1 mean-stress force) == (2 phi x'')_O of docs/METHOD.md fig. 1.8 and m_a == phi_O, so the
    accelerations agree to round-off, for a non-uniform cellwise stress (THEORY.md T4, T5).

    The factor 2 of docs/METHOD.md fig. 1.8: its right-hand side uses the full differences x_24, y_24 (twice the FE
    force, whose mean gradient carries 1/2) and its left-hand side the mass 2 phi_O with
    phi_O = 1/4 sum_k (rho A)_k, the quarter share of the surrounding cells (the Q1 lumped
    mass): the source's equation is the FE equation m_a x''_a = f_a multiplied by 2."""
    s, nij = _grid(distorted)
    X = np.zeros((NX + 1, NY + 1))
    Y = np.zeros((NX + 1, NY + 1))
    X[nij[:, 0], nij[:, 1]] = s.node_xy[:, 0]
    Y[nij[:, 0], nij[:, 1]] = s.node_xy[:, 1]
    centre = nij[s.cell_nodes].min(axis=1)
    rng = np.random.default_rng(7)
    stress = rng.uniform(-1e8, 1e8, (s.n_owned_cells, 4))
    S = np.zeros((NX, NY, 4))
    S[centre[:, 0], centre[:, 1]] = stress
    A = np.zeros((NX, NY))
    A[centre[:, 0], centre[:, 1]] = s.area
    F, phi = _seed_template(X, Y, S, STEEL.rho * A)
    f = s.stress_force(stress).reshape(-1, 2)
    ref = F[nij[:, 0], nij[:, 1]]
    scale = np.abs(ref).max()
    assert np.abs(2.0 * f - ref).max() <= 1e-13 * scale
    assert np.allclose(s.mass[0::2], phi[nij[:, 0], nij[:, 1]], rtol=1e-14, atol=0)
    acc_fd = ref / (2.0 * phi[nij[:, 0], nij[:, 1]])[:, None]
    acc_fe = f / s.mass.reshape(-1, 2)
    assert np.abs(acc_fe - acc_fd).max() <= 1e-13 * np.abs(acc_fd).max()
    if distorted:
        assert np.ptp(s.area) > 0.3 * H * H


def test_q1_force_equals_dolfinx_assembly_on_recombined_mesh():
    """On an unstructured gmsh recombined mesh: -sum_c A_c sigma_c . b_a == assemble(inner(sigma, grad w) dx)
    with sigma DG0 (2 x 2 Gauss points are exact for straight-sided quadrilaterals)."""
    tm = rectangle(1.0, 0.6, 0.1, cell="quadrilateral")
    s = ExplicitSolid(tm, STEEL)
    assert s.element == "q1" and s.cell_nodes.shape == (s.n_owned_cells, 4)
    rng = np.random.default_rng(3)
    stress = rng.standard_normal((s.n_owned_cells, 4))
    ufl = compat.ufl
    T = compat.tensor_space(tm.mesh, "DG", 0)
    sigma = compat.dolfinx.fem.Function(T)
    dofs = compat.cell_dofs(T)[: s.n_owned_cells, 0]
    sigma.x.array.reshape(-1, 4)[dofs] = stress[:, [0, 3, 3, 1]]
    ref = compat.dolfinx.fem.Function(s.V)
    form = ufl.inner(sigma, ufl.grad(ufl.TestFunction(s.V))) * ufl.dx(metadata={"quadrature_degree": 2})
    compat.assemble_into(ref, compat.compile_form(form))
    assert np.abs(s.stress_force(stress) + ref.x.array).max() <= 1e-13 * np.abs(ref.x.array).max()


def test_q1_geometry_mass_and_mean_gradients():
    """ccw cells with positive area, total mass rho * area, sum_a b_a = 0 and sum_a x_a b_a = I (T3)."""
    tm = rectangle(1.0, 0.6, 0.1, cell="quadrilateral")
    s = ExplicitSolid(tm, STEEL)
    assert np.all(s.area > 0) and s.area.sum() == pytest.approx(0.6, rel=1e-12)
    assert s.mass[0::2].sum() == pytest.approx(STEEL.rho * 0.6, rel=1e-12)
    assert np.abs(s.grad.sum(axis=1)).max() < 1e-10 / 0.1
    xg = np.einsum("cad,cae->cde", s.node_xy[s.cell_nodes], s.grad)
    assert np.allclose(xg, np.eye(2)[None], atol=1e-12)


def test_hourglass_vectors_are_blind_to_linear_fields_and_see_the_hourglass_mode():
    """gamma . (a + B x) = 0 for every cell, gamma . Gamma = 1 (T6); a linear displacement gives a
    uniform stress, zero hourglass force and zero interior nodal force (patch test)."""
    tm = rectangle(1.0, 0.6, 0.1, cell="quadrilateral")
    s = ExplicitSolid(tm, STEEL)
    x = s.node_xy[s.cell_nodes]
    assert np.abs(np.einsum("ca,cad->cd", s.gamma, x)).max() < 1e-14
    assert np.abs(s.gamma.sum(axis=1)).max() < 1e-14
    assert np.allclose(s.gamma @ np.array([1.0, -1.0, 1.0, -1.0]), 1.0, rtol=1e-12)
    u = 1e-4 * np.stack([0.3 + s.node_xy[:, 0] - 2 * s.node_xy[:, 1], 0.7 * s.node_xy[:, 0] + s.node_xy[:, 1]], 1)
    s.set_initial_displacement(u)
    assert np.abs(s.hourglass_force).max() <= 1e-12 * s.kappa.max() * np.abs(u).max()
    assert np.ptp(s.stress, axis=0).max() < 1e-9 * np.abs(s.stress).max()
    boundary = np.zeros(s.n_nodes, bool)
    for side in ("left", "right", "top", "bottom"):
        boundary[s.group_nodes(side)[0]] = True
    f = s.force.reshape(-1, 2)[~boundary]
    assert np.abs(f).max() < 1e-10 * np.abs(s.force).max()


def test_hourglass_energy_is_a_conserved_ledger_channel():
    """Free vibration of a recombined Q1 block: kinetic + strain + hourglass energy is constant to
    round-off, and the hourglass channel is non-zero."""
    tm = rectangle(1.0, 0.5, 0.1, cell="quadrilateral")
    s = ExplicitSolid(tm, STEEL, bcs=[Fixed("bottom")])
    x, y = s.node_xy[:, 0], s.node_xy[:, 1]
    s.set_initial_displacement(1e-4 * np.stack([np.sin(np.pi * x) * (2 * y) ** 2, -np.sin(np.pi * x) * y], 1))
    s.run(500 * s.dt, energy_every=10)
    assert s.ledger.columns[7] == "hourglass" and s.ledger.columns[-1] == "total"
    assert s.ledger.column("hourglass").max() > 1e-3 * s.ledger.column("strain").max()
    assert s.ledger.relative_drift() < 1e-13


@pytest.mark.parametrize("eps_hg", [0.1, 1.0, 2.0])
def test_q1_stable_step_is_below_true_limit(eps_hg):
    """dt_stable(cfl = 1) = min_c L_c / c_p (T10) stays below 2 / omega_max with hourglass control."""
    tm = rectangle(1.0, 0.5, 0.1, cell="quadrilateral")
    s = ExplicitSolid(tm, STEEL, cfl=1.0, hourglass=eps_hg)
    omega = s.max_frequency(300)
    assert 0.3 * 2.0 / omega < s.dt_stable < 2.0 / omega


def test_q1_receivers_interpolate_bilinear_fields_exactly():
    tm = rectangle(1.0, 0.6, 0.1, cell="quadrilateral")
    s = ExplicitSolid(tm, STEEL)
    pts = np.random.default_rng(5).uniform([0.0, 0.0], [1.0, 0.6], (20, 2))
    s.add_receivers(pts)
    x, y = s.node_xy[:, 0], s.node_xy[:, 1]
    field = np.stack([1 + 2 * x - y, 3 * y + 0.5], 1).ravel()
    rec = s._receivers
    got = rec.sample(field)
    p = pts[rec.index]
    assert np.allclose(got, np.stack([1 + 2 * p[:, 0] - p[:, 1], 3 * p[:, 1] + 0.5], 1), atol=1e-12)


def test_non_convex_quadrilateral_is_refused():
    tm = rectangle(0.4, 0.4, 0.1, structured=True, cell="quadrilateral")
    x = tm.mesh.geometry.x
    k = int(np.argmin(np.hypot(x[:, 0] - 0.2, x[:, 1] - 0.2)))
    x[k, :2] = (0.29, 0.29)
    with pytest.raises(ValueError, match="quadrilateral cell .* not convex"):
        ExplicitSolid(tm, STEEL)


def test_hourglass_option_is_for_q1_only():
    with pytest.raises(ValueError, match="Q1 quadrilaterals only"):
        ExplicitSolid(rectangle(1.0, 0.5, 0.25), STEEL, hourglass=0.1)
    with pytest.raises(ValueError, match="hourglass"):
        ExplicitSolid(rectangle(1.0, 0.5, 0.25, cell="quadrilateral"), STEEL, hourglass=-1.0)


def test_q1_updated_lagrangian_spins_a_free_block_rigidly():
    """Rigid spin by 60 degrees on Q1 (updated Lagrangian): the corners stay on their circle, the
    hourglass mode of a rigid motion is zero (gamma . x = 0), the stress stays centripetal-small."""
    mat = WilkinsPlastic(E=200e9, nu=0.3, rho=7800.0, yield_stress=1e15)
    tm = rectangle(1.0, 1.0, 0.1, origin=(-0.5, -0.5), cell="quadrilateral", structured=True)
    s = ExplicitSolid(tm, mat, large_deformation=True)
    omega = (math.pi / 3) / (1500 * s.dt)
    x = s.node_xy
    s.v.x.array[:] = (omega * np.stack([-x[:, 1], x[:, 0]], axis=1)).ravel()
    s.run(1500 * s.dt, energy_every=0)
    corner = int(np.argmax(np.hypot(x[:, 0], x[:, 1])))
    now = x[corner] + s.u.x.array[2 * corner: 2 * corner + 2]
    assert np.hypot(*now) / np.hypot(*x[corner]) == pytest.approx(1.0, abs=0.01)
    assert np.angle(complex(*now) / complex(*x[corner])) == pytest.approx(math.pi / 3, abs=0.01)
    centrifugal = mat.rho * (omega * 0.5 * math.sqrt(2)) ** 2
    assert np.abs(s.stress).max() < 5 * centrifugal
    print("UL hg", np.abs(s.hourglass_force).max(), s.kappa.max(), np.abs(s.stress).max() / centrifugal)
    assert np.abs(s.hourglass_force).max() < 1e-6 * s.kappa.max() * 0.5


def test_q1_kernel_signatures_agree_with_the_p1_path():
    """The shared per-cell helpers: a Q1 cell of two P1 halves carries the same uniform-stress force."""
    cell = np.array([[0, 1, 2, 3]], dtype=np.int32)
    xy = np.array([[0.0, 0.0], [2.0, 0.0], [2.0, 1.0], [0.0, 1.0]])
    area, grad, height, corner = q1.q1_geometry(cell, xy)
    assert area[0] == pytest.approx(2.0) and height[0] == pytest.approx(2.0 / math.sqrt(5.0)) and corner[0] > 0
    f = np.zeros(8)
    from continuum import kernels
    kernels.stress_forces(np.array([[1.0, 2.0, 0.0, 0.5]]), cell, grad, area, f)
    tri = np.array([[0, 1, 2], [0, 2, 3]], dtype=np.int32)
    a3, g3, _ = kernels.p1_geometry(tri, xy)
    f3 = np.zeros(8)
    kernels.stress_forces(np.array([[1.0, 2.0, 0.0, 0.5]] * 2), tri, g3, a3, f3)
    assert np.allclose(f, f3, atol=1e-14)


@pytest.mark.parametrize("structured", [False, True], ids=["recombined", "transfinite"])
def test_builders_make_quadrilateral_meshes(structured):
    """gmsh recombined (Blossom full-quad) and transfinite meshes load as DOLFINx quadrilaterals, all
    facet groups present; a refinement splits each quadrilateral into four."""
    tm = rectangle(1.0, 0.5, 0.1, structured=structured, cell="quadrilateral")
    assert tm.mesh.topology.cell_name() == "quadrilateral"
    assert {"top", "bottom", "left", "right", "domain"} <= set(tm.groups)
    if structured:
        assert tm.mesh.topology.index_map(2).size_local == 50
    from meshes.builders import half_space
    coarse = half_space(200.0, 100.0, 20.0, cell="quadrilateral")
    fine = half_space(200.0, 100.0, 20.0, cell="quadrilateral", refinements=1)
    assert fine.mesh.topology.index_map(2).size_local == 4 * coarse.mesh.topology.index_map(2).size_local
    with pytest.raises(ValueError, match="cell must be one of"):
        rectangle(1.0, 0.5, 0.1, cell="hexagon")


def test_q1_field_output_and_wavefield_cells(tmp_path):
    """XDMF output and the triangle view of quadrilaterals used by the wave-field plots."""
    from continuum.output import FieldWriter, gather_cells
    s = ExplicitSolid(rectangle(1.0, 0.5, 0.1, cell="quadrilateral"), STEEL)
    w = FieldWriter(s, tmp_path / "fields.xdmf")
    w.write()
    w.close()
    assert (tmp_path / "fields.h5").stat().st_size > 0
    xy, val = gather_cells(s, s.v.x.array[1::2])
    assert xy.shape == (2 * s.n_owned_cells, 3, 2) and val.shape == (2 * s.n_owned_cells, 3)


def test_structured_half_space_and_polygon_in_quadrilaterals():
    from meshes.builders import polygon, structured_half_space
    tm = structured_half_space(40.0, 20.0, 5.0, cell="quadrilateral")
    assert tm.mesh.topology.cell_name() == "quadrilateral" and tm.mesh.topology.index_map(2).size_local == 32
    assert {"midline", "left_half", "right_half"} <= set(tm.groups)
    poly = polygon([(0, 0), (1, 0), (1, 1), (0, 1)], ["b", "r", "t", "l"], 0.25, cell="quadrilateral")
    s = ExplicitSolid(poly, STEEL, bcs=[Fixed("b")])
    assert s.element == "q1" and s.area.sum() == pytest.approx(1.0)


def test_corner_cycle_is_independent_of_the_dolfinx_vertex_order():
    """Every tensor-order labelling of a quadrilateral (4 starts x 2 orientations) gives the same
    counter-clockwise cycle from the lowest (x, y) corner, so cell geometry is partition independent."""
    from continuum.solver import _ccw_quadrilaterals
    xy = np.array([[0.1, 0.0], [1.0, 0.2], [1.2, 1.1], [-0.1, 0.9]])
    ref = None
    for start in range(4):
        for direction in (1, -1):
            cyc = [(start + direction * k) % 4 for k in range(4)]
            tensor = np.array([[cyc[0], cyc[1], cyc[3], cyc[2]]], dtype=np.int32)
            got = _ccw_quadrilaterals(tensor, xy)
            ref = got if ref is None else ref
            assert np.array_equal(got, ref)
    assert np.array_equal(ref[0], [3, 0, 1, 2])
