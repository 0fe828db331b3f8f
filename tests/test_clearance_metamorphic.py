"""Metamorphic tests of the clearance check (issue 15): offsetting the payload envelope outward by d
lowers the payload-pair minimum by d; raising the booster top by d lowers the sector–booster
minimum by at most d, and by d where the witness is on the top face; relabelling a failure case
(the dud joint moved from J2 to J3) permutes the pair results."""

from __future__ import annotations

import math
import textwrap

import numpy as np
import pytest

from plfsep_mb.clearance import ClearanceModel, RevolutionBody, distances_detailed, sector_meshes_from_case
from plfsep_mb.clearance.geometry import booster_body, payload_body
from plfsep_mb.inputs.case import builtin_cases, load_case
from plfsep_mb.physics.geometry import SECTORS, envelope_from_case, sector_axes


def rot(axis, angle):
    axis = np.asarray(axis, dtype=float) / np.linalg.norm(axis)
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + math.sin(angle) * K + (1 - math.cos(angle)) * K @ K


def offset_chain(chain: np.ndarray, d: float, n_arc: int = 512) -> np.ndarray:
    """The meridian chain of the solid offset outward by d (Minkowski sum with a ball): every edge moved
    by d along its outward normal, joined at each convex corner by an arc of radius d about the corner
    (n_arc chords: inscribed, so the polygon is inside the true offset by at most d (1 - cos(Δ/2n))
    ≤ 2e-7 m for d = 0.05 m and a 90° corner)."""
    e = np.diff(chain, axis=0)
    n = np.stack([e[:, 1], -e[:, 0]], axis=1) / np.hypot(e[:, 0], e[:, 1])[:, None]   # outward, CCW chain
    pts = [chain[0] + d * n[0]]
    for k in range(1, len(chain) - 1):
        a0, a1 = math.atan2(n[k - 1, 1], n[k - 1, 0]), math.atan2(n[k, 1], n[k, 0])
        while a1 < a0:
            a1 += 2 * math.pi
        for a in np.linspace(a0, a1, n_arc + 1):
            pts.append(chain[k] + d * np.array([math.cos(a), math.sin(a)]))
    pts.append(chain[-1] + d * n[-1])
    out = np.array(pts)
    out[0, 0] = out[-1, 0] = 0.0          # the ends stay on the axis (horizontal end faces)
    keep = np.r_[True, np.hypot(*np.diff(out, axis=0).T) > 1e-12]
    return out[keep]


@pytest.fixture(scope="module")
def setup():
    case = load_case("titan4-flight")
    verts, faces, cg = sector_meshes_from_case(case)
    env = envelope_from_case(case)
    return case, verts, faces, cg, env


def _poses(cg, rng, n=16):
    """Poses of the three sectors: lifted, pushed out or in, tilted nose-in or nose-out (the payload
    witness moves over the cylinder, the cylinder–cone edge and the cone)."""
    er = np.array([sector_axes(s)[0] for s in SECTORS])
    et = np.array([sector_axes(s)[1] for s in SECTORS])
    for _ in range(n):
        lift, out, tilt = rng.uniform(0.0, 0.3), rng.uniform(-0.08, 0.2), rng.uniform(-0.06, 0.06)
        yield (np.array([rot(et[k], tilt) for k in range(3)]), cg + out * er + np.array([0.0, 0.0, lift]))


def test_offsetting_the_payload_envelope_by_d_lowers_the_payload_pairs_by_d(setup):
    case, verts, faces, cg, env = setup
    d = 0.05
    pay = payload_body(env.radius, env.cylinder_length, env.cone_length, env.tip_radius)
    boo = booster_body(env.booster_radius, env.booster_length)
    grown = RevolutionBody("payload", offset_chain(pay.chain, d))
    kw = dict(required_clearance=case.vehicle.required_clearance, sector_pairs=False)
    m0 = ClearanceModel(SECTORS, verts, faces, (pay, boo), **kw)
    m1 = ClearanceModel(SECTORS, verts, faces, (grown, boo), **kw)
    k = [n for n, p in enumerate(m0.pairs) if p.body == "payload"]
    rng = np.random.default_rng(5)
    lo0, lo1, where, worst = [], [], set(), 0.0
    for R, p in _poses(cg, rng, 24):
        a = distances_detailed(m0, R, p, np.zeros(3), far_tol=m0.tol, only=k)
        b = distances_detailed(m1, R, p, np.zeros(3), far_tol=m0.tol, only=k)
        if not np.all(a.d[k] > d):         # inside the offset envelope: no longer the relation
            continue
        worst = max(worst, float(np.abs((a.d[k] - d) - b.d[k]).max()))
        lo0.append(a.d[k]), lo1.append(b.d[k])
        for w in a.witness_body[k]:
            z = w[2]
            where.add("cylinder" if z < env.cylinder_length - 1e-6 else "edge" if z < env.cylinder_length + 1e-6 else "cone")
    # per pose and hence for the minimum over the poses; achieved 1.3e-7 m (the arcs' chords)
    assert worst <= 1e-6
    assert len(lo0) >= 12
    assert abs((np.min(lo0) - d) - np.min(lo1)) <= 1e-6
    assert {"cylinder", "edge"} <= where, where
    # the sector poses do not reach the cone (the ogive is far from it): small tilted plates do, at
    # every part of the meridian (bottom face, cylinder, edge, cone, tip corner, top face)
    from plfsep_mb.clearance import mesh_revolution_distance

    F = np.array([[0, 1, 2], [0, 2, 3]])
    top = env.cylinder_length + env.cone_length
    hit, worst = set(), 0.0
    ch = pay.chain
    e = np.diff(ch, axis=0)
    nrm = np.stack([e[:, 1], -e[:, 0]], axis=1) / np.hypot(e[:, 0], e[:, 1])[:, None]
    for _ in range(200):
        # a plate centred off a random meridian point (an edge point or a corner, in its normal cone)
        k = int(rng.integers(0, len(e)))
        if rng.uniform() < 0.5 and 0 < k:
            a0, a1 = math.atan2(nrm[k - 1, 1], nrm[k - 1, 0]), math.atan2(nrm[k, 1], nrm[k, 0])
            a1 += 2 * math.pi * (a1 < a0)
            a = rng.uniform(a0, a1)
            base, n2 = ch[k], np.array([math.cos(a), math.sin(a)])
        else:
            base, n2 = ch[k] + rng.uniform(0.1, 0.9) * e[k], nrm[k]
        m2 = base + rng.uniform(0.08, 0.3) * n2
        phi = rng.uniform(0, 2 * math.pi)
        c = np.array([m2[0] * math.cos(phi), m2[0] * math.sin(phi), m2[1]])
        A = rot(rng.standard_normal(3), rng.uniform(0, math.pi))
        X = c + np.array([[-0.03, -0.03, 0], [0.03, -0.03, 0], [0.03, 0.03, 0], [-0.03, 0.03, 0]]) @ A.T
        lo0, hi0, _, wb = mesh_revolution_distance(pay, X, F, 1e-7)
        if lo0 <= d + 0.01:
            continue
        lo1, hi1, _, _ = mesh_revolution_distance(grown, X, F, 1e-7)
        worst = max(worst, abs((lo0 - d) - lo1))
        rho = math.hypot(wb[0], wb[1])
        hit.add("bottom" if wb[2] < 1e-9 and rho < env.radius - 1e-6 else
                "cylinder" if wb[2] < env.cylinder_length - 1e-6 and rho > env.radius - 1e-6 else
                "edge" if abs(wb[2] - env.cylinder_length) <= 1e-6 else
                "top" if wb[2] > top - 1e-9 and rho < env.tip_radius - 1e-6 else
                "tip corner" if wb[2] > top - 1e-6 else "cone" if rho > 1e-6 else "bottom")
    assert worst <= 5e-7, worst     # achieved 1.4e-7 m (the arcs' chords; kernel tol 1e-7)
    assert {"cylinder", "edge", "cone", "tip corner", "top"} <= hit, hit


def test_raising_the_booster_top_by_d_lowers_the_booster_pairs_by_at_most_d(setup):
    case, verts, faces, cg, env = setup
    d = 0.03
    pay = payload_body(env.radius, env.cylinder_length, env.cone_length, env.tip_radius)
    boo = booster_body(env.booster_radius, env.booster_length)
    chain = boo.chain.copy()
    chain[chain[:, 1] == 0.0, 1] = d        # the top face (z = 0) moved up by d
    raised = RevolutionBody("booster", chain)
    assert raised.z_range == (-env.booster_length, d)
    kw = dict(required_clearance=case.vehicle.required_clearance, sector_pairs=False)
    m0 = ClearanceModel(SECTORS, verts, faces, (pay, boo), **kw)
    m1 = ClearanceModel(SECTORS, verts, faces, (pay, raised), **kw)
    k = [n for n, p in enumerate(m0.pairs) if p.body == "booster"]
    er = np.array([sector_axes(s)[0] for s in SECTORS])
    et = np.array([sector_axes(s)[1] for s in SECTORS])
    rng = np.random.default_rng(6)
    n_top = n_side = 0
    for _ in range(24):
        lift, out, tilt = rng.uniform(d + 0.005, 0.4), rng.uniform(-0.05, 0.4), rng.uniform(-0.1, 0.1)
        R = np.array([rot(et[i], tilt) for i in range(3)])
        p = cg + out * er + np.array([0.0, 0.0, lift])
        a = distances_detailed(m0, R, p, np.zeros(3), far_tol=m0.tol, only=k)
        b = distances_detailed(m1, R, p, np.zeros(3), far_tol=m0.tol, only=k)
        drop = a.d[k] - b.d[k]
        # (the raised solid contains the old one, and lies within d of it; achieved: round-off, 3e-17 m)
        assert np.all(drop >= -1e-15) and np.all(drop <= d + 1e-15)
        w = a.witness_body[k]
        top = (np.abs(w[:, 2]) <= 1e-9) & (np.hypot(w[:, 0], w[:, 1]) < env.booster_radius - 1e-6) & (a.d[k] > d)
        # witness on the top face (inside its rim) and the sector above the raised top: the drop is
        # d to the kernel tolerance (a sector point below the raised top but near the rim is measured
        # to the side: a smaller drop, still ≤ d)
        assert np.all(np.abs(drop[top] - d) <= 1e-15)        # achieved 3e-17 m
        n_top += int(top.sum())
        n_side += int((~top).sum())
    assert n_top >= 6 and n_side >= 6, (n_top, n_side)     # both regimes exercised


def _pair_table(result):
    ds = result.dataset
    names = [str(x) for x in ds["pair"].values]
    return {n: (int(ds["pair_recontact"].values[i]), float(ds["pair_recontact_time_s"].values[i]),
                float(ds["pair_min_m"].values[i])) for i, n in enumerate(names)}


@pytest.mark.slow
def test_relabelling_the_dud_joint_permutes_the_pair_results(tmp_path):
    """titan4-dud-joint (J2 between S1 and S2 dud) against the same case with J3 (between S2 and S3)
    dud: a rotation by 120° maps S1 → S2 → S3 → S1, so every pair's recontact flag and time and
    its minimum move to the rotated pair. Rigid sectors (elastic=False) keep the two runs short; the
    relation is one of the geometry and the dynamics, not of flexibility."""
    from plfsep_mb.run.runner import run_case

    src = builtin_cases()["titan4-dud-joint"].read_text()
    moved = src.replace('joint = "J2"', 'joint = "TMP"').replace('joint = "J3"', 'joint = "J2"')
    moved = moved.replace('joint = "TMP"', 'joint = "J3"').replace("J2's charge", "J3's charge")
    path = tmp_path / "dud-j3.toml"
    path.write_text(moved)
    a = _pair_table(run_case(load_case("titan4-dud-joint"), None, elastic=False))
    b = _pair_table(run_case(load_case(str(path)), None, elastic=False))
    shift = {"S1": "S2", "S2": "S3", "S3": "S1", "payload": "payload", "booster": "booster"}

    def moved_name(n):
        s, o = n.split("-")
        s2, o2 = shift[s], shift[o]
        if o2.startswith("S") and int(o2[1]) < int(s2[1]):
            s2, o2 = o2, s2
        return f"{s2}-{o2}"

    assert any(v[0] for v in a.values())                  # the failure case recontacts
    for n, (rc, t_rc, mn) in a.items():
        m = moved_name(n)
        assert m in b, (n, m, sorted(b))
        assert b[m][0] == rc, (n, m)
        if rc:
            assert abs(b[m][1] - t_rc) <= 1e-9, (n, m, t_rc, b[m][1])      # achieved 2e-14 s
        if np.isfinite(mn):
            assert abs(b[m][2] - mn) <= 1e-9, (n, m, mn, b[m][2])          # achieved 6e-13 m
