"""Elastic motion of a sector: decoupled damped modal oscillators, exact piecewise-linear recurrence.

Each sector carries mass-normalized modal coordinates Q (paper Eq 13 / 15, DESIGN 2.4-2.5):

    Q_i'' + 2 zeta_i Omega_i Q_i' + Omega_i^2 Q_i = f_i(t),    f = Phi^T F   (generalized force, N*m/sqrt(kg) ...)

Omega [rad/s], zeta [-], Q in modal units (u = Phi Q [m] with Phi^T M Phi = I), f in the same modal units
per s^2. With f linear in time over each step [t_n, t_n + h] ("first-order hold"), the response is exact
(the convolution / Duhamel integral in closed form; Clough & Penzien, "Dynamics of Structures", and
Chopra, "Dynamics of Structures", sec. 5.2, "Interpolation of excitation"):

    Q_{n+1} = a_qq Q_n + a_qv V_n + b_q0 f_n + b_q1 f_{n+1}
    V_{n+1} = a_vq Q_n + a_vv V_n + b_v0 f_n + b_v1 f_{n+1}

The coefficients are computed once, for any Omega*h >= 0 and any zeta >= 0 (under-, critically and
over-damped), as the blocks of the matrix exponential of the dimensionless augmented system (state
(Q, h V), input f and its slope; the "phi-functions" of exponential integrators):

    expm([[S, e2, 0], [0, 0, 1], [0, 0, 0]]) = [[e^S, phi1(S) e2, phi2(S) e2], ...],
    S = [[0, 1], [-w^2, -2 zeta w]],   w = Omega h,

by ``scipy.linalg.expm`` for w <= 1 (its results kept in the on-disk cache, keyed by the matrices'
bytes and the installed scipy and numpy: a warm run does not import scipy.linalg) and in closed
form (e^S a damped rotation, phi_k by S^-1) for w > 1, where the scaling-and-squaring of a stiff
non-normal matrix would lose digits. Because the recurrence is the exact solution, it is unconditionally stable (spectral radius e^{-zeta w} <= 1) for any Omega*h, and exact for any
piecewise-linear force history. Omega -> 0 is handled exactly (the coefficients tend to the double
integrator Q'' = f); it should not arise, since the rigid-body modes are carried by the free-flyer.

Coupling note (mean axes). The free-flyer frame of a sector is at its c.g. and the retained elastic
modes are orthogonal to the six rigid-body modes (mass-orthogonal: the elastic motion carries no linear
or angular momentum about the c.g. to first order), i.e. the body frame is the mean-axis frame.
The rigid and elastic equations then decouple to first order in the elastic displacement: the rigid
body moves under the resultant wrench of the joint forces, the modes under their projection Phi^T F.
Neglected are the second-order couplings (the inertia change with deformation, the relative angular
momentum of the vibration, and the centrifugal / Coriolis loads of rotation on the modes): the sectors
turn at < 1 rad/s while the joint loads are tens of kN, so these are small. The paper's Eq 15 makes
the same approximation (decoupled modal equations with the joint forces on the right).

In the coupled loop the forces are evaluated from the previous step's displacements (paper; DESIGN
2.5), so f_{n+1} is not known when stepping: pass f1 = f0 (zero-order hold, exact for a force constant
over the step) unless a better estimate is at hand.

Kernels: the step is compiled (`core.modal`); SI, no I/O. Arrays are flat over modes (concatenate the sectors' modes freely).
"""

from __future__ import annotations

import functools
import hashlib
import importlib.util
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from plfsep_mb.core import modal as core_modal
from plfsep_mb.physics.structure import cache as structure_cache


@dataclass(frozen=True)
class ModalRecurrence:
    """Precomputed exact ramp-invariant recurrence coefficients for a set of modes (model data).

    omega [rad/s], zeta [-], dt [s]; a_* (state transition), b_*0 / b_*1 (weights of the force at the
    start / end of the step). All coefficient arrays have the shape of ``omega``.
    """

    omega: np.ndarray
    zeta: np.ndarray
    dt: float
    a_qq: np.ndarray
    a_qv: np.ndarray
    a_vq: np.ndarray
    a_vv: np.ndarray
    b_q0: np.ndarray
    b_q1: np.ndarray
    b_v0: np.ndarray
    b_v1: np.ndarray

    @functools.cached_property
    def coef(self) -> np.ndarray:
        """The coefficients packed as ``core.modal``'s ``coef`` (8, n), made once (writable, so that
        the kernel keeps its one compiled signature; not to be changed)."""
        return recurrence_coefficients(self)


def _expm_one_thread(M: np.ndarray) -> np.ndarray:
    """``scipy.linalg.expm`` of each 4x4 slice of M with BLAS/LAPACK on one thread: OpenBLAS hands
    even a 4x4 to its threads, and on a loaded 2-core machine the hand-off costs 4-20 ms per matrix
    against 1 us on one thread (measured); the result is the same to the bit."""
    # scipy.linalg (0.15 s of import with the numpy.ma, f2py ... it pulls in) only on a cache miss
    from scipy.linalg import expm
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=1, user_api="blas"):
        return expm(M)


def _scipy_stamp() -> str:
    """The installed scipy (its folder and the bytes of its version.py, which name the release and
    git revision) without importing it: expm's last bits are scipy's (and its bundled LAPACK's)."""
    spec = importlib.util.find_spec("scipy")
    if spec is None or spec.origin is None:
        return "missing"
    version = Path(spec.origin).with_name("version.py")
    try:
        return f"{version.parent}:{hashlib.sha256(version.read_bytes()).hexdigest()}"
    except OSError:
        return f"{version.parent}:no version.py"


def _expm_cached(M: np.ndarray) -> np.ndarray:
    """:func:`_expm_one_thread` of the stack of matrices M, through the on-disk cache (folder
    ``expm``) keyed by M's bytes, dtype and shape and the installed scipy and numpy."""
    M = np.ascontiguousarray(M, dtype=float)
    inputs = {
        "what": "scipy.linalg.expm of each slice",
        "matrices_sha256": hashlib.sha256(M.tobytes()).hexdigest(),
        "dtype": M.dtype.str,
        "shape": list(M.shape),
        "scipy": _scipy_stamp(),
        "numpy": np.__version__,
    }
    E, _ = structure_cache.cached_array(inputs, lambda: _expm_one_thread(M), folder="expm")
    return E


def _augmented_exponentials(w: np.ndarray, zeta: np.ndarray) -> np.ndarray:
    """Blocks of expm of the 4x4 dimensionless augmented oscillator for each w = Omega h; shape (n, 2, 4).

    Columns: e^S (2 columns, state (Q, h V)), phi1(S) e2 (unit constant input), phi2(S) e2 (unit ramp).
    w <= 1: ``scipy.linalg.expm`` of the augmented matrix (norm <= 3: accurate to round-off, and exact
    in the limit w -> 0). w > 1: e^S in closed form (damped rotation; its determinant is e^{-2 zeta w}
    to round-off, so the recurrence never amplifies) and phi1 = S^-1 (e^S - I), phi2 = S^-1 (phi1 - I),
    which are well conditioned there.
    """
    n = w.size
    out = np.zeros((n, 2, 4))
    small = w <= 1.0
    if np.any(small):
        ws, zs = w[small], zeta[small]
        # each distinct (w, zeta) once: the sectors share their modes (expm is per slice, so the same bits)
        wz, inverse = np.unique(np.stack([ws, zs], axis=1), axis=0, return_inverse=True)
        M = np.zeros((wz.shape[0], 4, 4))
        M[:, 0, 1] = 1.0
        M[:, 1, 0] = -wz[:, 0] * wz[:, 0]
        M[:, 1, 1] = -2.0 * wz[:, 1] * wz[:, 0]
        M[:, 1, 2] = 1.0
        M[:, 2, 3] = 1.0
        out[small] = _expm_cached(M)[inverse.ravel(), 0:2, :]
    big = ~small
    if np.any(big):
        wb, zb = w[big], zeta[big]
        a = zb * wb
        under = zb <= 1.0
        # under/critically damped: cos b and sin(b)/b, b = w sqrt(1 - zeta^2)
        bu = wb * np.sqrt(np.where(under, 1.0 - zb * zb, 0.0))
        cu = np.exp(-a) * np.cos(bu)
        su = np.exp(-a) * np.where(bu > 0.0, np.sin(bu) / np.where(bu > 0.0, bu, 1.0), 1.0)
        # over-damped: cosh b and sinh(b)/b with b = w sqrt(zeta^2 - 1), written to avoid inf * 0
        bo = wb * np.sqrt(np.where(under, 0.0, zb * zb - 1.0))
        co = 0.5 * (np.exp(bo - a) + np.exp(-bo - a))
        so = np.where(
            bo < 1.0,
            np.exp(-a) * np.sinh(np.minimum(bo, 1.0)) / np.where(bo > 0.0, bo, 1.0),
            (np.exp(bo - a) - np.exp(-bo - a)) / (2.0 * np.where(bo > 0.0, bo, 1.0)),
        )
        c = np.where(under, cu, co)
        sb = np.where(under, su, so)
        E = np.empty((wb.size, 2, 2))
        E[:, 0, 0] = c + a * sb
        E[:, 0, 1] = sb
        E[:, 1, 0] = -wb * wb * sb
        E[:, 1, 1] = c - a * sb
        # S^-1 = (1 / w^2) [[-2 zeta w, -1], [w^2, 0]]
        def s_inv(x0, x1):
            return (-2.0 * zb * wb * x0 - x1) / (wb * wb), x0

        p10, p11 = s_inv(E[:, 0, 1], E[:, 1, 1] - 1.0)
        p20, p21 = s_inv(p10, p11 - 1.0)
        out[big, :, 0:2] = E
        out[big, 0, 2], out[big, 1, 2] = p10, p11
        out[big, 0, 3], out[big, 1, 3] = p20, p21
    return out


def modal_recurrence(omega, zeta, dt: float) -> ModalRecurrence:
    """Coefficients of the exact piecewise-linear recurrence for modes (omega [rad/s], zeta [-]) and step dt [s].

    Raises ``ValueError`` for a negative or non-finite frequency or damping ratio, or dt <= 0.
    """
    om = np.atleast_1d(np.asarray(omega, dtype=float))
    ze = np.broadcast_to(np.asarray(zeta, dtype=float), om.shape).astype(float)
    if not (np.all(np.isfinite(om)) and np.all(om >= 0.0)):
        bad = int(np.flatnonzero(~(np.isfinite(om) & (om >= 0.0)))[0])
        raise ValueError(f"modal_recurrence: mode {bad} has frequency {om[bad]!r} rad/s (need finite, >= 0)")
    if not (np.all(np.isfinite(ze)) and np.all(ze >= 0.0)):
        bad = int(np.flatnonzero(~(np.isfinite(ze) & (ze >= 0.0)))[0])
        raise ValueError(f"modal_recurrence: mode {bad} has damping ratio {ze[bad]!r} (need finite, >= 0)")
    if not (np.isfinite(dt) and dt > 0.0):
        raise ValueError(f"modal_recurrence: dt must be positive, got {dt!r}")
    h = float(dt)
    E = _augmented_exponentials(om * h, ze)
    # Dimensionless state (Q, h V) and input h^2 f: map the blocks back to physical units.
    phi1 = E[:, 0:2, 2]  # response to a unit constant input over the step
    phi2 = E[:, 0:2, 3]  # response to a unit ramp (0 at the start, 1 at the end)
    arrays = dict(
        a_qq=E[:, 0, 0],
        a_qv=h * E[:, 0, 1],
        a_vq=E[:, 1, 0] / h,
        a_vv=E[:, 1, 1],
        b_q0=h * h * (phi1[:, 0] - phi2[:, 0]),
        b_q1=h * h * phi2[:, 0],
        b_v0=h * (phi1[:, 1] - phi2[:, 1]),
        b_v1=h * phi2[:, 1],
    )
    for a in (*arrays.values(), om, ze):
        a.setflags(write=False)
    return ModalRecurrence(omega=om, zeta=ze, dt=h, **arrays)


def recurrence_coefficients(rec: ModalRecurrence) -> np.ndarray:
    """The coefficients packed as ``core.modal``'s ``coef`` (8, n)."""
    return np.stack([rec.a_qq, rec.a_qv, rec.a_vq, rec.a_vv, rec.b_q0, rec.b_q1, rec.b_v0, rec.b_v1])


def modal_step(rec: ModalRecurrence, Q, V, f0, f1=None):
    """Advance modal displacements Q and velocities V by one step ``rec.dt`` (exact for f linear in the step).

    f0, f1: modal forces at the start and end of the step (f1 defaults to f0, zero-order hold).
    Returns (Q_new, V_new). The recurrence of the module docstring (Chopra sec. 5.2), by the kernel
    ``core.modal.modal_step`` the coupled run uses.
    """
    Q = np.ascontiguousarray(Q, dtype=float)
    V = np.ascontiguousarray(V, dtype=float)
    f0 = _force_like(f0, Q)
    f1 = f0 if f1 is None else _force_like(f1, Q)
    Qn, Vn = np.empty_like(Q), np.empty_like(V)
    core_modal.modal_step(rec.coef, Q.ravel(), V.ravel(), f0.ravel(), f1.ravel(),
                          Qn.ravel(), Vn.ravel())
    return Qn, Vn


def _force_like(f, Q: np.ndarray) -> np.ndarray:
    """f as a contiguous float array of Q's shape (broadcast if it is not; a step of the free flight
    passes one of that shape, and broadcast_to took 2 of its 7 µs)."""
    if isinstance(f, np.ndarray) and f.shape == Q.shape and f.dtype == np.float64:
        return np.ascontiguousarray(f)
    return np.ascontiguousarray(np.broadcast_to(np.asarray(f, dtype=float), Q.shape))


def modal_energy(omega, Q, V) -> tuple[float, float]:
    """(strain, kinetic) energy [J] of mass-normalized modes: 1/2 sum Omega^2 Q^2, 1/2 sum V^2."""
    return core_modal.modal_energy(np.ascontiguousarray(omega, dtype=float).ravel(),
                                   np.ascontiguousarray(Q, dtype=float).ravel(),
                                   np.ascontiguousarray(V, dtype=float).ravel())


@dataclass
class ModalState:
    """Per-run modal state of one or several sectors: Q (modal displacements), V (their rates)."""

    Q: np.ndarray
    V: np.ndarray

    @classmethod
    def zeros(cls, n_modes: int) -> "ModalState":
        return cls(np.zeros(n_modes), np.zeros(n_modes))
