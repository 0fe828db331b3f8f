"""Rigid free-flyer sectors on Pinocchio: analytic solutions, conservation laws, convergence order.

References: constant force -> uniformly accelerated motion (parabola); torque-free axisymmetric rigid
body: body-frame precession of w at Omega_p = (C - A) w3 / A with energy and world angular momentum
conserved (Landau & Lifshitz, "Mechanics", sec. 33; Goldstein, "Classical Mechanics", sec. 5.6);
orders of the symplectic Euler (1) and explicit midpoint / RKMK2 (2) schemes (Hairer, Lubich & Wanner,
"Geometric Numerical Integration", ch. IV.8); Newton's third law for internal joint forces.
"""

import numpy as np
import pinocchio as pin
import pytest

from plfsep_mb.physics.topology import JOINT_ANGLES, JOINT_SIDES, joint_normal
from plfsep_mb.physics.multibody.model import (
    VehicleMotion,
    build_sector_model,
    environment_gravity,
    initial_configuration,
    point_forces_to_wrench,
    rigid_kinetic_energy,
    rigid_step,
    sector_momenta,
    sector_body_velocities,
    sector_poses,
    sector_world_velocities,
    body_wrenches_to_fext,
    is_split,
    world_wrench_fext,
    world_wrenches_to_fext,
    zero_fext,
)

MASS = 1200.0
A, C = 9000.0, 2500.0  # axisymmetric inertia about the c.g. [kg m^2]


def sectors(gravity=np.zeros(3), inertia=None, floating="freeflyer"):
    cgs = np.array([[1.2, 0.5, 7.0], [-1.0, 1.1, 7.0], [-0.2, -1.3, 7.0]])
    I = np.diag([A, A, C]) if inertia is None else inertia
    model = build_sector_model(np.full(3, MASS), cgs, np.stack([I] * 3), gravity, floating=floating)
    return model, model.createData(), cgs


def body_force(model, f_local, m_local=np.zeros(3)):
    return body_wrenches_to_fext(model, [f_local] * 3, [m_local] * 3)


@pytest.mark.parametrize("floating", ["split", "freeflyer"])
@pytest.mark.parametrize("method", ["midpoint", "euler"])
def test_constant_force_parabola(method, floating):
    # x(t) = x0 + v0 t + 1/2 (F/m + g) t^2; the midpoint rule is exact for it, Euler has error a t dt / 2.
    g = environment_gravity("ground", 9.80665)
    model, data, cgs = sectors(gravity=g, floating=floating)
    q = initial_configuration(model, cgs)
    v = np.zeros(model.nv)
    v[0:3] = [0.5, -1.0, 2.0]
    F = np.array([300.0, 1200.0, -50.0])
    fext = body_force(model, F)
    dt, n = 1e-3, 200
    for _ in range(n):
        q, v = rigid_step(model, data, q, v, fext, dt, method=method)
    t = n * dt
    acc = F / MASS + g
    x_exact = cgs[0] + np.array([0.5, -1.0, 2.0]) * t + 0.5 * acc * t * t
    err = np.abs(sector_poses(q)[0][0] - x_exact).max()
    if method == "midpoint":
        assert err < 1e-12
    else:
        assert err == pytest.approx(0.5 * np.linalg.norm(acc, np.inf) * t * dt, rel=1e-6)
    # no rotation starts
    np.testing.assert_allclose(sector_poses(q)[1][0], np.eye(3), atol=1e-14)


def test_world_force_on_spinning_body_moves_cg_on_a_parabola():
    # A world-fixed force through the c.g. (re-expressed in the rotating local frame at each stage).
    model, data, cgs = sectors(floating="split")
    q = initial_configuration(model, cgs)
    v = np.zeros(model.nv)
    v[3:6] = [0.3, 0.2, 5.0]
    Fw = np.array([[100.0, 0.0, 600.0]] * 3)
    fext = world_wrench_fext(model, Fw, np.zeros((3, 3)))
    dt, n = 2e-3, 250
    for _ in range(n):
        q, v = rigid_step(model, data, q, v, fext, dt)
    t = n * dt
    x_exact = cgs[0] + 0.5 * Fw[0] / MASS * t * t
    # split realization: the c.g. translation is integrated in world axes, exact for a constant force
    np.testing.assert_allclose(sector_poses(q)[0][0], x_exact, rtol=0, atol=1e-12)


@pytest.mark.parametrize("floating,tol,vtol", [("split", 1e-12, 1e-12), ("freeflyer", 3e-5, 2e-4)])
def test_force_free_spinning_body_cg_moves_straight(floating, tol, vtol):
    # Newton's first law for the c.g. of a tumbling body: exact (round-off) with the split realization,
    # second-order accurate with the SE(3) free-flyer step (1.6e-5 m here, 4x less per halving of dt;
    # the reason "split" is the default).
    model, data, cgs = sectors(floating=floating)
    q = initial_configuration(model, cgs)
    v = np.zeros(model.nv)
    v_w = np.array([3.0, 1.0, 0.5])
    v[3:6] = [0.3, 0.2, 5.0]
    v[0:3] = v_w  # R = I at t = 0: body and world components coincide
    for _ in range(200):
        q, v = rigid_step(model, data, q, v, zero_fext(model), 2e-3)
    err = np.abs(sector_poses(q)[0][0] - (cgs[0] + v_w * 0.4)).max()
    assert err < tol
    vw, _ = sector_world_velocities(q, v, is_split(model))
    np.testing.assert_allclose(vw[0], v_w, atol=vtol)


@pytest.mark.parametrize("floating", ["split", "freeflyer"])
def test_world_wrench_mapping_matches_newton_euler(floating):
    # With w = 0: a_cg = F/m + g, alpha = I_w^-1 [(c - p) x F + M] in world, I_w = R I R^T.
    rng = np.random.default_rng(5)
    Ib = np.array([[9000.0, 120.0, -300.0], [120.0, 8000.0, 50.0], [-300.0, 50.0, 2600.0]])
    g = np.array([0, 0, -9.80665])
    model, data, cgs = sectors(gravity=g, inertia=Ib, floating=floating)
    q = initial_configuration(model, cgs)
    q = pin.integrate(model, q, np.concatenate([np.r_[0, 0, 0, rng.normal(size=3)] for _ in range(3)]))
    p, R = sector_poses(q)
    F, M, c = rng.normal(size=(3, 3)) * 1e3, rng.normal(size=(3, 3)) * 1e3, p + rng.normal(size=(3, 3))
    a = pin.aba(model, data, q, np.zeros(model.nv), np.zeros(model.nv), world_wrenches_to_fext(model, q, F, M, c))
    for k in range(3):
        a_lin_w = a[6 * k : 6 * k + 3] if floating == "split" else R[k] @ a[6 * k : 6 * k + 3]
        alpha_w = R[k] @ a[6 * k + 3 : 6 * k + 6]
        Iw = R[k] @ Ib @ R[k].T
        np.testing.assert_allclose(a_lin_w, F[k] / MASS + g, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(alpha_w, np.linalg.solve(Iw, np.cross(c[k] - p[k], F[k]) + M[k]), rtol=1e-10)
    # resultant of point forces about a point
    Fr, Mr = point_forces_to_wrench(np.eye(3), np.array([[0, 1.0, 0], [0, 0, 1.0], [1.0, 0, 0]]), np.zeros(3))
    np.testing.assert_allclose(Fr, [1, 1, 1])
    np.testing.assert_allclose(Mr, [1, 1, 1])


def torque_free_error(method, dt, T=2.0, floating="freeflyer"):
    model, data, cgs = sectors(floating=floating)
    q = initial_configuration(model, cgs)
    w0 = np.array([0.4, 0.0, 3.0])
    v = np.zeros(model.nv)
    v[3:6] = w0
    fext = zero_fext(model)
    for _ in range(int(round(T / dt))):
        q, v = rigid_step(model, data, q, v, fext, dt, method=method)
    Op = (C - A) / A * w0[2]  # body-frame precession rate (Euler's equations, axisymmetric body)
    w_exact = np.array([w0[0] * np.cos(Op * T), w0[0] * np.sin(Op * T), w0[2]])
    return np.abs(v[3:6] - w_exact).max(), model, data, q, v


def test_torque_free_axisymmetric_precession_and_invariants():
    err, model, data, q, v = torque_free_error("midpoint", 1e-3)
    assert err < 1e-5
    w0 = np.array([0.4, 0.0, 3.0])
    I = np.diag([A, A, C])
    E0 = 0.5 * w0 @ I @ w0  # only sector S1 spins
    assert rigid_kinetic_energy(model, data, q, v) == pytest.approx(E0, rel=1e-7)
    _, L = sector_momenta(model, q, v)
    np.testing.assert_allclose(L[0], I @ w0, rtol=1e-6, atol=1e-6 * np.linalg.norm(I @ w0))
    # world angular velocity and c.g. velocity are consistent with v and R
    vw, ww = sector_world_velocities(q, v)
    R0 = sector_poses(q)[1][0]
    np.testing.assert_allclose(ww[0], R0 @ v[3:6])
    vb, wb = sector_body_velocities(q, v)
    np.testing.assert_allclose(R0 @ vb[0], vw[0], atol=1e-14)
    np.testing.assert_allclose(wb[0], v[3:6])


@pytest.mark.parametrize("floating", ["freeflyer", "split"])
@pytest.mark.parametrize("method,order", [("euler", 1), ("midpoint", 2)])
def test_time_step_convergence_order(method, order, floating):
    # Error vs the analytic precession at dt, dt/2, dt/4: observed order within 0.2 of the theoretical one.
    errs = [torque_free_error(method, dt, T=1.0, floating=floating)[0] for dt in (4e-3, 2e-3, 1e-3)]
    rates = np.log2(np.array(errs[:-1]) / np.array(errs[1:]))
    assert np.all(np.abs(rates - order) < 0.2), rates


def test_internal_joint_forces_conserve_linear_momentum():
    # Newton's third law: joint forces between the three sectors (arbitrary magnitudes along each joint)
    # leave the total linear momentum zero to round-off with gravity off ("split" realization, world-fixed
    # joint forces over the step).
    rng = np.random.default_rng(11)
    model, data, cgs = sectors(floating="split")
    q = initial_configuration(model, cgs)
    v = np.zeros(model.nv)
    r = 2.54
    pts = {j: np.array([[r * np.cos(th), r * np.sin(th), z] for z in np.linspace(0, 15, 40)]) for j, th in enumerate(JOINT_ANGLES)}
    f_sep = {j: rng.uniform(0, 5e3, 40) for j in range(3)}
    for _ in range(50):
        p, R = sector_poses(q)
        F = np.zeros((3, 3))
        M = np.zeros((3, 3))
        for j, th in enumerate(JOINT_ANGLES):
            minus, plus = JOINT_SIDES[j]
            f_p = f_sep[j][:, None] * joint_normal(th)[None, :]
            f_m = -f_p
            for k, f in ((minus, f_m), (plus, f_p)):
                Fk, Mk = point_forces_to_wrench(pts[j], f, p[k])
                F[k] += Fk
                M[k] += Mk
        q, v = rigid_step(model, data, q, v, world_wrench_fext(model, F, M), 1e-4)
    P, _ = sector_momenta(model, q, v)
    scale = np.abs(P).max()
    assert scale > 1.0
    np.testing.assert_allclose(P.sum(axis=0), 0.0, atol=1e-12 * scale)


def test_vehicle_motion_and_environment():
    veh = VehicleMotion(acceleration=1.5 * 9.80665)
    assert veh.position(2.0)[2] == pytest.approx(0.5 * 1.5 * 9.80665 * 4.0)
    assert veh.velocity(2.0)[2] == pytest.approx(1.5 * 9.80665 * 2.0)
    assert VehicleMotion().displacement(3.0) == 0.0
    np.testing.assert_array_equal(environment_gravity("flight", 9.8), 0.0)
    with pytest.raises(ValueError):
        environment_gravity("orbit", 9.8)


@pytest.mark.parametrize(
    "mass,I", [(-1.0, np.eye(3)), (1.0, np.diag([1.0, 1.0, 3.0])), (1.0, np.array([[1, 0.5, 0], [0, 1, 0], [0, 0, 1.0]]))]
)
def test_bad_inertia_raises(mass, I):
    with pytest.raises(ValueError):
        build_sector_model([mass], np.zeros((1, 3)), I[None], np.zeros(3), names=["S1"])
