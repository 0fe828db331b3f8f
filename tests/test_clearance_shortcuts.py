"""The speed shortcuts of the clearance check are valid bounds (plfsep_mb.clearance.distances,
certification): the symmetry copies, the partial modal evaluation, the low-mode and amplitude
bounds, the joint strips of sector pairs, and the tent fills of lazy bisection midpoints; and the coal path of the vehicle solids
against the exact field on every built-in case."""

from __future__ import annotations

import importlib
import math

import numpy as np
import pytest

from plfsep_mb.clearance import ClearanceModel, State, certify, distances_detailed, sector_meshes_from_case
from plfsep_mb.inputs.case import builtin_cases, load_case
from plfsep_mb.physics.geometry import SECTORS, sector_axes

D = importlib.import_module("plfsep_mb.clearance.distances")


def rot(axis, angle):
    axis = np.asarray(axis, dtype=float) / np.linalg.norm(axis)
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + math.sin(angle) * K + (1 - math.cos(angle)) * K @ K


def rz(a):
    return rot([0, 0, 1], a)


@pytest.fixture(scope="module")
def case():
    return load_case("titan4-flight")


@pytest.fixture(scope="module")
def flexible(case):
    """Symmetric sector meshes with 48 smooth synthetic modes (more than N_LOW_MODES, so the
    partial evaluation runs), the same in each sector's rotated frame."""
    verts, faces, cg = sector_meshes_from_case(case)
    x = verts[0] - verts[0].mean(0)
    z = (x[:, 2] - x[:, 2].min()) / np.ptp(x[:, 2])
    rng = np.random.default_rng(1)
    basis = np.stack([np.sin((k + 1) * np.pi * z) * np.cos((k % 5) * x[:, 0]) for k in range(48)], 1)
    m0 = basis[:, None, :] * rng.standard_normal((1, 3, 48)) / (1.0 + np.arange(48))
    modes = [np.einsum("ij,vjm->vim", rz(2 * math.pi * k / 3), m0) for k in range(3)]
    model = ClearanceModel.from_case(case, verts, faces, modes=modes)
    full = ClearanceModel.from_case(case, verts, faces, modes=modes, symmetry=False)
    return model, full, cg


def _symmetric_state(cg, lift, out, tilt, q, rng=None, eps=0.0):
    R, p, Q = [], [], []
    for k, s in enumerate(SECTORS):
        er, et, _ = sector_axes(s)
        R.append(rot(et, tilt))
        p.append(cg[k] + out * er + np.array([0.0, 0.0, lift]))
        Q.append(q)
    p = np.array(p)
    if eps:
        p[1] += eps * rng.standard_normal(3)
    return np.array(R), p, np.array(Q)


@pytest.mark.parametrize("lift,out,tilt", [(0.002, 0.0, 0.0), (0.05, 0.02, 0.01), (0.2, 0.05, -0.03),
                                           (0.6, 0.3, 0.08)])
def test_symmetry_copies_are_lower_bounds_within_the_measured_asymmetry(flexible, lift, out, tilt):
    model, full, cg = flexible
    rng = np.random.default_rng(2)
    q = 0.02 * rng.standard_normal(48)
    for eps in (0.0, 3e-10, 2e-9):
        R, p, Q = _symmetric_state(cg, lift, out, tilt, q, rng, eps)
        delta = model.symmetry.asymmetry(R, p, np.zeros(3), None, Q)
        a = distances_detailed(model, R, p, np.zeros(3), modal_amplitudes=Q, far_tol=model.tol)
        b = distances_detailed(full, R, p, np.zeros(3), modal_amplitudes=Q, far_tol=model.tol)
        assert delta is not None and delta.max() <= model.symmetry.sym_tol
        exact = b.exact & a.exact
        # a copy is never above the fully evaluated value (both exact to tol), and within 2(δ1+δ2)
        # plus the two kernels' tolerance of it; achieved ≤ 4e-10 m here
        assert np.all(a.d[exact] <= b.d[exact] + 2 * model.tol)
        assert np.abs(a.d[exact] - b.d[exact]).max() <= 2 * (delta[1] + delta[2]) + 2 * model.tol
    # an asymmetry above sym_tol: every pair evaluated, identical to the model without symmetry
    R, p, Q = _symmetric_state(cg, lift, out, tilt, q)
    p[2, 0] += 1e-6
    assert model.symmetry.asymmetry(R, p, np.zeros(3), None, Q) is None
    a = distances_detailed(model, R, p, np.zeros(3), modal_amplitudes=Q)
    b = distances_detailed(full, R, p, np.zeros(3), modal_amplitudes=Q)
    np.testing.assert_array_equal(a.d, b.d)


def test_partial_modal_evaluation_equals_the_fully_deformed_kernel(flexible):
    """The partial evaluation (low modes everywhere, exact rows near the witness) against
    mesh_revolution_distance on the fully deformed mesh, at random flexible states."""
    model, _, cg = flexible
    rng = np.random.default_rng(3)
    worst = 0.0
    for n in range(12):
        q = rng.uniform(0.005, 0.08) * rng.standard_normal(48)
        R, p, Q = _symmetric_state(cg, rng.uniform(0.0, 0.3), rng.uniform(-0.01, 0.1), rng.uniform(-0.05, 0.05), q)
        for ft in (model.tol, model.far_tol):
            r = distances_detailed(model, R, p, np.zeros(3), modal_amplitudes=Q, far_tol=ft, only=[0, 1])
            u = D.modal_displacement(model.modes[0], q)
            X = (model.vertices[0] + u) @ R[0].T + p[0]
            for k in (0, 1):
                lo, hi, _, _ = D.mesh_revolution_distance(model.bodies[k], X, model.faces[0], model.tol, ft,
                                                          model.refine_band)
                assert r.d[k] <= hi + 1e-12                      # a lower bound of the distance
                if hi < model.refine_band or ft == model.tol:     # exact to tol: the same value
                    assert abs(r.d[k] - lo) <= model.tol
                    worst = max(worst, abs(r.d[k] - lo))
    assert worst <= model.tol   # achieved 9e-16 m (both exact to round-off, 1e-6 allowed by the kernels' tol)


def test_low_mode_and_amplitude_bounds_bound_the_displacement(flexible):
    model, _, cg = flexible
    rng = np.random.default_rng(4)
    for n in range(5):
        q = 0.05 * rng.standard_normal(48)
        u = D.modal_displacement(model.modes[0], q)
        true = np.sqrt((u * u).sum(1))
        lowb = D._Deformation(model, 0, q).norms()
        assert np.all(true <= lowb + 1e-15)
        amp = D._ModalBound(model.phi_max[0], model._band_phi[0], q)
        assert true.max() <= D._umax(amp) + 1e-15
        bands = model._bands[0]
        assert np.all(D._band_margins(bands, u) <= D._band_margins(bands, amp) + 1e-15)
        assert np.all(D._band_margins(bands, u) <= D._band_margins(bands, D._Deformation(model, 0, q)) + 1e-15)
    # the sector–sector bounds built on them stay below the exact deformed distance
    R, p, Q = _symmetric_state(cg, 0.05, 0.03, 0.02, 0.05 * rng.standard_normal(48))
    ex = distances_detailed(model, R, p, np.zeros(3), modal_amplitudes=Q, exact_pairs=True, only=[6])
    for mode in ("bound", "amplitude"):
        b = distances_detailed(model, R, p, np.zeros(3), modal_amplitudes=Q, elastic=mode, exact_pairs=True, only=[6])
        assert b.d[6] <= ex.d[6] + 1e-9



def test_grouped_high_mode_bound_holds_with_several_modes_per_group(case, monkeypatch):
    # the flexible fixture's 48 modes leave 16 high modes, one per group at N_HIGH_GROUPS = 16; with 4
    # groups each bounds 4 modes at once, |sum_(k in g) phi_k q_k| <= sqrt(sum |phi_k|^2) |q_g|
    # (Cauchy-Schwarz). Modes all along z and q_k = phi_k(v*) make it an equality at v*: the bound must
    # hold there to round-off (achieved 4.0e-16 relative, tolerance 4e-15) and everywhere else.
    monkeypatch.setattr(D, "N_HIGH_GROUPS", 4)
    verts, faces, _ = sector_meshes_from_case(case)
    x = verts[0] - verts[0].mean(0)
    z = (x[:, 2] - x[:, 2].min()) / np.ptp(x[:, 2])
    basis = np.stack([np.sin((k + 1) * np.pi * z) * np.cos((k % 5) * x[:, 0]) for k in range(48)], 1)
    m0 = basis[:, None, :] * np.array([0.0, 0.0, 1.0])[None, :, None]
    modes = [np.einsum("ij,vjm->vim", rz(2 * math.pi * k / 3), m0) for k in range(3)]
    model = ClearanceModel.from_case(case, verts, faces, modes=modes)
    _, edges, _ = model._split[0]
    assert np.diff(edges).max() == 4
    rng = np.random.default_rng(5)
    for v_star in rng.choice(len(x), 5, replace=False):
        q = np.zeros(48)
        q[edges[1]:edges[2]] = basis[v_star, edges[1]:edges[2]]     # one group of four high modes
        u = D.modal_displacement(model.modes[0], q)
        true, bound = np.sqrt((u * u).sum(1)), D._Deformation(model, 0, q).norms()
        assert np.all(true <= bound * (1.0 + 4e-15))
        assert true[v_star] >= bound[v_star] * (1.0 - 4e-15)     # the equality case: the bound is sharp

def test_tent_fills_of_lazy_midpoints_are_below_the_true_distance(case):
    """A certified run of one sector sliding past the payload cone and lifting off the booster: every
    tent fill is at or below the distance evaluated afresh at its time, and the verdict and minima
    equal those of the same check with every midpoint evaluated in full."""
    verts, faces, cg = sector_meshes_from_case(case)
    model = ClearanceModel.from_case(case, verts, faces, sector_pairs=False, symmetry=False)
    er = np.array([sector_axes(s)[0] for s in SECTORS])
    et = np.array([sector_axes(s)[1] for s in SECTORS])

    def state(t):
        R = np.array([rot(et[k], (0.4 + 0.2 * k) * t) for k in range(3)])
        p = cg + er * (0.3 * t - 0.6 * t * t) + np.array([0.0, 0.0, 0.8 * t])
        return State(R, p, np.zeros(3))

    speed = 0.3 + 1.2 * 0.5 + 0.8 + 0.8 * np.max(model.r_max)
    C = importlib.import_module("plfsep_mb.clearance.certification")
    n0 = model.counters["body"]
    res = certify(model, state, 0.0, 0.5, speed, dt=0.05)
    work_lazy = model.counters["body"] - n0
    assert res.evaluated is not None and (~res.evaluated).any()
    for n in np.flatnonzero((~res.evaluated).any(axis=1)):
        st = state(res.times[n])
        fresh = distances_detailed(model, st.sector_R, st.sector_p, st.vehicle_p, far_tol=model.tol)
        k = ~res.evaluated[n]
        assert np.all(res.d[n, k] <= fresh.d[k] + model.tol)
    # the same check without lazy midpoints (every midpoint in full)
    orig = C._Certifier.evaluate
    try:
        C._Certifier.evaluate = lambda self, t, need=None, tent=None: orig(self, t)
        n0 = model.counters["body"]
        eager = certify(model, state, 0.0, 0.5, speed, dt=0.05)
        work_eager = model.counters["body"] - n0
    finally:
        C._Certifier.evaluate = orig
    assert eager.verdict == res.verdict
    np.testing.assert_array_equal(eager.pair_recontact, res.pair_recontact)
    np.testing.assert_allclose(res.pair_min, eager.pair_min, atol=1e-9)   # achieved: equal
    # more sampled times (the running min counts evaluated samples only) but less work: here 493
    # samples and 1507 kernel calls against 343 and 2058 (the fresh evaluations above excluded)
    assert work_lazy < work_eager


def test_joint_strip_distance_equals_the_whole_mesh_distance(flexible, monkeypatch):
    """The joint-strip tier (_strip_distance: deformed strips along the joint, rest bounds from rigid
    hulls) against the deformed whole meshes, sector–sector pairs at near-contact flexible states,
    symmetric (the image path) and perturbed; and a pose where the rest of S1 comes within the strip
    distance of S2 falls back to the whole meshes."""
    import coal

    model, full, cg = flexible
    rng = np.random.default_rng(7)
    ss = [k for k, p in enumerate(model.pairs) if p.other >= 0]
    worst, taken = 0.0, 0
    for n in range(8):
        q = rng.uniform(0.0, 0.05) * rng.standard_normal(48)
        R, p, Q = _symmetric_state(cg, rng.uniform(0.0, 0.1), rng.uniform(0.0, 0.03), rng.uniform(-0.01, 0.01), q, rng,
                                   0.0 if n % 2 else 1e-4)
        n0 = model.counters["strip"] + full.counters["strip"]
        a = distances_detailed(model, R, p, np.zeros(3), modal_amplitudes=Q, exact_pairs=True, only=ss)
        b = distances_detailed(full, R, p, np.zeros(3), modal_amplitudes=Q, exact_pairs=True, only=ss)
        taken += model.counters["strip"] + full.counters["strip"] - n0
        with monkeypatch.context() as m:
            m.setattr(D, "_strip_distance", lambda *args, **kw: None)
            ref = distances_detailed(full, R, p, np.zeros(3), modal_amplitudes=Q, exact_pairs=True, only=ss)
            ref_sym = distances_detailed(model, R, p, np.zeros(3), modal_amplitudes=Q, exact_pairs=True, only=ss)
        worst = max(worst, float(np.abs(b.d[ss] - ref.d[ss]).max()), float(np.abs(a.d[ss] - ref_sym.d[ss]).max()))
        assert np.all(a.exact[ss] == ref_sym.exact[ss]) and np.all(b.exact[ss])
    assert taken >= 8 and worst <= 1e-14   # achieved 8e-16 m (the same coal distance on fewer triangles)
    # S2 pushed into the middle of S1: the rest of S1 is within the strips' distance, no shortcut
    R, p, Q = _symmetric_state(cg, 0.0, 0.0, 0.0, np.zeros(48))
    p2 = p.copy()
    p2[1] = p[1] + 0.6 * (p[0] - p[1])
    tf = [coal.Transform3s(R[k], p2[k]) for k in range(3)]
    disp = [D._Deformation(full, k, Q[k]) for k in range(3)]
    assert D._strip_distance(full, 0, 1, tf[0], tf[1], disp, None) is None
    assert D._strip_distance(full, 0, 1, coal.Transform3s(R[0], p[0]), coal.Transform3s(R[1], p[1]), disp, None) \
        is not None


def test_banded_bound_skipped_below_the_witness_upper_bound_changes_nothing(case, flexible, monkeypatch):
    """A sector pair's banded bound is skipped when the two vertices kept from its last exact distance
    are nearer than the refine band (_witness_upper_bound: points of the meshes, so an upper bound of
    their distance): over a separation from near contact, symmetric and not, every value, witness and
    flag is the one computed with the banded bound each time, and the kept vertices' distance is never
    below the exact distance."""
    base, _, cg = flexible
    rng = np.random.default_rng(9)
    q = 0.01 * rng.standard_normal(48)
    states = [_symmetric_state(cg, lift, 0.2 * lift, 0.0, q * (1 + lift), rng, 0.0 if n % 3 else 1e-4)
              for n, lift in enumerate(np.linspace(0.0, 0.12, 13))]
    ss = [k for k, p in enumerate(base.pairs) if p.other >= 0]
    for symmetry in (True, False):
        # (fresh models: no witnesses kept from other tests)
        model, ref = (ClearanceModel.from_case(case, base.vertices, base.faces, modes=base.modes, symmetry=symmetry)
                      for _ in range(2))
        calls, gap = [0, 0], math.inf
        banded = D.banded_bound

        def counted(*args, **kw):
            calls[args[0] is model] += 1
            return banded(*args, **kw)

        with monkeypatch.context() as m:
            m.setattr(D, "banded_bound", counted)
            for R, p, Q in states:
                for k in ss:
                    i, j = model.pairs[k].sector, model.pairs[k].other
                    if (i, j) in model._witness_vertices:
                        disp = [D._Deformation(model, s, Q[s]) for s in range(3)]
                        ub = D._witness_upper_bound(model, i, j, R, p, disp)
                        exact = distances_detailed(ref, R, p, np.zeros(3), modal_amplitudes=Q, exact_pairs=True,
                                                   only=[k], vehicle_R=np.eye(3)).d[k]
                        gap = min(gap, ub - exact)
                a = distances_detailed(model, R, p, np.zeros(3), modal_amplitudes=Q, only=ss)
                with monkeypatch.context() as m2:
                    m2.setattr(D, "_witness_upper_bound", lambda *args: math.inf)
                    b = distances_detailed(ref, R, p, np.zeros(3), modal_amplitudes=Q, only=ss)
                for name in D.PairDistances._fields:
                    assert np.array_equal(getattr(a, name)[ss], getattr(b, name)[ss], equal_nan=True), name
        skipped = calls[0] - calls[1]
        assert skipped >= 10, calls    # achieved: 20 of 23 banded bounds skipped (symmetric), 36 of 39 (not)
        assert gap >= -1e-12, gap      # a bound (achieved: ≥ 2.5e-4 m above the exact distance)


@pytest.mark.parametrize("name", sorted(builtin_cases()))
def test_coal_path_brackets_the_exact_field_on_every_builtin_case(name):
    """vehicle='coal' (sector BVH against circumscribed polygonal coal.Convex) against the exact field
    (default), sector–payload and sector–booster, at poses from seated to far: the coal value is a
    lower bound, within the polygon sagitta (+ GJK error) of the exact one."""
    case = load_case(name)
    verts, faces, cg = sector_meshes_from_case(case)
    exact = ClearanceModel.from_case(case, verts, faces, sector_pairs=False)
    viacoal = ClearanceModel.from_case(case, verts, faces, sector_pairs=False, vehicle="coal")
    sag = max(v.sagitta for v in viacoal._coal_vehicle.values())
    er = np.array([sector_axes(s)[0] for s in SECTORS])
    et = np.array([sector_axes(s)[1] for s in SECTORS])
    worst = 0.0
    for lift, out, tilt in [(0.01, 0.0, 0.0), (0.05, 0.02, 0.01), (0.3, 0.1, -0.02), (1.0, 0.5, 0.1),
                            (0.02, -0.1, -0.04)]:
        R = np.array([rot(et[k], tilt) for k in range(3)])
        p = cg + out * er + np.array([0.0, 0.0, lift])
        a = distances_detailed(exact, R, p, np.zeros(3), far_tol=exact.tol)
        b = distances_detailed(viacoal, R, p, np.zeros(3))
        pos = a.d > 1e-4                       # coal measures no depth
        assert np.all(b.d[pos] <= a.d[pos] + 1e-6)
        worst = max(worst, float((a.d[pos] - b.d[pos]).max()))
        assert np.all(b.d[~pos] <= 1e-6)
    # achieved: the coal value is below the exact one by at most 0.0425 mm, the sagitta is 0.048 mm
    assert worst <= sag + 1e-6
