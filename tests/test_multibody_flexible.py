"""Modal recurrence (exact piecewise-linear / ramp-invariant) vs analytic responses.

References: Chopra, "Dynamics of Structures", sec. 5.2 "Interpolation of excitation" (recurrence exact
for piecewise-linear force) and the closed-form responses of a damped SDOF system to a step force
(sec. 4.3) and to a ramp force (sec. 4.4); Clough & Penzien, "Dynamics of Structures", ch. 2-3 (free damped
vibration, envelope e^{-zeta Omega t}); paper Eq 15 (decoupled modal equations).
"""

import numpy as np
import pytest

from plfsep_mb.physics.multibody.flexible import ModalState, modal_energy, modal_recurrence, modal_step


def step_response(Om, z, t):
    # unit step force from rest (Chopra eq. 4.3.x): Q = (1 - e^{-z Om t}(cos wd t + z/sqrt(1-z^2) sin wd t)) / Om^2
    wd = Om * np.sqrt(1 - z * z)
    e = np.exp(-z * Om * t)
    Q = (1 - e * (np.cos(wd * t) + z / np.sqrt(1 - z * z) * np.sin(wd * t))) / Om**2
    V = e * np.sin(wd * t) / wd
    return Q, V


def ramp_response(Om, z, t):
    # unit ramp force f = t from rest (Chopra sec. 4.4, damped form):
    # Q = (t - 2z/Om)/Om^2 + e^{-z Om t}[(2z/Om^3) cos wd t + ((2z^2 - 1)/(Om^2 wd)) sin wd t]
    wd = Om * np.sqrt(1 - z * z)
    e = np.exp(-z * Om * t)
    c1, c2 = 2 * z / Om**3, (2 * z * z - 1) / (Om**2 * wd)
    Q = (t - 2 * z / Om) / Om**2 + e * (c1 * np.cos(wd * t) + c2 * np.sin(wd * t))
    V = 1 / Om**2 + e * ((-z * Om * c1 + wd * c2) * np.cos(wd * t) - (z * Om * c2 + wd * c1) * np.sin(wd * t))
    return Q, V


# Modes from 2 Hz to 250 Hz with the 2 us push-phase step and a 1 ms free-flight step (Omega dt up to 1.6).
OMEGA = 2 * np.pi * np.array([2.0, 15.0, 60.0, 140.0, 250.0])


@pytest.mark.parametrize("zeta", [0.0, 0.02, 0.3])
@pytest.mark.parametrize("dt", [2e-6, 1e-4, 1e-3])
def test_constant_and_ramp_force_exact(zeta, dt):
    rec = modal_recurrence(OMEGA, zeta, dt)
    n = int(round(0.02 / dt)) if dt < 1e-4 else 400
    Q, V = np.zeros(OMEGA.size), np.zeros(OMEGA.size)
    Qr, Vr = Q.copy(), V.copy()
    one = np.ones(OMEGA.size)
    for i in range(n):
        Q, V = modal_step(rec, Q, V, one, one)
        Qr, Vr = modal_step(rec, Qr, Vr, i * dt * one, (i + 1) * dt * one)
    t = n * dt
    Qa, Va = step_response(OMEGA, zeta, t)
    Qra, Vra = ramp_response(OMEGA, zeta, t)
    # compare on the scale of the response (static deflection 1/Om^2, velocity 1/Om)
    np.testing.assert_allclose(Q * OMEGA**2, Qa * OMEGA**2, atol=1e-9)
    np.testing.assert_allclose(V * OMEGA, Va * OMEGA, atol=1e-9)
    np.testing.assert_allclose(Qr * OMEGA**2, Qra * OMEGA**2, atol=1e-9 * t)
    np.testing.assert_allclose(Vr * OMEGA**2, Vra * OMEGA**2, atol=1e-9)


def test_exact_for_arbitrary_piecewise_linear_force():
    # Superposition of ramps: a force linear between knots t_k is sum_k (slope change)_k * ramp(t - t_k)
    # (Chopra sec. 5.2), so the recurrence with steps on the knots must match it to round-off.
    rng = np.random.default_rng(7)
    Om, z, dt = OMEGA[1:4], 0.05, 1e-4
    rec = modal_recurrence(Om, z, dt)
    knots_f = np.concatenate([[0.0], rng.normal(size=300)])
    slopes = np.diff(knots_f) / dt
    Q, V = np.zeros(Om.size), np.zeros(Om.size)
    for i in range(300):
        Q, V = modal_step(rec, Q, V, knots_f[i] * np.ones(3), knots_f[i + 1] * np.ones(3))
    t = 300 * dt
    dslope = np.diff(np.concatenate([[0.0], slopes]))
    Qa = sum(ds * ramp_response(Om, z, t - k * dt)[0] for k, ds in enumerate(dslope))
    np.testing.assert_allclose(Q * Om**2, Qa * Om**2, atol=1e-9 * np.abs(knots_f).max())


@pytest.mark.parametrize("zeta", [0.0, 0.02])
def test_unconditionally_stable_at_omega_dt_1e3(zeta):
    Om, dt = np.array([1e3 / 1e-3]), 1e-3  # Omega dt = 1e3
    rec = modal_recurrence(Om, zeta, dt)
    A = np.array([[rec.a_qq[0], rec.a_qv[0]], [rec.a_vq[0], rec.a_vv[0]]])
    assert np.abs(np.linalg.eigvals(A)).max() <= np.exp(-zeta * 1e3) + 1e-12  # exact: e^{-zeta Omega dt}
    Q, V = np.zeros(1), np.zeros(1)
    for _ in range(10000):
        Q, V = modal_step(rec, Q, V, np.ones(1))
        assert 0.0 <= Q[0] * Om[0] ** 2 <= 2.0 + 1e-9  # within the undamped step-response bounds
    Qa, Va = step_response(Om, zeta, 10000 * dt)
    assert Q[0] * Om[0] ** 2 == pytest.approx(Qa[0] * Om[0] ** 2, abs=1e-8)


def test_free_damped_decay_envelope():
    # From Q0 = 1, V0 = 0: Q(k Td) = e^{-zeta Omega k Td} at whole damped periods Td = 2 pi / (Omega sqrt(1 - zeta^2)).
    Om, z = np.array([2 * np.pi * 40.0]), 0.02
    Td = 2 * np.pi / (Om[0] * np.sqrt(1 - z * z))
    N = 400
    rec = modal_recurrence(Om, z, Td / N)
    Q, V = np.ones(1), np.zeros(1)
    for k in range(1, 11):
        for _ in range(N):
            Q, V = modal_step(rec, Q, V, np.zeros(1))
        assert Q[0] == pytest.approx(np.exp(-z * Om[0] * k * Td), rel=1e-10)


def test_zero_frequency_is_double_integrator():
    # Omega -> 0: Q'' = f exactly (Q = f t^2 / 2 for a constant force, t^3/6 for a unit ramp).
    rec = modal_recurrence(np.array([0.0, 1e-9]), 0.02, 1e-3)
    Q, V = np.zeros(2), np.zeros(2)
    Qr, Vr = np.zeros(2), np.zeros(2)
    for i in range(100):
        Q, V = modal_step(rec, Q, V, np.full(2, 2.0))
        Qr, Vr = modal_step(rec, Qr, Vr, np.full(2, i * 1e-3), np.full(2, (i + 1) * 1e-3))
    t = 0.1
    np.testing.assert_allclose(Q, t * t, rtol=1e-10)
    np.testing.assert_allclose(V, 2 * t, rtol=1e-10)
    np.testing.assert_allclose(Qr, t**3 / 6, rtol=1e-10)


def test_energy_and_validation():
    st = ModalState.zeros(2)
    assert modal_energy([10.0, 20.0], np.array([1.0, 0.5]), np.array([3.0, 4.0])) == (0.5 * (100 + 100), 12.5)
    assert st.Q.shape == (2,)
    with pytest.raises(ValueError, match="mode 1"):
        modal_recurrence([1.0, -2.0], 0.02, 1e-3)
    with pytest.raises(ValueError):
        modal_recurrence([1.0], np.nan, 1e-3)
    with pytest.raises(ValueError):
        modal_recurrence([1.0], 0.02, 0.0)


def test_spectral_radius_sweep():
    # Exact transition matrix: eigenvalues e^{(-zeta +- i sqrt(1 - zeta^2)) w}, |.| = e^{-zeta w} (under-damped),
    # so no Omega*dt and no zeta can make the recurrence amplify.
    w = np.logspace(-6, 4, 61)
    for z in (0.0, 0.02, 0.5, 0.999, 1.0, 2.0):
        rec = modal_recurrence(w, z, 1.0)
        A = np.stack([np.stack([rec.a_qq, rec.a_qv], -1), np.stack([rec.a_vq, rec.a_vv], -1)], -2)
        rho = np.abs(np.linalg.eigvals(A)).max(axis=1)
        assert np.all(rho <= 1.0 + 1e-12)
        if z < 1.0:
            np.testing.assert_allclose(np.linalg.det(A), np.exp(-2 * z * w), rtol=1e-9, atol=1e-300)


def test_expm_cache_hit_is_bit_identical_and_changed_inputs_miss(tmp_path, monkeypatch):
    # the w <= 1 exponentials come from the on-disk cache on a second call: the same bits as computed,
    # and any changed mode, damping, step or scipy install computes them afresh
    from plfsep_mb.physics.multibody import flexible

    monkeypatch.setenv("PLFSEP_CACHE", str(tmp_path))
    computed = []
    real = flexible._expm_one_thread
    monkeypatch.setattr(flexible, "_expm_one_thread", lambda M: computed.append(M.shape) or real(M))
    om, z, dt = OMEGA, np.array([0.0, 0.02, 0.02, 0.3, 0.02]), 1e-4

    first = modal_recurrence(om, z, dt).coef
    again = modal_recurrence(om, z, dt).coef
    assert len(computed) == 1 and len(list((tmp_path / "expm").glob("*.npy"))) == 1
    assert again.tobytes() == first.tobytes()
    changed = [(om * (1 + 2**-52), z, dt), (om, np.nextafter(z, 1.0), dt), (om, z, np.nextafter(dt, 1.0)),
               (om[:4], z[:4], dt)]
    for i, args in enumerate(changed, start=2):
        modal_recurrence(*args)
        assert len(computed) == i, f"changed input {i - 2} reused the cached exponentials"
    monkeypatch.setattr(flexible, "_scipy_stamp", lambda: "another scipy")
    assert modal_recurrence(om, z, dt).coef.tobytes() == first.tobytes()
    assert len(computed) == len(changed) + 2
    # a file cut short by a killed process is recomputed, never trusted
    monkeypatch.undo()
    monkeypatch.setenv("PLFSEP_CACHE", str(tmp_path))
    for f in (tmp_path / "expm").glob("*.npy"):
        f.write_bytes(f.read_bytes()[:100])
    assert modal_recurrence(om, z, dt).coef.tobytes() == first.tobytes()


def test_warm_modal_step_imports_no_scipy_linalg(tmp_path):
    # a fresh process with the exponentials cached and a kernel loaded: scipy.linalg (0.11-0.16 s of
    # import) is not imported, neither by the recurrence nor by numba's BLAS check
    import subprocess
    import sys

    code = (
        "import sys, numpy as np\n"
        "from plfsep_mb.physics.multibody.flexible import modal_recurrence, modal_step\n"
        "rec = modal_recurrence(np.array([30.0, 900.0]), 0.02, 1e-4)\n"
        "modal_step(rec, np.zeros(2), np.zeros(2), np.ones(2))\n"
        "print(sorted(m for m in sys.modules if m.startswith('scipy.linalg')))\n"
    )
    env = {**__import__("os").environ, "PLFSEP_CACHE": str(tmp_path)}
    runs = [subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
            for _ in range(2)]
    assert runs[0].stdout.strip() != "[]"  # the first computes expm (a test that can fail)
    assert runs[1].stdout.strip() == "['scipy.linalg.cython_blas']", runs[1].stdout + runs[1].stderr
