"""The push phase records its samples at the end (simulate.PushSamples): they must be those Recorder.sample
makes state by state from energies(), to the bit, and a non-finite ledger row must stop the record there."""

import numpy as np
import pytest

from plfsep_mb.inputs.case import load_case
from plfsep_mb.physics.structure.build import modal_model_from_case
from plfsep_mb.run.simulate import (ENERGY_TERMS, PushSamples, Recorder, SimulationError, _Work, build_coupled,
                                   energies, initial_push_state, ledger_inputs, push_finished, push_step, run_push,
                                   station_pressures)

# 1000 push steps, 41 samples: the rivets are loading and the first fail (~step 700)
SHORT = ["solver.push_t_max=2 ms"]
FIELDS = ("t", "phase", "pressure", "position", "quaternion", "velocity", "omega", "rates", "vehicle", "energy", "Q",
          "V")


@pytest.fixture(scope="module")
def cm():
    case = load_case("titan4-flight", SHORT)
    return build_coupled(case, modal=modal_model_from_case(case))


def test_push_samples_are_the_per_state_samples_to_the_bit(cm):
    rec = Recorder()
    st, _, info = run_push(cm, rec)
    # the same push stepped by hand, each sample made by Recorder.sample from energies() as it comes
    ref, ref_st = Recorder(), initial_push_state(cm)
    data, work = cm.pin_model.createData(), _Work(cm)
    every = round(cm.output_interval / cm.dt)

    def sample():
        ref.sample(cm, ref_st.t, 0, ref_st.q, ref_st.v, ref_st.Q, ref_st.V, station_pressures(cm, ref_st),
                   energies(cm, data, ref_st))

    sample()
    for n in range(1, info["steps"] + 1):
        push_step(cm, data, ref_st, work)
        if n % every == 0 or n == info["steps"]:
            sample()
    assert not push_finished(cm, ref_st) and len(rec.t) == 41 == len(ref.t)
    for name in FIELDS:
        np.testing.assert_array_equal(np.asarray(getattr(rec, name)), np.asarray(getattr(ref, name)), err_msg=name)
    np.testing.assert_array_equal(st.Q, ref_st.Q)
    assert np.all(np.diff(np.asarray(rec.energy)[:, ENERGY_TERMS.index("rivet_work")]) >= 0.0)


@pytest.mark.filterwarnings("ignore:overflow encountered:RuntimeWarning")
def test_a_non_finite_ledger_row_ends_the_record_there(cm):
    """The rows after the first non-finite ledger are dropped and its time returned; a second flush adds
    nothing; run_push raises it as a SimulationError naming the time."""
    st = initial_push_state(cm)
    data, work = cm.pin_model.createData(), _Work(cm)
    rec = Recorder()
    samples = PushSamples(cm, rec, st, 5)
    rivet_row = len(ledger_inputs(cm, st)) - 3   # the rivets' work
    for _ in range(5):
        samples.add(st)
        for _ in range(3):
            push_step(cm, data, st, work)
    samples.inputs[rivet_row][2] = np.inf
    t_bad = samples.t[2]
    assert samples.flush() == t_bad
    assert rec.t == list(samples.t[:3]) and len(rec.energy) == len(rec.Q) == len(rec.pressure) == 3
    assert samples.flush() is None and len(rec.t) == 3

    def overflowing_inputs(cm, st):   # a square that overflows: every state finite, the ledger not
        x = list(ledger_inputs(cm, st))
        x[2] = np.full_like(st.Q, 1e200) if st.t > 1.2e-4 else x[2]
        return tuple(x)

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr("plfsep_mb.run.simulate.ledger_inputs", overflowing_inputs)
        rec = Recorder()
        with pytest.raises(SimulationError, match=r"t = 0\.000150 s: non-finite energy ledger") as err:
            run_push(cm, rec)
    assert rec.t[-1] == pytest.approx(1.5e-4) and len(rec.t) == 4
    # the push stopped at the flush of its first BATCH samples, not at its end (1000 steps)
    every = round(cm.output_interval / cm.dt)
    assert err.value.push_state.steps == (PushSamples.BATCH - 1) * every
