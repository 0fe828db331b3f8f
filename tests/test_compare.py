"""`plfsep compare`: a run against measured data (TEST.toml), recovering errors injected on purpose.

The "measured" data come from plfsep_mb/studies/synthetic_test.py: the run's own station pressures,
late by 0.3 ms, read 10 % high, with 1 % noise and 15 % ringing at 18 kHz (seeded). The filter, when
on, is a zero-phase Butterworth low-pass of order 4 at 5 kHz (scipy.signal.sosfiltfilt) on both traces.
"""

from __future__ import annotations

import json
import math
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from plfsep_mb.outputs.compare import (COMPARE_FILE, OVERLAY_FILE, TABLE_FILE, CompareError, compare,
                                       delay_and_gain, lowpass)
from plfsep_mb.outputs.testdata import TestDataError, load_test
from plfsep_mb.studies.synthetic_test import make_synthetic_test
from synthetic_run import make_synthetic_run

REPO = Path(__file__).resolve().parents[1]
ASSET = REPO / "assets" / "testdata" / "titan4-flight-synthetic.toml"
SHIFT, GAIN = 0.3e-3, 1.10
DT_OUT = 50e-6  # the synthetic run's push-phase output interval (s)
CUTOFF, ORDER = 5000.0, 4


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    return make_synthetic_run(tmp_path_factory.mktemp("run"), t_end=0.2)


@pytest.fixture(scope="module")
def test_toml(run_dir, tmp_path_factory):
    return make_synthetic_test(run_dir, tmp_path_factory.mktemp("test"), shift_s=SHIFT, gain=GAIN)


@pytest.fixture(scope="module", params=[None, CUTOFF], ids=["filter-off", "filter-on"])
def result(request, run_dir, test_toml, tmp_path_factory):
    cutoff = request.param
    return cutoff, compare(run_dir, test_toml, tmp_path_factory.mktemp("cmp"), cutoff_hz=cutoff, order=ORDER)


def _values(c, key):
    return np.array([e[key] for e in c["traces"]])


# ----------------------------------------------------------------------------------------------
# Recovery of the injected shift and gain (the "must show")


def test_recovers_the_injected_shift_within_one_output_interval(result):
    cutoff, c = result
    assert len(c["traces"]) == 12 and c["time_base"]["dt_s"] == pytest.approx(DT_OUT)
    delay_err = np.abs(_values(c, "delay_s") - SHIFT)
    arrival_err = np.abs(_values(c, "arrival_shift_s") - SHIFT)
    if cutoff is None:
        # achieved: delay 14.5 µs, front arrival 16.5 µs (noise and ringing at the 10 % level)
        assert delay_err.max() < DT_OUT
        assert arrival_err.max() < DT_OUT
    else:
        # achieved: delay 2.6 µs, front arrival 5.6 µs; time of peak exact to the 50 µs grid
        assert delay_err.max() < 20e-6
        assert arrival_err.max() < 25e-6
        assert np.abs(_values(c, "time_of_peak_shift_s") - SHIFT).max() <= DT_OUT * 1.0001


def test_recovers_the_injected_gain_within_one_percent(result):
    cutoff, c = result
    gain_err = np.abs(_values(c, "gain") / GAIN - 1)
    if cutoff is None:
        assert gain_err.max() < 0.01  # achieved 0.59 %
    else:
        assert gain_err.max() < 0.005  # achieved 0.12 %
        # the peak ratio too, once the ringing is filtered out (achieved 0.33 %; unfiltered it is 5 %)
        assert np.abs((1 + _values(c, "peak_error_rel")) / GAIN - 1).max() < 0.01
    assert c["trace_summary"]["median_gain"] == pytest.approx(GAIN, rel=0.005)
    assert c["trace_summary"]["median_delay_s"] == pytest.approx(SHIFT, abs=10e-6)


def test_clean_traces_are_recovered_exactly(run_dir, tmp_path):
    """No noise, no ringing: every metric gives the injected numbers (to rounding of the CSV)."""
    toml = make_synthetic_test(run_dir, tmp_path / "t", noise=0.0, ringing=0.0)
    for cutoff in (None, CUTOFF):
        c = compare(run_dir, toml, tmp_path / "c", cutoff_hz=cutoff)
        np.testing.assert_allclose(_values(c, "arrival_shift_s"), SHIFT, atol=1e-7)   # achieved < 1e-8 s
        np.testing.assert_allclose(_values(c, "time_of_peak_shift_s"), SHIFT, atol=1e-9)
        np.testing.assert_allclose(_values(c, "peak_error_rel"), GAIN - 1, atol=1e-4)  # achieved 2e-6
        np.testing.assert_allclose(_values(c, "gain"), GAIN, rtol=1e-4)                  # achieved 2e-5
        np.testing.assert_allclose(_values(c, "delay_s"), SHIFT, atol=5e-6)             # achieved 0.35 µs


def test_the_trigger_offset_moves_the_test_onto_the_model_clock(run_dir, test_toml, tmp_path):
    """Declaring the trigger 0.3 ms early (1.7 instead of 2 ms) makes the test look 0.3 ms later still."""
    text = Path(test_toml).read_text().replace('trigger_offset = "2 ms"', 'trigger_offset = "1.7 ms"')
    moved = tmp_path / "moved.toml"
    moved.write_text(text)
    (tmp_path / Path(test_toml).with_suffix(".csv").name).write_bytes(Path(test_toml).with_suffix(".csv").read_bytes())
    c = compare(run_dir, moved, tmp_path / "c", cutoff_hz=CUTOFF)
    assert c["time_alignment"]["trigger_offset_s"] == pytest.approx(1.7e-3)
    assert c["trace_summary"]["median_delay_s"] == pytest.approx(SHIFT + 0.3e-3, abs=10e-6)


def test_rates_release_and_arrival_times_against_the_test_with_its_uncertainty(result):
    _, c = result
    rates = {(r["quantity"], r["of"]): r for r in c["rates"]}
    assert set(rates) == {(q, s) for q in ("cg_velocity_m_s", "pitch_rate_deg_s") for s in ("S1", "S2", "S3", "mean")}
    for (q, _), r in rates.items():
        # the synthetic test's stated offsets: +2 % c.g. velocity, -3 % pitch rate (rounded to 4 digits)
        assert r["error_rel"] == pytest.approx(0.02 if q.startswith("cg") else -0.03, abs=2e-4)
        assert r["z"] == pytest.approx(r["error"] / r["uncertainty"])
        assert r["agrees"] == (abs(r["z"]) <= 2)
    assert len(c["release_times"]) == 3
    for r in c["release_times"]:
        assert r["error"] == pytest.approx(0.2e-3, abs=1e-7) and r["z"] == pytest.approx(1.0, abs=1e-3)
    assert len(c["arrivals"]) == 12
    for r in c["arrivals"]:  # detonation front: the test clock's 0.3 ms lateness, 15 sigma of 0.02 ms
        assert r["error"] == pytest.approx(SHIFT, abs=1e-8) and not r["agrees"]


def test_compare_json_and_markdown_follow_the_contract(result):
    cutoff, c = result
    for key in ("run", "case", "test", "test_name", "synthetic", "sign_convention", "time_alignment", "filter",
                "window", "time_base", "pressure_reference", "traces", "trace_summary", "rates", "release_times",
                "arrivals", "notes", "overlay"):
        assert key in c, key
    trace_keys = {"joint", "station_in", "label", "source", "peak_measured_Pa", "peak_predicted_Pa", "peak_error_Pa",
                  "peak_error_rel", "time_of_peak_measured_s", "time_of_peak_predicted_s", "time_of_peak_shift_s",
                  "arrival_measured_s", "arrival_predicted_s", "arrival_shift_s", "rms_error_Pa", "rms_error_rel",
                  "impulse_measured_Pa_s", "impulse_predicted_Pa_s", "impulse_error_Pa_s", "impulse_error_rel",
                  "correlation", "delay_s", "gain"}
    assert all(set(e) == trace_keys for e in c["traces"])
    assert {e["label"] for e in c["traces"]} == {f"J{j}@{s}" for j in (1, 2, 3) for s in (0, 52, 437, 653)}
    assert c["synthetic"] is True and any("SYNTHETIC" in n for n in c["notes"])
    if cutoff is None:
        assert c["filter"] is None
    else:
        assert c["filter"]["order"] == ORDER and c["filter"]["cutoff_hz"] == CUTOFF
        assert "sosfiltfilt" in c["filter"]["type"]
    assert c["window"]["start_s"] == 0.0 and c["window"]["end_s"] > 5e-3


def test_output_files_are_written(run_dir, test_toml, tmp_path):
    compare(run_dir, test_toml, tmp_path, cutoff_hz=CUTOFF)
    data = json.loads((tmp_path / COMPARE_FILE).read_text(), parse_constant=lambda s: pytest.fail(f"{s} in JSON"))
    assert data["trace_summary"]["traces"] == 12
    md = (tmp_path / TABLE_FILE).read_text()
    assert md.count("\n| J") == 12 and "SYNTHETIC" in md and "| cg_velocity_m_s | mean |" in md
    from PIL import Image

    with Image.open(tmp_path / OVERLAY_FILE) as im:
        assert im.size[0] > 500 and im.size[1] > 500
    assert not list(tmp_path.glob("*.tmp*"))  # written through a temporary name, then renamed


def test_per_trace_csv_in_absolute_pressure_gives_the_same_numbers(run_dir, test_toml, tmp_path):
    """The other file layout: one CSV per joint and station, absolute kPa, time in s."""
    td = load_test(test_toml)
    lines = ['[test]', 'name = "per-trace"', 'synthetic = true', '[time]', 'trigger_offset = "0 s"',
             '[pressure]', 'kind = "absolute"', 'time_column = "t"', 'time_unit = "s"', 'pressure_unit = "kPa"']
    for k, tr in enumerate(td.traces):
        name = f"trace{k}.csv"
        rows = "\n".join(f"{t:.9g},{p / 1e3:.9g}" for t, p in zip(tr.time_s, tr.pressure_abs_Pa))
        (tmp_path / name).write_text("t,p\n" + rows + "\n")
        lines += ["[[pressure.traces]]", f'joint = "{tr.joint}"', f'station = "{tr.station_m * 1000:.4f} mm"',
                  'column = "p"', f'file = "{name}"']
    (tmp_path / "per.toml").write_text("\n".join(lines) + "\n")
    a = compare(run_dir, test_toml, tmp_path / "a", cutoff_hz=CUTOFF)
    b = compare(run_dir, tmp_path / "per.toml", tmp_path / "b", cutoff_hz=CUTOFF)
    for key in ("delay_s", "gain", "peak_error_rel", "arrival_shift_s", "rms_error_Pa"):
        np.testing.assert_allclose(_values(b, key), _values(a, key), rtol=1e-6, atol=1e-9)


# ----------------------------------------------------------------------------------------------
# Kernels against analytic results


def test_lowpass_is_zero_phase_with_the_butterworth_magnitude():
    dt = 10e-6
    t = np.arange(0, 0.02, dt)
    pulse = np.exp(-0.5 * ((t - 0.01) / 0.5e-3) ** 2)
    y = lowpass(t, pulse, CUTOFF, ORDER)
    assert t[np.argmax(y)] == pytest.approx(0.01, abs=dt / 2)  # no delay
    # forward-backward: |H(fc)|^2 = 1/2 for a Butterworth of any order (sine at the cutoff, middle of record)
    sine = np.sin(2 * math.pi * CUTOFF * t)
    amp = np.abs(lowpass(t, sine, CUTOFF, ORDER)[500:-500]).max()
    assert amp == pytest.approx(0.5, abs=0.01)  # achieved 0.5000 ± 0.001


def test_delay_and_gain_resolve_a_sub_sample_shift():
    dt = 50e-6
    t = np.arange(0, 0.02, dt)
    p = np.exp(-0.5 * ((t - 0.006) / 1e-3) ** 2)
    m = 1.1 * np.exp(-0.5 * ((t - 0.006 - 0.37 * dt) / 1e-3) ** 2)
    delay, gain = delay_and_gain(t, m, p)
    assert delay == pytest.approx(0.37 * dt, abs=0.001 * dt)  # achieved 5e-5 dt
    assert gain == pytest.approx(1.1, rel=1e-3)  # achieved 1.5e-4 (linear interpolation of the delayed pulse)


# ----------------------------------------------------------------------------------------------
# The shipped example and bad input


def test_the_shipped_example_is_labelled_synthetic_and_loads():
    td = load_test(ASSET)
    assert td.spec.test.synthetic and "SYNTHETIC" in td.spec.test.description
    assert ASSET.read_text().startswith("# SYNTHETIC")
    assert ASSET.with_suffix(".csv").read_text().startswith("# SYNTHETIC")
    assert len(td.traces) == 12 and td.trigger_offset_s == pytest.approx(2e-3)
    assert all(tr.time_s[0] == pytest.approx(-2e-3) for tr in td.traces)  # moved onto the model clock
    assert (ASSET.parent / "titan4-flight-synthetic-overlay.png").is_file()


BAD = [
    ('trigger_offset = "2 ms"', 'trigger_offset = "2 m"', "time.trigger_offset", "time"),
    ('trigger_offset = "2 ms"', 'trigger_offset = 2', "time.trigger_offset", "string with units"),
    ('kind = "gauge"', 'kind = "gage"', "pressure.kind", "'gauge' or 'absolute'"),
    ('chamber_pressure = "1.1 kPa"\n', "", "pressure", "chamber_pressure"),
    ('pressure_unit = "psi"', 'pressure_unit = "furlong"', "pressure", "pressure unit"),
    ('column = "J1@0"', 'column = "J1@1"', "pressure.traces.0.column", "a column of"),
    ('joint = "J1"', 'joint = "J4"', "pressure.traces.0.joint", "'J1', 'J2' or 'J3'"),
    ('name = "S1"', 'name = "S1"\ncolour = "red"', "sectors.0.colour", "unknown key"),
    ('uncertainty = "0.10 m/s"', 'uncertainty = "0.10 deg/s"', "sectors.0.cg_velocity.uncertainty", "velocity"),
    ('uncertainty = "0.5 deg/s"', 'uncertainty = "0.5 1/s"', "sectors.0.pitch_rate.uncertainty", "angle unit"),
]


@pytest.mark.parametrize("old,new,key,expected", BAD, ids=[b[2] + ":" + b[1][:12] for b in BAD])
def test_bad_test_file_raises_one_line_naming_file_key_expected_given(tmp_path, old, new, key, expected):
    text = ASSET.read_text()
    assert old in text
    bad = tmp_path / "bad.toml"
    bad.write_text(text.replace(old, new, 1))
    (tmp_path / ASSET.with_suffix(".csv").name).write_bytes(ASSET.with_suffix(".csv").read_bytes())
    with pytest.raises(TestDataError) as err:
        load_test(bad)
    msg = str(err.value)
    assert "\n" not in msg and str(bad) in msg and f"key '{key}" in msg and expected in msg and "given" in msg, msg


def test_missing_csv_and_unknown_station_are_named(run_dir, tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text(ASSET.read_text())
    with pytest.raises(TestDataError, match=r"key 'pressure.traces.0.file': expected an existing CSV file"):
        load_test(bad)
    (tmp_path / ASSET.with_suffix(".csv").name).write_bytes(ASSET.with_suffix(".csv").read_bytes())
    bad.write_text(ASSET.read_text().replace('station = "437 in"', 'station = "440 in"', 1))
    with pytest.raises(CompareError, match=r"key 'pressure.traces.2.station': expected a station of the run "
                                           r"\(0, 52, 437, 653 in\); given 440 in"):
        compare(run_dir, bad, tmp_path / "c")


def _cli(*args):
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(REPO)] + [p for p in [os.environ.get("PYTHONPATH")] if p]))
    return subprocess.run([sys.executable, "-c", "from plfsep_mb.cli import main; main()", *args],
                          capture_output=True, text=True, env=env, timeout=300)


def test_cli_compare_writes_the_files_and_bad_input_exits_2(run_dir, test_toml, tmp_path):
    ok = _cli("compare", str(run_dir), str(test_toml), "--out", str(tmp_path / "ok"), "--lowpass", "5 kHz")
    assert ok.returncode == 0, ok.stderr
    assert "median delay +0.29" in ok.stdout or "median delay +0.30" in ok.stdout
    assert (tmp_path / "ok" / COMPARE_FILE).is_file()
    for args, needle in (((str(run_dir), str(test_toml), "--lowpass", "5 kg"), "--lowpass: expected a frequency"),
                         ((str(run_dir), str(tmp_path / "none.toml")), "expected a readable TEST.toml"),
                         ((str(tmp_path), str(test_toml)), "summary.json is missing")):
        bad = _cli("compare", *args, "--out", str(tmp_path / "bad"))
        assert bad.returncode == 2, bad.stderr
        lines = bad.stderr.strip().splitlines()
        assert len(lines) == 1 and needle in lines[0] and "Traceback" not in bad.stderr, bad.stderr


@pytest.mark.slow
def test_the_shipped_example_against_a_fresh_titan4_flight_run(tmp_path):
    """The README's example: a real run of titan4-flight against assets/testdata (made from such a run)."""
    run = _cli("run", "titan4-flight", "--out", str(tmp_path / "run"), "--no-replay")
    assert run.returncode == 0, run.stderr[-2000:]
    c = compare(tmp_path / "run", ASSET, tmp_path / "cmp", cutoff_hz=CUTOFF)
    # achieved (run of 9067b48): delay within 2.5 µs, gain within 0.12 %
    assert np.abs(_values(c, "delay_s") - SHIFT).max() < 20e-6
    assert np.abs(_values(c, "gain") / GAIN - 1).max() < 0.005
    assert re.match(r"titan4-flight", c["case"])
