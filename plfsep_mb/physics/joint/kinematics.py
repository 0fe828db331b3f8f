"""Joint kinematics: rail opening from both neighbouring sectors' motion, and the joint forces on them.

Conventions (DESIGN 2.1, 2.7; fixed here for the whole code):

* Vehicle axis e_z from base to nose; a surface point is (r cos(theta), r sin(theta), z).
* Sector S1 spans theta in [0, 120 deg], S2 [120, 240], S3 [240, 360]. Joint J1 (theta = 0) lies
  between S3 and S1, J2 (120 deg) between S1 and S2, J3 (240 deg) between S2 and S3.
* At joint j (angle theta_j) the "minus" side is the sector that ENDS there and the "plus" side the
  sector that STARTS there (``JOINT_SIDES``). The separation direction of the plus side is
  +e_theta(theta_j) (into that sector) and of the minus side -e_theta(theta_j).
* The joint normal ``n = +e_theta(theta_j)`` points from the minus side into the plus side. The rail
  opening is the relative displacement along it,

      delta = [(x_plus - x0_plus) - (x_minus - x0_minus)] . n ,   d(delta)/dt = (v_plus - v_minus) . n

  (positive when the rails move apart), at material points that coincide (x0_plus = x0_minus) at t = 0
  unless reference positions are given.
* A net separating force F at a point (F = bellows thrust - rivet resistance, N) acts as
  ``+F n`` on the plus side and ``-F n`` on the minus side: the forces are internal (sum zero), and with
  a fixed ``n`` their power is exactly ``F d(delta)/dt``, so gas work and rail work balance in the energy
  audit. The moment of the pair about any point is ``(x_plus - x_minus) x F n``, which is zero while the
  relative displacement is along n and second order otherwise.
* ``n`` defaults to the initial direction (world-fixed). The rails rotate by well under a degree during
  the push phase, so the error is second order in that angle; ``mean_rail_direction`` gives the
  co-rotating alternative for large rotations (its power balance then holds only to that order).

All functions are vectorized over points (arrays of shape (n, 3)), SI units, no I/O.
"""

from __future__ import annotations

import numpy as np

#: Joint angles theta_j [rad] of J1, J2, J3.
JOINT_ANGLES = np.array([0.0, 2.0 * np.pi / 3.0, 4.0 * np.pi / 3.0])
#: Sector angular ranges [rad]: S_k spans [SECTOR_START[k], SECTOR_START[k] + 2 pi / 3].
SECTOR_START = np.array([0.0, 2.0 * np.pi / 3.0, 4.0 * np.pi / 3.0])
#: JOINT_SIDES[j] = (index of the minus-side sector, index of the plus-side sector) of joint j.
JOINT_SIDES = np.array([[2, 0], [0, 1], [1, 2]])
JOINT_NAMES = ("J1", "J2", "J3")
SECTOR_NAMES = ("S1", "S2", "S3")


def e_r(theta) -> np.ndarray:
    """Outward radial unit vector(s) (cos theta, sin theta, 0); theta [rad], shape (..., 3)."""
    th = np.asarray(theta, dtype=float)
    return np.stack([np.cos(th), np.sin(th), np.zeros_like(th)], axis=-1)


def e_theta(theta) -> np.ndarray:
    """Circumferential unit vector(s) e_z x e_r = (-sin theta, cos theta, 0); theta [rad], shape (..., 3)."""
    th = np.asarray(theta, dtype=float)
    return np.stack([-np.sin(th), np.cos(th), np.zeros_like(th)], axis=-1)


def separation_direction(theta_j, side: str) -> np.ndarray:
    """Separation direction of one side of the joint at theta_j [rad]: +e_theta for "plus", -e_theta for "minus"."""
    if side == "plus":
        return e_theta(theta_j)
    if side == "minus":
        return -e_theta(theta_j)
    raise ValueError(f"separation_direction: side must be 'plus' or 'minus', got {side!r}")


def joint_frame(theta_j: float, tangent) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Local joint frame (n, t, m) at points of the joint at theta_j [rad], each (n_pts, 3).

    n = e_theta(theta_j) (opening direction, minus -> plus), t = unit tangent along the joint (arc length
    s increasing; the given meridian tangents, re-orthogonalized to n), m = n x t (outward normal of the
    skin: e_r on the cylinder). Rivet shear acts in the (n, t) plane; n is the opening.
    """
    tan = np.atleast_2d(np.asarray(tangent, dtype=float))
    n = np.broadcast_to(e_theta(theta_j), tan.shape).copy()
    t = tan - np.sum(tan * n, axis=1, keepdims=True) * n
    norm = np.linalg.norm(t, axis=1, keepdims=True)
    if np.any(norm < 1e-12):
        raise ValueError("joint_frame: a tangent is parallel to e_theta")
    t /= norm
    m = np.cross(n, t)
    return n, t, m


def material_point_motion(p, R, v_body, w_body, X_body, u_body=None, udot_body=None):
    """World position and velocity of material points of one sector (rigid frame + elastic displacement).

    x = p + R (X + u),  v = R (v_o + w x (X + u) + u_dot)   (floating frame, body-frame twist as in Pinocchio)

    p (3,) frame origin [m] (the sector c.g.), R (3, 3) body-to-world rotation, v_body (3,) velocity of
    the origin and w_body (3,) angular velocity [rad/s], both in the body frame (Pinocchio's free-flyer
    ``v``); X_body (n, 3) undeformed body-frame coordinates [m]; u_body, udot_body (n, 3) elastic
    displacement [m] and velocity [m/s] in the body frame (mean axes). Returns (x, v), each (n, 3), world.
    """
    X = np.atleast_2d(np.asarray(X_body, dtype=float))
    y = X if u_body is None else X + u_body
    vb = np.asarray(v_body, dtype=float) + np.cross(np.asarray(w_body, dtype=float), y)
    if udot_body is not None:
        vb = vb + udot_body
    R = np.asarray(R, dtype=float)
    return np.asarray(p, dtype=float) + y @ R.T, vb @ R.T


def rail_opening(x_minus, x_plus, v_minus, v_plus, n, x0_minus=None, x0_plus=None):
    """Rail opening delta [m] and its rate [m/s] at each joint point (module conventions).

    x_*, v_* (n_pts, 3) world positions and velocities of the coincident material points on the minus
    and plus sides; n (3,) or (n_pts, 3) the joint normal (minus -> plus); x0_* optional reference
    positions (default: the points coincided at t = 0, so delta = (x_plus - x_minus) . n).
    """
    dx = np.asarray(x_plus, dtype=float) - np.asarray(x_minus, dtype=float)
    if x0_plus is not None or x0_minus is not None:
        dx = dx - (np.asarray(x0_plus, dtype=float) - np.asarray(x0_minus, dtype=float))
    dv = np.asarray(v_plus, dtype=float) - np.asarray(v_minus, dtype=float)
    n = np.asarray(n, dtype=float)
    return np.sum(dx * n, axis=-1), np.sum(dv * n, axis=-1)


def relative_components(d_rel, n, t, m) -> np.ndarray:
    """Components (opening, slide along the joint, out of skin) of relative vectors d_rel (n_pts, 3) [m or m/s]
    in the joint frame from ``joint_frame``; returns (n_pts, 3)."""
    d = np.asarray(d_rel, dtype=float)
    return np.stack([np.sum(d * n, -1), np.sum(d * t, -1), np.sum(d * m, -1)], axis=-1)


def side_forces(f_sep, n):
    """Equal and opposite world forces [N] on the two sides from the net separating force per point.

    f_sep (n_pts,) [N], positive pushing the rails apart (bellows thrust minus rivet resistance);
    n (3,) or (n_pts, 3) joint normal. Returns (f_minus, f_plus), each (n_pts, 3):
    f_plus = +f_sep n (along the plus side's separation direction), f_minus = -f_plus.
    """
    f_plus = np.asarray(f_sep, dtype=float)[:, None] * np.broadcast_to(np.asarray(n, dtype=float), (len(f_sep), 3))
    return -f_plus, f_plus


def mean_rail_direction(R_minus, R_plus, n0) -> np.ndarray:
    """Co-rotating joint normal: normalized R_minus n0 + R_plus n0 (n0 the initial normal, body axes = world at t=0).

    For large rotations only; see the module docstring on the power balance.
    """
    a = np.asarray(R_minus, dtype=float) @ np.asarray(n0, dtype=float)
    b = np.asarray(R_plus, dtype=float) @ np.asarray(n0, dtype=float)
    s = a + b
    return s / np.linalg.norm(s)
