"""Rivet shear law: curve loading, continuity, elastic unloading, latched failure, work integral.

References: DESIGN 2.5 (rivet law from shear-test data, per rivet, with failure); the curve in
assets/rivets/2117-T4-1-8in.csv; 1-D rate-independent elastoplasticity (Simo & Hughes, "Computational
Inelasticity", ch. 1: return mapping, dissipation = integral of F d(delta_p)).
"""

from pathlib import Path

import numpy as np
import pytest

from plfsep_mb.physics.joint.rivets import (
    RivetState,
    backbone_force,
    backbone_work,
    load_rivet_curve,
    make_rivet_curve,
    rivet_force,
    rivet_stations,
    rivet_step,
)

CSV = Path(__file__).resolve().parents[1] / "assets" / "rivets" / "2117-T4-1-8in.csv"


@pytest.fixture(scope="module")
def curve():
    return load_rivet_curve(CSV)


def test_asset_curve_in_si(curve):
    # MMPDS ch. 8: 1/8-in 2117 (AD) single shear 388 lbf = 1726 N (1 lbf = 4.448222 N).
    assert curve.force.max() == pytest.approx(388 * 4.448222, rel=1e-3)
    assert curve.failure_displacement == pytest.approx(0.8e-3)
    assert curve.stiffness == pytest.approx(1100.0 / 0.04e-3)
    # Area under the CSV by hand (trapezoids, N*mm): 22 + 48 + 95.9 + 149 + 237.75 + 333 + 256.95 + 86.3
    assert curve.failure_work == pytest.approx(1228.9e-3, rel=1e-12)


def test_elastic_slope_is_huths_fastener_flexibility(curve):
    # Huth, ASTM STP 927 (1986) / report FB-172 (1984) eq. 31, riveted metallic joint (a = 2/5, b = 2.2),
    # single shear (n = 1): C = ((t1 + t2) / 2d)^a (b / n) [1/(t1 E1) + 1/(n t2 E2) + 1/(2 t1 E3) + 1/(2 n t2 E3)].
    # 1/8-in rivet (d = 3.175 mm, E3 = 71 GPa, 2117-T4) joining two 2 mm aluminium rails (E = 72 GPa) [EST]:
    # C = 3.83e-8 m/N, k = 1/C = 26.1 kN/mm; the CSV's elastic rise is 27.5 kN/mm (achieved 5.3 % stiffer).
    d, t, e_sheet, e_rivet, n = 3.175e-3, 2.0e-3, 72e9, 71e9, 1
    c = ((t + t) / (2 * d)) ** 0.4 * (2.2 / n) * (1 / (t * e_sheet) + 1 / (n * t * e_sheet)
                                                  + 1 / (2 * t * e_rivet) + 1 / (2 * n * t * e_rivet))
    assert curve.stiffness * c == pytest.approx(1.0, abs=0.08)


def test_monotonic_loading_follows_curve_and_work_is_area(curve):
    # Monotonic shear to failure must reproduce the test curve and absorb exactly its area.
    rng = np.random.default_rng(1)
    path = np.sort(rng.uniform(0.0, 1.0e-3, 400))
    st = RivetState.zeros(1)
    fails = 0
    for d in path:
        f, new = rivet_step(curve, st, np.array([d]))
        fails += int(new[0])
        if d < curve.failure_displacement:
            assert f[0] == pytest.approx(backbone_force(curve, d), rel=1e-12, abs=1e-9)
            assert st.work[0] == pytest.approx(backbone_work(curve, d), rel=1e-12, abs=1e-15)
        else:
            assert f[0] == 0.0
    assert fails == 1
    assert st.work[0] == pytest.approx(curve.failure_work, rel=1e-12)


def test_one_step_to_failure_absorbs_the_area(curve):
    # A single step from 0 past d_f: work integrated up to d_f only (exact closed form).
    st = RivetState.zeros(3)
    f, new = rivet_step(curve, st, np.array([0.9e-3, -0.9e-3, 0.5e-3]))
    assert list(new) == [True, True, False]
    assert f[0] == 0.0 and f[1] == 0.0
    assert st.work[0] == pytest.approx(curve.failure_work, rel=1e-12)
    assert f[2] == pytest.approx(backbone_force(curve, 0.5e-3))


def test_continuity_along_load_unload_reload(curve):
    # Law continuity: on any path below failure |dF| <= k |d delta| (Lipschitz with the elastic stiffness).
    up = np.linspace(0.0, 0.5e-3, 2001)
    down = np.linspace(0.5e-3, -0.2e-3, 2001)
    re = np.linspace(-0.2e-3, 0.79e-3, 4001)
    path = np.concatenate([up, down, re])
    st = RivetState.zeros(1)
    forces = np.array([rivet_step(curve, st, np.array([d]))[0][0] for d in path])
    dF = np.abs(np.diff(forces))
    dd = np.abs(np.diff(path))
    assert np.all(dF <= curve.stiffness * dd * (1 + 1e-9) + 1e-9)
    assert not st.failed[0]


def test_elastic_unloading_and_reloading(curve):
    # Documented choice: unloading with the initial stiffness, reloading along the same line.
    st = RivetState.zeros(1)
    d1 = 0.3e-3
    f1, _ = rivet_step(curve, st, np.array([d1]))
    f2, _ = rivet_step(curve, st, np.array([d1 - 0.02e-3]))
    assert f2[0] == pytest.approx(f1[0] - curve.stiffness * 0.02e-3, rel=1e-12)
    f3, _ = rivet_step(curve, st, np.array([d1]))
    assert f3[0] == pytest.approx(f1[0], rel=1e-12)
    # the unload/reload cycle is elastic: no extra work
    assert st.work[0] == pytest.approx(backbone_work(curve, d1), rel=1e-12)
    # reverse loading is capped at -Y = -F_b(delta_max)
    f4, _ = rivet_step(curve, st, np.array([-0.3e-3]))
    assert f4[0] == pytest.approx(-f1[0], rel=1e-12)


def test_failure_is_latched(curve):
    st = RivetState.zeros(2)
    rivet_step(curve, st, np.array([0.85e-3, 0.1e-3]))
    w = st.work.copy()
    for d in (0.0, 0.1e-3, 0.5e-3, -0.5e-3):
        f, new = rivet_step(curve, st, np.array([d, 0.1e-3]))
        assert f[0] == 0.0 and not new.any()
        assert st.failed[0] and not st.failed[1]
    assert st.work[0] == w[0]


def test_work_is_path_integral_and_step_size_independent(curve):
    # Exactness: the closed-form work over coarse linear steps equals the fine-step trapezoid of F d(delta)
    # along the same piecewise-linear path (including reverse yielding), and coarse and fine states agree.
    knots = np.array([0.0, 0.35e-3, 0.1e-3, -0.25e-3, 0.2e-3, 0.5e-3, 0.45e-3, 0.7e-3])
    fine = np.concatenate([np.linspace(a, b, 1501)[:-1] for a, b in zip(knots[:-1], knots[1:])] + [knots[-1:]])
    st_c, st_f = RivetState.zeros(1), RivetState.zeros(1)
    for d in knots[1:]:
        fc, _ = rivet_step(curve, st_c, np.array([d]))
    F = np.empty(fine.size)
    for i, d in enumerate(fine):
        F[i] = rivet_step(curve, st_f, np.array([d]))[0][0]
    trap = np.sum(0.5 * (F[1:] + F[:-1]) * np.diff(fine))
    assert st_c.work[0] == pytest.approx(st_f.work[0], rel=1e-12)
    assert st_c.work[0] == pytest.approx(trap, rel=1e-5)
    assert fc[0] == pytest.approx(F[-1], rel=1e-12)
    assert st_c.plastic[0] == pytest.approx(st_f.plastic[0], rel=1e-12)
    # dissipation > 0: more work than the monotonic area to the same maximum
    assert st_c.work[0] > backbone_work(curve, 0.7e-3)


def _state(opening, plastic, max_opening, failed=None):
    n = len(opening)
    st = RivetState.zeros(n)
    st.opening[:], st.plastic[:], st.max_opening[:] = opening, plastic, max_opening
    if failed is not None:
        st.failed[:] = failed
    return st


def test_elastic_pass_agrees_with_the_full_law_across_its_bounds(curve):
    # core.rivets.rivet_step takes the elastic rivets (delta, delta_max <= d_1, |trial| <= F_1) in a
    # branch-free pass, the others through every branch of the law: each pair below straddles one bound
    # by one ulp (first of the pair in the elastic pass, second in the full law), so the two must agree
    # to round-off (achieved: <= 2e-16 of F_1, W_b(d_1), d_1; tolerance 2e-15).
    d1, df = curve.yield_displacement, curve.failure_displacement
    up = np.nextafter(d1, np.inf)
    opening = [0.3 * d1, 0.3 * d1, 0.0, 0.0, d1, d1, 0.5 * d1]
    max_opening = [d1, up, 0.0, 0.0, d1, up, 0.5 * d1]
    delta = np.array([0.5 * d1, 0.5 * d1, d1, up, -d1, -d1, np.nextafter(df, 0.0)])
    st = _state(opening, np.zeros(7), max_opening)
    f, new = rivet_step(curve, st, delta)
    # (the plastic set is zero but for the round-off of delta - F / k, ~1e-21 m: measured against d_1)
    for a, scale in ((f, curve.yield_force), (st.work, curve.cumulative_work[1]), (st.plastic, d1),
                     (st.opening, d1)):
        np.testing.assert_allclose(a[[0, 2, 4]], a[[1, 3, 5]], rtol=0.0, atol=2e-15 * scale)
    assert f[0] == curve.stiffness * 0.5 * d1 and not new.any()
    # a batch in mixed states (elastic, past d_1, yielding, failing, failed) gives each rivet exactly
    # what it gets alone
    opening = [0.3 * d1, 2 * d1, 0.5 * df, 0.2 * df, 0.0, -0.5 * d1]
    plastic = [0.0, 0.5 * d1, 0.4 * df, 0.0, 0.0, 0.0]
    max_opening = [0.3 * d1, 3 * d1, 0.5 * df, 0.2 * df, 0.0, 0.2 * d1]
    failed = [False, False, False, False, True, False]
    delta = np.array([0.9 * d1, 1.5 * d1, 0.6 * df, 1.1 * df, 0.1 * d1, -2.0 * d1])
    batch = _state(opening, plastic, max_opening, failed)
    f, new = rivet_step(curve, batch, delta)
    for i in range(delta.size):
        alone = _state(opening[i:i + 1], plastic[i:i + 1], max_opening[i:i + 1], failed[i:i + 1])
        fi, ni = rivet_step(curve, alone, delta[i:i + 1])
        assert (fi[0], ni[0]) == (f[i], new[i])
        for a, b in zip((alone.opening, alone.plastic, alone.max_opening, alone.failed, alone.work),
                        (batch.opening, batch.plastic, batch.max_opening, batch.failed, batch.work)):
            assert a[0] == b[i]
    assert new.tolist() == [False, False, False, True, False, False] and f[4] == 0.0


def test_strength_scale(curve):
    st1, st2 = RivetState.zeros(2), RivetState.zeros(2)
    s = np.array([0.8, 1.2])
    for d in np.linspace(0, 0.9e-3, 50):
        f1, _ = rivet_step(curve, st1, np.full(2, d))
        f2, n2 = rivet_step(curve, st2, np.full(2, d), strength_scale=s)
        np.testing.assert_allclose(f2, s * f1, rtol=1e-12)
    assert st2.failed.all()
    np.testing.assert_allclose(st2.work, s * curve.failure_work, rtol=1e-12)


def test_rivet_force_does_not_mutate(curve):
    st = RivetState.zeros(1)
    f = rivet_force(curve, st, np.array([0.2e-3]))
    assert f[0] == pytest.approx(backbone_force(curve, 0.2e-3))
    assert st.opening[0] == 0.0 and st.work[0] == 0.0


def test_rivet_stations():
    s = rivet_stations(1.0, 0.025)
    assert s.size == 40
    np.testing.assert_allclose(np.diff(s), 0.025)
    assert s[0] == pytest.approx(1.0 - s[-1])


@pytest.mark.parametrize(
    "d,f",
    [([0.0, 1.0], [1.0, 2.0]), ([0.0, 1.0, 0.5], [0, 1, 2]), ([0.0, 1.0, 2.0], [0.0, 1.0, 3.0]), ([0, 1], [0, -1])],
)
def test_bad_curves_raise(d, f):
    with pytest.raises(ValueError):
        make_rivet_curve(d, f)


def test_nonfinite_opening_raises(curve):
    with pytest.raises(FloatingPointError, match="rivet 1"):
        rivet_step(curve, RivetState.zeros(2), np.array([0.0, np.nan]))


def test_segment_search_is_the_sorted_insertion_point(curve):
    # core.rivets._seg (a binary search by selects) against numpy's searchsorted, clamped to the
    # first / last segment; at the knots, just beside them, outside the curve and for NaN (segment 0)
    from plfsep_mb.core.rivets import _seg
    d = curve.displacement
    x = np.concatenate([d, np.nextafter(d, -np.inf), np.nextafter(d, np.inf),
                        np.linspace(-d[-1], 2 * d[-1], 2001), [np.inf, -np.inf]])
    for n in range(2, d.size + 1):         # every knot count, odd and even
        ref_n = np.clip(np.searchsorted(d[:n], x, side="right") - 1, 0, n - 2)
        assert [_seg(d[:n], v) for v in x] == ref_n.tolist()
    assert _seg(d, np.nan) == 0
