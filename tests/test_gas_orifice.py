"""Orifice mass flow (paper Eqs 16-18, DESIGN 2.3) against textbook compressible-flow results."""
import warnings

import numpy as np
import pytest

from plfsep_mb.physics.gas.orifice import critical_pressure_ratio, flow_function, mass_flow


def textbook_choked(A, p0, T0, gamma, R, cd=1.0):
    # Anderson, Modern Compressible Flow (3rd ed.), Eq 5.38 (choked mass flow through a throat):
    # mdot = A p0 / sqrt(T0) * sqrt(gamma/R * (2/(gamma+1))^((gamma+1)/(gamma-1)))
    return cd * A * p0 / np.sqrt(T0) * np.sqrt(gamma / R * (2.0 / (gamma + 1.0)) ** ((gamma + 1.0) / (gamma - 1.0)))


def textbook_unchoked(A, p0, T0, pr, gamma, R, cd=1.0):
    # Shapiro, Dynamics and Thermodynamics of Compressible Fluid Flow, vol. 1, Eq 4.17 (isentropic
    # nozzle, subsonic exit at pressure ratio pr = p/p0), written out independently of the kernel.
    return cd * A * p0 * np.sqrt(2.0 * gamma / ((gamma - 1.0) * R * T0)
                                 * (pr ** (2.0 / gamma) - pr ** ((gamma + 1.0) / gamma)))


def test_critical_ratio_air():
    # Anderson, MCF, Table A.1 at M = 1: p*/p0 = 0.5283 for gamma = 1.4.
    assert critical_pressure_ratio(1.4) == pytest.approx(0.5283, abs=5e-5)
    # gamma = 1.25: (2/2.25)^5 = 0.5549 (same formula evaluated by hand).
    assert critical_pressure_ratio(1.25) == pytest.approx((2 / 2.25) ** 5, rel=1e-12)


@pytest.mark.parametrize("gamma,R,T0,p0,pd", [(1.4, 287.0, 288.15, 1e5, 0.0),
                                              (1.4, 287.0, 500.0, 3e6, 0.3e6),
                                              (1.18, 235.0, 1200.0, 6.8e7, 1.1e3)])
def test_choked_branch_equals_textbook(gamma, R, T0, p0, pd):
    # Anderson MCF Eq 5.38; pd/p0 below the critical ratio in every case.
    A, cd = 7.1e-6, 0.8
    got = mass_flow(A, p0, T0, pd, gamma, R, cd)
    assert got == pytest.approx(textbook_choked(A, p0, T0, gamma, R, cd), rel=1e-12)


def test_choked_air_constant_0_0404():
    # Anderson MCF Sec 5.4: for air (gamma 1.4, R 287), mdot = 0.0404 A p0 / sqrt(T0) (SI).
    k = mass_flow(1.0, 1e5, 400.0, 0.0, 1.4, 287.0) * np.sqrt(400.0) / 1e5
    assert k == pytest.approx(0.0404, abs=5e-5)


@pytest.mark.parametrize("gamma", [1.18, 1.25, 1.4, 1.67])
def test_branches_meet_at_critical_ratio(gamma):
    # Shapiro vol. 1 Sec 4.5: the subsonic-nozzle formula at pr* equals the choked flow.
    R, T0, p0, A = 287.0, 900.0, 2e6, 1e-5
    prc = float(critical_pressure_ratio(gamma))
    assert textbook_unchoked(A, p0, T0, prc, gamma, R) == pytest.approx(textbook_choked(A, p0, T0, gamma, R), rel=1e-12)
    # and the kernel is continuous across it (both sides of pr* within 1e-8)
    eps = 1e-9
    lo = mass_flow(A, p0, T0, p0 * prc * (1 - eps), gamma, R)
    hi = mass_flow(A, p0, T0, p0 * prc * (1 + eps), gamma, R)
    assert hi == pytest.approx(lo, rel=1e-8)


@pytest.mark.parametrize("gamma", [1.18, 1.4])
def test_flow_largest_at_critical_ratio(gamma):
    # Shapiro vol. 1 Sec 4.5: the isentropic nozzle formula peaks at pr*; the physical flow stays there
    # for any lower back pressure (choking).
    R, T0, p0, A = 287.0, 600.0, 1e6, 1e-5
    pr = np.linspace(1e-6, 1.0, 200001)
    f = textbook_unchoked(A, p0, T0, pr, gamma, R)
    assert pr[np.argmax(f)] == pytest.approx(float(critical_pressure_ratio(gamma)), abs=2e-5)
    flow = mass_flow(A, p0, T0, pr * p0, gamma, R)
    assert flow.max() == pytest.approx(textbook_choked(A, p0, T0, gamma, R), rel=1e-12)
    assert np.all(np.diff(flow) <= 1e-15)  # never more flow with a higher back pressure
    assert np.all(flow >= f * (1 - 1e-10))
    unchoked = pr >= critical_pressure_ratio(gamma)
    np.testing.assert_allclose(flow[unchoked], f[unchoked], rtol=1e-9, atol=1e-14 * f.max())


def test_incompressible_limit():
    # Bernoulli (White, Fluid Mechanics, Eq 6.104 with Cd): for dp << p, mdot -> Cd A sqrt(2 rho dp).
    gamma, R, T, p, A, cd = 1.4, 287.0, 300.0, 1e6, 1e-5, 0.8
    dp = 1e-4 * p
    rho = p / (R * T)
    assert mass_flow(A, p, T, p - dp, gamma, R, cd) == pytest.approx(cd * A * np.sqrt(2 * rho * dp), rel=2e-4)


def test_zero_sign_and_reverse_flow():
    gamma, R = 1.25, 289.0
    assert mass_flow(1e-5, 3e5, 700.0, 3e5, gamma, R) == 0.0  # equal pressures: exactly zero
    fwd = mass_flow(1e-5, 3e5, 700.0, 1e5, gamma, R, T_down=300.0)
    rev = mass_flow(1e-5, 1e5, 300.0, 3e5, gamma, R, T_down=700.0)
    assert fwd > 0 and rev == -fwd  # reverse flow takes the far side's pressure and temperature


def test_vacuum_and_empty_no_nan_no_warning():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with np.errstate(all="raise"):
            out = mass_flow(np.array([1e-5, 1e-5, 1e-5, 0.0]), np.array([1e5, 0.0, 0.0, 1e5]),
                            np.array([300.0, 0.0, 300.0, 300.0]), np.array([0.0, 0.0, 1e5, 0.0]), 1.4, 287.0,
                            T_down=np.array([300.0, 0.0, 300.0, 300.0]))
    assert np.all(np.isfinite(out))
    assert out[0] == pytest.approx(textbook_choked(1e-5, 1e5, 300.0, 1.4, 287.0), rel=1e-12)  # into vacuum
    assert out[1] == 0.0 and out[3] == 0.0        # both sides empty; zero area
    assert out[2] < 0.0                           # vacuum on the up side: flow reverses


def test_broadcasting():
    out = mass_flow(1e-5, np.full((3, 4), 2e5), 500.0, np.linspace(0, 2e5, 4), 1.3, 287.0)
    assert out.shape == (3, 4)
    assert flow_function(np.array([0.0, 1.0]), 1.4)[1] == 0.0
