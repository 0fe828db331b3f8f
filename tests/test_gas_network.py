"""Joint gas network (DESIGN 2.3, paper Eqs 16-24) against analytic solutions."""
import math

import numpy as np
import pytest

from plfsep_mb.physics.gas import network as nw
from plfsep_mb.physics.gas.charge import charge_gas
from plfsep_mb.physics.gas.orifice import choked_flow_function

R, CV = 235.0, 1308.0
G = 1.0 + R / CV
HOLE = math.pi / 4 * 3e-3 ** 2 / 0.05  # 3 mm holes at 50 mm pitch, smeared (m^2/m)


def net(**kw):
    """Default-like joint geometry (titan4-flight values), overridable; no charge unless asked."""
    args = dict(n_cells=8, cell_length=0.0884, inner_bore=7.7e-3, inner_tube_outer_diameter=9.5e-3,
                outer_tube_bore=14e-3, inner_vent_area_per_length=HOLE, outer_vent_area_per_length=HOLE,
                discharge_coefficient=0.8, bellows_width=0.03, bellows_area0=2e-4, stroke=0.03,
                vent_ramp=0.005, vent_area_per_length=0.02, charge_mass_per_length=0.0,
                charge_energy_per_length=0.0, t_ignition=np.inf, R=R, cv=CV, h_wall=0.0, T_wall=294.0,
                p_amb=0.0, T_amb=294.0, n_joints=1)
    args.update(kw)
    return nw.build_network(**args)


def set_gas(model, state, p, T):
    """Fill every subcell with gas at pressure p (Pa) and temperature T (K) (arrays (J, n, 3))."""
    V = nw.volumes(model, state.opening)
    state.m[...] = p * V / (R * T)
    state.U[...] = state.m * CV * T
    state.initial_mass = float(state.m.sum())
    state.initial_energy = float(state.U.sum())


def run(model, state, t_end, dt, opening=None, rate=None, record=None):
    J, n = model.n_joints, model.n_cells
    opening = np.zeros((J, n)) if opening is None else opening
    rate = np.zeros((J, n)) if rate is None else rate
    steps = int(round(t_end / dt))
    out = []
    t = 0.0
    for k in range(steps):
        op = opening(t) if callable(opening) else opening
        rt = rate(t) if callable(rate) else rate
        nw.step(model, state, t, dt, op, rt)
        t = (k + 1) * dt
        if record is not None:
            out.append(record(state))
    return np.array(out)


def test_closed_network_conserves_and_relaxes_to_adiabatic_mixing():
    # Closed rigid adiabatic vessels exchanging gas: total mass and internal energy are invariant (first
    # law for a closed system, Cengel & Boles, Thermodynamics, ch. 4), and the equilibrium is the adiabatic
    # mixing state of an ideal gas with constant cv: p = (gamma-1) sum U / sum V, T = sum U / (cv sum m).
    model = net(n_cells=6, n_joints=2, stroke=1e9)  # bellows never vent: closed network
    st = nw.initial_state(model)
    rng = np.random.default_rng(1)
    p0 = rng.uniform(1e5, 5e6, size=(2, 6, 3))
    T0 = rng.uniform(300.0, 1500.0, size=(2, 6, 3))
    set_gas(model, st, p0, T0)
    m0, U0 = st.m.sum(), st.U.sum()
    V = nw.volumes(model, st.opening)
    # the joints are separate vessels: one mixing state per joint
    p_mix = (G - 1.0) * st.U.sum(axis=(1, 2)) / V.sum(axis=(1, 2))
    T_mix = st.U.sum(axis=(1, 2)) / (CV * st.m.sum(axis=(1, 2)))
    run(model, st, 0.010, 2e-6)
    assert abs(st.m.sum() - m0) / m0 < 1e-9
    assert abs(st.U.sum() - U0) / U0 < 1e-9
    audit = nw.energy_audit(model, st)
    assert abs(audit["mass_closure"]) < 1e-9 and abs(audit["energy_closure"]) < 1e-9
    p = nw.pressures(model, st)
    assert p0.max() / p0.min() > 5  # started far from equilibrium
    np.testing.assert_allclose(p, p_mix[:, None, None] * np.ones((1, 6, 3)), rtol=1e-3)
    # Temperatures are not uniform (entropy of each parcel differs) but the mean is the mixing value.
    Tm = (st.m * nw.temperatures(model, st)).sum(axis=(1, 2)) / st.m.sum(axis=(1, 2))
    np.testing.assert_allclose(Tm, T_mix, rtol=1e-9)


def test_closed_network_with_ignition_conserves_ledger():
    # Same invariants with the charge deposited by ignition and the paper's mixing rule: the ledger
    # (initial + charge = gas) must close to round-off for both rules (conservative flux form).
    g = charge_gas(strands=3, core_load=2.126e-3, packing_density=1600.0, explosion_temperature=3788.0, gamma=1.25,
                   gas_constant=289.0, sheath_inner_diameter=1.6e-3, sheath_outer_diameter=3.2e-3,
                   sheath_density=1390.0, sheath_gasified_fraction=0.2, sheath_gas_cv=1500.0,
                   sheath_gas_constant=166.0, sheath_heat_of_gasification=1.5e6, ambient_temperature=294.0,
                   inner_tube_bore=7.7e-3)
    s = (np.arange(40) + 0.5) * 0.0884
    t_ign = nw.ignition_times(s[None, :].repeat(3, 0), 40 * 0.0884, [(0, "base", 0.0, True), (1, "tip", 0.0, True),
                                                                   (2, "base", 1e-4, True)], 7000.0)
    for rule in ("first-law", "paper"):
        model = net(n_cells=40, n_joints=3, stroke=1e9, p_amb=1100.0, charge_mass_per_length=g.mass_per_length,
                    charge_energy_per_length=g.energy_per_length, t_ignition=t_ign, R=g.R, cv=g.cv,
                    mixing_rule=rule)
        st = nw.initial_state(model)
        run(model, st, 0.002, 2e-6)
        a = nw.energy_audit(model, st)
        assert st.ignited.all()
        assert a["charge_mass_kg"] == pytest.approx(g.mass_per_length * 40 * 0.0884 * 3, rel=1e-12)
        assert abs(a["mass_closure"]) < 1e-12 and abs(a["energy_closure"]) < 1e-12


def blowdown_model(opening_fraction=1.0, mixing_rule="first-law", method="euler"):
    """One bellows cell venting through its vent (area ramped) into vacuum; holes closed, A and B empty."""
    model = net(n_cells=1, inner_vent_area_per_length=0.0, outer_vent_area_per_length=0.0, axial=False,
                mixing_rule=mixing_rule, method=method)
    delta = model.stroke + opening_fraction * model.vent_ramp
    st = nw.initial_state(model, opening=delta)
    p0, T0 = 5e6, 1200.0
    set_gas(model, st, np.array([[[0.0, 0.0, p0]]]), T0)
    V = float(nw.volumes(model, st.opening)[0, 0, 2])
    A = opening_fraction * 0.02 * 0.0884
    tau = V / (A * float(choked_flow_function(G)) * math.sqrt(R * T0))
    return model, st, delta, p0, T0, tau


@pytest.mark.parametrize("fraction,method", [(1.0, "euler"), (0.5, "euler"), (1.0, "heun")])
def test_choked_blowdown_into_vacuum(fraction, method):
    # Isentropic blowdown of a tank through a choked orifice into vacuum (Shapiro vol. 1, Sec 4.6;
    # also Saad, Compressible Fluid Flow, "discharge of a tank"): with tau = V / (Cd A psi* sqrt(R T0)),
    #   p/p0 = (1 + (gamma-1)/2 t/tau)^(-2 gamma/(gamma-1)),  T/T0 = (p/p0)^((gamma-1)/gamma).
    # fraction 0.5: the vent is half-way up its ramp, so the area and 1/tau halve.
    model, st, delta, p0, T0, tau = blowdown_model(fraction, method=method)
    dt = tau / 2000
    rec = run(model, st, 3 * tau, dt, opening=np.full((1, 1), delta),
              record=lambda s: (nw.bellows_pressure(model, s)[0, 0], nw.temperatures(model, s)[0, 0, 2]))
    t = dt * np.arange(1, len(rec) + 1)
    x = 1 + 0.5 * (G - 1) * t / tau
    p_an = p0 * x ** (-2 * G / (G - 1))
    T_an = T0 * x ** -2
    assert rec[-1, 0] / p0 < 0.1  # it really blew down
    assert np.max(np.abs(rec[:, 0] / p_an - 1)) < 0.005
    assert np.max(np.abs(rec[:, 1] / T_an - 1)) < 0.005
    a = nw.energy_audit(model, st)
    assert a["vented_mass_kg"] > 0.9 * a["initial_mass_kg"] * (1 - (rec[-1, 0] / p0) ** (1 / G)) and \
        abs(a["mass_closure"]) < 1e-12 and abs(a["energy_closure"]) < 1e-12


def test_paper_rule_blowdown_is_isothermal():
    # The paper's mixing rule (Eq 22) keeps an emptying tank at its temperature (no expansion cooling):
    # dm/dt = -Cd A psi* p / sqrt(R T0) with T = T0 gives p = p0 exp(-t/tau) (isothermal tank discharge).
    model, st, delta, p0, T0, tau = blowdown_model(1.0, mixing_rule="paper")
    dt = tau / 2000
    rec = run(model, st, 3 * tau, dt, opening=np.full((1, 1), delta),
              record=lambda s: nw.bellows_pressure(model, s)[0, 0])
    t = dt * np.arange(1, len(rec) + 1)
    assert np.max(np.abs(rec / (p0 * np.exp(-t / tau)) - 1)) < 0.005
    assert nw.temperatures(model, st)[0, 0, 2] == pytest.approx(T0, rel=1e-9)


def test_adiabatic_piston():
    # Reversible adiabatic compression/expansion of an ideal gas: p V^gamma = const (Cengel & Boles,
    # Thermodynamics, ch. 7, isentropic ideal-gas relations), work done by the gas (p0 V0 - p V)/(gamma - 1).
    model = net(n_cells=3, inner_vent_area_per_length=0.0, outer_vent_area_per_length=0.0, axial=False,
                stroke=1.0)
    st = nw.initial_state(model)
    set_gas(model, st, np.full((1, 3, 3), 3e6), 900.0)
    amp = np.array([[0.02, 0.01, -0.004]])  # expand, expand less, compress (V_C0 + w l delta > 0)
    w = 2 * math.pi / 0.004
    delta = lambda t: amp * math.sin(w * t) ** 2
    rate = lambda t: amp * w * math.sin(2 * w * t)
    p0 = nw.bellows_pressure(model, st).copy()
    V0 = nw.volumes(model, st.opening)[..., 2].copy()
    inv0 = p0 * V0 ** G
    ratio = run(model, st, 0.0035, 2e-6, opening=delta, rate=rate,
                record=lambda s: nw.bellows_pressure(model, s) * nw.volumes(model, s.opening)[..., 2] ** G / inv0)
    V = nw.volumes(model, st.opening)[..., 2]
    assert np.abs(V / V0 - 1).max() > 0.5  # the volume really changed
    assert np.max(np.abs(ratio - 1)) < 1e-3
    p = nw.bellows_pressure(model, st)
    assert st.work == pytest.approx(float(((p0 * V0 - p * V) / (G - 1)).sum()), rel=1e-6)
    assert abs(nw.energy_audit(model, st)["energy_closure"]) < 1e-12


def test_opening_jump_is_isentropic():
    # A caller's opening that jumps between calls: applied as an instantaneous adiabatic change.
    model = net(n_cells=1, inner_vent_area_per_length=0.0, outer_vent_area_per_length=0.0, axial=False, stroke=1.0)
    st = nw.initial_state(model)
    set_gas(model, st, np.full((1, 1, 3), 2e6), 800.0)
    V0 = nw.volumes(model, st.opening)[0, 0, 2]
    nw.step(model, st, 0.0, 2e-6, np.full((1, 1), 0.01), 0.0)
    V1 = nw.volumes(model, st.opening)[0, 0, 2]
    assert nw.bellows_pressure(model, st)[0, 0] == pytest.approx(2e6 * (V0 / V1) ** G, rel=1e-12)


def test_wall_heat_loss_newton_cooling():
    # Lumped-capacitance cooling at constant volume (Incropera, Fundamentals of Heat and Mass Transfer,
    # Eq 5.6): T - Tw = (T0 - Tw) exp(-h A t / (m cv)); the ledger books the heat.
    h = 2000.0
    model = net(n_cells=1, inner_vent_area_per_length=0.0, outer_vent_area_per_length=0.0, axial=False,
                h_wall=h, T_wall=294.0, stroke=1.0)
    st = nw.initial_state(model)
    set_gas(model, st, np.full((1, 1, 3), 5e6), 1200.0)
    m = st.m[0, 0].copy()
    A = np.array([math.pi * 7.7e-3, math.pi * (9.5e-3 + 14e-3), 2 * (0.03 + 2e-4 / 0.03)]) * 0.0884
    t_end = 0.004
    run(model, st, t_end, 2e-6)
    T_an = 294.0 + (1200.0 - 294.0) * np.exp(-h * A * t_end / (m * CV))
    assert (1200 - T_an).min() > 50  # it really cooled
    np.testing.assert_allclose(nw.temperatures(model, st)[0, 0], T_an, rtol=1e-9)
    assert abs(nw.energy_audit(model, st)["energy_closure"]) < 1e-12


def test_ignition_front_arrival():
    # Paper: a cell at x from the nearest live detonator ignites at t = x/V (plus the detonator's delay).
    # Stations are placed at cell centres; the inner-tube pressure must rise in the step containing x/V.
    n, ell, V, dt = 300, 0.0589, 7000.0, 2e-6
    L = n * ell
    dets = [(0, "base", 0.0, True), (0, "tip", 0.0, True),      # J1: both ends
            (1, "base", 0.0, True), (1, "tip", 0.0, False),     # J2: tip detonator fails
            (2, "base", 0.0, False), (2, "tip", 3e-4, True)]    # J3: only the tip, 0.3 ms late
    s = (np.arange(n) + 0.5) * ell
    t_ign = nw.ignition_times(np.tile(s, (3, 1)), L, dets, V)
    model = net(n_cells=n, cell_length=ell, n_joints=3, p_amb=1100.0, charge_mass_per_length=0.0114,
                charge_energy_per_length=1.76e4, t_ignition=t_ign)
    st = nw.initial_state(model)
    cells = np.array([0, 9, 75, 150, 222, 299])
    rise = np.full((3, cells.size), np.inf)
    t = 0.0
    while np.isinf(rise).any() and t < 5e-3:
        nw.step(model, st, t, dt, 0.0, 0.0)
        t += dt
        pA = nw.pressures(model, st)[:, cells, 0]
        # the charge brings A to ~680 bar; gas arriving earlier from ignited neighbours stays far below
        rise = np.where(np.isinf(rise) & (pA > 200e5), t, rise)
    x = s[cells]
    expect = np.array([np.minimum(x, L - x) / V, x / V, 3e-4 + (L - x) / V])
    assert np.all(np.isfinite(rise))
    # recorded at the end of the step that contains t_ign: expect < rise <= expect + dt
    assert np.all(rise > expect - 1e-12) and np.all(rise <= expect + dt + 1e-12), (rise - expect) / dt


def test_ignition_front_at_case_stations():
    # Same law on the titan4-flight network (200 cells, AEDC stations, detonators at base and tip): the
    # station's cell ignites in the step containing x/V, and the cell centre is within l/2 of the station.
    from plfsep_mb.inputs.case import load_case
    from plfsep_mb.physics.gas.params import setup_from_case

    case = load_case("titan4-flight")
    S = setup_from_case(case)
    m, dt, V = S.model, 2e-6, case.joint.charge.detonation_velocity
    st = nw.initial_state(m)
    rise = np.full(len(S.station_labels), np.inf)
    t = 0.0
    while np.isinf(rise).any() and t < 3e-3:
        nw.step(m, st, t, dt, 0.0, 0.0)
        t += dt
        pA = nw.pressures(m, st)[S.station_joint, S.station_cell, 0]
        rise = np.where(np.isinf(rise) & (pA > 200e5), t, rise)
    x = np.minimum(S.station_s, S.joint_length - S.station_s)
    slack = 0.5 * float(m.cell_length[0]) / V
    assert np.all(rise > x / V - slack - 1e-12) and np.all(rise <= x / V + slack + dt + 1e-12)


def test_ignition_schedule_no_live_detonator():
    t = nw.ignition_times(np.ones((3, 4)), 10.0, [(0, "base", 0.0, False), (1, "tip", 1e-3, True)], 7000.0)
    assert np.isinf(t[0]).all() and np.isinf(t[2]).all()
    np.testing.assert_allclose(t[1], 1e-3 + 9.0 / 7000.0)


def test_fail_loudly_names_location():
    model = net(n_cells=4, n_joints=3)
    st = nw.initial_state(model)
    set_gas(model, st, np.full((3, 4, 3), 1e5), 300.0)
    st.U[1, 2, 1] = np.nan
    with pytest.raises(nw.GasNetworkError, match=r"non-finite internal energy.*joint J2, cell 2.*subcell B"):
        nw.step(model, st, 0.0, 2e-6, 0.0, 0.0)
    st = nw.initial_state(model)
    set_gas(model, st, np.full((3, 4, 3), 1e5), 300.0)
    st.m[2, 3, 2] = -1e-9
    with pytest.raises(nw.GasNetworkError, match=r"negative mass.*t = 0 s, joint J3, cell 3.*subcell C"):
        nw.step(model, st, 0.0, 2e-6, 0.0, 0.0)


def test_substeps_when_orifices_are_fast():
    # Fine cells (short l): the axial filling time l/c drops below dt/cfl and the step must split.
    model = net(n_cells=50, cell_length=0.002)
    st = nw.initial_state(model)
    set_gas(model, st, np.full((1, 50, 3), 1e6), 1200.0)
    k = nw.substeps_needed(model, st, 2e-6)
    assert k > 1
    assert nw.substeps_needed(model, st, 2e-6 / k) == 1


@pytest.mark.parametrize("rail_rate", [2.0, 0.0], ids=["moving", "blocked"])
@pytest.mark.parametrize("method", ["euler", "heun"])
def test_reused_work_arrays_give_the_result_of_fresh_ones(method, rail_rate):
    # core.gas caches in the state's work arrays what the opening does not move (A/B volumes and walls,
    # fixed links' Cd A and their share of the Cd A sums) and the limiter coefficients per substep h, and
    # the areas at the opening the last step ended at (the next step's count takes them as they are).
    # Steps of changing length (so changing substeps h) on moving or blocked rails (blocked: a step of
    # the last one's h takes its limiter coefficients too), with the arrays reused, must give bit for bit
    # what fresh arrays give (state.copy() drops them).
    from plfsep_mb.core import gas as G
    from plfsep_mb.inputs.case import load_case
    from plfsep_mb.physics.gas.params import setup_from_case

    model = setup_from_case(load_case("titan4-flight"), method=method).model
    st = nw.initial_state(model)
    rate = np.full((model.n_joints, model.n_cells), rail_rate)
    t = 0.0
    for _ in range(150):   # 0.3 ms: part of every joint ignited
        nw.step(model, st, t, 2e-6, st.opening, rate)
        t += 2e-6
    ks, cached = [], []
    for dt in (2e-6, 6e-5, 2e-6, 2e-4, 3e-6, 2e-6):
        fresh = st.copy()
        before = st.substeps
        h_last = G._refreshed_at(model.packed[0], st.work_arrays[0], st.opening.reshape(-1))
        cached.append(h_last > 0.0 if rail_rate else h_last == dt)   # gas_step takes the last areas
        nw.step(model, st, t, dt, st.opening, rate)
        nw.step(model, fresh, t, dt, fresh.opening, rate)
        ks.append(st.substeps - before)
        # the step left its end opening's areas known to the next (made with its substep h)
        assert st.work_arrays[0][G.WKEY, G.KEY_AT_D0] == dt / ks[-1]
        for name in ("m", "U", "opening", "ledger", "wall"):
            assert np.array_equal(getattr(st, name), getattr(fresh, name)), (dt, name)
        t += dt
    assert len(set(ks)) > 1   # the substep length h did change (achieved: k = 1, 2 and 5)
    assert any(cached)   # the reused arrays' cache was taken (the fresh ones make the areas anew)


def default_case_peaks(dt, t_end=0.009, method="euler"):
    from plfsep_mb.inputs.case import load_case
    from plfsep_mb.physics.gas.params import setup_from_case

    S = setup_from_case(load_case("titan4-flight"), method=method)
    st = nw.initial_state(S.model)
    peak = np.zeros(len(S.station_labels))
    t = 0.0
    for k in range(int(round(t_end / dt))):
        nw.step(S.model, st, t, dt, 0.0, 0.0)
        t = (k + 1) * dt
        peak = np.maximum(peak, nw.bellows_pressure(S.model, st)[S.station_joint, S.station_cell])
    return peak, nw.energy_audit(S.model, st)


def test_time_step_convergence_default_case():
    # First-order scheme (Euler + splitting): halving dt must barely move the peak bellows pressures
    # (Richardson: the error of the 2 us run is about the difference).
    p2, a2 = default_case_peaks(2e-6)
    p1, a1 = default_case_peaks(1e-6)
    assert p2.min() > 30e5  # tens of bar (titan4_public_data.md: peak bellows pressure of order tens of bar)
    assert np.max(np.abs(p2 / p1 - 1)) < 5e-3
    assert abs(a2["energy_closure"]) < 1e-9 and abs(a2["mass_closure"]) < 1e-9


# --- the `plfsep gas` job ---------------------------------------------------------------------

def test_run_gas_blocked_writes_outputs(tmp_path):
    # Blocked-joint bench test, short: 12 station columns, closures at round-off (ledger identities).
    import csv
    import json

    from plfsep_mb.inputs.case import load_case
    from plfsep_mb.physics.gas.run import run_gas

    res = run_gas(load_case("titan4-flight"), tmp_path, t_end=0.002)
    with (tmp_path / "pressures.csv").open() as f:
        rows = list(csv.reader(f))
    assert rows[0] == ["t_s"] + [f"J{j}@{s}" for j in (1, 2, 3) for s in (0, 52, 437, 653)]
    assert float(rows[-1][0]) == pytest.approx(0.002)
    saved = json.loads((tmp_path / "gas.json").read_text())
    assert set(saved["peak_pressure_bar"]) == set(rows[0][1:])
    assert abs(saved["mass_closure"]) < 1e-9 and abs(saved["energy_closure"]) < 1e-9
    assert (tmp_path / "station_pressures.png").stat().st_size > 1000
    # The 437-in station is farthest from both detonators: it is the last to see pressure.
    assert res["peak_pressure_bar"]["J1@437"] < res["peak_pressure_bar"]["J1@0"]


def test_run_gas_opening_csv_vents_and_closes(tmp_path):
    # A prescribed opening past the stroke vents the bellows; work and vented enthalpy are booked and the
    # energy ledger still closes (initial + charge = gas + vented + heat + work).
    from plfsep_mb.inputs.case import load_case
    from plfsep_mb.physics.gas.run import run_gas

    csv_path = tmp_path / "open.csv"
    csv_path.write_text("# opening history\nt_s,0.0,17.7,J3:0.0,J3:17.7\n0.0,0,0,0,0\n"
                        "0.001,0.0,0.0,0,0\n0.003,0.05,0.05,0,0\n")
    res = run_gas(load_case("titan4-flight"), tmp_path / "out", opening=csv_path, t_end=0.004)
    e = res["energy_J"]
    assert e["work"] > 0 and e["vented"] > 0 and res["mass_kg"]["vented"] > 0
    assert abs(res["mass_closure"]) < 1e-9 and abs(res["energy_closure"]) < 1e-9
    # J3 was given its own (closed) history: it must not vent, so its bellows stay higher.
    assert res["peak_pressure_bar"]["J3@437"] > res["peak_pressure_bar"]["J1@437"]


@pytest.mark.parametrize("text,msg", [("s,0\n0,0\n", "header must start"), ("t_s,J9:0\n0,0\n", "unknown joint"),
                                      ("t_s,0\n0.1,0\n0.0,0\n", "strictly increasing"),
                                      ("t_s,0\n0,abc\n", "non-numeric")])
def test_opening_csv_errors(tmp_path, text, msg):
    from plfsep_mb.physics.gas.run import GasInputError, read_opening_csv

    p = tmp_path / "bad.csv"
    p.write_text(text)
    with pytest.raises(GasInputError, match=msg):
        read_opening_csv(p, np.zeros((3, 4)))


def test_opening_history_interpolates():
    from plfsep_mb.physics.gas.run import OpeningHistory

    h = OpeningHistory([0.0, 1.0], np.array([np.zeros((3, 2)), np.ones((3, 2))]))
    d, r = h.at(0.25)
    np.testing.assert_allclose(d, 0.25)
    np.testing.assert_allclose(r, 1.0)
    d, r = h.at(2.0)
    np.testing.assert_allclose(d, 1.0)
    np.testing.assert_allclose(r, 0.0)


def test_cli_gas_bad_opening_exits_2(tmp_path):
    # DESIGN 4: bad input -> exit code 2 and one message, no traceback.
    import subprocess
    import sys

    r = subprocess.run([sys.executable, "-c", "from plfsep_mb.cli import main; main()", "gas", "titan4-flight",
                        "--out", str(tmp_path), "--opening", str(tmp_path / "missing.csv")],
                       capture_output=True, text=True)
    assert r.returncode == 2
    assert "missing.csv" in r.stderr and "Traceback" not in r.stderr
