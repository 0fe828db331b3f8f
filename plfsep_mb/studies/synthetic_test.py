"""SYNTHETIC test data made from a run: what a TEST.toml of a real test would look like, with known errors.

Not a measurement. A run's station pressures are turned into "measured" traces by injecting, on
purpose: a time shift (the test record late by `shift_s`), a gain error (a transducer reading `gain`
x the gauge pressure), pyroshock ringing (a decaying sine excited at the arrival of the pressure
front) and white noise; the record is sampled at `sample_dt_s` on a test clock that starts
`trigger_offset_s` before the detonators fire, in psig and ms (so that the units are exercised).
Sector rates and release times are the run's with stated offsets and uncertainties. `plfsep compare`
must recover the injected shift and gain (tests/test_compare.py). studies/make_synthetic_test.py is the
command that regenerates assets/testdata/.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from plfsep_mb.outputs.compare import arrival_time, detonation_arrival
from plfsep_mb.outputs.results import write_text_atomic
from plfsep_mb.outputs.replay import load_run, push_end_time
from plfsep_mb.physics.geometry import station_labels

PSI = 6894.757293168361  # Pa


def make_synthetic_test(run_dir, out_dir, *, name: str = "titan4-flight-synthetic", shift_s: float = 0.3e-3,
                        gain: float = 1.10, noise: float = 0.01, ringing: float = 0.15, ringing_hz: float = 18e3,
                        ringing_decay_s: float = 0.4e-3, sample_dt_s: float = 10e-6, trigger_offset_s: float = 2e-3,
                        velocity_offset: float = 0.02, pitch_offset: float = -0.03, release_offset_s: float = 0.2e-3,
                        seed: int = 1) -> Path:
    """Write out_dir/<name>.toml and <name>.csv from the run in run_dir; return the TOML path.

    noise and ringing are amplitudes relative to each trace's peak gauge pressure (noise: standard
    deviation); velocity_offset and pitch_offset are relative offsets of the measured sector rates."""
    run_dir, out_dir = Path(run_dir), Path(out_dir)
    res = load_run(run_dir)
    ds, summary = res.dataset, res.summary
    case_json = json.loads(ds.attrs["case_json"])
    p_amb = float(case_json["environment"]["ambient_pressure"])
    time = ds["time"].values
    joints = [str(j) for j in ds["joint"].values]
    heights = np.asarray(case_json["outputs"]["stations"], dtype=float)
    labels = station_labels(heights)
    rng = np.random.default_rng(seed)

    t_end = push_end_time(ds) + 2e-3
    t_test = np.arange(0.0, trigger_offset_s + t_end, sample_dt_s)
    t_model = t_test - trigger_offset_s
    columns, names = [np.round(t_test * 1e3, 9)], ["time_ms"]
    for j, joint in enumerate(joints):
        for k, lab in enumerate(labels):
            gauge = ds["station_pressure"].values[:, j, k] - p_amb
            peak = float(gauge.max())
            true = np.interp(t_model - shift_s, time, gauge, left=0.0)  # the test record is late by shift_s
            tau = t_model - shift_s - arrival_time(time, gauge)
            ring = ringing * peak * np.where(tau > 0, np.exp(-np.maximum(tau, 0) / ringing_decay_s)
                                             * np.sin(2 * math.pi * ringing_hz * np.maximum(tau, 0)), 0.0)
            measured = gain * true + ring + noise * peak * rng.standard_normal(t_test.size)
            columns.append(np.round(measured / PSI, 4))
            names.append(f"{joint}@{lab}")
    csv_path = out_dir / f"{name}.csv"
    header = (f"# SYNTHETIC test data, NOT a measurement: made from run {summary.get('case')} by\n"
              f"# plfsep_mb/studies/synthetic_test.py (shift {shift_s * 1e3:g} ms, gain {gain:g}, noise {noise:g},\n"
              f"# ringing {ringing:g} at {ringing_hz:g} Hz). Time on the test clock in ms; gauge pressure in psi.\n")
    body = "\n".join(",".join(f"{v:.9g}" for v in row) for row in zip(*columns))
    out_dir.mkdir(parents=True, exist_ok=True)
    write_text_atomic(csv_path, header + ",".join(names) + "\n" + body + "\n")

    def q(x, unit, fmt=".6g"):
        return f'"{format(x, fmt)} {unit}"'

    lines = [
        "# SYNTHETIC test data, NOT a measurement. Made from a plfsep run by plfsep_mb/studies/synthetic_test.py",
        "# (regenerate: python studies/make_synthetic_test.py RUN_DIR --out assets/testdata). Injected on purpose:",
        f"# pressure record late by {shift_s * 1e3:g} ms, transducer gain {gain:g}, noise {noise:g} and ringing "
        f"{ringing:g} x peak at {ringing_hz / 1e3:g} kHz;",
        f"# sector c.g. velocity {100 * velocity_offset:+g} %, pitch rate {100 * pitch_offset:+g} %, release time "
        f"{release_offset_s * 1e3:+g} ms; detonation arrivals late by the same {shift_s * 1e3:g} ms.",
        "",
        "[test]",
        f'name = "{name}"',
        f'description = "SYNTHETIC: run {summary.get("case")} with a {shift_s * 1e3:g} ms shift, a gain of {gain:g}, '
        f'noise and {ringing_hz / 1e3:g} kHz ringing added"',
        "synthetic = true",
        f'case = "{summary.get("case")}"',
        "",
        "[time]",
        f"trigger_offset = {q(trigger_offset_s * 1e3, 'ms')}   # test-clock time at which the detonators fired",
        "",
        "[pressure]",
        'kind = "gauge"',
        f"chamber_pressure = {q(p_amb / 1e3, 'kPa')}",
        f'file = "{csv_path.name}"',
        'time_column = "time_ms"',
        'time_unit = "ms"',
        'pressure_unit = "psi"',
        "",
    ]
    for joint in joints:
        for lab, h in zip(labels, heights):
            lines += ["[[pressure.traces]]", f'joint = "{joint}"', f'station = "{lab} in"', f'column = "{joint}@{lab}"',
                      ""]
    sectors = summary["sectors"]
    meas_v = [s["cg_velocity_m_s"] * (1 + velocity_offset) for s in sectors]
    meas_w = [s["pitch_rate_deg_s"] * (1 + pitch_offset) for s in sectors]
    for s, v, w in zip(sectors, meas_v, meas_w):
        lines += ["[[sectors]]", f'name = "{s["name"]}"',
                  f"cg_velocity = {{ value = {q(v, 'm/s', '.4f')}, uncertainty = \"0.10 m/s\" }}",
                  f"pitch_rate = {{ value = {q(w, 'deg/s', '.3f')}, uncertainty = \"0.5 deg/s\" }}",
                  f"release_time = {{ value = {q((s['release_time_s'] + release_offset_s) * 1e3, 'ms', '.4f')}, "
                  f"uncertainty = \"0.2 ms\" }}", ""]
    lines += ["[mean]", f"cg_velocity = {{ value = {q(float(np.mean(meas_v)), 'm/s', '.4f')}, uncertainty = \"0.10 m/s\" }}",
              f"pitch_rate = {{ value = {q(float(np.mean(meas_w)), 'deg/s', '.3f')}, uncertainty = \"0.5 deg/s\" }}", ""]
    for joint in joints:
        for lab, h in zip(labels, heights):
            t_det = detonation_arrival(case_json, joint, float(h)) + shift_s
            lines += ["[[arrivals]]", f'joint = "{joint}"', f'station = "{lab} in"',
                      f"time = {{ value = {q(t_det * 1e3, 'ms', '.5f')}, uncertainty = \"0.02 ms\" }}", ""]
    toml_path = out_dir / f"{name}.toml"
    write_text_atomic(toml_path, "\n".join(lines).rstrip() + "\n")
    return toml_path
