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
and the elastic terms from a per-mode bound x_k of |Q̇_k| (a_k of |Q_k|) over the step:
push, linear Q:  x_k = |Q_b,k - Q_a,k| / h,  a_k = max(|Q_a,k|, |Q_b,k|);
free flight:     x_k = √(Q̇_k² + Ω_k² Q_k²),  a_k = x_k / Ω_k  at the step start (each mode's energy
                 ½ (Q̇_k² + Ω_k² Q_k²) does not grow in free damped vibration, ζ ≥ 0).
A surface point interpolates its triangle's vertices, so |u̇| ≤ max_v |Σ_k φ_k(v) Q̇_k|; over the
vertices v of a cluster c (SPEED_BANDS meridional bands of equal vertex count) that is at most
  min(Σ_k W_ck x_k, F_c |x|),  W_ck = max_(v in c) |φ_k(v)|,  F_c = max_(v in c) √(Σ_k |φ_k(v)|²)
(triangle inequality; Cauchy–Schwarz), and u̇_max is the largest over the clusters; u_max likewise
from a_k, also at most the Cauchy–Schwarz bounds C max(|Q_a|, |Q_b|) (push) and D √(2E_a) (free
flight, E = ½ Σ (Q̇² + Ω² Q²)), C = max_x √(Σ_k |φ_k(x)|²), D = max_x √(Σ_k |φ_k(x)|²/Ω_k²).
"""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin
from numba import njit

from plfsep_mb.background import low_priority_pool
from plfsep_mb.clearance.bounds import modal_energy_envelope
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


#: meridional vertex bands of the elastic speed bound (module docstring): 32 puts it within 1.16 of
#: the per-vertex bound on average on titan4-flight (1.47 at worst), 16 within 1.23 (1.57)
SPEED_BANDS = 32


def speed_weights(X: np.ndarray, norms2: np.ndarray, n_bands: int = SPEED_BANDS):
    """Per meridional band c of the vertices X (V, 3) (by body z, equal counts): W (n_c, m) = max_(v in c)
    |φ_k(v)| and F (n_c,) = max_(v in c) √(Σ_k |φ_k(v)|²), from the squared mode-shape norms
    norms2 (V, m) = |φ_k(v)|² (module docstring)."""
    bands = np.array_split(np.argsort(X[:, 2], kind="stable"), min(n_bands, len(X)))
    W = np.sqrt(np.stack([norms2[b].max(axis=0) for b in bands]))
    total = norms2.sum(axis=1)
    F = np.array([math.sqrt(float(total[b].max())) for b in bands])
    return W, F


#: steps per block of elastic_speed_bounds (the per-mode bounds of a block stay in cache for its BLAS product)
SPEED_BLOCK = 256


def elastic_speed_bounds(QQ, h, W, F, phi_max, C, D, ff0=None, ffV=None, omega=None, block: int = SPEED_BLOCK,
                         ahead=None):
    """Per step and sector (N-1, 3): the bounds u_max and u̇_max of the module docstring, from modal
    coordinates QQ (N, 3, m), step lengths h (N-1,), the band weights W (3, n_c, m), F (3, n_c), the
    mode maxima phi_max (3, m) = max_v |φ_k(v)| and the Cauchy–Schwarz constants C, D (3,); steps from
    ff0 on are free flight from the modal velocities ffV (N-1-ff0, 3, m) (omega (3, m), rad/s).
    ahead: push_mode_bounds of the first steps (whole blocks), made before: their per-mode bounds are
    not made again (the same numbers: each step's are its own, the blocks the same)."""
    N, m = QQ.shape[0], QQ.shape[-1]
    u_max, udot = np.zeros((N - 1, 3)), np.zeros((N - 1, 3))
    if m == 0 or N < 2:
        return u_max, udot
    if ff0 is None:
        ff0, ffV, omega = N - 1, np.zeros((0, 3, m)), np.ones((3, m))
    QQ, ffV, omega = np.ascontiguousarray(QQ), np.ascontiguousarray(ffV), np.ascontiguousarray(omega)
    X, XN, U = ahead if ahead is not None else (np.empty((3, 0, m)), np.empty((3, 0)), np.empty((0, 3)))
    n_ahead = len(U)
    if n_ahead % block or n_ahead > min(ff0, N - 1) or X.shape[1:] != (n_ahead, m):
        raise ValueError(f"elastic_speed_bounds: {n_ahead} steps made ahead do not fit the push's whole blocks")
    u_max[:n_ahead] = U
    x, xn = np.empty((block, m)), np.empty(block)
    for k in range(3):
        for n0 in range(0, N - 1, block):
            n1 = min(n0 + block, N - 1)
            if n1 <= n_ahead:
                xb, xnb = X[k, n0:n1], XN[k, n0:n1]
            else:
                _mode_bounds(QQ, h, int(ff0), ffV, omega[k], k, float(C[k]), float(D[k]), phi_max[k], n0, n1, x, xn,
                             u_max[:, k])
                xb, xnb = x[:n1 - n0], xn[:n1 - n0]
            udot[n0:n1, k] = np.minimum(xb @ W[k].T, xnb[:, None] * F[k][None, :]).max(axis=1)
    return u_max, udot


def push_mode_bounds(QQ, h, phi_max, C, block: int = SPEED_BLOCK):
    """The `ahead` of elastic_speed_bounds for the whole blocks of push-phase steps: QQ (N, 3, m) the
    push's states, h (N-1,) its steps. Returns X (3, n, m), XN (3, n), U (n, 3): the per-mode bounds of
    |Q̇|, their norms and u_max of the first n = block ⌊(N-1)/block⌋ steps. Made on a second thread
    during the free flight (_mode_bounds releases the GIL)."""
    N, m = QQ.shape[0], QQ.shape[-1]
    n = (N - 1) // block * block
    X, XN, U = np.empty((3, n, m)), np.empty((3, n)), np.zeros((n, 3))
    QQ, none, ones = np.ascontiguousarray(QQ), np.zeros((0, 3, m)), np.ones((3, m))
    for k in range(3):
        for n0 in range(0, n, block):
            _mode_bounds(QQ, h, N - 1, none, ones[k], k, float(C[k]), 0.0, phi_max[k], n0, n0 + block,
                         X[k, n0:n0 + block], XN[k, n0:n0 + block], U[:, k])
    return X, XN, U


@njit(cache=True, nogil=True)
def _mode_bounds(QQ, h, ff0, ffV, omega, k, C, D, phi_max, n0, n1, x, xn, u_max):
    """Steps n0 ≤ n < n1 of sector k: the per-mode bounds x[n - n0] of |Q̇| and their norm xn, and
    u_max[n] = min(Σ_j φmax_j a_j, Cauchy–Schwarz) from the per-mode bounds a of |Q| (module docstring)."""
    m = QQ.shape[2]
    for n in range(n0, n1):
        r = n - n0
        sx = sa = sb = tri = 0.0
        if n < ff0:
            inv_h = 1.0 / h[n]
            for j in range(m):
                qa, qb = QQ[n, k, j], QQ[n + 1, k, j]
                x[r, j] = abs(qb - qa) * inv_h
                sx += x[r, j] * x[r, j]
                sa += qa * qa
                sb += qb * qb
                tri += phi_max[j] * max(abs(qa), abs(qb))
            u_max[n] = min(tri, C * math.sqrt(max(sa, sb)))
        else:
            for j in range(m):
                v, wq = ffV[n - ff0, k, j], omega[j] * QQ[n, k, j]
                x[r, j] = math.sqrt(v * v + wq * wq)
                sx += x[r, j] * x[r, j]
                tri += phi_max[j] * x[r, j] / omega[j]
            u_max[n] = min(tri, D * math.sqrt(sx))
        xn[r] = math.sqrt(sx)


#: the most memory a _Rows reserves up front (bytes); beyond it, it grows by doubling
ROWS_RESERVE_BYTES = 1 << 28


class _Rows:
    """Equal-shape arrays appended one by one into one growing array, so that the record is an array
    without a copy at the end; np.asarray and slices give views. `capacity` (rows, e.g. the most
    states a run can have) is reserved at the first append, up to ROWS_RESERVE_BYTES: the pages the
    rows never reach are never touched, while growing by doubling copies and faults in about four
    times the memory the rows fill (0.1-0.2 s of a titan4-flight run, measured); past the reserve
    the capacity doubles when full."""

    def __init__(self, capacity: int = 64):
        self._a, self._n, self._capacity = None, 0, max(int(capacity), 1)

    def append(self, row) -> None:
        row = np.asarray(row, dtype=float)
        if self._a is None:
            rows = min(self._capacity, max(ROWS_RESERVE_BYTES // max(row.nbytes, 1), 64))
            self._a = np.empty((rows,) + row.shape)
        elif self._n == len(self._a):
            grown = np.empty((2 * len(self._a),) + self._a.shape[1:])
            grown[:self._n] = self._a
            self._a = grown
        self._a[self._n] = row
        self._n += 1

    def __len__(self) -> int:
        return self._n

    def __array__(self, dtype=None, copy=None):
        return np.empty(0) if self._a is None else self._a[:self._n]

    def __getitem__(self, k):
        return self.__array__()[k]


def max_states(cm) -> tuple[int, int]:
    """Upper bounds of the states a run hands the check: push phase (t = 0 and every step up to
    push_t_max) and free flight (every step to t_end, and the push's last state that starts it)."""
    n_push = int(math.ceil(cm.push_t_max / cm.dt - 1e-9)) + 1
    n_free = int(math.ceil(cm.t_end / cm.free_dt)) + 2
    return n_push, n_free


class ClearanceCheck:
    """Observer of one run: collects every integrator state, certifies the clearance at the end."""

    def __init__(self, cm, case):
        self.cm, self.case = cm, case
        self.verts, self.faces, self.modes = collision_meshes(cm, case)
        self.r_max = np.array([np.linalg.norm(v, axis=1).max() for v in self.verts])
        self.omega = cm.rec_push.omega.reshape(3, -1) if cm.elastic else np.zeros((3, 0))
        self.zeta = cm.rec_push.zeta.reshape(3, -1) if cm.elastic else np.zeros((3, 0))
        self.set_speed_weights(self.verts, self.modes)
        self.t: list[float] = []
        self.q: list[np.ndarray] = []      # (21,) pinocchio configuration (3 free flyers)
        n_push, n_free = max_states(cm)
        self.Q = _Rows(n_push + n_free)    # (3, m) modal coordinates
        self.n_push = 0                    # states of the push phase (including t = 0)
        self.ff_twist: list[np.ndarray] = []  # per free-flight state: (18,) generalized velocity
        self._ff_v: dict[int, np.ndarray] = {}  # world c.g. velocities of the free-flight states asked for
        self.ff_V = _Rows(n_free)          # per free-flight state: (3, m) modal velocities
        self.last_push_V = None            # the caller's array (the push's last state is not changed after)
        self.g_rel = cm.gravity - np.array([0.0, 0.0, cm.vehicle.acceleration])
        self.result = None
        self._push_bounds = None            # Future of push_mode_bounds (push_finished)

    def set_speed_weights(self, verts, modes) -> None:
        """The constants of the elastic speed bound (module docstring) from the vertices (V, 3) and mode
        shapes (V, 3, m) of each sector."""
        m = modes[0].shape[-1]
        self._norms2 = sq = [np.einsum("vim,vim->vm", mo, mo) for mo in modes]             # Σ_i φ_k,i(x)²
        self.C = np.array([math.sqrt(float(x.sum(1).max())) if m else 0.0 for x in sq])
        self.D = np.array([math.sqrt(float((x / self.omega[k] ** 2).sum(1).max())) if m else 0.0
                           for k, x in enumerate(sq)])
        self.phi_max = np.array([np.sqrt(x.max(axis=0)) for x in sq]).reshape(3, m)
        w = [speed_weights(X, x) for X, x in zip(verts, sq)]
        self.W, self.F = np.array([a for a, _ in w]), np.array([b for _, b in w])

    # -- observing the run
    def on_push_step(self, t: float, q, Q, V=None) -> None:
        """State after a push-phase integrator step (and the initial state at t = 0)."""
        self.t.append(float(t))
        self.q.append(np.array(q, dtype=float))
        self.Q.append(np.asarray(Q).reshape(3, -1))
        self.last_push_V = V
        self.n_push = len(self.t)

    def on_free_flight_step(self, t: float, q, v, Q, V) -> None:
        """State after a free-flight step (run_free_flight's on_sample)."""
        if len(self.ff_twist) == 0 and self.n_push:
            # the push's last state starts the first free-flight segment
            self.ff_twist.append(self._v_push_end)
            V0 = self.last_push_V
            self.ff_V.append(np.asarray(V0).reshape(3, -1) if V0 is not None else np.zeros_like(self.Q[-1]))
        self.t.append(float(t))
        self.q.append(np.array(q, dtype=float))
        self.Q.append(np.asarray(Q).reshape(3, -1))
        self.ff_twist.append(np.array(v, dtype=float))
        self.ff_V.append(np.asarray(V).reshape(3, -1))

    def push_finished(self, v_end) -> None:
        """The push phase ended with generalized velocity v_end (and the free flight starts): the
        per-mode speed bounds of its steps are made on a second thread meanwhile (push_mode_bounds)."""
        self._v_push_end = np.array(v_end, dtype=float)
        if self.cm.elastic and self.n_push > SPEED_BLOCK:
            QQ = np.asarray(self.Q)[:self.n_push]      # (the rows the free flight appends come after)
            h = np.maximum(np.diff(np.asarray(self.t[:self.n_push])), 1e-300)
            pool = low_priority_pool("clearance-speed")
            self._push_bounds = pool.submit(push_mode_bounds, QQ, h, self.phi_max, self.C)
            pool.shutdown(wait=False)

    def ff_velocity(self, i: int) -> np.ndarray:
        """World c.g. velocities (3, 3) of free-flight state i (made when first asked for: the check
        asks for a few hundred of the thousands of states)."""
        v = self._ff_v.get(i)
        if v is None:
            v = self._ff_v[i] = self._world_velocity(self.q[self.ff0 + i], self.ff_twist[i])
        return v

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
        free = n >= self.ff0 and len(self.ff_twist) > 0
        if free:
            Qt = self._free_modes(self.QQ[n], self.ff_V[n - self.ff0], s * h)
            v_rel = self.ff_velocity(n - self.ff0) + self.cm.gravity * s * h - self.cm.vehicle.velocity(t)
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
        free = (self.ff0, self.ff_V[:-1], self.omega) if self.ff_twist else ()
        ahead = getattr(self, "_push_bounds", None)
        u_max, udot = elastic_speed_bounds(self.QQ, h[:, 0], self.W, self.F, self.phi_max, self.C, self.D, *free,
                                           ahead=ahead.result() if ahead is not None else None)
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
        from threadpoolctl import threadpool_limits

        # one BLAS thread: the check's products are small (a 2201 × 32 matrix-vector product, blocks of
        # 256 steps), and a second thread cost 1.4 against 0.8 s of CPU on titan4-flight (2 cores, loaded)
        with threadpool_limits(1, user_api="blas"):
            return self._finish(groups, t_run)

    def _finish(self, groups, t_run):
        self._arrays()
        sp = self.step_speeds()
        self._table = [sp]
        while 2 * len(self._table[-1]) > 1 and (1 << len(self._table)) <= len(sp):
            prev, w = self._table[-1], 1 << (len(self._table) - 1)
            self._table.append(np.maximum(prev[:-w], prev[w:]))
        skip = [(a, b) for g in groups for a in g for b in g if a < b]
        self.model = ClearanceModel.from_case(self.case, self.verts, [self.faces] * 3,
                                              modes=self.modes if self.cm.elastic else None, skip_pairs=skip,
                                              mode_norms2=self._norms2 if self.cm.elastic else None)
        t_end = float(self.T[-1])
        reach = 0.0
        if self.cm.elastic and self.ff_twist:
            Q, V = self.QQ[self.ff0], self.ff_V[0]
            # |u| for all later times: each mode's amplitude stays within √(Q² + (Q̇/Ω)²)
            amp, _ = modal_energy_envelope(Q, V, self.omega)
            reach = np.minimum(self.D * np.sqrt((V ** 2 + (self.omega * Q) ** 2).sum(1)), (amp * self.phi_max).sum(1))
        res = certify(self.model, self.state_at, 0.0, t_end, self.speed_bound, dt=0.05, refine_budget=4000,
                      relative_acceleration=self.g_rel if self.ff_twist else None, reach_margin=reach)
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
