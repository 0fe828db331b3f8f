"""Wall heat transfer of the joint gas (DESIGN 2.3): convective correlations driven by each subcell's
gas state and flow, compiled for `core.gas.gas_step`.

Q_wall = f_h h A_wall (T - T_wall) per subcell, with f_h the uncertain multiplier (case key
gas.heat_transfer_multiplier) and h from:

* flow along the tubes and the bellows (fully developed turbulent pipe flow, Gnielinski 1976,
  Int. Chem. Eng. 16, 359, Eq. in Incropera et al., Fundamentals of Heat and Mass Transfer, 6th ed.,
  Eq 8.62; stated accuracy +-10 % for 3e3 <= Re <= 5e6, 0.5 <= Pr <= 2000):
  Nu = (f/8)(Re - 1000) Pr / (1 + 12.7 sqrt(f/8) (Pr^(2/3) - 1)),  f = (0.790 ln Re - 1.64)^-2,
  floored at the laminar value Nu = 3.66 (uniform wall temperature, Incropera Eq 8.55), which the
  formula crosses near Re = 1.6e3, so Nu(Re) is continuous. h = Nu k / D_h. The mass flux is the
  flow along the passage that feeds (A), crosses (B) or spreads from (C) the vent holes: each hole's
  flow mdot_hole comes half from each side, rho u A = mdot_hole / 2 (B: the mean of its inlet and
  outlet holes), over the passage cross-section; Re = (rho u) D_h / mu. The charge burns along the
  whole joint within ~1 ms (x / 7 km/s), so the tubes are fed locally and these radial flows set the
  velocities. The link flows along the joint are not used: the network's axial orifices give
  mdot ~ sqrt(dp) between cells, which falls as the cells are refined (h would depend on the mesh),
  and their flux-limited values scale as 1/step. mdot is the orifice law at the current pressures,
  before the flux limiter. Bulk properties, no property-ratio correction
  (for a gas cooled by the wall the exponent of (T/T_w) is ~0: Kays & Crawford, Convective Heat and
  Mass Transfer, 3rd ed., sec. 14-4).
* the vent-hole jets impinging on the facing wall (A->B jets on the outer tube, B->C jets on the
  bellows wall): Martin 1977 (Adv. Heat Transfer 13, 1; Incropera Eq 7.71), single round nozzle,
  average over the circle of radius r around the stagnation point:
  Nu = (D/r)(1 - 1.1 D/r)/(1 + 0.1 (H/D - 6) D/r) * 2 Re^0.5 (1 + 0.005 Re^0.55)^0.5 * Pr^0.42,
  Re = u_jet D / nu = 4 mdot_hole / (pi D mu), valid 2e3 <= Re <= 4e5, 2 <= H/D <= 12,
  2.5 <= r/D <= 7.5 (H/D and r/D are held to that range; Re beyond 4e5 is extrapolated: the
  formula then grows as Re^0.78, like the pipe law). r: the circle of the facing-wall area one hole
  serves (facing width x pitch). The facing wall takes the larger of the jet and the pipe value.
* gas properties of the PETN products (3 CO2 + 2 CO + 4 H2O + 2 N2, mass fractions 0.42/0.18/0.23/
  0.18): mu = mu_ref (T/300 K)^n, k = mu cp / Pr with the network's cp. h depends on them only as
  mu^0.2 cp Pr^-0.6 (turbulent), so their uncertainty is small next to the correlation's scatter.

`constant` mode (case key gas.heat_transfer = "constant"): h = gas.wall_heat_transfer everywhere
(the model before the correlation; kept to reproduce the recorded regression fixtures).

Wall temperature (case key gas.wall_model = "semi-infinite"): the heat flux q (W/m^2) the gas gives a
subcell's wall warms its surface as a semi-infinite solid does (the thermal penetration depth over the
push, sqrt(alpha t) ~ 0.2 mm, is below the 0.9 mm tube wall): Duhamel's integral
  T_s - T_w0 = (1/e) int_0^t q(tau) / sqrt(pi (t - tau)) dtau,   e = sqrt(k rho c) (effusivity)
(Carslaw & Jaeger, Conduction of Heat in Solids, 2nd ed., sec. 2.9), with the kernel written as
1/sqrt(pi s) = (1/pi) int e^(u/2) exp(-s e^u) du and the u-integral taken by the trapezoid rule
(step 2, 14 rates e^u from 1e-3 to 2e8 1/s): T_s - T_w0 = (1/e) sum_i w_i y_i, y_i' = q - lambda_i y_i,
each advanced exactly over a substep with q held. Kernel error < 2.5 % for lags 0.1 us - 0.1 s
(the trapezoid error; step 1.5 and 20 rates would give 0.6 %, at 1.4x the cost, for an effect that
is itself ~10 % of the heat loss). The gas sees T_s of the previous substep
(explicit); stable while h 2 sqrt(dt/pi) / e << 1, i.e. h << 5e6 W/(m^2 K) at dt = 2 us.
"isothermal": T_s = T_w0 (1/e = 0).

Numba's on-disk cache keys a compiled function on its own file only: `core.gas.gas_step` embeds
these functions, so after editing this file clear plfsep_mb/core/__pycache__/*.nb[ci].
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit

from .vecmath import FAST, exp_vec, log_vec, sqrt_vec

NU_LAMINAR = 3.66            # fully developed laminar pipe flow, uniform wall temperature (Incropera Eq 8.55)
RE_GNIELINSKI_ZERO = 1000.0  # the Gnielinski numerator vanishes here; below it the laminar floor holds

#: PETN products: mu(300 K) and the power-law exponent, [EST] from the constituents' 300 K values
#: (CO2 1.50e-5, CO 1.77e-5, N2 1.78e-5, H2O ~1.0e-5 Pa s) and exponents (0.67 N2 ... 0.79 CO2, ~1 H2O;
#: White, Viscous Fluid Flow, 3rd ed., Table 1-2); Pr of combustion products 0.7-0.8.
PETN_VISCOSITY_300K = 1.6e-5     # Pa s
PETN_VISCOSITY_EXPONENT = 0.75
PETN_PRANDTL = 0.75
VISCOSITY_T_REF = 300.0          # K

#: semi-infinite wall: trapezoid rule of the Duhamel kernel in u = ln(rate) (module docstring)
WALL_DU = 2.0
WALL_RATES = np.exp(np.arange(-7.0, 19.0 + 1e-9, WALL_DU))           # 1/s
WALL_WEIGHTS = WALL_DU * np.sqrt(WALL_RATES) / math.pi                 # 1/s^0.5
N_WALL = WALL_RATES.size
#: the wall state of a network: (WALL_ROWS, N), rows 0..N_WALL-1 the modes y_i (W s/m^2) of every subcell,
#: row WALL_SUM their weighted sum sum_i w_i y_i (W s^0.5/m^2), which `wall_absorb` keeps
WALL_SUM = N_WALL
WALL_ROWS = N_WALL + 1

# hp (heat parameter block) indices
MODE, MULT, H_CONST, MU_REF, MU_EXP, PR, PR23, PR042, CP, D_A, D_B, AREA_A, AREA_B, OUTER_FRAC_B, \
    JET_D_AB, JET_PITCH_AB, JET_H_AB, FACE_B, JET_D_BC, JET_PITCH_BC, WIDTH_C, AREA_C0, INV_EFFUSIVITY = range(23)
N_HP = 23
CONSTANT, CORRELATION = 0, 1


def heat_parameters(*, mode, multiplier, h_constant, cp, inner_bore, inner_tube_outer_diameter,
                    outer_tube_bore, inner_vent_diameter, inner_vent_pitch, outer_vent_diameter,
                    outer_vent_pitch, bellows_width, bellows_area0, wall_effusivity=math.inf, mu_ref=PETN_VISCOSITY_300K,
                    mu_exp=PETN_VISCOSITY_EXPONENT, prandtl=PETN_PRANDTL) -> np.ndarray:
    """The hp block (SI) of `wall_conductance` from the joint geometry (m, m^2), the gas (cp J/(kg K)) and
    the wall's effusivity sqrt(k rho c) (W s^0.5/(m^2 K); inf: isothermal wall)."""
    if mode not in ("constant", "correlation"):
        raise ValueError(f"heat transfer mode must be 'constant' or 'correlation', got {mode!r}")
    Dio, Do = inner_tube_outer_diameter, outer_tube_bore
    hp = np.zeros(N_HP)
    hp[MODE] = CONSTANT if mode == "constant" else CORRELATION
    hp[MULT], hp[H_CONST], hp[CP] = multiplier, h_constant, cp
    hp[MU_REF], hp[MU_EXP], hp[PR] = mu_ref, mu_exp, prandtl
    hp[PR23], hp[PR042] = prandtl ** (2.0 / 3.0), prandtl ** 0.42
    hp[D_A], hp[D_B] = inner_bore, Do - Dio                  # annulus: D_h = D_o - D_i
    hp[AREA_A] = math.pi / 4.0 * inner_bore ** 2
    hp[AREA_B] = math.pi / 4.0 * (Do ** 2 - Dio ** 2)
    hp[OUTER_FRAC_B] = Do / (Do + Dio)                       # outer-tube share of B's wall
    hp[JET_D_AB], hp[JET_PITCH_AB] = inner_vent_diameter, inner_vent_pitch
    hp[JET_H_AB] = 0.5 * (Do - Dio)                          # hole exit to the outer tube wall
    hp[FACE_B] = math.pi * Do
    hp[JET_D_BC], hp[JET_PITCH_BC] = outer_vent_diameter, outer_vent_pitch
    hp[WIDTH_C], hp[AREA_C0] = bellows_width, bellows_area0
    hp[INV_EFFUSIVITY] = 1.0 / wall_effusivity
    return hp


@njit(cache=True, error_model="numpy", inline="always")
def gas_viscosity(T, mu_ref, exponent):
    """mu (Pa s) = mu_ref (T / 300 K)^exponent (power law, White Table 1-2)."""
    x = T * (1.0 / VISCOSITY_T_REF)
    if exponent == 0.75:   # the PETN value: two square roots
        r = sqrt_vec(x)
        return mu_ref * r * sqrt_vec(r)
    return mu_ref * exp_vec(exponent * log_vec(x))


@njit(cache=True, error_model="numpy", inline="always")
def _nu_pipe(Re, Pr, c_pr):
    """Gnielinski floored at 3.66. With y = 0.790 ln Re - 1.64 (> 0 where the formula applies,
    Re > 1000), f/8 = 1/(8 y^2) and sqrt(f/8) = 1/(sqrt(8) y), so Nu = (Re - 1000) Pr / (8 y (y + c_pr)),
    c_pr = 12.7 (Pr^(2/3) - 1) / sqrt(8) (`_pipe_constant`): one log and one division. Written as a
    selection, not a branch, so that a loop over cells vectorizes."""
    y = 0.790 * log_vec(Re) - 1.64
    nu = max((Re - 1000.0) * Pr / (8.0 * y * (y + c_pr)), NU_LAMINAR)
    return NU_LAMINAR if Re <= RE_GNIELINSKI_ZERO else nu


@njit(cache=True, error_model="numpy")
def _pipe_constant(Pr23):
    return 12.7 * (Pr23 - 1.0) / math.sqrt(8.0)


@njit(cache=True, error_model="numpy")
def nusselt_pipe(Re, Pr):
    """Nu of fully developed pipe flow: Gnielinski (1976) floored at the laminar 3.66 (module docstring)."""
    return _nu_pipe(Re, Pr, _pipe_constant(Pr ** (2.0 / 3.0)))


@njit(cache=True, error_model="numpy", inline="always")
def _jet_geometry(H_D, r_D):
    """Martin's geometry factor (D/r)(1 - 1.1 D/r)/(1 + 0.1 (H/D - 6) D/r), H/D and r/D held to the range."""
    return _jet_geometry_dr(H_D, 1.0 / min(max(r_D, 2.5), 7.5))


@njit(cache=True, error_model="numpy", inline="always")
def _jet_geometry_dr(H_D, d_r):
    """`_jet_geometry` with D/r (already held to the range) given."""
    H_D = min(max(H_D, 2.0), 12.0)
    return d_r * (1.0 - 1.1 * d_r) / (1.0 + 0.1 * (H_D - 6.0) * d_r)


@njit(cache=True, error_model="numpy", inline="always")
def _jet_reynolds_factor(Re):
    """Martin's Re factor 2 Re^0.5 (1 + 0.005 Re^0.55)^0.5 (Re > 0)."""
    return 2.0 * sqrt_vec(Re * (1.0 + 0.005 * exp_vec(0.55 * log_vec(Re))))


@njit(cache=True, error_model="numpy", inline="always")
def _nu_jet(Re, Pr042, geom):
    """Martin's Nu = geom 2 Re^0.5 (1 + 0.005 Re^0.55)^0.5 Pr^0.42 (Re > 0)."""
    return geom * _jet_reynolds_factor(Re) * Pr042


@njit(cache=True, error_model="numpy")
def nusselt_jet(Re, Pr, H_D, r_D):
    """Area-mean Nu = h D / k of a single round impinging jet (Martin 1977; module docstring)."""
    return _nu_jet(Re, Pr ** 0.42, _jet_geometry(H_D, r_D))


@njit(cache=True, error_model="numpy")
def conductance_constants(hp):
    """The per-model constants of `wall_conductance`: f_h, cp / Pr, Gnielinski's c_pr (`_nu_pipe`), the
    A -> B jets' geometry factor (H/D and r/D fixed by the tube geometry) and the B -> C jets' D/r held to
    the range (their H is the bellows height, which follows the opening); r is the radius of the circle of facing
    wall one hole serves (facing width x pitch)."""
    r_ab = math.sqrt(hp[FACE_B] * hp[JET_PITCH_AB] / math.pi)
    r_bc = math.sqrt(hp[WIDTH_C] * hp[JET_PITCH_BC] / math.pi)
    return (hp[MULT], hp[CP] / hp[PR], _pipe_constant(hp[PR23]),
            _jet_geometry(hp[JET_H_AB] / hp[JET_D_AB], r_ab / hp[JET_D_AB]),
            1.0 / min(max(r_bc / hp[JET_D_BC], 2.5), 7.5))


#: rows of the scratch of `wall_conductance`: per subcell, pipe Re and h / Nu; per jet (B's per cell, then C's),
#: jet Re and h / (its Re factor) (0 where no jet flows); per cell, the mass flow of one A-B and of one B-C
#: vent hole
RE_PIPE, H_PIPE, RE_JET, H_JET, M_AB, M_BC = range(6)
N_SCRATCH = 6


@njit(cache=True, fastmath=FAST, error_model="numpy")
def wall_conductance(hp, T, wall, V_A, mdot, delta, hA, work):
    """hA (W/K) of every subcell into `hA` (3 nc): f_h h A_wall, h from the module docstring.

    T: subcell temperatures (K); wall: wall areas (m^2); V_A: inner-tube volumes (m^3, gives the cell
    length); mdot: the signed mass flows of the links (kg/s; links 0..nc-1 are A_c-B_c, nc..2nc-1
    are B_c-C_c); delta: opening (m) per cell; work: scratch (N_SCRATCH, 3 nc). Per subcell, the module docstring's Re = G D_h / mu, h = Nu k / D_h
    with k = mu cp / Pr, f_h (h_pipe (A - F) + max(h_pipe, h_jet) F) with F the facing wall (0 in A);
    the per-model constants taken out (`conductance_constants`). Loops of few arrays each, which the
    compiler vectorizes: mu per subcell, the hole flows per cell, the inputs of A, B and C, the pipe law
    per subcell, the jet law over the B and C jets (per cell, contiguous: none in A), then hA per cell
    (no branch)."""
    nc = delta.size
    N = 3 * nc
    if hp[MODE] == CONSTANT:
        for q in range(N):
            hA[q] = hp[MULT] * hp[H_CONST] * wall[q]
        return
    f, cpr, c_pr, geom_ab, dr_bc = conductance_constants(hp)
    re_p, h_p, re_j, h_j = work[RE_PIPE], work[H_PIPE], work[RE_JET, :2 * nc], work[H_JET, :2 * nc]
    rj_b, hj_b, rj_c, hj_c = re_j[:nc], h_j[:nc], re_j[nc:], h_j[nc:]   # the jets: B's per cell, then C's
    m_ab, m_bc = work[M_AB], work[M_BC]
    mu_ref, mu_exp = hp[MU_REF], hp[MU_EXP]
    for q in range(N):
        mu = gas_viscosity(T[q], mu_ref, mu_exp)
        h_p[q] = mu          # for now: mu and 1 / mu
        re_p[q] = 1.0 / mu
    inv_area_a = 1.0 / hp[AREA_A]
    pitch_ab, pitch_bc = hp[JET_PITCH_AB], hp[JET_PITCH_BC]
    for c in range(nc):
        # mass flow of one vent hole (the link smears ell / pitch of them); half of it flows along the
        # passage from each side of the hole
        inv_ell = 1.0 / (V_A[c] * inv_area_a)
        m_ab[c] = abs(mdot[c]) * pitch_ab * inv_ell
        m_bc[c] = abs(mdot[nc + c]) * pitch_bc * inv_ell
    # A: the inner tube, G = m_ab / 2 over its bore
    g_a, k_a = 0.5 * inv_area_a * hp[D_A], cpr / hp[D_A]         # Re_A = g_a m_ab / mu, h / (Nu mu)
    for c in range(nc):
        re_p[3 * c] = g_a * m_ab[c] * re_p[3 * c]
        h_p[3 * c] = k_a * h_p[3 * c]
    # B: the annulus, G = (m_ab + m_bc) / 4 over its cross-section; A -> B jets hit the outer tube
    g_b, k_b = 0.25 / hp[AREA_B] * hp[D_B], cpr / hp[D_B]
    j_ab = 4.0 / (math.pi * hp[JET_D_AB])                        # Re_jet = j m_hole / mu
    kj_ab = geom_ab * hp[PR042] * cpr / hp[JET_D_AB]
    outer_b = hp[OUTER_FRAC_B]
    for c in range(nc):
        q = 3 * c + 1
        inv_mu, mu = re_p[q], h_p[q]
        re_p[q] = g_b * (m_ab[c] + m_bc[c]) * inv_mu
        h_p[q] = k_b * mu
        rj_b[c] = j_ab * m_ab[c] * inv_mu
        hj_b[c] = kj_ab * mu if mdot[c] > 0.0 else 0.0
    # C: the w x height bellows channel, D_h = 4 A / P = 2 area / (w + height), G = m_bc / 2 over its
    # area, so Re = m_bc / ((w + height) mu), h / Nu = k (w + height) / (2 area); B -> C jets cross it
    # to its far wall
    w, area_c0 = hp[WIDTH_C], hp[AREA_C0]
    inv_w = 1.0 / w
    j_bc = 4.0 / (math.pi * hp[JET_D_BC])
    kj_bc = hp[PR042] * cpr / hp[JET_D_BC]
    inv_dj_bc = 1.0 / hp[JET_D_BC]
    for c in range(nc):
        q = 3 * c + 2
        inv_mu, mu = re_p[q], h_p[q]
        area = area_c0 + w * max(delta[c], 0.0)
        height = area * inv_w
        r = 1.0 / ((w + height) * area)
        re_p[q] = m_bc[c] * inv_mu * area * r
        h_p[q] = 0.5 * mu * cpr * (w + height) * (w + height) * r
        rj_c[c] = j_bc * m_bc[c] * inv_mu
        hj_c[c] = _jet_geometry_dr(height * inv_dj_bc, dr_bc) * kj_bc * mu if mdot[nc + c] > 0.0 else 0.0
    Pr = hp[PR]
    for q in range(N):
        h_p[q] = _nu_pipe(re_p[q], Pr, c_pr) * h_p[q]
    for k in range(2 * nc):
        hjet = h_j[k] * _jet_reynolds_factor(re_j[k])
        h_j[k] = hjet if h_j[k] > 0.0 else 0.0       # (no jet: Re may be 0, its log NaN)
    for c in range(nc):
        # A: no jet, no facing wall; B, C: the facing wall F takes the larger of the jet and the pipe h
        hA[3 * c] = f * (h_p[3 * c] * wall[3 * c])
        hpipe, wq = h_p[3 * c + 1], wall[3 * c + 1]
        F = outer_b * wq
        hA[3 * c + 1] = f * (hpipe * (wq - F) + max(hpipe, hj_b[c]) * F)
        hpipe, wq = h_p[3 * c + 2], wall[3 * c + 2]
        F = min(w * V_A[c] * inv_area_a, wq)
        hA[3 * c + 2] = f * (hpipe * (wq - F) + max(hpipe, hj_c[c]) * F)


@njit(cache=True, error_model="numpy")
def wall_coefficients(h, coef):
    """coef[0] = exp(-lambda_i h), coef[1] = (1 - exp(-lambda_i h)) / lambda_i (s): the exact update of
    the wall modes over a substep h (s) with the flux held."""
    for i in range(N_WALL):
        d = math.exp(-WALL_RATES[i] * h)
        coef[0, i] = d
        coef[1, i] = -math.expm1(-WALL_RATES[i] * h) / WALL_RATES[i]


@njit(cache=True, fastmath=FAST, error_model="numpy", inline="always")
def surface_temperature(hp, wall, q, T_w0):
    """T_s (K) of subcell q's wall: T_w0 + (1/e) sum_i w_i y_i (module docstring), the sum kept in
    wall[WALL_SUM] by `wall_absorb`."""
    return T_w0 + hp[INV_EFFUSIVITY] * wall[WALL_SUM, q]


@njit(cache=True, fastmath=FAST, error_model="numpy")
def surface_temperatures(hp, wall, T_w0, out):
    """T_s (K) of every subcell's wall into out (N): `surface_temperature`."""
    for q in range(wall.shape[1]):
        out[q] = surface_temperature(hp, wall, q, T_w0)


@njit(cache=True, fastmath=FAST, error_model="numpy")
def wall_absorb(wall, coef, flux):
    """Advance every subcell's wall modes over a substep in which the gas gave it flux[q] (W/m^2):
    y_i <- y_i exp(-lambda_i h) + flux (1 - exp(-lambda_i h)) / lambda_i, and their weighted sum
    sum_i w_i y_i into wall[WALL_SUM] (the surface temperature's, in the same pass over the modes:
    mode by mode over contiguous subcells, the sum in mode order)."""
    s = wall[WALL_SUM]
    s[:] = 0.0
    for i in range(N_WALL):
        y, d, g, w = wall[i], coef[0, i], coef[1, i], WALL_WEIGHTS[i]
        for q in range(flux.size):
            yq = y[q] * d + flux[q] * g
            y[q] = yq
            s[q] += w * yq
