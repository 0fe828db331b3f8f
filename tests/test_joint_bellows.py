"""Bellows thrust per cell: F = (p_C - p_amb) w l within stroke, 0 once vented (DESIGN 2.5; paper Fig. 2
piston/cylinder model)."""

import numpy as np
import pytest

from plfsep_mb.physics.joint.bellows import bellows_displaced_volume, bellows_force, bellows_power, bellows_vented


def test_force_value():
    # Hand calculation: (20 bar - 1.1 kPa) * 30 mm * 85 mm = 1998.9e3 Pa * 2.55e-3 m^2 = 5097.195 N
    f = bellows_force(np.array([20e5]), 1.1e3, 0.030, np.array([0.085]), np.array([False]))
    assert f[0] == pytest.approx(5097.195, rel=1e-12)


def test_vectorized_over_joints_and_cells():
    rng = np.random.default_rng(0)
    p = rng.uniform(1e3, 50e5, (3, 200))
    ell = np.full((3, 200), 17.0 / 200)
    vented = np.zeros((3, 200), dtype=bool)
    f = bellows_force(p, 1.1e3, 0.03, ell, vented)
    assert f.shape == (3, 200)
    np.testing.assert_allclose(f, (p - 1.1e3) * 0.03 * ell, rtol=1e-14)
    # below ambient the piston pulls (negative force), not clipped
    assert bellows_force(np.array([500.0]), 1.1e3, 0.03, np.array([0.1]), np.array([False]))[0] < 0


def test_vent_latch_and_zero_force():
    stroke = 0.030
    v = bellows_vented(np.array([0.01, 0.031, 0.029]), stroke)
    assert list(v) == [False, True, False]
    # the gap closing again does not re-seal the bellows
    v = bellows_vented(np.array([0.01, 0.020, 0.029]), stroke, v)
    assert list(v) == [False, True, False]
    f = bellows_force(np.full(3, 10e5), 1.1e3, 0.03, np.full(3, 0.1), v)
    assert f[1] == 0.0 and f[0] > 0.0 and f[2] > 0.0


def test_virtual_work_consistency():
    # F = (p - p_amb) dV/d(delta): the force is the gauge pressure times the piston area of the swept volume.
    w, ell, p, pa = 0.03, np.array([0.09]), np.array([7e5]), 1.1e3
    dd = 1e-6
    dV = bellows_displaced_volume(w, ell, np.array([0.01 + dd])) - bellows_displaced_volume(w, ell, np.array([0.01]))
    f = bellows_force(p, pa, w, ell, np.array([False]))
    assert f[0] == pytest.approx((p[0] - pa) * dV[0] / dd, rel=1e-9)
    assert bellows_power(f, np.array([2.0]))[0] == pytest.approx(2.0 * f[0])


def test_nonfinite_pressure_raises():
    with pytest.raises(FloatingPointError):
        bellows_force(np.array([1e5, np.inf]), 1e3, 0.03, np.full(2, 0.1), np.zeros(2, bool))
