"""Clearance kernels (plfsep_mb.clearance.certify): exact distances against brute force, a metamorphic
check, certified recontact times (also for a pass-through a sampler would miss), and flexibility."""

import math

import numpy as np
import pytest

from plfsep_mb.inputs.case import load_case
from plfsep_mb.clearance import (ClearanceModel, RevolutionBody, State, booster_body, certify, distances,
                                 distances_detailed, elastic_bound, mesh_revolution_distance,
                                 modal_energy_envelope, payload_body, revolution_sd, sector_meshes_from_case)
from plfsep_mb.physics.geometry import SECTOR_SPANS, SECTORS, envelope_from_case, profile_from_case, sector_axes, sector_mesh

coal = pytest.importorskip("coal")


# ---------------------------------------------------------------------------------------------
# Brute force: Ericson, Real-Time Collision Detection (2005), §5.1.5 ClosestPtPointTriangle and
# §5.1.9 ClosestPtSegmentSegment, written out here independently of the code under test.


def closest_pt_point_triangle(p, a, b, c):
    ab, ac, ap = b - a, c - a, p - a
    d1, d2 = ab @ ap, ac @ ap
    if d1 <= 0 and d2 <= 0:
        return a
    bp = p - b
    d3, d4 = ab @ bp, ac @ bp
    if d3 >= 0 and d4 <= d3:
        return b
    vc = d1 * d4 - d3 * d2
    if vc <= 0 and d1 >= 0 and d3 <= 0:
        return a + d1 / (d1 - d3) * ab
    cp = p - c
    d5, d6 = ab @ cp, ac @ cp
    if d6 >= 0 and d5 <= d6:
        return c
    vb = d5 * d2 - d1 * d6
    if vb <= 0 and d2 >= 0 and d6 <= 0:
        return a + d2 / (d2 - d6) * ac
    va = d3 * d6 - d5 * d4
    if va <= 0 and (d4 - d3) >= 0 and (d5 - d6) >= 0:
        return b + (d4 - d3) / ((d4 - d3) + (d5 - d6)) * (c - b)
    denom = 1.0 / (va + vb + vc)
    return a + ab * (vb * denom) + ac * (vc * denom)


def segment_segment_distance(p1, q1, p2, q2):
    d1, d2, r = q1 - p1, q2 - p2, p1 - p2
    a, e, f = d1 @ d1, d2 @ d2, d2 @ r
    if a <= 1e-300 and e <= 1e-300:
        return np.linalg.norm(r)
    if a <= 1e-300:
        s, t = 0.0, np.clip(f / e, 0, 1)
    else:
        c = d1 @ r
        if e <= 1e-300:
            t, s = 0.0, np.clip(-c / a, 0, 1)
        else:
            b = d1 @ d2
            den = a * e - b * b
            s = np.clip((b * f - c * e) / den, 0, 1) if den != 0 else 0.0
            t = (b * s + f) / e
            if t < 0:
                t, s = 0.0, np.clip(-c / a, 0, 1)
            elif t > 1:
                t, s = 1.0, np.clip((b - c) / a, 0, 1)
    return np.linalg.norm((p1 + d1 * s) - (p2 + d2 * t))


def segment_triangle_distance(p, q, tri):
    """Separated segment and triangle: the minimum is on an edge pair or at a segment end."""
    a, b, c = tri
    best = min(segment_segment_distance(p, q, u, v) for u, v in ((a, b), (b, c), (c, a)))
    for x in (p, q):
        best = min(best, np.linalg.norm(x - closest_pt_point_triangle(x, a, b, c)))
    return best


def triangle_triangle_distance(t1, t2):
    """Separated triangles: the minimum is on an edge pair or at a vertex against the other face."""
    best = min(segment_segment_distance(t1[i], t1[(i + 1) % 3], t2[j], t2[(j + 1) % 3])
               for i in range(3) for j in range(3))
    for p in t1:
        best = min(best, np.linalg.norm(p - closest_pt_point_triangle(p, *t2)))
    for p in t2:
        best = min(best, np.linalg.norm(p - closest_pt_point_triangle(p, *t1)))
    return best


def rot(axis, angle):
    """Rodrigues: R = I + sin θ K + (1 - cos θ) K²."""
    k = np.asarray(axis, float) / np.linalg.norm(axis)
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + math.sin(angle) * K + (1 - math.cos(angle)) * K @ K


@pytest.fixture(scope="module")
def case():
    return load_case("titan4-flight")


@pytest.fixture(scope="module")
def profile(case):
    return profile_from_case(case)


# ---------------------------------------------------------------------------------------------
# Exactness


def test_mesh_to_cylinder_matches_brute_force_axis_to_triangle(profile):
    # A solid cylinder radius a contains nothing farther than a from its axis and its lateral surface
    # lies at exactly a, so for a mesh whose nearest point faces the lateral surface (mesh outside
    # ρ = a, within the cylinder's height) the distance is min over triangles of dist(axis, T) - a.
    # Brute force: Ericson's segment–triangle distance per triangle (a long axis segment).
    v, f = sector_mesh(profile, SECTOR_SPANS["S1"], 5, 7)
    R = rot([0.3, -0.2, 1.0], 0.4) @ rot([1, 0, 0], 0.05)
    X = v @ R.T + np.array([4.2, -1.5, -60.0])
    a = 1.1
    body = booster_body(a, 100.0)              # −100 ≤ z ≤ 0; the mesh lies within −62 … −42
    assert np.all(np.hypot(X[:, 0], X[:, 1]) > a + 0.2)
    p, q = np.array([0, 0, -100.0]), np.array([0, 0, 0.0])
    brute = min(segment_triangle_distance(p, q, X[t]) for t in f) - a
    lo, hi, w_m, w_b = mesh_revolution_distance(body, X, f, tol=1e-9)
    assert lo == pytest.approx(brute, abs=1e-6)
    assert hi - lo <= 1e-9
    assert np.linalg.norm(w_m - w_b) == pytest.approx(hi, abs=1e-9)
    # and coal's BVH against its exact Cylinder primitive agrees (the library the pairs rely on)
    bvh = coal.BVHModelOBBRSS()
    bvh.beginModel(len(f), len(X))
    bvh.addVertices(X)
    bvh.addTriangles(f)
    bvh.endModel()
    req = coal.DistanceRequest()
    req.gjk_tolerance = 1e-10
    d_coal = coal.distance(bvh, coal.Transform3s(), coal.Cylinder(a, 100.0),
                           coal.Transform3s(np.eye(3), np.array([0, 0, -50.0])), req, coal.DistanceResult())
    assert d_coal == pytest.approx(brute, abs=1e-6)


def _polytope(body: RevolutionBody, n: int, circumscribed: bool):
    """Convex polytope of a solid of revolution: n-gon rings at each chain point, inscribed (vertices
    on the circles: inside the solid) or circumscribed (radius r / cos(π/n): contains the solid)."""
    scale = 1.0 / math.cos(math.pi / n) if circumscribed else 1.0
    t = (np.arange(n) + 0.5) * 2 * math.pi / n
    pts = []
    for r, z in body.chain:
        if r == 0:
            pts.append([0.0, 0.0, z])
        else:
            pts.extend(np.stack([r * scale * np.cos(t), r * scale * np.sin(t), np.full(n, z)], 1))
    from plfsep_mb.physics.geometry import coal_convex
    return coal_convex(np.array(pts))


@pytest.mark.parametrize("tilt_deg", [0.0, -6.0, 1.5])
def test_payload_distance_is_bracketed_by_coal_on_inscribed_and_circumscribed_polytopes(case, profile, tilt_deg):
    # inscribed polytope ⊂ envelope ⊂ circumscribed polytope, so
    # d(mesh, circumscribed) ≤ d(mesh, envelope) ≤ d(mesh, inscribed) (distance is monotone in the set).
    # Tilting the sector about its c.g. brings the nose (witness on the cone) or the base in.
    env = envelope_from_case(case)
    body = payload_body(env.radius, env.cylinder_length, env.cone_length, env.tip_radius)
    v, f = sector_mesh(profile, SECTOR_SPANS["S1"], 8, 16)
    _, et, _ = sector_axes("S1")
    cg = v.mean(0)
    X = (v - cg) @ rot(et, math.radians(tilt_deg)).T + cg
    lo, hi, _, w_b = mesh_revolution_distance(body, X, f, tol=1e-9)
    bvh = coal.BVHModelOBBRSS()
    bvh.beginModel(len(f), len(X))
    bvh.addVertices(X)
    bvh.addTriangles(f)
    bvh.endModel()
    req = coal.DistanceRequest()
    req.gjk_tolerance = 1e-10
    I = coal.Transform3s()
    d_out = coal.distance(bvh, I, _polytope(body, 720, True), I, req, coal.DistanceResult())
    d_in = coal.distance(bvh, I, _polytope(body, 720, False), I, req, coal.DistanceResult())
    assert lo > 0  # separated: coal's signed distance means the same thing only then
    assert d_out - 1e-6 <= lo <= hi <= d_in + 1e-6
    assert d_in - d_out < 2e-4  # the bracket is tight, so the check has teeth


def _two_sectors(profile, n_theta, n_s):
    """Meshes of S1 and S2: body-frame vertices (origin at the vertex mean), faces, those means."""
    vs, fs, cgs = [], [], []
    for s in ("S1", "S2"):
        v, f = sector_mesh(profile, SECTOR_SPANS[s], n_theta, n_s)
        cgs.append(v.mean(0))
        vs.append(v - cgs[-1])
        fs.append(f)
    return vs, fs, cgs


def test_sector_sector_coal_matches_brute_force_triangle_pairs(profile):
    # Two coarse neighbouring sectors pushed apart (in the refine band → exact BVH–BVH distance);
    # brute force = min over triangle pairs of Ericson's triangle–triangle distance.
    vs, fs, cgs = _two_sectors(profile, 3, 4)
    model = ClearanceModel(("S1", "S2"), vs, fs, [], required_clearance=0.025)
    R = np.array([rot([0, 0, 1], 0.004), rot([1, 1, 0], -0.003)])
    p = np.array(cgs) + 0.02 * np.array([sector_axes("S1")[0], sector_axes("S2")[0]])
    r = distances_detailed(model, R, p, np.zeros(3))
    assert r.exact[0] and 0 < r.d[0] < model.refine_band
    W = [vs[i] @ R[i].T + p[i] for i in range(2)]
    brute = min(triangle_triangle_distance(W[0][t1], W[1][t2]) for t1 in fs[0] for t2 in fs[1])
    assert r.d[0] == pytest.approx(brute, abs=1e-6)


def test_signed_distance_inside_is_minus_depth():
    # a point on the axis at mid-height of a cylinder of radius 1, height 10 is 1 from its surface
    body = booster_body(1.0, 10.0)
    sd, g, near = revolution_sd(body, np.array([[0.0, 0.0, -5.0], [0.5, 0.0, -0.2], [3.0, 0.0, 1.0]]))
    assert sd == pytest.approx([-1.0, -0.2, math.hypot(2.0, 1.0)])
    assert g[1] == pytest.approx([0, 0, 1]) and near[2] == pytest.approx([1.0, 0.0, 0.0])


# ---------------------------------------------------------------------------------------------
# Metamorphic


def _one_sector_model(case, sector="S1", radius_delta=0.0, n_theta=24, n_s=60, modes=None):
    env = envelope_from_case(case)
    v, f = sector_mesh(profile_from_case(case), SECTOR_SPANS[sector], n_theta, n_s)
    cg = v.mean(0)
    body = payload_body(env.radius + radius_delta, env.cylinder_length, env.cone_length, env.tip_radius)
    model = ClearanceModel((sector,), [v - cg], [f], [body], case.vehicle.required_clearance,
                           modes=None if modes is None else [modes])
    return model, cg


def test_enlarging_envelope_radius_by_delta_shrinks_min_clearance_by_delta(case):
    # Metamorphic relation (issue 6): where the nearest point faces the envelope's cylindrical surface,
    # whose signed distance is ρ - a, a → a + δ lowers the distance by exactly δ. A waisted sector
    # panel, r(z) = R - 0.1 sin(π z / 9) on 0 ≤ z ≤ 9 m, has its nearest point at mid-height, well
    # inside the envelope cylinder (0 ≤ z ≤ 9.5 m); it dives in and back out along -e_r,
    # p(t) = p0 - 0.1 sin(π t) e_r, and the min clearance is the certified one over the trajectory.
    from plfsep_mb.physics.geometry import revolution_mesh

    env = envelope_from_case(case)
    z = np.linspace(0.0, 9.0, 31)
    v, f = revolution_mesh(case.fairing.diameter / 2 - 0.1 * np.sin(np.pi * z / 9.0), z, SECTOR_SPANS["S1"], 24)
    cg = v.mean(0)
    er, _, _ = sector_axes("S1")
    delta = 0.02
    results = []
    for dd in (0.0, delta):
        body = payload_body(env.radius + dd, env.cylinder_length, env.cone_length, env.tip_radius)
        model = ClearanceModel(("S1",), [v - cg], [f], [body], case.vehicle.required_clearance)

        def state(t):
            return State(np.eye(3)[None], (cg - 0.1 * math.sin(math.pi * t) * er)[None], np.zeros(3))

        results.append(certify(model, state, 0.0, 1.0, 0.1 * math.pi, dt=0.05, d_tol=1e-4))
    base, bigger = results
    assert not base.recontact and not bigger.recontact
    assert base.min_m - bigger.min_m == pytest.approx(delta, abs=1e-3)
    assert base.summary()["time_s"] == pytest.approx(0.5, abs=0.02)
    w_s, w_b = bigger.witness()
    assert 1.0 < w_b[2] < env.cylinder_length - 1.0                              # on the cylindrical part
    assert math.hypot(w_b[0], w_b[1]) == pytest.approx(env.radius + delta, abs=1e-9)


# ---------------------------------------------------------------------------------------------
# Certified recontact between samples


def test_sector_moving_toward_envelope_recontacts_at_analytic_time(case):
    # An odd number of facets puts a flat facet on the sector's mid-plane, its centre line at radius
    # R cos(Δ/2) (Δ = 120°/n); translated along -e_r at speed v, that line moves straight at the axis
    # while every other facet approaches more slowly, so d(t) = R cos(Δ/2) - a - v t and the required
    # clearance c is reached at t* = (R cos(Δ/2) - a - c)/v.
    n = 23
    model, cg = _one_sector_model(case, n_theta=n)
    er, _, _ = sector_axes("S1")
    R, a, c = case.fairing.diameter / 2, case.vehicle.payload_envelope_diameter / 2, case.vehicle.required_clearance
    v = 0.8
    t_star = (R * math.cos(math.radians(120 / n) / 2) - a - c) / v

    def state(t):
        return State(np.eye(3)[None], (cg - v * t * er)[None], np.zeros(3))

    res = certify(model, state, 0.0, 1.0, v, dt=0.1)
    assert res.recontact and res.pair_confirmed[0]
    assert res.recontact_time == pytest.approx(t_star, abs=1e-3)
    assert res.summary()["recontact"] is True


def test_fast_pass_through_between_samples_is_not_missed(case):
    # A 0.2-m plate crosses the whole envelope at 100 m/s along -x between two samples 1 s apart: both
    # samples are 47.7 m away, so a sampler sees nothing. Its nearest point to the axis is its centre
    # line, d(t) = x0 - v t - a while x > a, so recontact at t* = (x0 - a - c)/v.
    env = envelope_from_case(case)
    body = payload_body(env.radius, env.cylinder_length, env.cone_length, env.tip_radius)
    plate = np.array([[0, -0.1, -0.1], [0, 0.1, -0.1], [0, 0.1, 0.1], [0, -0.1, 0.1]], float)
    model = ClearanceModel(("plate",), [plate], [np.array([[0, 1, 2], [0, 2, 3]])], [body], 0.025)
    x0, v = 50.0, 100.0

    def state(t):
        return State(np.eye(3)[None], np.array([[x0 - v * t, 0.0, 5.0]]), np.zeros(3))

    naive = [distances(model, *(lambda s: (s.sector_R, s.sector_p, s.vehicle_p))(state(t)))[0][0] for t in (0.0, 1.0)]
    assert min(naive) > 40.0
    res = certify(model, state, 0.0, 1.0, v, dt=1.0)
    assert res.recontact and res.pair_confirmed[0]
    assert res.recontact_time == pytest.approx((x0 - env.radius - 0.025) / v, abs=1e-3)
    assert res.evaluations < 200


def test_free_flight_check_ends_when_sectors_are_out_of_reach(case):
    # Sectors leave at 5.6 m/s with a 19 deg/s pitch while the vehicle accelerates at 1.5 g0: nothing
    # comes back, every pair retires before t_end, the payload pairs' min is the initial gap.
    verts, faces, cg = sector_meshes_from_case(case, 12, 30)
    model = ClearanceModel.from_case(case, verts, faces)
    a = 1.5 * 9.80665
    er = np.array([sector_axes(s)[0] for s in SECTORS])
    w = math.radians(19.0) * np.array([sector_axes(s)[1] for s in SECTORS])

    def state(t):
        return State(np.array([rot(wi, np.linalg.norm(wi) * t) for wi in w]), cg + 5.6 * er * t,
                     np.array([0, 0, 0.5 * a * t * t]), sector_v=5.6 * er - np.array([0, 0, a * t]))

    res = certify(model, state, 0.0, 3.0, lambda ta, tb: 5.6 + a * tb + np.linalg.norm(w[0]) * model.r_max,
                  dt=0.02, relative_acceleration=[0, 0, -a])
    assert not res.recontact
    assert res.end_reason == "all pairs out of reach" and res.end_time < 3.0
    k = model.pair_names.index("S1-payload")
    d0 = distances(model, np.tile(np.eye(3), (3, 1, 1)), cg, np.zeros(3))[0][k]
    assert res.pair_min[k] == pytest.approx(d0, abs=1e-6)
    assert np.all(res.pair_lower_bound[np.isfinite(res.pair_lower_bound)] > 0.2)
    # attached pairs (sector–sector at the joints, sector–booster at the base) only arm once clear
    for name in ("S1-S2", "S1-booster"):
        j = model.pair_names.index(name)
        assert res.opened_time[j] > 0 and not res.pair_recontact[j]


# ---------------------------------------------------------------------------------------------
# Flexibility


def _breathing(verts_body, cg, amplitude_shape):
    """Inward radial 'breathing' mode at the vertices (V, 3, 1): φ = -e_ρ f(z), body = world axes."""
    x = verts_body + cg
    rho = np.hypot(x[:, 0], x[:, 1])
    inv = np.divide(1.0, rho, out=np.zeros_like(rho), where=rho > 0)   # the tip stays put
    e = np.stack([x[:, 0] * inv, x[:, 1] * inv, np.zeros(len(x))], 1)
    return (-e * amplitude_shape(x[:, 2])[:, None])[:, :, None]


def test_breathing_deformation_reduces_clearance_by_the_deflection_at_the_witness(case):
    # With the vertices moved radially inward by u(z) = A f(z), the facet points nearest the envelope
    # move inward by u(z) cos(Δ/2) (mean of their corners' radial moves), so d_on ≈ d_off - |u(witness)|.
    def shape(z):
        return 0.5 + 0.5 * z / 17.0

    model0, cg = _one_sector_model(case)
    modes = _breathing(model0.vertices[0], cg, shape)
    model, _ = _one_sector_model(case, modes=modes)
    A = 0.26
    Rs, ps = np.eye(3)[None], cg[None]
    off = distances_detailed(model, Rs, ps, np.zeros(3), far_tol=model.tol)
    on = distances_detailed(model, Rs, ps, np.zeros(3), modal_amplitudes=[[A]])
    assert on.exact[0] and on.margin[0] == 0.0  # within 3x the required clearance → exact deformed geometry
    u_w = A * shape(on.witness_sector[0, 2])
    assert off.d[0] - on.d[0] == pytest.approx(u_w, rel=0.10)
    assert on.d[0] < off.d[0] - 0.05
    # the same through explicit vertex displacements (the BVH-free path), and the bound is sound
    direct = distances(model, Rs, ps, np.zeros(3), [modes[:, :, 0] * A])[0]
    assert direct[0] == pytest.approx(on.d[0], abs=1e-9)
    bound = distances_detailed(model, Rs, ps, np.zeros(3), modal_amplitudes=[[A]], elastic="bound")
    assert bound.margin[0] == pytest.approx(elastic_bound(model.phi_max[0], [A]))
    assert bound.d[0] <= on.d[0]


def test_certified_check_of_a_vibrating_sector_finds_the_deepest_breathing_instant(case):
    # Q(t) = A sin(Ω t): the clearance is smallest at Ω t = π/2 (the static deformed distance); the
    # point speed is bounded by |Q̇| max|φ| = A Ω max f (the rigid sector is at rest).
    def shape(z):
        return 0.5 + 0.5 * z / 17.0

    model0, cg = _one_sector_model(case, n_theta=12, n_s=30)
    modes = _breathing(model0.vertices[0], cg, shape)
    model, _ = _one_sector_model(case, n_theta=12, n_s=30, modes=modes)
    A, W = 0.26, 2 * math.pi * 5.0
    Rs, ps = np.eye(3)[None], cg[None]
    static = distances_detailed(model, Rs, ps, np.zeros(3), modal_amplitudes=[[A]]).d[0]
    res = certify(model, lambda t: State(Rs, ps, np.zeros(3), modal_amplitudes=[[A * math.sin(W * t)]]),
                  0.0, 0.1, A * W * model.phi_max[0][0], dt=0.01, d_tol=1e-3)
    assert res.pair_min[0] == pytest.approx(static, abs=2e-4)
    assert res.pair_min_time[0] == pytest.approx(0.05, abs=2e-3)
    assert res.pair_lower_bound[0] <= res.pair_min[0] and not res.recontact


def _lifting_off_the_booster(case, height):
    """S1 seated on the booster top (its base ring on the booster's top edge) and lifted straight up
    by height(t) (m): the clearance is height(t) exactly. Returns (model, state_at)."""
    env = envelope_from_case(case)
    v, f = sector_mesh(profile_from_case(case), SECTOR_SPANS["S1"], 12, 30)
    cg = v.mean(0)
    model = ClearanceModel(("S1",), [v - cg], [f], [booster_body(env.booster_radius, env.booster_length)],
                           case.vehicle.required_clearance)
    return model, lambda t: State(np.eye(3)[None], (cg + [0.0, 0.0, height(t)])[None], np.zeros(3))


@pytest.mark.parametrize("wiggle", [0.0004, 0.06])
def test_an_attached_pair_is_watched_from_a_decrease_of_more_than_d_tol(case, wiggle):
    # Lift-off at 0.5 m/s with a superposed oscillation h = 0.5 t + w (1 - cos(2 pi t / T)).
    # w = 0.4 mm, T = 4 ms: the clearance dips by at most ~0.3 mm (< d_tol = 1 mm) on its way up: no
    # approach, no watched min. w = 60 mm, T = 0.1 s: after arming (50 mm) it rises to 145.5 mm at
    # t = 0.0521 s and comes back to a local min of 49.5 mm at t = 0.0979 s (h' = 0 where
    # sin(2 pi t / T) = -0.5 T / (2 pi w)), which is the reported min.
    period = 0.004 if wiggle < 0.001 else 0.1

    def height(t):
        return 0.5 * t + wiggle * (1.0 - math.cos(2.0 * math.pi * t / period))

    model, state_at = _lifting_off_the_booster(case, height)
    vmax = 0.5 + wiggle * 2.0 * math.pi / period
    res = certify(model, state_at, 0.0, 0.2 if wiggle < 0.001 else 0.12, 1.01 * vmax, dt=0.01, d_tol=1e-3)
    assert not res.recontact and res.opened_time[0] > 0.0
    if wiggle < 0.001:
        assert np.isnan(res.watch_time[0]) and np.isnan(res.pair_min[0])
    else:
        ts = np.linspace(0.06, 0.12, 60001)
        h = np.array([height(t) for t in ts])
        assert res.watch_time[0] < 0.0979
        assert res.pair_min[0] == pytest.approx(h.min(), abs=1e-3)
        assert res.pair_min_time[0] == pytest.approx(ts[np.argmin(h)], abs=2e-3)
        assert res.pair_lower_bound[0] <= res.pair_min[0]


def test_small_deflection_far_from_contact_is_exact_and_the_margin_bounds_it(case):
    # A uniform 10 mm inward breathing far from contact: 'auto' measures the deformed vertices (they
    # cost no more than the margin), 'bound' subtracts the 10 mm margin from the rigid distance.
    model0, cg = _one_sector_model(case)
    modes = _breathing(model0.vertices[0], cg, lambda z: np.ones_like(z))
    model, _ = _one_sector_model(case, modes=modes)
    args = (model, np.eye(3)[None], cg[None], np.zeros(3))
    r = distances_detailed(*args, modal_amplitudes=[[0.01]], far_tol=model.tol)
    b = distances_detailed(*args, modal_amplitudes=[[0.01]], elastic="bound", far_tol=model.tol)
    rigid = distances_detailed(*args, far_tol=model.tol)
    assert r.exact[0] and r.margin[0] == 0.0 and r.d[0] >= model.refine_band
    assert not b.exact[0] and b.margin[0] == pytest.approx(0.01)
    assert b.d[0] == pytest.approx(rigid.d[0] - 0.01, abs=1e-9)
    # the facets nearest the envelope move inward by ~10 mm (their corners' mean radial move)
    assert b.d[0] <= r.d[0] == pytest.approx(rigid.d[0] - 0.01, abs=5e-4)


def test_replaced_bvh_equals_a_fresh_bvh_of_the_deformed_sectors(profile):
    vs, fs, cgs = _two_sectors(profile, 6, 10)
    rng = np.random.default_rng(6)
    u = [0.01 * rng.standard_normal(v.shape) for v in vs]
    p = np.array(cgs) + 0.03 * np.array([sector_axes("S1")[0], sector_axes("S2")[0]])
    R = np.tile(np.eye(3), (2, 1, 1))
    replaced = distances(ClearanceModel(("S1", "S2"), vs, fs, [], 0.025), R, p, np.zeros(3), u)[0]
    fresh = distances(ClearanceModel(("S1", "S2"), [v + du for v, du in zip(vs, u)], fs, [], 0.025), R, p,
                      np.zeros(3))[0]
    assert replaced[0] == pytest.approx(fresh[0], abs=1e-12)


def test_banded_bound_is_a_tight_lower_bound_when_the_nose_vibrates(profile):
    # Two neighbouring sectors moved out by 40 mm and pitched nose-out by 2 deg about the base centre
    # (as after release: the base edges are the closest); the deformation grows with height to 60 mm
    # at the tip (a vibrating nose), 1 mm at the base. Lower bound: min over band pairs of the rigid
    # distance less the bands' largest displacements (a deformed band point lies within it).
    import coal
    from scipy.spatial.transform import Rotation
    from plfsep_mb.clearance import banded_bound
    vs, fs, cgs = _two_sectors(profile, 12, 30)
    height = profile.height
    rng = np.random.default_rng(2)
    u = [(0.001 + 0.059 * ((v[:, 2] + c[2]) / height) ** 4)[:, None] * rng.uniform(-1, 1, v.shape)
         for v, c in zip(vs, cgs)]
    axes = [sector_axes(s) for s in ("S1", "S2")]
    R = np.stack([Rotation.from_rotvec(math.radians(2.0) * ax[1]).as_matrix() for ax in axes])
    p = np.stack([R[k] @ cgs[k] + 0.04 * axes[k][0] for k in range(2)])
    model = ClearanceModel(("S1", "S2"), vs, fs, [], 0.025)
    deformed = ClearanceModel(("S1", "S2"), [v + du for v, du in zip(vs, u)], fs, [], 0.025)
    exact_def = distances(deformed, R, p, np.zeros(3))[0][0]
    exact_rigid = distances(model, R, p, np.zeros(3))[0][0]
    tf = [coal.Transform3s(R[k], p[k]) for k in range(2)]
    lb, _, _, m = banded_bound(model, 0, 1, tf[0], tf[1], u[0], u[1])
    global_lb = exact_rigid - sum(float(np.linalg.norm(x, axis=1).max()) for x in u)
    assert global_lb < lb <= exact_def
    assert exact_def - lb < 0.01 < exact_def - global_lb      # the base, not the nose, sets the margin
    assert m < 0.01
    # undeformed, it is the exact distance (min over the band pairs)
    assert banded_bound(model, 0, 1, tf[0], tf[1], None, None)[0] == pytest.approx(exact_rigid, abs=1e-9)
    # and it is what elastic='bound' reports for the pair
    r = distances_detailed(model, R, p, np.zeros(3), u, elastic="bound", exact_pairs=True)
    assert r.d[0] == pytest.approx(lb, abs=1e-12) and not r.exact[0]


@pytest.mark.parametrize("scale_r, dz", [(0.95, 0.0), (0.9, 0.2), (0.97, -0.3)])
def test_banded_bound_of_nested_sectors_is_the_min_over_all_band_pairs(profile, scale_r, dz):
    # A sector and a radially shrunk copy nested inside it (concave pair: the band pair with the
    # smallest hull bound is not the closest one). Rigid, the banded bound must equal the exact BVH
    # distance (min over all band pairs), and elastic='bound' must never exceed it.
    import coal
    from plfsep_mb.clearance import banded_bound
    v, f = sector_mesh(profile, SECTOR_SPANS["S1"], 12, 30)
    w = v.copy()
    w[:, :2] *= scale_r
    w[:, 2] += dz
    cgs = [v.mean(0), w.mean(0)]
    model = ClearanceModel(("A", "B"), [v - cgs[0], w - cgs[1]], [f, f], [], 0.025)
    R, p = np.stack([np.eye(3)] * 2), np.stack(cgs)
    tf = [coal.Transform3s(R[k], p[k]) for k in range(2)]
    exact = distances(model, R, p, np.zeros(3), exact_pairs=True)[0][0]
    assert banded_bound(model, 0, 1, tf[0], tf[1], None, None)[0] == pytest.approx(exact, abs=1e-9)
    r = distances_detailed(model, R, p, np.zeros(3), elastic="bound", exact_pairs=True)
    assert r.d[0] <= exact + 1e-9


def test_modal_energy_envelope_bounds_a_damped_oscillator():
    # q(t) = e^{-ζΩt}(q0 cos Ωd t + (q̇0 + ζΩ q0)/Ωd sin Ωd t), Ωd = Ω√(1-ζ²) (damped free vibration)
    W, z, q0, v0 = 2 * math.pi * 40, 0.02, 0.003, -1.1
    amp, rate = modal_energy_envelope(q0, v0, W)
    t = np.linspace(0, 0.2, 20001)
    wd = W * math.sqrt(1 - z * z)
    q = np.exp(-z * W * t) * (q0 * np.cos(wd * t) + (v0 + z * W * q0) / wd * np.sin(wd * t))
    qd = np.gradient(q, t)
    assert np.abs(q).max() <= amp and np.abs(qd).max() <= rate * 1.001
    assert np.abs(q).max() > 0.9 * amp  # tight for light damping
