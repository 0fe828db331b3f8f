"""Cubic-spline transfer between joint nodes and rivet / gas-cell stations (paper, "Numerical
Solution Procedure": displacements interpolated along the joint by cubic spline, forces lumped
back to the nodes).

Kernel module, SI units. The map is linear, u_cells = S u_nodes (per displacement component),
and forces are lumped with its transpose, f_nodes = S^T f_cells, so the virtual work is the
same on both sides: f_cells . (S du_nodes) = (S^T f_cells) . du_nodes.
"""
from __future__ import annotations

import numpy as np
from scipy.interpolate import CubicSpline


def spline_matrix(s_nodes, s_query):
    """Dense (n_query, n_nodes) matrix of the not-a-knot cubic spline through the nodes at arc
    lengths ``s_nodes`` (m, strictly increasing), evaluated at ``s_query`` (m).

    Column j is the spline of the j-th unit vector (the spline is linear in its data), so
    S reproduces any cubic polynomial exactly inside [s_0, s_end] (not-a-knot end conditions,
    de Boor 1978). Outside the node range (e.g. the nose cap above the top structural row)
    the spline is continued *linearly* with its end value and slope, which stays bounded
    instead of following the end cubic.
    """
    s_nodes = np.asarray(s_nodes, float)
    s_query = np.asarray(s_query, float)
    if np.any(np.diff(s_nodes) <= 0):
        raise ValueError("joint-node arc lengths must be strictly increasing")
    n = len(s_nodes)
    cs = CubicSpline(s_nodes, np.eye(n), axis=0, bc_type="not-a-knot", extrapolate=True)
    S = cs(np.clip(s_query, s_nodes[0], s_nodes[-1]))
    d = cs(np.clip(s_query, s_nodes[0], s_nodes[-1]), 1)
    lo = s_query < s_nodes[0]
    hi = s_query > s_nodes[-1]
    S[lo] += (s_query[lo] - s_nodes[0])[:, None] * d[lo]
    S[hi] += (s_query[hi] - s_nodes[-1])[:, None] * d[hi]
    return S


def interpolate(S, u_nodes):
    """u_cells = S u_nodes; ``u_nodes`` (n_nodes, ...) -> (n_query, ...)."""
    return np.tensordot(S, u_nodes, axes=(1, 0))


def lump(S, f_cells):
    """f_nodes = S^T f_cells (same virtual work); ``f_cells`` (n_query, ...) -> (n_nodes, ...)."""
    return np.tensordot(S.T, f_cells, axes=(1, 0))
