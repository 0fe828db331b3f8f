"""Compiled push-phase step (DESIGN 2.5): joint kinematics, joint forces and their loads, the modal
recurrence, the gas step and the energy ledger, over plain SI arrays.

The rigid sectors stay on Pinocchio: `run.simulate` calls, per step n,

    forces_and_loads(state at t_n)        -> world wrenches F, M about each c.g., local ones for aba,
                                             modal forces f (rivets advanced, failure times set)
    pin.aba(q_n, v_n, fext)               -> a
    rigid_increment(R_n, v_n, a, dt)      -> dq, v_w, w   (c.g. velocity updated in world axes)
    pin.integrate(q_n, dq)                -> q_n+1
    advance(q_n+1, ...)                   -> v_n+1, modes, openings at t_n+1, gas to t_n+1, ledger

Joint sides: side s = 2 j + (0 minus, 1 plus) of joint j; its sector, the edge of that sector at the
joint (1 for the minus side, 0 for the plus side) and sign (-1, +1). For a material point X0 (body
frame) of side s with elastic displacement u (structural frame, u = S Φ_e Q_k), its world position
is x = p_k + R_k (X0 + R0_k u) and its contribution to the opening along the world-fixed joint
normal n_j is sign (p_k . n_j + X0 . R_kᵀ n_j + u . R0_kᵀ R_kᵀ n_j): only the normal component is
computed where only it is used. Forces at the points (±F n_j) give the modal forces
Φ_eᵀ (Sᵀ F ⊗ R0ᵀ Rᵀ n_j), the resultant Σ F n_j and the moment about the c.g.
(R_k (Σ F X0 + R0_k Σ_nodes (Sᵀ F)_node U_node)) × n_j (the deformed lever, by linearity of S).
Only the live query points of each joint are evaluated (`live_queries`: the cells and the intact
rivets): a failed rivet's force is exactly zero for good, so skipping it changes no number.

Bellows rules (`BELLOWS_LATCHED`, the default since issue 13, and `BELLOWS_V1`, the earlier rule
kept for the regression record):

* latched: a cell's bellows pushes with (p_C - p_amb) w l while engaged; it disengages for good the
  first time its opening reaches stroke + vent_ramp. For every step in which it pushes, the gas sees
  the real opening (from delta_n to delta_n+1); once disengaged its volume stays where it let go (the
  vent area is then fully open). The rail work F_n (delta_n+1 - delta_n) is booked in step n.
* v1: engaged while delta_n < stroke + vent_ramp (re-engages if the opening falls back); the gas
  sees the opening clipped there, extrapolated over the step with the previous step's rate; the
  rail work F_n (delta_n - delta_n-1) is booked one step late.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from . import status as S
from .bellows_fold import bellows_unfolding
from .gas import STROKE, VENT_RAMP, gas_step
from .modal import modal_step
from .rivets import rivet_step
from .rotation import poses
from .spline import spline_adjoint_at, spline_slopes, spline_value

BELLOWS_LATCHED = 0
BELLOWS_V1 = 1

# ledger (push) entries
L_BELLOWS_WORK, L_DAMPING, L_GRAVITY_WORK, L_FOLD_WORK = range(4)


@njit(cache=True, error_model="numpy")
def nodal_displacements(Phi, Q, Y):
    """Y[e] = Φ_e [Q_1 Q_2 Q_3]: joint-node displacements (structural frame, (3 n_nodes, 3 sectors))
    of every edge; one BLAS product per edge, so Φ is read once for the three sectors."""
    QT = np.ascontiguousarray(Q.T)
    for e in range(Phi.shape[0]):
        np.dot(Phi[e], QT, Y[e])


@njit(cache=True, error_model="numpy")
def kinematics(q, Q, R0, Phi, nn, side_sector, side_edge, side_sign, normals, X0,
               edge_map, bands, B, B_start, q_index, q_weight, queries, n_queries, p, R, Y, nbs, delta):
    """Poses, joint-node displacements and openings delta (3 joints, queries) at configuration (q, Q).

    Only the openings at the live query points queries[j, :n_queries[j]] of each joint j are evaluated
    (`live_queries`: the cells and the intact rivets); the others keep their last value.
    nbs (6, 3): each side's joint normal in its sector's structural frame (R0ᵀ Rᵀ n), kept for the loads.
    """
    poses(q, p, R)
    elastic = Q.shape[1] > 0
    if elastic:
        nodal_displacements(Phi, Q, Y)
    n_max = Y.shape[1] // 3 + 1
    yn = np.zeros((2, n_max))         # per side of the joint: nodal normal displacements, slopes
    slopes = np.empty((2, n_max))
    nb = np.empty((2, 3))
    pn = np.empty(2)
    for j in range(delta.shape[0]):
        for h in range(2):
            _side_normal(2 * j + h, p, R, R0, Y, normals[j], side_sector, side_edge, edge_map, bands, B, B_start,
                         nn, elastic, nb[h], nbs[2 * j + h], yn[h], slopes[h], pn, h)
        s0, s1 = 2 * j, 2 * j + 1
        m0, m1 = edge_map[side_edge[s0]], edge_map[side_edge[s1]]
        g0, g1 = side_sign[s0], side_sign[s1]
        for t in range(n_queries[j]):
            qi = queries[j, t]
            x0 = pn[0] + X0[s0, qi, 0] * nb[0, 0] + X0[s0, qi, 1] * nb[0, 1] + X0[s0, qi, 2] * nb[0, 2]
            x1 = pn[1] + X0[s1, qi, 0] * nb[1, 0] + X0[s1, qi, 1] * nb[1, 1] + X0[s1, qi, 2] * nb[1, 2]
            if elastic:
                x0 += spline_value(q_index[m0], q_weight[m0], yn[0], slopes[0], qi)
                x1 += spline_value(q_index[m1], q_weight[m1], yn[1], slopes[1], qi)
            d = 0.0
            d += g0 * x0
            d += g1 * x1
            delta[j, qi] = d


@njit(cache=True, error_model="numpy")
def _side_normal(s, p, R, R0, Y, n, side_sector, side_edge, edge_map, bands, B, B_start, nn, elastic, nb, nbs_s,
                 yn, slopes, pn, h):
    """Side s's joint normal n in its sector's body (nb) and structural (nbs_s) frames, p . n (pn[h])
    and, if elastic, the nodal normal displacements yn and their spline slopes."""
    k = side_sector[s]
    e = side_edge[s]
    for a in range(3):
        nb[a] = R[k, 0, a] * n[0] + R[k, 1, a] * n[1] + R[k, 2, a] * n[2]
    for a in range(3):
        nbs_s[a] = R0[k, 0, a] * nb[0] + R0[k, 1, a] * nb[1] + R0[k, 2, a] * nb[2]
    pn[h] = p[k, 0] * n[0] + p[k, 1] * n[1] + p[k, 2] * n[2]
    if elastic:
        for i in range(nn[e]):
            yn[i] = nbs_s[0] * Y[e, 3 * i, k] + nbs_s[1] * Y[e, 3 * i + 1, k] + nbs_s[2] * Y[e, 3 * i + 2, k]
        mp = edge_map[e]
        spline_slopes(bands[mp], B[mp], B_start[mp], nn[e], yn, slopes)


@njit(cache=True, error_model="numpy")
def live_queries(n_cells, failed, out):
    """The query points of one joint whose forces can be non-zero, ascending, into out: its cells, then
    its intact rivets (failed (n_rivets,) flags; a failed rivet's force is exactly zero for good).
    Returns their number."""
    n = 0
    for i in range(n_cells):
        out[n] = i
        n += 1
    for i in range(failed.size):
        if not failed[i]:
            out[n] = n_cells + i
            n += 1
    return n


@njit(cache=True, error_model="numpy")
def forces_and_loads(t, dt, rule, n_cells, delta, delta_prev, engaged, gpar, gcells, gU, gopening,
                     width_len, p_amb, k_contact, min_opening,
                     rv_d, rv_F, rv_W, rv_k, rv_d1, rv_F1, rv_df, rv_open, rv_plastic, rv_max, rv_failed,
                     rv_work, rv_scale, rivets_on, failure_time,
                     R0, Phi, nn, side_sector, side_edge, side_sign, normals, X0,
                     edge_map, bands, B, B_start, q_index, q_weight, queries, n_queries, R, Y, nbs,
                     f_bellows, f_rivet, F, M, f_local, m_local, f_modal, impulse, angular_impulse, ledger, info,
                     fold_par, fold_plastic, f_fold):
    """Joint forces at t_n from the openings and pressures, and their loads on the sectors.

    Bellows (p_C - p_amb) w l on engaged cells (DESIGN 2.5), rail contact -k min(delta, 0), the
    plastic unfolding of the bellows walls (core.bellows_fold; fold_par, fold_plastic, f_fold),
    rivets (core.rivets, failure times set to t); F, M (world, about each c.g.), f_local / m_local (the
    same in each sector's frame, for pin.aba), f_modal (3, m). A rivet that fails leaves the live
    query points (queries, n_queries: `live_queries`); a joint whose rivets have all failed skips the
    rivet law (every force of it is zero). Returns a status.
    """
    n_j = delta.shape[0]
    nq = delta.shape[1]
    n_r = nq - n_cells
    g1 = gpar[2] - 1.0
    # rails pushed together beyond the bellows' free depth: the contact stiffness is too low
    for j in range(n_j):
        for i in range(n_cells):
            if delta[j, i] < min_opening:
                info[0], info[1], info[2] = t, j * n_cells + i, delta[j, i]
                return S.RAIL_INTERPENETRATION
    fpt = np.empty((n_j, nq))
    for j in range(n_j):
        for i in range(n_cells):
            c = j * n_cells + i
            if rule == BELLOWS_V1:
                engaged[j, i] = delta[j, i] < gpar[STROKE] + gpar[VENT_RAMP]
            fb = 0.0
            if engaged[j, i]:
                p_c = g1 * gU[3 * c + 2] / (gcells[2, c] + gcells[3, c] * gopening[c])   # paper Eq 24
                fb = (p_c - p_amb) * width_len                                           # DESIGN 2.5
            if rule == BELLOWS_V1:
                ledger[L_BELLOWS_WORK] += fb * (delta[j, i] - delta_prev[j, i])
            f_bellows[j, i] = fb
            fpt[j, i] = fb - k_contact * min(delta[j, i], 0.0)
    bellows_unfolding(n_cells, delta, delta_prev, engaged, fold_par, fold_plastic, f_fold, fpt, ledger,
                      L_FOLD_WORK)
    if rivets_on and n_r > 0:
        d_r = np.empty(n_r)
        force = np.empty(n_r)
        newly = np.empty(n_r, dtype=np.bool_)
        for j in range(n_j):
            if n_queries[j] == n_cells:
                continue      # all failed: f_rivet[j] is zero, the rivets are no longer live queries
            o = j * n_r
            for i in range(n_r):
                d_r[i] = delta[j, n_cells + i]
            st = rivet_step(rv_d, rv_F, rv_W, rv_k, rv_d1, rv_F1, rv_df, rv_open[o:o + n_r], rv_plastic[o:o + n_r],
                            rv_max[o:o + n_r], rv_failed[o:o + n_r], rv_work[o:o + n_r], d_r, rv_scale[o:o + n_r],
                            force, newly, info)
            if st != S.OK:
                info[0] = t
                info[1] += o
                return st
            failures = False
            for i in range(n_r):
                f_rivet[j, i] = force[i]
                fpt[j, n_cells + i] = -force[i]
                if newly[i]:
                    failure_time[j, i] = t
                    failures = True
            if failures:
                n_queries[j] = live_queries(n_cells, rv_failed[o:o + n_r], queries[j])
    else:
        for j in range(n_j):
            for i in range(n_r):
                f_rivet[j, i] = 0.0
                fpt[j, n_cells + i] = 0.0
    return loads(t, dt, fpt, R0, Phi, nn, side_sector, side_edge, side_sign, normals, X0, edge_map, bands, B, B_start,
                 q_index, q_weight, queries, n_queries, R, Y, nbs, F, M, f_local, m_local, f_modal, impulse,
                 angular_impulse, info)


@njit(cache=True, error_model="numpy")
def loads(t, dt, fpt, R0, Phi, nn, side_sector, side_edge, side_sign, normals, X0, edge_map, bands, B, B_start,
          q_index, q_weight, queries, n_queries, R, Y, nbs, F, M, f_local, m_local, f_modal, impulse,
          angular_impulse, info):
    """Loads of the net separating point forces fpt (3 joints, queries; N, positive apart), acting as
    +fpt n_j on the plus side and -fpt n_j on the minus side: F, M (world, about each c.g.),
    f_local / m_local (sector frames), f_modal = Φᵀ Sᵀ f (3, m); impulses accumulated over dt.
    Only the live query points queries[j, :n_queries[j]] are read: the others carry no force.
    The lumping Sᵀ fpt_j is done once per joint and spline map (sign times it on each side: exact)."""
    nq = fpt.shape[1]
    F[:, :] = 0.0
    M[:, :] = 0.0
    f_modal[:, :] = 0.0
    elastic = f_modal.shape[1] > 0
    g = np.zeros((2, Y.shape[1] // 3 + 1))     # Sᵀ fpt_j for the map of each side of the joint
    G = np.zeros((Y.shape[0], F.shape[0], Y.shape[1]))   # nodal force vectors per edge and sector
    for j in range(fpt.shape[0]):
        live = queries[j]
        n_live = n_queries[j]
        if elastic:
            for h in range(2):
                e = side_edge[2 * j + h]
                mp = edge_map[e]
                if h == 1 and mp == edge_map[side_edge[2 * j]]:
                    g[1, :] = g[0, :]
                else:
                    spline_adjoint_at(bands[mp], B[mp], B_start[mp], q_index[mp], q_weight[mp], nn[e], live, n_live,
                                      fpt[j], g[h])
        for h in range(2):
            st = _side_loads(t, j, 2 * j + h, fpt, R0, nn, side_sector, side_edge, side_sign, normals[j], X0, live,
                             n_live, R, Y, nbs, g[h], elastic, F, M, G, info)
            if st != S.OK:
                return st
    if elastic:
        # modal forces Φ_eᵀ f_nodes, one BLAS product per edge for the three sectors
        for e in range(G.shape[0]):
            f_modal += np.dot(G[e], Phi[e])
    for k in range(F.shape[0]):
        for a in range(3):
            f_local[k, a] = R[k, 0, a] * F[k, 0] + R[k, 1, a] * F[k, 1] + R[k, 2, a] * F[k, 2]
            m_local[k, a] = R[k, 0, a] * M[k, 0] + R[k, 1, a] * M[k, 1] + R[k, 2, a] * M[k, 2]
            impulse[k, a] += F[k, a] * dt
            angular_impulse[k, a] += M[k, a] * dt
    return S.OK


@njit(cache=True, error_model="numpy")
def _side_loads(t, j, s, fpt, R0, nn, side_sector, side_edge, side_sign, n, X0, live, n_live, R, Y, nbs, g,
                elastic, F, M, G, info):
    """Side s's share of loads(): its resultant and moment into F, M and its nodal forces sign g nbs
    into G (g = Sᵀ fpt_j at its edge's nodes). Returns a status (a non-finite point force, located)."""
    nq = fpt.shape[1]
    k = side_sector[s]
    e = side_edge[s]
    sg = side_sign[s]
    total = 0.0
    lx, ly, lz = 0.0, 0.0, 0.0
    for t_ in range(n_live):
        qi = live[t_]
        f = sg * fpt[j, qi]
        total += f
        lx += f * X0[s, qi, 0]
        ly += f * X0[s, qi, 1]
        lz += f * X0[s, qi, 2]
    if not math.isfinite(total):
        for t_ in range(n_live):
            qi = live[t_]
            if not math.isfinite(fpt[j, qi]):
                info[0], info[1], info[2] = t, j * nq + qi, sg * fpt[j, qi]
                return S.NONFINITE_FORCE
    if elastic:
        ux, uy, uz = 0.0, 0.0, 0.0
        for i in range(nn[e]):
            gi = sg * g[i]
            ux += gi * Y[e, 3 * i, k]
            uy += gi * Y[e, 3 * i + 1, k]
            uz += gi * Y[e, 3 * i + 2, k]
            G[e, k, 3 * i] += gi * nbs[s, 0]
            G[e, k, 3 * i + 1] += gi * nbs[s, 1]
            G[e, k, 3 * i + 2] += gi * nbs[s, 2]
        # deformed lever arm: Σ F u = R0 Σ_nodes (Sᵀ F) U (linearity of S)
        lx += R0[k, 0, 0] * ux + R0[k, 0, 1] * uy + R0[k, 0, 2] * uz
        ly += R0[k, 1, 0] * ux + R0[k, 1, 1] * uy + R0[k, 1, 2] * uz
        lz += R0[k, 2, 0] * ux + R0[k, 2, 1] * uy + R0[k, 2, 2] * uz
    wx = R[k, 0, 0] * lx + R[k, 0, 1] * ly + R[k, 0, 2] * lz
    wy = R[k, 1, 0] * lx + R[k, 1, 1] * ly + R[k, 1, 2] * lz
    wz = R[k, 2, 0] * lx + R[k, 2, 1] * ly + R[k, 2, 2] * lz
    F[k, 0] += total * n[0]
    F[k, 1] += total * n[1]
    F[k, 2] += total * n[2]
    M[k, 0] += wy * n[2] - wz * n[1]
    M[k, 1] += wz * n[0] - wx * n[2]
    M[k, 2] += wx * n[1] - wy * n[0]
    return S.OK


@njit(cache=True, error_model="numpy")
def rigid_increment(R, v, a, dt, v_w, w, dq):
    """Semi-implicit Euler on the free-flyers with the c.g. velocity updated in world axes.

    a = aba(q, v, fext); the classical c.g. acceleration is R (a_lin + ω × v_lin) (= F/m + g
    exactly), so v_w <- R v_lin + dt R (a_lin + ω × v_lin) makes internal forces conserve linear
    momentum to round-off; ω <- ω + dt a_ang; dq = [Rᵀ v_w, ω] dt for pin.integrate.
    """
    for k in range(R.shape[0]):
        o = 6 * k
        vx, vy, vz = v[o], v[o + 1], v[o + 2]
        ox, oy, oz = v[o + 3], v[o + 4], v[o + 5]
        cx = a[o] + (oy * vz - oz * vy)
        cy = a[o + 1] + (oz * vx - ox * vz)
        cz = a[o + 2] + (ox * vy - oy * vx)
        for i in range(3):
            v_w[k, i] = R[k, i, 0] * (vx + dt * cx) + R[k, i, 1] * (vy + dt * cy) + R[k, i, 2] * (vz + dt * cz)
        w[k, 0] = ox + dt * a[o + 3]
        w[k, 1] = oy + dt * a[o + 4]
        w[k, 2] = oz + dt * a[o + 5]
        for i in range(3):
            dq[o + i] = (R[k, 0, i] * v_w[k, 0] + R[k, 1, i] * v_w[k, 1] + R[k, 2, i] * v_w[k, 2]) * dt
            dq[o + 3 + i] = w[k, i] * dt


@njit(cache=True, error_model="numpy")
def bellows_gas_opening(rule, steps, dt, n_cells, delta, delta_prev, engaged, f_bellows, engage_limit,
                        min_gas_opening, d_gas, d0, rate, ledger):
    """The opening path the gas sees over step n (d0 at t_n, rate), the bellows latch and the rail work
    of the bellows, by the bellows rule (module docstring). delta: openings at t_n+1, delta_prev at t_n."""
    for j in range(delta.shape[0]):
        for i in range(n_cells):
            c = j * n_cells + i
            if rule == BELLOWS_LATCHED:
                d_next = d_gas[j, i]
                if engaged[j, i]:
                    # it pushed over this step: the gas follows the rails, the work is booked now
                    d_next = delta[j, i]
                    ledger[L_BELLOWS_WORK] += f_bellows[j, i] * (delta[j, i] - delta_prev[j, i])
                    if delta[j, i] >= engage_limit:
                        engaged[j, i] = False
                d0[c] = d_gas[j, i]
                rate[c] = (d_next - d_gas[j, i]) / dt
                d_gas[j, i] = d_next
            else:
                # v1: the opening of t_n clipped at the engage limit, previous step's rate
                dg = min(max(delta_prev[j, i], min_gas_opening), engage_limit)
                d0[c] = dg
                rate[c] = (dg - d_gas[j, i]) / dt if steps > 0 else 0.0
                d_gas[j, i] = dg


@njit(cache=True, error_model="numpy")
def advance(t, dt, rule, steps, n_cells, q1, v1, v_w, w, masses, gravity, coef, twozw,
            Qf, Vf, f_modal, R0, Phi, nn, side_sector, side_edge, side_sign, normals, X0,
            edge_map, bands, B, B_start, q_index, q_weight, queries, n_queries, p, R, Y, nbs, delta, delta_prev, engaged,
            f_bellows,
            engage_limit, min_gas_opening, d_gas,
            gpar, gipar, gcells, link_ab, link_cda, gm, gU, gopening, gignited, gledger, gwall, wk, lw,
            ledger, info):
    """Everything after the rigid step: v_n+1, the modes, the openings at t_n+1, the gas from t_n to
    t_n+1 and the ledger (bellows work, modal damping, gravity work). Returns a status."""
    n_sec = R.shape[0]
    p_old = p.copy()
    # modes: exact recurrence, zero-order hold of f_n; damping dissipation by the trapezoid rule
    nm = Qf.size
    if nm > 0:
        V0 = Vf.copy()
        fm = f_modal.ravel()
        modal_step(coef, Qf, Vf, fm, fm, Qf, Vf)
        loss = 0.0
        for i in range(nm):
            if not (math.isfinite(Qf[i]) and math.isfinite(Vf[i])):
                info[0], info[1], info[2] = t + dt, i, Qf[i] if not math.isfinite(Qf[i]) else Vf[i]
                return S.NONFINITE_MODAL
            loss += twozw[i] * 0.25 * (V0[i] + Vf[i]) ** 2
        ledger[L_DAMPING] += dt * loss
    m = Qf.size // n_sec
    Q = Qf.reshape(n_sec, m)
    for j in range(delta.shape[0]):
        for i in range(delta.shape[1]):
            delta_prev[j, i] = delta[j, i]
    kinematics(q1, Q, R0, Phi, nn, side_sector, side_edge, side_sign, normals, X0,
               edge_map, bands, B, B_start, q_index, q_weight, queries, n_queries, p, R, Y, nbs, delta)
    for k in range(n_sec):
        for i in range(3):
            v1[6 * k + i] = R[k, 0, i] * v_w[k, 0] + R[k, 1, i] * v_w[k, 1] + R[k, 2, i] * v_w[k, 2]
            v1[6 * k + 3 + i] = w[k, i]
        for i in range(3):
            ledger[L_GRAVITY_WORK] += masses[k] * gravity[i] * (p[k, i] - p_old[k, i])
    for k in range(n_sec):
        for i in range(7):
            if not math.isfinite(q1[7 * k + i]):
                info[0], info[1], info[2] = t + dt, k, q1[7 * k + i]
                return S.NONFINITE_RIGID
        for i in range(6):
            if not math.isfinite(v1[6 * k + i]):
                info[0], info[1], info[2] = t + dt, k, v1[6 * k + i]
                return S.NONFINITE_RIGID
    nj = delta.shape[0]
    for j in range(nj):
        for t_ in range(n_queries[j]):
            i = queries[j, t_]
            if not math.isfinite(delta[j, i]):
                info[0], info[1], info[2] = t + dt, j * delta.shape[1] + i, delta[j, i]
                return S.NONFINITE_OPENING
        if rule == BELLOWS_LATCHED:
            # the gas follows the rails: a plunge past the bellows' free depth is named as such
            for i in range(n_cells):
                if engaged[j, i] and delta[j, i] < min_gas_opening:
                    info[0], info[1], info[2] = t + dt, j * n_cells + i, delta[j, i]
                    return S.RAIL_INTERPENETRATION
    d0 = np.empty(nj * n_cells)
    rate = np.empty(nj * n_cells)
    bellows_gas_opening(rule, steps, dt, n_cells, delta, delta_prev, engaged, f_bellows, engage_limit,
                        min_gas_opening, d_gas, d0, rate, ledger)
    return gas_step(gpar, gipar, gcells, link_ab, link_cda, gm, gU, gopening, gignited, gledger, gwall, wk, lw,
                    t, dt, d0, rate, info)
