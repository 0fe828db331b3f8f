"""Free-free modes, rigid-body checks, attachment modes and the reduced model
(plfsep_mb.physics.structure.modes) on a small cylinder-cone sector built from plain parameters."""
import numpy as np
import pytest
import scipy.linalg as sla

from plfsep_mb.physics.structure.fe import DOF, SectorFEParams, build_sector_fe
from plfsep_mb.physics.structure.modes import (attachment_modes, joint_load_vectors, modal_model,
                                       reduced_modes, rigid_body_modes,
                                       rigid_mass_properties, sturm_count)

R, ZC, RT, ZT = 2.54, 6.0, 1.3, 4.6     # cylinder radius/length, cone top radius/height (m)
SPAN = (0.0, 2 * np.pi / 3)
AREAL, RAIL, FRAME, NSM = 14.0, 3.4, 1.7, 5.0


def panel(nm=16, nc=8):
    """Cylinder (ZC) + cone to RT over ZT, 120 deg, frames at base, 3 m, cylinder top, top."""
    n1 = int(round(nm * 0.6))
    Lc = np.hypot(R - RT, ZT)
    s1 = np.linspace(0, ZC, n1 + 1)
    s2 = np.linspace(0, Lc, nm - n1 + 1)[1:]
    s = np.r_[s1, ZC + s2]
    r = np.r_[np.full(n1 + 1, R), R - (R - RT) * s2 / Lc]
    z = np.r_[s1, ZC + ZT * s2 / Lc]
    frames = (0, int(np.argmin(np.abs(s - 3.0))), n1, len(s) - 1)
    p = SectorFEParams(tuple(s), tuple(r), tuple(z), *SPAN, nc, 72e9, 0.33, 3.5e-3, 18e-3,
                       AREAL, 12e-4, 150e-8, RAIL, 6e-4, 60e-8, FRAME, frames, NSM)
    return p


def exact_mass(p):
    """Smooth-geometry mass: skin (Pappus), two rails, frame arcs, cap NSM (kg)."""
    dth = SPAN[1] - SPAN[0]
    r, z = np.array(p.r), np.array(p.z)
    ds = np.hypot(np.diff(r), np.diff(z))
    skin = AREAL * dth * np.sum(0.5 * (r[:-1] + r[1:]) * ds)
    rails = 2 * RAIL * ds.sum()
    frames = FRAME * dth * r[list(p.frame_rows)].sum()
    return skin + rails + frames + NSM


@pytest.fixture(scope="module")
def fe():
    return build_sector_fe(panel())


@pytest.fixture(scope="module")
def mm(fe):
    return modal_model(fe, 250.0, 0.02, theta_span=SPAN)


def test_sturm_count_matches_dense_eigenvalues():
    # Sylvester's law of inertia (e.g. Bathe, Finite Element Procedures, 11.4.3): negative
    # pivots of K - sigma M = number of eigenvalues below sigma.
    f = build_sector_fe(panel(6, 4))
    lam = sla.eigh(f.K.toarray(), f.M.toarray(), eigvals_only=True)
    for sigma in (lam[8] * 0.5 + lam[9] * 0.5, (2 * np.pi * 100) ** 2):
        assert sturm_count(f.K, f.M, sigma) == np.count_nonzero(lam < sigma)


def test_exactly_six_rigid_modes(fe, mm):
    # Free-free body: six rigid modes (three translations, three rotations), each below
    # 1e-3 of the first elastic frequency; the 7th eigenvalue is the first elastic one.
    f1 = mm.normal_frequencies_hz[0]
    assert len(mm.rigid_frequencies_hz) == 6
    assert np.all(mm.rigid_frequencies_hz < 1e-3 * f1)
    assert sturm_count(fe.K, fe.M, (2 * np.pi * 1e-3 * f1) ** 2) == 6
    # exact rigid motions carry no strain energy: K Phi_r = 0 to round-off
    Phi = rigid_body_modes(fe.coords, mm.cg_vehicle)
    ratio = np.abs(Phi.T @ (fe.K @ Phi)).max() / np.abs(Phi.T @ (fe.M @ Phi)).max()
    assert ratio < 1e-6 * (2 * np.pi * f1) ** 2


def test_rigid_mass_equals_smooth_sector_mass(fe, mm):
    # Mass from M (Phi_r^T M Phi_r) against the analytic mass of the smooth sector
    # (Pappus' theorem for the frusta, exact arcs for the frames): within 0.5 %.
    m, cg, _ = rigid_mass_properties(fe.M, fe.coords)
    assert abs(m / exact_mass(panel()) - 1) < 0.005
    assert abs(mm.mass - m) < 1e-9 * m
    # symmetric about the mid-plane theta = 60 deg: c.g. on it, products with e_t vanish
    assert abs(np.arctan2(cg[1], cg[0]) - np.pi / 3) < 1e-9
    assert abs(mm.inertia[0, 1]) < 1e-8 * mm.inertia[0, 0]
    assert abs(mm.inertia[1, 2]) < 1e-8 * mm.inertia[0, 0]


def test_reduced_basis_eq13_and_mean_axes(fe, mm):
    # Eq 13: Psi^T M Psi = I and Psi^T K Psi = diag(Omega^2); elastic modes M-orthogonal to
    # the rigid modes (no momentum: mean-axis frame); stored shapes = Psi translations in
    # body axes.
    red = reduced_modes(fe, 250.0)
    Psi, w2, Phi_r = red["Psi"], red["w2"], red["Phi_r"]
    assert np.allclose(Psi.T @ (fe.M @ Psi), np.eye(len(w2)), atol=1e-8)
    assert np.allclose(Psi.T @ (fe.K @ Psi), np.diag(w2), atol=1e-8 * w2.max())
    assert np.abs(Phi_r.T @ (fe.M @ Psi)).max() < 1e-8
    assert np.allclose(mm.omega**2, w2)
    n = len(fe.coords)
    u = Psi.reshape(n, DOF, -1)[:, :3, 3]
    assert np.allclose(mm.vertex_shapes[:, :, 3], u @ mm.body_rotation, atol=1e-12)
    assert mm.n_modes == mm.n_normal + mm.n_attachment
    assert mm.n_attachment == sum(len(s) for s in mm.joint_s)
    # attachment modes do not disturb the low spectrum (Eq 11 is block-diagonal)
    assert np.allclose(mm.final_frequencies_hz[:5], mm.normal_frequencies_hz[:5], rtol=1e-6)
    # body frame: origin at the c.g., e_r through mid-arc
    assert np.allclose(mm.body_rotation[:, 0], [np.cos(np.pi / 3), np.sin(np.pi / 3), 0])
    assert np.allclose(mm.rigid_shapes[7, :, 5], np.cross([0, 0, 1.0], mm.vertices[7]))
    m = mm.mass
    # c.g. at the body origin: mass-weighted vertex positions are not exact (consistent M),
    # so check through M: first moment about the c.g. vanishes
    Phi = rigid_body_modes(fe.coords, mm.cg_vehicle)
    assert np.abs((Phi.T @ (fe.M @ Phi))[0:3, 3:6]).max() < 1e-9 * m


def inertia_relief_errors(fe, cutoff_hz=250.0, col=None):
    """Relative error (2-norm over all joint-node translations) of the reduced model's static
    inertia-relief deflection under a unit separation force at joint node ``col`` of edge 0:
    returns (with attachment modes, normal modes only, rigid momentum of the reference, the
    reduced_modes dict). The reference is an independent full FE solve (other clamp node)."""
    K, M = fe.K, fe.M
    red = reduced_modes(fe, cutoff_hz)
    Phi_r, Phi_n, lam_n, Psi, w2 = (red[k] for k in ("Phi_r", "Phi_n", "lam_n", "Psi", "w2"))
    col = len(fe.joint_nodes[0]) // 2 if col is None else col
    f = joint_load_vectors(K.shape[0], fe.joint_nodes, fe.joint_dirs)[:, [col]]
    _, U = attachment_modes(K, M, Phi_r, Phi_n, lam_n, f, clamp=np.arange(18, 24))
    jn = np.concatenate(fe.joint_nodes)
    jd = (DOF * jn[:, None] + np.arange(3)[None, :]).ravel()
    f, u_full = f[:, 0], U[jd, 0]
    u_red = (Psi[jd] / w2) @ (Psi.T @ f)                  # sum_k psi_k psi_k^T f / Omega_k^2
    u_nm = (Phi_n[jd] / lam_n) @ (Phi_n.T @ f)            # normal modes only
    err_red = np.linalg.norm(u_red - u_full) / np.linalg.norm(u_full)
    err_nm = np.linalg.norm(u_nm - u_full) / np.linalg.norm(u_full)
    # the inertia-relief solution is the M-orthogonal (mean-axis) one
    mom = np.abs(Phi_r.T @ (M @ U[:, 0])).max() / np.sqrt(red["mass"]) / np.abs(U).max()
    return err_red, err_nm, mom, red


def test_attachment_modes_earn_their_place(fe):
    # Paper Eq 9 (attachment modes with inertia relief; residual flexibility of MacNeal 1971,
    # Craig & Chang 1977): unit separation force at a joint node balanced by rigid-body
    # inertia. With attachment modes the reduced model reproduces the full FE deflection at
    # the joint nodes (< 1 %, in fact to round-off: the residual flexibility is complete for
    # loads at the joint DOFs); normal modes alone leave the truncated modes' static part out.
    # On this stiff railed sector that part is small (order 0.1 %): the test asserts the
    # attachment modes remove it by orders of magnitude and prints both numbers.
    err_red, err_nm, mom, _ = inertia_relief_errors(fe)
    print(f"\ninertia-relief joint deflection error: with attachment modes {err_red:.2e}, "
          f"normal modes only {err_nm:.2e}")
    assert err_red < 0.01
    assert err_red < 1e-3 * err_nm
    assert mom < 1e-9


def test_stored_joint_flexibility_is_the_full_fe_solution(fe, mm):
    # mm.joint_flexibility (F^T U of the build) against an independent inertia-relief solve
    # (another clamp node: any statically determinate support gives the same solution), and
    # the reduced model's flexibility at the joint nodes equals it (attachment modes complete
    # the residual flexibility for loads at the joint DOFs: MacNeal 1971).
    from plfsep_mb.physics.structure.flexibility import reduced_joint_flexibility
    red = reduced_modes(fe, 250.0)
    F = joint_load_vectors(fe.K.shape[0], fe.joint_nodes, fe.joint_dirs)
    _, U = attachment_modes(fe.K, fe.M, red["Phi_r"], red["Phi_n"], red["lam_n"], F,
                            clamp=np.arange(18, 24))
    G = F.T @ U
    scale = np.abs(G).max()
    assert np.abs(mm.joint_flexibility - G).max() < 1e-8 * scale
    assert np.abs(reduced_joint_flexibility(mm) - G).max() < 1e-6 * scale
    Gn = (F.T @ red["Phi_n"] / red["lam_n"]) @ (red["Phi_n"].T @ F)
    assert np.abs(mm.joint_flexibility_normal - Gn).max() < 1e-8 * scale
    # the truncated modes' static part is positive: normal modes alone are too stiff
    assert np.linalg.eigvalsh(G - Gn).min() > -1e-9 * scale


def test_attachment_check_of_unpaired_edges_keeps_the_open_joint_part(mm):
    # An external model whose two edges' joint nodes are not at the same heights cannot be paired
    # across a joint: the riveted part is left out with the reason, the open-joint part stays.
    import dataclasses
    from plfsep_mb.physics.structure.flexibility import attachment_check
    rivets = np.linspace(0.0, mm.joint_s[0][-1], 200)
    both = attachment_check(mm, rivets, 2.75e7)
    shifted = dataclasses.replace(mm, joint_s=(mm.joint_s[0], mm.joint_s[1] + 0.01))
    one = attachment_check(shifted, rivets, 2.75e7)
    assert "riveted_opening_error" in both["normal_only"] and "not evaluated" in one["riveted"]
    assert "riveted_opening_error" not in one["reduced"]
    assert one["reduced"]["free_deflection_error"]["max"] < 1e-6


def test_riveted_response_of_uncoupled_nodes():
    # Rivets at the joint nodes (the spline is then the identity) and a diagonal flexibility g:
    # the unit force at a node is shared between the structure (flexibility g) and its rivet
    # (stiffness k), so the opening is g / (1 + g k) and the rivet carries g k / (1 + g k).
    from plfsep_mb.physics.structure.flexibility import riveted_response
    s = np.linspace(0.0, 3.0, 7)
    g = np.linspace(1e-8, 4e-8, 7)
    k = 5e7
    delta, r = riveted_response(np.diag(g), s, s, k)
    assert np.allclose(np.diag(delta), g / (1 + g * k), rtol=1e-9)
    assert np.allclose(np.diag(r), g * k / (1 + g * k), rtol=1e-9)
    assert np.abs(delta - np.diag(np.diag(delta))).max() < 1e-12 * g.max()


def test_joint_helpers_are_adjoint(mm):
    # Work identity: f . (Psi Q) = (Psi^T f) . Q at the joint nodes (Eqs 13-14), and the
    # strain energy of a mode with unit coordinate is Omega^2/2.
    rng = np.random.default_rng(3)
    Q = rng.normal(size=mm.n_modes)
    f0 = rng.normal(size=(len(mm.joint_s[0]), 3))
    f1 = rng.normal(size=(len(mm.joint_s[1]), 3))
    u0, u1 = mm.joint_displacements(Q)
    assert np.isclose(np.sum(f0 * u0) + np.sum(f1 * u1), mm.modal_forces(f0, f1) @ Q)
    e = np.zeros(mm.n_modes)
    e[2] = 1.0
    assert np.isclose(mm.strain_energy(e), 0.5 * mm.omega[2] ** 2)
