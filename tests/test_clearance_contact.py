"""Contact from t = 0, the three-valued verdict, and the speed bound between integrator states
(plfsep_mb.clearance, issue 15)."""

import math
from types import SimpleNamespace

import numpy as np
import pinocchio as pin
import pytest

from plfsep_mb.clearance import ClearanceModel, State, booster_body, certify, facet_sagitta, revolution_sd
from plfsep_mb.clearance.run_check import ClearanceCheck
from plfsep_mb.inputs.case import load_case
from plfsep_mb.physics.geometry import SECTOR_SPANS, envelope_from_case, profile_from_case, sector_axes, sector_mesh
from plfsep_mb.physics.multibody.model import VehicleMotion

pytest.importorskip("coal")


@pytest.fixture(scope="module")
def case():
    return load_case("titan4-flight")


def _seated_s1(case, n_theta=48):
    """S1 seated on the booster top (base ring on the booster's top edge). Returns (model, cg, sagitta)."""
    env = envelope_from_case(case)
    v, f = sector_mesh(profile_from_case(case), SECTOR_SPANS["S1"], n_theta, 30)
    cg = v.mean(0)
    model = ClearanceModel(("S1",), [v - cg], [f], [booster_body(env.booster_radius, env.booster_length)],
                           case.vehicle.required_clearance)
    return model, cg, facet_sagitta(v, f)


def _dip_then_lift(cg, T=0.02, lift=1.0):
    """The sector dips along δ = (-15 mm e_r, -10 mm e_z) and back, f(t) = sin(π t / T) on [0, T], then
    lifts off at `lift` m/s: its base ring's mid point cuts 10 mm deep into the booster's top edge
    after 18 mm of travel (the vertical depth 10 f(t) mm is the smaller of the two)."""
    er, _, ez = sector_axes("S1")
    delta = -0.015 * er - 0.010 * np.array([0.0, 0.0, 1.0])

    def state(t):
        f = math.sin(math.pi * t / T) if t < T else 0.0
        up = lift * max(t - T, 0.0)
        return State(np.eye(3)[None], (cg + f * delta + [0.0, 0.0, up])[None], np.zeros(3))

    return state, float(np.linalg.norm(delta)) * math.pi / T + lift


def test_base_corner_cutting_into_the_booster_top_edge_is_a_recontact(case):
    # Must show (issue 15): attached at t0 (d = 0), the base cuts 10 mm into the booster within its
    # first 30 mm of motion. The old rule (arm at 2 × required) never looked: 'clear'. Now a
    # penetration deeper than the facet sagitta (0.60 mm for 2.5° facets at ρ = 2.54 m) is a
    # recontact, first at sin(π t / T) = sagitta / 10 mm.
    model, cg, sag = _seated_s1(case)
    assert sag == pytest.approx(2.54 * (1 - math.cos(math.radians(1.25))), rel=1e-6)
    T = 0.02
    state, vmax = _dip_then_lift(cg, T)
    res = certify(model, state, 0.0, 0.2, vmax, dt=0.01)
    assert res.allowance[0] == pytest.approx(sag)
    assert res.verdict == "recontact" and res.pair_confirmed[0]
    t_first = T / math.pi * math.asin(sag / 0.010)
    # t_tol = 10 µs; the depth is exact to model.tol at the samples
    assert res.pair_recontact_time[0] == pytest.approx(t_first, abs=2e-5)
    assert res.summary()["verdict"] == "recontact" and res.summary()["recontact"] is True
    assert res.min_m == pytest.approx(-0.010, abs=1e-4)      # deepest sample: ~10 mm


def test_sliding_off_within_the_facet_allowance_is_clear(case):
    # The same motion with a 0.3 mm dip (half the sagitta): attached, never past the allowance, then
    # opened past the required clearance and never back below it: no recontact, min from the opening on.
    model, cg, sag = _seated_s1(case)
    er, _, _ = sector_axes("S1")
    T = 0.02

    def state(t):
        f = math.sin(math.pi * t / T) if t < T else 0.0
        return State(np.eye(3)[None], (cg + f * (-0.0003 * np.array([0, 0, 1.0]) - 0.0003 * er)
                                       + [0, 0, max(t - T, 0.0)])[None], np.zeros(3))

    res = certify(model, state, 0.0, 0.2, 0.0004 * math.pi / T + 1.0, dt=0.01)
    # still within reach of the booster at t_end (nothing retires it): only that keeps it from 'clear'
    assert not res.pair_recontact[0] and res.undetermined_reason.startswith("pairs still within reach")
    assert res.opened_time[0] == pytest.approx(T + case.vehicle.required_clearance, abs=0.011)
    assert res.pair_state(0.001) == ["attached"] and res.pair_state(0.15) == ["open"]


def test_exhausting_the_refinement_budget_is_undetermined(case):
    # a 4-ms dip between the base samples (0 and 10 ms): no sample sees it. With the budget the
    # bisection finds the contact; with a budget of 3 evaluations it cannot exclude it: undetermined.
    model, cg, _ = _seated_s1(case)
    state, vmax = _dip_then_lift(cg, T=0.004)
    full = certify(model, state, 0.0, 0.2, vmax, dt=0.01)
    assert full.verdict == "recontact" and full.pair_confirmed[0]
    res = certify(model, state, 0.0, 0.2, vmax, dt=0.01, refine_budget=3)
    assert res.verdict == "undetermined" and res.pair_undetermined[0]
    assert "budget" in res.undetermined_reason and res.summary()["recontact"] is None
    assert res.summary()["verdict_reason"] == res.undetermined_reason


def test_pairs_within_reach_at_the_end_are_undetermined(case):
    # lifted off at 1 m/s but the check ends at 0.1 s: no retirement is possible (no sector_v), the
    # certificate covers [0, 0.1 s] only
    model, cg, _ = _seated_s1(case)
    res = certify(model, lambda t: State(np.eye(3)[None], (cg + [0, 0, t])[None], np.zeros(3)), 0.0, 0.1, 1.0,
                  dt=0.01)
    assert res.verdict == "undetermined" and "within reach" in res.undetermined_reason


# ---------------------------------------------------------------------------------------------
# The speed bound between integrator states (run_check module docstring), against dense samples


def _check_from_states(t, P, quat, Q, X, modes, V=None, n_push=None, omega=None, zeta=None, accel=0.0):
    """A ClearanceCheck fed with integrator states directly (no coupled model needed): every sector has
    the points X (K, 3) with mode shapes (K, 3, m)."""
    c = object.__new__(ClearanceCheck)
    m = Q.shape[-1]
    c.cm = SimpleNamespace(elastic=m > 0, vehicle=VehicleMotion(acceleration=accel), gravity=np.zeros(3))
    c.omega = np.ones((3, m)) if omega is None else omega
    c.zeta = np.zeros((3, m)) if zeta is None else zeta
    c.r_max = np.full(3, float(np.linalg.norm(X, axis=1).max()))
    c.set_speed_weights([X] * 3, [modes] * 3)
    c.t = list(t)
    c.q = [np.concatenate([np.concatenate([P[n, k], quat[n, k]]) for k in range(3)]) for n in range(len(t))]
    c.Q = list(Q)
    c.n_push = len(t) if n_push is None else n_push
    c.ff_twist, c._ff_v, c.ff_V = [], {}, []
    if V is not None:
        c.ff_twist = [np.zeros(18)] * (len(t) - c.n_push + 1)
        c.ff_V = list(V[c.n_push - 1:])
    c._arrays()
    return c


def _points(c, X, modes, t):
    """World positions relative to the vehicle of body points X (K, 3) with mode shapes (K, 3, m)."""
    st = c.state_at(t)
    out = []
    for k in range(3):
        u = modes @ st.modal_amplitudes[k] if modes.shape[-1] else 0.0
        out.append((X + u) @ st.sector_R[k].T + st.sector_p[k] - st.vehicle_p)
    return np.stack(out)


@pytest.mark.parametrize("phase", ["push", "free flight"])
def test_step_speed_bound_holds_on_dense_samples_of_the_motion(phase):
    # Random integrator states (seeded), a sector spinning fast (up to 60 rad/s about a tumbling axis),
    # modes with random shapes: the bound of every step is at least the largest finite-difference
    # speed of every point over 200 sub-samples of the step (module docstring: it is a sup, not an
    # estimate). Achieved: ratio bound / dense max in [1.09, 1.62] (tolerance: at most 10), never below 1 - 1e-6.
    rng = np.random.default_rng(7)
    n, m = 12, 3
    h = 2e-6 if phase == "push" else 1e-3
    t = np.arange(n) * h
    w = rng.normal(size=(3, 3)) * 60.0 * (h / 1e-3 if phase == "free flight" else 1.0)
    rates = np.array([[60.0], [5.0], [0.5]]) if phase == "free flight" else np.full((3, 1), 200.0)
    quat = np.empty((n, 3, 4))
    for k in range(3):
        R = np.eye(3)
        for i in range(n):
            # the axis tumbles from step to step: ω changes, as in torque-free motion
            R = R @ pin.exp3(w[k] * h + rng.normal(size=3) * 0.02 * np.linalg.norm(w[k]) * h)
            quat[i, k] = pin.Quaternion(R).coeffs()
    P = np.cumsum(rng.normal(size=(n, 3, 3)) * 5.0 * h, axis=0)
    X = rng.normal(size=(40, 3)) * 3.0
    modes = rng.normal(size=(40, 3, m)) * 0.01
    Omega = np.tile([[30.0, 200.0, 900.0]], (3, 1))
    Q = rng.normal(size=(n, 3, m)) * 0.5 * (rates[None] / rates.max())
    V = rng.normal(size=(n, 3, m)) * 20.0
    if phase == "push":
        c = _check_from_states(t, P, quat, Q, X, modes, accel=14.7)
    else:
        c = _check_from_states(t, P, quat, Q, X, modes, V=V, n_push=1, omega=Omega, zeta=np.full((3, m), 0.02),
                               accel=14.7)
        # the free flight's modes follow free vibration from each state: make the states consistent
        for i in range(1, n):
            c.QQ[i] = c._free_modes(c.QQ[i - 1], c.ff_V[i - 1], h)
    bound = c.step_speeds()
    for i in range(n - 1):
        ts = np.linspace(t[i], t[i + 1], 201)
        x = np.stack([_points(c, X, modes, s) for s in ts])        # (201, 3, 40, 3)
        speed = np.linalg.norm(np.diff(x, axis=0), axis=-1).max(axis=(0, 2)) / (ts[1] - ts[0])
        assert np.all(speed <= bound[i] * (1 + 1e-6)), (i, speed, bound[i])
        assert np.all(bound[i] <= 10 * speed + 1e-9)     # and not absurdly loose


def test_banded_elastic_speed_bound_lies_between_the_exact_sup_and_cauchy_schwarz(case):
    # A 24 x 30 sector mesh with 80 smooth modes of decreasing size (synthetic, seeded), 40 random
    # modal velocity vectors with the 1/k spectrum of a response: the banded bound of u̇_max is at
    # least the exact max over the vertices of |Σ_k φ_k(v) Q̇_k| (it is a bound: never below) and at
    # most the single Cauchy–Schwarz bound C |Q̇| it replaces, and tighter than it in the median.
    # Achieved: bound / exact sup 1.10–2.04 (tolerance 3); bound / Cauchy–Schwarz median 0.65
    # (tolerance 0.8), 0.42–0.99. (titan4-flight, 310 modes, at 10 ms: exact sup 5.3 m/s, banded 17.5, C|Q̇| 70.)
    from plfsep_mb.clearance.run_check import elastic_speed_bounds, speed_weights

    v, _ = sector_mesh(profile_from_case(case), SECTOR_SPANS["S1"], 24, 30)
    z = (v[:, 2] - v[:, 2].min()) / np.ptp(v[:, 2])
    rng = np.random.default_rng(3)
    m = 80
    # modes localised along the meridian, as a shell's higher modes are (each within a window of z)
    centre = rng.uniform(0.0, 1.0, m)
    basis = np.stack([np.sin((k + 1) * np.pi * z) * np.exp(-((z - centre[k]) / 0.15) ** 2) for k in range(m)], 1)
    modes = basis[:, None, :] * rng.standard_normal((1, 3, m)) / (1.0 + np.arange(m))
    norms2 = np.einsum("vim,vim->vm", modes, modes)
    W, F = speed_weights(v, norms2)
    C = math.sqrt(float(norms2.sum(1).max()))
    n = 40
    Qdot = rng.standard_normal((n, m)) / (1.0 + np.arange(m)) * 10.0
    QQ = np.zeros((n + 1, 3, m))
    QQ[1:, :, :] = np.cumsum(Qdot, axis=0)[:, None, :] * 1e-6          # steps of 1 µs: Q̇ = Qdot
    _, udot = elastic_speed_bounds(QQ, np.full(n, 1e-6), np.stack([W] * 3), np.stack([F] * 3),
                                   np.tile(np.sqrt(norms2.max(0)), (3, 1)), np.full(3, C), np.zeros(3))
    exact = np.array([np.linalg.norm((modes @ q), axis=1).max() for q in Qdot])
    cs = C * np.linalg.norm(Qdot, axis=1)
    ratio, vs_cs = udot[:, 0] / exact, udot[:, 0] / cs
    assert ratio.min() >= 1.0 - 1e-9 and ratio.max() <= 3.0, (ratio.min(), ratio.max())
    assert vs_cs.max() <= 1.0 + 1e-12 and np.median(vs_cs) <= 0.8, (np.median(vs_cs), vs_cs.max())


def test_push_bounds_made_ahead_are_the_bounds_made_at_the_end():
    # push_mode_bounds (made on a second thread during the free flight) then elastic_speed_bounds with
    # them give the bounds of one elastic_speed_bounds call, bit for bit: 700 push steps (two whole
    # blocks of 256 ahead, the rest and the push/free-flight boundary at the end) and 300 free-flight
    # steps, 30 modes (synthetic, seeded)
    from plfsep_mb.clearance.run_check import SPEED_BLOCK, elastic_speed_bounds, push_mode_bounds

    rng = np.random.default_rng(11)
    n_push, n_free, m = 701, 300, 30
    N = n_push + n_free
    QQ = np.cumsum(rng.normal(size=(N, 3, m)), axis=0) * 1e-4
    h = np.where(np.arange(N - 1) < n_push - 1, 2e-6, 1e-3) * (1.0 + 0.01 * rng.random(N - 1))
    W, F = rng.random((3, 8, m)), rng.random((3, 8))
    phi_max, C, D = rng.random((3, m)), rng.random(3) + 1.0, rng.random(3) + 1.0
    ffV, omega = rng.normal(size=(n_free, 3, m)), rng.random((3, m)) * 1e3 + 10.0
    ahead = push_mode_bounds(QQ[:n_push], h[:n_push - 1], phi_max, C)
    assert len(ahead[2]) == 2 * SPEED_BLOCK
    u0, d0 = elastic_speed_bounds(QQ, h, W, F, phi_max, C, D, n_push - 1, ffV, omega)
    u1, d1 = elastic_speed_bounds(QQ, h, W, F, phi_max, C, D, n_push - 1, ffV, omega, ahead=ahead)
    assert np.array_equal(u0, u1) and np.array_equal(d0, d1)
    assert np.all(d0 > 0) and np.all(u0 > 0)
    with pytest.raises(ValueError, match="do not fit"):
        elastic_speed_bounds(QQ, h, W, F, phi_max, C, D, 300, ffV, omega, ahead=ahead)   # ahead past ff0


def test_spinning_plate_passing_the_booster_corner_stays_above_the_tent_bound(case):
    # A 1-m plate spins at 80 rad/s (vertical, its tip 5 cm above the edge, as it crosses the edge radius) (free-flight
    # steps of 1 ms): its true clearance, densely sampled, is never below the certified tent
    # max(d_a - V (t - a), d_b - V (b - t)) built from the step bound V.
    env = envelope_from_case(case)
    body = booster_body(env.booster_radius, env.booster_length)
    n, h = 40, 1e-3
    t = np.arange(n) * h
    spin = 80.0
    P = np.zeros((n, 3, 3))
    P[:, :, 0] = env.booster_radius - 0.3 + 0.6 * t[:, None] / t[-1]     # crosses the edge radially
    P[:, :, 2] = 0.55
    quat = np.array([[pin.Quaternion(pin.exp3(np.array([0.0, 1.0, 0.0]) * spin * ti)).coeffs()] * 3 for ti in t])
    Q = np.zeros((n, 3, 0))
    plate = np.array([[x, 0.0, 0.0] for x in np.linspace(-0.5, 0.5, 21)])
    c = _check_from_states(t, P, quat, Q, plate, np.zeros((len(plate), 3, 0)), V=np.zeros((n, 3, 0)), n_push=1)
    bound = c.step_speeds()[:, 0]

    def d(s):
        return revolution_sd(body, _points(c, plate, np.zeros((len(plate), 3, 0)), s)[0])[0].min()

    worst = math.inf
    for i in range(n - 1):
        da, db = d(t[i]), d(t[i + 1])
        for s in np.linspace(t[i], t[i + 1], 41):
            tent = max(da - bound[i] * (s - t[i]), db - bound[i] * (t[i + 1] - s))
            worst = min(worst, d(s) - tent)
    assert worst >= -1e-12
    assert min(d(s) for s in t) < 0.1       # it does pass close to the corner


def test_monte_carlo_counts_undetermined_runs_separately_and_as_recontact_in_the_upper_bound():
    import pyarrow as pa

    from plfsep_mb.studies.montecarlo import compute_stats, wilson_interval

    verdicts = ["clear"] * 16 + ["recontact"] * 2 + ["undetermined"] * 2
    table = pa.table({"status": ["ok"] * 20, "recontact": [v == "recontact" if v != "undetermined" else None
                                                           for v in verdicts],
                      "clearance_verdict": verdicts, "index": list(range(20)), "error": [None] * 20,
                      **{c: [0.1] * 20 for c in ("cg_velocity_m_s", "pitch_rate_deg_s", "min_clearance_m")}})
    disp = SimpleNamespace(columns={})
    p = compute_stats(table, disp, {})["p_recontact"]
    assert (p["k"], p["undetermined"], p["clear"], p["n"]) == (2, 2, 16, 20)
    assert p["p"] == 0.1 and p["p_upper"] == 0.2
    assert p["wilson95"] == [wilson_interval(2, 20)[0], wilson_interval(4, 20)[1]]
