"""Cubic-spline transfer joint nodes <-> rivets / gas cells (plfsep_mb.physics.structure.interp)."""
import numpy as np

from plfsep_mb.physics.structure.interp import interpolate, lump, rigid_extension, spline_matrix


def test_spline_exact_for_cubics():
    # A not-a-knot cubic spline reproduces any cubic exactly (de Boor, A Practical Guide to
    # Splines, 1978, ch. IV), on a non-uniform node set like the joint nodes.
    rng = np.random.default_rng(1)
    s_nodes = np.sort(np.r_[0.0, rng.uniform(0, 17.0, 40), 17.0])
    s_cells = np.linspace(0.0, 17.0, 200)
    S = spline_matrix(s_nodes, s_cells)
    p = np.polynomial.Polynomial([0.3, -1.2, 0.07, -0.004])
    assert np.allclose(S @ p(s_nodes), p(s_cells), rtol=0, atol=1e-11)
    # vector-valued nodal displacements (n_nodes, 3) map component by component
    U = np.column_stack([p(s_nodes), 2 * s_nodes, np.ones_like(s_nodes)])
    assert np.allclose(interpolate(S, U), np.column_stack([p(s_cells), 2 * s_cells,
                                                            np.ones_like(s_cells)]))


def test_linear_continuation_beyond_last_node():
    # Past the last structural row (nose cap) the map continues linearly: exact for lines.
    s_nodes = np.linspace(0.0, 17.2, 30)
    s_q = np.array([-0.1, 17.3, 17.68])
    S = spline_matrix(s_nodes, s_q)
    assert np.allclose(S @ (2.0 - 0.5 * s_nodes), 2.0 - 0.5 * s_q)
    assert np.allclose(S.sum(1), 1.0)            # partition of unity: rigid translation exact


def test_transpose_lumping_preserves_virtual_work():
    # f_nodes = S^T f_cells  =>  f_cells . (S du_nodes) = f_nodes . du_nodes for every du
    # (principle of virtual work; the paper's "lumped back to the nodal points").
    rng = np.random.default_rng(2)
    s_nodes = np.linspace(0.0, 17.68, 59)
    s_cells = (np.arange(200) + 0.5) * 17.68 / 200
    S = spline_matrix(s_nodes, s_cells)
    f_cells = rng.normal(size=(200, 3))
    du = rng.normal(size=(59, 3))
    f_nodes = lump(S, f_cells)
    assert np.isclose(np.sum(f_cells * interpolate(S, du)), np.sum(f_nodes * du), rtol=1e-12)
    # total force is kept (partition of unity)
    assert np.allclose(f_nodes.sum(0), f_cells.sum(0))


def test_rigid_extension_reproduces_a_rigid_motion():
    # u(x) = t + theta x (x - origin) on the rim is carried exactly to any other points (the rigid
    # cap's joint line); achieved 2.9e-15 relative.
    rng = np.random.default_rng(3)
    th = np.linspace(0.0, 2 * np.pi / 3, 25)
    rim = np.column_stack([0.41 * np.cos(th), 0.41 * np.sin(th), np.full(25, 16.8)])
    origin, pts = rim[0], rng.normal(size=(7, 3))
    t, w = rng.normal(size=3), rng.normal(size=3)
    u_rim = (t + np.cross(w, rim - origin)).ravel()
    ref = t + np.cross(w, pts - origin)
    E = rigid_extension(rim, origin, pts)
    assert np.abs(E @ u_rim - ref.ravel()).max() < 2e-14 * np.abs(ref).max()
