"""The coupled gas / flexible-structure separation simulation (DESIGN 2.5) and the free flight.

Model / data split: `build_coupled(case)` builds the immutable `CoupledModel` once (gas network,
the sector modal model from the structure cache, the Pinocchio model, the joint coupling maps);
`PushState` holds the per-run arrays. The push phase is explicitly coupled as in the paper: at
step n the joint forces are evaluated from the state at t_n (openings δ_n from both neighbouring
sectors' rigid + elastic motion, bellows pressures p_C,n), then

* the rigid sectors advance with `pin.aba` under the resultant wrenches and `pin.integrate`
  (`multibody.model.rigid_step_momentum`: the c.g. velocity is updated in the world frame so
  internal forces conserve linear momentum to round-off),
* the modes advance with the exact piecewise-linear recurrence (zero-order hold of f_n),
* the gas advances from t_n to t_n+1 with the opening δ_n and its rate (δ_n - δ_n-1)/dt.

Frames: the multibody body frame of each sector has its origin at the c.g. and the world axes at
t = 0; the structural model is written in the reference sector's (e_r, e_t, e_z) frame, so its
vectors are rotated by `R0[k] = Rz(θ_k) · body_rotation` into sector k's multibody body frame.

Joint coupling (per joint j, minus side = the sector ending at the joint, plus side = the sector
starting there; world-fixed normal n_j = e_θ(θ_j)):
    x = p_k + R_k (X0 + u),  u = S (Φ_edge Q_k)          (cubic spline S along s, DESIGN 2.4)
    δ = (x_plus - x_minus) · n_j                          (rail opening, zero at t = 0)
    F_sep = (p_C - p_amb) w ℓ  (cells, while engaged)  -  F_rivet(δ)  (rivets, latched failure)
    f_plus = +F_sep n_j, f_minus = -F_sep n_j; nodal forces f_nodes = Sᵀ f; modal f = Φᵀ f_nodes.
The bellows is engaged while δ < stroke + vent_ramp; beyond that it is disengaged (no thrust) and
the gas network sees the opening frozen there, so gas p dV work and rail work stay equal.

Energy audit (J): chemical energy of the ignited charge; internal energy deposited in the gas
(gas_initial); gas internal energy; vented enthalpy; wall heat loss; ambient work p_amb ΔV;
rivet work; rigid kinetic energy; modal (strain + vibration kinetic) energy; modal damping
dissipation; gravity work. Closure error = gas_initial − (gas + vented + heat + ambient + rivet
+ kinetic + modal + damping − gravity work).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np
import pinocchio as pin

from plfsep_mb.physics.gas import network as gasnet
from plfsep_mb.physics.gas.params import GasSetup, setup_from_case
from plfsep_mb.physics.geometry import JOINT_ANGLES, SECTORS, profile_from_case, sector_axes
from plfsep_mb.physics.joint.rivets import RivetCurve, RivetState, load_rivet_curve, rivet_stations, rivet_step
from plfsep_mb.physics.multibody.flexible import ModalRecurrence, modal_recurrence, modal_step
from plfsep_mb.physics.multibody.model import (VehicleMotion, build_sector_model, environment_gravity,
                                       initial_configuration, rigid_step_momentum, sector_poses,
                                       world_wrenches_to_fext)
from plfsep_mb.physics.structure.interp import spline_matrix
from plfsep_mb.physics.structure.modes import ModalModel

#: JOINT_SIDES[j] = (minus-side sector index, plus-side sector index); the minus side meets the joint
#: with its end edge (edge 1), the plus side with its start edge (edge 0).
JOINT_SIDES = ((2, 0), (0, 1), (1, 2))


class SimulationError(RuntimeError):
    """A non-physical or diverging state, naming the time and the quantity."""


def rot_z(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


@dataclass(frozen=True, eq=False)
class CoupledModel:
    """Everything fixed for a run (SI). Built once by `build_coupled`."""

    case_name: str
    strands: int
    gas: GasSetup
    modal: ModalModel
    pin_model: pin.Model
    gravity: np.ndarray
    vehicle: VehicleMotion
    masses: np.ndarray               # (3,) kg
    cg0: np.ndarray                  # (3, 3) m, world
    inertia_world: np.ndarray        # (3, 3, 3) about c.g., world axes at t = 0
    R0: np.ndarray                   # (3, 3, 3) structural body frame → multibody body frame per sector
    normals: np.ndarray              # (3 joints, 3) world-fixed joint normals e_θ(θ_j)
    # The six joint sides, index 2 j + (0 minus, 1 plus), stacked for vectorized kinematics:
    side_sector: np.ndarray          # (6,) sector index of each side
    side_sign: np.ndarray            # (6,) -1 minus, +1 plus
    side_X0_cells: np.ndarray        # (6, n_cells, 3) material points, sector body frame (m)
    side_X0_rivets: np.ndarray       # (6, n_rivets, 3)
    side_shapes: np.ndarray          # (6, n_nodes, 3, n_modes) joint-node mode shapes, body frame
    side_S_cells: np.ndarray         # (6, n_cells, n_nodes) spline maps nodes → cells
    side_S_rivets: np.ndarray        # (6, n_rivets, n_nodes)
    cell_s: np.ndarray               # (n_cells,) m
    rivet_s: np.ndarray              # (n_rivets,) m
    cell_length: float               # m
    bellows_width: float             # m
    engage_limit: float              # m, stroke + vent_ramp: the bellows disengages beyond it
    contact_stiffness: float         # N/m per cell: rails bearing on each other at negative opening
    min_gas_opening: float           # m, the most negative opening handed to the gas (half the bellows' free depth)
    p_amb: float                     # Pa
    rivet_curve: RivetCurve
    rivet_scale: float
    rivets_enabled: bool
    dt: float
    push_t_max: float
    free_dt: float
    t_end: float
    output_interval: float
    sector_axes: np.ndarray          # (3 sectors, 3 axes e_r/e_t/e_z, 3) world
    rec_push: ModalRecurrence = field(repr=False)
    elastic: bool = True


def build_coupled(case, *, modal: ModalModel | None = None, elastic: bool = True,
                  cells: int | None = None, sector_mass_scale=None, sector_cg_offset=None) -> CoupledModel:
    """Build the immutable coupled model of a validated Case.

    `modal`: a prebuilt ModalModel (else from the structure cache); `elastic=False` drops the
    modal DOFs (rigid sectors); `cells` overrides joint.cells (convergence studies).
    `sector_mass_scale` (3,) and `sector_cg_offset` (3, 3) m (world) disperse the rigid mass
    properties of each sector (Monte Carlo) without rebuilding the modes: the inertia about the
    c.g. scales with the mass, the c.g. moves by the offset (the joint lines stay where they are).
    """
    from plfsep_mb.inputs.case import rivet_curve_path
    from plfsep_mb.physics.structure.build import modal_model_from_case

    profile = profile_from_case(case)
    gas = setup_from_case(case, profile, cells=cells)
    mm = modal if modal is not None else modal_model_from_case(case)
    cell_s = np.asarray(gas.model.s_center[0], dtype=float)
    rivet_s = rivet_stations(profile.length, case.joint.rivets.pitch)

    R0 = np.stack([rot_z(2.0 * math.pi / 3.0 * k) @ mm.body_rotation for k in range(3)])
    cg0 = np.stack([rot_z(2.0 * math.pi / 3.0 * k) @ mm.cg_vehicle for k in range(3)])
    inertia = np.stack([R0[k] @ mm.inertia @ R0[k].T for k in range(3)])
    masses = np.full(3, float(mm.mass))
    if sector_mass_scale is not None:
        scale = np.asarray(sector_mass_scale, dtype=float).reshape(3)
        masses = masses * scale
        inertia = inertia * scale[:, None, None]
    if sector_cg_offset is not None:
        cg0 = cg0 + np.asarray(sector_cg_offset, dtype=float).reshape(3, 3)
    g = environment_gravity(case.environment.kind, case.environment.gravity)
    pm = build_sector_model(masses, cg0, inertia, g)
    accel = case.environment.vehicle_acceleration if case.environment.kind == "flight" else 0.0
    vehicle = VehicleMotion(acceleration=accel)

    r_c, z_c = profile.rz(cell_s)
    r_r, z_r = profile.rz(rivet_s)
    sector_of, sign, X0c, X0r, shapes, Sc, Sr = [], [], [], [], [], [], []
    for j, (minus, plus) in enumerate(JOINT_SIDES):
        c, s_ = math.cos(JOINT_ANGLES[j]), math.sin(JOINT_ANGLES[j])
        for sector, edge, sgn in ((minus, 1, -1.0), (plus, 0, 1.0)):
            sector_of.append(sector)
            sign.append(sgn)
            # body axes = world axes at t = 0, origin at the c.g.
            X0c.append(np.stack([r_c * c, r_c * s_, z_c], axis=1) - cg0[sector])
            X0r.append(np.stack([r_r * c, r_r * s_, z_r], axis=1) - cg0[sector])
            s_nodes = np.asarray(mm.joint_s[edge], dtype=float)
            if elastic:
                shapes.append(np.einsum("ij,njm->nim", R0[sector], mm.joint_shapes[edge]))
            else:
                shapes.append(np.zeros((len(s_nodes), 3, 0)))
            Sc.append(spline_matrix(s_nodes, cell_s))
            Sr.append(spline_matrix(s_nodes, rivet_s))
    normals = np.stack([[-math.sin(t), math.cos(t), 0.0] for t in JOINT_ANGLES])
    sol = case.solver
    omega = mm.omega if elastic else np.zeros(0)
    zeta = mm.zeta if elastic else np.zeros(0)
    return CoupledModel(
        case_name=case.name, strands=case.joint.charge.strands, gas=gas, modal=mm, pin_model=pm,
        gravity=g, vehicle=vehicle, masses=masses, cg0=cg0, inertia_world=inertia, R0=R0,
        normals=normals, side_sector=np.array(sector_of), side_sign=np.array(sign),
        side_X0_cells=np.stack(X0c), side_X0_rivets=np.stack(X0r),
        side_shapes=np.ascontiguousarray(np.stack(shapes)), side_S_cells=np.stack(Sc),
        side_S_rivets=np.stack(Sr), cell_s=cell_s, rivet_s=rivet_s,
        cell_length=float(gas.model.cell_length[0]), bellows_width=case.joint.bellows.width,
        engage_limit=case.joint.bellows.stroke + case.joint.bellows.vent_ramp,
        contact_stiffness=case.joint.rail_contact_stiffness * float(gas.model.cell_length[0]),
        min_gas_opening=-0.5 * case.joint.bellows.initial_area / case.joint.bellows.width,
        p_amb=case.environment.ambient_pressure,
        rivet_curve=load_rivet_curve(rivet_curve_path(case.joint.rivets.curve)),
        rivet_scale=case.joint.rivets.strength_scale, rivets_enabled=case.joint.rivets.enabled,
        dt=sol.dt, push_t_max=sol.push_t_max, free_dt=sol.free_flight_dt, t_end=sol.t_end,
        output_interval=sol.output_interval,
        sector_axes=np.stack([np.stack(sector_axes(name)) for name in SECTORS]),
        rec_push=modal_recurrence(np.tile(omega, 3), np.tile(zeta, 3), sol.dt), elastic=elastic,
    )


# ----------------------------------------------------------------------------------------------
# Per-run state


@dataclass(eq=False)
class PushState:
    """Per-run state of the coupled system (SI). Mutated in place by `push_step`."""

    t: float
    q: np.ndarray                    # (21,) Pinocchio configuration of the three free-flyers
    v: np.ndarray                    # (18,) body-frame twists
    Q: np.ndarray                    # (3 * n_modes,) modal coordinates, sector-major
    V: np.ndarray                    # (3 * n_modes,) modal velocities
    gas: gasnet.GasState
    rivets: RivetState               # 3 * n_rivets rivets, joint-major
    delta_cells: np.ndarray          # (3, n_cells) opening at t (m)
    delta_gas_prev: np.ndarray       # (3, n_cells) opening handed to the gas at the previous step
    delta_rivets: np.ndarray         # (3, n_rivets)
    rivet_failure_time: np.ndarray   # (3, n_rivets) s, NaN while intact
    bellows_work: float = 0.0        # J, Σ F_bellows Δδ on the rails
    damping_loss: float = 0.0        # J, modal damping dissipation
    gravity_work: float = 0.0        # J, work of gravity on the sectors
    impulse: np.ndarray = field(default_factory=lambda: np.zeros((3, 3)))  # N s, Σ F_joint dt per sector
    angular_impulse: np.ndarray = field(default_factory=lambda: np.zeros((3, 3)))  # N m s, Σ M_cg dt (world)
    steps: int = 0


def initial_push_state(cm: CoupledModel) -> PushState:
    """Sectors at rest in their assembled positions, gas empty at ambient, rivets intact."""
    n_modes = cm.rec_push.omega.size
    J, n = cm.gas.model.n_joints, cm.gas.model.n_cells
    zeros_c = np.zeros((J, n))
    n_r = cm.rivet_s.size
    return PushState(
        t=0.0, q=initial_configuration(cm.pin_model, cm.cg0), v=np.zeros(cm.pin_model.nv),
        Q=np.zeros(n_modes), V=np.zeros(n_modes), gas=gasnet.initial_state(cm.gas.model, zeros_c),
        rivets=RivetState.zeros(3 * n_r), delta_cells=zeros_c.copy(), delta_gas_prev=zeros_c.copy(),
        delta_rivets=np.zeros((3, n_r)), rivet_failure_time=np.full((3, n_r), np.nan))


def joint_kinematics(cm: CoupledModel, q: np.ndarray, Q: np.ndarray):
    """Openings at cells and rivets, and the world positions of those points on every side.

    Returns (delta_cells (3, n_c), delta_rivets (3, n_r), x_cells (6, n_c, 3), x_rivets (6, n_r, 3),
    p (3, 3), R (3, 3, 3)): x = p_k + R_k (X0 + S Φ Q_k), δ = (x_plus - x_minus) · n_j.
    """
    p, R = sector_poses(q)
    Xc, Xr = cm.side_X0_cells, cm.side_X0_rivets
    if cm.elastic:
        Qs = Q.reshape(3, -1)[cm.side_sector]                                   # (6, m)
        n_nodes = cm.side_shapes.shape[1]
        U = np.matmul(cm.side_shapes.reshape(6, 3 * n_nodes, -1), Qs[:, :, None]).reshape(6, n_nodes, 3)
        Xc = Xc + np.matmul(cm.side_S_cells, U)
        Xr = Xr + np.matmul(cm.side_S_rivets, U)
    RsT, ps = R[cm.side_sector].transpose(0, 2, 1), p[cm.side_sector]
    xc = np.matmul(Xc, RsT) + ps[:, None, :]
    xr = np.matmul(Xr, RsT) + ps[:, None, :]
    dc = np.matmul(xc[1::2] - xc[0::2], cm.normals[:, :, None])[..., 0]
    dr = np.matmul(xr[1::2] - xr[0::2], cm.normals[:, :, None])[..., 0]
    return dc, dr, xc, xr, p, R


def joint_loads(cm: CoupledModel, R: np.ndarray, p: np.ndarray, xc, xr, f_cells, f_rivets):
    """Rigid wrenches (world, about each c.g.) and modal forces of the separating forces.

    f_cells (3, n_c), f_rivets (3, n_r): net separating force per point (N, positive apart), acting
    as ±F n_j on the plus / minus side. Every force of a side is along the same n, so
    Σ (x - p) × F n = (Σ F (x - p)) × n and Sᵀ(F Rᵀn) = (Sᵀ F) Rᵀn.
    Returns (F (3, 3), M (3, 3), f_modal (3 * n_modes,)).
    """
    sign = cm.side_sign[:, None]
    fc = sign * np.repeat(f_cells, 2, axis=0)                                      # (6, n_c) along n
    fr = sign * np.repeat(f_rivets, 2, axis=0)
    n = np.repeat(cm.normals, 2, axis=0)                                           # (6, 3)
    total = fc.sum(1) + fr.sum(1)                                                  # (6,)
    ps = p[cm.side_sector]
    lever = (np.matmul(fc[:, None, :], xc)[:, 0] + np.matmul(fr[:, None, :], xr)[:, 0]) - total[:, None] * ps
    F = np.zeros((3, 3))
    M = np.zeros((3, 3))
    np.add.at(F, cm.side_sector, total[:, None] * n)
    np.add.at(M, cm.side_sector, np.cross(lever, n))
    if not cm.elastic:
        return F, M, np.zeros(0)
    nb = np.matmul(R[cm.side_sector].transpose(0, 2, 1), n[:, :, None])[:, :, 0]  # Rᵀ n, body frame
    node_f = np.matmul(fc[:, None, :], cm.side_S_cells)[:, 0] + np.matmul(fr[:, None, :], cm.side_S_rivets)[:, 0]
    f_nodes = node_f[:, :, None] * nb[:, None, :]                                  # (6, n_nodes, 3) = Sᵀ f
    n_nodes = cm.side_shapes.shape[1]
    f_side = np.matmul(f_nodes.reshape(6, 1, 3 * n_nodes),
                       cm.side_shapes.reshape(6, 3 * n_nodes, -1))[:, 0, :]        # Φᵀ Sᵀ f
    f_modal = np.zeros((3, f_side.shape[1]))
    np.add.at(f_modal, cm.side_sector, f_side)
    return F, M, f_modal.ravel()


def push_step(cm: CoupledModel, data: pin.Data, st: PushState) -> dict:
    """Advance the coupled system by one push-phase step cm.dt (module docstring). Returns the
    step's diagnostics (forces, pressures) for recording."""
    dt = cm.dt
    gm = cm.gas.model
    dc, dr, xc, xr, p, R = joint_kinematics(cm, st.q, st.Q)
    # Gas sees the opening frozen at the disengagement limit (bellows off the rails past it).
    d_gas = np.clip(dc, cm.min_gas_opening, cm.engage_limit)
    engaged = dc < cm.engage_limit
    p_c = gasnet.bellows_pressure(gm, st.gas)
    f_bellows = np.where(engaged, (p_c - cm.p_amb) * cm.bellows_width * cm.cell_length, 0.0)  # DESIGN 2.5
    # rails pushed together bear on each other (penalty contact, conservative)
    f_contact = -cm.contact_stiffness * np.minimum(dc, 0.0)
    if cm.rivets_enabled:
        f_riv, newly = rivet_step(cm.rivet_curve, st.rivets, dr.ravel(), cm.rivet_scale)
        f_riv = f_riv.reshape(dr.shape)
        newly = newly.reshape(dr.shape)
        st.rivet_failure_time[newly] = st.t
    else:
        f_riv = np.zeros_like(dr)
    # Work of the bellows on the rails over the last step: F(δ_n-1) (δ_n - δ_n-1), explicit coupling.
    F, M, f_modal = joint_loads(cm, R, p, xc, xr, f_bellows + f_contact, -f_riv)
    fext = world_wrenches_to_fext(cm.pin_model, st.q, F, M, p)
    st.impulse += F * dt
    st.angular_impulse += M * dt
    q1, v1 = rigid_step_momentum(cm.pin_model, data, st.q, st.v, fext, dt)
    if cm.elastic:
        V0 = st.V
        st.Q, st.V = modal_step(cm.rec_push, st.Q, st.V, f_modal)
        twozw = 2.0 * cm.rec_push.zeta * cm.rec_push.omega
        st.damping_loss += dt * float(np.sum(twozw * 0.25 * (V0 + st.V) ** 2))
    p1, _ = sector_poses(q1)
    st.gravity_work += float(np.sum(cm.masses[:, None] * cm.gravity[None, :] * (p1 - p)))
    st.q, st.v = q1, v1
    rate = (d_gas - st.delta_gas_prev) / dt if st.steps > 0 else np.zeros_like(d_gas)
    gasnet.step(gm, st.gas, st.t, dt, d_gas, rate)
    st.bellows_work += float(np.sum(f_bellows * (dc - st.delta_cells)))
    if dc.min() < cm.min_gas_opening:
        raise SimulationError(f"t = {st.t:.6f} s: rails interpenetrate by {-dc.min() * 1e3:.2f} mm "
                              f"(joint {int(np.argmin(dc.min(axis=1))) + 1}); raise joint.rail_contact_stiffness")
    st.delta_gas_prev = d_gas
    st.delta_cells = dc
    st.delta_rivets = dr
    st.t += dt
    st.steps += 1
    return {"p_c": p_c, "f_bellows": f_bellows, "f_rivets": f_riv, "F": F, "M": M}


def push_finished(cm: CoupledModel, st: PushState) -> bool:
    """Every rivet failed (or rivets off) and every bellows cell past stroke + vent ramp."""
    rivets_done = (not cm.rivets_enabled) or bool(st.rivets.failed.all())
    return rivets_done and bool(np.all(st.delta_cells >= cm.engage_limit))


def energies(cm: CoupledModel, data: pin.Data, st: PushState) -> dict:
    """Energy ledger (J) at the current state; closure as in the module docstring."""
    audit = gasnet.energy_audit(cm.gas.model, st.gas)
    kinetic = float(pin.computeKineticEnergy(cm.pin_model, data, st.q, st.v))
    strain = 0.5 * float(np.sum((cm.rec_push.omega * st.Q) ** 2))
    modal_kinetic = 0.5 * float(np.sum(st.V ** 2))
    ambient = cm.p_amb * float(np.sum(cm.bellows_width * cm.cell_length * st.delta_gas_prev))
    rivet = st.rivets.total_work
    contact = 0.5 * cm.contact_stiffness * float(np.sum(np.minimum(st.delta_cells, 0.0) ** 2))
    gas_initial = audit["charge_energy_J"]
    # the ambient gas the network starts with is in the ledger too
    closure = gas_initial + audit["initial_energy_J"] + st.gravity_work - (audit["gas_energy_J"] + audit["vented_energy_J"]
                                               + audit["heat_loss_J"] + ambient + rivet + contact + kinetic
                                               + strain + modal_kinetic + st.damping_loss)
    return {"charge": audit["chemical_energy_J"], "gas_initial": gas_initial, "gas_internal": audit["gas_energy_J"],
            "vented": audit["vented_energy_J"], "heat_loss": audit["heat_loss_J"], "gas_work": audit["work_J"],
            "bellows_work": st.bellows_work, "ambient_work": ambient, "rivet_work": rivet, "contact": contact,
            "kinetic": kinetic,
            "strain": strain, "modal_kinetic": modal_kinetic, "damping": st.damping_loss,
            "gravity_work": st.gravity_work, "closure_error": closure}


def free_flight_energies(cm: CoupledModel, data: pin.Data, e_push: dict, p_push, q, v, Q, V) -> dict:
    """Ledger in the free flight: the gas terms are frozen at the end of the push; gravity does work
    on the falling sectors; modal damping dissipates the vibration energy."""
    e = dict(e_push)
    p, _ = sector_poses(q)
    e["gravity_work"] = e_push["gravity_work"] + float(np.sum(cm.masses[:, None] * cm.gravity[None, :] * (p - p_push)))
    e["kinetic"] = float(pin.computeKineticEnergy(cm.pin_model, data, q, v))
    e["strain"] = 0.5 * float(np.sum((cm.rec_push.omega * Q) ** 2))
    e["modal_kinetic"] = 0.5 * float(np.sum(V ** 2))
    modal_push = e_push["strain"] + e_push["modal_kinetic"]
    e["damping"] = e_push["damping"] + modal_push - (e["strain"] + e["modal_kinetic"])
    e["closure_error"] = (e_push["closure_error"] - (e["kinetic"] - e_push["kinetic"])
                          + (e["gravity_work"] - e_push["gravity_work"]))
    return e


def sector_rates(cm: CoupledModel, q, v, t: float) -> dict:
    """c.g. velocity relative to the vehicle and rotation rates per sector (DESIGN 2.7).

    |v_rel|, v_rel · e_r, pitch = ω · e_t, yaw = ω · e_r, roll = ω · e_z (rad/s), with the sector axes
    of t = 0."""
    _, R = sector_poses(q)
    vb = np.asarray(v).reshape(-1, 6)
    v_w = np.einsum("kij,kj->ki", R, vb[:, :3]) - cm.vehicle.velocity(t)[None, :]
    w_w = np.einsum("kij,kj->ki", R, vb[:, 3:])
    ax = cm.sector_axes
    return {"velocity": v_w, "omega": w_w, "cg_velocity": np.linalg.norm(v_w, axis=1),
            "radial_velocity": np.einsum("ki,ki->k", v_w, ax[:, 0]),
            "pitch_rate": np.einsum("ki,ki->k", w_w, ax[:, 1]),
            "yaw_rate": np.einsum("ki,ki->k", w_w, ax[:, 0]),
            "roll_rate": np.einsum("ki,ki->k", w_w, ax[:, 2])}


# ----------------------------------------------------------------------------------------------
# Recording and the whole run


ENERGY_TERMS = ("charge", "gas_initial", "gas_internal", "vented", "heat_loss", "gas_work", "bellows_work",
                "ambient_work", "rivet_work", "contact", "kinetic", "strain", "modal_kinetic", "damping", "gravity_work",
                "closure_error")


@dataclass
class Recorder:
    """Samples of the run at the output times (lists, turned into the results dataset at the end)."""

    t: list = field(default_factory=list)
    phase: list = field(default_factory=list)
    pressure: list = field(default_factory=list)      # (12,) station bellows pressures
    position: list = field(default_factory=list)      # (3, 3) c.g. in the inertial frame
    quaternion: list = field(default_factory=list)    # (3, 4)
    velocity: list = field(default_factory=list)      # (3, 3) relative to the vehicle
    omega: list = field(default_factory=list)         # (3, 3)
    rates: list = field(default_factory=list)         # (5, 3) cg, radial, pitch, yaw, roll
    vehicle: list = field(default_factory=list)       # (3,)
    energy: list = field(default_factory=list)        # (len(ENERGY_TERMS),)
    Q: list = field(default_factory=list)             # modal coordinates (3, m)
    V: list = field(default_factory=list)             # modal velocities (3, m)

    def sample(self, cm: CoupledModel, t: float, phase: int, q, v, Q, V, pressures, energy: dict) -> None:
        p, _ = sector_poses(q)
        r = sector_rates(cm, q, v, t)
        self.t.append(t)
        self.phase.append(phase)
        self.pressure.append(pressures)
        self.position.append(p)
        self.quaternion.append(np.asarray(q).reshape(3, 7)[:, 3:].copy())
        self.velocity.append(r["velocity"])
        self.omega.append(r["omega"])
        self.rates.append(np.stack([r[k] for k in ("cg_velocity", "radial_velocity", "pitch_rate",
                                                    "yaw_rate", "roll_rate")]))
        self.vehicle.append(cm.vehicle.position(t))
        self.energy.append([energy.get(k, np.nan) for k in ENERGY_TERMS])
        self.Q.append(np.asarray(Q).reshape(3, -1).copy())
        self.V.append(np.asarray(V).reshape(3, -1).copy())


def station_pressures(cm: CoupledModel, st: PushState) -> np.ndarray:
    """Bellows pressure (Pa) at the 12 stations (joint × station)."""
    p_c = gasnet.bellows_pressure(cm.gas.model, st.gas)
    return p_c[cm.gas.station_joint, cm.gas.station_cell]


def run_push(cm: CoupledModel, rec: Recorder | None = None, progress=None) -> tuple[PushState, pin.Data, dict]:
    """Run the push phase until the joints have released (push_finished) or push_t_max.

    Returns (state, pin data, info) with info = {"steps", "wall_s", "released"}.
    """
    st = initial_push_state(cm)
    data = cm.pin_model.createData()
    every = max(1, int(round(cm.output_interval / cm.dt)))
    n_max = int(math.ceil(cm.push_t_max / cm.dt - 1e-9))
    t0 = time.perf_counter()
    if rec is not None:
        rec.sample(cm, st.t, 0, st.q, st.v, st.Q, st.V, station_pressures(cm, st), energies(cm, data, st))
    released = False
    for n in range(1, n_max + 1):
        push_step(cm, data, st)
        released = push_finished(cm, st)
        if rec is not None and (n % every == 0 or released or n == n_max):
            e = energies(cm, data, st)
            rec.sample(cm, st.t, 0, st.q, st.v, st.Q, st.V, station_pressures(cm, st), e)
            if not np.isfinite(e["closure_error"]):
                raise SimulationError(f"t = {st.t:.6f} s: non-finite energy ledger")
        if progress is not None and n % every == 0:
            progress(st.t, cm.push_t_max)
        if released:
            break
    return st, data, {"steps": st.steps, "wall_s": time.perf_counter() - t0, "released": released}


def joined_groups(cm: CoupledModel, st: PushState) -> list[list[int]]:
    """Sectors still held together at the end of the push phase: joint j joins its two sectors while
    any of its rivets is intact. Returns the connected groups of sector indices."""
    parent = list(range(3))

    def find(i):
        while parent[i] != i:
            i = parent[i]
        return i

    if cm.rivets_enabled:
        failed = st.rivets.failed.reshape(3, -1)
        for j, (a, b) in enumerate(JOINT_SIDES):
            if not failed[j].all():
                parent[find(a)] = find(b)
    groups: dict[int, list[int]] = {}
    for k in range(3):
        groups.setdefault(find(k), []).append(k)
    return sorted(groups.values())


@dataclass(eq=False)
class RigidGroup:
    """Sectors locked together in the free flight (a joint that did not release): one rigid body
    (its own one-free-flyer Pinocchio model, body axes = world axes at the lock, origin at the group
    c.g.) carrying the members at fixed offsets."""

    members: list
    model: pin.Model
    data: pin.Data
    q: np.ndarray
    v: np.ndarray
    c0: np.ndarray                   # group c.g. at the lock (world)
    offsets: np.ndarray              # (n, 3) member c.g. - group c.g. at the lock (world)
    R0: np.ndarray                   # (n, 3, 3) member orientations at the lock


def lock_group(cm: CoupledModel, members: list, q, v) -> tuple[RigidGroup, float]:
    """Lock `members` into one rigid body conserving their linear and angular momentum (a perfectly
    inelastic lock). Returns the group and the kinetic energy the lock dissipates (J)."""
    p, R = sector_poses(q)
    vb = np.asarray(v).reshape(3, 6)
    v_w = np.einsum("kij,kj->ki", R, vb[:, :3])
    w_w = np.einsum("kij,kj->ki", R, vb[:, 3:])
    m = cm.masses[members]
    c = (m[:, None] * p[members]).sum(0) / m.sum()
    d = p[members] - c
    I_k = np.stack([R[k] @ cm.inertia_world[k] @ R[k].T for k in members])
    I_g = I_k.sum(0) + np.einsum("k,kij->ij", m, np.einsum("ki,ki->k", d, d)[:, None, None] * np.eye(3)
                                 - np.einsum("ki,kj->kij", d, d))
    P = (m[:, None] * v_w[members]).sum(0)
    L = np.einsum("kij,kj->i", I_k, w_w[members]) + np.cross(d, m[:, None] * v_w[members]).sum(0)
    vg, wg = P / m.sum(), np.linalg.solve(I_g, L)
    ke_before = 0.5 * float(np.sum(m * np.einsum("ki,ki->k", v_w[members], v_w[members]))
                            + np.einsum("ki,kij,kj->", w_w[members], I_k, w_w[members]))
    ke_after = 0.5 * (m.sum() * vg @ vg + wg @ I_g @ wg)
    model = build_sector_model(np.array([m.sum()]), c[None, :], I_g[None, :, :], cm.gravity, names=("group",))
    qg = initial_configuration(model, c[None, :])
    group = RigidGroup(members, model, model.createData(), qg, np.concatenate([vg, wg]), c, d, R[members])
    return group, ke_before - ke_after


def _apply_group(group: RigidGroup, q: np.ndarray, v: np.ndarray) -> None:
    """Write the members' configuration and body twists from the group's rigid motion."""
    pg, Rg = sector_poses(group.q)
    vg, wg = Rg[0] @ group.v[:3], Rg[0] @ group.v[3:]
    for i, k in enumerate(group.members):
        Rk = Rg[0] @ group.R0[i]
        ck = pg[0] + Rg[0] @ group.offsets[i]
        q[7 * k: 7 * k + 3] = ck
        q[7 * k + 3: 7 * k + 7] = pin.Quaternion(Rk).coeffs()
        v[6 * k: 6 * k + 3] = Rk.T @ (vg + np.cross(wg, ck - pg[0]))
        v[6 * k + 3: 6 * k + 6] = Rk.T @ wg


def run_free_flight(cm: CoupledModel, st: PushState, rec: Recorder | None = None, progress=None,
                    on_sample=None) -> dict:
    """Fly the sectors on from the end of the push phase to t_end: rigid (gravity only, Lie-group
    midpoint) + damped free modal vibration (exact recurrence). Sectors still joined by intact
    rivets (a joint that did not release) fly as one rigid group (`lock_group`). `on_sample(t, q,
    v, Q, V)` is called at every free-flight step (clearance). Returns {"steps", "wall_s",
    "groups", "lock_loss_J"}."""
    from plfsep_mb.physics.multibody.model import rigid_step, zero_fext

    data = cm.pin_model.createData()
    fext = zero_fext(cm.pin_model)
    h = cm.free_dt
    rec_free = modal_recurrence(cm.rec_push.omega, cm.rec_push.zeta, h) if cm.elastic else None
    q, v, Q, V = st.q.copy(), st.v.copy(), st.Q.copy(), st.V.copy()
    e_push = energies(cm, data, st)
    groups = [g for g in joined_groups(cm, st) if len(g) > 1]
    locked, lock_loss = [], 0.0
    for members in groups:
        group, loss = lock_group(cm, members, q, v)
        locked.append(group)
        lock_loss += loss
        _apply_group(group, q, v)
    if lock_loss:
        e_push = dict(e_push)
        e_push["contact"] += lock_loss        # dissipated by the locked joint
        e_push["kinetic"] -= lock_loss
    p_push, _ = sector_poses(q)
    t, steps, t0 = st.t, 0, time.perf_counter()
    zero_f = np.zeros_like(Q)
    p_final = station_pressures(cm, st)
    while t < cm.t_end - 1e-12:
        step = min(h, cm.t_end - t)
        if step < h and cm.elastic:
            rec_free = modal_recurrence(cm.rec_push.omega, cm.rec_push.zeta, step)
        q, v = rigid_step(cm.pin_model, data, q, v, fext, step)
        for group in locked:
            group.q, group.v = rigid_step(group.model, group.data, group.q, group.v, zero_fext(group.model), step)
            _apply_group(group, q, v)
        if cm.elastic:
            Q, V = modal_step(rec_free, Q, V, zero_f)
        t += step
        steps += 1
        if on_sample is not None:
            on_sample(t, q, v, Q, V)
        if rec is not None:
            rec.sample(cm, t, 1, q, v, Q, V, p_final, free_flight_energies(cm, data, e_push, p_push, q, v, Q, V))
        if progress is not None:
            progress(t, cm.t_end)
    st.q, st.v, st.Q, st.V, st.t = q, v, Q, V, t
    return {"steps": steps, "wall_s": time.perf_counter() - t0, "groups": [[SECTORS[k] for k in g] for g in groups],
            "lock_loss_J": lock_loss}
