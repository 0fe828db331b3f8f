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
    end conditions, de Boor 1978). Outside the node range (e.g. the nose cap above the top
    structural row) the spline is continued *linearly* with its end value and slope.
    """
    return spline_matrix_from_map(build_spline_map(s_nodes, s_query))


def interpolate(S, u_nodes):
    """u_cells = S u_nodes; ``u_nodes`` (n_nodes, ...) -> (n_query, ...)."""
    return np.tensordot(S, u_nodes, axes=(1, 0))


def lump(S, f_cells):
    """f_nodes = S^T f_cells (same virtual work); ``f_cells`` (n_query, ...) -> (n_nodes, ...)."""
    return np.tensordot(S.T, f_cells, axes=(1, 0))
