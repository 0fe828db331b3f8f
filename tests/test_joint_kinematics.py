"""Joint kinematics: sign conventions, sqrt(3) relations, action = reaction, power balance.

References: the conventions of DESIGN 2.1/2.7 and plfsep_mb/joint/kinematics.py; the lumped relations of
shared/reference/titan4_public_data.md ("net outward force on a sector is sqrt(3) times the joint line
force; a joint gap opens at sqrt(3) times the sector's outward speed"); rigid-body kinematics
v = v_o + w x r (Goldstein, "Classical Mechanics", ch. 4).
"""

import numpy as np
import pytest

from plfsep_mb.physics.joint.kinematics import (
    JOINT_ANGLES,
    JOINT_SIDES,
    SECTOR_START,
    e_r,
    e_theta,
    joint_frame,
    material_point_motion,
    rail_opening,
    relative_components,
    separation_direction,
    side_forces,
)

SPINE = SECTOR_START + np.pi / 3  # mid-angle of each sector


def test_basis_vectors():
    np.testing.assert_allclose(e_theta(0.0), [0, 1, 0])
    th = np.linspace(0, 2 * np.pi, 7)
    np.testing.assert_allclose(e_theta(th), np.cross([0, 0, 1], e_r(th)), atol=1e-15)


def test_sides_and_separation_directions():
    # J1 between S3 (minus, ends at 360 deg) and S1 (plus, starts at 0); J2: S1|S2; J3: S2|S3.
    np.testing.assert_array_equal(JOINT_SIDES, [[2, 0], [0, 1], [1, 2]])
    for j, th in enumerate(JOINT_ANGLES):
        minus, plus = JOINT_SIDES[j]
        assert SECTOR_START[plus] == pytest.approx(th)  # plus sector starts at the joint
        assert (SECTOR_START[minus] + 2 * np.pi / 3) % (2 * np.pi) == pytest.approx(th)  # minus ends there
        # the separation direction of each side points into that side's sector
        assert np.dot(e_r(SPINE[plus]) - e_r(th), separation_direction(th, "plus")) > 0
        assert np.dot(e_r(SPINE[minus]) - e_r(th), separation_direction(th, "minus")) > 0


def test_outward_sector_motion_opens_joints_at_sqrt3():
    # All sectors translating outward along their spines at speed u: every joint opens at sqrt(3) u.
    r, u, dt = 2.54, 3.0, 1e-3
    for j, th in enumerate(JOINT_ANGLES):
        minus, plus = JOINT_SIDES[j]
        X = np.array([[r * np.cos(th), r * np.sin(th), z] for z in (0.0, 5.0, 10.0)])
        v_m = np.broadcast_to(u * e_r(SPINE[minus]), X.shape)
        v_p = np.broadcast_to(u * e_r(SPINE[plus]), X.shape)
        d, dd = rail_opening(X + v_m * dt, X + v_p * dt, v_m, v_p, e_theta(th))
        np.testing.assert_allclose(dd, np.sqrt(3) * u, rtol=1e-14)
        np.testing.assert_allclose(d, np.sqrt(3) * u * dt, rtol=1e-12)
    # one sector alone moving outward opens both of its joints by sin(60 deg) u
    for j, th in enumerate(JOINT_ANGLES):
        minus, plus = JOINT_SIDES[j]
        X = np.zeros((1, 3))
        _, dd = rail_opening(X, X, np.zeros((1, 3)), u * e_r(SPINE[plus])[None], e_theta(th))
        assert dd[0] == pytest.approx(u * np.sqrt(3) / 2)
        _, dd = rail_opening(X, X, u * e_r(SPINE[minus])[None], np.zeros((1, 3)), e_theta(th))
        assert dd[0] == pytest.approx(u * np.sqrt(3) / 2)


def test_joint_forces_action_reaction_and_sqrt3_resultant():
    # Each joint pushes with line force F: the net force on every sector is sqrt(3) F along its spine.
    F = 1000.0
    net = np.zeros((3, 3))
    for j, th in enumerate(JOINT_ANGLES):
        minus, plus = JOINT_SIDES[j]
        f_m, f_p = side_forces(np.array([F]), e_theta(th))
        np.testing.assert_allclose(f_m + f_p, 0.0, atol=0)  # action = reaction, exactly
        net[minus] += f_m[0]
        net[plus] += f_p[0]
    for k in range(3):
        np.testing.assert_allclose(net[k], np.sqrt(3) * F * e_r(SPINE[k]), atol=1e-9)
    np.testing.assert_allclose(net.sum(axis=0), 0.0, atol=1e-9)


def test_power_equals_force_times_opening_rate_and_pair_moment():
    rng = np.random.default_rng(3)
    n = e_theta(JOINT_ANGLES[1])
    x_m, x_p = rng.normal(size=(5, 3)), rng.normal(size=(5, 3))
    v_m, v_p = rng.normal(size=(5, 3)), rng.normal(size=(5, 3))
    f = rng.normal(size=5) * 1e3
    f_m, f_p = side_forces(f, n)
    _, dd = rail_opening(x_m, x_p, v_m, v_p, n)
    power = np.sum(f_m * v_m + f_p * v_p, axis=1)
    np.testing.assert_allclose(power, f * dd, rtol=1e-12)
    # moment of the pair = (x_p - x_m) x f n; zero when the relative displacement is along n
    M = np.cross(x_m, f_m) + np.cross(x_p, f_p)
    np.testing.assert_allclose(M, np.cross(x_p - x_m, f[:, None] * n), atol=1e-9)
    x_p2 = x_m + 0.01 * n
    M2 = np.cross(x_m, f_m) + np.cross(x_p2, f_p)
    np.testing.assert_allclose(M2, 0.0, atol=1e-9)


def test_material_point_motion_and_joint_frame():
    # x = p + R X, v = R (v_o + w x X): check against a finite difference of a rotating body.
    th, w_b, v_b = 0.3, np.array([0.1, -0.4, 0.7]), np.array([1.0, 2.0, -0.5])
    X = np.array([[2.54, 0.0, 3.0], [0.0, 2.54, 10.0]])

    def rot(t):
        a = np.linalg.norm(w_b) * t
        k = w_b / np.linalg.norm(w_b)
        K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
        return np.eye(3) + np.sin(a) * K + (1 - np.cos(a)) * K @ K

    R0 = rot(th)
    x, v = material_point_motion(np.zeros(3), R0, v_b, w_b, X)
    h = 1e-6
    # body moves with constant body twist: p(t) = integral of R(t) v_b, so dx/dt = R (v_b + w x X)
    x_fd = (rot(th + h) - rot(th - h)) @ X.T / (2 * h)
    np.testing.assert_allclose(v, (R0 @ v_b)[None] + x_fd.T, rtol=1e-8, atol=1e-9)
    np.testing.assert_allclose(x, X @ R0.T)
    # joint frame at J2 on a cylinder: n = e_theta, t = e_z, m = e_r (outward)
    n, t, m = joint_frame(JOINT_ANGLES[1], np.array([[0, 0, 1.0], [0.1, 0.1, 1.0]]))
    np.testing.assert_allclose(n[0], e_theta(JOINT_ANGLES[1]), atol=1e-15)
    np.testing.assert_allclose(t[0], [0, 0, 1])
    np.testing.assert_allclose(m[0], e_r(JOINT_ANGLES[1]), atol=1e-15)
    np.testing.assert_allclose(np.sum(n * t, axis=1), 0, atol=1e-15)
    comps = relative_components(np.array([[0, 0, 2.0], [0, 0, 2.0]]) + 3 * n, n, t, m)
    np.testing.assert_allclose(comps[0], [3, 2, 0], atol=1e-14)
