"""Geometry: exact thin-shell mass properties, fairing area, profile continuity, stations."""

import math

import numpy as np
import pytest

from plfsep_mb.physics.geometry import (SECTOR_SPANS, frame_heights, make_profile, polyline_mass_properties,
                                revolution_mesh, sector_mesh, shell_mass_properties)

R, L, SIGMA = 2.54, 10.0, 14.0


def cylinder_sector(n_theta=120, n_z=20, alpha=math.pi / 3):
    z = np.linspace(0.0, L, n_z + 1)
    return revolution_mesh(np.full_like(z, R), z, (-alpha, alpha), n_theta)


def test_cylindrical_sector_mass_properties_match_thin_shell_analytic():
    # Analytic thin circular-cylinder shell sector (radius R, length L, half-angle α, areal mass σ),
    # integrating dm = σ R dφ dz over φ ∈ [-α, α], z ∈ [0, L] (e.g. Meriam & Kraige, Dynamics, App. B):
    #   m = 2 α σ R L,  x_cg = R sin α / α,
    #   Ixx = σ R³ L (α - sin α cos α) + m L²/12,
    #   Iyy = σ R³ L (α + sin α cos α) + m L²/12 - m x_cg²,  Izz = m R² - m x_cg².
    alpha = math.pi / 3
    v, f = cylinder_sector(alpha=alpha)
    mp = shell_mass_properties(v, f, SIGMA)
    m = 2 * alpha * SIGMA * R * L
    xcg = R * math.sin(alpha) / alpha
    sc = math.sin(alpha) * math.cos(alpha)
    ixx = SIGMA * R**3 * L * (alpha - sc) + m * L**2 / 12
    iyy = SIGMA * R**3 * L * (alpha + sc) + m * L**2 / 12 - m * xcg**2
    izz = m * R**2 - m * xcg**2
    assert mp.mass == pytest.approx(m, rel=1e-3)
    assert math.hypot(mp.cg[0], mp.cg[1]) == pytest.approx(xcg, rel=1e-3)
    assert mp.cg[2] == pytest.approx(L / 2, rel=1e-9)
    principal = np.sort(np.linalg.eigvalsh(mp.inertia))
    assert principal == pytest.approx(np.sort([ixx, iyy, izz]), rel=1e-3)
    # products of inertia vanish in the sector's symmetry axes
    assert abs(mp.inertia[0, 2]) < 1e-9 * ixx and abs(mp.inertia[1, 2]) < 1e-9 * ixx


def test_coarse_mesh_is_not_accurate_enough_so_the_check_can_fail():
    v, f = cylinder_sector(n_theta=3)
    mp = shell_mass_properties(v, f, SIGMA)
    assert abs(mp.mass / (2 * math.pi / 3 * SIGMA * R * L) - 1) > 1e-3


def test_full_fairing_area_matches_profile_analytic():
    # Area of a surface of revolution: Pappus-Guldinus for each straight generator (π (r0 + r1) ℓ),
    # 2π rc h for the spherical cap.
    p = make_profile(56 * 0.3048, 5.08, math.radians(15), 1.30, math.radians(25), 0.45)
    area = sum(shell_mass_properties(*sector_mesh(p, span, 96, 400), 1.0).mass for span in SECTOR_SPANS.values())
    R0, rb, rc = 2.54, 1.30, 0.45
    t1, t2 = math.radians(15), math.radians(25)
    rt = rc * math.cos(t2)
    analytic = (2 * math.pi * R0 * p.cylinder_length + math.pi * (R0 + rb) * (R0 - rb) / math.sin(t1)
                + math.pi * (rb + rt) * (rb - rt) / math.sin(t2) + 2 * math.pi * rc**2 * (1 - math.sin(t2)))
    assert p.surface_area() == pytest.approx(analytic, rel=1e-12)
    assert area == pytest.approx(analytic, rel=1e-3)


def test_ring_line_mass_inertia():
    # A full ring of line mass μ: m = 2π R μ, Izz = m R², Ixx = Iyy = m R²/2 (exact for fine polylines).
    t = np.linspace(0, 2 * math.pi, 2001)
    pts = np.stack([R * np.cos(t), R * np.sin(t), np.zeros_like(t)], 1)
    mp = polyline_mass_properties(pts, 2.0)
    m = 2 * math.pi * R * 2.0
    assert mp.mass == pytest.approx(m, rel=1e-5)
    assert np.diag(mp.inertia) == pytest.approx([m * R**2 / 2, m * R**2 / 2, m * R**2], rel=1e-5)


def test_profile_is_continuous_with_unit_tangents_and_heights_invert():
    p = make_profile(56 * 0.3048, 5.08, math.radians(15), 1.30, math.radians(25), 0.45)
    s = np.linspace(0, p.length, 5001)
    r, z = p.rz(s)
    assert np.max(np.hypot(np.diff(r), np.diff(z))) <= (s[1] - s[0]) * (1 + 1e-9)  # arc-length parametrization
    dr, dz = p.tangent(s)
    assert np.hypot(dr, dz) == pytest.approx(1.0, abs=1e-12)
    assert r[0] == pytest.approx(2.54) and r[-1] == pytest.approx(0.0, abs=1e-12)
    assert z[-1] == pytest.approx(56 * 0.3048)
    for h in (0.0, 52 * 0.0254, 437 * 0.0254, 653 * 0.0254, 16.9):
        assert p.rz(p.s_at_height(h))[1] == pytest.approx(h, abs=1e-9)


def test_sector_mesh_normals_point_outward():
    p = make_profile(17.0, 5.08, math.radians(15), 1.30, math.radians(25), 0.45)
    v, f = sector_mesh(p, SECTOR_SPANS["S2"], 12, 40)
    tri = v[f]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    centroid = tri.mean(1)
    radial = centroid.copy()
    radial[:, 2] = 0.0
    assert np.all(np.einsum("ij,ij->i", n, radial) > 0)


def test_frames_at_base_spacing_and_breaks():
    p = make_profile(17.0688, 5.08, math.radians(15), 1.30, math.radians(25), 0.45)
    z = frame_heights(p, 1.5)
    assert z[0] == 0.0 and np.all(np.diff(z) > 0)
    assert np.min(np.abs(z - p.cylinder_length)) < 1e-8
