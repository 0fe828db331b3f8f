"""Compiled modal recurrence: the exact piecewise-linear step of decoupled damped oscillators.

Q_{n+1} = a_qq Q_n + a_qv V_n + b_q0 f_n + b_q1 f_{n+1},  V_{n+1} = a_vq Q_n + a_vv V_n + b_v0 f_n + b_v1 f_{n+1}
(Chopra, "Dynamics of Structures", sec. 5.2; coefficients from `physics.multibody.flexible`), packed
as `coef` (8, n): a_qq, a_qv, a_vq, a_vv, b_q0, b_q1, b_v0, b_v1. Also the modal energies and the
check of the model's validity limit on the elastic displacement (`elastic_displacement_check`).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from plfsep_mb.core.status import ELASTIC_DISPLACEMENT_LIMIT, NONFINITE_MODAL


@njit(cache=True, error_model="numpy", inline="always")
def _recurrence(coef, i, q, v, f0, f1):
    """(Q_n+1, V_n+1) of mode i from (Q_n, V_n) = (q, v) and its forces f0, f1 at the step's ends."""
    return (coef[0, i] * q + coef[1, i] * v + coef[4, i] * f0 + coef[5, i] * f1,
            coef[2, i] * q + coef[3, i] * v + coef[6, i] * f0 + coef[7, i] * f1)


@njit(cache=True, error_model="numpy")
def modal_step(coef, Q, V, f0, f1, Q_out, V_out):
    """One step of the recurrence for flat arrays (Q, V, f0, f1 -> Q_out, V_out; may alias Q, V)."""
    for i in range(Q.size):
        Q_out[i], V_out[i] = _recurrence(coef, i, Q[i], V[i], f0[i], f1[i])


@njit(cache=True, error_model="numpy")
def modal_step_damped(coef, twozw, Q, V, f, info, t):
    """modal_step in place with a zero-order hold of f (f0 = f1 = f), and the step's damping
    dissipation by the trapezoid rule, sum 2 zeta omega ((V_n + V_n+1) / 2)^2 (W; times dt: J), in
    the same pass. Returns (status, dissipation); a non-finite mode stops the pass there (info = [t,
    mode, value])."""
    loss = 0.0
    for i in range(Q.size):
        v0 = V[i]
        q1, v1 = _recurrence(coef, i, Q[i], v0, f[i], f[i])
        Q[i], V[i] = q1, v1
        if not (math.isfinite(q1) and math.isfinite(v1)):
            info[0], info[1], info[2] = t, i, q1 if not math.isfinite(q1) else v1
            return NONFINITE_MODAL, loss
        loss += twozw[i] * 0.25 * (v0 + v1) ** 2
    return 0, loss


@njit(cache=True, error_model="numpy")
def modal_energy(omega, Q, V):
    """(strain, kinetic) energy (J) of mass-normalized modes: 1/2 sum Omega^2 Q^2, 1/2 sum V^2."""
    es, ek = 0.0, 0.0
    for i in range(Q.size):
        es += (omega[i] * Q[i]) ** 2
        ek += V[i] * V[i]
    return 0.5 * es, 0.5 * ek


def displacement_check_arrays(vertex_shapes, omega):
    """The arrays of `elastic_displacement_check` from the mass-normalised vertex shapes (n, 3, m)
    and the frequencies Omega (m,) rad/s: (a_k = max_v |psi_vk| (m,), the vertex order, the shapes in
    that order (n, 3, m), the modal flexibility c_v = sum_k |psi_vk|^2 / Omega_k^2 (m^2/J) in that
    order), sorted by decreasing c_v."""
    psi = np.asarray(vertex_shapes, dtype=float)
    amp = np.sqrt(np.einsum("vcm,vcm->vm", psi, psi)).max(axis=0)
    flex = np.einsum("vcm,m->v", psi ** 2, 1.0 / np.asarray(omega, dtype=float) ** 2)
    order = np.argsort(-flex, kind="stable")
    return (np.ascontiguousarray(amp), order.astype(np.int64), np.ascontiguousarray(psi[order]),
            np.ascontiguousarray(flex[order]))


@njit(cache=True, error_model="numpy")
def elastic_displacement_check(t, Q, omega, amp, order, shapes, flex, limit, info):
    """Status of the linear modal model's validity limit: |u_v| = |sum_k psi_vk Q_k| <= limit (m) at
    every mesh vertex v of every sector (Q flat, sector-major (3 m)).

    Exact, cheap while the state is far from the limit: the sector passes at once if
    sum_k a_k |Q_k| <= limit (triangle inequality, a_k = max_v |psi_vk|); else only the vertices with
    c_v sum_k Omega_k^2 Q_k^2 > limit^2 are evaluated (Cauchy-Schwarz: |u_v|^2 <= 2 c_v E_s, E_s the
    modal strain energy, c_v the modal flexibility at v), in decreasing c_v. On failure
    info = [t, k n + vertex, |u|] (n vertices)."""
    m = omega.size
    n = order.size
    lim2 = limit * limit
    for k in range(Q.size // m if m else 0):
        q = Q[k * m: (k + 1) * m]
        bound, e2 = 0.0, 0.0
        for i in range(m):
            bound += amp[i] * abs(q[i])
            e2 += (omega[i] * q[i]) ** 2
        if bound <= limit:
            continue
        for j in range(n):
            if not e2 * flex[j] > lim2:  # sorted: no later vertex can pass the limit either
                break
            u2 = 0.0
            for c in range(3):
                u = 0.0
                for i in range(m):
                    u += shapes[j, c, i] * q[i]
                u2 += u * u
            if u2 > lim2:
                info[0], info[1], info[2] = t, k * n + order[j], np.sqrt(u2)
                return ELASTIC_DISPLACEMENT_LIMIT
    return 0
