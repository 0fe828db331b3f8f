"""The coupled gas / flexible-structure separation simulation (DESIGN 2.5) and the free flight.

Model / data split: `build_coupled(case)` builds the immutable `CoupledModel` once (gas network,
the sector modal model from the structure cache, the Pinocchio model, the joint coupling arrays of
the compiled core); `PushState` holds the per-run arrays. The push phase is explicitly coupled as in
the paper: at step n the joint forces are evaluated from the state at t_n (openings δ_n from both
neighbouring sectors' rigid + elastic motion, bellows pressures p_C,n), then

* the rigid sectors advance with `pin.aba` under the resultant wrenches and `pin.integrate`
  (`core.push.rigid_increment`: the c.g. velocity is updated in the world frame so internal
  forces conserve linear momentum to round-off),
* the modes advance with the exact piecewise-linear recurrence (zero-order hold of f_n),
* the openings δ_n+1 follow, and the gas advances from t_n to t_n+1 along the opening path of the
  bellows rule (`core.push` docstring: by default the real path δ_n → δ_n+1 while the bellows
  pushes, its volume held where it let go after it disengages at stroke + vent ramp, for good).

One step is `step_forces` (core.push.forces_and_loads), `step_rigid` (Pinocchio) and
`step_advance` (core.push.advance, which ends with core.modal's check of the linear model's validity
limit structure.max_elastic_displacement; `check_elastic_limit` runs it after every free-flight step); kernel
status codes become a `SimulationError` naming the time, the place (joint and cell or rivet,
sector and mode or node) and the quantity.

Frames: the multibody body frame of each sector has its origin at the c.g. and the world axes at
t = 0; the structural model is written in the reference sector's (e_r, e_t, e_z) frame, so its
vectors are rotated by `R0[k] = Rz(θ_k) · body_rotation` into sector k's multibody body frame.

Joint coupling (per joint j, minus side = the sector ending at the joint, plus side = the sector
starting there; world-fixed normal n_j = e_θ(θ_j)):
    x = p_k + R_k (X0 + R0_k u),  u = S (Φ_edge Q_k)     (cubic spline S along s, DESIGN 2.4)
    δ = (x_plus - x_minus) · n_j                          (rail opening, zero at t = 0)
    F_sep = (p_C - p_amb) w ℓ  (cells, while engaged)  -  F_fold(δ)  (cells, while the bellows extends
            past its largest opening: plastic unfolding of its walls, physics.joint.bellows_fold)
            -  F_rivet(δ)  (rivets, latched failure)
    f_plus = +F_sep n_j, f_minus = -F_sep n_j; nodal forces f_nodes = Sᵀ f; modal f = Φᵀ f_nodes.

Energy audit (J): chemical energy of the ignited charge; internal energy deposited in the gas
(gas_initial) and the ambient gas present at t = 0 (initial); gas internal energy; vented enthalpy;
wall heat loss; ambient work p_amb ΔV; rivet work; plastic work of unfolding the bellows (fold_work);
rail contact energy; rigid kinetic energy; modal (strain + vibration kinetic) energy; modal damping
dissipation; gravity work. Closure error = gas_initial + initial + gravity work − (gas + vented + heat +
ambient + rivet + fold + contact + kinetic + modal + damping).
"""
from __future__ import annotations

import contextlib
import math
import time
from dataclasses import dataclass, field

import numpy as np
import pinocchio as pin

from plfsep_mb.core import modal as core_modal
from plfsep_mb.core import push as core
from plfsep_mb.core.bellows_fold import pending_work
from plfsep_mb.core import status as core_status
from plfsep_mb import kernel_cache
from plfsep_mb.core.bound_args import bind, bound_type
from plfsep_mb.core.spline import build_spline_map
from plfsep_mb.physics.gas import network as gasnet
from plfsep_mb.physics.gas.params import GasSetup, setup_from_case
from plfsep_mb.physics.geometry import profile_from_case, sector_axes
from plfsep_mb.physics.joint.bellows_fold import fold_parameters
from plfsep_mb.physics.joint.rivets import RivetCurve, RivetState, curve_arrays, load_rivet_curve, rivet_stations
from plfsep_mb.physics.multibody.flexible import ModalRecurrence, modal_recurrence, modal_step
from plfsep_mb.physics.multibody.model import (VehicleMotion, build_sector_model, environment_gravity,
                                               initial_configuration, sector_joint_ids, sector_poses)
from plfsep_mb.physics.structure.interp import rigid_extension
from plfsep_mb.physics.structure.modes import ModalModel
from plfsep_mb.physics.topology import JOINT_ANGLES, JOINT_SIDES, JOINTS as JOINTS_NAMES, SECTORS, joint_normal, side_table

BELLOWS_RULES = {"latched": core.BELLOWS_LATCHED, "v1": core.BELLOWS_V1}


class SimulationError(RuntimeError):
    """A non-physical or diverging state, naming the time, the place and the quantity."""


def rot_z(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


@dataclass(frozen=True, eq=False)
class CoupledModel:
    """Everything fixed for a run (SI). Built once by `build_coupled`; `core_*` are the plain arrays
    of the compiled core (`core.push`'s docstring gives the side layout)."""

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
    side_sector: np.ndarray          # (6,) sector of each joint side (2 j + 0 minus / 1 plus)
    side_edge: np.ndarray            # (6,) edge of that sector at the joint (1 minus, 0 plus)
    side_sign: np.ndarray            # (6,) -1 minus, +1 plus
    joint_points: np.ndarray         # (3 joints, n_cells + n_rivets, 3) material points, world at t = 0 (m)
    Phi: np.ndarray                  # (2 edges, 3 n_nodes, m) joint-node mode shapes, structural frame
    n_nodes: np.ndarray              # (2,) joint nodes per edge
    joint_s: tuple                   # (2 edges,) arc lengths of the joint nodes (m): FE nodes, then cap nodes
    spline: tuple                    # (edge_map, bands, B, B_start, q_index, q_weight): the distinct spline
    #                                  maps stacked, edge_map (2,) the map of each edge (core.push)
    cell_s: np.ndarray               # (n_cells,) m
    rivet_s: np.ndarray              # (n_rivets,) m
    cell_length: float               # m
    bellows_width: float             # m
    engage_limit: float              # m, stroke + vent_ramp: the bellows disengages there
    bellows_rule: int                # core.BELLOWS_LATCHED (default) | core.BELLOWS_V1
    contact_stiffness: float         # N/m per cell: rails bearing on each other at negative opening
    min_gas_opening: float           # m, the most negative opening the bellows allows (half its free depth)
    p_amb: float                     # Pa
    rivet_curve: RivetCurve
    rivet_scale: np.ndarray          # (3 n_rivets,) strength scale per rivet
    rivets_enabled: bool
    dt: float
    push_t_max: float
    free_dt: float
    t_end: float
    output_interval: float
    sector_axes: np.ndarray          # (3 sectors, 3 axes e_r/e_t/e_z, 3) world
    rec_push: ModalRecurrence = field(repr=False)
    elastic: bool = True
    max_elastic_displacement: float = math.inf  # m, validity limit of the linear modal model
    vertex_check: tuple = field(default=(), repr=False)  # core.modal.displacement_check_arrays (elastic only)
    fold_par: np.ndarray = field(default_factory=lambda: np.array([0.0, 1.0, 0.0, 1.0]))  # core.bellows_fold

    @property
    def n_cells(self) -> int:
        return self.cell_s.size

    @property
    def side_X0(self) -> np.ndarray:
        """(6, n_cells + n_rivets, 3) each joint side's material points in its sector's body frame (m)."""
        return self.joint_points[np.arange(6) // 2] - self.cg0[self.side_sector][:, None, :]


def joint_node_fields(mm: ModalModel, profile, rigid_cap: bool):
    """Per edge, the nodes the joint spline runs through: (arc lengths (n,) m, shapes (n, 3, m)).

    The modal model's joint nodes end at the last FE row (the cap tangency). With ``rigid_cap``
    (fe.cap_ring) the joint on the cap, up to the tip, moves with the cap: nodes are added on the
    cap's joint line, about one last-row spacing apart, whose shapes are the rigid motion of the
    top row, u(x) = u_top + theta_top x (x - x_top) (interp.rigid_extension of the row's vertex
    translations). The spline and its transpose then carry the cap nodes like the others (exact
    virtual work); without a rigid cap the spline continues linearly beyond the last node.
    Four times as many cap nodes move the titan4-flight push result by 3e-6 (v) and 2e-5 (pitch).
    """
    s = [np.asarray(x, dtype=float) for x in mm.joint_s]
    shapes = [np.asarray(a, dtype=float) for a in mm.joint_shapes]
    s_top = s[0][-1]
    if not rigid_cap or profile.length <= s_top + 1e-9:
        return tuple(s), tuple(shapes)
    n_cap = max(2, math.ceil((profile.length - s_top) / (s_top - s[0][-2])))
    s_cap = s_top + (profile.length - s_top) * np.arange(1, n_cap + 1) / n_cap
    r_cap, z_cap = profile.rz(s_cap)
    rim = np.flatnonzero(mm.vertices[:, 2] >= mm.vertices[:, 2].max() - 1e-9)
    rim_shapes = np.asarray(mm.vertex_shapes[rim], dtype=float).reshape(3 * rim.size, -1)
    for e, th in enumerate(mm.ref_theta):
        cap = (np.stack([r_cap * math.cos(th), r_cap * math.sin(th), z_cap], axis=1)
               - mm.cg_vehicle) @ mm.body_rotation
        E = rigid_extension(mm.vertices[rim], mm.vertices[mm.joint_nodes[e][-1]], cap)
        shapes[e] = np.concatenate([shapes[e], (E @ rim_shapes).reshape(n_cap, 3, -1)])
        s[e] = np.r_[s[e], s_cap]
    return tuple(s), tuple(shapes)


def build_coupled(case, *, modal: ModalModel | None = None, elastic: bool = True,
                  cells: int | None = None, sector_mass_scale=None, sector_cg_offset=None,
                  bellows_rule: str = "latched") -> CoupledModel:
    """Build the immutable coupled model of a validated Case.

    `modal`: a prebuilt ModalModel (else from the structure cache); `elastic=False` drops the
    modal DOFs (rigid sectors); `cells` overrides joint.cells (convergence studies).
    `sector_mass_scale` (3,) and `sector_cg_offset` (3, 3) m (world) disperse the rigid mass
    properties of each sector (Monte Carlo) without rebuilding the modes: the inertia about the
    c.g. scales with the mass, the c.g. moves by the offset (the joint lines stay where they are).
    `bellows_rule`: "latched" (default) or "v1", the rule before issue 13 (`core.push` docstring).
    """
    from plfsep_mb.inputs.case import rivet_curve_path
    from plfsep_mb.physics.structure.build import modal_model_from_case

    if bellows_rule not in BELLOWS_RULES:
        raise ValueError(f"bellows_rule must be one of {sorted(BELLOWS_RULES)}, got {bellows_rule!r}")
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

    side_sector, side_edge, side_sign = side_table()
    s_query = np.concatenate([cell_s, rivet_s])
    r_q, z_q = profile.rz(s_query)
    points = np.stack([np.stack([r_q * math.cos(t), r_q * math.sin(t), z_q], axis=1) for t in JOINT_ANGLES])
    n_modes = mm.omega.size if elastic else 0
    rigid_cap = case.structure.model == "builtin" and case.structure.nose_cap == "rigid"
    joint_s, joint_shapes = joint_node_fields(mm, profile, rigid_cap)
    nn = np.array([len(s) for s in joint_s], dtype=np.int64)
    Phi = np.zeros((2, 3 * nn.max(), n_modes))
    maps = []
    for e in range(2):
        if elastic:
            Phi[e, : 3 * nn[e]] = joint_shapes[e].reshape(3 * nn[e], n_modes)
        maps.append(build_spline_map(joint_s[e], s_query))
    nmax = int(nn.max())

    def stack(attr, width=None):
        rows = []
        for sm in maps:
            a = getattr(sm, attr)
            pad = [(0, 0)] * a.ndim
            if width is not None:
                pad[width] = (0, nmax - a.shape[width])
            rows.append(np.pad(a, pad))
        return np.ascontiguousarray(np.stack(rows))

    # edges with the same joint nodes (the built-in sector is symmetric) share one spline map
    edge_map = np.array([0, 0 if np.array_equal(joint_s[1], joint_s[0]) else 1], dtype=np.int64)
    maps = [maps[i] for i in sorted(set(edge_map.tolist()))]
    spline = (edge_map, stack("bands", 1), stack("B", 0), stack("B_start", 0), stack("q_index"),
              stack("q_weight"))
    sol = case.solver
    omega = mm.omega if elastic else np.zeros(0)
    zeta = mm.zeta if elastic else np.zeros(0)
    rec = modal_recurrence(np.tile(omega, 3), np.tile(zeta, 3), sol.dt)
    n_r = rivet_s.size
    rscale = np.ascontiguousarray(np.broadcast_to(np.asarray(case.joint.rivets.strength_scale, dtype=float),
                                                  (3 * n_r,)))
    return CoupledModel(
        case_name=case.name, strands=case.joint.charge.strands, gas=gas, modal=mm, pin_model=pm,
        gravity=g, vehicle=vehicle, masses=masses, cg0=cg0, inertia_world=inertia, R0=np.ascontiguousarray(R0),
        normals=np.stack([joint_normal(th) for th in JOINT_ANGLES]),
        side_sector=side_sector, side_edge=side_edge, side_sign=side_sign,
        joint_points=np.ascontiguousarray(points), Phi=Phi, n_nodes=nn, joint_s=joint_s, spline=spline,
        cell_s=cell_s, rivet_s=rivet_s,
        cell_length=float(gas.model.cell_length[0]), bellows_width=case.joint.bellows.width,
        engage_limit=case.joint.bellows.stroke + case.joint.bellows.vent_ramp,
        bellows_rule=BELLOWS_RULES[bellows_rule],
        contact_stiffness=case.joint.rail_contact_stiffness * float(gas.model.cell_length[0]),
        min_gas_opening=-0.5 * case.joint.bellows.initial_area / case.joint.bellows.width,
        p_amb=case.environment.ambient_pressure,
        rivet_curve=load_rivet_curve(rivet_curve_path(case.joint.rivets.curve)),
        rivet_scale=rscale, rivets_enabled=case.joint.rivets.enabled,
        dt=sol.dt, push_t_max=sol.push_t_max, free_dt=sol.free_flight_dt, t_end=sol.t_end,
        output_interval=sol.output_interval,
        sector_axes=np.stack([np.stack(sector_axes(name)) for name in SECTORS]),
        rec_push=rec, elastic=elastic,
        max_elastic_displacement=case.structure.max_elastic_displacement,
        vertex_check=core_modal.displacement_check_arrays(mm.vertex_shapes, mm.omega) if elastic else (),
        fold_par=fold_parameters(case.joint.bellows, float(gas.model.cell_length[0])),
    )


# ----------------------------------------------------------------------------------------------
# Per-run state


@dataclass(eq=False)
class PushState:
    """Per-run state of the coupled system (SI), mutated in place by `push_step` (and the kernels)."""

    t: float
    q: np.ndarray                    # (21,) Pinocchio configuration of the three free-flyers
    v: np.ndarray                    # (18,) body-frame twists
    Q: np.ndarray                    # (3 * n_modes,) modal coordinates, sector-major
    V: np.ndarray                    # (3 * n_modes,) modal velocities
    gas: gasnet.GasState
    rivets: RivetState               # 3 * n_rivets rivets, joint-major
    delta: np.ndarray                # (3, n_cells + n_rivets) openings at t (m): cells, then rivets (a failed
    #                                  rivet's is no longer evaluated: its last value; `rivet_openings`)
    delta_prev: np.ndarray           # (3, n_cells + n_rivets) the openings of the step before
    engaged: np.ndarray              # (3, n_cells) bool: the bellows still pushes
    d_gas: np.ndarray                # (3, n_cells) the opening the gas network is at (m)
    rivet_failure_time: np.ndarray   # (3, n_rivets) s, NaN while intact
    p: np.ndarray                    # (3, 3) c.g. positions at t
    R: np.ndarray                    # (3, 3, 3) orientations at t
    Y: np.ndarray                    # (2 edges, 3 n_nodes, 3 sectors) joint-node displacements, structural frame
    nbs: np.ndarray                  # (6, 3) joint normals in the structural frames
    queries: np.ndarray              # (3, n_cells + n_rivets) per joint its live query points (core.push.live_queries)
    n_queries: np.ndarray            # (3,) how many: the cells and the intact rivets
    ledger: np.ndarray = field(default_factory=lambda: np.zeros(4))  # bellows, damping, gravity, fold work (J)
    impulse: np.ndarray = field(default_factory=lambda: np.zeros((3, 3)))  # N s, Σ F_joint dt per sector
    angular_impulse: np.ndarray = field(default_factory=lambda: np.zeros((3, 3)))  # N m s, Σ M_cg dt (world)
    f_bellows: np.ndarray | None = None  # (3, n_cells) bellows force of the last step (N)
    f_rivet: np.ndarray | None = None    # (3, n_rivets) rivet force of the last step (N)
    steps: int = 0
    fold_plastic: np.ndarray | None = None  # (3, n_cells) the bellows' unfolded (plastic) opening (m)
    f_fold: np.ndarray | None = None     # (3, n_cells) unfolding resistance of the last step (N)
    done: np.ndarray = field(default_factory=lambda: np.zeros(1, dtype=bool))  # [core.push.push_done]

    @property
    def delta_cells(self) -> np.ndarray:
        """(3, n_cells) openings at the gas cells at t (m)."""
        return self.delta[:, : self.engaged.shape[1]]

    @property
    def delta_rivets(self) -> np.ndarray:
        """(3, n_rivets) openings at the rivets (m): at t for the intact ones, a failed one's as last
        evaluated (`rivet_openings` gives them all at t)."""
        return self.delta[:, self.engaged.shape[1]:]

    @property
    def bellows_work(self) -> float:
        """J, Σ F_bellows Δδ on the rails."""
        return float(self.ledger[core.L_BELLOWS_WORK])

    @property
    def damping_loss(self) -> float:
        """J, modal damping dissipation."""
        return float(self.ledger[core.L_DAMPING])

    @property
    def gravity_work(self) -> float:
        """J, work of gravity on the sectors."""
        return float(self.ledger[core.L_GRAVITY_WORK])

    @property
    def fold_work(self) -> float:
        """J, plastic work of unfolding the bellows: the booked steps and the last one (core.bellows_fold)."""
        n = self.engaged.shape[1]
        return float(self.ledger[core.L_FOLD_WORK]) + pending_work(n, self.delta, self.delta_prev, self.f_fold)


def _kinematics(cm: CoupledModel, st: PushState) -> None:
    """Openings (at the live query points), poses and joint-node displacements of st at its
    configuration (core.push.kinematics)."""
    core.kinematics(st.q, st.Q.reshape(3, -1), *_joint_args(cm), st.queries, st.n_queries, st.p, st.R, st.Y,
                    st.nbs, st.delta)


def rivet_openings(cm: CoupledModel, st: PushState) -> np.ndarray:
    """(3, n_rivets) openings at every rivet, failed ones included, at st's configuration (m)."""
    nq = st.delta.shape[1]
    scratch = (st.p.copy(), st.R.copy(), st.Y.copy(), st.nbs.copy(), st.delta.copy())
    core.kinematics(st.q, st.Q.reshape(3, -1), *_joint_args(cm), np.tile(np.arange(nq), (3, 1)),
                    np.full(3, nq), *scratch)
    return scratch[-1][:, cm.n_cells:]


def initial_push_state(cm: CoupledModel) -> PushState:
    """Sectors at rest in their assembled positions, gas empty at ambient, rivets intact."""
    n_modes = cm.rec_push.omega.size
    J, n = cm.gas.model.n_joints, cm.gas.model.n_cells
    n_r = cm.rivet_s.size
    zeros_c = np.zeros((J, n))
    st = PushState(
        t=0.0, q=initial_configuration(cm.pin_model, cm.cg0), v=np.zeros(cm.pin_model.nv),
        Q=np.zeros(n_modes), V=np.zeros(n_modes), gas=gasnet.initial_state(cm.gas.model, zeros_c),
        rivets=RivetState.zeros(3 * n_r), delta=np.zeros((3, n + n_r)), delta_prev=np.zeros((3, n + n_r)),
        engaged=np.ones((3, n), dtype=bool), d_gas=zeros_c.copy(),
        rivet_failure_time=np.full((3, n_r), np.nan), p=np.zeros((3, 3)), R=np.zeros((3, 3, 3)),
        Y=np.zeros((2, cm.Phi.shape[1], 3)), nbs=np.zeros((6, 3)),
        queries=np.tile(np.arange(n + n_r), (3, 1)), n_queries=np.full(3, n + n_r),
        f_bellows=np.zeros((3, n)), f_rivet=np.zeros((3, n_r)), fold_plastic=zeros_c.copy(),
        f_fold=zeros_c.copy())
    _kinematics(cm, st)
    st.delta_prev[:] = st.delta
    # the assembled opening (zero up to round-off) is where the folds start unstressed
    st.fold_plastic[:] = st.delta_cells
    st.done[0] = core.push_done(cm.bellows_rule, cm.rivets_enabled, n, st.n_queries, st.engaged, st.delta_prev,
                                cm.engage_limit)
    return st


class _Work:
    """Per-run scratch of the push loop (outputs of the kernels, Pinocchio forces), not state."""

    def __init__(self, cm: CoupledModel):
        m = cm.rec_push.omega.size // 3
        self.F, self.M = np.zeros((3, 3)), np.zeros((3, 3))
        self.wrench_local = np.zeros((3, 6))   # per sector: force, moment in its frame (pin.Force.vector)
        self.f_modal = np.zeros((3, m))
        self.v_w, self.w, self.dq = np.zeros((3, 3)), np.zeros((3, 3)), np.zeros(cm.pin_model.nv)
        self.info = core_status.new_info()
        self.tau = np.zeros(cm.pin_model.nv)
        self.jids = sector_joint_ids(cm.pin_model)
        self.fext = pin.StdVec_Force()
        for _ in range(cm.pin_model.njoints):
            self.fext.append(pin.Force.Zero())
        self.twozw = np.ascontiguousarray(2.0 * cm.rec_push.zeta * cm.rec_push.omega)
        # core.modal.elastic_displacement_check's arrays (empty for rigid sectors: nothing to check)
        none = (np.zeros(0), np.zeros(0), np.zeros(0, dtype=np.int64), np.zeros((0, 3, 0)), np.zeros(0))
        self.vertex_check = (cm.modal.omega, *cm.vertex_check) if cm.elastic else none
        # each sector's Pinocchio force and the row of wrench_local it takes (views made once)
        self.fext_rows = [(self.fext[jid], self.wrench_local[k]) for k, jid in enumerate(self.jids)]
        self._bound = None

    def kernel_args(self, cm: CoupledModel, st: PushState) -> tuple:
        """(forces_and_loads' arguments after t, advance's after (t, dt, rule, steps, n_cells, q)) for
        st, built on its first step: the kernels update the state's arrays in place, so the tuples hold
        for every step of that state (st.q, rebound by pin.integrate, and the scalars are passed apart)."""
        return self._bind(cm, st)[1:3]

    def kernels(self, cm: CoupledModel, st: PushState) -> tuple:
        """(forces_and_loads_bound as the compiled entry point of its arguments' types (`entry_point`:
        it takes only the clock and the structref), advance_bound and rigid_increment loaded for theirs
        and called through their dispatchers, and kernel_args bound for st into the one structref the
        first two take last (core.bound_args)."""
        return self._bind(cm, st)[3]

    def _bind(self, cm: CoupledModel, st: PushState) -> tuple:
        if self._bound is None or self._bound[0] is not st:
            fa, aa = _forces_args(cm, st, self), _advance_args(cm, st, self)
            b = bind(fa, aa)
            forces = entry_point(core.forces_and_loads_bound, (st.t, b))
            # loaded for these types, but called through their dispatchers, which check the types: they
            # take Pinocchio's fresh q and accelerations every step, and an entry point handed an array of
            # another rank or layout would crash or misread it (~0.5 us a call more, measured)
            entry_point(core.advance_bound, (st.t, cm.dt, cm.bellows_rule, st.steps, cm.n_cells, st.q, b))
            entry_point(core.rigid_increment, (st.R, st.v, st.v, cm.dt, self.v_w, self.w, self.dq))
            entries = (forces, core.advance_bound, core.rigid_increment, b)
            self._bound = (st, fa, aa, entries)
        return self._bound


def entry_point(kernel, args: tuple):
    """The compiled entry point of numba dispatcher `kernel` for the types of `args` (loaded from the
    cache or compiled on the first request). Called directly it skips the dispatcher's matching of
    the argument types (~0.5 us a call with the bound structref, ~1.5 us with forces_and_loads' 63
    arguments, measured); only for arguments of exactly these types: nothing is checked, and an array
    of another dtype, rank or layout is misread or crashes the process. The push loop calls only
    forces_and_loads_bound so (a float and the structref bound once)."""
    sig = tuple(kernel.typeof_pyval(a) for a in args)
    if sig not in kernel.overloads:
        kernel.compile(sig)
    return kernel.overloads[sig].entry_point


def load_push_kernels(cm: CoupledModel) -> float:
    """Load the push loop's compiled kernels for cm's argument types (from numba's disk cache, or
    compile them) now rather than in the first push's first step; returns the seconds it took. Every
    later push of a model of these types binds them at no cost. On a cold cache `core.push.advance`
    (two thirds of the compile) is compiled by a second process meanwhile (kernel_cache.compile_in_child)
    and then loaded from the cache: on two cores the first run waits ~21 s instead of ~32 s (measured)."""
    t0 = time.perf_counter()
    w, st = _Work(cm), initial_push_state(cm)
    fa, aa = _forces_args(cm, st, w), _advance_args(cm, st, w)
    typeof = core.advance_bound.typeof_pyval
    sig = tuple(typeof(a) for a in (st.t, cm.dt, cm.bellows_rule, st.steps, cm.n_cells, st.q)) \
        + (bound_type(typeof(fa), typeof(aa)),)
    child = None if kernel_cache.is_cached(core.advance_bound, sig) else kernel_cache.compile_in_child(core.advance_bound, sig)
    try:
        entry_point(core.forces_and_loads_bound, (st.t, bind(fa, aa)))   # this process's share meanwhile
        kernel_cache.finish_child(child)
    except BaseException:   # an error or a signal here: no compiling process is left behind
        kernel_cache.finish_child(child, kill=True)
        raise
    w.kernels(cm, st)
    return time.perf_counter() - t0


def _forces_args(cm: CoupledModel, st: PushState, w: _Work) -> tuple:
    """core.push.forces_and_loads' arguments after t."""
    gs = st.gas
    par, _, cells, _, _ = cm.gas.model.packed
    r = st.rivets
    return (cm.dt, cm.bellows_rule, cm.n_cells, st.delta, st.delta_prev, st.engaged, par, cells,
            gs.U.reshape(-1), gs.opening.reshape(-1), cm.bellows_width * cm.cell_length, cm.p_amb,
            cm.contact_stiffness, cm.min_gas_opening, *curve_arrays(cm.rivet_curve), r.opening, r.plastic,
            r.max_opening, r.failed, r.work, cm.rivet_scale, cm.rivets_enabled, st.rivet_failure_time,
            *_joint_args(cm), st.queries, st.n_queries, st.R, st.Y, st.nbs, st.f_bellows, st.f_rivet, w.F,
            w.M, w.wrench_local, w.f_modal, st.impulse, st.angular_impulse, st.ledger, w.info,
            cm.fold_par, st.fold_plastic, st.f_fold)


def _advance_args(cm: CoupledModel, st: PushState, w: _Work) -> tuple:
    """core.push.advance's arguments after (t, dt, rule, steps, n_cells, q)."""
    gm, gs = cm.gas.model, st.gas
    return (st.v, w.v_w, w.w, cm.masses, cm.gravity, cm.rec_push.coef, w.twozw, st.Q, st.V, w.f_modal,
            *_joint_args(cm), st.queries, st.n_queries, st.p, st.R, st.Y, st.nbs, st.delta, st.delta_prev,
            st.engaged, st.f_bellows, cm.engage_limit, cm.min_gas_opening, st.d_gas, *gm.packed,
            gs.m.reshape(-1), gs.U.reshape(-1),
            gs.opening.reshape(-1), gs.ignited.reshape(-1), gs.ledger, gs.wall, *gasnet.work_arrays(gm, gs),
            st.ledger, w.info, *w.vertex_check, cm.max_elastic_displacement, cm.rivets_enabled, st.done)


def _joint_args(cm: CoupledModel) -> tuple:
    """The joint coupling arrays of the core.push kernels: R0, Phi, nn, the side table, the normals,
    the material points, the c.g.s and the spline maps."""
    return (cm.R0, cm.Phi, cm.n_nodes, cm.side_sector, cm.side_edge, cm.side_sign, cm.normals,
            cm.joint_points, cm.cg0, *cm.spline)


def _raise(cm: CoupledModel, status: int, info, note: str = "") -> None:
    """A kernel status as a SimulationError naming time, place and quantity (then `note`)."""
    if status == core_status.OK:
        return
    if status in core_status.GAS_STATUSES:
        try:
            gasnet.raise_gas_status(cm.gas.model, status, info)
        except gasnet.GasNetworkError as exc:
            raise SimulationError(str(exc)) from None
    what, t, k, value = core_status.describe(status, info)
    n, n_r = cm.n_cells, cm.rivet_s.size
    if status == core_status.RAIL_INTERPENETRATION:
        j, i = divmod(k, n)
        where = (f"joint {JOINTS_NAMES[j]}, cell {i} (s = {cm.cell_s[i]:.3f} m); raise joint.rail_contact_stiffness")
    elif status == core_status.RIVET_NONFINITE_OPENING:
        j, i = divmod(k, n_r)
        where = f"joint {JOINTS_NAMES[j]}, rivet {i} (s = {cm.rivet_s[i]:.3f} m)"
    elif status in (core_status.NONFINITE_FORCE, core_status.NONFINITE_OPENING):
        j, i = divmod(k, n + n_r)
        where = (f"joint {JOINTS_NAMES[j]}, cell {i} (s = {cm.cell_s[i]:.3f} m)" if i < n
                 else f"joint {JOINTS_NAMES[j]}, rivet {i - n} (s = {cm.rivet_s[i - n]:.3f} m)")
    elif status == core_status.NONFINITE_MODAL:
        m = max(1, cm.rec_push.omega.size // 3)
        where = f"sector {SECTORS[k // m]}, mode {k % m}"
    elif status == core_status.NONFINITE_RIGID:
        where = f"sector {SECTORS[k]}"
    elif status == core_status.ELASTIC_DISPLACEMENT_LIMIT:
        sector, vertex = divmod(k, cm.modal.vertices.shape[0])
        x = ", ".join(f"{c:.3f}" for c in cm.modal.vertices[vertex])
        where = (f"sector {SECTORS[sector]}, node {vertex} (body frame {x} m); the limit "
                 f"structure.max_elastic_displacement is {cm.max_elastic_displacement:g} m")
    else:
        where = f"index {k}"
    raise SimulationError(f"t = {t:.6f} s: {what} = {value!r} at {where}{note}")


def step_forces(cm: CoupledModel, st: PushState, w: _Work) -> None:
    """Joint forces at t_n and their loads on the sectors (core.push.forces_and_loads)."""
    forces, _, _, bound = w.kernels(cm, st)
    status = forces(st.t, bound)
    if status != core_status.OK:
        _raise(cm, status, w.info)


def step_rigid(cm: CoupledModel, data: pin.Data, st: PushState, w: _Work) -> None:
    """The rigid sectors over the step on Pinocchio: pin.aba, the world-axes velocity update, pin.integrate."""
    for f, wrench in w.fext_rows:
        f.vector = wrench          # one conversion per sector: half the cost of .linear and .angular
    a = pin.aba(cm.pin_model, data, st.q, st.v, w.tau, w.fext)
    w.kernels(cm, st)[2](st.R, st.v, a, cm.dt, w.v_w, w.w, w.dq)
    st.q = pin.integrate(cm.pin_model, st.q, w.dq)


def step_advance(cm: CoupledModel, st: PushState, w: _Work) -> None:
    """Modes, openings at t_n+1, gas to t_n+1, the ledger and the elastic limit (core.push.advance); the
    clock."""
    dt = cm.dt
    _, advance, _, bound = w.kernels(cm, st)
    status = advance(st.t, dt, cm.bellows_rule, st.steps, cm.n_cells, st.q, bound)
    limit = status == core_status.ELASTIC_DISPLACEMENT_LIMIT
    if status == core_status.OK or limit:    # the step is done; the limit is a property of its end state
        st.gas.t = st.t + dt
        st.t += dt
        st.steps += 1
    if status != core_status.OK:
        _raise(cm, status, w.info, " (push)" if limit else "")


def check_elastic_limit(cm: CoupledModel, t: float, Q: np.ndarray, info: np.ndarray, phase: str = "push") -> None:
    """SimulationError once a vertex's elastic displacement passes structure.max_elastic_displacement
    (core.modal.elastic_displacement_check): the linear modal model no longer holds."""
    if not cm.elastic:
        return
    status = core_modal.elastic_displacement_check(t, Q, cm.modal.omega, *cm.vertex_check,
                                                   cm.max_elastic_displacement, info)
    _raise(cm, status, info, f" ({phase})")


def push_step(cm: CoupledModel, data: pin.Data, st: PushState, work: _Work | None = None) -> None:
    """Advance the coupled system by one push-phase step cm.dt (module docstring, `core.push`)."""
    w = work if work is not None else _Work(cm)
    step_forces(cm, st, w)
    step_rigid(cm, data, st, w)
    step_advance(cm, st, w)


def push_finished(cm: CoupledModel, st: PushState) -> bool:
    """Every rivet failed (or rivets off; no joint has a live rivet query left) and every bellows cell
    disengaged (past stroke + vent ramp): core.push.push_done of st, as its last step (or
    initial_push_state) found it (st.done is set only there: a state edited outside the kernels must
    set it anew)."""
    return bool(st.done[0])


def _ledger_delta(cm: CoupledModel, st: PushState) -> np.ndarray:
    """The cell openings the contact energy is evaluated at (those of the last force evaluation in v1)."""
    return st.delta_prev[:, : cm.n_cells] if cm.bellows_rule == core.BELLOWS_V1 else st.delta_cells


def energies(cm: CoupledModel, data: pin.Data, st: PushState) -> dict:
    """Energy ledger (J) at the current state; closure as in the module docstring (`ledger_rows` of one state)."""
    row = ledger_rows(cm, data, st.gas.initial_energy, *(np.asarray(x)[None] for x in ledger_inputs(cm, st)))[0]
    return dict(zip(ENERGY_TERMS, row.tolist()))


def ledger_inputs(cm: CoupledModel, st: PushState) -> tuple:
    """What the energy ledger of st is made from (`ledger_rows`' arguments of one state): q, v, Q, V, the
    gas's ledger (GasState's layout) and the terms that are sums over the state's arrays (J): the gas's
    internal energy, the ambient work p_amb ΔV, the rail contact energy, the rivets' and the fold work,
    and the push ledger (core.push L_*)."""
    ambient = cm.p_amb * float(np.sum(cm.bellows_width * cm.cell_length * st.d_gas))
    contact = 0.5 * cm.contact_stiffness * float(np.sum(np.minimum(_ledger_delta(cm, st), 0.0) ** 2))
    return (st.q, st.v, st.Q, st.V, st.gas.ledger, float(np.sum(st.gas.U)), ambient, contact,
            st.rivets.total_work, st.fold_work, st.ledger)


def ledger_rows(cm: CoupledModel, data: pin.Data, gas_initial_energy: float, q, v, Q, V, gas_ledger, gas,
                ambient, contact, rivet, fold, ledger) -> np.ndarray:
    """Energy ledger rows (n, len(ENERGY_TERMS)) (J) of n push states from their `ledger_inputs` (each with
    a leading axis of n states; gas_initial_energy: the ambient gas the network starts with, J); closure
    as in the module docstring. The modal energies are NumPy's sums over one state's row, so a row is
    the same to the bit whether its state is made alone or among others."""
    n = len(q)
    # the gas ledger's entries by name (GasState's layout; its properties read one state's)
    gl = {name: gas_ledger[:, i] for i, name in enumerate(gasnet.LEDGER_FIELDS)}
    kinetic = np.array([pin.computeKineticEnergy(cm.pin_model, data, q[i], v[i]) for i in range(n)])
    strain = 0.5 * np.sum((cm.rec_push.omega * Q) ** 2, axis=1)
    modal_kinetic = 0.5 * np.sum(V ** 2, axis=1)
    gas_initial = gl["charge_energy"]
    damping, gravity = ledger[:, core.L_DAMPING], ledger[:, core.L_GRAVITY_WORK]
    # the ambient gas the network starts with is in the ledger too
    closure = gas_initial + gas_initial_energy + gravity - (gas + gl["vented_energy"] + gl["heat_loss"] + ambient
                                                          + rivet + fold + contact + kinetic + strain
                                                          + modal_kinetic + damping)
    terms = {"charge": gl["chemical_energy"], "gas_initial": gas_initial, "gas_internal": gas,
             "vented": gl["vented_energy"], "heat_loss": gl["heat_loss"], "gas_work": gl["work"],
             "bellows_work": ledger[:, core.L_BELLOWS_WORK], "ambient_work": ambient, "rivet_work": rivet,
             "fold_work": fold, "contact": contact, "kinetic": kinetic, "strain": strain,
             "modal_kinetic": modal_kinetic, "damping": damping, "gravity_work": gravity, "closure_error": closure}
    return np.stack([terms[k] for k in ENERGY_TERMS], axis=1)


def sector_rates(cm: CoupledModel, q, v, t: float) -> dict:
    """c.g. velocity relative to the vehicle and rotation rates per sector (DESIGN 2.7).

    |v_rel|, v_rel · e_r, pitch = ω · e_t, yaw = ω · e_r, roll = ω · e_z (rad/s), with the sector axes
    of t = 0."""
    _, R = sector_poses(q)
    return _rates_at(cm, R, v, t)


def _rates_at(cm: CoupledModel, R, v, t) -> dict:
    """sector_rates with the sector rotations R (..., 3, 3, 3) at hand; leading axes are states
    (v (..., 18), t (...)), as the free flight records its states at once."""
    vb = np.asarray(v).reshape(R.shape[:-2] + (6,))
    v_w = np.einsum("...kij,...kj->...ki", R, vb[..., :3]) - cm.vehicle.velocity(t)[..., None, :]
    w_w = np.einsum("...kij,...kj->...ki", R, vb[..., 3:])
    ax = cm.sector_axes
    return {"velocity": v_w, "omega": w_w, "cg_velocity": np.linalg.norm(v_w, axis=-1),
            "radial_velocity": np.einsum("...ki,ki->...k", v_w, ax[:, 0]),
            "pitch_rate": np.einsum("...ki,ki->...k", w_w, ax[:, 1]),
            "yaw_rate": np.einsum("...ki,ki->...k", w_w, ax[:, 0]),
            "roll_rate": np.einsum("...ki,ki->...k", w_w, ax[:, 2])}


# ----------------------------------------------------------------------------------------------
# Recording and the whole run


RATE_KEYS = ("cg_velocity", "radial_velocity", "pitch_rate", "yaw_rate", "roll_rate")  # Recorder.rates rows
RATE_UNITS = ("m/s", "m/s", "rad/s", "rad/s", "rad/s")  # of each RATE_KEYS row (SI)
ENERGY_TERMS = ("charge", "gas_initial", "gas_internal", "vented", "heat_loss", "gas_work", "bellows_work",
                "ambient_work", "rivet_work", "fold_work", "contact", "kinetic", "strain", "modal_kinetic", "damping",
                "gravity_work", "closure_error")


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
    Q: list = field(default_factory=list)             # modal coordinates (3, m), push phase only
    V: list = field(default_factory=list)             # modal velocities (3, m), push phase only

    def sample(self, cm: CoupledModel, t: float, phase: int, q, v, Q, V, pressures, energy: dict, poses=None) -> None:
        """Append the state at t (`extend` with one state) and its modal coordinates and velocities;
        poses: (p, R) of q (sector_poses) when already at hand."""
        p, R = sector_poses(q) if poses is None else poses
        self.extend(cm, np.array([t]), phase, np.asarray(q)[None], np.asarray(v)[None], pressures,
                    np.array([[energy.get(k, np.nan) for k in ENERGY_TERMS]]), p[None], R[None])
        self.Q.append(np.asarray(Q).reshape(3, -1).copy())
        self.V.append(np.asarray(V).reshape(3, -1).copy())

    def extend(self, cm: CoupledModel, t, phase: int, q, v, pressures, energy, P, R) -> None:
        """Append n states of one phase without their modal state: t (n,), q (n, 21), v (n, 18), the
        station pressures (n, 12), or (12,) for every state, the ledger rows energy (n, len(ENERGY_TERMS)),
        c.g. positions P (n, 3, 3) and rotations R (n, 3, 3, 3) of q (the arrays may be reused by the
        caller after: what is kept is copied)."""
        n = len(t)
        pressures = np.asarray(pressures)
        pressures = list(pressures.copy()) if pressures.ndim == 2 else [pressures] * n
        r = _rates_at(cm, R, v, t)
        # everything made before the first append: the lists stay of one length if making fails
        rates = np.stack([r[k] for k in RATE_KEYS], axis=1)
        vehicle, energy = cm.vehicle.position(np.asarray(t)), np.array(energy)
        self.t.extend(np.asarray(t).tolist())
        self.phase.extend([phase] * n)
        self.pressure.extend(pressures)
        self.position.extend(np.array(P))
        self.quaternion.extend(np.asarray(q).reshape(n, 3, 7)[:, :, 3:].copy())
        self.velocity.extend(r["velocity"])
        self.omega.extend(r["omega"])
        self.rates.extend(rates)
        self.vehicle.extend(vehicle)
        self.energy.extend(energy)


def station_pressures(cm: CoupledModel, st: PushState) -> np.ndarray:
    """Bellows pressure (Pa) at the 12 stations (joint × station)."""
    p_c = gasnet.bellows_pressure(cm.gas.model, st.gas)
    return p_c[cm.gas.station_joint, cm.gas.station_cell]


class PushSamples:
    """The push phase's Recorder samples, made in batches: `add` copies a state's raw inputs (its
    `ledger_inputs` and station pressures) into rows, and `flush` makes the samples of
    the rows added since the last flush at once (the ledger by `ledger_rows`, the rest by Recorder.extend),
    the same samples as Recorder.sample state by state, to the bit. A sample during the push is then a
    few reductions and copies, ~21 us hot and ~90 us in the push (where the kernels have evicted the
    interpreter's data), instead of ~200 us of NumPy calls on small arrays and the caches they evicted
    (measured on titan4-flight: its 224 samples added ~0.07 s to the push before, ~0.02 s now). The rows
    are never reused: the Recorder's Q and V are views of them. Every BATCH rows are made into samples
    as they come (`add` returns what that flush returns), so a non-finite ledger stops the push within
    BATCH samples of it."""

    #: rows made into samples at a time (~0.2 ms each flush; 224 samples on titan4-flight)
    BATCH = 16

    def __init__(self, cm: CoupledModel, rec: Recorder, st: PushState, capacity: int):
        self.cm, self.rec, self.n, self.done = cm, rec, 0, 0
        self.data = cm.pin_model.createData()
        self.initial_energy = st.gas.initial_energy
        self.t = np.empty(capacity)
        self.inputs = [np.empty((capacity,) + np.shape(x)) for x in ledger_inputs(cm, st)]
        self.pressures = np.empty((capacity, cm.gas.station_joint.size))

    def add(self, st: PushState) -> float | None:
        """Copy the state's inputs into the next row; every BATCH rows, flush (its return value)."""
        i = self.n
        self.t[i] = st.t
        for row, x in zip(self.inputs, ledger_inputs(self.cm, st)):
            row[i] = x
        self.pressures[i] = station_pressures(self.cm, st)
        self.n = i + 1
        return self.flush() if self.n - self.done >= self.BATCH else None

    def flush(self) -> float | None:
        """Append the samples of the rows added since the last flush to the Recorder. Returns None, or
        the time of the first of them whose ledger is not finite: the samples are then appended up to
        it, the later ones dropped."""
        a, b, cm, rec = self.done, self.n, self.cm, self.rec
        if a == b:
            return None
        ins = [x[a:b] for x in self.inputs]
        energy = ledger_rows(cm, self.data, self.initial_energy, *ins)
        bad = np.flatnonzero(~np.isfinite(energy[:, ENERGY_TERMS.index("closure_error")]))
        stop = bad[0] + 1 if bad.size else b - a
        t, energy, ins = self.t[a:a + stop], energy[:stop], [x[:stop] for x in ins]
        q, v, Q, V = ins[:4]
        P, R = sector_poses(q.ravel())
        rec.extend(cm, t, 0, q, v, self.pressures[a:a + stop], energy, P.reshape(stop, 3, 3),
                   R.reshape(stop, 3, 3, 3))
        rec.Q.extend(Q.reshape(stop, 3, -1))
        rec.V.extend(V.reshape(stop, 3, -1))
        self.done = b   # (after the appends: rows an interrupted flush did not append are still due)
        return float(t[-1]) if bad.size else None


def run_push(cm: CoupledModel, rec: Recorder | None = None, progress=None,
             on_step=None) -> tuple[PushState, pin.Data, dict]:
    """Run the push phase until the joints have released (push_finished) or push_t_max.

    `on_step(t, q, Q, V)` (an observer such as the clearance check) is handed the initial state and
    the state after every integrator step. `rec` gets a sample every output interval (PushSamples:
    made PushSamples.BATCH at a time, and at the end of the push or when it stops; a sample whose
    energy ledger is not finite raises a SimulationError naming its time, the later ones dropped, with
    the state then reached as the error's push_state). Returns (state, pin data, info) with
    info = {"steps", "wall_s", "released"}.
    """
    st = initial_push_state(cm)
    data = cm.pin_model.createData()
    every = max(1, int(round(cm.output_interval / cm.dt)))
    n_max = int(math.ceil(cm.push_t_max / cm.dt - 1e-9))
    t0 = time.perf_counter()
    samples = PushSamples(cm, rec, st, n_max // every + 2) if rec is not None else None
    if samples is not None:
        samples.add(st)
    released = False
    work = _Work(cm)
    try:
        if on_step is not None:
            on_step(st.t, st.q, st.Q, st.V)
        for n in range(1, n_max + 1):
            released = _push_one(cm, data, st, work, samples, progress, on_step, every, n, n_max)
            if released:
                break
        bad = samples.flush() if samples is not None else None
        if bad is not None:
            raise _non_finite_ledger(bad)
    except BaseException as exc:
        # what was computed stays with the error (the runner writes it as a failed/interrupted run)
        exc.push_state = st
        if samples is not None:
            with contextlib.suppress(Exception):   # (the error to report is this one)
                samples.flush()   # the samples before the stop (none twice: a flush appends only new rows)
        raise
    return st, data, {"steps": st.steps, "wall_s": time.perf_counter() - t0, "released": released}


def _non_finite_ledger(t: float) -> SimulationError:
    return SimulationError(f"t = {t:.6f} s: non-finite energy ledger")


def _push_one(cm, data, st, work, samples, progress, on_step, every, n, n_max) -> bool:
    """Step n of run_push: the step, the observer, the sample, the progress; True once released."""
    push_step(cm, data, st, work)
    if on_step is not None:
        on_step(st.t, st.q, st.Q, st.V)
    released = push_finished(cm, st)
    if samples is not None and (n % every == 0 or released or n == n_max):
        bad = samples.add(st)
        if bad is not None:
            raise _non_finite_ledger(bad)
    if progress is not None and n % every == 0:
        progress(st.t, cm.push_t_max)
    return released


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


def free_flight_energies(cm: CoupledModel, data: pin.Data, e_push: dict, p_push, P, q, v, Q, V) -> np.ndarray:
    """Ledger rows (n, len(ENERGY_TERMS)) of n free-flight states: the gas terms are frozen at the end of
    the push; gravity does work on the falling sectors; modal damping dissipates the vibration
    energy. P (n, 3, 3): c.g. positions of q (n, 21); v (n, 18), Q and V (n, 3 m)."""
    n = len(q)
    e = np.tile([e_push.get(k, np.nan) for k in ENERGY_TERMS], (n, 1))
    col = {k: e[:, i] for i, k in enumerate(ENERGY_TERMS)}
    col["gravity_work"][:] = e_push["gravity_work"] + np.sum(
        (cm.masses[:, None] * cm.gravity[None, :] * (P - p_push)).reshape(n, -1), axis=1)
    col["kinetic"][:] = [pin.computeKineticEnergy(cm.pin_model, data, q[i], v[i]) for i in range(n)]
    col["strain"][:] = 0.5 * np.sum((cm.rec_push.omega * Q) ** 2, axis=1)
    col["modal_kinetic"][:] = 0.5 * np.sum(V ** 2, axis=1)
    modal_push = e_push["strain"] + e_push["modal_kinetic"]
    col["damping"][:] = e_push["damping"] + modal_push - (col["strain"] + col["modal_kinetic"])
    col["closure_error"][:] = (e_push["closure_error"] - (col["kinetic"] - e_push["kinetic"])
                               + (col["gravity_work"] - e_push["gravity_work"]))
    return e


class FreeFlightSamples:
    """The free flight's Recorder samples, made BLOCK states at a time: `add` copies a state into the
    block's rows, and a full block (or `flush`, at the end or when the run stops) is handed to the
    Recorder at once, the same samples as Recorder.sample state by state, to the bit. The rows are
    reused block after block, so the ~12 kB of modal coordinates and velocities of a state are never
    written to fresh memory: those of the free flight are reduced to the ledger's strain and modal
    kinetic energy and not kept in the Recorder (its Q and V are the push phase's, which the
    snapshots read). Per state ~50 µs of NumPy calls on 3x3 arrays before, ~15 µs now (measured)."""

    BLOCK = 128  # states per block: 1.5 MB of rows with 248 modes per sector

    def __init__(self, cm: CoupledModel, rec: Recorder, e_push: dict, p_push, pressures, q, v, Q, V):
        self.cm, self.rec, self.e_push, self.p_push, self.pressures = cm, rec, e_push, p_push, pressures
        self.data = cm.pin_model.createData()  # its own: the integrator's is not touched between steps
        n = self.BLOCK
        self.t = np.empty(n)
        self.q, self.v = np.empty((n, np.size(q))), np.empty((n, np.size(v)))
        self.Q, self.V = np.empty((n, np.size(Q))), np.empty((n, np.size(V)))
        self.n = 0

    def add(self, t: float, q, v, Q, V) -> None:
        i = self.n
        self.t[i], self.q[i], self.v[i], self.Q[i], self.V[i] = t, q, v, Q, V
        self.n = i + 1
        if self.n == self.BLOCK:
            self.flush()

    def flush(self) -> None:
        """Append the rows of the block to the Recorder (phase 1, pressures frozen); the block is empty
        after."""
        n, cm, rec = self.n, self.cm, self.rec
        if n == 0:
            return
        self.n = 0   # first: a flush that fails part-way is not appended again by the run's final flush
        t, q, v, Q, V = (x[:n] for x in (self.t, self.q, self.v, self.Q, self.V))
        P, R = sector_poses(q.ravel())
        P, R = P.reshape(n, 3, 3), R.reshape(n, 3, 3, 3)
        rec.extend(cm, t, 1, q, v, self.pressures,
                   free_flight_energies(cm, self.data, self.e_push, self.p_push, P, q, v, Q, V), P, R)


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
    rec_free = modal_recurrence(cm.rec_push.omega, cm.rec_push.zeta, h) if cm.elastic else None
    p_final = station_pressures(cm, st)
    info = core_status.new_info()
    samples = FreeFlightSamples(cm, rec, e_push, p_push, p_final, q, v, Q, V) if rec is not None else None
    try:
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
            check_elastic_limit(cm, t, Q, info, "free flight")
            if on_sample is not None:
                on_sample(t, q, v, Q, V)
            if samples is not None:
                samples.add(t, q, v, Q, V)
            if progress is not None:
                progress(t, cm.t_end)
    finally:  # a run stopped by a fault or a signal keeps every state recorded before it
        if samples is not None:
            samples.flush()
    st.q, st.v, st.Q, st.V, st.t = q, v, Q, V, t
    return {"steps": steps, "wall_s": time.perf_counter() - t0, "groups": [[SECTORS[k] for k in g] for g in groups],
            "lock_loss_J": lock_loss}
