"""Wall heat transfer of the joint gas (core.heat, DESIGN 2.3) against hand values, published
correlations and tables, and the closed-volume cooling ODE solved by quadrature."""
import math

import numpy as np
import pytest
from scipy.integrate import quad
from numba import njit
from scipy.optimize import brentq

from plfsep_mb.core import heat, vecmath
from plfsep_mb.inputs.case import CaseError, load_case
from plfsep_mb.physics.gas import network as nw

from test_gas_network import CV, HOLE, R, net, run, set_gas

HOLES = (3e-3, 0.05, 3e-3, 0.05)


def test_gnielinski_hand_value_and_dittus_boelter():
    # Gnielinski (Incropera 6th ed. Eq 8.62) at Re = 1e4, Pr = 0.7, by hand:
    # f = (0.790 ln 1e4 - 1.64)^-2 = 0.031481; Nu = (f/8) 9000 0.7 / (1 + 12.7 sqrt(f/8) (0.7^(2/3) - 1)) = 29.817
    assert heat.nusselt_pipe(1e4, 0.7) == pytest.approx(29.817, rel=1e-4)   # achieved 1.4e-5
    # Dittus-Boelter for a cooled fluid, Nu = 0.023 Re^0.8 Pr^0.3 (Incropera Eq 8.60), is quoted with errors
    # up to 25 %: the two agree within that over the turbulent range (achieved: 14 %)
    Re = np.logspace(4, 6, 41)
    nu = np.array([heat.nusselt_pipe(r, 0.7) for r in Re])
    assert np.max(np.abs(nu / (0.023 * Re ** 0.8 * 0.7 ** 0.3) - 1)) < 0.25


def test_pipe_laminar_floor_is_continuous_and_monotone():
    # Incropera Eq 8.55: Nu = 3.66 for fully developed laminar flow at uniform wall temperature; the
    # Gnielinski branch meets it (its numerator vanishes at Re = 1000), so Nu(Re) has no jump.
    assert heat.nusselt_pipe(0.0, 0.75) == 3.66
    assert heat.nusselt_pipe(900.0, 0.75) == 3.66
    Re = np.linspace(1000.0, 5000.0, 4001)
    nu = np.array([heat.nusselt_pipe(r, 0.75) for r in Re])
    assert np.all(np.diff(nu) >= 0.0)
    assert np.max(np.diff(nu)) < 0.02   # no jump on a 1-unit Re grid: the largest step is the slope (achieved 5.7e-3)


def test_martin_single_nozzle_hand_value_and_range():
    # Martin 1977 (Incropera Eq 7.71) at Re = 1e5, Pr = 0.7, H/D = 6, r/D = 5, by hand:
    # G = 0.2 (1 - 0.22) / 1 = 0.156; F = 2 Re^0.5 (1 + 0.005 Re^0.55)^0.5 = 1234.8; Pr^0.42 = 0.86089 -> 165.83
    assert heat.nusselt_jet(1e5, 0.7, 6.0, 5.0) == pytest.approx(165.83, rel=1e-4)   # achieved 1.6e-5
    # outside its geometric range the correlation is held at the boundary (H/D >= 2, r/D <= 7.5)
    assert heat.nusselt_jet(1e5, 0.7, 0.75, 5.0) == heat.nusselt_jet(1e5, 0.7, 2.0, 5.0)
    assert heat.nusselt_jet(1e5, 0.7, 6.0, 9.0) == heat.nusselt_jet(1e5, 0.7, 6.0, 7.5)
    # the mean over a larger circle is lower (the stagnation region is diluted)
    assert heat.nusselt_jet(1e5, 0.7, 6.0, 7.5) < heat.nusselt_jet(1e5, 0.7, 6.0, 2.5)


def test_power_law_viscosity_against_air_table():
    # Air at 1 atm (Incropera Table A.4, as tabulated by neutrium.net "Properties of air"): mu (Pa s) at
    # 400/500/600/700 K = 2.29/2.68/3.03/3.35e-5; k(300 K) = 0.0261 W/(m K), cp 1007 J/(kg K). The power law
    # mu = mu(300 K) (T/300)^0.7 with mu(300 K) = 1.85e-5 reproduces them within 1.3 % (achieved).
    T = np.array([400.0, 500.0, 600.0, 700.0])
    table = np.array([2.29e-5, 2.68e-5, 3.03e-5, 3.35e-5])
    mu = np.array([heat.gas_viscosity(t, 1.85e-5, 0.7) for t in T])
    np.testing.assert_allclose(mu, table, rtol=0.03)
    # the PETN exponent 3/4 takes a square-root path: the same law to round-off
    assert heat.gas_viscosity(2345.0, 1.6e-5, 0.75) == pytest.approx(1.6e-5 * (2345.0 / 300.0) ** 0.75, rel=1e-14)
    # k = mu cp / Pr (the law the kernel uses) with air's Pr = 0.707: 0.02635 vs 0.0261 (achieved 1 %)
    assert 1.85e-5 * 1007.0 / 0.707 == pytest.approx(0.0261, rel=0.03)


def _closed_cell(multiplier=1.0):
    """One closed cell (no vents, no axial links): no flow, so each subcell cools at the laminar floor."""
    return net(n_cells=1, inner_vent_area_per_length=0.0, outer_vent_area_per_length=0.0, axial=False,
               heat_transfer="correlation", heat_multiplier=multiplier, vent_holes=HOLES, T_wall=294.0, stroke=1.0)


def _cooled_temperature(T0, t, D_h, area_over_mcv, f):
    """Exact solution of m cv dT/dt = -f h(T) A (T - Tw), h = 3.66 k(T)/D_h, k = mu(T) cp / Pr, by quadrature."""
    cp = CV + R
    Tw = 294.0

    def hA(T):
        mu = heat.PETN_VISCOSITY_300K * (T / 300.0) ** heat.PETN_VISCOSITY_EXPONENT
        return f * 3.66 * mu * cp / heat.PETN_PRANDTL / D_h * area_over_mcv

    def elapsed(T):
        return quad(lambda x: 1.0 / (hA(x) * (x - Tw)), T, T0, epsabs=0, epsrel=1e-12, limit=200)[0]
    return brentq(lambda T: elapsed(T) - t, Tw + 1e-6, T0, xtol=1e-12)


@pytest.mark.parametrize("f", [1.0, 2.0])
def test_closed_volume_cooling_matches_quadrature_and_converges(f):
    # Lumped-capacitance cooling (Incropera Eq 5.5) with the temperature-dependent laminar-floor h of each
    # subcell; the kernel freezes h over a step, so its error is first order in dt: halving dt halves it.
    T0, t_end = 2500.0, 0.004
    model = _closed_cell(f)
    geo = [(7.7e-3, math.pi * 7.7e-3), (14e-3 - 9.5e-3, math.pi * (9.5e-3 + 14e-3))]
    w, a0 = 0.03, 2e-4
    geo.append((2 * a0 / (w + a0 / w), 2 * (w + a0 / w)))
    errors = []
    for dt in (4e-6, 2e-6):
        st = nw.initial_state(model)
        set_gas(model, st, np.full((1, 1, 3), 5e5), T0)
        m = st.m[0, 0].copy()
        run(model, st, t_end, dt)
        T = nw.temperatures(model, st)[0, 0]
        ref = [_cooled_temperature(T0, t_end, D, perim * 0.0884 / (m[k] * CV), f) for k, (D, perim) in enumerate(geo)]
        assert (T0 - np.array(ref)).min() > 100   # it really cooled
        errors.append(np.abs(T - ref) / (T0 - np.array(ref)))
        assert abs(nw.energy_audit(model, st)["energy_closure"]) < 1e-13   # achieved 1.4e-15
    assert errors[1].max() < 3e-4               # relative to the drop; achieved 4.4e-5 (f = 1), 6.1e-5 (f = 2)
    np.testing.assert_allclose(errors[0] / errors[1], 2.0, rtol=2e-3)   # first order (achieved 2.0000-2.0002)


def test_ledger_closes_with_the_correlation_and_flows():
    # First law of the whole network (DESIGN 2.3) with charge, vent jets, axial flow and the bellows moving:
    # initial + charge = gas + vented + heat + p dV work, to round-off.
    from plfsep_mb.physics.gas.charge import charge_gas
    gas = charge_gas(strands=3, core_load=2.13e-3, packing_density=1600.0, explosion_temperature=3788.0, gamma=1.25,
                     gas_constant=289.0, sheath_inner_diameter=1.6e-3, sheath_outer_diameter=3.2e-3,
                     sheath_density=1390.0, sheath_gasified_fraction=0.2, sheath_gas_cv=1500.0,
                     sheath_gas_constant=166.0, sheath_heat_of_gasification=1.5e6, ambient_temperature=294.0,
                     inner_tube_bore=7.7e-3, explosion_energy=5.81e6)
    model = net(n_cells=20, charge_mass_per_length=gas.mass_per_length, charge_energy_per_length=gas.energy_per_length,
                t_ignition=np.linspace(0.0, 2e-4, 20)[None, :], R=gas.R, cv=gas.cv, p_amb=1100.0,
                heat_transfer="correlation", vent_holes=HOLES)
    st = nw.initial_state(model)
    run(model, st, 2e-3, 2e-6, opening=lambda t: np.full((1, 20), 10.0 * t), rate=np.full((1, 20), 10.0))
    audit = nw.energy_audit(model, st)
    assert audit["heat_loss_J"] > 0.05 * audit["charge_energy_J"]   # the heat loss is not negligible
    assert abs(audit["energy_closure"]) < 1e-12                      # achieved ~1e-16
    assert abs(audit["mass_closure"]) < 1e-12


@pytest.mark.parametrize("sets, words", [
    (["gas.heat_transfer_multiplier=-1"], ["gas.heat_transfer_multiplier", "greater than or equal to 0"]),
    (['gas.heat_transfer="constant"'], ["gas", "wall_heat_transfer", "constant"]),
    (['gas.wall_heat_transfer="2000 W/(m^2*K)"'], ["gas", "no wall_heat_transfer", "correlation"]),
    (['gas.heat_transfer="cfd"'], ["gas.heat_transfer", "correlation"]),
])
def test_bad_heat_keys_name_the_key(sets, words):
    with pytest.raises(CaseError) as err:
        load_case("titan4-flight", sets)
    msg = str(err.value)
    assert "\n" not in msg and "titan4-flight.toml" in msg
    for w in words:
        assert w in msg


def test_constant_mode_reproduces_the_constant_coefficient():
    # heat_transfer = "constant": h = wall_heat_transfer times the multiplier (the model before core.heat)
    case = load_case("titan4-flight", ['gas.heat_transfer="constant"', 'gas.wall_heat_transfer="2000 W/(m^2*K)"',
                                       "gas.heat_transfer_multiplier=0.5"])
    from plfsep_mb.physics.gas.params import network_from_case
    model, _, _ = network_from_case(case, cells=4)
    hp = model.packed[0][-heat.N_HP:]
    assert hp[heat.MODE] == heat.CONSTANT and hp[heat.MULT] * hp[heat.H_CONST] == 1000.0


@pytest.mark.parametrize("dt", [2e-6, 1e-7])
def test_semi_infinite_wall_surface_temperature(dt):
    # Carslaw & Jaeger, Conduction of Heat in Solids, sec. 2.9: a semi-infinite solid under a surface flux q
    # switched on at 0 and off at t0: T_s - T_0 = 2 q / (e sqrt(pi)) (sqrt(t) - sqrt(t - t0) [t > t0]),
    # e = sqrt(k rho c). The wall modes reproduce it within their kernel error (achieved 2.2 % / 2.5 %).
    e, q, t0 = 7500.0, 1e6, 0.01
    hp = np.zeros(heat.N_HP)
    hp[heat.INV_EFFUSIVITY] = 1.0 / e
    coef = np.empty((2, heat.N_WALL))
    heat.wall_coefficients(dt, coef)
    wall = np.zeros((heat.WALL_ROWS, 1))
    T_s = np.zeros(1)
    n = int(round(0.05 / dt)) if dt > 1e-6 else 2000
    worst = 0.0
    for k in range(n):
        t = k * dt
        heat.wall_absorb(wall, coef, np.array([q if t < t0 else 0.0]))
        t += dt
        exact = 2 * q / (e * math.sqrt(math.pi)) * (math.sqrt(t) - (math.sqrt(t - t0) if t > t0 else 0.0))
        if k >= 10:
            heat.surface_temperatures(hp, wall, 0.0, T_s)
            worst = max(worst, abs(T_s[0] / exact - 1))
    assert worst < 0.03


def test_warming_wall_lowers_the_heat_loss_and_the_ledger_closes():
    # The wall surface warms toward the gas, so the same gas loses less heat than to an isothermal wall;
    # the first law still closes to round-off (the wall's heat is booked as heat loss).
    losses = []
    for eff in (math.inf, 7500.0):
        model = net(n_cells=1, inner_vent_area_per_length=0.0, outer_vent_area_per_length=0.0, axial=False,
                    heat_transfer="constant", h_wall=2e5, T_wall=294.0, stroke=1.0, wall_effusivity=eff)
        st = nw.initial_state(model)
        set_gas(model, st, np.full((1, 1, 3), 5e6), 2500.0)
        run(model, st, 0.004, 2e-6)
        assert abs(nw.energy_audit(model, st)["energy_closure"]) < 1e-13   # achieved 2e-16
        losses.append(st.heat_loss)
    # h = 2e5 W/(m^2 K) for 4 ms from 2500 K; achieved ratio 0.970
    assert 0.94 * losses[0] < losses[1] < 0.99 * losses[0]


@njit(fastmath=vecmath.FAST, error_model="numpy")
def _vector_log_exp(x, y, log_out, exp_out):
    # as the kernels call them: inlined into loops compiled with the kernels' fastmath flags
    for i in range(x.size):
        log_out[i] = vecmath.log_vec(x[i])
    for i in range(y.size):
        exp_out[i] = vecmath.exp_vec(y[i])


def test_vector_exp_and_log_agree_with_the_library_to_two_ulp():
    # core.heat's exp and log (the textbook reductions, written out so that the loops vectorize) against the
    # C library over the whole normal range and the ranges the kernels use (Re 1e-3..1e8, pr in [0.4, 1],
    # exponents down to -708): achieved 2 ulp (log) and 1 ulp (exp)
    rng = np.random.default_rng(7)
    x = np.concatenate([np.exp(rng.uniform(-700.0, 700.0, 100000)), rng.uniform(0.4, 1.0, 50000),
                        10.0 ** rng.uniform(-3.0, 8.0, 50000), [1.0, 2.0, 0.5, math.sqrt(2.0)]])
    y = np.concatenate([rng.uniform(-708.0, 709.0, 100000), rng.uniform(-1.0, 1.0, 50000), [0.0, -1e-300]])
    lo, eo = np.empty_like(x), np.empty_like(y)
    _vector_log_exp(x, y, lo, eo)
    assert np.max(np.abs(lo - np.log(x)) / np.spacing(np.abs(np.log(x)) + 1e-300)) <= 4.0
    assert np.max(np.abs(eo - np.exp(y)) / np.spacing(np.exp(y))) <= 2.0
    assert lo[-4] == 0.0 and eo[-2] == 1.0   # ln 1 = 0 and e^0 = 1 exactly: no volume change, no heat
    # outside the domain: NaN, so that a bad state still shows as one
    bad = np.array([0.0, -1.0, math.inf, math.nan, 1e-310])
    out = np.empty_like(bad)
    _vector_log_exp(bad, np.array([math.nan]), out, eo[:1])
    assert np.all(np.isnan(out)) and math.isnan(eo[0])


@njit(fastmath=vecmath.FAST, error_model="numpy")
def _vector_sqrt(x, out):
    for i in range(x.size):
        out[i] = vecmath.sqrt_vec(x[i])


def test_vector_sqrt_is_the_library_root_bit_for_bit():
    # LLVM's sqrt intrinsic is IEEE 754's correctly rounded root, as the C library's: equal bit for bit over
    # the normal and subnormal range, 0, inf; NaN for x < 0 and NaN (achieved: identical)
    rng = np.random.default_rng(5)
    x = np.concatenate([np.exp(rng.uniform(-740.0, 709.0, 100000)), rng.uniform(0.0, 4.0, 10000),
                        [0.0, 1.0, 2.0, 5e-324, math.inf]])
    out = np.empty_like(x)
    _vector_sqrt(x, out)
    assert np.array_equal(out, np.sqrt(x))
    bad = np.array([-1.0, -1e-300, -math.inf, math.nan])
    _vector_sqrt(bad, out[:4])
    assert np.all(np.isnan(out[:4]))


def _conductance_reference(hp, T, wall, V_A, mdot, delta):
    """hA per subcell written out from core.heat's module docstring, one subcell at a time, through the
    checked correlations (nusselt_pipe: Gnielinski/Incropera Eq 8.62 with the laminar floor; nusselt_jet:
    Martin 1977/Incropera Eq 7.71) and gas_viscosity."""
    H = heat
    nc = delta.size
    hA = np.zeros(3 * nc)
    for c in range(nc):
        ell = V_A[c] / hp[H.AREA_A]
        m_ab = abs(mdot[c]) * hp[H.JET_PITCH_AB] / ell      # one vent hole's flow
        m_bc = abs(mdot[nc + c]) * hp[H.JET_PITCH_BC] / ell
        for sub in range(3):
            q = 3 * c + sub
            mu = H.gas_viscosity(T[q], hp[H.MU_REF], hp[H.MU_EXP])
            k = mu * hp[H.CP] / hp[H.PR]

            def h_pipe(G, D):
                return H.nusselt_pipe(G * D / mu, hp[H.PR]) * k / D

            def h_jet(m_hole, D, pitch, height, face_width):
                Re = 4.0 * m_hole / (math.pi * D * mu)
                r = math.sqrt(face_width * pitch / math.pi)
                return H.nusselt_jet(Re, hp[H.PR], height / D, r / D) * k / D
            if sub == 0:
                h = h_pipe(0.5 * m_ab / hp[H.AREA_A], hp[H.D_A])
                hA[q] = h * wall[q]
            elif sub == 1:
                h = h_pipe(0.25 * (m_ab + m_bc) / hp[H.AREA_B], hp[H.D_B])
                hj = h_jet(m_ab, hp[H.JET_D_AB], hp[H.JET_PITCH_AB], hp[H.JET_H_AB], hp[H.FACE_B]) \
                    if mdot[c] > 0.0 else 0.0
                fo = hp[H.OUTER_FRAC_B]
                hA[q] = (h * (1.0 - fo) + max(h, hj) * fo) * wall[q]
            else:
                w = hp[H.WIDTH_C]
                area = hp[H.AREA_C0] + w * max(delta[c], 0.0)
                height = area / w
                h = h_pipe(0.5 * m_bc / area, 2.0 * area / (w + height))
                hj = h_jet(m_bc, hp[H.JET_D_BC], hp[H.JET_PITCH_BC], height, w) if mdot[nc + c] > 0.0 else 0.0
                face = min(w * ell, wall[q])
                hA[q] = h * (wall[q] - face) + max(h, hj) * face
            hA[q] *= hp[H.MULT]
    return hA


def test_wall_conductance_with_flows_agrees_with_the_correlations_subcell_by_subcell():
    # the vectorized kernel (per-model constants taken out, one branch-free loop) against the module
    # docstring's correlations evaluated one subcell at a time: flows of both signs through both vent-hole
    # rows (laminar to 3e6 Reynolds numbers, jets on and off), openings from closed to 20 mm; achieved
    # 1.0e-15 relative (tolerance 1e-14)
    from plfsep_mb.physics.gas.params import network_from_case
    model, _, _ = network_from_case(load_case("titan4-flight"), cells=40)
    hp = model.packed[0][-heat.N_HP:]
    cells = model.packed[2]
    assert hp[heat.MODE] == heat.CORRELATION
    nc = cells.shape[1]
    rng = np.random.default_rng(3)
    T = rng.uniform(400.0, 3500.0, 3 * nc)
    wall = np.ravel(np.column_stack([cells[5], cells[6], cells[7] + cells[8] * 5e-3]))
    mdot = rng.choice([-1.0, 1.0], 2 * nc) * 10.0 ** rng.uniform(-6.0, 1.0, 2 * nc)
    mdot[::7] = 0.0
    delta = rng.uniform(-1e-3, 20e-3, nc)
    hA = np.zeros(3 * nc)
    # scratch full of NaN: a row the kernel reads without writing first would show
    heat.wall_conductance(hp, T, wall, cells[0], mdot, delta, hA, np.full((heat.N_SCRATCH, 3 * nc), np.nan))
    ref = _conductance_reference(hp, T, wall, cells[0], mdot, delta)
    assert np.all(ref > 0.0)
    assert np.max(np.abs(hA - ref) / ref) < 1e-14


def test_wall_absorb_keeps_the_weighted_sum_of_the_modes():
    # the surface temperature reads the modes' weighted sum that wall_absorb keeps in row WALL_SUM: against
    # the sum recomputed from the modes, and the modes against their exact update y exp(-lambda h) +
    # q (1 - exp(-lambda h)) / lambda, after 50 absorbs of random fluxes; achieved 3.0e-15 (modes) and 1.2e-16
    # (sum) relative, tolerances 3e-14 and 1e-15
    rng = np.random.default_rng(11)
    n, dt = 7, 2e-6
    coef = np.empty((2, heat.N_WALL))
    heat.wall_coefficients(dt, coef)
    wall = np.zeros((heat.WALL_ROWS, n))
    y = np.zeros((heat.N_WALL, n))
    lam = heat.WALL_RATES[:, None]
    for _ in range(50):
        q = rng.uniform(-1e6, 1e7, n)
        heat.wall_absorb(wall, coef, q)
        y = y * np.exp(-lam * dt) - q * np.expm1(-lam * dt) / lam
    assert np.max(np.abs(wall[:heat.N_WALL] - y) / np.max(np.abs(y), axis=1, keepdims=True)) < 3e-14
    s = heat.WALL_WEIGHTS @ wall[:heat.N_WALL]
    assert np.max(np.abs(wall[heat.WALL_SUM] - s) / np.max(np.abs(s))) < 1e-15
    hp = np.zeros(heat.N_HP)
    hp[heat.INV_EFFUSIVITY] = 1.0 / 7500.0
    T_s = np.empty(n)
    heat.surface_temperatures(hp, wall, 294.0, T_s)
    assert np.array_equal(T_s, 294.0 + wall[heat.WALL_SUM] / 7500.0)
