"""Coupled gas / flexible-structure push phase (DESIGN 2.5): conservation, symmetry, rigid limit,
time-step and cell convergence."""

import math

import numpy as np
import pytest

from plfsep_mb.inputs.case import load_case
from plfsep_mb.physics.geometry import sector_axes
from plfsep_mb.physics.multibody.model import sector_world_velocities
from plfsep_mb.run.runner import run_case
from plfsep_mb.run.simulate import build_coupled, energies, run_push
from plfsep_mb.physics.structure.build import modal_model_from_case


@pytest.fixture(scope="module")
def modal():
    return modal_model_from_case(load_case("titan4-flight"))


def push(overrides=(), elastic=True, modal=None, cells=None):
    case = load_case("titan4-flight", list(overrides))
    cm = build_coupled(case, elastic=elastic, modal=modal, cells=cells)
    st, data, info = run_push(cm)
    return cm, st, data, info


def test_internal_joint_forces_conserve_linear_momentum(modal):
    # Newton's third law: with gravity off the joint forces are internal, so Σ m v_cg stays zero.
    # A 1 ms late detonator on J2 makes the motion asymmetric so that symmetry cannot hide an error.
    cm, st, _, _ = push(["environment.gravity=0 m/s^2", "detonators.2.delay=1 ms", "detonators.3.delay=1 ms",
                         "solver.push_t_max=4 ms"], modal=modal)
    v_w, _ = sector_world_velocities(st.q, st.v)
    P = cm.masses[:, None] * v_w
    scale = np.abs(P).sum()
    assert scale > 1e3  # the sectors really move (kg m/s)
    # achieved 4.4e-16 of the scale (round-off): ~10x that
    assert np.abs(P.sum(axis=0)).max() < 4e-15 * scale
    speeds = np.linalg.norm(v_w, axis=1)
    assert speeds.max() - speeds.min() > 1e-3 * speeds.max()


def test_energy_closure_without_rivets_and_heat_loss(modal):
    # First law of the closed gas + structure system: energy deposited by the charge = gas internal
    # + vented enthalpy + ambient work + kinetic + modal strain/kinetic + damping (DESIGN 2.5).
    cm, st, data, _ = push(["joint.rivets.enabled=false", "gas.heat_transfer_multiplier=0"], modal=modal)
    e = energies(cm, data, st)
    assert e["kinetic"] > 0.05 * e["gas_initial"]
    # achieved 1.60e-5 of the gas energy with the bellows folds (1.38e-5 without; the bound was 0.5 %)
    assert abs(e["closure_error"]) < 1e-4 * e["gas_initial"]
    # every cell unfolds its bellows to the engage limit: the hinge-line work of Jones / Wierzbicki and
    # Abramowicz (physics.joint.bellows_fold) over the three joints; achieved -9.5e-4 (less the elastic range's
    # half share, -1.2e-3, plus the step past the limit)
    b = cm.fold_par
    assert b[2] > 0
    hinge = 3 * cm.n_cells * b[2] * (math.asin((b[0] + cm.engage_limit) / b[1]) - math.asin(b[0] / b[1]))
    assert e["fold_work"] == pytest.approx(hinge, rel=3e-3)
    # the rails receive the gas p dV work less the ambient share (same opening history on both sides);
    # achieved 4.4e-4 relative (the opening seen by the gas lags the rails by one step)
    assert e["bellows_work"] + e["ambient_work"] == pytest.approx(e["gas_work"], rel=3e-3)


def test_nominal_case_is_symmetric(modal):
    cm, st, _, _ = push(["solver.push_t_max=4 ms"], modal=modal)
    v_w, _ = sector_world_velocities(st.q, st.v)
    speeds = np.linalg.norm(v_w, axis=1)
    # achieved 1.3e-13 and 4.5e-12 deg on the default case (24x60, rigid nose cap, calibrated values; the
    # same with freshly compiled and with cached kernels; 1.6e-10 and 5.3e-9 deg on 24x90 with the free
    # nose edge): round-off of a symmetric set-up, which the heat-transfer correlation amplifies (its h
    # follows the vent flows, whose slope in the pressure ratio is infinite at equal pressures); ~11x those
    assert speeds.max() / speeds.min() - 1 < 1.5e-12
    for k, name in enumerate(("S1", "S2", "S3")):
        e_r = sector_axes(name)[0]
        horizontal = v_w[k, :2]
        angle = math.degrees(math.atan2(e_r[0] * horizontal[1] - e_r[1] * horizontal[0], e_r[:2] @ horizontal))
        assert abs(angle) < 5e-11


@pytest.fixture(scope="module")
def rigid_push():
    return push(elastic=False)


def test_rigid_limit_velocity_is_impulse_over_mass(rigid_push):
    # Impulse-momentum theorem for a rigid body: m Δv = ∫ F dt + m g t (elastic modes off).
    cm, st, _, _ = rigid_push
    v_w, _ = sector_world_velocities(st.q, st.v)
    expected = st.impulse / cm.masses[:, None] + cm.gravity[None, :] * st.t
    # achieved 7.0e-15 relative (round-off): ~10x that
    assert np.all(np.linalg.norm(v_w - expected, axis=1) < 7e-14 * np.linalg.norm(expected, axis=1))


@pytest.mark.slow
def test_time_step_convergence(modal):
    def mean_rates(dt):
        case = load_case("titan4-flight", [f"solver.dt={dt} us", f"solver.output_interval={dt} us"])
        r = run_case(case, None, free_flight=False)
        return r.summary["mean"]["cg_velocity_m_s"], r.summary["mean"]["pitch_rate_deg_s"]

    v1, p1 = mean_rates(2.0)
    v2, p2 = mean_rates(1.0)
    # achieved 3.3e-4 (velocity) and 4.1e-4 (pitch rate) between 2 us and 1 us: ~10x those
    assert abs(v2 / v1 - 1) < 3e-3
    assert abs(p2 / p1 - 1) < 4e-3


@pytest.mark.slow
def test_gas_cell_convergence(modal):
    def velocity(cells):
        cm, st, _, _ = push(modal=modal, cells=cells)
        v_w, _ = sector_world_velocities(st.q, st.v)
        return np.linalg.norm(v_w, axis=1).mean()

    v100, v200, v400 = velocity(100), velocity(200), velocity(400)
    # achieved 4.5e-3 (100 -> 200 cells) and 6.4e-3 (200 -> 400): the bound is within 2.2x of them
    assert abs(v200 / v100 - 1) < 1e-2
    assert abs(v400 / v200 - 1) < 1e-2


def test_rigid_limit_angular_momentum_is_angular_impulse(rigid_push):
    # Euler's second law about the c.g.: d(I ω)/dt = M. Over the short push phase the rotation is
    # small (< 0.1 deg), so I(t) ≈ I(0) and I ω ≈ ∫ M dt; this checks the moment arms and the
    # local-frame wrench handed to pin.aba (a wrong frame or lever would break it).
    cm, st, _, _ = rigid_push
    _, w_w = sector_world_velocities(st.q, st.v)
    L = np.einsum("kij,kj->ki", cm.inertia_world, w_w)
    pitch_axis = np.array([sector_axes(n)[1] for n in ("S1", "S2", "S3")])
    assert np.all(np.abs(np.einsum("ki,ki->k", st.angular_impulse, pitch_axis)) > 100.0)  # N m s
    # achieved 6.3e-15 relative (round-off): ~10x that
    assert np.all(np.linalg.norm(L - st.angular_impulse, axis=1) < 6e-14 * np.linalg.norm(st.angular_impulse, axis=1))


def test_locking_unreleased_sectors_conserves_momentum():
    # A joint that did not release locks its two sectors into one rigid body (perfectly inelastic):
    # linear momentum and angular momentum about the group c.g. are conserved, kinetic energy is lost.
    from plfsep_mb.run.simulate import _apply_group, lock_group
    from plfsep_mb.physics.multibody.model import initial_configuration

    cm = build_coupled(load_case("titan4-flight"), elastic=False)
    q = initial_configuration(cm.pin_model, cm.cg0)
    rng = np.random.default_rng(3)
    v = rng.normal(size=18) * np.tile([5, 5, 5, 0.3, 0.3, 0.3], 3)
    members = [0, 1]

    def momenta(q, v):
        v_w, w_w = sector_world_velocities(q, v)
        m = cm.masses[members]
        c = (m[:, None] * cm.cg0[members]).sum(0) / m.sum()
        P = (m[:, None] * v_w[members]).sum(0)
        L = sum(cm.inertia_world[k] @ w_w[k] + np.cross(cm.cg0[k] - c, cm.masses[k] * v_w[k]) for k in members)
        return P, L

    P0, L0 = momenta(q, v)
    group, loss = lock_group(cm, members, q, v)
    v1 = v.copy()
    _apply_group(group, q, v1)
    P1, L1 = momenta(q, v1)
    assert np.allclose(P1, P0, rtol=1e-12, atol=1e-9) and np.allclose(L1, L0, rtol=1e-10, atol=1e-8)
    assert loss > 0
    _, w1 = sector_world_velocities(q, v1)
    assert np.allclose(w1[0], w1[1])
    assert np.allclose(v1[12:], v[12:])  # the free sector is untouched
