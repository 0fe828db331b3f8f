"""Run integration (tier 4 of the clearance check): the check as an observer of the run, in the style
of scipy's integration events. The runner hands it the state after every integrator step (push phase:
`on_push_step`, every 2 µs step; free flight: `on_free_flight_step`); it keeps its own record and
certifies [0, t_end] in `finish` (plfsep_mb.clearance.certify, DESIGN 2.6).

Collision meshes are the structural model's mesh (the one the mode shapes live on) closed at the tip
by an apex vertex whose mode shapes are the mean of the top row's; vertices and mode shapes are in
each sector's multibody body frame (origin at its c.g., world axes at t = 0): a vertex is at
p + R (X + Φ Q).

The motion between two consecutive integrator states a, b (h = t_b - t_a) — it passes through every
state the integrator produced, so the recorded output samples are not needed:
* rigid: c.g. linear, rotation along the geodesic R_a exp(τ/h log(R_aᵀ R_b));
* elastic: modal coordinates linear in the push phase; in free flight the exact damped free
  vibration from (Q_a, Q̇_a) (the integrator's recurrence is that solution, so it reaches Q_b).

Speed bound over a step (m/s, per sector, relative to the vehicle) — the sup of that motion, no
factor: a point p + R (x + u) moves at  ṗ - v_veh + ω × R (x + u) + R u̇, so
  V ≤ max_ends |Δp/h - v_veh| + (θ/h)(r_max + u_max) + u̇_max,
with θ the geodesic angle (v_veh is linear in t, so |Δp/h - v_veh| is convex and largest at an end)
and, by Cauchy–Schwarz over the modes (C = max_x √(Σ_k |φ_k(x)|²), D = max_x √(Σ_k |φ_k(x)|²/Ω_k²)):
push, linear Q:  u_max = C max(|Q_a|, |Q_b|),  u̇_max = C |Q_b - Q_a| / h;
free flight:     u_max = D √(2E_a),  u̇_max = C √(2E_a),  E = ½ Σ (Q̇² + Ω² Q²) (free damped
                 vibration does not gain energy).
"""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin
from numba import njit

from plfsep_mb.clearance.certification import State, certify
from plfsep_mb.clearance.distances import ClearanceModel
from plfsep_mb.outputs.results import Series
from plfsep_mb.physics.geometry import profile_from_case, quads_to_triangles


def collision_meshes(cm, case):
    """Per sector: vertices (V+1, 3) and mode shapes (V+1, 3, m) in the multibody body frame, and the
    shared triangle faces (the FE mesh closed at the tip)."""
    from plfsep_mb.run.simulate import rot_z

    mm = cm.modal
    X = np.asarray(mm.vertices, dtype=float)
    faces = quads_to_triangles(mm.faces)
    top = _top_row(mm)
    tip_world = np.array([0.0, 0.0, profile_from_case(case).height])
    tip_struct = mm.body_rotation.T @ (tip_world - mm.cg_vehicle)   # apex, reference sector's structural frame
    Xa = np.vstack([X, tip_struct])
    ring = top[np.argsort(np.arctan2(X[top, 1], X[top, 0]))]
    apex = len(X)
    fan = np.stack([ring[:-1], ring[1:], np.full(len(ring) - 1, apex)], axis=1)
    faces = np.vstack([faces, fan])
    shapes = np.concatenate([mm.vertex_shapes, mm.vertex_shapes[top].mean(axis=0, keepdims=True)], axis=0)
    verts, modes = [], []
    for k in range(3):
        nominal_cg = rot_z(2.0 * math.pi / 3.0 * k) @ mm.cg_vehicle
        verts.append(Xa @ cm.R0[k].T + (nominal_cg - cm.cg0[k]))
        modes.append(np.einsum("ij,vjm->vim", cm.R0[k], shapes) if cm.elastic else np.zeros((len(Xa), 3, 0)))
    return verts, faces, modes


def _top_row(mm) -> np.ndarray:
    z = mm.vertices @ mm.body_rotation.T + mm.cg_vehicle
    return np.flatnonzero(z[:, 2] >= z[:, 2].max() - 1e-6)


def _qmul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product of quaternions (..., 4) stored (x, y, z, w)."""
    ax, ay, az, aw = np.moveaxis(a, -1, 0)
    bx, by, bz, bw = np.moveaxis(b, -1, 0)
    return np.stack([aw * bx + ax * bw + ay * bz - az * by, aw * by - ax * bz + ay * bw + az * bx,
                     aw * bz + ax * by - ay * bx + az * bw, aw * bw - ax * bx - ay * by - az * bz], axis=-1)


def geodesic_angle(qa: np.ndarray, qb: np.ndarray) -> np.ndarray:
    """Rotation angle (rad) of R_aᵀ R_b from unit quaternions (..., 4) (x, y, z, w): 2 atan2(|vec|, |w|)."""
    conj = qa * np.array([-1.0, -1.0, -1.0, 1.0])
    r = _qmul(conj, qb)
    return 2.0 * np.arctan2(np.linalg.norm(r[..., :3], axis=-1), np.abs(r[..., 3]))


def _slerp(qa: np.ndarray, qb: np.ndarray, s: float) -> np.ndarray:
    """Rotation matrix on the geodesic from qa to qb at fraction s (pinocchio's slerp)."""
    return pin.Quaternion(qa).slerp(s, pin.Quaternion(qb)).toRotationMatrix()


@njit(cache=True)
def _modal_norms(QQ):
    """|Q_n| (N, 3) and |Q_(n+1) - Q_n| (N-1, 3) of modal coordinates QQ (N, 3, m), without temporaries."""
    N, K, M = QQ.shape
    nq, dq = np.zeros((N, K)), np.zeros((max(N - 1, 0), K))
    for n in range(N):
        for k in range(K):
            s = 0.0
            for m in range(M):
                s += QQ[n, k, m] * QQ[n, k, m]
            nq[n, k] = math.sqrt(s)
            if n + 1 < N:
                s = 0.0
                for m in range(M):
                    d = QQ[n + 1, k, m] - QQ[n, k, m]
                    s += d * d
                dq[n, k] = math.sqrt(s)
    return nq, dq


@njit(cache=True)
def _energy_norms(Q, V, omega):
    """√(Σ_m V² + Ω² Q²) = √(2E) (N, 3) of modal states Q, V (N, 3, m), Ω (3, m) rad/s."""
    N, K, M = Q.shape
    out = np.zeros((N, K))
    for n in range(N):
        for k in range(K):
            s = 0.0
            for m in range(M):
                wq = omega[k, m] * Q[n, k, m]
                s += V[n, k, m] * V[n, k, m] + wq * wq
            out[n, k] = math.sqrt(s)
    return out


class ClearanceCheck:
    """Observer of one run: collects every integrator state, certifies the clearance at the end."""

    def __init__(self, cm, case):
        self.cm, self.case = cm, case
        self.verts, self.faces, self.modes = collision_meshes(cm, case)
        self.r_max = np.array([np.linalg.norm(v, axis=1).max() for v in self.verts])
        m = cm.rec_push.omega.size // 3 if cm.elastic else 0
        self.omega = cm.rec_push.omega.reshape(3, -1) if cm.elastic else np.zeros((3, 0))
        self.zeta = cm.rec_push.zeta.reshape(3, -1) if cm.elastic else np.zeros((3, 0))
        sq = [np.einsum("vim,vim->vm", mo, mo) for mo in self.modes]             # Σ_i φ_k,i(x)²
        self.C = np.array([math.sqrt(float(x.sum(1).max())) if m else 0.0 for x in sq])
        self.D = np.array([math.sqrt(float((x / self.omega[k] ** 2).sum(1).max())) if m else 0.0
                           for k, x in enumerate(sq)])
        self.t: list[float] = []
        self.q: list[np.ndarray] = []      # (21,) pinocchio configuration (3 free flyers)
        self.Q: list[np.ndarray] = []      # (3, m) modal coordinates
        self.n_push = 0                    # states of the push phase (including t = 0)
        self.ff_v: list[np.ndarray] = []   # per free-flight state: (3, 3) c.g. velocity (world)
        self.ff_V: list[np.ndarray] = []   # per free-flight state: (3, m) modal velocities
        self.last_push_V = None
        self.g_rel = cm.gravity - np.array([0.0, 0.0, cm.vehicle.acceleration])
        self.result = None

    # -- observing the run
    def on_push_step(self, t: float, q, Q, V=None) -> None:
        """State after a push-phase integrator step (and the initial state at t = 0)."""
        self.t.append(float(t))
        self.q.append(np.array(q, dtype=float))
        self.Q.append(np.array(Q, dtype=float).reshape(3, -1))
        self.last_push_V = None if V is None else np.array(V, dtype=float).reshape(3, -1)
        self.n_push = len(self.t)

    def on_free_flight_step(self, t: float, q, v, Q, V) -> None:
        """State after a free-flight step (run_free_flight's on_sample)."""
        if len(self.ff_v) == 0 and self.n_push:
            # the push's last state starts the first free-flight segment
            self.ff_v.append(self._world_velocity(self.q[-1], self._v_push_end))
            self.ff_V.append(self.last_push_V if self.last_push_V is not None else np.zeros_like(self.Q[-1]))
        self.t.append(float(t))
        self.q.append(np.array(q, dtype=float))
        self.Q.append(np.array(Q, dtype=float).reshape(3, -1))
        self.ff_v.append(self._world_velocity(q, v))
        self.ff_V.append(np.array(V, dtype=float).reshape(3, -1))

    def push_finished(self, v_end) -> None:
        """The push phase ended with generalized velocity v_end (and the free flight starts)."""
        self._v_push_end = np.array(v_end, dtype=float)

    @staticmethod
    def _world_velocity(q, v) -> np.ndarray:
        q = np.asarray(q).reshape(3, 7)
        vb = np.asarray(v).reshape(3, 6)
        return np.stack([pin.Quaternion(q[k, 3:]).normalized().toRotationMatrix() @ vb[k, :3] for k in range(3)])

    # -- the motion between states (module docstring)
    def _arrays(self):
        self.T = np.asarray(self.t)
        qq = np.asarray(self.q).reshape(len(self.t), 3, 7)
        self.P = qq[:, :, :3]
        quat = qq[:, :, 3:] / np.linalg.norm(qq[:, :, 3:], axis=2, keepdims=True)
        # the geodesic between q and -q is the same rotation: keep consecutive quaternions in one
        # hemisphere (flipping q_(n-1) flips the sign of q_n · q_(n-1), so the signs multiply along n)
        turn = np.where(np.einsum("nki,nki->nk", quat[1:], quat[:-1]) < 0, -1.0, 1.0)
        quat[1:] *= np.cumprod(turn, axis=0)[:, :, None]
        self.quat = quat
        self.QQ = np.asarray(self.Q)
        self.ff0 = max(self.n_push - 1, 0)   # index of the state that starts the free flight

    def state_at(self, t: float) -> State:
        T = self.T
        n = int(np.clip(np.searchsorted(T, t, side="right") - 1, 0, len(T) - 2))
        h = T[n + 1] - T[n]
        s = 0.0 if h <= 0 else min(max((t - T[n]) / h, 0.0), 1.0)
        p = (1 - s) * self.P[n] + s * self.P[n + 1]
        R = np.stack([_slerp(self.quat[n, k], self.quat[n + 1, k], s) for k in range(3)])
        free = n >= self.ff0 and len(self.ff_v) > 0
        if free:
            Qt = self._free_modes(self.QQ[n], self.ff_V[n - self.ff0], s * h)
            v_rel = self.ff_v[n - self.ff0] + self.cm.gravity * s * h - self.cm.vehicle.velocity(t)
        else:
            Qt, v_rel = (1 - s) * self.QQ[n] + s * self.QQ[n + 1], None
        return State(sector_R=R, sector_p=p, vehicle_p=self.cm.vehicle.position(t),
                     modal_amplitudes=Qt if self.cm.elastic else None, sector_v=v_rel)

    def _free_modes(self, Q, V, tau: float) -> np.ndarray:
        """Damped free vibration: Q(τ) = e^{-ζΩτ} [Q cos Ω_d τ + (V + ζΩ Q)/Ω_d sin Ω_d τ]."""
        if not self.cm.elastic:
            return Q
        w, z = self.omega, self.zeta
        wd = w * np.sqrt(1.0 - z * z)
        return np.exp(-z * w * tau) * (Q * np.cos(wd * tau) + (V + z * w * Q) / wd * np.sin(wd * tau))

    def step_speeds(self) -> np.ndarray:
        """Sup of the point speed relative to the vehicle over every step (N-1, 3), module docstring."""
        T = self.T
        h = np.maximum(np.diff(T), 1e-300)[:, None]
        veh = self.cm.vehicle
        vel = np.diff(self.P, axis=0) / h[:, :, None]
        va, vb = veh.velocity(T[:-1])[:, None, :], veh.velocity(T[1:])[:, None, :]
        v_rig = np.maximum(np.linalg.norm(vel - va, axis=2), np.linalg.norm(vel - vb, axis=2))
        theta = geodesic_angle(self.quat[:-1], self.quat[1:])
        nq, dq = _modal_norms(np.ascontiguousarray(self.QQ))                 # (N, 3), (N-1, 3)
        u_max = self.C * np.maximum(nq[:-1], nq[1:])
        udot = self.C * dq / h
        if self.ff_v:
            # √(2E) at the segment start
            e2 = _energy_norms(np.ascontiguousarray(self.QQ[self.ff0:-1]), np.asarray(self.ff_V[:-1]), self.omega)
            u_max[self.ff0:] = self.D * e2
            udot[self.ff0:] = self.C * e2
        return v_rig + theta / h * (self.r_max + u_max) + udot

    def speed_bound(self, ta: float, tb: float) -> np.ndarray:
        T = self.T
        i0 = int(np.clip(np.searchsorted(T, ta, side="right") - 1, 0, len(T) - 2))
        i1 = int(np.clip(np.searchsorted(T, tb, side="left"), i0 + 1, len(T) - 1))
        return self._smax(i0, i1)

    def _smax(self, i0: int, i1: int) -> np.ndarray:
        # a sparse table of maxima: O(1) per query over the ~10⁴ steps
        k = int(math.floor(math.log2(i1 - i0)))
        return np.maximum(self._table[k][i0], self._table[k][i1 - (1 << k)])

    # -- the check
    def finish(self, groups=(), t_run=None) -> tuple[dict, Series]:
        """Certify [0, t_end]; `groups`: sector indices that fly locked together (no pair between them).
        Returns the summary.json clearance block and the history dataset."""
        self._arrays()
        sp = self.step_speeds()
        self._table = [sp]
        while 2 * len(self._table[-1]) > 1 and (1 << len(self._table)) <= len(sp):
            prev, w = self._table[-1], 1 << (len(self._table) - 1)
            self._table.append(np.maximum(prev[:-w], prev[w:]))
        skip = [(a, b) for g in groups for a in g for b in g if a < b]
        self.model = ClearanceModel.from_case(self.case, self.verts, [self.faces] * 3,
                                              modes=self.modes if self.cm.elastic else None, skip_pairs=skip)
        t_end = float(self.T[-1])
        reach = 0.0
        if self.cm.elastic and self.ff_v:
            Q, V = self.QQ[self.ff0], self.ff_V[0]
            reach = self.D * np.sqrt((V ** 2 + (self.omega * Q) ** 2).sum(1))
        res = certify(self.model, self.state_at, 0.0, t_end, self.speed_bound, dt=0.05, refine_budget=4000,
                      relative_acceleration=self.g_rel if self.ff_v else None, reach_margin=reach)
        self.result = res
        summary = res.summary()
        w_s, w_b = res.witness()
        summary.update({"witness_sector_m": w_s.tolist(), "witness_body_m": w_b.tolist(),
                        "check_end_s": float(res.end_time), "check_end_reason": res.end_reason,
                        "evaluations": int(res.evaluations), "check_wall_s": float(res.wall_s)})
        if res.recontact:
            summary["recontact_time_s"] = float(res.recontact_time)
        return summary, self.dataset(res, t_run)

    def dataset(self, res, t_run=None) -> Series:
        """Certified samples (own time axis), the same resampled on the run's time axis `t_run`, and
        the pair states (opened / watched / recontact times)."""
        t_run = self.T if t_run is None else np.asarray(t_run)
        n = np.clip(np.searchsorted(res.times, t_run), 0, len(res.times) - 1)
        # sector-sector samples above the refine band may be loose lower bounds (hulls, bands), and so
        # is any pair's tent fill at a lazy midpoint:
        # "clearance" interpolates every certified sample, "clearance_accurate" only where both
        # neighbouring samples are accurate (sector-body ones are within far_tol), NaN elsewhere
        two_sectors = np.array([p.other >= 0 for p in self.model.pairs])
        loose = ~res.exact & two_sectors[None, :]
        if res.evaluated is not None:
            loose |= ~res.evaluated            # tent fills of lazy midpoints: lower bounds only
        d_run = np.stack([np.interp(t_run, res.times, res.d[:, k]) for k in range(res.d.shape[1])], axis=1)
        i0 = np.clip(np.searchsorted(res.times, t_run, side="right") - 1, 0, len(res.times) - 1)
        i1 = np.minimum(i0 + 1, len(res.times) - 1)
        d_acc = np.where(loose[i0] | loose[i1], np.nan, d_run)
        after_end = t_run > res.end_time
        d_run[after_end] = np.nan
        d_acc[after_end] = np.nan
        pairs = [f"{s}-{b}" for s, b in zip(res.pair_sector, res.pair_body)]
        return Series(
            {
                "clearance": (("time", "pair"), d_run, {"units": "m", "note": "certified samples interpolated; "
                              "sector-sector samples above the refine band may be lower bounds"}),
                "clearance_accurate": (("time", "pair"), d_acc, {"units": "m", "note": "clearance where both "
                                       "neighbouring samples are accurate, else NaN"}),
                "witness_sector": (("time", "pair", "xyz"), res.witness_sector[n], {"units": "m"}),
                "witness_body": (("time", "pair", "xyz"), res.witness_body[n], {"units": "m"}),
                "pair_sector": ("pair", list(res.pair_sector)),
                "pair_body": ("pair", list(res.pair_body)),
                "clearance_certified": (("clearance_time", "pair"), res.d, {"units": "m"}),
                "clearance_lower_bound_only": (("clearance_time", "pair"), loose.astype(np.int8),
                                               {"note": "1: the sample is a lower bound of the clearance"}),
                "clearance_witness_sector": (("clearance_time", "pair", "xyz"), res.witness_sector, {"units": "m"}),
                "clearance_witness_body": (("clearance_time", "pair", "xyz"), res.witness_body, {"units": "m"}),
                "pair_min_m": ("pair", res.pair_min, {"units": "m"}),
                "pair_min_time_s": ("pair", res.pair_min_time, {"units": "s"}),
                "pair_recontact": ("pair", res.pair_recontact.astype(np.int8)),
                "pair_recontact_time_s": ("pair", res.pair_recontact_time, {"units": "s"}),
                "pair_opened_time_s": ("pair", res.opened_time, {"units": "s", "note": "attached before: in "
                                       "contact at t = 0 and not yet opened past the required clearance"}),
                "pair_watch_time_s": ("pair", res.watch_time, {"units": "s", "note": "separating between "
                                      "opened and watched; the min clearance is taken from here"}),
                "pair_allowance_m": ("pair", res.allowance, {"units": "m", "note": "penetration allowed while "
                                     "attached"}),
            },
            coords={"clearance_time": ("clearance_time", res.times, {"units": "s"}), "pair": pairs},
        )
