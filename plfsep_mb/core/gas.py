"""Compiled gas-network step (DESIGN 2.3; paper Eqs 16-24): the one implementation the runs use.

`physics.gas.network` builds the model (topology, volumes, charge) and packs it into the plain
arrays below (`GasArrays`); `gas_step` advances the state in place. Physics per substep h (operator
split, each part conservative; details in `physics.gas.network`'s docstring):

1. bellows volume V_C = V_C0 + w l delta, adiabatic: U_C <- U_C (V_old/V_new)^(gamma-1) (paper Eq 23),
   the p dV work booked;
2. orifice flows, paper Eqs 16-18: unchoked psi = sqrt(2 gamma/(gamma-1) (pr^(2/gamma) - pr^((gamma+1)/gamma))),
   choked psi = psi*; mdot = Cd A p_up psi / sqrt(R T_up); energy carried as c_e T_up mdot
   (c_e = cp: exact first law; cv: the paper's mixing rule, Eq 22); explicit Euler or Heun with the
   flux limiter (no link more than `limiter` x equalises its two pressures in one substep);
3. wall heat loss Q = hA (T - T_s), hA per subcell from `core.heat.wall_conductance` (convective
   correlations driven by the subcell's gas state and the vent-hole flows of step 2), T_s the wall
   surface temperature (`core.heat`, semi-infinite wall, or T_wall), exact exponential relaxation at
   fixed mass (stable for any h).

Packed layout (flat subcell k = 3 c + sub, c = j n + i the flat cell, sub 0 A / 1 B / 2 C; the
ambient is node N = 3 J n):

* `par` (float): R, cv, gamma, (spare: was h_wall, now in the heat block), T_wall, p_amb, T_amb,
  cfl, limiter, pr_crit, psi_crit, C_area0, bellows width, stroke, vent_ramp, cd_axial_C, cd_vent,
  c_e, then from HEAT0 the heat block of `core.heat` (its `heat_parameters`)   (SI)
* `ipar` (int): heun, cc_start, cc_stop, vent_start, vent_stop
* `cells` (13, J n): V_A, V_B, V_C0, dV_C/ddelta, vent_area_full, wall_A, wall_B, wall_C0,
  dwall_C/ddelta, charge mass, charge internal energy, chemical energy, ignition time
* `link_ab` (2, L) uint32: the subcells each link joins (b may be the ambient N); `link_cda` (L,) Cd A
  of the fixed links (the C-C and vent areas follow the opening). Link order (`network._links`):
  A-B vent holes [0, nc), B-C vent holes [nc, 2 nc), A-A and B-B [2 nc, cc_start) (fixed areas), C-C
  [cc_start, cc_stop) and C-ambient [vent_start, vent_stop) (areas follow the opening); cell c's B-C
  hole is link nc + c and its bellows vent link vent_start + c (the by-cell loops of `_refresh` take
  them so; `network._pack` checks it)
* `ledger` (9,): vented mass, vented energy, heat loss, p dV work, charge mass, charge internal
  energy, chemical energy, substeps taken, next ignition time
* work arrays: `wk` (N_WK, max(N + 1, N_KEY)) and `lw` (N_LW, L: Cd A, limiter, signed orifice flow before the
  limiter, and scratch), owned by the state (scratch, not state). They also cache what does not change with the
  opening (`_refresh`): A/B volumes and walls, the fixed links' areas, their share of the C subcells'
  Cd A sums (per cell) and the A/B part of the max of sum Cd A / V, and the limiter coefficients of the links between fixed
  volumes for the last substep h (all bit for bit what recomputing them gives). And what the last
  `_refresh` made at the opening the last step ended at: when the next step starts there (no jump),
  its substep count takes those areas and volumes as they are.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from . import status as S
from .heat import INV_EFFUSIVITY, MULT as HEAT_MULT, \
    N_SCRATCH, N_WALL, surface_temperature, wall_absorb, wall_conductance, wall_coefficients
from .vecmath import FAST, exp_vec, log_vec, sqrt_vec

TINY = 1e-300  # keeps U/(m cv) finite (= 0) in an empty subcell without a branch
# subcells per cell, unsigned: a cell index from an (unsigned) link end stays unsigned, so indexing with it
# needs no check for a negative index (which numba otherwise adds to every gather)
SUBCELLS_PER_CELL = np.uint32(3)

# par indices
R_, CV, GAMMA, _SPARE, T_WALL, P_AMB, T_AMB, CFL, LIMITER, PR_CRIT, PSI_CRIT, C_AREA0, WIDTH, STROKE, \
    VENT_RAMP, CD_AXIAL_C, CD_VENT, C_E = range(18)
HEAT0 = 18  # start of the core.heat parameter block in par
# ipar indices
HEUN, CC_START, CC_STOP, VENT_START, VENT_STOP = range(5)
# cells rows
V_A, V_B, V_C0, DVC, VENT_FULL, WALL_A, WALL_B, WALL_C0, DWALL_C, CHARGE_M, CHARGE_U, CHEM, T_IGN = range(13)
# ledger entries
VENT_M, VENT_E, HEAT, WORK, CHG_M, CHG_U, CHG_CHEM, SUBSTEPS, NEXT_IGN = range(9)
# wk rows (WD0, WD1: the openings at the start / end of a substep; WACC: the C subcells' sum of Cd A, WACC0
# the fixed links' share of it, both per cell; WHEAT: `_advance_cells`'
# wall heat exchange (core.heat's conductance, then the relaxation factor, then the flux: one row, as the
# first is read only to make the second, the second only to make the third); WDM1, WDU1: Heun's first rates;
# WKEY: what the cached parts of wk, lw were made for, `_refresh`; WIRT, WIP, WRSQ, WP: 1 / (R T), 1 / p,
# sqrt(1 / (R T)) and p of the subcells, for the link loop of `_rates`; WM2, WU2: Heun's predictor state, WM2
# before it `_refresh`'s scratch; WT, the rates' temperatures, before them the substep count's).
# From WCOND the N_SCRATCH rows of core.heat.wall_conductance: WIRT .. WDU1, which `_advance_cells` no longer
# needs when it calls it (the rates are made), so the step touches fewer rows
WT, WVINV, WDM, WDU, WM2, WU2, WWALL, WD0, WD1, WACC, WHEAT, WACC0, WKEY, WIRT, WIP, WRSQ, WP, WDM1, \
    WDU1 = range(19)
WCOND = WIRT
N_WK = WCOND + N_SCRATCH
assert N_WK == WDU1 + 1
# WKEY entries:
# * KEY_FIXED: the opening-independent parts made (1.0);
# * KEY_H, KEY_LIMITER, KEY_GAMMA: the substep h, limiter and gamma of the cached limiter coefficients;
# * KEY_G_AB, KEY_G: max of sum Cd A / V over the A and B subcells, and over all at the opening of the
#   last `_refresh` (`_g_max`);
# * KEY_AT_D0: the substep h of the last full `_refresh` if it was made at the opening in wk[WD0] (0: not
#   known to be; set by `gas_step` on success, cleared by `_refresh`);
# * KEY_SHUT0, KEY_SHUT1: a range of links the last `_refresh` found all closed (the bellows vents before
#   the stroke; start = stop: none), which `_rates` skips.
KEY_FIXED, KEY_H, KEY_LIMITER, KEY_GAMMA, KEY_G_AB, KEY_G, KEY_AT_D0, KEY_SHUT0, KEY_SHUT1 = range(9)
N_KEY = 9
# lw rows: Cd A, limiter coefficient, unlimited orifice flow (documented above), and `_link_flows`' scratch:
# the signed mass flow of each link, and for the list of unchoked links their pressure ratio (then psi),
# link index, orifice flow / psi signed as p_a - p_b, and limiter flow
LCDA, LLIM, LFLOW, LMDOT, LC_PR, LC_LINK, LC_MOR, LC_MLIM = range(8)
N_LW = 8


@njit(cache=True, fastmath=FAST, error_model="numpy")
def _refresh_fixed(ipar, cells, link_ab, link_cda, wk, lw):
    """The parts of wk, lw that do not depend on the opening: A/B inverse volumes and wall areas, the
    ambient, the fixed links' Cd A and their share of the C subcells' Cd A sums (links in order, as
    `_refresh` adds them; per cell), and the A and B subcells' part of `_g_max` (only fixed links join
    them)."""
    nc = cells.shape[1]
    N = 3 * nc
    for c in range(nc):
        wk[WVINV, 3 * c] = 1.0 / cells[V_A, c]
        wk[WVINV, 3 * c + 1] = 1.0 / cells[V_B, c]
        wk[WWALL, 3 * c] = cells[WALL_A, c]
        wk[WWALL, 3 * c + 1] = cells[WALL_B, c]
    wk[WVINV, N] = 0.0  # the ambient is an infinite reservoir
    cda = lw[LCDA]
    acc = wk[WACC]   # every subcell's sum here, for now (`_refresh` makes the row anew)
    acc[:] = 0.0
    for l in range(ipar[CC_START]):
        cda[l] = link_cda[l]
        acc[link_ab[0, l]] += cda[l]
        acc[link_ab[1, l]] += cda[l]
    g = 0.0
    for k in range(N):
        if k % 3 != 2:
            g = max(g, acc[k] * wk[WVINV, k])
        else:
            wk[WACC0, k // 3] = acc[k]
    wk[WKEY, KEY_G_AB] = g
    wk[WKEY, KEY_FIXED] = 1.0
    wk[WKEY, KEY_H] = 0.0   # no limiter coefficients cached yet


@njit(cache=True, fastmath=FAST, error_model="numpy", inline="always")
def _limiter_coefficient(par, h, vinv_a, vinv_b):
    """The limiter coefficient of a link between volumes 1/vinv_a, 1/vinv_b (m^3): the dm that equalises
    p_a, p_b is |dp| / (gamma R T_up (1/V_a + 1/V_b)), so lim = limiter / (h gamma (1/V_a + 1/V_b)),
    times 1 / (R T_up) in `_rates`."""
    return par[LIMITER] / (h * par[GAMMA] * (vinv_a + vinv_b))


@njit(cache=True, fastmath=FAST, error_model="numpy")
def _limiter_coefficients(par, link_ab, wk, lim, h, start, stop):
    """`_limiter_coefficient` of links start..stop-1, through their ends."""
    for l in range(start, stop):
        lim[l] = _limiter_coefficient(par, h, wk[WVINV, link_ab[0, l]], wk[WVINV, link_ab[1, l]])


@njit(cache=True, fastmath=FAST, error_model="numpy")
def _limiter_coefficients_bc(par, wk, lim, h):
    """`_limiter_coefficient` of the B-C vent holes, lim[c] that of cell c's (it joins subcells 3 c + 1,
    3 c + 2): the same numbers, by cell rather than through the link ends (a loop that vectorizes)."""
    vinv = wk[WVINV]
    for c in range(lim.size):
        lim[c] = _limiter_coefficient(par, h, vinv[3 * c + 1], vinv[3 * c + 2])


@njit(cache=True, fastmath=FAST, error_model="numpy")
def _limiter_coefficients_vent(par, wk, lim, h):
    """`_limiter_coefficient` of the bellows vents, lim[c] that of cell c's (subcell 3 c + 2 to the
    ambient, node 3 nc), by cell (a loop that vectorizes)."""
    vinv = wk[WVINV]
    v_amb = vinv[3 * lim.size]
    for c in range(lim.size):
        lim[c] = _limiter_coefficient(par, h, vinv[3 * c + 2], v_amb)


@njit(cache=True, fastmath=FAST, error_model="numpy")
def _refresh(par, ipar, cells, link_ab, link_cda, delta, h, wk, lw, full):
    """Opening-dependent link areas, C volumes, wall areas and limiter coefficients at `delta`
    (`full` False: areas and volumes only, all the substep count needs). Only what touches a bellows
    (C) subcell depends on the opening: the rest is made once per work arrays (`_refresh_fixed`), and
    the limiter coefficients of the links between fixed volumes once per substep length h. The C
    subcells' sums of Cd A (wk[WACC, c] of cell c) are added to the fixed links' share as the areas are
    made (in link order), for `_g_max`."""
    nc = delta.size
    wk[WKEY, KEY_AT_D0] = 0.0
    if wk[WKEY, KEY_FIXED] != 1.0:
        _refresh_fixed(ipar, cells, link_ab, link_cda, wk, lw)
    cda, lim, acc, acc0 = lw[LCDA], lw[LLIM], wk[WACC], wk[WACC0]
    for c in range(nc):
        wk[WVINV, 3 * c + 2] = 1.0 / (cells[V_C0, c] + cells[DVC, c] * delta[c])  # DESIGN 2.3
        acc[c] = acc0[c]
        if full:
            wk[WWALL, 3 * c + 2] = cells[WALL_C0, c] + cells[DWALL_C, c] * max(delta[c], 0.0)
    for l in range(ipar[CC_START], ipar[CC_STOP]):
        # passage between two bellows cells: the mean of their free cross-sections A0 + w delta
        ca = link_ab[0, l] // SUBCELLS_PER_CELL
        cb = link_ab[1, l] // SUBCELLS_PER_CELL
        cda[l] = par[CD_AXIAL_C] * (par[C_AREA0] + par[WIDTH] * 0.5 * (delta[ca] + delta[cb]))
        acc[ca] += cda[l]
        acc[cb] += cda[l]
    ramp = max(par[VENT_RAMP], 1e-12)
    shut = True
    vent = cda[ipar[VENT_START]:ipar[VENT_STOP]]   # cell c's bellows vent: link VENT_START + c
    for c in range(nc):
        # bellows vent: area ramps linearly from 0 at the stroke to full at stroke + vent_ramp
        frac = min(max((delta[c] - par[STROKE]) / ramp, 0.0), 1.0)
        vent[c] = par[CD_VENT] * cells[VENT_FULL, c] * frac
        acc[c] += vent[c]
        shut &= vent[c] == 0.0
    wk[WKEY, KEY_SHUT0] = ipar[VENT_START] if shut else 0.0
    wk[WKEY, KEY_SHUT1] = ipar[VENT_STOP] if shut else 0.0
    g_c = wk[WM2, :nc]   # the C subcells' sum Cd A / V (scratch: Heun's row, made after this)
    for c in range(nc):
        g_c[c] = acc[c] * wk[WVINV, 3 * c + 2]
    wk[WKEY, KEY_G] = _max_of(g_c, wk[WKEY, KEY_G_AB])
    if not full:
        return
    key = wk[WKEY]
    if key[KEY_H] != h or key[KEY_LIMITER] != par[LIMITER] or key[KEY_GAMMA] != par[GAMMA]:
        # links between fixed volumes: A-B vent holes and A-A, B-B
        _limiter_coefficients(par, link_ab, wk, lim, h, 0, nc)
        _limiter_coefficients(par, link_ab, wk, lim, h, 2 * nc, ipar[CC_START])
        key[KEY_H], key[KEY_LIMITER], key[KEY_GAMMA] = h, par[LIMITER], par[GAMMA]
    # links with a C end: B-C vent holes, C-C, C-ambient (not the range found closed: `_rates` skips it)
    _limiter_coefficients_bc(par, wk, lim[nc:2 * nc], h)
    _limiter_coefficients(par, link_ab, wk, lim, h, ipar[CC_START], ipar[CC_STOP])
    if not shut:
        _limiter_coefficients_vent(par, wk, lim[ipar[VENT_START]:ipar[VENT_STOP]], h)


@njit(cache=True, error_model="numpy")
def _g_max(wk):
    """max over subcells of sum over their links of Cd A / V (1/m), the fastest filling rate / c, at the
    opening of the last `_refresh` (which makes it: the A and B subcells, which only fixed links join,
    maxed in wk[WKEY, KEY_G_AB], the C subcells' sums, from the fixed links' share in wk[WACC0], added
    there)."""
    return wk[WKEY, KEY_G]


@njit(cache=True, fastmath=FAST, error_model="numpy")
def _subcell_state(par, m, U, wk):
    """p = (gamma - 1) U / V (paper Eq 24 written with U = m cv T), T = U / (m cv), 1 / (R T), its square
    root and 1 / p of every subcell into wk (the per-link divisions and roots of `_link_flows` done
    once per subcell)."""
    g = par[GAMMA]
    R = par[R_]
    cv = par[CV]
    for k in range(m.size):
        pk = U[k] * wk[WVINV, k] * (g - 1.0)
        Tk = U[k] / (m[k] * cv + TINY)
        irt = 1.0 / (R * Tk + TINY)
        wk[WP, k] = pk
        wk[WT, k] = Tk
        wk[WIRT, k] = irt
        wk[WRSQ, k] = sqrt_vec(irt)
        wk[WIP, k] = 1.0 / (pk + TINY)


@njit(cache=True, fastmath=FAST, error_model="numpy")
def _ambient_state(par, wk, N):
    """The ambient node N in the rows of `_subcell_state`."""
    wk[WP, N] = par[P_AMB]
    wk[WT, N] = par[T_AMB]
    wk[WIRT, N] = 1.0 / (par[R_] * par[T_AMB] + TINY)
    wk[WRSQ, N] = math.sqrt(wk[WIRT, N])
    wk[WIP, N] = 1.0 / (par[P_AMB] + TINY)


@njit(cache=True, fastmath=FAST, error_model="numpy")
def _link_flows(par, link_ab, wk, lw, dm, dU, l0, l1):
    """Add the orifice flows of links l0..l1-1 to dm/dt, dU/dt (paper Eqs 16-19 with DESIGN 2.3 energy),
    from the subcell state of `_subcell_state`; their unlimited orifice flows into lw[LFLOW]. Four passes:
    the links by their ends' state (gathers, branches), the unchoked links' psi (the power, in a loop
    the compiler vectorizes: `core.vecmath`'s exp_vec / log_vec over a contiguous list of them), their
    flows, and the sums by link ends in link order."""
    g = par[GAMMA]
    k_unch = 2.0 * g / (g - 1.0)
    inv_g = 1.0 / g
    n = _classify_links(par, link_ab, wk, lw, k_unch, inv_g, l0, l1)
    psi = lw[LC_PR]
    for j in range(n):
        pr = psi[j]
        s = exp_vec(inv_g * log_vec(pr))         # paper Eq 17: pr^(2/g) - pr^((g+1)/g) = s (s - pr)
        psi[j] = sqrt_vec(max(k_unch * s * (s - pr), 0.0))
    flow, mflux = lw[LFLOW], lw[LMDOT]
    link, m_or, mlim = lw[LC_LINK], lw[LC_MOR], lw[LC_MLIM]
    for j in range(n):
        l = int(link[j])
        flow[l] = m_or[j] * psi[j]               # (psi >= 0: the sign of p_a - p_b)
        mflux[l] = math.copysign(min(abs(m_or[j]) * psi[j], mlim[j]), m_or[j])
    la, lb = link_ab[0], link_ab[1]
    c_e = par[C_E]
    T = wk[WT]
    for l in range(l0, l1):
        a = la[l]
        b = lb[l]
        mdot = mflux[l]
        # the energy leaves at the upstream temperature: mdot has the sign of p_a - p_b (0 on a closed link,
        # where either end's T gives e = 0); both read, then selected: no branch
        ta, tb = T[a], T[b]
        e = (mdot * (ta if mdot > 0.0 else tb)) * c_e
        dm[a] -= mdot
        dm[b] += mdot
        dU[a] -= e
        dU[b] += e


@njit(cache=True, fastmath=FAST, error_model="numpy")
def _classify_links(par, link_ab, wk, lw, k_unch, inv_g, l0, l1):
    """The signed mass flow (kg/s, positive a -> b; lw[LMDOT]) and the orifice flow before the limiter
    (lw[LFLOW]) of the closed, choked and limiter-bound links
    among l0..l1-1; the others (unchoked, paper Eq 17) listed in the LC_ rows for `_link_flows`, their
    count returned. lw[LFLOW] drives the wall heat transfer (core.heat): the orifice law at these
    pressures, as the limited flux of an equalising link scales as 1/h and would make h a property of
    the step."""
    p, irt, rsq, ip = wk[WP], wk[WIRT], wk[WRSQ], wk[WIP]
    cda, lim, flow, mflux = lw[LCDA], lw[LLIM], lw[LFLOW], lw[LMDOT]
    c_pr, c_link, c_mor, c_mlim = lw[LC_PR], lw[LC_LINK], lw[LC_MOR], lw[LC_MLIM]
    la, lb = link_ab[0], link_ab[1]
    # psi^2 = k s (s - pr) >= k pr (s - pr), and s - pr = pr^(1/g) - pr is concave, so on [pr*, 1] it
    # lies above its chord: psi >= sqrt(k_lb pr (1 - pr)). Where the limiter is below that, it binds
    # and the power need not be evaluated.
    pr_crit = par[PR_CRIT]
    f_crit = pr_crit ** inv_g - pr_crit
    k_lb = k_unch * f_crit / (1.0 - pr_crit)
    n = 0
    for l in range(l0, l1):
        a = la[l]
        b = lb[l]
        pa, pb = p[a], p[b]
        dp = pa - pb
        if cda[l] == 0.0 or dp == 0.0:
            flow[l] = mflux[l] = 0.0
            continue
        u = a if dp >= 0.0 else b
        pr = min(pa, pb) * ip[u]                 # paper Eq 16
        mlim = abs(dp) * lim[l] * irt[u]
        m_or = cda[l] * max(pa, pb) * rsq[u]     # the orifice flow / psi
        if pr < pr_crit:
            psi = par[PSI_CRIT]                  # paper Eq 18, choked
            flow[l] = math.copysign(m_or * psi, dp)
            mflux[l] = math.copysign(min(m_or * psi, mlim), dp)
        elif mlim * mlim <= m_or * m_or * (k_lb * pr * (1.0 - pr)):
            # the limiter binds below even the lower bound of psi; for lw[LFLOW] the chord bound, 6-13 % low,
            # is enough
            flow[l] = math.copysign(m_or * sqrt_vec(k_lb * pr * (1.0 - pr)), dp)
            mflux[l] = math.copysign(mlim, dp)
        else:
            c_pr[n], c_link[n], c_mor[n], c_mlim[n] = pr, l, math.copysign(m_or, dp), mlim
            n += 1
    return n


@njit(cache=True, fastmath=FAST, error_model="numpy")
def _rates(par, link_ab, m, U, wk, lw, dm, dU):
    """dm/dt, dU/dt (N + 1 with the ambient last): paper Eqs 16-19 with DESIGN 2.3 energy. The links of
    the range `_refresh` found closed (wk[WKEY, KEY_SHUT0:KEY_SHUT1 + 1]) carry no flow: they are skipped."""
    N = m.size
    _subcell_state(par, m, U, wk)
    _ambient_state(par, wk, N)
    dm[:] = 0.0
    dU[:] = 0.0
    s0, s1 = int(wk[WKEY, KEY_SHUT0]), int(wk[WKEY, KEY_SHUT1])
    for row in (LFLOW, LMDOT):
        lw[row, s0:s1] = 0.0
    _link_flows(par, link_ab, wk, lw, dm, dU, 0, s0)
    _link_flows(par, link_ab, wk, lw, dm, dU, s1, link_ab.shape[1])


@njit(cache=True, error_model="numpy")
def _first_nonfinite(x):
    """Index of the first NaN/inf in x, or -1."""
    for k in range(x.size):
        if not math.isfinite(x[k]):
            return k
    return -1


@njit(cache=True, error_model="numpy")
def _most_negative(x):
    """Index of the most negative entry of x, or -1 when none is negative."""
    worst, kw = 0.0, -1
    for k in range(x.size):
        if x[k] < worst:
            worst, kw = x[k], k
    return kw


@njit(cache=True, error_model="numpy")
def _check(m, U, t, info):
    """Status of the state: a NaN/inf or a negative mass or internal energy, located in `info`."""
    for x, nonfinite in ((m, S.GAS_NONFINITE_MASS), (U, S.GAS_NONFINITE_ENERGY)):
        k = _first_nonfinite(x)
        if k >= 0:
            info[0], info[1], info[2] = t, k, x[k]
            return nonfinite
    for x, negative in ((m, S.GAS_NEGATIVE_MASS), (U, S.GAS_NEGATIVE_ENERGY)):
        k = _most_negative(x)
        if k >= 0:
            info[0], info[1], info[2] = t, k, x[k]
            return negative
    return S.OK


@njit(cache=True, fastmath=FAST, error_model="numpy")
def _isentropic_C(par, cells, U, delta_old, delta_new, ledger, t, info):
    """U_C <- U_C (V_old/V_new)^(gamma-1): adiabatic volume change, exact p dV (paper Eq 23). The power
    as exp((gamma - 1) ln(V_old/V_new)) by `core.vecmath` (within 2 ulp of the library's), in a loop that
    vectorizes, after a pass that checks every V_new > 0 (the state is left as it was if one is not)."""
    for c in range(delta_new.size):
        Vn = cells[V_C0, c] + cells[DVC, c] * delta_new[c]
        if not (Vn > 0.0):   # also catches a NaN
            info[0], info[1], info[2] = t, 3 * c + 2, Vn
            return S.GAS_BELLOWS_VOLUME
    ex = par[GAMMA] - 1.0
    before = 0.0
    after = 0.0
    for c in range(delta_new.size):
        Vn = cells[V_C0, c] + cells[DVC, c] * delta_new[c]
        Vo = cells[V_C0, c] + cells[DVC, c] * delta_old[c]
        uc = U[3 * c + 2]
        un = uc * exp_vec(ex * log_vec(Vo / Vn))
        un = uc if Vo == Vn else un   # (the same number: ln 1 = 0, e^0 = 1 exactly)
        before += uc
        after += un
        U[3 * c + 2] = un
    ledger[WORK] += before - after
    return S.OK


@njit(cache=True, error_model="numpy")
def _ignite(cells, m, U, ignited, ledger, t_end):
    """Deposit the charge gas in subcell A of every cell whose ignition time is before t_end (paper:
    t_i = x_i / V); book it and the next ignition time in the ledger."""
    nxt = math.inf
    for c in range(ignited.size):
        if not ignited[c]:
            if cells[T_IGN, c] < t_end:
                m[3 * c] += cells[CHARGE_M, c]
                U[3 * c] += cells[CHARGE_U, c]
                ignited[c] = True
                ledger[CHG_M] += cells[CHARGE_M, c]
                ledger[CHG_U] += cells[CHARGE_U, c]
                ledger[CHG_CHEM] += cells[CHEM, c]
            else:
                nxt = min(nxt, cells[T_IGN, c])
    ledger[NEXT_IGN] = nxt


@njit(cache=True, fastmath=FAST, error_model="numpy")
def _max_temperature(m, U, cv, T):
    """(max over subcells of T = U / (m cv) (K, NaN ignored; >= 0), whether every m, U >= 0 (False also for a
    NaN)); T (N) scratch. The temperatures first, in a loop the compiler vectorizes, then their maximum
    (`_max_of`)."""
    N = m.size
    ok = True
    for q in range(N):
        T[q] = U[q] / (m[q] * cv + TINY)
        ok &= (m[q] >= 0.0) & (U[q] >= 0.0)
    return _max_of(T, 0.0), ok


@njit(cache=True, fastmath=FAST, error_model="numpy")
def _max_of(x, init):
    """max(init, x[0], x[1], ...) (NaN entries ignored): four running maxima over interleaved entries, joined
    at the end (the maximum of a set does not depend on the order; four chains of compares run at once where
    one would wait on each)."""
    n = x.size
    t0 = t1 = t2 = t3 = init
    n4 = n - n % 4
    for q in range(0, n4, 4):
        t0 = max(t0, x[q])
        t1 = max(t1, x[q + 1])
        t2 = max(t2, x[q + 2])
        t3 = max(t3, x[q + 3])
    for q in range(n4, n):
        t0 = max(t0, x[q])
    return max(max(t0, t1), max(t2, t3))


@njit(cache=True, fastmath=FAST, error_model="numpy")
def _substep_count(par, m, U, wk, t, dt, info):
    """(k, status): k = ceil(dt sigma_max / cfl) substeps, sigma_max = c(T_max) max_k sum Cd A / V_k
    (the fastest orifice filling rate); the state is checked on the way."""
    k = 1
    if par[CFL] > 0.0:
        T_max, ok = _max_temperature(m, U, par[CV], wk[WT, :m.size])   # (WT: the rates' to make)
        if not ok or not (T_max < math.inf):
            st = _check(m, U, t, info)
            if st != S.OK:
                return 1, st
            info[0], info[1], info[2] = t, -1, T_max
            return 1, S.GAS_NONFINITE_TEMPERATURE
        T_max = max(T_max, par[T_AMB])
        sigma = math.sqrt(par[GAMMA] * par[R_] * T_max) * _g_max(wk)
        k = max(1, int(math.ceil(dt * sigma / par[CFL] - 1e-9)))
    return k, S.OK


@njit(cache=True, fastmath=FAST, error_model="numpy")
def _heun_average(par, link_ab, m, U, m2, U2, wk, lw, dm, dU, h):
    """Heun's rates: the mean of dm/dt, dU/dt at the state and at its Euler predictor (in dm, dU)."""
    N = m.size
    dm1, dU1 = wk[WDM1], wk[WDU1]
    dm1[:] = dm
    dU1[:] = dU
    for q in range(N):
        m2[q] = m[q] + h * dm1[q]
        U2[q] = U[q] + h * dU1[q]
    _rates(par, link_ab, m2, U2, wk, lw, dm, dU)
    for q in range(N + 1):
        dm[q] = 0.5 * (dm[q] + dm1[q])
        dU[q] = 0.5 * (dU[q] + dU1[q])


@njit(cache=True, fastmath=FAST, error_model="numpy")
def _advance_cells(par, cells, m, U, dm, dU, h, heat, warm, wall, coef, wk, lw, delta):
    """(heat lost J, bad) of every cell: its subcells' m, U advanced by h along dm, dU, then the
    wall heat loss Q = h_A (T - T_s) as the exact relaxation at fixed mass,
    U <- U_eq + (U - U_eq) exp(-h_A h / (m cv)) (stable for any h_A), h_A from `core.heat`'s
    correlations at the rates' temperatures and flows (wk[WT], lw[LFLOW]), T_s the wall surface
    (`core.heat`, before this substep's flux) or T_wall, and the wall modes (and their sum, the next
    substep's T_s) advanced by the flux; the
    update also flags a negative or non-finite state. (Separate loops: each is simple enough to
    compile well; one fused loop over the subcells measured slower.)"""
    hp = par[HEAT0:]
    N = m.size
    # one row, in place: hA (W/K), then the relaxation factor, then the flux to the wall (W/m^2)
    T, area, xq = wk[WT], wk[WWALL], wk[WHEAT]
    if heat:
        wall_conductance(hp, T, area, cells[V_A], lw[LFLOW], delta, xq, wk[WCOND:])
    cv, T_wall = par[CV], par[T_WALL]
    if heat:
        # the relaxation factors first, in a loop of few arrays that the compiler vectorizes
        for q in range(N):
            xq[q] = exp_vec(-h * xq[q] / ((m[q] + h * dm[q]) * cv + TINY))
    lost = 0.0
    ok = True
    for q in range(N):
        mq = m[q] + h * dm[q]
        uq = U[q] + h * dU[q]
        if heat:
            U_eq = mq * cv * (surface_temperature(hp, wall, q, T_wall) if warm else T_wall)
            u_new = U_eq + (uq - U_eq) * xq[q]
            lost += uq - u_new
            xq[q] = (uq - u_new) / (h * area[q])
            uq = u_new
        m[q] = mq
        U[q] = uq
        ok &= (mq >= 0.0) & (uq >= 0.0) & (mq < math.inf) & (uq < math.inf)   # no branch: vectorizes
    if warm:
        wall_absorb(wall, coef, xq[:N])
    return lost, not ok


@njit(cache=True, fastmath=FAST, error_model="numpy")
def gas_step(par, ipar, cells, link_ab, link_cda, m, U, opening, ignited, ledger, wall, wk, lw,
             t, dt, delta0, rate, info):
    """Advance the gas (m, U, opening, ignited, ledger, wall: in place) from t to t + dt (s).

    wall (core.heat.WALL_ROWS, N): the wall modes of every subcell and their weighted sum (its surface
    temperature, core.heat).
    delta0: opening (m) of every cell at t; rate: its rate (m/s) over the step. A jump of delta0
    from the opening the state was left at is applied first as an instantaneous adiabatic volume
    change. Sub-steps k = ceil(dt sigma_max / cfl), sigma_max = c(T_max) max_k sum Cd A / V_k.
    Ignition (paper: t_i = x_i / V): subcell A of a cell receives the charge gas at the start of the
    step that contains its ignition time. Returns a status code (core.status).
    """
    nc = opening.size
    N = 3 * nc
    if t + dt > ledger[NEXT_IGN]:
        _ignite(cells, m, U, ignited, ledger, t + dt)
    jump = False
    moving = False
    for c in range(nc):
        if delta0[c] != opening[c]:
            jump = True
        if rate[c] != 0.0:
            moving = True
    if jump:
        st = _isentropic_C(par, cells, U, opening, delta0, ledger, t, info)
        if st != S.OK:
            return st
    # while the openings move, each substep refreshes at its own end: here only the count needs them.
    # When delta0 is where the last step ended (no jump), they are still those of its last refresh (and
    # so are the limiter coefficients if its substep was dt).
    h_last = _refreshed_at(par, wk, delta0)
    if not (h_last > 0.0 if moving else h_last == dt):
        _refresh(par, ipar, cells, link_ab, link_cda, delta0, dt, wk, lw, not moving)
    k, st = _substep_count(par, m, U, wk, t, dt, info)
    if st != S.OK:
        return st
    h = dt / k
    if k > 1 and not moving:
        _refresh(par, ipar, cells, link_ab, link_cda, delta0, h, wk, lw, True)
    dm, dU = wk[WDM], wk[WDU]
    m2, U2 = wk[WM2, :N], wk[WU2, :N]
    d_prev, d_next = wk[WD0, :nc], wk[WD1, :nc]
    d_prev[:] = delta0
    heun = ipar[HEUN] != 0
    heat = par[HEAT0 + HEAT_MULT] > 0.0   # 0: adiabatic walls
    warm = heat and par[HEAT0 + INV_EFFUSIVITY] > 0.0   # the walls' surface warms (core.heat)
    coef = np.empty((2, N_WALL))
    wall_coefficients(h, coef)
    for sub in range(k):
        tau1 = (sub + 1) * h
        if moving:
            for c in range(nc):
                d_next[c] = delta0[c] + rate[c] * tau1
            _refresh(par, ipar, cells, link_ab, link_cda, d_next, h, wk, lw, True)
            st = _isentropic_C(par, cells, U, d_prev, d_next, ledger, t + tau1, info)
            if st != S.OK:
                return st
            d_prev[:] = d_next
        _rates(par, link_ab, m, U, wk, lw, dm, dU)
        if heun:
            _heun_average(par, link_ab, m, U, m2, U2, wk, lw, dm, dU, h)
        ledger[VENT_M] += h * dm[N]
        ledger[VENT_E] += h * dU[N]
        lost, bad = _advance_cells(par, cells, m, U, dm, dU, h, heat, warm, wall, coef, wk, lw, d_prev)
        ledger[HEAT] += lost
        if bad:
            return _check(m, U, t + tau1, info)
    for c in range(nc):
        opening[c] = delta0[c] + rate[c] * dt
    ledger[SUBSTEPS] += k
    wk[WKEY, KEY_AT_D0] = h   # the last refresh was at d_prev (wk[WD0])
    return S.OK


@njit(cache=True, error_model="numpy")
def _refreshed_at(par, wk, delta):
    """The substep h of the last full `_refresh` if it was made at `delta` (bit for bit) with the current
    limiter and gamma, else 0."""
    key = wk[WKEY]
    h = key[KEY_AT_D0]
    if h == 0.0 or key[KEY_LIMITER] != par[LIMITER] or key[KEY_GAMMA] != par[GAMMA]:
        return 0.0
    for c in range(delta.size):
        if wk[WD0, c] != delta[c]:
            return 0.0
    return h


@njit(cache=True, error_model="numpy")
def bellows_pressure(par, cells, U, opening, out):
    """Bellows (subcell C) pressure p_C (Pa) per flat cell: (gamma - 1) U_C / V_C (paper Eq 24)."""
    for c in range(opening.size):
        out[c] = (par[GAMMA] - 1.0) * U[3 * c + 2] / (cells[V_C0, c] + cells[DVC, c] * opening[c])


def new_work_arrays(n_subcells: int, n_links: int) -> tuple[np.ndarray, np.ndarray]:
    """Scratch arrays (wk (N_WK, >= N + 1), lw (N_LW, L)) for `gas_step`; they belong to one network model
    (they cache its opening-independent parts, `_refresh`)."""
    # at least N_KEY columns: the WKEY row of a one-cell network would be too short for its entries
    return np.zeros((N_WK, max(n_subcells + 1, N_KEY))), np.zeros((N_LW, n_links))
