"""Certification (tier 3 of the clearance check, DESIGN 2.6): the recontact verdict over [t0, t_end]
from distances at sampled states and a bound on the speed between them.

Pair rules (every pair is watched from t0; `required` = the case's required clearance):

* a pair clear at t0 (d ≥ required) is *open* from t0: any time with d < required is a recontact.
* a pair in contact at t0 (d < required: a sector's base on the booster, neighbouring sectors along
  their joint) is *attached*. While attached, a penetration deeper than the pair's allowance, d <
  -allowance, is a recontact. It is *open* from the first sample with d ≥ required + d_tol (1 mm;
  samples are lower bounds, so the pair has truly opened past it; the 1 mm lets the speed bound
  exclude a return below required in the next interval); from then on, d < required is a recontact.
* allowances (m): sector–payload and sector–booster: the faceting of the sector mesh, the largest
  sagitta ρ (1 - cos(Δφ/2)) of a mesh edge spanning Δφ about the vehicle axis at t0 (facets are chords
  inside the shell, so a mesh point may lie that far inside the true surface: 2.42 mm on the default
  titan4 mesh, 5° facets at ρ = 2.54 m); sector–sector: not checked by the mesh distance (allowance
  ∞), because coal's mesh–mesh distance is ≥ 0 (0 once the meshes intersect: no depth). Their overlap
  at the rails is the rail contact model's, which lets the rails overlap by design by at most half the
  bellows' free depth (3.33 mm on titan4); the push phase itself fails loudly beyond it
  (plfsep_mb.run.simulate.push_step, every step), so a completed run never exceeds it; the push ends
  only once every cell is open past stroke + vent ramp (35 mm on titan4, more than required). A
  sector–sector pair that never opens past the required clearance (and is not locked) makes the
  verdict `undetermined`.

Between samples the clearance D of a pair is V-Lipschitz, V the bound on the relative speed of any
surface point over the interval (V_i + V_j for two sectors), so  D(t) ≥ L = min over [a, b] of
max(d_a - V (t - a), d_b - V (b - t)), less the kernel tolerance model.tol. An interval is bisected
(depth first, left half first, so events are found in time order) while L is below the pair's
threshold (-allowance attached, required open) down to t_tol; a leaf still not excluded at t_tol is a
recontact (conservative, `pair_confirmed` False), one not excluded because the refinement budget ran
out makes the verdict `undetermined`.

Lazy midpoints: a bisection midpoint m of [a, b] is evaluated only for the pairs that need the
refinement, or are still attached (their opening is read off their samples); every other pair gets
the tent  max(d_a, d_b) - V (b - a)/2, a lower bound of D(m), flagged not exact and not evaluated.
It is no worse than not refining that pair: the children's tents from it are at least the parent's,
so the pair needs no refinement there and no threshold decision of it changes. Tent fills count in
no min statistic and start no watch, so the sampled times can differ from evaluating every pair
(more times, less work: tests/test_clearance_shortcuts.py).

Min statistics: a pair open at t0 is watched from t0; an attached pair from the sample before its
clearance, exactly evaluated, first falls more than d_tol below its running peak since opening (the
separation itself is not the min clearance). The watched min is certified to within max(d_tol,
min_rel_tol × (min - required)).

Verdict (three-valued): `recontact` if any pair recontacts; else `undetermined` with the reason if the
certificate is incomplete (refinement budget, evaluation limit, pairs still within reach at t_end, a
sector–sector pair never opened);
else `clear`. Pairs retire (free flight) once their bounding spheres can provably no longer come
within the required clearance (see `certify`).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np

from plfsep_mb.clearance.distances import ClearanceModel, PairDistances, distances_detailed

#: pair states of the state machine (CertifiedClearance.pair_state)
ATTACHED, OPEN, WATCHED, RECONTACT, RETIRED = "attached", "open", "watched", "recontact", "retired"
VERDICTS = ("clear", "recontact", "undetermined")
#: minima within this of each other (m) are a tie for the reported worst pair (the kernel tolerance)
TIE_TOL = 1e-6


@dataclass
class State:
    """Everything the clearance check needs at one time: sector poses (body → world rotation (ns, 3, 3),
    c.g. (ns, 3), m), the vehicle reference point (3,) (and rotation), the elastic state (modal
    amplitudes (ns, nmodes) or vertex displacements, body frame), and optionally the c.g. velocities
    relative to the vehicle (ns, 3, m/s) used to retire pairs that can no longer meet."""

    sector_R: np.ndarray
    sector_p: np.ndarray
    vehicle_p: np.ndarray
    modal_amplitudes: np.ndarray | None = None
    vertex_displacement: Sequence[np.ndarray] | None = None
    sector_v: np.ndarray | None = None
    vehicle_R: np.ndarray | None = None


def facet_sagitta(X: np.ndarray, faces: np.ndarray) -> float:
    """Largest sagitta (m) of the mesh edges about the vehicle axis: ρ_min (1 - cos(Δφ/2)) for an edge
    whose ends span Δφ; X (V, 3) in the vehicle frame. A chord of a circle of radius ρ lies at most
    this far inside the arc it replaces."""
    X = np.asarray(X, dtype=float)
    faces = np.asarray(faces)
    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    phi = np.arctan2(X[:, 1], X[:, 0])
    rho = np.hypot(X[:, 0], X[:, 1])
    dphi = np.abs(np.angle(np.exp(1j * (phi[e[:, 0]] - phi[e[:, 1]]))))
    return float((np.minimum(rho[e[:, 0]], rho[e[:, 1]]) * (1.0 - np.cos(0.5 * dphi))).max())


@dataclass
class CertifiedClearance:
    """Result of certify(), all SI. Per sample (nt, sorted): times, d (nt, npairs), witness points
    (world), exact flags (False: d is a certified lower bound, only above the refine band).

    Per pair: allowance (m); opened_time (t0 for a pair clear at t0, else the first sample with d ≥
    required + d_tol; NaN: never opened); watch_time (start of the min statistics, module docstring; NaN: never
    watched); retired_time; pair_min / pair_min_time (smallest sampled clearance while watched);
    pair_lower_bound (its certified lower bound over the watched span); pair_recontact /
    pair_recontact_time (a certified lower bound of the first time, within t_tol of it when
    confirmed); pair_confirmed (a sample is past the threshold, not only 'not excluded');
    pair_undetermined (an interval left uncertified by the budget). verdict / verdict_reason: module
    docstring."""

    pair_sector: tuple
    pair_body: tuple
    required: float
    times: np.ndarray
    d: np.ndarray
    witness_sector: np.ndarray
    witness_body: np.ndarray
    exact: np.ndarray
    allowance: np.ndarray
    opened_time: np.ndarray
    watch_time: np.ndarray
    retired_time: np.ndarray
    pair_min: np.ndarray
    pair_min_time: np.ndarray
    pair_lower_bound: np.ndarray
    pair_recontact: np.ndarray
    pair_recontact_time: np.ndarray
    pair_confirmed: np.ndarray
    pair_undetermined: np.ndarray
    end_time: float
    end_reason: str
    undetermined_reason: str | None
    evaluations: int
    wall_s: float
    #: (nt, npairs) False where a sample is a tent fill of a lazy midpoint (a lower bound, no sample)
    evaluated: np.ndarray | None = None

    @property
    def verdict(self) -> str:
        if self.pair_recontact.any():
            return "recontact"
        return "undetermined" if self.undetermined_reason else "clear"

    @property
    def recontact(self) -> bool:
        return self.verdict == "recontact"

    def pair_state(self, t: float) -> list[str]:
        """State of every pair at time t (s): attached, open, watched, recontact or retired."""
        out = []
        for k in range(len(self.pair_sector)):
            if self.pair_recontact[k] and t >= self.pair_recontact_time[k]:
                out.append(RECONTACT)
            elif t >= np.nan_to_num(self.retired_time[k], nan=np.inf):
                out.append(RETIRED)
            elif t >= np.nan_to_num(self.watch_time[k], nan=np.inf):
                out.append(WATCHED)
            elif t >= np.nan_to_num(self.opened_time[k], nan=np.inf):
                out.append(OPEN)
            else:
                out.append(ATTACHED)
        return out

    @property
    def worst(self) -> int:
        """Index of the pair of the overall min clearance: a recontacting pair if any (earliest), else
        the smallest watched min; if no pair was ever watched, the smallest opened sample."""
        if self.pair_recontact.any():
            t = np.where(self.pair_recontact, self.pair_recontact_time, np.inf)
            m = np.where(t == t.min(), np.nan_to_num(self.pair_min, nan=np.inf), np.inf)
            return int(np.argmin(m)) if np.isfinite(m).any() else int(np.argmin(t))
        if np.isfinite(self.pair_min).any():
            # pairs whose minima agree to the kernel tolerance (symmetric pairs, TIE_TOL) are reported
            # by the first of them, so a symmetric case names S1 whatever the round-off
            m = np.nan_to_num(self.pair_min, nan=np.inf)
            return int(np.flatnonzero(m <= m.min() + TIE_TOL)[0])
        return int(np.argmin(self._opened_min()[0]))

    def _opened_min(self):
        after = self.times[:, None] >= np.nan_to_num(self.opened_time, nan=np.inf)[None, :]
        dd = np.where(after, self.d, np.inf)
        n = dd.argmin(axis=0)
        return dd.min(axis=0), self.times[n]

    def _min_of(self, k: int) -> tuple[float, float]:
        if np.isfinite(self.pair_min[k]):
            return float(self.pair_min[k]), float(self.pair_min_time[k])
        if self.pair_recontact[k]:
            n = int(np.argmin(self.d[:, k]))
            return float(self.d[n, k]), float(self.times[n])
        m, t = self._opened_min()
        return float(m[k]), float(t[k])

    @property
    def min_m(self) -> float:
        return self._min_of(self.worst)[0]

    @property
    def recontact_time(self) -> float:
        t = self.pair_recontact_time[self.pair_recontact]
        return float(t.min()) if len(t) else math.nan

    def witness(self) -> tuple[np.ndarray, np.ndarray]:
        """Witness points (world, m) of the overall min clearance."""
        k = self.worst
        n = int(np.argmin(np.abs(self.times - self._min_of(k)[1])))
        return self.witness_sector[n, k], self.witness_body[n, k]

    def summary(self) -> dict:
        """The DESIGN 4 summary.json 'clearance' block (recontact: None when undetermined)."""
        k = self.worst
        m, t = self._min_of(k)
        v = self.verdict
        return {"min_m": m, "time_s": t, "sector": self.pair_sector[k], "body": self.pair_body[k],
                "required_m": self.required, "recontact": None if v == "undetermined" else v == "recontact",
                "verdict": v, "verdict_reason": self.undetermined_reason if v == "undetermined" else None}


class _Certifier:
    """The state machine of certify(): per-pair state arrays, advanced leaf by leaf in time order."""

    def __init__(self, model: ClearanceModel, state_at, speed_bound, allowance, *, t_tol, d_tol, elastic,
                 min_rel_tol, refine_budget, max_evaluations, relative_acceleration, reach_margin):
        self.model, self.state_at, self.speed_bound = model, state_at, speed_bound
        self.t_tol, self.d_tol, self.min_rel_tol = t_tol, d_tol, min_rel_tol
        self.elastic = elastic
        self.exact_mode = "exact" if elastic == "auto" else elastic
        self.refine_budget, self.max_evaluations = refine_budget, max_evaluations
        self.rel_acc = relative_acceleration
        ns, n = len(model.sector_names), len(model.pairs)
        self.ns, self.req, self.tol = ns, model.required, model.tol
        self.sec_i = np.array([p.sector for p in model.pairs])
        self.sec_j = np.array([p.other for p in model.pairs])
        self.reach = model.r_max + np.broadcast_to(np.asarray(reach_margin, dtype=float), (ns,))
        self.allow = allowance
        self.samples: dict[float, PairDistances] = {}
        self.first: dict[float, np.ndarray] = {}   # d as first evaluated (before any exact replacement)
        self.evaluated: dict[float, np.ndarray] = {}  # per sample: pairs computed (not a tent fill)
        self.states: dict = {}
        self.opened = np.full(n, np.nan)
        self.watch = np.full(n, np.nan)
        self.runmax = np.full(n, -np.inf)          # largest first-evaluated d of an open pair not yet watched
        self.retired = np.full(n, np.nan)
        self.pmin = np.full(n, np.inf)
        self.pmin_t = np.full(n, np.nan)
        self.plb = np.full(n, np.inf)
        self.rc = np.zeros(n, dtype=bool)
        self.rc_t = np.full(n, np.inf)
        self.confirmed = np.zeros(n, dtype=bool)
        self.undetermined = np.zeros(n, dtype=bool)
        self.limit_hit = False

    # -- distances
    def _distances(self, st: State, **kw) -> PairDistances:
        return distances_detailed(self.model, st.sector_R, st.sector_p, st.vehicle_p, st.vertex_displacement,
                                  modal_amplitudes=st.modal_amplitudes, vehicle_R=st.vehicle_R, **kw)

    def evaluate(self, t: float, need=None, tent=None) -> PairDistances:
        """The sample at t: every pair, or (bisection midpoints) only the pairs `need` (bool (npairs,)),
        the others filled with `tent`, the Lipschitz lower bound from the parent interval's ends
        (module docstring, 'Lazy midpoints'), flagged not exact and not evaluated."""
        if t not in self.samples:
            st = self.state_at(t)
            self.states[t] = st
            if need is None or need.all():
                self.samples[t] = self._distances(st, elastic=self.elastic)
                self.evaluated[t] = np.ones(len(self.model.pairs), dtype=bool)
            else:
                r = self._distances(st, elastic=self.elastic, only=np.flatnonzero(need))
                got = ~np.isnan(r.d)          # the requested pairs and their symmetry images
                r.d[~got], r.exact[~got], r.margin[~got] = tent[~got], False, 0.0
                self.samples[t] = r
                self.evaluated[t] = got
            self.first[t] = self.samples[t].d.copy()
        return self.samples[t]

    def make_exact(self, t: float, ks) -> PairDistances:
        """Replace the sample at t of the pairs ks by exact values (deformed geometry, model tol)."""
        r = self._distances(self.states[t], elastic=self.exact_mode, far_tol=self.model.tol, exact_pairs=True,
                            only=ks)
        got = ~np.isnan(r.d)                  # ks and their symmetry images, all exact now
        for name, arr in zip(PairDistances._fields, self.samples[t]):
            arr[got] = getattr(r, name)[got]
        self.evaluated[t] |= got
        return self.samples[t]

    def pair_speed(self, a: float, b: float) -> np.ndarray:
        v = self.speed_bound(a, b) if callable(self.speed_bound) else self.speed_bound
        v = np.broadcast_to(np.asarray(v, dtype=float), (self.ns,))
        return np.where(self.sec_j >= 0, v[self.sec_i] + v[np.maximum(self.sec_j, 0)], v[self.sec_i])

    # -- transitions
    def start(self, t0: float) -> None:
        s0 = self.evaluate(t0)
        clear0 = s0.d >= self.req
        self.opened[clear0] = self.watch[clear0] = t0
        self.pmin[clear0], self.pmin_t[clear0], self.plb[clear0] = s0.d[clear0], t0, s0.d[clear0] - self.tol
        hit = s0.d < -self.allow
        self.rc[hit], self.confirmed[hit], self.rc_t[hit] = True, True, t0

    def interval(self, ta: float, tb: float) -> None:
        """Certify [ta, tb] by depth-first bisection, left half first (leaves in time order)."""
        stack = [(ta, tb)]
        while stack:
            a, b = stack.pop()
            sa, sb = self.evaluate(a), self.evaluate(b)
            h = b - a
            V = self.pair_speed(a, b)
            live = np.isnan(self.retired)
            # an attached pair opens at a sample past required + d_tol (from exactly `required`
            # no positive speed bound could ever exclude the next dip below it)
            open_a = live & (~np.isnan(self.opened) | (sa.d >= self.req + self.d_tol))
            thr = np.where(open_a, self.req, -self.allow)
            # the running peak of the samples as first evaluated (lower bounds); a dip below it is
            # confirmed on an exact value at b, because a lower bound also dips by its own slack
            peak = np.maximum(self.runmax, self.first[a])
            # (a tent fill at b is no sample of the pair: its start waits for the pair's next sample)
            start = live & np.isnan(self.watch) & open_a & self.evaluated[b] & (self.first[b] < peak - self.d_tol)
            loose = start & ~sb.exact & (self.sec_j >= 0)
            if loose.any() and self.exact_mode == "exact" and self.states[b].modal_amplitudes is not None:
                # two sectors: banded bounds first, from the amplitudes alone, then with u = Φ Q (no BVH
                # refit); if one is not below the peak by d_tol, neither is the exact value (they are
                # lower bounds of it), so no start
                for mode in ("amplitude", "bound"):
                    ks = np.flatnonzero(start & loose)
                    if not len(ks):
                        break
                    rb = self._distances(self.states[b], elastic=mode, exact_pairs=True, only=ks)
                    start &= ~(loose & (np.nan_to_num(rb.d, nan=-np.inf) >= peak - self.d_tol))
            if (start & ~sb.exact).any():
                sb = self.make_exact(b, np.flatnonzero(start & ~sb.exact))
            start &= sb.d < peak - self.d_tol
            watch_a = live & (~np.isnan(self.watch) | start)
            lo_end = np.minimum(sa.d, sb.d)
            # min over [a, b] of max(d_a - V (t - a), d_b - V (b - t)), less the kernel tolerance
            L = np.where(np.abs(sa.d - sb.d) >= V * h, lo_end, 0.5 * (sa.d + sb.d - V * h)) - self.tol
            need_verdict = live & (L < thr) & (sa.d >= thr) & (a < self.rc_t)
            # the running min of evaluated samples only (a tent fill is not a sample of the pair)
            lo_eval = np.minimum(np.where(self.evaluated[a], sa.d, np.inf), np.where(self.evaluated[b], sb.d, np.inf))
            pm = np.minimum(self.pmin, np.where(watch_a, lo_eval, np.inf))
            tol_min = np.maximum(self.d_tol, self.min_rel_tol * np.where(np.isfinite(pm), np.maximum(pm - self.req, 0), 0))
            need_min = watch_a & (L < pm - tol_min) & ~self.rc
            budget_left = len(self.samples) < self.refine_budget
            if (need_verdict.any() or need_min.any()) and h > self.t_tol and budget_left:
                m = 0.5 * (a + b)
                # lazy midpoint: only the pairs that need it; the tent at m bounds the others
                tent = np.maximum(sa.d, sb.d) - V * (0.5 * h)
                # (attached pairs are evaluated too: their opening is read off their samples)
                self.evaluate(m, need_verdict | need_min | (live & ~open_a), tent)
                stack.append((m, b))
                stack.append((a, m))
                continue
            self.accept(a, b, sa, sb, open_a, peak, watch_a, L, V, thr, need_verdict, h)

    def accept(self, a, b, sa, sb, open_a, peak, watch_a, L, V, thr, need_verdict, h) -> None:
        """Accept the leaf [a, b]: advance every pair's state."""
        self.opened[open_a & np.isnan(self.opened)] = a
        departing = open_a & ~watch_a
        self.runmax[departing] = np.maximum(peak, self.first[b])[departing]
        newly = watch_a & np.isnan(self.watch)
        self.watch[newly] = a
        for t_s, d_s, use in ((a, sa.d, newly), (b, sb.d, watch_a)):
            better = use & self.evaluated[t_s] & (d_s < self.pmin)
            self.pmin[better], self.pmin_t[better] = d_s[better], t_s
        self.plb[watch_a] = np.minimum(self.plb[watch_a], L[watch_a])
        hit = np.isnan(self.retired) & (sb.d < thr)
        self.rc[hit] = self.confirmed[hit] = True
        self.rc_t[hit] = np.minimum(self.rc_t[hit], b)
        if need_verdict.any():
            if h <= self.t_tol:
                # not excluded within t_tol: a contact, no earlier than the left tent allows
                t_first = a + np.maximum(sa.d - thr, 0.0) / np.maximum(V, 1e-300)
                self.rc[need_verdict] = True
                self.rc_t[need_verdict] = np.minimum(self.rc_t[need_verdict], t_first[need_verdict])
            else:
                self.undetermined[need_verdict] = True   # the refinement budget ran out here

    def retire(self, t: float, st: State) -> None:
        """Free flight only (relative_acceleration and State.sector_v given): a sector lies within the
        sphere of radius r = r_max + reach_margin about its c.g. forever (rigid motion keeps distances
        to the c.g.; reach_margin bounds |u| from now on). With no radial acceleration the c.g.'s
        distance ρ to the axis never decreases once v_⊥·x_⊥ ≥ 0, and its height never increases once
        v_z ≤ 0 and a_z ≤ 0. A sector–body pair retires when the sphere is beyond the body's radius, or
        below its lowest point, by the required clearance and moving away; a sector–sector pair when
        the spheres are apart by it and separating (equal accelerations: |Δp + Δv t| is convex)."""
        if self.rel_acc is None or st.sector_v is None:
            return
        a = np.asarray(self.rel_acc, dtype=float)
        if abs(a[0]) > 1e-12 or abs(a[1]) > 1e-12:
            return
        model, req, reach = self.model, self.req, self.reach
        Rv = np.eye(3) if st.vehicle_R is None else np.asarray(st.vehicle_R)
        x = (np.asarray(st.sector_p) - st.vehicle_p) @ Rv
        v = np.asarray(st.sector_v) @ Rv
        for k, p in enumerate(model.pairs):
            if not np.isnan(self.retired[k]) or np.isnan(self.opened[k]):
                continue
            i = p.sector
            if p.other < 0:
                body = model.bodies[model._body_index[p.body]]
                rho = math.hypot(x[i, 0], x[i, 1])
                radial = (x[i, 0] * v[i, 0] + x[i, 1] * v[i, 1] >= 0.0) and rho - reach[i] >= body.max_radius + req
                below = (v[i, 2] <= 0.0 and a[2] <= 0.0) and x[i, 2] + reach[i] <= body.z_range[0] - req
                if radial or below:
                    self.retired[k] = t
            else:
                dp, dv = x[p.other] - x[i], v[p.other] - v[i]
                if dp @ dv >= 0.0 and np.linalg.norm(dp) - reach[i] - reach[p.other] >= req:
                    self.retired[k] = t

    def polish(self) -> None:
        """The watched min of each pair from exact values: samples re-evaluated with the exact deformed
        geometry, one pair at a time, in increasing order of d until the next lower bound is within d_tol
        of the best exact value found (branch and bound over the samples)."""
        all_t = np.array(sorted(self.samples))
        # the search order from the samples before polishing: symmetric pairs (whose exact values
        # one replacement sets together) then take the same path and report the same min
        before = {t: self.samples[t].d.copy() for t in all_t}
        for k in range(len(self.model.pairs)):
            if not np.isfinite(self.watch[k]) or self.rc[k]:
                continue
            end = self.retired[k] if np.isfinite(self.retired[k]) else np.inf
            ts = all_t[(all_t >= self.watch[k]) & (all_t <= end)]
            ts = ts[[bool(self.evaluated[t][k]) for t in ts]]
            if not len(ts):
                continue
            lo = np.array([before[t][k] for t in ts])
            best, best_t = np.inf, np.nan
            for n in np.argsort(lo):
                if lo[n] >= best - self.d_tol:
                    break
                t = float(ts[n])
                if not self.samples[t].exact[k]:
                    st = self.states[t]
                    if self.sec_j[k] >= 0 and self.exact_mode == "exact" and st.modal_amplitudes is not None:
                        # two sectors: the banded bound first (no BVH refit of the deformed meshes)
                        if any(self._distances(st, elastic=mode, exact_pairs=True, only=(k,)).d[k] >= best - self.d_tol
                               for mode in ("amplitude", "bound")):
                            continue
                    self.make_exact(t, [k])
                if self.samples[t].d[k] < best:
                    best, best_t = self.samples[t].d[k], t
            if np.isfinite(best):
                self.pmin[k], self.pmin_t[k] = max(best, self.pmin[k]), best_t


def certify(model: ClearanceModel, state_at: Callable[[float], State], t0: float, t_end: float,
            speed_bound, *, dt: float = 0.01, t_tol: float = 1e-5, d_tol: float = 1e-3,
            allowance=None, relative_acceleration=None, reach_margin=0.0, elastic: str = "auto",
            min_rel_tol: float = 0.05, refine_budget: int = 20_000,
            max_evaluations: int = 200_000) -> CertifiedClearance:
    """Certified clearance check on [t0, t_end] (s); rules, thresholds and verdict in the module
    docstring.

    speed_bound: float, or callable(ta, tb) → float or (ns,) array: a bound (m/s) on the speed, over
    [ta, tb], of any (deformed) point of each sector relative to the vehicle frame.
    allowance: per pair (or scalar) penetration allowance (m) while attached; default: the facet
    sagitta of the sector mesh at t0 for sector–body pairs, ∞ for sector–sector pairs.
    dt: base sampling step (s); t_tol: smallest bisected interval (s); d_tol: accuracy of the watched
    min near the required clearance (m), min_rel_tol: its relative accuracy far from it.
    relative_acceleration: the uniform acceleration (3,) of every sector c.g. relative to the vehicle
    (m/s², along e_z), with State.sector_v, enables retirement (_Certifier.retire); reach_margin
    bounds |u| from then on (per sector or scalar, m).
    refine_budget: distance evaluations after which intervals are no longer bisected (the verdict is
    then `undetermined` if a threshold was not excluded); max_evaluations: hard stop (`undetermined`).
    """
    wall0 = time.perf_counter()
    npairs = len(model.pairs)
    if allowance is None:
        st0 = state_at(float(t0))
        allowance = np.full(npairs, np.inf)   # sector–sector: not measurable (module docstring)
        Rv = np.eye(3) if st0.vehicle_R is None else np.asarray(st0.vehicle_R)
        for k, p in enumerate(model.pairs):
            if p.other < 0:
                i = p.sector
                X = (model.vertices[i] @ np.asarray(st0.sector_R)[i].T + np.asarray(st0.sector_p)[i] - st0.vehicle_p) @ Rv
                allowance[k] = facet_sagitta(X, model.faces[i])
    allow = np.array(np.broadcast_to(np.asarray(allowance, dtype=float), (npairs,)))
    c = _Certifier(model, state_at, speed_bound, allow, t_tol=t_tol, d_tol=d_tol, elastic=elastic,
                   min_rel_tol=min_rel_tol, refine_budget=refine_budget, max_evaluations=max_evaluations,
                   relative_acceleration=relative_acceleration, reach_margin=reach_margin)
    ta = float(t0)
    c.start(ta)
    c.retire(ta, c.states[ta])
    stopped = False
    while ta < t_end and np.isnan(c.retired).any():
        if len(c.samples) >= max_evaluations:
            stopped = True
            break
        tb = min(ta + dt, float(t_end))
        c.interval(ta, tb)
        c.retire(tb, c.states[tb])
        ta = tb
    reasons = []
    if np.isnan(c.retired).any():
        end_reason = "t_end"
        if stopped:
            reasons.append(f"evaluation limit of {max_evaluations} reached at t = {ta:.4f} s")
        else:
            names = [model.pair_names[k] for k in np.flatnonzero(np.isnan(c.retired) & ~c.rc)]
            if names:
                reasons.append(f"pairs still within reach at the end of the run (t = {ta:.4f} s): {', '.join(names)}")
    else:
        end_reason = "all pairs out of reach"
    never = [model.pair_names[k] for k in np.flatnonzero(np.isnan(c.opened) & ~c.rc & ~np.isfinite(allow))]
    if never:
        reasons.append(f"pairs never opened past the required clearance, whose penetration the mesh distance "
                       f"cannot measure: {', '.join(never)}")
    if c.undetermined.any():
        names = [model.pair_names[k] for k in np.flatnonzero(c.undetermined)]
        reasons.insert(0, f"refinement budget of {c.refine_budget} evaluations exhausted before the "
                          f"threshold was excluded ({', '.join(names)})")
        end_reason += "; refinement budget exhausted"
    c.polish()
    times = np.array(sorted(c.samples))
    d = np.array([c.samples[t].d for t in times])
    ws = np.array([c.samples[t].witness_sector for t in times])
    wb = np.array([c.samples[t].witness_body for t in times])
    ex = np.array([c.samples[t].exact for t in times])
    never = np.isnan(c.watch)
    c.pmin[never] = np.nan
    c.plb[never] = np.nan
    c.rc_t[~c.rc] = np.nan
    return CertifiedClearance(model.pair_sector, model.pair_body, c.req, times, d, ws, wb, ex, allow, c.opened,
                              c.watch, c.retired, c.pmin, c.pmin_t, c.plb, c.rc, c.rc_t, c.confirmed,
                              c.undetermined, ta, end_reason, "; ".join(reasons) or None, len(c.samples),
                              time.perf_counter() - wall0, np.array([c.evaluated[t] for t in times]))
