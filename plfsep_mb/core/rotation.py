"""Unit quaternion -> rotation matrix, the one conversion of the package (Pinocchio's q layout)."""

from __future__ import annotations

import math

from numba import njit


@njit(cache=True, error_model="numpy")
def quat_to_matrix(x, y, z, w, R):
    """R (3, 3) of the quaternion (x, y, z, w) after normalisation (body -> world, Hamilton)."""
    n = math.sqrt(x * x + y * y + z * z + w * w)
    x, y, z, w = x / n, y / n, z / n, w / n
    R[0, 0] = 1.0 - 2.0 * (y * y + z * z)
    R[0, 1] = 2.0 * (x * y - z * w)
    R[0, 2] = 2.0 * (x * z + y * w)
    R[1, 0] = 2.0 * (x * y + z * w)
    R[1, 1] = 1.0 - 2.0 * (x * x + z * z)
    R[1, 2] = 2.0 * (y * z - x * w)
    R[2, 0] = 2.0 * (x * z - y * w)
    R[2, 1] = 2.0 * (y * z + x * w)
    R[2, 2] = 1.0 - 2.0 * (x * x + y * y)


@njit(cache=True, error_model="numpy")
def poses(q, p, R):
    """c.g. positions p (n, 3) and rotations R (n, 3, 3) of n free-flyers from q (7 n)."""
    for k in range(p.shape[0]):
        o = 7 * k
        p[k, 0], p[k, 1], p[k, 2] = q[o], q[o + 1], q[o + 2]
        quat_to_matrix(q[o + 3], q[o + 4], q[o + 5], q[o + 6], R[k])
