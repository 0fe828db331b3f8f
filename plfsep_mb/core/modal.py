"""Compiled modal recurrence: the exact piecewise-linear step of decoupled damped oscillators.

Q_{n+1} = a_qq Q_n + a_qv V_n + b_q0 f_n + b_q1 f_{n+1},  V_{n+1} = a_vq Q_n + a_vv V_n + b_v0 f_n + b_v1 f_{n+1}
(Chopra, "Dynamics of Structures", sec. 5.2; coefficients from `physics.multibody.flexible`), packed
as `coef` (8, n): a_qq, a_qv, a_vq, a_vv, b_q0, b_q1, b_v0, b_v1. Also the modal energies.
"""

from __future__ import annotations

from numba import njit


@njit(cache=True, error_model="numpy")
def modal_step(coef, Q, V, f0, f1, Q_out, V_out):
    """One step of the recurrence for flat arrays (Q, V, f0, f1 -> Q_out, V_out; may alias Q, V)."""
    for i in range(Q.size):
        q, v = Q[i], V[i]
        Q_out[i] = coef[0, i] * q + coef[1, i] * v + coef[4, i] * f0[i] + coef[5, i] * f1[i]
        V_out[i] = coef[2, i] * q + coef[3, i] * v + coef[6, i] * f0[i] + coef[7, i] * f1[i]


@njit(cache=True, error_model="numpy")
def modal_energy(omega, Q, V):
    """(strain, kinetic) energy (J) of mass-normalized modes: 1/2 sum Omega^2 Q^2, 1/2 sum V^2."""
    es, ek = 0.0, 0.0
    for i in range(Q.size):
        es += (omega[i] * Q[i]) ** 2
        ek += V[i] * V[i]
    return 0.5 * es, 0.5 * ek
