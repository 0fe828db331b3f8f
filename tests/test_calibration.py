"""`plfsep calibrate` (plfsep_mb.studies.calibration) on toy problems, the titan4 spec, and the
three-strand case against the AEDC test."""

import json
import math
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from plfsep_mb.inputs.case import case_to_dict, load_case
from plfsep_mb.inputs.units import to_si
from plfsep_mb.physics.geometry import profile_from_case, sector_mass_properties
from plfsep_mb.studies.calibration import CalibrationError, MassModel, load_spec, run_calibration

ROOT = Path(__file__).resolve().parents[1]
TITAN4_SPEC = ROOT / "assets" / "calibration" / "titan4.toml"
GR_FT = to_si("1 gr/ft", "line_mass")

TEST_TOML = """
[test]
name = "toy"
[mean]
cg_velocity = { value = "6.5 m/s", uncertainty = "0.05 m/s" }
pitch_rate = { value = "19.8 deg/s", uncertainty = "0.4 deg/s" }
"""

SPEC = """
[calibration]
case = "titan4-flight"
model = "{model}"
seed = 3
[data]
file = "test.toml"
observables = ["mean.cg_velocity", "mean.pitch_rate"]
[discrepancy]
"mean.pitch_rate" = "1 %"
[[parameters]]
key = "joint.charge.core_load"
unit = "gr/ft"
prior = "truncated-normal"
mean = 10.0
sd = 1.0
low = 8.0
high = 12.0
reason = "toy"
[[parameters]]
key = "joint.discharge_coefficient"
prior = "uniform"
low = 0.6
high = 0.85
reason = "toy"
{extra}
[design]
points = 12
holdout = 4
method = "sobol"
[surrogate]
restarts = 1
[mcmc]
walkers = 16
steps = 400
[[predictions]]
name = "two-strand"
set = ["joint.charge.strands=2"]
draws = 3
"""


def toy_summary(case) -> dict:
    """Analytic stand-in for a push phase, linear in the core load q (gr/ft) and the discharge coefficient:
    v = (0.5 q + 2 cd) N/3 m/s (N strands), pitch = 20 cd / 0.75 + 0.1 q deg/s."""
    q, cd = case.joint.charge.core_load / GR_FT, case.joint.discharge_coefficient
    v = (0.5 * q + 2.0 * cd) * case.joint.charge.strands / 3
    return {"mean": {"cg_velocity_m_s": v, "pitch_rate_deg_s": 20.0 * cd / 0.75 + 0.1 * q}, "sectors": []}


class Counting:
    def __init__(self, fail_after=None):
        self.calls, self.fail_after = 0, fail_after

    def __call__(self, case):
        if self.fail_after is not None and self.calls >= self.fail_after:
            raise KeyboardInterrupt
        self.calls += 1
        return toy_summary(case)


def write_spec(tmp_path, model="push-phase", extra="", test=TEST_TOML) -> Path:
    (tmp_path / "test.toml").write_text(test)
    path = tmp_path / "spec.toml"
    path.write_text(SPEC.replace("{model}", model).replace("{extra}", extra))
    return path


def test_resume_after_an_interruption_does_not_repeat_runs_and_recovers_the_truth(tmp_path):
    # data made by toy_summary at q = 10.4 gr/ft, cd = 0.70: v = 6.6 m/s, pitch = 19.707 deg/s
    q, cd = 10.4, 0.70
    v, pitch = 0.5 * q + 2 * cd, 20 * cd / 0.75 + 0.1 * q
    test = TEST_TOML.replace('"6.5 m/s"', f'"{v:.6f} m/s"').replace('"19.8 deg/s"', f'"{pitch:.6f} deg/s"')
    spec = write_spec(tmp_path, test=test)
    out = tmp_path / "out"
    quiet = dict(progress=False, plots=False, log=lambda s: None)
    first = Counting(fail_after=5)
    with pytest.raises(KeyboardInterrupt):
        run_calibration(spec, out, model=first, **quiet)
    assert len(list((out / "runs").glob("*.json"))) == 5
    second = Counting()
    cal = run_calibration(spec, out, model=second, **quiet)
    # 12 design + 4 held-out + the MAP + 3 prediction draws, minus the 5 already done
    assert second.calls == 12 + 4 + 1 + 3 - 5
    third = Counting()
    again = run_calibration(spec, out, model=third, **quiet)
    assert third.calls == 0  # the whole chain is a function of the spec: same MAP, same draws
    np.testing.assert_array_equal(again.map_x, cal.map_x)
    for name in ("posterior.npz", "posterior.json", "diagnostics.json", "map_case.toml", "map_overrides.txt"):
        assert (out / name).is_file(), name

    post = {p["key"]: p["posterior"] for p in cal.posterior["parameters"]}
    # well identified (two data, two parameters, a linear model): the MAP is the truth within the
    # surrogate error (achieved 1e-4 gr/ft and 1e-5)
    assert post["joint.charge.core_load"]["map"] == pytest.approx(10.4, abs=0.01)
    assert post["joint.discharge_coefficient"]["map"] == pytest.approx(0.70, abs=0.002)
    assert post["joint.charge.core_load"]["p5"] < 10.4 < post["joint.charge.core_load"]["p95"]
    d = cal.diagnostics
    assert d["surrogate"]["pass"] and max(v["max_rel"] for v in d["surrogate"]["heldout"].values()) < 1e-3
    # two-strand prediction: each draw is the toy at its posterior sample with 2 strands (v x 2/3), and
    # the band is the percentiles of the draws
    draws = [json.loads(p.read_text()) for p in sorted((out / "predictions" / "two-strand").glob("draw-*.json"))]
    vs = [r["observables"]["mean.cg_velocity"] for r in draws]
    for r, vd in zip(draws, vs):
        assert vd == pytest.approx((0.5 * r["x"][0] + 2 * r["x"][1]) * 2 / 3, rel=1e-6)
    pred = cal.predictions["two-strand"]["mean.cg_velocity"]
    assert pred["median"] == pytest.approx(np.median(vs)) and pred["p5"] == pytest.approx(np.percentile(vs, 5))
    written = json.loads((out / "posterior.json").read_text())
    assert written["predictions"]["two-strand"]["ok"] == 3
    # the MAP case file is a case: it extends titan4-flight with the MAP values
    map_case = load_case(out / "map_case.toml")
    assert map_case.joint.charge.core_load == pytest.approx(post["joint.charge.core_load"]["map"] * GR_FT, rel=1e-6)
    assert map_case.joint.discharge_coefficient == pytest.approx(post["joint.discharge_coefficient"]["map"], rel=1e-6)


@pytest.mark.parametrize("edit, words", [
    (("prior = \"uniform\"\nlow = 0.6", "prior = \"gaussian\"\nlow = 0.6"),
     ["spec.toml", "parameters.1.prior", "gaussian"]),
    (("key = \"joint.discharge_coefficient\"", "key = \"joint.discharge_coeff\""),
     ["spec.toml", "discharge_coeff", "expected one of"]),
    (("unit = \"gr/ft\"", "unit = \"mm\""), ["spec.toml", "core_load", "line mass"]),
    (("high = 0.85", "high = 1.5"), ["spec.toml", "discharge_coefficient", "less than or equal to 1"]),
    (("\"mean.pitch_rate\"]", "\"mean.pitch\"]"), ["spec.toml", "data.observables", "mean.pitch"]),
    (("points = 12", "points = 1"), ["spec.toml", "design.points", "greater than or equal to 4"]),
    (("file = \"test.toml\"", "file = \"nope.toml\""), ["spec.toml", "data.file", "nope.toml"]),
    (("sd = 1.0\n", ""), ["spec.toml", "parameters.0", "needs sd"]),
])
def test_bad_spec_names_file_key_expected_and_given(tmp_path, edit, words):
    spec = write_spec(tmp_path)
    spec.write_text(spec.read_text().replace(*edit, 1))
    with pytest.raises(CalibrationError) as err:
        load_spec(spec)
    msg = str(err.value)
    assert "\n" not in msg and "expected" in msg
    for w in words:
        assert w in msg, (w, msg)


def test_cli_bad_spec_exits_2_with_one_line(tmp_path, monkeypatch, capsys):
    from plfsep_mb import cli

    spec = write_spec(tmp_path)
    spec.write_text(spec.read_text().replace("walkers = 16", "walkers = 15"))
    monkeypatch.setattr(sys, "argv", ["plfsep", "calibrate", str(spec), "--out", str(tmp_path / "o")])
    with pytest.raises(SystemExit) as ex:
        cli.main()
    assert ex.value.code == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "spec.toml" in err and "mcmc" in err and "divisible" in err


def test_cli_end_to_end_with_the_analytic_stand_in(tmp_path, monkeypatch, capsys):
    # the spec's model "analytic-stand-in" (montecarlo.surrogate_summary, not physics) through the real
    # command, the case loading and the mass dispersion, without the simulator; with mass constraints
    from plfsep_mb import cli

    extra = """
[[parameters]]
key = "fairing.base_frame_line_mass"
unit = "kg/m"
prior = "uniform"
low = 1.7
high = 20.0
reason = "toy"
[[constraints]]
quantity = "sector_mass"
low = "1.0 t"
high = "1.35 t"
"""
    spec = write_spec(tmp_path, model="analytic-stand-in", extra=extra)
    out = tmp_path / "cal"
    monkeypatch.setattr(sys, "argv", ["plfsep", "calibrate", str(spec), "--out", str(out)])
    with pytest.raises(SystemExit) as ex:
        cli.main()
    assert ex.value.code == 0
    text = capsys.readouterr().out
    assert "joint.charge.core_load" in text and "prediction two-strand" in text
    post = json.loads((out / "posterior.json").read_text())
    assert post["derived"]["sector_mass"]["p95"] <= 1.35 + 1e-9
    runs = [json.loads(p.read_text()) for p in sorted((out / "runs").glob("design-*.json"))]
    assert len(runs) == 12 and all(r["status"] == "ok" for r in runs)
    diag = json.loads((out / "diagnostics.json").read_text())
    assert set(diag["mcmc"]["split_rhat"]) == {"joint.charge.core_load", "joint.discharge_coefficient",
                                               "fairing.base_frame_line_mass"}


def test_mass_model_is_exact_for_the_fairing_masses():
    # mass and c.g. are linear in the areal and line masses: MassModel equals sector_mass_properties
    base = load_case("titan4-flight")
    mm = MassModel(base)
    sets = ["fairing.areal_mass=16.5 kg/m^2", "fairing.rail_line_mass=2.9 kg/m", "fairing.frame_line_mass=2.2 kg/m",
            "fairing.base_frame_line_mass=23 kg/m"]
    case = load_case("titan4-flight", sets)
    ref = sector_mass_properties(case, "S1")
    m, cg = mm.evaluate(np.array([[16.5, 2.9, 2.2, 23.0]]))
    assert m[0] == pytest.approx(ref.mass, rel=1e-12)  # achieved 1e-15
    np.testing.assert_allclose(cg[0], ref.cg, rtol=1e-10, atol=1e-12)
    assert mm.height == pytest.approx(profile_from_case(base).height)


def test_titan4_spec_keeps_the_charge_at_its_specified_value():
    spec = load_spec(TITAN4_SPEC)
    keys = [p.key for p in spec.parameters]
    assert "joint.charge.strands" not in keys
    i = keys.index("joint.charge.core_load")
    prior = spec.priors[i]
    assert (prior.low, prior.high) == (9.5, 10.5)  # 10 gr/ft +- 5 % manufacturing tolerance
    assert float(prior.ppf(0.5)) == pytest.approx(10.0)
    # the measured values are the paper's Table 1 three-strand column
    assert spec.observed[0] == pytest.approx(5.64)
    assert math.degrees(spec.observed[1]) == pytest.approx(19.00)
    # the blind two-strand prediction differs from the fitted case only in the strand count
    assert spec.raw.predictions[0].case == "titan4-force-margin" and not spec.raw.predictions[0].set
    assert all(p.case == "titan4-flight-env" for p in spec.raw.predictions[1:])


def test_force_margin_case_is_the_flight_case_with_two_strands():
    a, b = case_to_dict(load_case("titan4-flight")), case_to_dict(load_case("titan4-force-margin"))
    assert (a["joint"]["charge"]["strands"], b["joint"]["charge"]["strands"]) == (3, 2)
    for d in (a, b):
        for key in ("name", "description"):
            d.pop(key)
        d["joint"]["charge"].pop("strands")
    assert a == b


@pytest.mark.slow
def test_three_strand_case_reproduces_the_aedc_test():
    from plfsep_mb.run.runner import run_case

    # Paper Table 1, three-strand test column: c.g. velocity 5.64 m/s, pitch rate 19.00 deg/s, with the
    # measurement sd of assets/testdata/titan4-aedc-3strand.toml (2.5 %, 5 %). The case holds the MAP of
    # the Bayesian calibration (assets/calibration/titan4.toml): it must reproduce the test within two
    # measurement sd (a fit, not a prediction; the achieved misfit is in the case file's header).
    s = run_case(load_case("titan4-flight"), None, free_flight=False).summary
    assert s["mean"]["cg_velocity_m_s"] == pytest.approx(5.64, rel=2 * 0.025)
    assert s["mean"]["pitch_rate_deg_s"] == pytest.approx(19.00, rel=2 * 0.05)


def test_runs_on_worker_processes_equal_the_runs_in_process(tmp_path):
    # run_all(workers=2): spawned processes, one model copy each, records written as they finish
    from plfsep_mb.inputs.case import load_case
    from plfsep_mb.studies.calibration import RunModel, RunPlan, run_all

    model = RunModel("analytic-stand-in", load_case("titan4-flight"), False)
    obs = ["mean.cg_velocity", "mean.pitch_rate"]
    loads = (9.6, 9.9, 10.1, 10.4)

    def plans(folder):
        return [RunPlan(tmp_path / folder / f"design-{i}.json", "titan4-flight",
                        [f"joint.charge.core_load={q} gr/ft"], np.array([q])) for i, q in enumerate(loads)]

    serial = run_all(plans("serial"), model, obs, "serial", progress=False)
    parallel = run_all(plans("parallel"), model, obs, "parallel", progress=False, workers=2)
    assert [r["observables"] for r in parallel] == [r["observables"] for r in serial]
    assert all(r["status"] == "ok" for r in parallel)
    assert len(list((tmp_path / "parallel").glob("design-*.json"))) == len(loads)
    assert len({r["observables"]["mean.cg_velocity"] for r in serial}) == len(loads)


def test_modes_at_case_puts_the_runs_modal_model_at_the_case_masses():
    # [calibration] modes_at = "case": the one modal model of the runs has the case's own fairing masses
    # (a previous round's MAP), so the rigid-mass approximation is exact there; default: prior medians
    from dataclasses import replace

    from plfsep_mb.studies.calibration import modes_base

    spec = load_spec(TITAN4_SPEC)
    case = load_case(spec.case_ref)
    assert spec.raw.calibration.modes_at == "case"   # the shipped spec: a round centred on the case
    at_case = modes_base(spec)
    assert at_case.fairing.base_frame_line_mass == case.fairing.base_frame_line_mass
    assert at_case.fairing.areal_mass == case.fairing.areal_mass
    calibration = spec.raw.calibration.model_copy(update={"modes_at": "prior-median"})
    default = modes_base(replace(spec, raw=spec.raw.model_copy(update={"calibration": calibration})))
    assert default.fairing.base_frame_line_mass == spec.base.fairing.base_frame_line_mass
    assert default.fairing.base_frame_line_mass != case.fairing.base_frame_line_mass


_ORPHAN_PARENT = r"""
import multiprocessing, os, time
from concurrent.futures import ProcessPoolExecutor
from plfsep_mb.studies.calibration import _init_worker
if __name__ == "__main__":
    pool = ProcessPoolExecutor(2, mp_context=multiprocessing.get_context("spawn"), initializer=_init_worker,
                               initargs=(None, os.getpid()))
    futures = [pool.submit(time.sleep, 120) for _ in range(2)]
    while len(multiprocessing.active_children()) < 2:
        time.sleep(0.1)
    time.sleep(2.0)
    print(" ".join(str(p.pid) for p in multiprocessing.active_children()), flush=True)
    time.sleep(120)
"""


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/status").read_text().split("State:")[1].split()[0]
    except (FileNotFoundError, IndexError):
        return False
    return state != "Z"


def test_design_workers_end_when_the_calibration_is_killed(tmp_path):
    # SIGKILL (or SIGTERM) of `plfsep calibrate` runs no clean-up: its design-run workers must still end,
    # not go on computing runs nobody collects (found when a killed calibration left two workers behind)
    import signal
    import subprocess
    import sys

    script = tmp_path / "parent.py"
    script.write_text(_ORPHAN_PARENT)
    parent = subprocess.Popen([sys.executable, str(script)], stdout=subprocess.PIPE, text=True)
    try:
        pids = [int(p) for p in parent.stdout.readline().split()]
    finally:
        parent.send_signal(signal.SIGKILL)
        parent.wait()
    assert len(pids) >= 2
    deadline = time.monotonic() + 10.0
    while any(_alive(p) for p in pids) and time.monotonic() < deadline:
        time.sleep(0.1)
    # achieved: gone within the watchdog period (0.5 s) plus process exit
    assert not any(_alive(p) for p in pids)
