"""Compiled rivet shear law: per-rivet elastoplastic force with latched failure (DESIGN 2.5).

The law and its exact work bookkeeping are stated in `physics.joint.rivets` (the model side:
the curve from shear-test data, validation, the state); this kernel is its one implementation.
Curve arrays (SI): d (knots, m), F (N), W (cumulative area under the curve, J); k = F_1/d_1 the
elastic stiffness (N/m), d_1 / F_1 the end of the elastic segment, d_f the failure displacement.
State arrays per rivet: opening, plastic set, max opening (m), failed flags, work (J).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from . import status as S


@njit(cache=True, error_model="numpy")
def _seg(d, x):
    """Index i of the curve segment [d_i, d_i+1] holding x (clamped to the first / last): the last
    knot among d_0 .. d_n-2 at or below x (d_0 if none; d strictly increasing). A binary search whose
    steps are selects, not branches (which would be unpredictable from rivet to rivet)."""
    lo = 0
    n = d.size - 1            # candidates d[lo .. lo + n - 1]
    while n > 1:
        half = n // 2
        lo = lo + half if d[lo + half] <= x else lo
        n -= half
    return lo


@njit(cache=True, error_model="numpy")
def backbone_force_work(d, F, W, x):
    """(F_b(x) (N), W_b(x) (J)) with one segment search: the test-curve force, linear between the
    knots and held at the end values outside; the area under the curve from 0 to x, exact for the
    piecewise-linear curve (x >= d_0 = 0 for the work: the curve starts at the origin)."""
    xc = min(x, d[d.size - 1])
    i = _seg(d, xc)
    slope = (F[i + 1] - F[i]) / (d[i + 1] - d[i])
    h = xc - d[i]
    work = W[i] + F[i] * h + 0.5 * slope * h * h
    if x <= d[0]:
        return F[0], work
    if x >= d[d.size - 1]:
        return F[F.size - 1], work
    return F[i] + slope * (x - d[i]), work


@njit(cache=True, error_model="numpy")
def backbone_force(d, F, x):
    """Test-curve force F_b(x) (N), linear between the knots, held at the end values outside."""
    return backbone_force_work(d, F, F, x)[0]   # (F stands in for W: the work is not used)


@njit(cache=True, error_model="numpy")
def backbone_work(d, F, W, x):
    """Area under the test curve from 0 to x (J), exact for the piecewise-linear curve."""
    return backbone_force_work(d, F, W, max(x, 0.0))[1]


@njit(cache=True, error_model="numpy")
def rivet_step(d, F, W, k, d1, F1, d_f, opening, plastic, max_opening, failed, work, delta, scale,
               force, newly, info):
    """Advance every rivet to shear displacement delta (m); state in place.

    F = s clip(k (delta - delta_p), -Y, upper), Y = max(F_1, F_b(delta_max)), upper = F_b(delta) beyond
    max(delta_max, d_1) else Y; latched failure at |delta| >= d_f; exact work increment
    s [(F_new^2 - F_old^2) / 2k + plastic dissipation] for delta linear within the step.
    force (N, positive pulls the rails together) and newly (failed in this step) are outputs.
    Two passes with the same numbers as one: the elastic rivets (most of them, most of the time) in a
    branch-free pass over all, then the law's branches for the others (yielding, failing, past
    d_1). Returns a status (non-finite displacement: located in info[1]; the rivets after it may then
    be advanced already: the push stops there).
    """
    # reciprocals once: the law is otherwise bound by its divisions
    inv_k = 1.0 / k
    inv_2k = 0.5 * inv_k
    slow = np.empty(delta.size, dtype=np.bool_)
    _elastic_pass(k, inv_k, inv_2k, d1, F1, d_f, opening, plastic, max_opening, failed, work, delta, scale,
                  force, newly, slow)
    # the law, every branch, for the rest (a call per rivet would cost more than the law)
    for i in range(delta.size):
        if not slow[i]:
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
        beyond = d_e > knee
        # the backbone at the knee (one search for its force and work; only needed when used)
        f_knee, w_knee = backbone_force_work(d, F, W, knee) if (beyond or dmax_old > d1) else (F1, 0.0)
        # below d_1 the backbone is the elastic line, so F_b(delta_max) <= F_1 there
        y_old = F1 if dmax_old <= d1 else max(F1, f_knee)
        trial = k * (d_e - dp_old)
        upper, w_e = backbone_force_work(d, F, W, min(d_e, d_f)) if beyond else (y_old, 0.0)
        f = min(max(trial, -y_old), upper)
        dp_new = d_e - f * inv_k
        # plastic dissipation, closed form; beyond the knee the elastic line lies above the concave
        # backbone, so it is flow
        diss = 0.0
        if trial > upper or beyond:
            d_cap = dp_old + y_old * inv_k
            cap_len = max(0.0, min(d_e, knee) - d_cap)
            diss += y_old * cap_len
            if beyond:
                diss += (w_e - w_knee) - (upper * upper - f_knee * f_knee) * inv_2k
        if trial < -y_old:
            diss += y_old * max(0.0, (dp_old - y_old * inv_k) - d_e)
        f_old = k * (d_old - dp_old)
        work[i] += s * ((f * f - f_old * f_old) * inv_2k + diss)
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


@njit(cache=True, error_model="numpy")
def _elastic_pass(k, inv_k, inv_2k, d1, F1, d_f, opening, plastic, max_opening, failed, work, delta, scale,
                  force, newly, slow):
    """rivet_step's elastic rivets, without branches (selects): intact, |delta| < d_f, delta and
    delta_max at most d_1 and |k (delta - delta_p)| <= F_1. The law then reduces to F = s k (delta -
    delta_p) with no dissipation (Y = upper = F_1, nothing clipped). The failed rivets get force 0;
    slow flags the other intact ones (and a non-finite delta) for the full law. newly is cleared."""
    for i in range(delta.size):
        d_new = delta[i]
        d_old, dp_old, dmax_old = opening[i], plastic[i], max_opening[i]
        trial = k * (d_new - dp_old)
        el = (not failed[i]) & (abs(d_new) < d_f) & (d_new <= d1) & (dmax_old <= d1) & (abs(trial) <= F1)
        f_old = k * (d_old - dp_old)
        s = scale[i]
        w_el = work[i] + s * ((trial * trial - f_old * f_old) * inv_2k)
        dp_el = d_new - trial * inv_k
        work[i] = w_el if el else work[i]
        plastic[i] = dp_el if el else dp_old
        max_opening[i] = max(dmax_old, d_new) if el else dmax_old
        opening[i] = d_new if el else d_old
        force[i] = s * trial if el else 0.0
        newly[i] = False
        slow[i] = not (el or failed[i])
