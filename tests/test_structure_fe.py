"""Element and shell benchmarks of the built-in FE (plfsep_mb.physics.structure.fe, pyfe3d Quad4/BeamC)."""
import numpy as np
import pytest
import scipy.sparse.linalg as spla

from plfsep_mb.physics.structure.fe import DOF, assemble, beam_prop, sector_mesh, smeared_shell_prop
from plfsep_mb.physics.structure.modes import normal_modes

# MacNeal & Harder (1985), Fig. 2: 0.24 x 0.12 rectangle, four interior nodes, five elements
PATCH_XY = np.array([[0, 0], [0.24, 0], [0.24, 0.12], [0, 0.12],
                     [0.04, 0.02], [0.18, 0.03], [0.16, 0.08], [0.08, 0.08]])
PATCH_QUADS = np.array([[0, 1, 5, 4], [1, 2, 6, 5], [2, 3, 7, 6], [3, 0, 4, 7], [4, 5, 6, 7]])


def _patch_solve(field):
    """Impose ``field(x, y) -> (6,) DOF values`` on the boundary nodes, solve the interior."""
    coords = np.column_stack([PATCH_XY, np.zeros(8)])
    prop = smeared_shell_prop(1.0e6, 0.25, 0.001, 0.001, 1.0)
    K, _ = assemble(coords, PATCH_QUADS, np.zeros(5, int), [prop])
    exact = np.array([field(x, y) for x, y in PATCH_XY]).ravel()
    fixed = np.zeros(8 * DOF, bool)
    fixed[:4 * DOF] = True
    u = exact.copy()
    u[~fixed] = spla.spsolve(K[~fixed][:, ~fixed].tocsc(), -K[~fixed][:, fixed] @ exact[fixed])
    return u, exact


def test_membrane_patch_constant_strain():
    # MacNeal & Harder (1985) membrane patch: u = 1e-3 (x + y/2), v = 1e-3 (y + x/2),
    # zero rigid rotation (v_x - u_y = 0) so the drilling DOF is 0; interior nodes exact.
    u, exact = _patch_solve(lambda x, y: (1e-3 * (x + y / 2), 1e-3 * (y + x / 2), 0, 0, 0, 0))
    assert np.allclose(u[4 * DOF:], exact[4 * DOF:], atol=1e-12 * 1e-3, rtol=1e-9)


def _grid_patch(distort=0.0, taper=0.0):
    """4 x 4 patch of the 0.24 x 0.12 rectangle; ``distort`` shears the interior columns,
    ``taper`` narrows every element row by that fraction of its width (trapezoids, as on the
    fairing's cones, where a row's width goes as the radius)."""
    n = 4
    X, Y = np.meshgrid(np.linspace(0, 0.24, n + 1), np.linspace(0, 0.12, n + 1), indexing="ij")
    X = X + distort * Y / 0.12 * ((X > 0) & (X < 0.24))
    X = 0.12 + (X - 0.12) * (1.0 - taper * Y / (0.12 / n))
    coords = np.column_stack([X.ravel(), Y.ravel(), np.zeros(X.size)])
    a = (np.arange(n)[:, None] * (n + 1) + np.arange(n)[None, :]).ravel()
    quads = np.column_stack([a, a + n + 1, a + n + 2, a + 1])
    ii, jj = np.meshgrid(range(n + 1), range(n + 1), indexing="ij")
    boundary = np.where(((ii == 0) | (ii == n) | (jj == 0) | (jj == n)).ravel())[0]
    return coords, quads, boundary


def _kirchhoff_curvature(x, y):
    # w = 1e-3 (x^2 + x y + y^2)/2 with pyfe3d's rotations r_x = w_y, r_y = -w_x:
    # constant curvatures kxx = r_y,x, kyy = -r_x,y, kxy (MacNeal & Harder 1985 plate patch)
    return (0, 0, 1e-3 * (x * x + x * y + y * y) / 2, 1e-3 * (y + x / 2), -1e-3 * (x + y / 2), 0)


def _bending_patch_error(distort, taper=0.0):
    coords, quads, boundary = _grid_patch(distort, taper)
    K, _ = assemble(coords, quads, np.zeros(len(quads), int),
                    [smeared_shell_prop(1.0e6, 0.25, 0.001, 0.001, 1.0)])
    exact = np.array([_kirchhoff_curvature(x, y) for x, y, _ in coords]).ravel()
    fixed = np.zeros(K.shape[0], bool)
    for c in range(DOF):
        fixed[DOF * boundary + c] = True
    u = exact.copy()
    u[~fixed] = spla.spsolve(K[~fixed][:, ~fixed].tocsc(), -K[~fixed][:, fixed] @ exact[fixed])
    return np.abs(u - exact).max() / np.abs(exact).max()


def test_bending_patch_constant_curvature():
    # Constant-curvature patch test (MacNeal & Harder 1985 plate field) on a rectangular
    # 4 x 4 patch, boundary nodes prescribed, interior exact: the Quad4 of pyfe3d (Hughes et
    # al. 1977 one-point shear) reproduces constant curvature exactly on rectangles, as in
    # the cylinder part of the fairing mesh.
    assert _bending_patch_error(0.0) < 1e-9


@pytest.mark.xfail(strict=True, reason="Hughes et al. (1977) one-point-shear quad is not "
                   "patch-exact in bending on distorted elements (interior error ~14%); the "
                   "fairing mesh is rectangles/mild trapezoids and its convergence is tested")
def test_bending_patch_distorted_elements():
    assert _bending_patch_error(0.02) < 1e-6


def test_bending_patch_on_trapezoids_is_first_order_in_the_taper():
    # The fairing's cone elements are trapezoids: a row of elements narrows by
    # ds sin(alpha) / r (default mesh: 5-6 % on the aft cone, up to 31 % in the last rows
    # below the cap). The constant-curvature patch (MacNeal & Harder 1985 field) is not exact
    # there, but the error is first order in the taper, so it vanishes as the mesh is refined
    # (the taper of a row goes as ds): measured 0.37 x taper.
    tapers = np.array([0.0125, 0.025, 0.05])
    err = np.array([_bending_patch_error(0.0, t) for t in tapers])
    assert np.all(err < 0.5 * tapers)
    assert np.allclose(err[1:] / err[:-1], 2.0, rtol=0.1)


def test_scordelis_lo_roof():
    # MacNeal & Harder (1985) / Belytschko et al. (1985): R = 25, L = 50, 80 deg roof,
    # t = 0.25, E = 4.32e8, nu = 0, weight 90 per area, rigid diaphragms (u_x = u_y = 0) at
    # both ends; vertical deflection at the midside of the free edge 0.3024.
    n = 24
    R, L = 25.0, 50.0
    z = np.linspace(0, L, n + 1)
    coords, quads, _ = sector_mesh(z, np.full(n + 1, R), z, np.radians(50), np.radians(130), n)
    prop = smeared_shell_prop(4.32e8, 0.0, 0.25, 0.25, 90.0)   # "mass" = weight per area
    K, M = assemble(coords, quads, np.zeros(len(quads), int), [prop])
    g = np.zeros(K.shape[0])
    g[1::DOF] = -1.0
    F = M @ g                                                # consistent gravity load
    ends = np.where((coords[:, 2] < 1e-9) | (coords[:, 2] > L - 1e-9))[0]
    fixed = np.zeros(K.shape[0], bool)
    fixed[DOF * ends] = fixed[DOF * ends + 1] = True
    u = np.zeros(K.shape[0])
    u[~fixed] = spla.spsolve(K[~fixed][:, ~fixed].tocsc(), F[~fixed])
    th = np.arctan2(coords[:, 1], coords[:, 0])
    k = np.argmin(np.abs(coords[:, 2] - L / 2) + np.abs(th - np.radians(50)))
    assert abs(-u[DOF * k + 1] / 0.3024 - 1) < 0.02


def test_pinched_cylinder_with_diaphragms():
    # MacNeal & Harder (1985) / Belytschko et al. (1985): R = 300, L = 600, t = 3, E = 3e6,
    # nu = 0.3, diaphragm ends, two opposite unit loads at mid-length; radial deflection
    # under the load 1.8248e-5. One eighth modelled with symmetry.
    n = 24
    R, L = 300.0, 600.0
    z = np.linspace(0, L / 2, n + 1)
    coords, quads, _ = sector_mesh(z, np.full(n + 1, R), z, 0.0, np.pi / 2, n)
    K, _ = assemble(coords, quads, np.zeros(len(quads), int),
                    [smeared_shell_prop(3e6, 0.3, 3.0, 3.0, 1.0)])
    x, y, zz = coords.T
    fixed = np.zeros(K.shape[0], bool)

    def fix(mask, comps):
        for c in comps:
            fixed[DOF * np.where(mask)[0] + c] = True
    fix(zz < 1e-6, [0, 1])                      # diaphragm
    fix(np.abs(y) < 1e-6, [1, 3, 5])            # symmetry plane y = 0
    fix(np.abs(x) < 1e-6, [0, 4, 5])            # symmetry plane x = 0
    fix(np.abs(zz - L / 2) < 1e-6, [2, 3, 4])   # symmetry plane z = L/2
    k = np.argmin(np.hypot(x, y - R) + np.abs(zz - L / 2))
    F = np.zeros(K.shape[0])
    F[DOF * k + 1] = -0.25
    u = np.zeros(K.shape[0])
    u[~fixed] = spla.spsolve(K[~fixed][:, ~fixed].tocsc(), F[~fixed])
    assert abs(-u[DOF * k + 1] / 1.8248e-5 - 1) < 0.05


BETA_FREE_FREE = np.array([4.730041, 7.853205, 10.995608])   # Blevins (1979), Table 8-1


NC_RING = 72


def test_ring_bending_frequencies_of_thin_cylinder():
    # Free-free thin cylinder, circumferential ring modes n = 2, 3 with no axial variation
    # (Blevins 1979, ring in-plane flexure; Soedel 2004): with nu = 0 the free edges carry no
    # axial moment, so the mode is exact, f_n = n (n^2 - 1)/sqrt(n^2 + 1)
    # sqrt(E h^2 / (12 rho R^4)) / (2 pi). Curved Quad4 shells, closed seam.
    R, L, h, E, rho = 1.0, 0.4, 0.01, 70e9, 2700.0
    nc, nz = NC_RING, 4
    th = np.linspace(0, 2 * np.pi, nc + 1)[:-1]
    zs = np.linspace(0, L, nz + 1)
    TH, Z = np.meshgrid(th, zs, indexing="ij")
    coords = np.column_stack([R * np.cos(TH).ravel(), R * np.sin(TH).ravel(), Z.ravel()])
    i, j = np.meshgrid(range(nc), range(nz), indexing="ij")
    a = (i * (nz + 1) + j).ravel()
    b = (((i + 1) % nc) * (nz + 1) + j).ravel()
    quads = np.column_stack([a, b, b + 1, a + 1])
    K, M = assemble(coords, quads, np.zeros(len(quads), int),
                    [smeared_shell_prop(E, 0.0, h, h, rho * h)])
    lam, vec, _ = normal_modes(K, M, 300.0)
    assert np.sqrt(np.abs(lam[:6])).max() < 1e-3 * np.sqrt(lam[6])
    t_all = np.arctan2(coords[:, 1], coords[:, 0])
    for n in (2, 3):
        ref = n * (n * n - 1) / np.sqrt(n * n + 1) * np.sqrt(E * h**2 / (12 * rho * R**4)) / (2 * np.pi)
        # inextensional ring shape: w = cos n theta, v = -sin(n theta)/n, uniform in z
        shape = np.zeros((len(coords), DOF))
        w, v = np.cos(n * t_all), -np.sin(n * t_all) / n
        shape[:, 0] = w * np.cos(t_all) - v * np.sin(t_all)
        shape[:, 1] = w * np.sin(t_all) + v * np.cos(t_all)
        s = shape.ravel()
        c2 = (vec.T @ (M @ s)) ** 2 / (s @ (M @ s))      # modal participation of the shape
        k = np.argmax(c2)
        pair = np.abs(lam / lam[k] - 1) < 1e-3           # cos/sin pair is degenerate
        f = np.sqrt(lam[k]) / (2 * np.pi)
        assert c2[pair].sum() > 0.9 and abs(f / ref - 1) < 0.02, (n, f, ref, c2[pair].sum())


def test_free_free_beam_element_frequencies():
    # Same reference (Blevins 1979, Table 8-1) for the BeamC rail/frame element.
    L, A, I, E, rho = 2.0, 1e-3, 1e-7, 70e9, 2700.0
    n = 40
    coords = np.column_stack([np.linspace(0, L, n + 1), np.zeros(n + 1), np.zeros(n + 1)])
    beams = np.column_stack([np.arange(n), np.arange(1, n + 1)])
    p = beam_prop(E, 0.33, A, I, rho * A)
    K, M = assemble(coords, np.zeros((0, 4), int), [], [], beams, np.zeros(n, int), [p],
                    np.tile([0.0, 1.0, 0.0], (n, 1)))
    lam, vec, _ = normal_modes(K, M, 500.0)
    f = np.sqrt(lam[6:]) / (2 * np.pi)
    ref = BETA_FREE_FREE**2 / (2 * np.pi * L**2) * np.sqrt(E * I / (rho * A))
    # equal inertias: each flexural frequency appears twice (two planes); torsion is higher
    assert np.allclose(f[0:6:2], ref, rtol=0.01) and np.allclose(f[1:6:2], ref, rtol=0.01)
