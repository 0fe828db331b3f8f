"""The not-a-knot cubic spline along a joint (DESIGN 2.4), evaluated through its banded system.

Joint nodes rarely coincide with rivets or gas cells: a nodal field y (n nodes at arc lengths s_i)
is interpolated to the query points by the not-a-knot cubic spline, and point forces are lumped back
with the transpose of the same linear map, so the virtual work is the same on both sides.

The spline is written with its nodal slopes m (de Boor 1978; the formulation of
`scipy.interpolate.CubicSpline`): A m = B y with A tridiagonal (interior rows
dx_i m_{i-1} + 2 (dx_{i-1} + dx_i) m_i + dx_{i-1} m_{i+1} = 3 (dx_i d_{i-1} + dx_{i-1} d_i), d_i the
secant slopes; first and last rows the not-a-knot conditions) and B banded (3 entries per row). On
[s_i, s_i+1] the value is the cubic Hermite form u = h00 y_i + h10 dx m_i + h01 y_i+1 + h11 dx m_i+1;
beyond the end nodes the spline is continued linearly with its end value and slope. So

    u_q = wy0 y_i + wy1 y_i+1 + wm0 m_i + wm1 m_i+1,     m = A^-1 B y               (forward)
    g = Wyᵀ f + Bᵀ A^-T (Wmᵀ f)                                                      (adjoint = Sᵀ f)

both O(nodes + queries) with the Thomas algorithm (A is factored once, without pivoting: its pivots
are dx_1, dx_0 + dx_1, ... > 0). `SplineMap` holds the factors and query weights (model data).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit


@dataclass(frozen=True, eq=False)
class SplineMap:
    """Banded not-a-knot spline from n nodes to q query points (arrays for the kernels).

    bands (6, n): A's sub-diagonal, Thomas c' and reciprocal pivots, then the same for Aᵀ; B (n, 3) and
    B_start (n,): row i of B has entries at columns B_start[i] .. + 2; q_index (q,): left node of each
    query's interval; q_weight (q, 4): wy0, wy1, wm0, wm1.
    """

    s_nodes: np.ndarray
    s_query: np.ndarray
    bands: np.ndarray
    B: np.ndarray
    B_start: np.ndarray
    q_index: np.ndarray
    q_weight: np.ndarray

    @property
    def n_nodes(self) -> int:
        return self.s_nodes.size


def _thomas_factors(sub, diag, sup):
    """Forward-sweep factors (c', 1 / pivot) of a tridiagonal matrix (sub[0] and sup[-1] unused)."""
    n = diag.size
    cp, piv = np.zeros(n), np.zeros(n)
    piv[0] = diag[0]
    cp[0] = sup[0] / piv[0] if n > 1 else 0.0
    for i in range(1, n):
        piv[i] = diag[i] - sub[i] * cp[i - 1]
        cp[i] = sup[i] / piv[i] if i < n - 1 else 0.0
    if np.any(piv == 0.0):
        raise ValueError("spline system is singular (repeated joint-node positions?)")
    # the solve multiplies by the reciprocals: no division in its serial chain
    return cp, 1.0 / piv


def build_spline_map(s_nodes, s_query) -> SplineMap:
    """SplineMap of the not-a-knot cubic spline through nodes at `s_nodes` (m, strictly increasing,
    at least 4) evaluated at `s_query` (m)."""
    x = np.asarray(s_nodes, dtype=float)
    sq = np.asarray(s_query, dtype=float)
    n = x.size
    if n < 4:
        raise ValueError(f"the joint spline needs at least 4 joint nodes, got {n}")
    if np.any(np.diff(x) <= 0):
        raise ValueError("joint-node arc lengths must be strictly increasing")
    dx = np.diff(x)
    sub, diag, sup = np.zeros(n), np.zeros(n), np.zeros(n)
    B = np.zeros((n, 3))
    B_start = np.zeros(n, dtype=np.int64)
    # interior rows: 3 (dx_i d_{i-1} + dx_{i-1} d_i), d_k = (y_{k+1} - y_k) / dx_k
    for i in range(1, n - 1):
        sub[i], diag[i], sup[i] = dx[i], 2.0 * (dx[i - 1] + dx[i]), dx[i - 1]
        B_start[i] = i - 1
        a, b = 3.0 * dx[i] / dx[i - 1], 3.0 * dx[i - 1] / dx[i]
        B[i] = (-a, a - b, b)
    # not-a-knot at the first interior node (third derivative continuous)
    d = x[2] - x[0]
    diag[0], sup[0] = dx[1], d
    c0, c1 = (dx[0] + 2.0 * d) * dx[1] / d, dx[0] ** 2 / d
    B[0] = (-c0 / dx[0], c0 / dx[0] - c1 / dx[1], c1 / dx[1])
    B_start[0] = 0
    # ... and at the last interior node
    d = x[-1] - x[-3]
    diag[-1], sub[-1] = dx[-2], d
    c0, c1 = dx[-1] ** 2 / d, (2.0 * d + dx[-1]) * dx[-2] / d
    B[-1] = (-c0 / dx[-2], c0 / dx[-2] - c1 / dx[-1], c1 / dx[-1])
    B_start[-1] = n - 3
    cp, piv = _thomas_factors(sub, diag, sup)
    # Aᵀ: its sub-diagonal is A's super-diagonal shifted down one row, and vice versa
    subT = np.zeros(n)
    subT[1:] = sup[:-1]
    supT = np.zeros(n)
    supT[:-1] = sub[1:]
    cpT, pivT = _thomas_factors(subT, diag, supT)
    bands = np.stack([sub, cp, piv, subT, cpT, pivT])
    # query weights
    idx = np.clip(np.searchsorted(x, sq, side="right") - 1, 0, n - 2)
    w = np.zeros((sq.size, 4))
    h = dx[idx]
    t = np.clip((sq - x[idx]) / h, 0.0, 1.0)
    w[:, 0] = 2 * t ** 3 - 3 * t ** 2 + 1
    w[:, 1] = -2 * t ** 3 + 3 * t ** 2
    w[:, 2] = h * (t ** 3 - 2 * t ** 2 + t)
    w[:, 3] = h * (t ** 3 - t ** 2)
    lo, hi = sq < x[0], sq > x[-1]
    w[lo] = np.stack([np.ones(lo.sum()), np.zeros(lo.sum()), sq[lo] - x[0], np.zeros(lo.sum())], axis=1)
    w[hi] = np.stack([np.zeros(hi.sum()), np.ones(hi.sum()), np.zeros(hi.sum()), sq[hi] - x[-1]], axis=1)
    for a in (x, sq, bands, B, B_start, idx, w):
        a.setflags(write=False)
    return SplineMap(x, sq, bands, B, B_start, idx.astype(np.int64), w)


@njit(cache=True, error_model="numpy")
def _thomas(sub, cp, inv_piv, rhs, out):
    n = rhs.size
    out[0] = rhs[0] * inv_piv[0]
    for i in range(1, n):
        out[i] = (rhs[i] - sub[i] * out[i - 1]) * inv_piv[i]
    for i in range(n - 2, -1, -1):
        out[i] -= cp[i] * out[i + 1]


@njit(cache=True, error_model="numpy")
def spline_slopes(bands, B, B_start, n, y, m):
    """m = A^-1 B y: the nodal slopes of the spline of the nodal values y[:n] (into m[:n])."""
    rhs = np.empty(n)
    for i in range(n):
        j = B_start[i]
        rhs[i] = B[i, 0] * y[j] + B[i, 1] * y[j + 1] + B[i, 2] * y[j + 2]
    _thomas(bands[0, :n], bands[1, :n], bands[2, :n], rhs, m[:n])


@njit(cache=True, error_model="numpy")
def spline_value(q_index, q_weight, y, m, q):
    """u_q: the spline of the nodal values y with slopes m (spline_slopes) at query point q."""
    i = q_index[q]
    w = q_weight[q]
    return w[0] * y[i] + w[1] * y[i + 1] + w[2] * m[i] + w[3] * m[i + 1]


@njit(cache=True, error_model="numpy")
def spline_forward(bands, B, B_start, q_index, q_weight, n, y, out):
    """u = S y: the spline of the nodal values y[:n] at the query points (into out)."""
    m = np.empty(n)
    spline_slopes(bands, B, B_start, n, y, m)
    for q in range(q_index.size):
        out[q] = spline_value(q_index, q_weight, y, m, q)


@njit(cache=True, error_model="numpy")
def spline_adjoint_at(bands, B, B_start, q_index, q_weight, n, queries, n_queries, f, x, out, sums):
    """g = Sᵀ f for point values f that are zero except at the query points queries[:n_queries]
    (ascending; f is read only there): lumped to the n nodes (into out[:n]); same virtual work.
    Also sums = (Σ f_q, Σ f_q x_q) over those points (x (q, 3): e.g. their positions, for the
    resultant and moment of the forces): the loop over the points is bound by its chains of adds, so
    these four more come nearly free here (each summed in ascending order of the points)."""
    gm = np.zeros(n)
    for i in range(n):
        out[i] = 0.0
    # the queries are ascending, so those of one node interval come in a run: summed in registers,
    # added to the interval's two nodes once (no store-to-load chain through out)
    i_run = q_index[queries[0]] if n_queries > 0 else 0
    a0, a1, a2, a3 = 0.0, 0.0, 0.0, 0.0
    total, sx, sy, sz = 0.0, 0.0, 0.0, 0.0
    for t in range(n_queries + 1):
        i = q_index[queries[t]] if t < n_queries else -1
        if i != i_run:
            out[i_run] += a0
            out[i_run + 1] += a1
            gm[i_run] += a2
            gm[i_run + 1] += a3
            a0, a1, a2, a3 = 0.0, 0.0, 0.0, 0.0
            i_run = i
        if t < n_queries:
            q = queries[t]
            fq = f[q]
            a0 += q_weight[q, 0] * fq
            a1 += q_weight[q, 1] * fq
            a2 += q_weight[q, 2] * fq
            a3 += q_weight[q, 3] * fq
            total += fq
            sx += fq * x[q, 0]
            sy += fq * x[q, 1]
            sz += fq * x[q, 2]
    sums[0], sums[1], sums[2], sums[3] = total, sx, sy, sz
    lam = np.empty(n)
    _thomas(bands[3, :n], bands[4, :n], bands[5, :n], gm, lam)
    for i in range(n):
        j = B_start[i]
        out[j] += B[i, 0] * lam[i]
        out[j + 1] += B[i, 1] * lam[i]
        out[j + 2] += B[i, 2] * lam[i]


@njit(cache=True, error_model="numpy")
def spline_adjoint(bands, B, B_start, q_index, q_weight, n, f, out):
    """g = Sᵀ f: the point values f lumped to the n nodes (into out[:n]); same virtual work."""
    q = q_index.size
    spline_adjoint_at(bands, B, B_start, q_index, q_weight, n, np.arange(q), q, f, np.zeros((q, 3)), out,
                      np.empty(4))


def spline_matrix_from_map(sm: SplineMap) -> np.ndarray:
    """The dense (q, n) matrix S of a SplineMap (column j: the spline of the j-th unit vector)."""
    n = sm.n_nodes
    S = np.empty((sm.s_query.size, n))
    e = np.zeros(n)
    col = np.empty(sm.s_query.size)
    for j in range(n):
        e[:] = 0.0
        e[j] = 1.0
        spline_forward(sm.bands, sm.B, sm.B_start, sm.q_index, sm.q_weight, n, e, col)
        S[:, j] = col
    return S
