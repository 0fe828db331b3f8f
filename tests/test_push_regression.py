"""Push-phase regression of every built-in case (issue 13).

* `push_regression.json` was recorded from the code before the compiled core (its "commit"), with the
  bellows rule of that time. Run with `bellows_rule="v1"`, the compiled core reproduces it: c.g.
  velocity and pitch rate of every sector to 1e-6 relative or better, the release time of every
  joint within one step, the peak station pressures to 1e-6 or better, except where a case is
  sensitive to round-off (table below: the late/single-detonator peak pressures, 4e-6; the dud
  joint, whose J2 rivets never fail and whose result moves by 2e-5 in pitch when one c.g. is moved
  by 1e-14 m in the old code itself).
* `push_regression_latched.json` was recorded from the compiled core with the default (latched)
  bellows rule; it guards the default against unnoticed change (benchmarks/record_push_regression.py
  writes both).
* Both record the physics as it was before issue 14 (one constant wall heat-transfer coefficient,
  isothermal walls, no bellows-fold work, the 24x60 mesh with a free nose edge and the least-squares
  calibration of that time). Each fixture lists in its "overrides" the case settings that reproduce it; the cases run
  with them, so the fixtures check that the rest of the push phase is unchanged.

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
def _run(name, rule, overrides):
    cm = build_coupled(load_case(name, overrides), bellows_rule=rule)
    rec = Recorder()
    st, _, info = run_push(cm, rec)
    r = sector_rates(cm, st.q, st.v, st.t)
    ft = st.rivet_failure_time
    release = [float(np.max(ft[j])) if np.all(np.isfinite(ft[j])) else None for j in range(3)]
    return cm, r, release, np.asarray(rec.pressure).max(axis=0), info["steps"]


#: (v, pitch, peak pressure) relative tolerances, about 10x what is achieved (module docstring)
TOL_V1 = {"titan4-flight": (3e-11, 2e-10, 3e-9), "titan4-flight-env": (3e-11, 2e-10, 3e-9),
          "titan4-force-margin": (3e-11, 2e-10, 3e-9),              # achieved 3.2e-12 / 2.4e-11 / 2.6e-10
          "titan4-late-detonator": (1e-6, 1e-6, 4e-5),              # achieved 3.6e-8 / 5.3e-7 / 4.1e-6
          "titan4-single-detonator": (1e-6, 1e-6, 4e-5),            # achieved 3.3e-7 / 1.2e-7 / 3.6e-6
          "titan4-dud-joint": (1e-4, 6e-3, 6e-3)}                   # achieved 9.2e-6 / 5.8e-4 / 5.2e-4
#: the latched default against its own record: round-off (achieved <= 1e-13, dud joint 1.1e-11)
TOL_LATCHED = {name: (1e-12, 1e-12, 1e-12) for name in TOL_V1} | {"titan4-dud-joint": (1e-10, 1e-10, 1e-10)}


def _compare(name, rule, fixture, tolerances):
    vtol, wtol, ptol = tolerances[name]
    doc = json.loads((DATA / fixture).read_text())
    ref = doc["cases"][name]
    cm, r, release, peaks, steps = _run(name, rule, doc.get("overrides", []))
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
    _compare(name, "v1", "push_regression.json", TOL_V1)


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(builtin_cases()))
def test_default_bellows_rule_is_unchanged(name):
    _compare(name, "latched", "push_regression_latched.json", TOL_LATCHED)
