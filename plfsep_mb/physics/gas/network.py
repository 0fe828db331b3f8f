"""Joint gas network: cells x subcells A/B/C joined by orifices, all joints at once (DESIGN 2.3).

Model/Data split (Pinocchio style):

* `GasNetwork` - immutable topology and parameters, built once by `build_network` (plain SI).
* `GasState`   - per-run arrays: mass m (kg) and internal energy U (J) of every subcell, shape
  (joints, cells, 3) with the last axis A (inner tube), B (annulus), C (bellows), plus the
  current bellows opening and the energy/mass ledger.
* `step(model, state, t, dt, opening, opening_rate)` advances the state IN PLACE from t to t+dt
  and returns it. `opening` (m, shape (joints, cells)) is the rail opening delta of every cell at
  time t, `opening_rate` (m/s) its rate over the step: delta(t + tau) = opening + rate * tau.
  If `opening` differs from the opening the state was left at, the jump is applied first, as an
  instantaneous isentropic volume change (its work is booked). Then `bellows_pressure(model,
  state)` gives p_C (Pa) per cell for the bellows force (p_C - p_amb) w l.

Physics per substep of length h (operator split, each part conservative):

1. volume: V_C = V_C0 + w l delta (DESIGN 2.3, piston/cylinder); the gas in C is compressed
   isentropically, U <- U (V_old/V_new)^(gamma-1), which is the exact p dV work of an adiabatic
   volume change and also the paper's Eq 23 correction; the work is booked.
2. orifice flows (paper Eqs 16-19, `orifice`): links A_i-B_i, B_i-C_i (vent holes), A_i-A_i+1,
   B_i-B_i+1, C_i-C_i+1 (passage cross-sections), C_i-ambient (bellows vent, area ramping from 0
   to vent_area_per_length * l as delta goes from stroke to stroke + vent_ramp). Joint ends are
   closed. Rates:
     first-law (default, DESIGN 2.3): dm/dt = sum in - sum out; dU/dt = sum in cp T_up - sum out cp T
     paper (Eqs 20-22): same mass balance; the temperature is mixed mass-weighted,
       (m T)' = sum in T_up mdot - sum out T mdot, i.e. energy is carried as cv T (no flow work).
   Integrated explicitly (Euler = paper Eq 20 with alpha = 1, or Heun's 2nd order), with a
   flux limiter that stops one link from more than equalising its two pressures in one substep
   (the unchoked law has an infinite slope at pr = 1; without it the explicit scheme chatters).
   The limiter only acts where the flow would equalise within a substep, and it is applied to the
   link flux, so mass and energy stay conserved to round-off.
3. wall heat loss Q = f_h h A_wall (T - T_wall), h from convective correlations driven by each
   subcell's gas state and link flows (`core.heat`: Gnielinski pipe flow along tubes and bellows,
   Martin impinging vent-hole jets, laminar floor) or one constant h (heat_transfer="constant"),
   integrated exactly (exponential relaxation at fixed mass), so it is stable for any h and any
   near-empty subcell.

Sub-stepping: each step is split into k equal substeps with k = ceil(dt * sigma_max / cfl), where
sigma_k = sum over the links of subcell k of Cd A c_up / V_k is the inverse orifice (acoustic
filling) time constant; at the default sizes and dt = 2 us, k = 1.

Ignition: subcell A of a cell receives the charge gas (mass and internal energy from
`gas.charge`) at the start of the step that contains its ignition time t = delay + x/V from the
nearest live detonator of its joint (paper: t_i = x_i/V). A joint with no live detonator never
ignites.

Fail loudly: a NaN or a negative mass or internal energy raises `GasNetworkError` naming time,
joint, cell, subcell and quantity.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from plfsep_mb.core import gas as core_gas
from plfsep_mb.core import heat as core_heat
from plfsep_mb.core import status as core_status

from .orifice import choked_flow_function, critical_pressure_ratio

__all__ = ["GasNetwork", "GasState", "GasNetworkError", "build_network", "ignition_times",
           "initial_state", "step", "pressures", "temperatures", "bellows_pressure", "volumes",
           "energy_audit", "substeps_needed", "SUBCELLS", "LEDGER_FIELDS"]

SUBCELLS = ("A", "B", "C")
_TINY = 1e-300  # keeps U/(m cv) finite (= 0) in an empty subcell without a branch


class GasNetworkError(RuntimeError):
    """A non-physical gas state (NaN, negative mass or energy), with its location."""


@dataclass(frozen=True, eq=False)
class GasNetwork:
    """Immutable network model (SI). Arrays are (joints, cells) unless noted; read-only."""

    n_joints: int
    n_cells: int
    joint_names: tuple
    cell_length: np.ndarray          # (J,) m
    s_center: np.ndarray             # m, arc length of each cell centre from the base
    V_A: np.ndarray                  # m^3
    V_B: np.ndarray                  # m^3
    V_C0: np.ndarray                 # m^3, bellows volume at zero opening
    dVC_ddelta: np.ndarray           # m^2, w l
    C_area0: float                   # m^2, bellows free cross-section at zero opening
    bellows_width: float             # m
    stroke: float                    # m
    vent_ramp: float                 # m
    vent_area_full: np.ndarray       # m^2 per cell, vent_area_per_length * l
    wall_A: np.ndarray               # m^2
    wall_B: np.ndarray               # m^2
    wall_C_per_opening: np.ndarray   # m, d(A_wall,C)/d delta
    wall_C0: np.ndarray              # m^2
    charge_mass: np.ndarray          # kg per cell
    charge_energy: np.ndarray        # J per cell (internal energy deposited in A)
    chemical_energy: np.ndarray      # J per cell (budget only)
    t_ignition: np.ndarray           # s (inf: never)
    R: float
    cv: float
    gamma: float
    heat_transfer: str               # "correlation" | "constant"
    heat_multiplier: float           # f_h
    h_wall: float                    # W/(m^2 K), the constant mode's h
    T_wall: float                    # K
    p_amb: float                     # Pa
    T_amb: float                     # K
    mixing_rule: str                 # "first-law" | "paper"
    method: str                      # "euler" | "heun"
    cfl: float
    limiter: float
    # flat link topology over N = J*n*3 subcells (+ ambient node N)
    link_a: np.ndarray = field(repr=False)
    link_b: np.ndarray = field(repr=False)
    link_cda: np.ndarray = field(repr=False)      # Cd*A (m^2) of the fixed-area links, 0 for the rest
    n_fixed: int
    cc_slice: slice                               # C_i-C_i+1 links in the link arrays
    vent_slice: slice                             # C_i-ambient links
    cc_left: np.ndarray = field(repr=False)       # flat (J*n) cell index of each C-C link
    cc_right: np.ndarray = field(repr=False)
    cd_axial_C: float
    cd_vent: float
    pr_crit: float                   # critical pressure ratio (paper c3)
    psi_crit: float                  # choked flow function (paper c4 sqrt(R))
    packed: tuple = field(repr=False)   # (par, ipar, cells, link_ab, link_cda) for core.gas

    @property
    def n_subcells(self) -> int:
        """J * n * 3 subcells (the ambient node is index n_subcells)."""
        return self.n_joints * self.n_cells * 3

    @property
    def cp(self) -> float:
        """Constant-pressure specific heat cv + R (J/(kg K))."""
        return self.cv + self.R


#: the gas ledger's entries in order (GasState.ledger; core.gas's VENT_M ...): kg, J, J, J, kg, J, J, count
LEDGER_FIELDS = ("vented_mass", "vented_energy", "heat_loss", "work", "charge_mass", "charge_energy",
                 "chemical_energy", "substeps")


@dataclass(eq=False)
class GasState:
    """Per-run state (SI). m, U: (J, n, 3) kg, J. opening: (J, n) m. ledger: core.gas layout (totals:
    vented mass kg / enthalpy J, heat loss J, p dV work J, charge mass kg / internal energy J /
    chemical energy J, substeps, next ignition time s), read through the named properties."""

    m: np.ndarray
    U: np.ndarray
    opening: np.ndarray
    ignited: np.ndarray                 # (J, n) bool
    t: float = 0.0
    initial_mass: float = 0.0
    initial_energy: float = 0.0
    ledger: np.ndarray = field(default_factory=lambda: np.array([0.0] * 8 + [-math.inf]))
    wall: np.ndarray = None             # (core.heat.WALL_ROWS, J n 3) wall modes and their sum: surface temperatures
    work_arrays: object = field(default=None, repr=False, compare=False)  # kernel scratch, not state

    def copy(self) -> "GasState":
        """Independent copy (arrays copied, scratch dropped)."""
        return GasState(**{k: (v.copy() if isinstance(v, np.ndarray) else v)
                           for k, v in vars(self).items() if k != "work_arrays"})


def _ledger_property(i, name):
    def get(self):
        return float(self.ledger[i]) if name != "substeps" else int(self.ledger[i])

    def put(self, value):
        self.ledger[i] = value
    return property(get, put, doc=f"{name} (ledger entry {i})")


for _i, _name in enumerate(LEDGER_FIELDS):
    setattr(GasState, _name, _ledger_property(_i, _name))


def _ro(a):
    a = np.ascontiguousarray(a, dtype=float)
    a.setflags(write=False)
    return a


def ignition_times(s_center, length, detonators, velocity):
    """Ignition time (s) of every cell: min over live detonators of delay + |s - s_det| / V.

    s_center: (J, n) arc lengths (m); length: (J,) joint lengths (m); detonators: iterable of
    (joint_index, position "base"|"tip", delay s, enabled bool); velocity V (m/s). Paper: t_i = x_i/V.
    """
    s_center = np.asarray(s_center, dtype=float)
    length = np.broadcast_to(np.asarray(length, dtype=float), (s_center.shape[0],))
    t = np.full(s_center.shape, np.inf)
    for j, position, delay, enabled in detonators:
        if not enabled:
            continue
        if position not in ("base", "tip"):
            raise ValueError(f"detonator position must be 'base' or 'tip', got {position!r}")
        s_det = 0.0 if position == "base" else length[j]
        t[j] = np.minimum(t[j], delay + np.abs(s_center[j] - s_det) / velocity)  # paper: t_i = x_i / V
    return t


def build_network(*, n_cells, cell_length, inner_bore, inner_tube_outer_diameter, outer_tube_bore,
                  inner_vent_area_per_length, outer_vent_area_per_length, discharge_coefficient,
                  bellows_width, bellows_area0, stroke, vent_ramp, vent_area_per_length,
                  charge_mass_per_length, charge_energy_per_length, t_ignition, R, cv,
                  h_wall=0.0, T_wall=294.0, p_amb=0.0, T_amb=294.0, n_joints=3,
                  heat_transfer="constant", heat_multiplier=1.0, vent_holes=None, wall_effusivity=math.inf,
                  joint_names=None, chemical_energy_per_length=0.0, mixing_rule="first-law",
                  method="euler", cfl=0.5, limiter=0.5, axial=True, cd_axial=1.0, cd_vent=1.0):
    """Build the immutable network model (all SI).

    Geometry (m): cell_length l (scalar or per joint); inner_bore Di, inner_tube_outer_diameter,
    outer_tube_bore (annulus B between them). Vent holes as smeared areas per unit length
    (m^2/m = pi d^2/4 / pitch), with `discharge_coefficient` Cd. Bellows: width w, free area at
    zero opening A0 (m^2), stroke, vent_ramp, vent_area_per_length (m^2/m). Charge: mass and
    internal energy per unit length deposited in A (kg/m, J/m, from gas.charge); t_ignition (s,
    (J, n)). Gas: R, cv (J/(kg K)). Walls: heat_transfer "constant" (h = h_wall, W/(m^2 K)) or
    "correlation" (core.heat; needs vent_holes = (inner d, inner pitch, outer d, outer pitch), m),
    times heat_multiplier; T_wall (K), the walls' initial temperature; wall_effusivity sqrt(k rho c)
    (W s^0.5/(m^2 K)) of a semi-infinite wall whose surface warms (inf: isothermal). Ambient p_amb (Pa),
    T_amb (K). `axial=False` removes the A-A/B-B/C-C links (tests). Volumes: V_A = pi Di^2/4 l,
    V_B = pi (Do^2 - Dio^2)/4 l, V_C = (A0 + w delta) l (DESIGN 2.3).
    """
    if mixing_rule not in ("first-law", "paper"):
        raise ValueError(f"mixing_rule must be 'first-law' or 'paper', got {mixing_rule!r}")
    if method not in ("euler", "heun"):
        raise ValueError(f"method must be 'euler' or 'heun', got {method!r}")
    J, n = int(n_joints), int(n_cells)
    if J < 1 or n < 1:
        raise ValueError("need at least one joint and one cell")
    ell = np.broadcast_to(np.asarray(cell_length, dtype=float), (J,)).copy()
    if np.any(ell <= 0):
        raise ValueError("cell_length must be positive")
    L = ell[:, None] * np.ones((J, n))  # per-cell length
    s_center = (np.arange(n)[None, :] + 0.5) * ell[:, None]
    a_A = math.pi / 4.0 * inner_bore ** 2
    a_B = math.pi / 4.0 * (outer_tube_bore ** 2 - inner_tube_outer_diameter ** 2)
    if a_A <= 0 or a_B <= 0 or bellows_area0 <= 0:
        raise ValueError("subcell cross-sections must be positive")
    t_ign = np.broadcast_to(np.asarray(t_ignition, dtype=float), (J, n))

    links = _links(J, n, L, discharge_coefficient, inner_vent_area_per_length, outer_vent_area_per_length,
                   cd_axial * a_A, cd_axial * a_B, axial)
    link_a, link_b, link_cda, n_fixed, cc_start, cc_stop, vent_stop, cc_left, cc_right = links
    w = bellows_width
    gamma = 1.0 + float(R) / float(cv)
    hp = _heat_parameters(heat_transfer, vent_holes, heat_multiplier, h_wall, float(cv) + float(R), inner_bore,
                          inner_tube_outer_diameter, outer_tube_bore, w, bellows_area0, wall_effusivity)
    V_A, V_B, V_C0, dVC = a_A * L, a_B * L, bellows_area0 * L, w * L
    vent_full = vent_area_per_length * L
    wall_A = math.pi * inner_bore * L
    wall_B = math.pi * (inner_tube_outer_diameter + outer_tube_bore) * L
    # Bellows interior as a w x (A0/w + delta) rectangle: perimeter 2 (w + A0/w + delta).
    wall_C0, dwall_C = 2.0 * (w + bellows_area0 / w) * L, 2.0 * L
    charge_m, charge_u = charge_mass_per_length * L, charge_energy_per_length * L
    chem = chemical_energy_per_length * L
    return GasNetwork(
        n_joints=J, n_cells=n, joint_names=tuple(joint_names or [f"J{j + 1}" for j in range(J)]),
        cell_length=_ro(ell), s_center=_ro(s_center),
        V_A=_ro(V_A), V_B=_ro(V_B), V_C0=_ro(V_C0), dVC_ddelta=_ro(dVC),
        C_area0=float(bellows_area0), bellows_width=float(w), stroke=float(stroke),
        vent_ramp=float(vent_ramp), vent_area_full=_ro(vent_full),
        wall_A=_ro(wall_A), wall_B=_ro(wall_B), wall_C_per_opening=_ro(dwall_C), wall_C0=_ro(wall_C0),
        charge_mass=_ro(charge_m), charge_energy=_ro(charge_u),
        chemical_energy=_ro(chem), t_ignition=_ro(t_ign),
        R=float(R), cv=float(cv), gamma=gamma, h_wall=float(h_wall),
        heat_transfer=heat_transfer, heat_multiplier=float(heat_multiplier),
        T_wall=float(T_wall), p_amb=float(p_amb), T_amb=float(T_amb), mixing_rule=mixing_rule,
        method=method, cfl=float(cfl), limiter=float(limiter),
        link_a=link_a, link_b=link_b, link_cda=link_cda, n_fixed=n_fixed,
        cc_slice=slice(cc_start, cc_stop), vent_slice=slice(cc_stop, vent_stop),
        cc_left=cc_left, cc_right=cc_right, cd_axial_C=float(cd_axial), cd_vent=float(cd_vent),
        pr_crit=float(critical_pressure_ratio(gamma)), psi_crit=float(choked_flow_function(gamma)),
        packed=_pack(J * n, R, cv, hp, T_wall, p_amb, T_amb, cfl, limiter, bellows_area0, w, stroke,
                     vent_ramp, cd_axial, cd_vent, mixing_rule, method, cc_start, cc_stop, vent_stop, V_A,
                     V_B, V_C0, dVC, vent_full, wall_A, wall_B, wall_C0, dwall_C, charge_m, charge_u,
                     chem, t_ign, link_a, link_b, link_cda))


def _links(J, n, L, cd, inner_vent_area_per_length, outer_vent_area_per_length, cda_axial_A, cda_axial_B,
           axial):
    """Orifice links of the network: (link_a, link_b, link_cda, n_fixed, cc_start, cc_stop, vent_stop,
    cc_left, cc_right). Flat subcell index k = ((j n) + i) 3 + sub; the ambient is node N = 3 J n.
    Order: vent holes A-B and B-C, axial A-A and B-B (fixed Cd A), then C-C and C-ambient (areas
    follow the opening: Cd A set to 0 here)."""
    N = J * n * 3
    idx = np.arange(N).reshape(J, n, 3)
    a_list, b_list, cda_list = [], [], []

    def add(a, b, cda):
        a_list.append(np.ravel(a)); b_list.append(np.ravel(b))
        cda_list.append(np.broadcast_to(np.asarray(cda, dtype=float), np.shape(a)).ravel())

    add(idx[:, :, 0], idx[:, :, 1], cd * inner_vent_area_per_length * L)   # A_i - B_i vent holes
    add(idx[:, :, 1], idx[:, :, 2], cd * outer_vent_area_per_length * L)   # B_i - C_i vent holes
    if axial and n > 1:
        add(idx[:, :-1, 0], idx[:, 1:, 0], cda_axial_A)                     # A_i - A_i+1
        add(idx[:, :-1, 1], idx[:, 1:, 1], cda_axial_B)                     # B_i - B_i+1
    n_fixed = sum(len(x) for x in a_list)
    cell_flat = np.arange(J * n).reshape(J, n)
    if axial and n > 1:
        add(idx[:, :-1, 2], idx[:, 1:, 2], 0.0)                             # C_i - C_i+1 (area varies)
        cc_left, cc_right = cell_flat[:, :-1].ravel(), cell_flat[:, 1:].ravel()
    else:
        cc_left = cc_right = np.zeros(0, dtype=int)
    cc_stop = sum(len(x) for x in a_list)
    add(idx[:, :, 2], np.full((J, n), N), 0.0)                              # C_i - ambient (area varies)
    vent_stop = sum(len(x) for x in a_list)
    link_a = np.concatenate(a_list).astype(np.intp)
    link_b = np.concatenate(b_list).astype(np.intp)
    link_cda = np.concatenate(cda_list)
    for arr in (link_a, link_b, link_cda, cc_left, cc_right):
        arr.setflags(write=False)
    return link_a, link_b, link_cda, n_fixed, n_fixed, cc_stop, vent_stop, cc_left, cc_right


def _heat_parameters(mode, vent_holes, multiplier, h_constant, cp, inner_bore, inner_tube_outer_diameter,
                     outer_tube_bore, bellows_width, bellows_area0, wall_effusivity):
    """core.heat parameters of the walls; the correlations need the vent holes' (d, pitch) pairs (m)."""
    if mode == "correlation" and vent_holes is None:
        raise ValueError("heat_transfer='correlation' needs vent_holes (the jets' hole diameters and pitches)")
    d_in, pitch_in, d_out, pitch_out = vent_holes or (1.0, 1.0, 1.0, 1.0)
    return core_heat.heat_parameters(
        mode=mode, multiplier=multiplier, h_constant=h_constant, cp=cp,
        inner_bore=inner_bore, inner_tube_outer_diameter=inner_tube_outer_diameter, outer_tube_bore=outer_tube_bore,
        inner_vent_diameter=d_in, inner_vent_pitch=pitch_in, outer_vent_diameter=d_out, outer_vent_pitch=pitch_out,
        bellows_width=bellows_width, bellows_area0=bellows_area0, wall_effusivity=wall_effusivity)

def volumes(model: GasNetwork, opening) -> np.ndarray:
    """Subcell volumes (m^3), shape (J, n, 3), for bellows openings delta (m, (J, n))."""
    V = np.empty((model.n_joints, model.n_cells, 3))
    V[..., 0] = model.V_A
    V[..., 1] = model.V_B
    V[..., 2] = model.V_C0 + model.dVC_ddelta * opening  # DESIGN 2.3: V_C = V_C0 + w l delta
    return V


def initial_state(model: GasNetwork, opening=None) -> GasState:
    """All subcells filled with ambient gas (p_amb, T_amb), nothing ignited, at t = 0."""
    J, n = model.n_joints, model.n_cells
    opening = np.zeros((J, n)) if opening is None else np.array(np.broadcast_to(opening, (J, n)), float)
    V = volumes(model, opening)
    m = model.p_amb * V / (model.R * model.T_amb)  # ideal gas p = rho R T
    U = m * model.cv * model.T_amb
    return GasState(m=m, U=U, opening=opening, ignited=np.zeros((J, n), dtype=bool), t=0.0,
                    wall=np.zeros((core_heat.WALL_ROWS, m.size)),
                    initial_mass=float(m.sum()), initial_energy=float(U.sum()))


def pressures(model: GasNetwork, state: GasState) -> np.ndarray:
    """Pressure (Pa) of every subcell, (J, n, 3): p = (gamma - 1) U / V (ideal gas, paper Eq 24)."""
    return (model.gamma - 1.0) * state.U / volumes(model, state.opening)


def temperatures(model: GasNetwork, state: GasState) -> np.ndarray:
    """Temperature (K) of every subcell, (J, n, 3): T = U / (m cv); 0 for an empty subcell."""
    return state.U / (state.m * model.cv + _TINY)


def bellows_pressure(model: GasNetwork, state: GasState) -> np.ndarray:
    """Bellows (subcell C) pressure p_C (Pa) per cell, (J, n)."""
    return (model.gamma - 1.0) * state.U[..., 2] / (model.V_C0 + model.dVC_ddelta * state.opening)


def energy_audit(model: GasNetwork, state: GasState) -> dict:
    """Mass and energy ledger (kg, J) and relative closure errors of the two balances.

    mass:   initial + charge = in gas + vented
    energy: initial + charge = in gas + vented + heat loss + p dV work
    """
    m_gas = float(state.m.sum())
    U_gas = float(state.U.sum())
    m_in = state.initial_mass + state.charge_mass
    E_in = state.initial_energy + state.charge_energy
    m_err = (m_gas + state.vented_mass) - m_in
    E_err = (U_gas + state.vented_energy + state.heat_loss + state.work) - E_in
    return {
        "initial_mass_kg": state.initial_mass, "charge_mass_kg": state.charge_mass,
        "gas_mass_kg": m_gas, "vented_mass_kg": state.vented_mass,
        "initial_energy_J": state.initial_energy, "charge_energy_J": state.charge_energy,
        "chemical_energy_J": state.chemical_energy, "gas_energy_J": U_gas,
        "vented_energy_J": state.vented_energy, "heat_loss_J": state.heat_loss, "work_J": state.work,
        "mass_closure": m_err / m_in if m_in > 0 else 0.0,
        "energy_closure": E_err / E_in if E_in > 0 else 0.0,
    }


# ---------------------------------------------------------------------------------------------
# time stepping: the compiled kernel core.gas.gas_step is the one implementation

def _pack(nc, R, cv, hp, T_wall, p_amb, T_amb, cfl, limiter, area0, w, stroke, vent_ramp, cd_axial, cd_vent,
          mixing_rule, method, cc_start, cc_stop, vent_stop, V_A, V_B, V_C0, dVC, vent_full, wall_A, wall_B,
          wall_C0, dwall_C, charge_m, charge_u, chem, t_ign, link_a, link_b, link_cda):
    """The plain arrays of core.gas (its module docstring gives the layout)."""
    gamma = 1.0 + float(R) / float(cv)
    c_e = cv + R if mixing_rule == "first-law" else cv   # DESIGN 2.3 vs paper Eq 22
    par = np.concatenate([[R, cv, gamma, 0.0, T_wall, p_amb, T_amb, cfl, limiter, critical_pressure_ratio(gamma),
                           choked_flow_function(gamma), area0, w, stroke, vent_ramp, cd_axial, cd_vent, c_e], hp])
    assert par.size == core_gas.HEAT0 + core_heat.N_HP
    ipar = np.array([1 if method == "heun" else 0, cc_start, cc_stop, cc_stop, vent_stop], dtype=np.int64)
    rows = [V_A, V_B, V_C0, dVC, vent_full, wall_A, wall_B, wall_C0, dwall_C, charge_m, charge_u, chem, t_ign]
    cells = np.stack([np.broadcast_to(np.asarray(r, dtype=float), (nc,)) if np.ndim(r) == 0
                      else np.asarray(r, dtype=float).ravel() for r in rows])
    # the kernel takes cell c's B-C vent hole as link nc + c and its bellows vent as link cc_stop + c
    # (raised, not asserted: under python -O the kernel would read the wrong links' volumes)
    cell = np.arange(nc)
    if not (vent_stop - cc_stop == nc and np.array_equal(link_a[nc:2 * nc], 3 * cell + 1)
            and np.array_equal(link_b[nc:2 * nc], 3 * cell + 2)
            and np.array_equal(link_a[cc_stop:vent_stop], 3 * cell + 2) and np.all(link_b[cc_stop:vent_stop] == 3 * nc)):
        raise GasNetworkError("gas network: the B-C vent holes and bellows vents are not in the link order "
                              "core.gas takes (cell c: links nc + c and cc_stop + c)")
    # uint32: half the bytes of int64 the link loops read per step, and unsigned: no negative-index check
    link_ab = np.stack([link_a, link_b]).astype(np.uint32)
    for a in (par, ipar, cells, link_ab):
        a.setflags(write=False)
    return par, ipar, cells, link_ab, np.asarray(link_cda, dtype=float)


def _fail(model, t, what, flat_index, value):
    j, rest = divmod(int(flat_index), model.n_cells * 3)
    i, sub = divmod(rest, 3)
    raise GasNetworkError(
        f"gas network: {what} = {value!r} at t = {t:.9g} s, joint {model.joint_names[j]}, cell {i} "
        f"(s = {model.s_center[j, i]:.4g} m), subcell {SUBCELLS[sub]}")


def raise_gas_status(model: GasNetwork, status: int, info) -> None:
    """Turn a core.gas status into a GasNetworkError naming time, joint, cell, subcell, quantity."""
    if status == core_status.OK:
        return
    what, t, k, value = core_status.describe(status, info)
    if k < 0:
        raise GasNetworkError(f"gas network: {what} = {value!r} at t = {t:.9g} s")
    _fail(model, t, what, k, value)


def work_arrays(model: GasNetwork, state: GasState):
    """The kernel scratch (wk, lw) of a state, made on first use."""
    if state.work_arrays is None:
        state.work_arrays = core_gas.new_work_arrays(model.n_subcells, model.link_a.size)
    return state.work_arrays


def substeps_needed(model: GasNetwork, state: GasState, dt: float) -> int:
    """Substeps k the next step of length dt would take (see module docstring), from a trial step
    on a copy of the state (which also ignites the cells due in that step, as the real step would)."""
    trial = state.copy()
    before = trial.ledger[core_gas.SUBSTEPS]
    zero = np.zeros(model.n_joints * model.n_cells)
    step(model, trial, trial.t, dt, trial.opening, zero)
    return int(trial.ledger[core_gas.SUBSTEPS] - before)


def step(model: GasNetwork, state: GasState, t: float, dt: float, opening, opening_rate) -> GasState:
    """Advance `state` IN PLACE from t to t + dt (s) and return it (core.gas.gas_step).

    opening: rail opening delta (m) per cell at time t, shape (J, n) (scalars broadcast);
    opening_rate: d delta/dt (m/s) over the step. Sub-steps automatically when the orifice
    filling time constant is shorter than dt / cfl (module docstring).
    """
    J, n = model.n_joints, model.n_cells
    delta0 = np.ascontiguousarray(np.broadcast_to(np.asarray(opening, dtype=float), (J, n))).ravel()
    rate = np.ascontiguousarray(np.broadcast_to(np.asarray(opening_rate, dtype=float), (J, n))).ravel()
    wk, lw = work_arrays(model, state)
    info = core_status.new_info()
    par, ipar, cells, link_ab, link_cda = model.packed
    st = core_gas.gas_step(par, ipar, cells, link_ab, link_cda, state.m.reshape(-1), state.U.reshape(-1),
                           state.opening.reshape(-1), state.ignited.reshape(-1), state.ledger, state.wall, wk, lw,
                           float(t), float(dt), delta0, rate, info)
    raise_gas_status(model, st, info)
    state.t = t + dt
    return state
