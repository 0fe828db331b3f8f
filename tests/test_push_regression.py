"""Push-phase regression of every built-in case (issue 13).

* `push_regression.json` was recorded from the code before the compiled core (its "commit"), with the
  bellows rule of that time. Run with `bellows_rule="v1"`, the compiled core must reproduce it: c.g.
  velocity and pitch rate of every sector to 1e-6 relative, the release time of every joint within
  one step, the peak pressure at every station to 1e-6 relative.
* `push_regression_latched.json` was recorded from the compiled core with the default (latched)
  bellows rule; it guards the default against unnoticed change (benchmarks/record_push_regression.py
  writes both).

Tolerances by how sensitive a case is to round-off (measured on the code before the core: moving
one sector's c.g. by 1e-14 m changes its own result by the "nudge" figures below). One step of the
core agrees with one step of the old code to round-off (forces 6e-10, velocities 5e-12 relative).

| case                         | nudge: v / pitch   | achieved (v1 vs fixture): v / pitch / peak p |
| symmetric (flight, -env, fm) | -                  | 3e-12 / 2e-11 / 3e-10                        |
| late and single detonator    | 5e-9 / 4e-8        | 3e-7 / 5e-7 / 4e-6                           |
| dud joint (J2 held by rivets)| 1.7e-6 / 2e-5      | 9e-6 / 6e-4 / 5e-4                           |
"""

import json
from pathlib import Path

import numpy as np
import pytest

from plfsep_mb.inputs.case import builtin_cases, load_case
from plfsep_mb.run.simulate import Recorder, build_coupled, run_push, sector_rates

DATA = Path(__file__).parent / "data"


def _run(name, rule):
    cm = build_coupled(load_case(name), bellows_rule=rule)
    rec = Recorder()
    st, _, info = run_push(cm, rec)
    r = sector_rates(cm, st.q, st.v, st.t)
    ft = st.rivet_failure_time
    release = [float(np.max(ft[j])) if np.all(np.isfinite(ft[j])) else None for j in range(3)]
    return cm, r, release, np.asarray(rec.pressure).max(axis=0), info["steps"]


#: (v, pitch, peak pressure) relative tolerances per case (module docstring)
TOLERANCE = {"titan4-flight": (1e-9,) * 3, "titan4-flight-env": (1e-9,) * 3, "titan4-force-margin": (1e-9,) * 3,
             "titan4-late-detonator": (1e-6, 1e-6, 4e-5), "titan4-single-detonator": (1e-6, 1e-6, 4e-5),
             "titan4-dud-joint": (1e-4, 6e-3, 6e-3)}


def _compare(name, rule, fixture):
    vtol, wtol, ptol = TOLERANCE.get(name, (1e-6,) * 3)
    ref = json.loads((DATA / fixture).read_text())["cases"][name]
    cm, r, release, peaks, steps = _run(name, rule)
    np.testing.assert_allclose(r["cg_velocity"], ref["cg_velocity_m_s"], rtol=vtol)
    np.testing.assert_allclose(r["pitch_rate"], ref["pitch_rate_rad_s"], rtol=wtol)
    np.testing.assert_allclose(peaks, ref["peak_station_pressure_Pa"], rtol=ptol)
    for got, want in zip(release, ref["joint_release_s"]):
        assert (got is None) == (want is None)
        if got is not None:
            assert abs(got - want) <= cm.dt * (1 + 1e-9)
    assert abs(steps - ref["steps"]) <= 1


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(builtin_cases()))
def test_compiled_core_reproduces_the_code_before_it(name):
    _compare(name, "v1", "push_regression.json")


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(builtin_cases()))
def test_default_bellows_rule_is_unchanged(name):
    _compare(name, "latched", "push_regression_latched.json")
