"""The compiled push-phase core (core.spline, core.push): the banded joint spline against scipy's
not-a-knot CubicSpline, exact transpose lumping (virtual work), rigid motion reproduced, joint
kinematics against an independent dense evaluation, the bellows latch."""

import math

import numpy as np
import pinocchio as pin
import pytest
from scipy.interpolate import CubicSpline

from plfsep_mb.core import push as core
from plfsep_mb.core.spline import (
    build_spline_map,
    spline_adjoint,
    spline_adjoint_at,
    spline_forward,
    spline_matrix_from_map,
)
from plfsep_mb.inputs.case import load_case
from plfsep_mb.physics.geometry import profile_from_case
from plfsep_mb.physics.structure.interp import rigid_extension
from plfsep_mb.physics.topology import JOINT_ANGLES, joint_normal
from plfsep_mb.run.simulate import _joint_args, build_coupled, initial_push_state, rivet_openings


def _nodes(n=23, seed=4):
    rng = np.random.default_rng(seed)
    return np.cumsum(rng.uniform(0.2, 0.9, n))


def test_banded_spline_is_scipy_not_a_knot_spline():
    # Reference: scipy.interpolate.CubicSpline(bc_type="not-a-knot") (de Boor 1978) inside the node
    # range; linear continuation with the end value and slope outside it.
    x = _nodes()
    q = np.linspace(x[0] - 0.7, x[-1] + 0.9, 401)
    S = spline_matrix_from_map(build_spline_map(x, q))
    cs = CubicSpline(x, np.eye(x.size), axis=0, bc_type="not-a-knot")
    inside = (q >= x[0]) & (q <= x[-1])
    ref = cs(q[inside])
    assert np.abs(S[inside] - ref).max() < 1e-14          # achieved 9.6e-16
    lo = q < x[0]
    ref_lo = cs(x[0]) + (q[lo] - x[0])[:, None] * cs(x[0], 1)
    assert np.abs(S[lo] - ref_lo).max() < 1e-14          # achieved 8.9e-16
    hi = q > x[-1]
    ref_hi = cs(x[-1]) + (q[hi] - x[-1])[:, None] * cs(x[-1], 1)
    assert np.abs(S[hi] - ref_hi).max() < 2e-14          # achieved 1.8e-15


def test_spline_reproduces_cubics_and_rigid_fields():
    x = _nodes()
    sm = build_spline_map(x, np.linspace(x[0], x[-1], 97))
    out = np.empty(97)
    for coeffs in ((1.0,), (0.3, -2.0), (1.0, 0.5, -0.25, 0.125)):
        y = np.polyval(coeffs, x)
        spline_forward(sm.bands, sm.B, sm.B_start, sm.q_index, sm.q_weight, x.size, y, out)
        ref = np.polyval(coeffs, sm.s_query)
        assert np.abs(out - ref).max() < 4e-15 * max(1.0, np.abs(ref).max())   # achieved 3.6e-16


def test_lumping_is_the_exact_transpose():
    # virtual work: f . (S y) = (Sᵀ f) . y for any nodal field y and point forces f
    rng = np.random.default_rng(7)
    x = _nodes()
    q = rng.uniform(x[0] - 0.5, x[-1] + 0.5, 300)
    sm = build_spline_map(x, q)
    S = spline_matrix_from_map(sm)
    f, y = rng.normal(size=q.size), rng.normal(size=x.size)
    g = np.empty(x.size)
    spline_adjoint(sm.bands, sm.B, sm.B_start, sm.q_index, sm.q_weight, x.size, f, g)
    assert np.abs(g - S.T @ f).max() < 4.5e-15 * np.abs(g).max()               # achieved 4.8e-16
    u = np.empty(q.size)
    spline_forward(sm.bands, sm.B, sm.B_start, sm.q_index, sm.q_weight, x.size, y, u)
    assert f @ u == pytest.approx(g @ y, rel=1e-13)


def test_lumping_at_live_points_and_its_sums():
    # Sᵀ f over a subset of the points (the others zero) is the full lumping of f zeroed there, and the
    # sums fused into its loop are Σ f and Σ f x over that subset (reference: math.fsum, exactly rounded)
    rng = np.random.default_rng(11)
    x = _nodes()
    q = np.sort(rng.uniform(x[0] - 0.5, x[-1] + 0.5, 300))
    sm = build_spline_map(x, q)
    f, pts = rng.normal(size=q.size), rng.normal(size=(q.size, 3))
    live = np.flatnonzero(rng.random(q.size) < 0.6)
    f_live = np.zeros(q.size)
    f_live[live] = f[live]
    g, g_ref, sums = np.empty(x.size), np.empty(x.size), np.empty(4)
    spline_adjoint_at(sm.bands, sm.B, sm.B_start, sm.q_index, sm.q_weight, x.size, live, live.size, f, pts, g,
                      sums)
    spline_adjoint(sm.bands, sm.B, sm.B_start, sm.q_index, sm.q_weight, x.size, f_live, g_ref)
    assert np.array_equal(g, g_ref)                                  # the same sums in the same order
    ref = [math.fsum(f[live])] + [math.fsum(f[live] * pts[live, a]) for a in range(3)]
    scale = math.fsum(np.abs(f[live]) * (1.0 + np.abs(pts[live]).max(axis=1)))
    assert np.abs(sums - ref).max() < 2e-16 * scale                   # achieved 2.1e-17 of the scale


@pytest.fixture(scope="module")
def model():
    return build_coupled(load_case("titan4-flight"))


def _kin(cm, q, Q):
    st = initial_push_state(cm)
    st.q, st.Q = q, Q.ravel()
    core.kinematics(st.q, st.Q.reshape(3, -1), *_joint_args(cm), st.queries, st.n_queries, st.p, st.R, st.Y,
                    st.nbs, st.delta)
    return st


def _moved(cm, q0, Rg, tg):
    """q of the three sectors after the same rigid motion x -> Rg x + tg of the whole fairing."""
    q = q0.copy()
    for k in range(3):
        q[7 * k: 7 * k + 3] = Rg @ q0[7 * k: 7 * k + 3] + tg
        q[7 * k + 3: 7 * k + 7] = pin.Quaternion(Rg).coeffs()
    return q


def test_common_rigid_motion_opens_nothing(model):
    cm = model
    q0 = initial_push_state(cm).q
    Rg = pin.exp3(np.array([0.3, -0.2, 0.5]))
    st = _kin(cm, _moved(cm, q0, Rg, np.array([0.4, -1.0, 2.0])), np.zeros((3, cm.Phi.shape[2])))
    assert np.abs(st.delta).max() < 2e-14     # m; achieved 1.8e-15


def test_outward_translation_opens_every_joint_at_sqrt3(model):
    # every sector moved outward by u along its spine: each joint opens by 2 u sin 60° = sqrt(3) u
    cm = model
    q = initial_push_state(cm).q.copy()
    u = 0.01
    for k in range(3):
        spine = JOINT_ANGLES[k] + math.pi / 3
        q[7 * k: 7 * k + 3] += u * np.array([math.cos(spine), math.sin(spine), 0.0])
    st = _kin(cm, q, np.zeros((3, cm.Phi.shape[2])))
    np.testing.assert_allclose(st.delta, math.sqrt(3) * u, rtol=3e-13)       # achieved 3.2e-14


def test_kinematics_against_dense_world_positions(model):
    # independent evaluation: x = p + R (X0 + R0 S Φ Q) with scipy's spline, opening (x+ - x-) . n
    cm = model
    rng = np.random.default_rng(2)
    q = initial_push_state(cm).q.copy()
    for k in range(3):
        q[7 * k: 7 * k + 3] += rng.normal(scale=0.01, size=3)
        q[7 * k + 3: 7 * k + 7] = pin.Quaternion(pin.exp3(rng.normal(scale=0.01, size=3))).coeffs()
    m = cm.Phi.shape[2]
    Q = rng.normal(scale=1e-3, size=(3, m))
    st = _kin(cm, q, Q)
    s_q = np.concatenate([cm.cell_s, cm.rivet_s])
    ref = np.zeros_like(st.delta)
    for s in range(6):
        j, k, e = s // 2, cm.side_sector[s], cm.side_edge[s]
        nn = cm.n_nodes[e]
        s_nodes = np.asarray(cm.joint_s[e])                   # FE joint nodes, then the rigid cap's
        cs = CubicSpline(s_nodes, np.eye(nn), axis=0, bc_type="not-a-knot")
        s_in = np.clip(s_q, s_nodes[0], s_nodes[-1])
        S = cs(s_in) + (s_q - s_in)[:, None] * cs(s_in, 1)   # linear continuation beyond the end nodes
        U = cm.Phi[e, : 3 * nn].reshape(nn, 3, m) @ Q[k]     # (nn, 3): the coupled model's node shapes
        R = pin.Quaternion(q[7 * k + 3: 7 * k + 7]).toRotationMatrix()
        x = q[7 * k: 7 * k + 3] + (cm.side_X0[s] + (S @ U) @ cm.R0[k].T) @ R.T
        ref[j] += cm.side_sign[s] * (x @ joint_normal(JOINT_ANGLES[j]))
    assert np.abs(st.delta - ref).max() < 8e-15        # m; achieved 8.9e-16


def test_cap_queries_move_with_the_rigid_cap(model):
    # Default case (structure.nose_cap = "rigid"): the joint points beyond the last FE row (6 cells and
    # 20 rivets) follow the top row's rigid motion, u = u_top + θ_top × (x - x_top), through the cap
    # nodes the spline runs on (~one FE spacing apart). Spline against that motion at each point:
    # * static deflection under the joint's own load (unit separation forces at every joint node):
    #   achieved 2.0e-4 of the largest cap displacement;
    # * each mode below the cutoff: achieved 8.7e-3 of the mode's largest joint-node displacement
    #   (the spline's C2 junction with the FE nodes; four times as many cap nodes move the push
    #   result by 3e-6 in v and 2e-5 in pitch).
    cm, mm = model, model.modal
    profile = profile_from_case(load_case("titan4-flight"))
    s_q = np.concatenate([cm.cell_s, cm.rivet_s])
    rim = np.flatnonzero(mm.vertices[:, 2] >= mm.vertices[:, 2].max() - 1e-9)
    rim_shapes = np.asarray(mm.vertex_shapes[rim]).reshape(3 * rim.size, -1)
    f = sum(np.einsum("jcm,jc->m", mm.joint_shapes[k], mm.joint_dirs[k]) for k in range(2))
    static = f / mm.omega ** 2
    low = mm.final_frequencies_hz < mm.cutoff_hz
    for e, th in enumerate(mm.ref_theta):
        assert cm.n_nodes[e] > len(mm.joint_s[e])
        cap = s_q > mm.joint_s[e][-1]
        r, z = profile.rz(s_q[cap])
        pts = (np.stack([r * math.cos(th), r * math.sin(th), z], axis=1) - mm.cg_vehicle) @ mm.body_rotation
        exact = rigid_extension(mm.vertices[rim], mm.vertices[mm.joint_nodes[e][-1]], pts) @ rim_shapes
        nn = cm.n_nodes[e]
        shapes = cm.Phi[e, : 3 * nn].reshape(nn, 3, -1)
        S = spline_matrix_from_map(build_spline_map(cm.joint_s[e], s_q[cap]))
        spline = np.einsum("qn,ncm->qcm", S, shapes).reshape(exact.shape)
        err_static = np.abs((spline - exact) @ static).max() / np.abs(exact @ static).max()
        err_modes = (np.abs(spline - exact).max(axis=0) / np.abs(shapes).max(axis=(0, 1)))[low].max()
        print(f"\nedge {e}: {cap.sum()} cap points; spline vs rigid cap: static {err_static:.2e}, "
              f"modes below cutoff {err_modes:.2e}")
        assert err_static < 2e-3 and err_modes < 5e-2


def test_loads_do_the_virtual_work_of_the_point_forces(model):
    # P = Σ f_q dδ_q/dt = Σ_k F_k . v_k + M_k . ω_k + f_modal_k . dQ_k/dt for any virtual motion; on the
    # default case the joint nodes include the rigid cap's (virtual work through the cap nodes too)
    cm = model
    assert cm.n_nodes[0] > len(cm.modal.joint_s[0])
    rng = np.random.default_rng(5)
    m = cm.Phi.shape[2]
    q0 = initial_push_state(cm).q.copy()
    for k in range(3):
        q0[7 * k + 3: 7 * k + 7] = pin.Quaternion(pin.exp3(rng.normal(scale=0.02, size=3))).coeffs()
    Q0 = rng.normal(scale=1e-3, size=(3, m))
    st = _kin(cm, q0, Q0)
    fpt = rng.normal(scale=1e3, size=st.delta.shape)
    F, M, wl, fm = np.zeros((3, 3)), np.zeros((3, 3)), np.zeros((3, 6)), np.zeros((3, m))
    info = np.zeros(3)
    core.loads(0.0, 0.0, fpt, *_joint_args(cm), st.queries, st.n_queries, st.R, st.Y, st.nbs, F, M, wl,
               fm, np.zeros((3, 3)), np.zeros((3, 3)), info)
    v, w, dQ = rng.normal(size=(3, 3)), rng.normal(size=(3, 3)), rng.normal(size=(3, m))
    h = 1e-6

    def delta_at(eps):
        q = q0.copy()
        for k in range(3):
            q[7 * k: 7 * k + 3] += eps * v[k]
            R = pin.Quaternion(q0[7 * k + 3: 7 * k + 7]).toRotationMatrix()
            q[7 * k + 3: 7 * k + 7] = pin.Quaternion(pin.exp3(eps * w[k]) @ R).coeffs()
        return _kin(cm, q, Q0 + eps * dQ).delta

    rate = (delta_at(h) - delta_at(-h)) / (2 * h)
    power_points = float(np.sum(fpt * rate))
    power_loads = float(np.sum(F * v) + np.sum(M * w) + np.sum(fm * dQ))
    assert power_loads == pytest.approx(power_points, rel=7e-10)     # achieved 7.5e-11 (central difference)
    # action = reaction: the internal forces carry no net force
    assert np.abs(F.sum(axis=0)).max() < 1e-15 * np.abs(F).max()   # achieved 0 (the same point force, opposite signs)


def test_failed_rivets_are_skipped_exactly(model):
    # a failed rivet carries exactly zero force, so leaving it out of the openings and the loads
    # (core.push.live_queries) must give the same numbers bit for bit at the cells and intact rivets
    cm = model
    rng = np.random.default_rng(11)
    m, n, n_r = cm.Phi.shape[2], cm.n_cells, cm.rivet_s.size
    q = initial_push_state(cm).q.copy()
    for k in range(3):
        q[7 * k: 7 * k + 3] += rng.normal(scale=0.01, size=3)
        q[7 * k + 3: 7 * k + 7] = pin.Quaternion(pin.exp3(rng.normal(scale=0.01, size=3))).coeffs()
    Q = rng.normal(scale=1e-3, size=(3, m))
    full = _kin(cm, q, Q)
    failed = rng.random((3, n_r)) < 0.7
    failed[2] = True                                       # a joint with every rivet failed
    part = initial_push_state(cm)
    part.q, part.Q = q, Q.ravel()
    for j in range(3):
        part.n_queries[j] = core.live_queries(n, failed[j], part.queries[j])
    assert part.n_queries.tolist() == [n + int((~failed[j]).sum()) for j in range(3)]
    part.delta[:] = np.nan                                 # the skipped openings are not written
    core.kinematics(part.q, Q, *_joint_args(cm), part.queries, part.n_queries, part.p, part.R, part.Y,
                    part.nbs, part.delta)
    live = np.concatenate([np.ones((3, n), dtype=bool), ~failed], axis=1)
    assert np.array_equal(part.delta[live], full.delta[live])
    assert np.isnan(part.delta[~live]).all()
    assert np.array_equal(rivet_openings(cm, part), full.delta[:, n:])   # all of them, on request
    fpt = rng.normal(scale=1e3, size=full.delta.shape)
    fpt[:, n:][failed] = -0.0                              # what forces_and_loads writes for a failed rivet
    fpt_skipped = fpt.copy()
    fpt_skipped[:, n:][failed] = np.nan                    # must not be read
    out = []
    for st, f in ((full, fpt), (part, fpt_skipped)):
        res = [np.zeros((3, 3)), np.zeros((3, 3)), np.zeros((3, 6)), np.zeros((3, m)), np.zeros((3, 3)),
               np.zeros((3, 3))]
        status = core.loads(0.0, 1e-6, f, *_joint_args(cm), st.queries, st.n_queries, st.R, st.Y, st.nbs,
                            *res, np.zeros(3))
        assert status == 0
        out.append(res)
    for a, b in zip(*out):
        assert np.array_equal(a, b)


def test_latched_bellows_does_not_re_engage():
    # a cell that reached stroke + vent ramp stays disengaged when its opening falls back; the gas
    # volume stays where it let go; the rail work is the force times this step's opening change
    limit, dt = 0.01, 1e-6
    delta_prev = np.array([[0.0095, 0.002]])
    delta = np.array([[0.0101, 0.0021]])
    engaged = np.ones((1, 2), dtype=bool)
    f_b = np.array([[100.0, 50.0]])
    d_gas = delta_prev.copy()
    d0, rate, ledger = np.zeros(2), np.zeros(2), np.zeros(3)
    core.bellows_gas_opening(core.BELLOWS_LATCHED, 1, dt, 2, delta, delta_prev, engaged, f_b, limit, -0.01,
                             d_gas, d0, rate, ledger)
    assert engaged.tolist() == [[False, True]]
    np.testing.assert_allclose(d0 + rate * dt, delta[0], rtol=1e-12)   # the gas followed the rails
    assert ledger[core.L_BELLOWS_WORK] == pytest.approx(100.0 * 0.0006 + 50.0 * 0.0001)
    # the rails close again: the disengaged cell's gas volume is frozen, it books no work
    delta_prev, delta = delta.copy(), np.array([[0.009, 0.0022]])
    ledger[:] = 0.0
    core.bellows_gas_opening(core.BELLOWS_LATCHED, 2, dt, 2, delta, delta_prev, engaged, f_b, limit, -0.01,
                             d_gas, d0, rate, ledger)
    assert engaged.tolist() == [[False, True]]
    assert rate[0] == 0.0 and d_gas[0, 0] == pytest.approx(0.0101)
    assert ledger[core.L_BELLOWS_WORK] == pytest.approx(50.0 * 0.0001)


@pytest.mark.parametrize("where,expect", [
    ("v", "non-finite rigid-body state"), ("U", "gas network: non-finite internal energy"),
    ("Q", "non-finite modal state"), ("rivet", "non-finite rivet shear displacement")])
def test_kernel_faults_are_named(model, where, expect):
    # a NaN injected into the state is reported with the time, the place and the quantity
    from plfsep_mb.run.simulate import SimulationError, _Work, push_step
    cm = model
    st = initial_push_state(cm)
    data, w = cm.pin_model.createData(), _Work(cm)
    for _ in range(5):
        push_step(cm, data, st, w)
    if where == "v":
        st.v[7] = np.nan
        place = "sector S2"
    elif where == "U":
        st.gas.U[1, 17, 1] = np.nan
        place = "joint J2, cell 17"
    elif where == "Q":
        st.V[cm.rec_push.omega.size // 3 + 4] = np.nan
        place = "sector S2, mode 4"
    else:
        st.delta[2, cm.n_cells + 3] = np.nan
        place = "joint J3, rivet 3"
    with pytest.raises(SimulationError) as err:
        for _ in range(2):
            push_step(cm, data, st, w)
    msg = str(err.value)
    assert expect in msg and "t = " in msg and place in msg


def test_phi_passes_are_the_dense_products(model):
    # core.push's hand loops over Φ (blocks of four rows, sums in the compiler's order) against
    # NumPy's products: Y[e] = Φ_e Qᵀ and f = Σ_e G_e Φ_e
    cm = model
    rng = np.random.default_rng(3)
    m = cm.Phi.shape[2]
    Q = rng.normal(size=(3, m))
    G = rng.normal(size=(2, 3, cm.Phi.shape[1]))
    Y, f = np.empty((2, cm.Phi.shape[1], 3)), np.empty((3, m))
    core.nodal_displacements(cm.Phi, Q, Y)
    core.modal_forces(G, cm.Phi, f)
    Y_ref = np.einsum("erm,km->erk", cm.Phi, Q)
    f_ref = np.einsum("ekr,erm->km", G, cm.Phi)
    assert np.abs(Y - Y_ref).max() < 4e-15 * np.abs(Y_ref).max()      # achieved 4.0e-16
    assert np.abs(f - f_ref).max() < 3e-15 * np.abs(f_ref).max()      # achieved 3.5e-16


def test_edges_on_separate_spline_maps_give_the_shared_map_result(model):
    # the built-in sector's two edges share one spline map (edge_map [0, 0]: one spline of the
    # signed sum per joint); the same maps stacked twice (edge_map [0, 1], one spline per side) must
    # give the same openings and loads to round-off
    import dataclasses
    cm = model
    assert cm.spline[0].tolist() == [0, 0]
    twice = tuple(np.ascontiguousarray(np.concatenate([a, a])) for a in cm.spline[1:])
    two = dataclasses.replace(cm, spline=(np.array([0, 1]),) + twice)
    rng = np.random.default_rng(9)
    q = initial_push_state(cm).q.copy()
    for k in range(3):
        q[7 * k: 7 * k + 3] += rng.normal(scale=0.01, size=3)
    Q = rng.normal(scale=1e-3, size=(3, cm.Phi.shape[2]))
    a, b = _kin(cm, q, Q), _kin(two, q, Q)
    assert np.abs(a.delta - b.delta).max() < 3e-17                     # m; achieved 3.5e-18
    fpt = rng.normal(scale=1e3, size=a.delta.shape)
    out = []
    for c, st in ((cm, a), (two, b)):
        res = [np.zeros((3, 3)), np.zeros((3, 3)), np.zeros((3, 6)), np.zeros((3, cm.Phi.shape[2])),
               np.zeros((3, 3)), np.zeros((3, 3))]
        assert core.loads(0.0, 1e-6, fpt, *_joint_args(c), st.queries, st.n_queries, st.R, st.Y, st.nbs, *res,
                          np.zeros(3)) == 0
        out.append(res)
    for x, y in zip(*out):       # the lumping is the same map times the side's sign: exact
        assert np.array_equal(x, y)


@pytest.mark.parametrize("rule", [core.BELLOWS_LATCHED, core.BELLOWS_V1])
@pytest.mark.parametrize("rivets_on", [True, False])
def test_push_done_is_every_rivet_failed_and_every_bellows_let_go(rule, rivets_on):
    """push_done (set by advance every step) against its definition on the state arrays: the rivets'
    failed flags (through the live query points) and the bellows' latch (latched) or openings (v1)."""
    rng = np.random.default_rng(7)
    n_cells, n_r, limit = 4, 3, 0.01
    for _ in range(200):
        failed = rng.random((3, n_r)) < 0.8
        queries = np.zeros((3, n_cells + n_r), dtype=np.int64)
        n_queries = np.array([core.live_queries(n_cells, failed[j], queries[j]) for j in range(3)])
        engaged = rng.random((3, n_cells)) < 0.1
        delta_prev = np.where(rng.random((3, n_cells + n_r)) < 0.9, 0.02, 0.005)
        rivets_done = (not rivets_on) or bool(failed.all())
        bellows_done = (np.all(delta_prev[:, :n_cells] >= limit) if rule == core.BELLOWS_V1
                        else not engaged.any())
        assert core.push_done(rule, rivets_on, n_cells, n_queries, engaged, delta_prev, limit) == (
            rivets_done and bellows_done)
    delta_prev[0, 0] = np.nan   # a NaN opening has not let go (as NumPy's comparison says)
    assert not core.push_done(core.BELLOWS_V1, False, n_cells, n_queries, engaged, delta_prev, limit)


def _direct_step(cm, data, st, w):
    """One push step with core.push's kernels called on the state's arrays (no structref, no entry
    points): what simulate.push_step does through core.bound_args."""
    fa, aa = w.kernel_args(cm, st)
    assert core.forces_and_loads(st.t, *fa) == 0
    for f, wrench in w.fext_rows:
        f.linear, f.angular = wrench[:3], wrench[3:]
    acc = pin.aba(cm.pin_model, data, st.q, st.v, w.tau, w.fext)
    core.rigid_increment(st.R, st.v, acc, cm.dt, w.v_w, w.w, w.dq)
    st.q = pin.integrate(cm.pin_model, st.q, w.dq)
    assert core.advance(st.t, cm.dt, cm.bellows_rule, st.steps, cm.n_cells, st.q, *aa) == 0
    st.gas.t = st.t + cm.dt
    st.t += cm.dt
    st.steps += 1


def test_bound_kernels_step_the_state_arrays_bit_for_bit(model):
    # push_step reaches the kernels through one structref holding the very state arrays and the
    # compiled entry points (core.bound_args, simulate.entry_point): a copy in the binding, a stale
    # binding after pin.integrate rebinds q, or arguments in another order would show here
    from plfsep_mb.run.simulate import _Work, push_step
    cm = model
    bound, direct = initial_push_state(cm), initial_push_state(cm)
    wb, wd = _Work(cm), _Work(cm)
    db, dd = cm.pin_model.createData(), cm.pin_model.createData()
    for _ in range(300):
        push_step(cm, db, bound, wb)
        _direct_step(cm, dd, direct, wd)
    assert np.any(bound.Q != 0.0) and np.any(bound.v != 0.0)      # the step moved things
    for name in ("q", "v", "Q", "V", "delta", "ledger", "impulse", "angular_impulse", "d_gas", "f_rivet"):
        assert np.array_equal(getattr(bound, name), getattr(direct, name)), name
    for name in ("m", "U", "ledger"):
        assert np.array_equal(getattr(bound.gas, name), getattr(direct.gas, name)), name
    assert np.array_equal(bound.rivets.work, direct.rivets.work)


def _damped_decay_error(dt, t_end=0.2):
    """|energy booked by modal_step_damped - modal energy lost| / initial energy over a free decay."""
    from plfsep_mb.core.modal import modal_step_damped
    from plfsep_mb.physics.multibody.flexible import modal_recurrence
    omega, zeta = np.array([30.0, 200.0, 1500.0]), np.array([0.02, 0.05, 0.01])
    rec = modal_recurrence(omega, zeta, dt)
    Q, V = np.array([1e-3, -2e-4, 5e-5]), np.array([0.1, 0.3, -0.2])
    energy = lambda: 0.5 * float(np.sum(omega ** 2 * Q ** 2 + V ** 2))   # noqa: E731 (unit modal masses)
    e0, booked, zero, info = energy(), 0.0, np.zeros(3), np.zeros(3)
    for _ in range(int(round(t_end / dt))):
        status, loss = modal_step_damped(rec.coef, 2.0 * zeta * omega, Q, V, zero, info, 0.0)
        assert status == 0
        booked += dt * loss
    return abs(booked - (e0 - energy())) / e0


def test_damped_modal_step_books_the_energy_the_damping_takes():
    # core.modal.modal_step_damped: the recurrence of modal_step bit for bit; its trapezoid dissipation
    # sum 2 zeta omega Vbar^2 dt over a free decay is the modal energy lost (dE/dt = -2 zeta omega V^2
    # per unit modal mass), to second order in omega dt; a non-finite mode is named
    from plfsep_mb.core.modal import modal_step, modal_step_damped
    from plfsep_mb.core.status import NONFINITE_MODAL
    from plfsep_mb.physics.multibody.flexible import modal_recurrence
    rec = modal_recurrence(np.array([30.0, 1500.0]), np.array([0.02, 0.01]), 2e-5)
    Qa, Va, f, info = np.array([1e-3, 5e-5]), np.array([0.1, -0.2]), np.array([3.0, 2.0]), np.zeros(3)
    Qb, Vb = Qa.copy(), Va.copy()
    assert modal_step_damped(rec.coef, np.ones(2), Qa, Va, f, info, 0.0)[0] == 0
    modal_step(rec.coef, Qb, Vb, f, f, Qb, Vb)
    assert np.array_equal(Qa, Qb) and np.array_equal(Va, Vb)
    e1, e2 = _damped_decay_error(2e-5), _damped_decay_error(1e-5)
    assert e1 < 2e-4                            # achieved 7.1e-5 of the initial energy (omega dt <= 0.03)
    assert 3.5 < e1 / e2 < 4.5                  # second order: achieved 4.0
    Va[1] = np.nan
    status, _ = modal_step_damped(rec.coef, np.ones(2), Qa, Va, f, info, 0.5)
    assert status == NONFINITE_MODAL and info[0] == 0.5 and info[1] == 1 and np.isnan(info[2])
