"""Rigid multibody model of the fairing sectors on Pinocchio, and the prescribed vehicle motion (DESIGN 2.5).

Model. One ``pin.Model`` with one free-floating (6-DOF) body per sector ("S1", "S2", "S3"), attached to
the universe with identity placement:

* the body frame origin is the sector c.g. and its axes are the GLOBAL axes at t = 0 (not the principal
  axes), so the structural model's coordinates, mode shapes and joint tangents are body-frame vectors
  as they are, and the inertia tensor about the c.g. is given in global axes (full 3x3, not diagonal);
* the configuration of sector k is ``q[7k:7k+7] = [x y z qx qy qz qw]``: world position of its c.g. and
  body-to-world orientation; ``q0`` = (c.g., identity);
* ``model.gravity`` is the uniform gravity of the environment (see ``environment_gravity``).

Two realizations of the floating joint (``floating=``), same q layout:

* ``"freeflyer"`` (default): Pinocchio's ``JointModelFreeFlyer``; ``v = [v_cg, w]`` both in the body
  frame (SE(3) twist). Its Lie-group step couples translation to rotation, so with ``rigid_step`` the
  momentum is conserved only to the scheme's order (O(h^2) drift for "midpoint"); a caller that needs
  round-off momentum must update the c.g. velocity in world axes itself, or use "split".
* ``"split"``: a ``JointModelTranslation`` followed by a ``JointModelSpherical`` carrying the
  body. ``v[6k:6k+6] = [v_cg (world frame), w (body frame)]``. The c.g. translation is then integrated
  in world coordinates, so each sector's momentum changes by exactly h * sum(F) per step and internal
  joint forces leave the total linear momentum zero to round-off (issue 5's momentum check) with
  ``rigid_step`` and ``world_wrench_fext``, at second order (recommended for the coupled loop).

The sector's joint (the spherical one for "split") has the sector's name; external forces go on it.

The vehicle (booster + payload) is NOT a Pinocchio joint: its motion is prescribed (``VehicleMotion``), it
exchanges no force with the sectors during the push phase, and it enters only the relative rates and the
clearance. Ground test (AEDC): vehicle at rest, gravity -g e_z on the sectors. Flight: the computation
is done in the frame falling freely with the vehicle's gravity (uniform gravity acts equally on all
bodies, so it drops out of every relative quantity): ``model.gravity = 0`` and the vehicle moves with its
sensed (thrust) acceleration a along +e_z.

Time stepping (``rigid_step``): external wrenches go to ``pin.aba`` as one ``pin.Force`` per joint in
the joint's local frame, and configurations are advanced with ``pin.integrate`` (the Lie-group
exponential; never by adding to the quaternion). Two schemes:

* ``"midpoint"`` (default): explicit midpoint rule on the Lie group (Runge-Kutta-Munthe-Kaas order 2):
  ``a1 = aba(q, v); q_m = q (+) v h/2; v_m = v + a1 h/2; a_m = aba(q_m, v_m); q+ = q (+) v_m h; v+ = v + a_m h``.
  Global order 2 (shown in tests/test_multibody_rigid.py).
* ``"euler"``: semi-implicit (symplectic) Euler ``v+ = v + h aba(q, v); q+ = q (+) v+ h``. Global order 1.

External forces: a list of ``pin.Force`` in the local frames (held fixed in the BODY frames over the
step), or a callable ``fext(q, v) -> list[pin.Force]`` re-evaluated at the midpoint. Joint forces are
world-frame, equal and opposite: pass them with ``world_wrench_fext`` (held fixed in the WORLD frame over
the step), which keeps Newton's third law exact at every stage.

Kernels take NumPy arrays in SI (kg, m, kg m^2, N, N m, s); no I/O, no case imports.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np
import pinocchio as pin

from plfsep_mb.core import rotation as core_rotation
from plfsep_mb.physics.topology import SECTORS

SECTOR_NAMES = SECTORS


def environment_gravity(kind: str, g: float) -> np.ndarray:
    """Gravity vector [m/s^2] in the simulation frame: ground -> (0, 0, -g); flight -> 0 (free-falling frame)."""
    if kind == "ground":
        return np.array([0.0, 0.0, -float(g)])
    if kind == "flight":
        return np.zeros(3)
    raise ValueError(f"environment kind must be 'ground' or 'flight', got {kind!r}")


@dataclass(frozen=True)
class VehicleMotion:
    """Prescribed rigid translation of the vehicle along e_z (no rotation): z(t) = z0 + 1/2 a t^2.

    acceleration a [m/s^2]: 0 for the ground test, the sensed axial acceleration in flight; z0 [m].
    """

    acceleration: float = 0.0
    z0: float = 0.0

    def position(self, t) -> np.ndarray:
        """Vehicle reference-point position(s) [m], shape (..., 3)."""
        t = np.asarray(t, dtype=float)
        out = np.zeros(t.shape + (3,))
        out[..., 2] = self.z0 + 0.5 * self.acceleration * t * t
        return out

    def velocity(self, t) -> np.ndarray:
        """Vehicle velocity [m/s], shape (..., 3)."""
        t = np.asarray(t, dtype=float)
        out = np.zeros(t.shape + (3,))
        out[..., 2] = self.acceleration * t
        return out

    def displacement(self, t) -> float:
        """Axial displacement of the vehicle since t = 0 [m] (translate the vehicle/payload envelope by it)."""
        return 0.5 * self.acceleration * float(t) ** 2


def build_sector_model(
    masses, cgs, inertias, gravity, names: Sequence[str] = SECTOR_NAMES, floating: str = "freeflyer"
) -> pin.Model:
    """Pinocchio model of the free-floating sectors (module conventions).

    masses (n,) [kg]; cgs (n, 3) c.g. positions [m] at t = 0 (only validated here: they go into ``q0``);
    inertias (n, 3, 3) inertia tensors about the c.g. in global axes [kg m^2]; gravity (3,) [m/s^2];
    floating "freeflyer" (default, v linear part body-frame) or "split" (translation + spherical, v linear
    part world-frame).
    Raises ``ValueError`` on a non-positive mass or a non-symmetric / non-physical inertia.
    """
    masses = np.asarray(masses, dtype=float)
    cgs = np.asarray(cgs, dtype=float)
    inertias = np.asarray(inertias, dtype=float)
    n = masses.size
    if cgs.shape != (n, 3) or inertias.shape != (n, 3, 3) or len(names) != n:
        raise ValueError(f"build_sector_model: shapes {masses.shape}, {cgs.shape}, {inertias.shape}, {len(names)} names")
    if floating not in ("split", "freeflyer"):
        raise ValueError(f"build_sector_model: floating must be 'split' or 'freeflyer', got {floating!r}")
    model = pin.Model()
    model.name = "plfsep_sectors"
    for k in range(n):
        m, I = masses[k], inertias[k]
        if not (np.isfinite(m) and m > 0.0):
            raise ValueError(f"sector {names[k]}: mass must be positive, got {m}")
        if not np.allclose(I, I.T, rtol=1e-10, atol=1e-12 * max(1.0, np.abs(I).max())):
            raise ValueError(f"sector {names[k]}: inertia tensor is not symmetric")
        ev = np.linalg.eigvalsh(I)
        # A physical inertia is positive definite and obeys the triangle inequality of principal moments.
        if ev[0] <= 0.0 or ev[0] + ev[1] < ev[2] * (1.0 - 1e-9):
            raise ValueError(f"sector {names[k]}: inertia tensor is not physical (principal moments {ev})")
        if floating == "split":
            jt = model.addJoint(0, pin.JointModelTranslation(), pin.SE3.Identity(), f"{names[k]}_translation")
            jid = model.addJoint(jt, pin.JointModelSpherical(), pin.SE3.Identity(), names[k])
        else:
            jid = model.addJoint(0, pin.JointModelFreeFlyer(), pin.SE3.Identity(), names[k])
        # Body inertia about the joint origin = the c.g.: zero lever.
        model.appendBodyToJoint(jid, pin.Inertia(float(m), np.zeros(3), 0.5 * (I + I.T)), pin.SE3.Identity())
        model.addBodyFrame(f"{names[k]}_body", jid, pin.SE3.Identity(), 0)
    model.gravity = pin.Motion(np.asarray(gravity, dtype=float), np.zeros(3))
    return model


def sector_joint_ids(model: pin.Model) -> list[int]:
    """Joint ids carrying the sector bodies (where external forces are applied), in sector order."""
    return [j for j in range(1, model.njoints) if model.joints[j].shortname() in ("JointModelFreeFlyer", "JointModelSpherical")]


def is_split(model: pin.Model) -> bool:
    """True when the sectors use the translation + spherical realization (world-frame c.g. velocity in v)."""
    return model.njoints > 1 and model.joints[1].shortname() == "JointModelTranslation"


def initial_configuration(model: pin.Model, cgs) -> np.ndarray:
    """q0 [nq]: each sector at its c.g. with identity orientation (body axes = global axes)."""
    cgs = np.asarray(cgs, dtype=float)
    q = pin.neutral(model)
    for k in range(cgs.shape[0]):
        q[7 * k : 7 * k + 3] = cgs[k]
    return q


def sector_poses(q) -> tuple[np.ndarray, np.ndarray]:
    """World c.g. positions p (n, 3) [m] and body-to-world rotations R (n, 3, 3) of the sectors from q."""
    q = np.ascontiguousarray(q, dtype=float)
    n = q.size // 7
    p = np.empty((n, 3))
    R = np.empty((n, 3, 3))
    core_rotation.poses(q, p, R)
    return p, R


def sector_world_velocities(q, v, split: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """World c.g. velocities (n, 3) [m/s] and world angular velocities (n, 3) [rad/s] from q and v.

    split: the model's realization (``is_split(model)``): v's linear part is world-frame (True) or
    body-frame (False, free-flyer); the angular part is body-frame in both.
    """
    _, R = sector_poses(q)
    vb = np.asarray(v, dtype=float).reshape(-1, 6)
    v_lin = vb[:, :3].copy() if split else np.einsum("kij,kj->ki", R, vb[:, :3])
    return v_lin, np.einsum("kij,kj->ki", R, vb[:, 3:])


def sector_body_velocities(q, v, split: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Body-frame c.g. velocities (n, 3) and angular velocities (n, 3) (inputs of
    joint kinematics)."""
    _, R = sector_poses(q)
    vb = np.asarray(v, dtype=float).reshape(-1, 6)
    v_lin = np.einsum("kji,kj->ki", R, vb[:, :3]) if split else vb[:, :3].copy()
    return v_lin, vb[:, 3:].copy()


def point_forces_to_wrench(points, forces, ref) -> tuple[np.ndarray, np.ndarray]:
    """Resultant (F, M) of point forces about ``ref``: F = sum f_i, M = sum (x_i - ref) x f_i (world, N and N m)."""
    x = np.atleast_2d(np.asarray(points, dtype=float))
    f = np.atleast_2d(np.asarray(forces, dtype=float))
    return f.sum(axis=0), np.cross(x - np.asarray(ref, dtype=float), f).sum(axis=0)


def world_wrenches_to_fext(model: pin.Model, q, forces, moments, points) -> list:
    """External forces for ``pin.aba`` from per-sector resultant wrenches given in the world frame.

    forces (n, 3) [N] and moments (n, 3) [N m] are world-frame resultants on sector k with the moment
    taken about the world point points[k] (n, 3) [m]. Moved to the c.g. (M_o = M + (c - p) x F) and
    rotated into the sector joint's local frame (f = R^T F, m = R^T M_o). Returns a list of
    ``model.njoints`` ``pin.Force`` (zero on the universe and on the translation joints).
    """
    p, R = sector_poses(q)
    F = np.asarray(forces, dtype=float).reshape(-1, 3)
    M = np.asarray(moments, dtype=float).reshape(-1, 3)
    c = np.asarray(points, dtype=float).reshape(-1, 3)
    M_o = M + np.cross(c - p, F)
    f_loc = np.einsum("kji,kj->ki", R, F)
    m_loc = np.einsum("kji,kj->ki", R, M_o)
    fext = [pin.Force.Zero() for _ in range(model.njoints)]
    for k, jid in enumerate(sector_joint_ids(model)[: F.shape[0]]):
        fext[jid] = pin.Force(f_loc[k], m_loc[k])
    return fext


def world_wrench_fext(model: pin.Model, forces, moments_about_cg) -> Callable:
    """Callable ``fext(q, v)`` for ``rigid_step`` holding world-frame wrenches fixed over the step.

    forces (n, 3) [N], moments_about_cg (n, 3) [N m] about each sector's (moving) c.g., world frame.
    """
    F = np.asarray(forces, dtype=float).reshape(-1, 3).copy()
    M = np.asarray(moments_about_cg, dtype=float).reshape(-1, 3).copy()

    def fext(q, _v):
        return world_wrenches_to_fext(model, q, F, M, sector_poses(q)[0])

    return fext


def body_wrenches_to_fext(model: pin.Model, forces_body, moments_body) -> list:
    """List of ``pin.Force`` from per-sector wrenches already in the body frame (about the c.g.)."""
    fext = [pin.Force.Zero() for _ in range(model.njoints)]
    for k, jid in enumerate(sector_joint_ids(model)[: len(forces_body)]):
        fext[jid] = pin.Force(np.asarray(forces_body[k], float), np.asarray(moments_body[k], float))
    return fext


def zero_fext(model: pin.Model) -> list:
    """A list of model.njoints zero ``pin.Force`` (no external load)."""
    return [pin.Force.Zero() for _ in range(model.njoints)]


def rigid_step(
    model: pin.Model,
    data: pin.Data,
    q: np.ndarray,
    v: np.ndarray,
    fext,
    dt: float,
    method: str = "midpoint",
    tau: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Advance the free-flying sectors by dt [s] under external forces; returns (q_new, v_new).

    fext: list of njoints ``pin.Force`` in the joints' local frames (held fixed over the step) or a
    callable ``fext(q, v)`` returning such a list (re-evaluated at the midpoint). ``method``:
    "midpoint" (Lie-group explicit midpoint, order 2) or "euler" (semi-implicit Euler, order 1); see
    the module docstring. Accelerations from ``pin.aba`` (Featherstone's articulated-body algorithm).
    """
    tau = np.zeros(model.nv) if tau is None else tau
    get = fext if callable(fext) else (lambda _q, _v: fext)
    a1 = pin.aba(model, data, q, v, tau, get(q, v))
    if method == "euler":
        v1 = v + dt * a1
        q1 = pin.integrate(model, q, v1 * dt)
    elif method == "midpoint":
        vm = v + 0.5 * dt * a1
        qm = pin.integrate(model, q, v * (0.5 * dt))
        am = pin.aba(model, data, qm, vm, tau, get(qm, vm))
        q1 = pin.integrate(model, q, vm * dt)
        v1 = v + dt * am
    else:
        raise ValueError(f"rigid_step: method must be 'midpoint' or 'euler', got {method!r}")
    if not (np.all(np.isfinite(q1)) and np.all(np.isfinite(v1))):
        bad = int(np.flatnonzero(~np.isfinite(v1))[0]) // 6 if not np.all(np.isfinite(v1)) else -1
        raise FloatingPointError(f"rigid_step: non-finite sector state (sector index {bad})")
    return q1, v1


def rigid_kinetic_energy(model: pin.Model, data: pin.Data, q, v) -> float:
    """Kinetic energy of the rigid sectors [J] (Pinocchio computeKineticEnergy: 1/2 sum m |v_cg|^2 + w.I w / 2)."""
    return float(pin.computeKineticEnergy(model, data, q, v))


def sector_momenta(model: pin.Model, q, v) -> tuple[np.ndarray, np.ndarray]:
    """World linear momenta (n, 3) [kg m/s] and world angular momenta about each c.g. (n, 3) [kg m^2/s]."""
    _, R = sector_poses(q)
    v_lin, _ = sector_world_velocities(q, v, is_split(model))
    w_b = np.asarray(v, dtype=float).reshape(-1, 6)[:, 3:]
    ids = sector_joint_ids(model)
    P = np.empty((len(ids), 3))
    L = np.empty((len(ids), 3))
    for k, jid in enumerate(ids):
        Y = model.inertias[jid]
        P[k] = Y.mass * v_lin[k]
        L[k] = R[k] @ (Y.inertia @ w_b[k])
    return P, L


def rigid_step_momentum(model: pin.Model, data: pin.Data, q, v, fext, dt: float):
    """Semi-implicit Euler on the free-flyers with the c.g. velocity updated in the world frame.

    a = aba(q, v, fext) (spatial, local); the classical c.g. acceleration is R (a_lin + ω × v_lin)
    (= F/m + g exactly), so v_w ← v_w + dt R (a_lin + ω × v_lin) makes internal forces conserve
    linear momentum to round-off; ω ← ω + dt a_ang; q ← integrate(q, [Rᵀ v_w, ω] dt).
    """
    a = pin.aba(model, data, q, v, np.zeros(model.nv), fext)
    _, R = sector_poses(q)
    vb = v.reshape(-1, 6)
    ab = a.reshape(-1, 6)
    acc_w = np.einsum("kij,kj->ki", R, ab[:, :3] + np.cross(vb[:, 3:], vb[:, :3]))
    v_w = np.einsum("kij,kj->ki", R, vb[:, :3]) + dt * acc_w
    w = vb[:, 3:] + dt * ab[:, 3:]
    dq = np.concatenate([np.einsum("kji,kj->ki", R, v_w), w], axis=1).ravel() * dt
    q1 = pin.integrate(model, q, dq)
    _, R1 = sector_poses(q1)
    v1 = np.concatenate([np.einsum("kji,kj->ki", R1, v_w), w], axis=1).ravel()
    return q1, v1
