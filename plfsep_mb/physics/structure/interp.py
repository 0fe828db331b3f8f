"""Cubic-spline transfer between joint nodes and rivet / gas-cell stations (paper, "Numerical
Solution Procedure": displacements interpolated along the joint by cubic spline, forces lumped
back to the nodes).

Kernel module, SI units. The map is linear, u_cells = S u_nodes (per displacement component),
and forces are lumped with its transpose, f_nodes = S^T f_cells, so the virtual work is the
same on both sides: f_cells . (S du_nodes) = (S^T f_cells) . du_nodes.
"""
from __future__ import annotations

import numpy as np

from plfsep_mb.core.spline import build_spline_map, spline_matrix_from_map


def spline_matrix(s_nodes, s_query):
    """Dense (n_query, n_nodes) matrix of the not-a-knot cubic spline through the nodes at arc
    lengths ``s_nodes`` (m, strictly increasing, at least 4), evaluated at ``s_query`` (m).

    Column j is the spline of the j-th unit vector, built by the banded kernel the time loop uses
    (`core.spline`), so S reproduces any cubic polynomial exactly inside [s_0, s_end] (not-a-knot
    end conditions, de Boor 1978). Outside the node range the spline is continued *linearly*
    with its end value and slope (the nose cap above the top structural row when the cap is
    free; a rigid cap adds nodes that move with it, run.simulate.joint_node_fields).
    """
    return spline_matrix_from_map(build_spline_map(s_nodes, s_query))


def interpolate(S, u_nodes):
    """u_cells = S u_nodes; ``u_nodes`` (n_nodes, ...) -> (n_query, ...)."""
    return np.tensordot(S, u_nodes, axes=(1, 0))


def lump(S, f_cells):
    """f_nodes = S^T f_cells (same virtual work); ``f_cells`` (n_query, ...) -> (n_nodes, ...)."""
    return np.tensordot(S.T, f_cells, axes=(1, 0))


def rigid_extension(rim_points, origin, points):
    """(3 n_p, 3 n_rim) matrix E: translations at ``points`` (n_p, 3; m) of the rigid motion
    u(x) = t + theta x (x - origin) that best fits (least squares) the translations of the
    ``rim_points`` (n_rim, 3; m), i.e. u_points = E u_rim with u stacked per point (x, y, z).

    For a rim that moves rigidly (the rigid nose cap's top row, fe.cap_ring) the fit is exact and
    (t, theta) are the rim's translation at ``origin`` and its rotation.
    """
    def rows(x):                      # u = [I, -[x - origin]_x] (t, theta) per point
        d = np.asarray(x, float) - np.asarray(origin, float)
        A = np.zeros((len(d), 3, 6))
        A[:, :, :3] = np.eye(3)
        A[:, 0, 4], A[:, 0, 5] = d[:, 2], -d[:, 1]
        A[:, 1, 3], A[:, 1, 5] = -d[:, 2], d[:, 0]
        A[:, 2, 3], A[:, 2, 4] = d[:, 1], -d[:, 0]
        return A.reshape(-1, 6)
    return rows(points) @ np.linalg.pinv(rows(rim_points))
