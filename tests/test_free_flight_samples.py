"""The free flight records its states at once (simulate.FreeFlightSamples): the samples must be those
Recorder.sample makes state by state, to the bit, and the ledger rows the free-flight energy balance."""

import math

import numpy as np
import pinocchio as pin
import pytest

from plfsep_mb.inputs.case import load_case
from plfsep_mb.physics.structure.build import modal_model_from_case
from plfsep_mb.run.simulate import (ENERGY_TERMS, FreeFlightSamples, Recorder, build_coupled, run_free_flight,
                                   run_push, sector_poses)

# a short push and 8 free-flight steps (1 ms each)
SHORT = ["solver.push_t_max=2 ms", "solver.t_end=10 ms"]


@pytest.fixture(scope="module")
def flown():
    """A short run's free flight: its states, its Recorder, and the push-end ledger and positions the
    free flight started from (after locking the sectors of the joints that did not release)."""
    case = load_case("titan4-flight", SHORT)
    cm = build_coupled(case, modal=modal_model_from_case(case))
    st, _, _ = run_push(cm)
    start, states, rec = {}, [], Recorder()
    real = FreeFlightSamples.__init__

    def init(self, cm, rec, e_push, p_push, pressures, *state):
        start.update(e_push=dict(e_push), p_push=p_push.copy(), pressures=pressures)
        real(self, cm, rec, e_push, p_push, pressures, *state)

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(FreeFlightSamples, "__init__", init)
        ff = run_free_flight(cm, st, rec, on_sample=lambda *s: states.append([np.array(x, dtype=float) for x in s]))
    assert ff["groups"] and ff["lock_loss_J"] > 0  # 2 ms: J2 and J3 still hold, the locked path is exercised
    return cm, start["e_push"], start["p_push"], start["pressures"], states, rec


def ledger(cm, e_push, p_push, q, v, Q, V) -> dict:
    """The free-flight ledger of one state, written out term by term (DESIGN 2.8): gas terms frozen at
    the push end, gravity work m g · Δp, rigid kinetic energy (pinocchio), modal strain ½ Σ (Ω Q)² and
    kinetic ½ Σ V², damping = the modal energy lost since the push end, closure = charge - sinks."""
    e = dict(e_push)
    p, _ = sector_poses(q)
    e["gravity_work"] = e_push["gravity_work"] + float(np.sum(cm.masses[:, None] * cm.gravity * (p - p_push)))
    e["kinetic"] = float(pin.computeKineticEnergy(cm.pin_model, cm.pin_model.createData(), q, v))
    e["strain"] = 0.5 * float(np.sum((cm.rec_push.omega * Q) ** 2))
    e["modal_kinetic"] = 0.5 * float(np.sum(V ** 2))
    e["damping"] = e_push["damping"] + (e_push["strain"] + e_push["modal_kinetic"]) - (e["strain"] + e["modal_kinetic"])
    e["closure_error"] = (e_push["closure_error"] - (e["kinetic"] - e_push["kinetic"])
                          + (e["gravity_work"] - e_push["gravity_work"]))
    return e


def test_batched_samples_are_the_per_state_samples_to_the_bit(flown):
    cm, e_push, p_push, p_final, states, rec = flown
    assert len(states) == 8 and rec.phase == [1] * 8
    ref = Recorder()
    for t, q, v, Q, V in states:
        ref.sample(cm, float(t), 1, q, v, Q, V, p_final, ledger(cm, e_push, p_push, q, v, Q, V))
    for name in ("t", "phase", "pressure", "position", "quaternion", "velocity", "omega", "rates", "vehicle"):
        np.testing.assert_array_equal(np.asarray(getattr(rec, name)), np.asarray(getattr(ref, name)), err_msg=name)
    assert rec.Q == rec.V == []  # the free flight's modal states go to the ledger only
    # the ledger: the same sums in blocks of rows (achieved: equal to the bit)
    np.testing.assert_array_equal(np.asarray(rec.energy), np.asarray(ref.energy))
    # and it balances: in free flight only gravity works on the sectors, so kinetic - gravity work keeps
    # its push-end value to the integrator's accuracy (achieved 1.8e-11 of the kinetic energy)
    e = np.asarray(rec.energy)
    k, g = ENERGY_TERMS.index("kinetic"), ENERGY_TERMS.index("gravity_work")
    drift = (e[:, k] - e[:, g]) - (e_push["kinetic"] - e_push["gravity_work"])
    assert np.max(np.abs(drift)) <= 1.5e-10 * e_push["kinetic"]


def test_samples_in_blocks_are_the_samples_at_once(flown):
    """Blocks of 3 states, the last one short (8 = 3 + 3 + 2), give the samples of one block of 8."""
    cm, e_push, p_push, p_final, states, rec = flown

    class Threes(FreeFlightSamples):
        BLOCK = 3

    out = Recorder()
    samples = Threes(cm, out, e_push, p_push, p_final, *states[0][1:])
    for s in states:
        samples.add(*s)
    assert len(out.t) == 6 and samples.n == 2
    samples.flush()
    samples.flush()  # nothing left: nothing appended
    assert out.t == rec.t and out.phase == rec.phase
    for name in ("position", "quaternion", "rates", "energy"):
        np.testing.assert_array_equal(np.asarray(getattr(out, name)), np.asarray(getattr(rec, name)), err_msg=name)
    assert math.isfinite(out.energy[-1][ENERGY_TERMS.index("closure_error")])


def test_free_flight_state_check_sees_every_non_finite_value_and_no_overflow():
    """check_free_flight_state's quick sum test: a sum that overflows on finite values is looked at
    element by element (no error); an infinity or a NaN is located."""
    from plfsep_mb.run.runner import check_free_flight_state
    from plfsep_mb.run.simulate import SimulationError

    q, v, Q, V = np.zeros(21), np.zeros(18), np.zeros(12), np.zeros(12)
    q[0], v[0] = 1e308, 1e308  # finite; their sum is inf
    check_free_flight_state(0.5, q, v, Q, V)
    v[6 * 2 + 4] = -np.inf
    said = r"t = 0.500000 s: non-finite twist component 4 = -inf at sector S3 \(free flight\)"
    with pytest.raises(SimulationError, match=said):
        check_free_flight_state(0.5, q, v, Q, V)
    v[6 * 2 + 4] = 0.0
    V[4] = np.nan  # 4 modes per sector: sector S2, mode 0
    with pytest.raises(SimulationError, match="non-finite modal velocity component 0 = nan at sector S2"):
        check_free_flight_state(0.5, q, v, Q, V)
