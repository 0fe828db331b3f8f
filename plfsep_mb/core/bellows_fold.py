"""Compiled plastic-hinge law of the folded bellows unfolding as the rails open (issue 14).

Model (physics side and sources: `physics.joint.bellows_fold`): each bellows side wall is a zig-zag of
n_p flat panels between the rails, with developed height H rail to rail. At bellows height h (the
rails' opening plus the height h0 it already has at zero opening) the panels lie at phi = asin(h / H)
to the rails, and the wall's hinge lines have turned through 2 n_p phi (n_p - 1 inner folds by 2 phi,
two root folds by phi). Rigid-perfectly plastic hinge lines dissipate M_p per unit hinge length and
radian (Jones, Structural Impact: M_0 = sigma_0 t^2 / 4 per unit length), so per unit joint length

    W'(h) = c asin(h / H),   f'(h) = dW'/dh = c / sqrt(H^2 - h^2),   c = 2 n_w n_p M_p  (N)

with n_w = 2 walls. fold_par = [h0 (m), H (m), c l (N m, c times the cell length l), k_e (N/m)].

Elastoplastic and dissipative (the structure of the rivet law, core.rivets): a cell's force is
F = clip(k_e (delta - delta_p), 0, f'(h0 + delta) l), with delta_p the plastic (unfolded) opening, which
only grows, delta_p <- max(delta_p, delta - F / k_e). The folds yield (turn) only while the bellows
extends past where it has been unfolded to; reclosing gives nothing back and costs nothing (F = 0 below
delta_p, no refolding); reopening re-stresses them over the elastic range f' l / k_e before they turn
again. F is continuous in delta, so round-off in the openings of a structure at rest gives round-off in
the force. Only while the bellows is engaged (the folds stop when it lets go at stroke + vent ramp).
The ledger books exactly the work the held force does on the rails, F_n (delta_n+1 - delta_n): the
step's share is added when the next step starts (`bellows_unfolding`), and `pending_work` is the share
of the last step not yet booked.
"""

from __future__ import annotations

import math

from numba import njit


@njit(cache=True, error_model="numpy")
def unfolding_force_per_length(h, H, c):
    """f'(h) = c / sqrt(H^2 - h^2) (N/m) for 0 <= h < H; 0 at or beyond H (the walls are straight)."""
    if h >= H or c <= 0.0:
        return 0.0
    return c / math.sqrt(H * H - h * h)


@njit(cache=True, error_model="numpy")
def bellows_unfolding(n_cells, delta, delta_prev, engaged, fold_par, plastic, f_fold, fpt, ledger, slot):
    """Unfolding resistance of every cell at t_n (module docstring); state in place.

    delta / delta_prev (3, n_cells + ...) openings at t_n and t_n-1 (m); engaged (3, n_cells) the
    bellows still pushes; plastic (3, n_cells) the unfolded opening delta_p (m); f_fold (3, n_cells) in:
    the force of step n-1, out: the force of step n (N, positive resists the opening); fpt the net
    separating point forces, reduced by it; ledger[slot] += f_n-1 (delta_n - delta_n-1) (J).
    """
    h0, H, c_len, k_e = fold_par[0], fold_par[1], fold_par[2], fold_par[3]
    # the work summed in a register, in the cells' order (the same sum as adding into the ledger
    # cell by cell, without a store-to-load chain through it)
    work = ledger[slot]
    for j in range(f_fold.shape[0]):
        for i in range(n_cells):
            d = delta[j, i]
            work += f_fold[j, i] * (d - delta_prev[j, i])
            f = 0.0
            if engaged[j, i] and d > plastic[j, i]:
                y = unfolding_force_per_length(h0 + d, H, c_len)
                f = min(k_e * (d - plastic[j, i]), y)
                plastic[j, i] = max(plastic[j, i], d - f / k_e) if k_e > 0.0 else d
            f_fold[j, i] = f
            fpt[j, i] -= f
    ledger[slot] = work


@njit(cache=True, error_model="numpy")
def pending_work(n_cells, delta, delta_prev, f_fold):
    """Work (J) of the last step's unfolding forces over that step, sum f_n (delta_n+1 - delta_n),
    not yet in the ledger (booked when the next step starts)."""
    w = 0.0
    for j in range(f_fold.shape[0]):
        for i in range(n_cells):
            w += f_fold[j, i] * (delta[j, i] - delta_prev[j, i])
    return w
