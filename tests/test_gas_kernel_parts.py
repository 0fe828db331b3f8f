"""Parts of the compiled gas step (`core.gas`) that were rewritten for speed, each against an independent
evaluation in numpy: the bellows' adiabatic volume change (paper Eq 23), the filling-rate bound of the
substep count that `_refresh` makes as it makes the areas, the closed vent range `_rates` skips, and the
largest temperature of the substep count."""
import numpy as np
import pytest

from plfsep_mb.core import gas as G
from plfsep_mb.core import heat as H
from plfsep_mb.core import status as S

GAMMA = 1.18


def _bellows(rng, nc):
    """par (gamma only), the cell table (bellows volumes only) and a random U of nc cells."""
    par = np.zeros(G.HEAT0 + H.N_HP)
    par[G.GAMMA] = GAMMA
    cells = np.zeros((13, nc))
    cells[G.V_C0] = rng.uniform(1e-6, 1e-5, nc)
    cells[G.DVC] = rng.uniform(1e-4, 1e-3, nc)
    return par, cells, rng.uniform(1.0, 100.0, 3 * nc)


def test_bellows_volume_change_follows_the_adiabatic_power_law():
    # paper Eq 23: U_C (V_C)^(gamma - 1) stays constant; the kernel's power is exp((gamma - 1) ln(V_old/V_new))
    # (core.vecmath), the reference numpy's power
    rng = np.random.default_rng(3)
    nc = 300
    par, cells, U0 = _bellows(rng, nc)
    d_old = rng.uniform(0.0, 0.03, nc)
    d_new = d_old + rng.uniform(-2e-3, 2e-3, nc)
    d_new[::7] = d_old[::7]                                   # cells at rest
    U, ledger, info = U0.copy(), np.zeros(9), np.zeros(4)
    assert G._isentropic_C(par, cells, U, d_old, d_new, ledger, 0.0, info) == S.OK
    V_old = cells[G.V_C0] + cells[G.DVC] * d_old
    V_new = cells[G.V_C0] + cells[G.DVC] * d_new
    ref = U0[2::3] * (V_old / V_new) ** (GAMMA - 1.0)
    # achieved 3.8e-16 (2 ulp)
    assert np.max(np.abs(U[2::3] - ref) / ref) <= 3e-15
    assert np.array_equal(U[2::3][::7], U0[2::3][::7])        # at rest: unchanged, bit for bit
    assert np.array_equal(U[0::3], U0[0::3]) and np.array_equal(U[1::3], U0[1::3])
    # the p dV work the gas did, booked as sum(U before) - sum(U after): round-off of the sums of U.
    # achieved 2.7e-16 of sum(U)
    assert abs(ledger[G.WORK] - np.sum(U0[2::3] - ref)) <= 2.5e-15 * np.sum(U0[2::3])


def test_non_positive_bellows_volume_is_refused_and_leaves_the_state():
    rng = np.random.default_rng(4)
    nc = 20
    par, cells, U0 = _bellows(rng, nc)
    d_old = rng.uniform(0.0, 0.03, nc)
    d_new = d_old + 1e-3
    d_new[12] = -cells[G.V_C0, 12] / cells[G.DVC, 12] - 1e-3   # V_C < 0 in cell 12
    U, ledger, info = U0.copy(), np.zeros(9), np.zeros(4)
    assert G._isentropic_C(par, cells, U, d_old, d_new, ledger, 1e-3, info) == S.GAS_BELLOWS_VOLUME
    assert info[0] == 1e-3 and info[1] == 3 * 12 + 2 and info[2] < 0.0
    assert np.array_equal(U, U0) and ledger[G.WORK] == 0.0


@pytest.fixture(scope="module")
def titan4_gas():
    from plfsep_mb.inputs.case import load_case
    from plfsep_mb.physics.gas.params import setup_from_case

    return setup_from_case(load_case("titan4-flight")).model


def _refreshed(model, delta):
    par, ipar, cells, link_ab, link_cda = model.packed
    wk, lw = G.new_work_arrays(model.n_subcells, link_ab.shape[1])
    G._refresh(par, ipar, cells, link_ab, link_cda, delta, 2e-6, wk, lw, True)
    return wk, lw


def _openings(par, nc, seed, venting, every):
    """Random openings below the stroke; where venting, every `every`-th cell's vent part-open or open."""
    rng = np.random.default_rng(seed)
    delta = rng.uniform(0.0, par[G.STROKE], nc)
    if venting:
        delta[::every] = par[G.STROKE] + rng.uniform(0.0, 2.0 * par[G.VENT_RAMP], delta[::every].size)
    return delta


def _volumes(cells, delta):
    """V of every subcell (A, B, C of each cell in turn) from the cell table."""
    return np.stack([cells[G.V_A], cells[G.V_B], cells[G.V_C0] + cells[G.DVC] * delta], axis=1).reshape(-1)


@pytest.mark.parametrize("venting", [False, True])
def test_refresh_makes_the_filling_rate_bound_of_the_substep_count(titan4_gas, venting):
    # sigma_max / c = max over subcells of sum over their links of Cd A / V: here with np.add.at over the
    # links' areas as _refresh made them, the volumes from the cell table
    model = titan4_gas
    par, ipar, cells, link_ab, _ = model.packed
    nc = cells.shape[1]
    delta = _openings(par, nc, 5, venting, 3)
    wk, lw = _refreshed(model, delta)
    cda = lw[G.LCDA]
    N = 3 * nc
    acc = np.zeros(N + 1)
    np.add.at(acc, link_ab[0], cda)
    np.add.at(acc, link_ab[1], cda)
    ref = np.max(acc[:N] / _volumes(cells, delta))
    # achieved 0 (closed vents), 2.0e-16 (venting): the same sums in the same order, 1 / V against / V
    assert abs(G._g_max(wk) - ref) <= 2e-15 * ref
    # the vent range is recorded as closed exactly when every vent's area is 0
    vents = cda[ipar[G.VENT_START]:ipar[G.VENT_STOP]]
    shut = wk[G.WKEY, G.KEY_SHUT0:G.KEY_SHUT1 + 1]
    assert (vents > 0.0).any() == venting
    assert list(shut) == ([0.0, 0.0] if venting else [ipar[G.VENT_START], ipar[G.VENT_STOP]])


def test_rates_skipping_the_closed_vents_equal_the_rates_over_every_link(titan4_gas):
    model = titan4_gas
    par, ipar, cells, link_ab, _ = model.packed
    nc = cells.shape[1]
    rng = np.random.default_rng(6)
    wk, lw = _refreshed(model, rng.uniform(0.0, par[G.STROKE], nc))
    assert wk[G.WKEY, G.KEY_SHUT1] > wk[G.WKEY, G.KEY_SHUT0]   # the vents are closed: skipped
    N = 3 * nc
    T = rng.uniform(500.0, 3000.0, N)
    m = rng.uniform(1e-6, 1e-4, N)
    U = m * par[G.CV] * T
    out = {}
    for skip in (True, False):
        if not skip:
            wk[G.WKEY, G.KEY_SHUT0:G.KEY_SHUT1 + 1] = 0.0    # no range known closed: every link
        lw[G.LFLOW:G.LMDOT + 1] = np.nan                       # what a previous call might have left
        dm, dU = wk[G.WDM], wk[G.WDU]
        G._rates(par, link_ab, m, U, wk, lw, dm, dU)
        out[skip] = dm.copy(), dU.copy(), lw[G.LFLOW:G.LMDOT + 1].copy()
    (dm1, dU1, lw1), (dm0, dU0, lw0) = out[True], out[False]
    assert np.array_equal(lw1, lw0)                           # link by link: the same, 0 in the closed range
    # the sums in link order less terms that are exactly 0: the same bits
    assert np.array_equal(dm1, dm0) and np.array_equal(dU1, dU0)


@pytest.mark.parametrize("n", [1, 3, 4, 7, 1800])
def test_max_of_and_the_largest_temperature_with_the_state_check(n):
    # _max_of's four interleaved running maxima against numpy's maximum (every length mod 4, the initial
    # value, NaN entries ignored): equal bit for bit; _max_temperature's T = U / (m cv) against numpy (achieved
    # 1 ulp, 2.3e-16 relative, where the compiler fuses m cv + TINY; tolerance 2 ulp), its maximum the maximum
    # of its T, and its check of m, U >= 0 flagging a negative or NaN entry
    rng = np.random.default_rng(n)
    x = rng.uniform(0.0, 1e4, n)
    assert G._max_of(x, 0.0) == x.max()
    assert G._max_of(x, 2e4) == 2e4
    y = x.copy()
    y[::2] = np.nan
    assert G._max_of(y, -1.0) == (np.nanmax(y) if n > 1 else -1.0)
    cv = 1500.0
    m = rng.uniform(1e-6, 1e-4, n)
    U = m * cv * rng.uniform(300.0, 3000.0, n)
    T = np.empty(n)
    T_max, ok = G._max_temperature(m, U, cv, T)
    ref = U / (m * cv + G.TINY)
    assert ok and T_max == T.max() and np.max(np.abs(T - ref) / ref) <= 4.5e-16
    for bad in (-1e-9, np.nan):
        U2 = U.copy()
        U2[n // 2] = bad
        assert not G._max_temperature(m, U2, cv, T)[1]


@pytest.mark.parametrize("venting", [False, True])
def test_refresh_limiter_coefficients_of_every_link(titan4_gas, venting):
    # lim = limiter / (h gamma (1/V_a + 1/V_b)) of every link (the dm that equalises its two pressures, over
    # limiter h), in numpy from the link ends and the cell table's volumes; _refresh makes the B-C vent holes'
    # and the bellows vents' by cell (their link order, network._pack), the rest through the link ends.
    # The closed vent range is skipped (not made): compared where venting
    par, ipar, cells, link_ab, _ = titan4_gas.packed
    delta = _openings(par, cells.shape[1], 8, venting, 2)
    wk, lw = _refreshed(titan4_gas, delta)
    vinv = np.append(1.0 / _volumes(cells, delta), 0.0)                              # the ambient: no volume term
    ref = par[G.LIMITER] / (2e-6 * par[G.GAMMA] * (vinv[link_ab[0]] + vinv[link_ab[1]]))
    made = slice(None) if venting else slice(0, ipar[G.VENT_START])
    # achieved 4.9e-16 (venting; 1/V_C with V_C0 + dV_C delta fused in the kernel)
    assert np.max(np.abs(lw[G.LLIM][made] - ref[made]) / ref[made]) <= 1e-15
