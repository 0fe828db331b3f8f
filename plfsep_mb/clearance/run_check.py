"""Clearance of a run: the certified recontact check (plfsep_mb.clearance.certify) fed with the simulated
motion, from t = 0 through the push phase and the free flight (DESIGN 2.6).

Collision meshes are the structural model's mesh (the one the mode shapes live on) closed at the
tip by an apex vertex whose mode shapes are the mean of the top row's; vertices are written in
each sector's multibody body frame (origin at its c.g., world axes at t = 0), and so are the mode
shapes, so a vertex is at p + R (X + Φ Q).

State between samples:
* push phase — the recorded samples (every output interval), interpolated linearly in position,
  quaternion (normalized) and modal coordinates; the speed bound is the largest sampled point
  speed plus the largest acceleration times the sample spacing.
* free flight — from the free-flight step at or before t, propagated exactly: ballistic c.g.
  (gravity only), rotation R exp(ω τ) (torque-free over one step), damped free modal vibration.
  The speed bound uses the energy envelope of the modes (free vibration cannot gain energy) and
  the torque-free bound on |ω|.
"""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin
import xarray as xr

from plfsep_mb.clearance.certify import ClearanceModel, State, certify, torque_free_omega_bound
from plfsep_mb.physics.geometry import profile_from_case
from plfsep_mb.run.runner import quads_to_triangles
from plfsep_mb.run.simulate import CoupledModel, Recorder, rot_z


def collision_meshes(cm: CoupledModel, case):
    """Per sector: vertices (V+1, 3) and mode shapes (V+1, 3, m) in the multibody body frame, and the
    shared triangle faces (the FE mesh closed at the tip)."""
    mm = cm.modal
    X = np.asarray(mm.vertices, dtype=float)
    faces = quads_to_triangles(mm.faces)
    top = _top_row(mm)
    tip_world = np.array([0.0, 0.0, profile_from_case(case).height])
    # apex in the reference sector's structural body frame
    tip_struct = mm.body_rotation.T @ (tip_world - mm.cg_vehicle)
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


def _quat_to_R(qxyzw: np.ndarray) -> np.ndarray:
    return pin.Quaternion(np.asarray(qxyzw, dtype=float)).normalized().toRotationMatrix()


def _exp_so3(w: np.ndarray) -> np.ndarray:
    return pin.exp3(np.asarray(w, dtype=float))


class ClearanceTracker:
    """Collects the free-flight states during the run and certifies the clearance at the end."""

    def __init__(self, cm: CoupledModel, case, rec: Recorder, push_index: int, groups=()):
        self.cm = cm
        self.case = case
        self.rec = rec
        self.push_index = push_index
        verts, faces, modes = collision_meshes(cm, case)
        skip = [(a, b) for g in groups for a in g for b in g if a < b]
        self.model = ClearanceModel.from_case(case, verts, [faces] * 3, modes=modes if cm.elastic else None,
                                              skip_pairs=skip)
        if cm.elastic:
            sq = [np.einsum("vim,vim->vm", m, m) for m in modes]           # Σ_i φ_k,i(x)²
            self.C = np.array([math.sqrt(float(x.sum(1).max())) for x in sq])
            w2 = (cm.rec_push.omega.reshape(3, -1)) ** 2
            self.D = np.array([math.sqrt(float((x / w2[k]).sum(1).max())) for k, x in enumerate(sq)])
        self.omega = cm.rec_push.omega.reshape(3, -1) if cm.elastic else np.zeros((3, 0))
        self.zeta = cm.rec_push.zeta.reshape(3, -1) if cm.elastic else np.zeros((3, 0))
        self.ff_t: list[float] = []
        self.ff_state: list[tuple] = []
        self.g_rel = cm.gravity - np.array([0.0, 0.0, cm.vehicle.acceleration])

    @classmethod
    def for_run(cls, cm: CoupledModel, case, rec: Recorder, push_index: int, groups=()) -> "ClearanceTracker":
        """`groups`: lists of sector indices that fly locked together (no clearance between them)."""
        return cls(cm, case, rec, push_index, groups)

    # -- collecting
    def on_sample(self, t: float, q, v, Q, V) -> None:
        p = np.asarray(q).reshape(3, 7)[:, :3].copy()
        quat = np.asarray(q).reshape(3, 7)[:, 3:].copy()
        vb = np.asarray(v).reshape(3, 6)
        R = np.stack([_quat_to_R(x) for x in quat])
        v_w = np.einsum("kij,kj->ki", R, vb[:, :3])
        w_b = vb[:, 3:].copy()
        self.ff_t.append(t)
        self.ff_state.append((p, R, v_w, w_b, np.asarray(Q).reshape(3, -1).copy(), np.asarray(V).reshape(3, -1).copy()))

    # -- state at any time
    def _push_state(self, t: float) -> State:
        rec = self.rec
        ts = np.asarray(rec.t[: self.push_index + 1])
        i = int(np.clip(np.searchsorted(ts, t, side="right") - 1, 0, len(ts) - 2))
        a = 0.0 if ts[i + 1] == ts[i] else (t - ts[i]) / (ts[i + 1] - ts[i])
        a = min(max(a, 0.0), 1.0)
        p = (1 - a) * rec.position[i] + a * rec.position[i + 1]
        quat = (1 - a) * rec.quaternion[i] + a * rec.quaternion[i + 1]
        R = np.stack([_quat_to_R(x) for x in quat])
        Q = (1 - a) * rec.Q[i] + a * rec.Q[i + 1]
        return State(sector_R=R, sector_p=p, vehicle_p=self.cm.vehicle.position(t),
                     modal_amplitudes=Q if self.cm.elastic else None)

    def _ff_index(self, t: float) -> int:
        return int(np.clip(np.searchsorted(self.ff_t, t, side="right") - 1, 0, len(self.ff_t) - 1))

    def _ff_state(self, t: float) -> State:
        k = self._ff_index(t)
        t0 = self.ff_t[k]
        p, R, v_w, w_b, Q, V = self.ff_state[k]
        tau = t - t0
        pos = p + v_w * tau + 0.5 * self.cm.gravity * tau * tau      # ballistic (gravity only)
        Rt = np.stack([R[i] @ _exp_so3(w_b[i] * tau) for i in range(3)])
        Qt = self._free_modes(Q, V, tau) if self.cm.elastic else None
        vel = v_w + self.cm.gravity * tau - self.cm.vehicle.velocity(t)
        return State(sector_R=Rt, sector_p=pos, vehicle_p=self.cm.vehicle.position(t), modal_amplitudes=Qt,
                     sector_v=vel)

    def _free_modes(self, Q, V, tau: float) -> np.ndarray:
        """Damped free vibration: Q(τ) = e^{-ζΩτ} [Q cos Ω_d τ + (V + ζΩ Q)/Ω_d sin Ω_d τ]."""
        w, z = self.omega, self.zeta
        wd = w * np.sqrt(1.0 - z * z)
        return np.exp(-z * w * tau) * (Q * np.cos(wd * tau) + (V + z * w * Q) / wd * np.sin(wd * tau))

    def state_at(self, t: float) -> State:
        if t <= self.rec.t[self.push_index] or not self.ff_t:
            return self._push_state(t)
        # after the push no force acts but gravity: propagating back from the first free-flight
        # sample is as exact as forward
        return self._ff_state(t)

    # -- speed bounds (m/s, per sector, relative to the vehicle)
    def _push_speed(self) -> np.ndarray:
        """Per push sample interval (n-1, 3): the speed of the interpolated motion of any vertex,
        |Δp|/h + θ(ΔR)/h (r_max + |u|max) + max_x |Φ(x) ΔQ|/h, exact for the linear interpolation
        up to the small non-uniformity of the normalized quaternion interpolation (5 % margin)."""
        rec = self.rec
        n = self.push_index + 1
        t = np.asarray(rec.t[:n])
        h = np.maximum(np.diff(t), 1e-15)[:, None]
        p = np.asarray(rec.position[:n])
        quat = np.asarray(rec.quaternion[:n])
        dot = np.abs(np.einsum("nki,nki->nk", quat[1:], quat[:-1]))
        theta = 2.0 * np.arccos(np.clip(dot, -1.0, 1.0))
        v_rigid = np.linalg.norm(np.diff(p, axis=0), axis=2) / h
        vehicle = np.asarray(rec.vehicle[:n])
        v_rigid += np.linalg.norm(np.diff(vehicle, axis=0), axis=1)[:, None] / h
        lever = np.broadcast_to(self.model.r_max, v_rigid.shape).copy()
        v_el = np.zeros_like(v_rigid)
        if self.cm.elastic:
            Q = np.asarray(rec.Q[:n])                                   # (n, 3, m)
            for k in range(3):
                modes = self.model.modes[k]
                u = np.einsum("vim,nm->nvi", modes, Q[:, k])             # (n, V, 3)
                umax = np.linalg.norm(u, axis=2).max(axis=1)
                lever[:, k] += np.maximum(umax[1:], umax[:-1])
                v_el[:, k] = np.linalg.norm(np.diff(u, axis=0), axis=2).max(axis=1) / h[:, 0]
        return 1.05 * (v_rigid + theta / h * lever) + v_el

    def _ff_speed(self, ta: float, tb: float) -> np.ndarray:
        """|v_rel| + |g_rel| h + |ω|max (r_max + u_max) + u̇_max over [ta, tb] from the sample at or
        before ta; elastic bounds by Cauchy–Schwarz on the (non-increasing) modal energy E:
        |u| ≤ D √(2E), |u̇| ≤ C √(2E), D = max_x √(Σ |φ_k|²/Ω_k²), C = max_x √(Σ |φ_k|²)."""
        k = self._ff_index(ta)
        p, R, v_w, w_b, Q, V = self.ff_state[k]
        h = max(tb - self.ff_t[k], 0.0)
        rel = v_w - self.cm.vehicle.velocity(self.ff_t[k])
        out = np.empty(3)
        for i in range(3):
            w_world = R[i] @ w_b[i]
            I_world = R[i] @ self.cm.inertia_world[i] @ R[i].T
            w_max = torque_free_omega_bound(I_world, w_world)
            u_max = udot_max = 0.0
            if self.cm.elastic:
                e2 = math.sqrt(float(np.sum(V[i] ** 2 + (self.omega[i] * Q[i]) ** 2)))
                u_max, udot_max = self.D[i] * e2, self.C[i] * e2
            out[i] = (np.linalg.norm(rel[i]) + np.linalg.norm(self.g_rel) * h
                      + w_max * (self.model.r_max[i] + u_max) + udot_max)
        return out

    def speed_bound(self, ta: float, tb: float) -> np.ndarray:
        t_push = self.rec.t[self.push_index]
        ts = self._push_t
        out = np.zeros(3)
        if ta < t_push:
            i0 = int(np.clip(np.searchsorted(ts, ta, side="right") - 1, 0, len(ts) - 2))
            i1 = int(np.clip(np.searchsorted(ts, min(tb, t_push), side="left"), i0 + 1, len(ts) - 1))
            out = self._push_v[i0:i1].max(axis=0)
        if tb > t_push and self.ff_t:
            out = np.maximum(out, self._ff_speed(max(ta, t_push), tb))
        return out

    # -- the check
    def finish(self) -> tuple[dict, xr.Dataset]:
        """Certify [0, t_end]; returns the summary.json clearance block and the history dataset."""
        self._push_v = self._push_speed()
        self._push_t = np.asarray(self.rec.t[: self.push_index + 1])
        t_end = self.ff_t[-1] if self.ff_t else self.rec.t[self.push_index]
        reach = 0.0
        if self.cm.elastic and self.ff_state:
            _, _, _, _, Q, V = self.ff_state[0]
            reach = np.array([self.D[i] * math.sqrt(float(np.sum(V[i] ** 2 + (self.omega[i] * Q[i]) ** 2)))
                              for i in range(3)])
        # base sampling step; the certificate refines where the speed bound demands it
        res = certify(self.model, self.state_at, 0.0, t_end, self.speed_bound, dt=0.05, refine_budget=4000,
                      relative_acceleration=self.g_rel, reach_margin=reach)
        self.result = res
        summary = res.summary()
        summary.update({"witness_sector_m": res.witness()[0].tolist(), "witness_body_m": res.witness()[1].tolist(),
                        "check_end_s": float(res.end_time), "check_end_reason": res.end_reason,
                        "evaluations": int(res.evaluations), "check_wall_s": float(res.wall_s)})
        if res.recontact:
            summary["recontact_time_s"] = float(res.recontact_time)
        return summary, self.dataset(res)

    def dataset(self, res) -> xr.Dataset:
        """Certified samples (own time axis) and the same resampled on the run's time axis."""
        t_run = np.asarray(self.rec.t)
        n = np.clip(np.searchsorted(res.times, t_run), 0, len(res.times) - 1)
        # sector-sector samples above the refine band may be loose lower bounds (hulls, bands):
        # "clearance" interpolates every certified sample, "clearance_accurate" only where both
        # neighbouring samples are accurate (sector-body ones are within far_tol), NaN elsewhere
        two_sectors = np.array([p.other >= 0 for p in self.model.pairs])
        loose = ~res.exact & two_sectors[None, :]
        d_run = np.stack([np.interp(t_run, res.times, res.d[:, k]) for k in range(res.d.shape[1])], axis=1)
        i0 = np.clip(np.searchsorted(res.times, t_run, side="right") - 1, 0, len(res.times) - 1)
        i1 = np.minimum(i0 + 1, len(res.times) - 1)
        d_acc = np.where(loose[i0] | loose[i1], np.nan, d_run)
        after_end = t_run > res.end_time
        d_run[after_end] = np.nan
        d_acc[after_end] = np.nan
        pairs = [f"{s}-{b}" for s, b in zip(res.pair_sector, res.pair_body)]
        return xr.Dataset(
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
            },
            coords={"clearance_time": ("clearance_time", res.times, {"units": "s"}), "pair": pairs},
        )
