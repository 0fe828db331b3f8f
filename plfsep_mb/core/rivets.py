"""Compiled rivet shear law: per-rivet elastoplastic force with latched failure (DESIGN 2.5).

The law and its exact work bookkeeping are stated in `physics.joint.rivets` (the model side:
the curve from shear-test data, validation, the state); this kernel is its one implementation.
Curve arrays (SI): d (knots, m), F (N), W (cumulative area under the curve, J); k = F_1/d_1 the
elastic stiffness (N/m), d_1 / F_1 the end of the elastic segment, d_f the failure displacement.
State arrays per rivet: opening, plastic set, max opening (m), failed flags, work (J).
"""

from __future__ import annotations

import math

from numba import njit

from . import status as S


@njit(cache=True, error_model="numpy")
def _seg(d, x):
    """Index i of the curve segment [d_i, d_i+1] holding x (clamped to the first / last)."""
    n = d.size
    if x <= d[0]:
        return 0
    if x >= d[n - 1]:
        return n - 2
    lo, hi = 0, n - 1
    while hi - lo > 1:
        mid = (lo + hi) // 2
        if d[mid] <= x:
            lo = mid
        else:
            hi = mid
    return lo


@njit(cache=True, error_model="numpy")
def backbone_force(d, F, x):
    """Test-curve force F_b(x) (N), linear between the knots, held at the end values outside."""
    if x <= d[0]:
        return F[0]
    if x >= d[d.size - 1]:
        return F[F.size - 1]
    i = _seg(d, x)
    return F[i] + (F[i + 1] - F[i]) * (x - d[i]) / (d[i + 1] - d[i])


@njit(cache=True, error_model="numpy")
def backbone_work(d, F, W, x):
    """Area under the test curve from 0 to x (J), exact for the piecewise-linear curve."""
    x = min(max(x, 0.0), d[d.size - 1])
    i = _seg(d, x)
    slope = (F[i + 1] - F[i]) / (d[i + 1] - d[i])
    h = x - d[i]
    return W[i] + F[i] * h + 0.5 * slope * h * h


@njit(cache=True, error_model="numpy")
def rivet_step(d, F, W, k, d1, F1, d_f, opening, plastic, max_opening, failed, work, delta, scale,
               force, newly, info):
    """Advance every rivet to shear displacement delta (m); state in place.

    F = s clip(k (delta - delta_p), -Y, upper), Y = max(F_1, F_b(delta_max)), upper = F_b(delta) beyond
    max(delta_max, d_1) else Y; latched failure at |delta| >= d_f; exact work increment
    s [(F_new^2 - F_old^2) / 2k + plastic dissipation] for delta linear within the step.
    force (N, positive pulls the rails together) and newly (failed in this step) are outputs.
    Returns a status (non-finite displacement: located in info[1]).
    """
    for i in range(delta.size):
        newly[i] = False
        if failed[i]:
            force[i] = 0.0
            continue
        d_new = delta[i]
        if not math.isfinite(d_new):
            info[1], info[2] = i, d_new
            return S.RIVET_NONFINITE_OPENING
        s = scale[i]
        d_old, dp_old, dmax_old = opening[i], plastic[i], max_opening[i]
        fail_now = abs(d_new) >= d_f
        # past failure the rivet is gone: integrate the work only up to the failure displacement
        d_e = min(max(d_new, -d_f), d_f)
        knee = max(dmax_old, d1)
        # below d_1 the backbone is the elastic line, so F_b(delta_max) <= F_1 there
        y_old = F1 if dmax_old <= d1 else max(F1, backbone_force(d, F, dmax_old))
        trial = k * (d_e - dp_old)
        beyond = d_e > knee
        upper = backbone_force(d, F, min(d_e, d_f)) if beyond else y_old
        f = min(max(trial, -y_old), upper)
        dp_new = d_e - f / k
        # plastic dissipation, closed form; beyond the knee the elastic line lies above the concave
        # backbone, so it is flow
        diss = 0.0
        if trial > upper or beyond:
            d_cap = dp_old + y_old / k
            cap_len = max(0.0, min(d_e, knee) - d_cap)
            diss += y_old * cap_len
            if beyond:
                f_knee = backbone_force(d, F, knee)
                diss += (backbone_work(d, F, W, d_e) - backbone_work(d, F, W, knee)) \
                    - (upper * upper - f_knee * f_knee) / (2.0 * k)
        if trial < -y_old:
            diss += y_old * max(0.0, (dp_old - y_old / k) - d_e)
        f_old = k * (d_old - dp_old)
        work[i] += s * ((f * f - f_old * f_old) / (2.0 * k) + diss)
        plastic[i] = dp_new
        max_opening[i] = max(dmax_old, d_e)
        opening[i] = d_e
        if fail_now:
            failed[i] = True
            newly[i] = True
            force[i] = 0.0
        else:
            force[i] = s * f
    return S.OK
