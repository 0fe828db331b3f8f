"""Compiled push-phase step (DESIGN 2.5): joint kinematics, joint forces and their loads, the modal
recurrence, the gas step and the energy ledger, over plain SI arrays.

The rigid sectors stay on Pinocchio: `run.simulate` calls, per step n,

    forces_and_loads(state at t_n)        -> world wrenches F, M about each c.g., local ones for aba,
                                             modal forces f (rivets advanced, failure times set)
    pin.aba(q_n, v_n, fext)               -> a
    rigid_increment(R_n, v_n, a, dt)      -> dq, v_w, w   (c.g. velocity updated in world axes)
    pin.integrate(q_n, dq)                -> q_n+1
    advance(q_n+1, ...)                   -> v_n+1, modes, openings at t_n+1, gas to t_n+1, ledger,
                                             the elastic-displacement limit at t_n+1 (core.modal)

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
The material points are held per joint (world, t = 0; X0 = x0 - cg0_k on side s). Edges with the
same joint nodes share one spline map (edge_map; the built-in sector's two edges): a joint's two sides
then need one spline of the signed sum of their nodal normal displacements and one lumping Sᵀ fpt,
which each side takes with its sign (exact).

Cost (titan4-flight, 744 modes, 907 query points per joint until the rivets fail): the two passes
over Φ (`nodal_displacements`, `modal_forces`) and, while the rivets hold, the rivet law and the
per-query loops dominate. A call from Python costs ~60 ns per argument (numba's dispatcher and
unboxing), so `run.simulate` makes two calls per step (forces_and_loads_bound, advance_bound: their
arguments bound once into a structref, core.bound_args) besides rigid_increment, each through its
compiled entry point. Inside the core every array argument of a call costs an atomic reference
count increment and decrement, and so does every array view: hot loops index in place.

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
from .modal import elastic_displacement_check, modal_step_damped
from .rivets import rivet_step
from .rotation import poses
from .spline import spline_adjoint_at, spline_slopes, spline_value

BELLOWS_LATCHED = 0
BELLOWS_V1 = 1

# ledger (push) entries
L_BELLOWS_WORK, L_DAMPING, L_GRAVITY_WORK, L_FOLD_WORK = range(4)


# The two passes over Φ per step (Φ Q and Gᵀ Φ, (2, 3 n_nodes, m) float64) are hand loops in blocks of
# four rows: ~13 and ~15 us on titan4-flight against ~22 each for BLAS dgemm (which packs Φ on every
# call for these skinny shapes). `reassoc` lets the compiler vectorise the sums over the modes (the
# order of a sum is then the machine code's: fixed for a given build, like BLAS's); `contract` fuses
# multiply-adds. Neither changes NaN/inf propagation, so the non-finite checks downstream hold.
PHI_FASTMATH = {"reassoc", "contract"}


@njit(cache=True, error_model="numpy", fastmath=PHI_FASTMATH)
def nodal_displacements(Phi, Q, Y):
    """Y[e, r, k] = Σ_i Φ[e, r, i] Q[k, i]: joint-node displacements (structural frame, rows r of
    (3 n_nodes)) of every edge for the three sectors; Φ is read once, four rows at a time."""
    m = Phi.shape[2]
    for e in range(Phi.shape[0]):
        # Φ indexed in place: a row view per block would cost a reference count increment and
        # decrement (atomic) each, ~1.5 us per pass (measured with perf, session 7)
        r = 0
        while r + 4 <= Phi.shape[1]:
            s00, s01, s02, s10, s11, s12 = 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
            s20, s21, s22, s30, s31, s32 = 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
            for i in range(m):
                a, b, c = Q[0, i], Q[1, i], Q[2, i]
                p0, p1, p2, p3 = Phi[e, r, i], Phi[e, r + 1, i], Phi[e, r + 2, i], Phi[e, r + 3, i]
                s00, s01, s02 = s00 + p0 * a, s01 + p0 * b, s02 + p0 * c
                s10, s11, s12 = s10 + p1 * a, s11 + p1 * b, s12 + p1 * c
                s20, s21, s22 = s20 + p2 * a, s21 + p2 * b, s22 + p2 * c
                s30, s31, s32 = s30 + p3 * a, s31 + p3 * b, s32 + p3 * c
            Y[e, r, 0], Y[e, r, 1], Y[e, r, 2] = s00, s01, s02
            Y[e, r + 1, 0], Y[e, r + 1, 1], Y[e, r + 1, 2] = s10, s11, s12
            Y[e, r + 2, 0], Y[e, r + 2, 1], Y[e, r + 2, 2] = s20, s21, s22
            Y[e, r + 3, 0], Y[e, r + 3, 1], Y[e, r + 3, 2] = s30, s31, s32
            r += 4
        for rr in range(r, Phi.shape[1]):
            s00, s01, s02 = 0.0, 0.0, 0.0
            for i in range(m):
                s00 += Phi[e, rr, i] * Q[0, i]
                s01 += Phi[e, rr, i] * Q[1, i]
                s02 += Phi[e, rr, i] * Q[2, i]
            Y[e, rr, 0], Y[e, rr, 1], Y[e, rr, 2] = s00, s01, s02


@njit(cache=True, error_model="numpy", fastmath=PHI_FASTMATH)
def modal_forces(G, Phi, f_modal):
    """f_modal[k] = Σ_e Σ_r G[e, k, r] Φ[e, r]: the modal forces of the nodal force vectors G (2 edges,
    3 sectors, 3 n_nodes); Φ is read once, four rows at a time, each row added along the modes
    (indexed in place, as in nodal_displacements)."""
    m = Phi.shape[2]
    for i in range(m):
        f_modal[0, i], f_modal[1, i], f_modal[2, i] = 0.0, 0.0, 0.0
    for e in range(Phi.shape[0]):
        r = 0
        while r + 4 <= Phi.shape[1]:
            a0, a1, a2, a3 = G[e, 0, r], G[e, 0, r + 1], G[e, 0, r + 2], G[e, 0, r + 3]
            b0, b1, b2, b3 = G[e, 1, r], G[e, 1, r + 1], G[e, 1, r + 2], G[e, 1, r + 3]
            c0, c1, c2, c3 = G[e, 2, r], G[e, 2, r + 1], G[e, 2, r + 2], G[e, 2, r + 3]
            for i in range(m):
                p0, p1, p2, p3 = Phi[e, r, i], Phi[e, r + 1, i], Phi[e, r + 2, i], Phi[e, r + 3, i]
                f_modal[0, i] += a0 * p0 + a1 * p1 + a2 * p2 + a3 * p3
                f_modal[1, i] += b0 * p0 + b1 * p1 + b2 * p2 + b3 * p3
                f_modal[2, i] += c0 * p0 + c1 * p1 + c2 * p2 + c3 * p3
            r += 4
        for rr in range(r, Phi.shape[1]):
            a0, b0, c0 = G[e, 0, rr], G[e, 1, rr], G[e, 2, rr]
            for i in range(m):
                f_modal[0, i] += a0 * Phi[e, rr, i]
                f_modal[1, i] += b0 * Phi[e, rr, i]
                f_modal[2, i] += c0 * Phi[e, rr, i]


@njit(cache=True, error_model="numpy")
def kinematics(q, Q, R0, Phi, nn, side_sector, side_edge, side_sign, normals, points, cg0,
               edge_map, bands, B, B_start, q_index, q_weight, queries, n_queries, p, R, Y, nbs, delta):
    """Poses, joint-node displacements and openings delta (3 joints, queries) at configuration (q, Q).

    Per joint, with its material points x0 (world, t = 0) and both sides h (sign g_h, sector k_h):
    delta = Σ_h g_h (p_h . n + (x0 - cg0_h) . R_hᵀ n) + Σ_maps S z, z = Σ g_h yn_h over the sides on
    that spline map (one map when both edges share it). The rigid part stays per side: its round-off
    is that of the body-frame lever, which the dynamics is sensitive to near contact. Only the
    openings at the live query points queries[j, :n_queries[j]] are evaluated (`live_queries`: the
    cells and the intact rivets); the others keep their last value. nbs (6, 3): each side's joint
    normal in its sector's structural frame (R0ᵀ Rᵀ n), kept for the loads.
    """
    poses(q, p, R)
    elastic = Q.shape[1] > 0
    if elastic:
        nodal_displacements(Phi, Q, Y)
    n_max = Y.shape[1] // 3 + 1
    z = np.zeros((2, n_max))          # per spline map of the joint: signed nodal normal displacements
    slopes = np.empty((2, n_max))
    nb = np.empty((2, 3))             # per side: the joint normal in the body frame
    pn = np.empty(2)
    for j in range(delta.shape[0]):
        z[:, :] = 0.0
        maps = (edge_map[side_edge[2 * j]], edge_map[side_edge[2 * j + 1]])
        for h in range(2):
            pn[h] = _side_kinematics(2 * j + h, p, R, R0, Y, normals[j], side_sector, side_edge, side_sign,
                                     nn, elastic, nb[h], nbs[2 * j + h], z[0 if maps[h] == maps[0] else 1])
        n_fields = 0
        if elastic:
            n_fields = 1 if maps[1] == maps[0] else 2
            for f in range(n_fields):
                mp = maps[f]
                spline_slopes(bands[mp], B[mp], B_start[mp], nn[side_edge[2 * j + f]], z[f], slopes[f])
        x0 = points[j]
        # the per-side constants as scalars: the stores into delta could alias arrays, not these
        k0, k1 = side_sector[2 * j], side_sector[2 * j + 1]
        c0x, c0y, c0z, c1x, c1y, c1z = cg0[k0, 0], cg0[k0, 1], cg0[k0, 2], cg0[k1, 0], cg0[k1, 1], cg0[k1, 2]
        n0x, n0y, n0z, n1x, n1y, n1z = nb[0, 0], nb[0, 1], nb[0, 2], nb[1, 0], nb[1, 1], nb[1, 2]
        p0, p1 = pn[0], pn[1]
        g0, g1 = side_sign[2 * j], side_sign[2 * j + 1]
        for t in range(n_queries[j]):
            qi = queries[j, t]
            x, y, w = x0[qi, 0], x0[qi, 1], x0[qi, 2]
            d = 0.0
            d += g0 * (p0 + (x - c0x) * n0x + (y - c0y) * n0y + (w - c0z) * n0z)
            d += g1 * (p1 + (x - c1x) * n1x + (y - c1y) * n1y + (w - c1z) * n1z)
            for f in range(n_fields):
                d += spline_value(q_index[maps[f]], q_weight[maps[f]], z[f], slopes[f], qi)
            delta[j, qi] = d


@njit(cache=True, error_model="numpy", inline="always")
def _side_kinematics(s, p, R, R0, Y, n, side_sector, side_edge, side_sign, nn, elastic, nb, nbs_s, z):
    """Side s of a joint in kinematics(): its joint normal n in the body (nb = Rᵀ n) and structural
    (nbs_s = R0ᵀ nb) frames and, if elastic, its signed nodal normal displacements g nbs_s . Y added to
    z; returns p . n."""
    k = side_sector[s]
    e = side_edge[s]
    g = side_sign[s]
    for a in range(3):
        nb[a] = R[k, 0, a] * n[0] + R[k, 1, a] * n[1] + R[k, 2, a] * n[2]
    for a in range(3):
        nbs_s[a] = R0[k, 0, a] * nb[0] + R0[k, 1, a] * nb[1] + R0[k, 2, a] * nb[2]
    if elastic:
        for i in range(nn[e]):
            z[i] += g * (nbs_s[0] * Y[e, 3 * i, k] + nbs_s[1] * Y[e, 3 * i + 1, k]
                         + nbs_s[2] * Y[e, 3 * i + 2, k])
    return p[k, 0] * n[0] + p[k, 1] * n[1] + p[k, 2] * n[2]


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
                     R0, Phi, nn, side_sector, side_edge, side_sign, normals, points, cg0,
                     edge_map, bands, B, B_start, q_index, q_weight, queries, n_queries, R, Y, nbs,
                     f_bellows, f_rivet, F, M, wrench_local, f_modal, impulse, angular_impulse, ledger, info,
                     fold_par, fold_plastic, f_fold):
    """Joint forces at t_n from the openings and pressures, and their loads on the sectors.

    Bellows (p_C - p_amb) w l on engaged cells (DESIGN 2.5), rail contact -k min(delta, 0), the
    plastic unfolding of the bellows walls (core.bellows_fold; fold_par, fold_plastic, f_fold),
    rivets (core.rivets, failure times set to t); F, M (world, about each c.g.), wrench_local (3, 6: the
    same in each sector's frame, force then moment, for pin.aba), f_modal (3, m). A rivet that fails leaves the live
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
        d_r = np.empty(n_r if _any_intact(n_queries, n_cells) else 0)
        newly = np.empty(d_r.size, dtype=np.bool_)
        for j in range(n_j):
            if n_queries[j] == n_cells:
                continue      # all failed: f_rivet[j] is zero, the rivets are no longer live queries
            o = j * n_r
            force = f_rivet[j]
            # a copy: the row slice delta[j, n_cells:] is typed non-contiguous in here, and rivet_step
            # compiled for that layout ran ~4x slower (measured in situ, step 1000 of titan4-flight)
            for i in range(n_r):
                d_r[i] = delta[j, n_cells + i]
            st = rivet_step(rv_d, rv_F, rv_W, rv_k, rv_d1, rv_F1, rv_df, rv_open[o:o + n_r], rv_plastic[o:o + n_r],
                            rv_max[o:o + n_r], rv_failed[o:o + n_r], rv_work[o:o + n_r], d_r,
                            rv_scale[o:o + n_r], force, newly, info)
            if st != S.OK:
                info[0] = t
                info[1] += o
                return st
            failures = False
            for i in range(n_r):
                fpt[j, n_cells + i] = -force[i]
                failures |= newly[i]
            if failures:
                for i in range(n_r):
                    if newly[i]:
                        failure_time[j, i] = t
                n_queries[j] = live_queries(n_cells, rv_failed[o:o + n_r], queries[j])
    else:
        for j in range(n_j):
            for i in range(n_r):
                f_rivet[j, i] = 0.0
                fpt[j, n_cells + i] = 0.0
    return loads(t, dt, fpt, R0, Phi, nn, side_sector, side_edge, side_sign, normals, points, cg0, edge_map,
                 bands, B, B_start, q_index, q_weight, queries, n_queries, R, Y, nbs, F, M, wrench_local,
                 f_modal, impulse, angular_impulse, info)


@njit(cache=True, error_model="numpy")
def _any_intact(n_queries, n_cells):
    """Some joint still has an intact rivet (a live query point past its cells)."""
    for j in range(n_queries.size):
        if n_queries[j] > n_cells:
            return True
    return False


@njit(cache=True, error_model="numpy")
def loads(t, dt, fpt, R0, Phi, nn, side_sector, side_edge, side_sign, normals, points, cg0, edge_map,
          bands, B, B_start, q_index, q_weight, queries, n_queries, R, Y, nbs, F, M, wrench_local,
          f_modal, impulse, angular_impulse, info):
    """Loads of the net separating point forces fpt (3 joints, queries; N, positive apart), acting as
    +fpt n_j on the plus side and -fpt n_j on the minus side: F, M (world, about each c.g.),
    wrench_local (3, 6: force then moment in the sector frames, a row per pin.Force.vector), f_modal = Φᵀ Sᵀ f (3, m); impulses accumulated over dt.
    Only the live query points queries[j, :n_queries[j]] are read: the others carry no force.
    Per joint, Σ fpt, Σ fpt x0 and the lumping Sᵀ fpt (per spline map) are formed once; each side
    takes them with its sign."""
    nq = fpt.shape[1]
    F[:, :] = 0.0
    M[:, :] = 0.0
    elastic = f_modal.shape[1] > 0
    g = np.zeros((2, Y.shape[1] // 3 + 1))     # Sᵀ fpt_j for the map of each side of the joint
    G = np.zeros((Y.shape[0], F.shape[0], Y.shape[1]))   # nodal force vectors per edge and sector
    lever = np.empty(3)
    sums = np.empty(4)
    for j in range(fpt.shape[0]):
        live = queries[j]
        n_live = n_queries[j]
        x0 = points[j]
        maps = (edge_map[side_edge[2 * j]], edge_map[side_edge[2 * j + 1]])
        if elastic:
            # the first side's lumping, with Σ fpt and Σ fpt x0 in the same loop over the points
            mp, e = maps[0], side_edge[2 * j]
            spline_adjoint_at(bands[mp], B[mp], B_start[mp], q_index[mp], q_weight[mp], nn[e], live, n_live,
                              fpt[j], x0, g[0], sums)
            total, lx, ly, lz = sums[0], sums[1], sums[2], sums[3]
        else:
            total, lx, ly, lz = 0.0, 0.0, 0.0, 0.0
            for t_ in range(n_live):
                qi = live[t_]
                f = fpt[j, qi]
                total += f
                lx += f * x0[qi, 0]
                ly += f * x0[qi, 1]
                lz += f * x0[qi, 2]
        lever[0], lever[1], lever[2] = lx, ly, lz
        if not math.isfinite(total):
            for t_ in range(n_live):
                qi = live[t_]
                if not math.isfinite(fpt[j, qi]):
                    info[0], info[1], info[2] = t, j * nq + qi, fpt[j, qi]
                    return S.NONFINITE_FORCE
        if elastic and maps[1] == maps[0]:
            g[1, :] = g[0, :]
        elif elastic:
            mp, e = maps[1], side_edge[2 * j + 1]
            spline_adjoint_at(bands[mp], B[mp], B_start[mp], q_index[mp], q_weight[mp], nn[e], live, n_live,
                              fpt[j], x0, g[1], sums)
        for h in range(2):
            _side_loads(2 * j + h, total, lever, R0, cg0, nn, side_sector, side_edge, side_sign, normals[j],
                        R, Y, nbs, g[h], elastic, F, M, G)
    if elastic:
        modal_forces(G, Phi, f_modal)
    for k in range(F.shape[0]):
        for a in range(3):
            wrench_local[k, a] = R[k, 0, a] * F[k, 0] + R[k, 1, a] * F[k, 1] + R[k, 2, a] * F[k, 2]
            wrench_local[k, 3 + a] = R[k, 0, a] * M[k, 0] + R[k, 1, a] * M[k, 1] + R[k, 2, a] * M[k, 2]
            impulse[k, a] += F[k, a] * dt
            angular_impulse[k, a] += M[k, a] * dt
    return S.OK


@njit(cache=True, error_model="numpy", inline="always")
def _side_loads(s, total, lever, R0, cg0, nn, side_sector, side_edge, side_sign, n, R, Y, nbs, g, elastic,
                F, M, G):
    """Side s's share of loads(): its resultant g Σ fpt n and moment about its c.g. into F, M
    (lever Σ fpt x0 of the joint's material points x0, world at t = 0) and its nodal forces
    g (Sᵀ fpt) nbs into G."""
    k = side_sector[s]
    e = side_edge[s]
    sg = side_sign[s]
    # Σ f X0 = sg (Σ fpt x0 - cg0 Σ fpt): the body-frame lever of the undeformed points
    lx = sg * (lever[0] - cg0[k, 0] * total)
    ly = sg * (lever[1] - cg0[k, 1] * total)
    lz = sg * (lever[2] - cg0[k, 2] * total)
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
    ft = sg * total
    F[k, 0] += ft * n[0]
    F[k, 1] += ft * n[1]
    F[k, 2] += ft * n[2]
    M[k, 0] += wy * n[2] - wz * n[1]
    M[k, 1] += wz * n[0] - wx * n[2]
    M[k, 2] += wx * n[1] - wy * n[0]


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
def push_done(rule, rivets_on, n_cells, n_queries, engaged, delta_prev, engage_limit):
    """The push phase is over: every rivet failed (or rivets off; a joint whose rivets have all failed
    has only its cells as live query points, `live_queries`) and every bellows cell let go (latched:
    disengaged; v1: every cell opening of the last force evaluation, delta_prev, at stroke + vent
    ramp, engage_limit, or more)."""
    if rivets_on and _any_intact(n_queries, n_cells):
        return False
    for j in range(engaged.shape[0]):
        for i in range(n_cells):
            if rule == BELLOWS_V1:
                if not delta_prev[j, i] >= engage_limit:
                    return False
            elif engaged[j, i]:
                return False
    return True


@njit(cache=True, error_model="numpy")
def advance(t, dt, rule, steps, n_cells, q1, v1, v_w, w, masses, gravity, coef, twozw,
            Qf, Vf, f_modal, R0, Phi, nn, side_sector, side_edge, side_sign, normals, points, cg0,
            edge_map, bands, B, B_start, q_index, q_weight, queries, n_queries, p, R, Y, nbs, delta,
            delta_prev, engaged, f_bellows, engage_limit, min_gas_opening, d_gas,
            gpar, gipar, gcells, link_ab, link_cda, gm, gU, gopening, gignited, gledger, gwall, wk, lw,
            ledger, info, omega, amp, order, shapes, flex, limit, rivets_on, done):
    """Everything after the rigid step: v_n+1, the modes, the openings at t_n+1, the gas from t_n to
    t_n+1, the ledger (bellows work, modal damping, gravity work), done[0] = push_done at t_n+1 and the
    linear modal model's validity limit at t_n+1 (core.modal.elastic_displacement_check: omega ...
    limit). Returns a status."""
    n_sec = R.shape[0]
    p_old = p.copy()
    # modes: exact recurrence, zero-order hold of f_n; damping dissipation by the trapezoid rule
    if Qf.size > 0:
        status, loss = modal_step_damped(coef, twozw, Qf, Vf, f_modal.ravel(), info, t + dt)
        if status != S.OK:
            return status
        ledger[L_DAMPING] += dt * loss
    m = Qf.size // n_sec
    Q = Qf.reshape(n_sec, m)
    for j in range(delta.shape[0]):
        for i in range(delta.shape[1]):
            delta_prev[j, i] = delta[j, i]
    kinematics(q1, Q, R0, Phi, nn, side_sector, side_edge, side_sign, normals, points, cg0,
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
    done[0] = push_done(rule, rivets_on, n_cells, n_queries, engaged, delta_prev, engage_limit)
    status = gas_step(gpar, gipar, gcells, link_ab, link_cda, gm, gU, gopening, gignited, gledger, gwall, wk,
                      lw, t, dt, d0, rate, info)
    if status != S.OK:
        return status
    return elastic_displacement_check(t + dt, Qf, omega, amp, order, shapes, flex, limit, info)


@njit(cache=True, error_model="numpy")
def forces_and_loads_bound(t, bound):
    """forces_and_loads(t, *bound.forces) (core.bound_args: the arguments bound once per run)."""
    return forces_and_loads(t, *bound.forces)


@njit(cache=True, error_model="numpy")
def advance_bound(t, dt, rule, steps, n_cells, q1, bound):
    """advance(t, dt, rule, steps, n_cells, q1, *bound.advance) (core.bound_args)."""
    return advance(t, dt, rule, steps, n_cells, q1, *bound.advance)
