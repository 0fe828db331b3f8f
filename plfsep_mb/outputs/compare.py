"""`plfsep compare RUN TEST.toml --out DIR`: a run against measured data, the way the paper does it.

Paper Figs 5 and 6 (measured bellows pressure at 0, 52, 437, 653 in on every joint, plotted on top
of the analysis) and Table 1 (c.g. velocity and pitch rate, test against prediction).

Time alignment: the model detonates at t = 0; the test's times are moved onto that clock with its
measured trigger offset (t = t_test - trigger_offset, testdata.py). Both traces are then resampled
(linear interpolation) onto one uniform time base: the run's push-phase output interval, over the
pulse window. Optionally both are low-pass filtered with the same zero-phase Butterworth filter
(scipy.signal.sosfiltfilt: no time shift, amplitude response |H|^2), both at the measured trace's
own sampling rate before resampling (so that pyroshock ringing does not alias and both traces see
exactly the same filter).

Pulse metrics compare gauge pressures (absolute minus the run's ambient pressure), over the window
[start, end] (default: detonation to the end of the push phase, where every joint has vented).
Sign convention everywhere: error = measured - predicted, relative error = error / predicted
(so a test transducer reading 10 % high shows peak_error_rel = +0.10, a test trace 0.3 ms late
shows shifts of +0.3 ms).
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from types import SimpleNamespace

import numpy as np

from plfsep_mb.inputs.case import CaseError
from plfsep_mb.outputs.replay import RunDataError, load_run, push_end_time
from plfsep_mb.outputs.results import write_text_atomic
from plfsep_mb.outputs.testdata import TestData, load_test
from plfsep_mb.physics.geometry import profile_from_case, station_labels

COMPARE_FILE = "compare.json"
TABLE_FILE = "compare.md"
OVERLAY_FILE = "overlay_pressure.png"
#: the pressure front arrives when the gauge pressure first exceeds this fraction of the trace's peak
ARRIVAL_FRACTION = 0.1
#: a measured value agrees with the prediction when |error| <= K_AGREE x its standard uncertainty
K_AGREE = 2.0


class CompareError(CaseError):
    """A run and a test that cannot be compared (exit 2 with one message)."""


# ----------------------------------------------------------------------------------------------
# Kernels: plain functions over SI arrays


def lowpass(t: np.ndarray, y: np.ndarray, cutoff_hz: float, order: int) -> np.ndarray:
    """Zero-phase Butterworth low-pass (scipy.signal.butter + sosfiltfilt) of y sampled uniformly at t (s).

    Forward-backward filtering doubles the order of the magnitude response and cancels the phase, so a
    pulse is smoothed but not delayed."""
    from scipy.signal import butter, sosfiltfilt

    dt = float(np.median(np.diff(t)))
    nyquist = 0.5 / dt
    if not 0 < cutoff_hz < 0.8 * nyquist:
        raise ValueError(f"cutoff {cutoff_hz:g} Hz must be below 0.8 x the Nyquist frequency {nyquist:g} Hz "
                         f"of {dt * 1e6:g} us sampling")
    sos = butter(order, cutoff_hz, btype="low", fs=1.0 / dt, output="sos")
    return sosfiltfilt(sos, y)


def uniform(t: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(t, y) on a uniform grid at the median interval (identity when already uniform to 1 %)."""
    dt = np.diff(t)
    step = float(np.median(dt))
    if np.all(np.abs(dt - step) <= 0.01 * step):
        return t, y
    grid = np.arange(t[0], t[-1] + 0.5 * step, step)
    return grid, np.interp(grid, t, y)


def arrival_time(t: np.ndarray, y: np.ndarray, fraction: float = ARRIVAL_FRACTION) -> float:
    """First time (s) y rises through fraction x max(y), interpolated linearly between samples (NaN if never)."""
    level = fraction * float(np.max(y))
    if not level > 0:
        return math.nan
    above = np.flatnonzero(y >= level)
    if above.size == 0:
        return math.nan
    i = int(above[0])
    if i == 0:
        return float(t[0])
    return float(t[i - 1] + (level - y[i - 1]) / (y[i] - y[i - 1]) * (t[i] - t[i - 1]))


def delay_and_gain(t: np.ndarray, measured: np.ndarray, predicted: np.ndarray) -> tuple[float, float]:
    """Delay (s) and gain of the measured trace against the predicted one on a uniform grid t:
    the delay maximises the cross-correlation (parabolic interpolation between samples); the gain is the
    least-squares amplitude ratio sum(m p_d) / sum(p_d^2) with p_d the prediction delayed by it."""
    dt = float(t[1] - t[0])
    n = t.size
    xc = np.correlate(measured, predicted, mode="full")  # xc[k] ↔ lag (k - (n - 1)) samples
    k = int(np.argmax(xc))
    frac = 0.0
    if 0 < k < xc.size - 1:
        a, b, c = xc[k - 1], xc[k], xc[k + 1]
        den = a - 2 * b + c
        frac = 0.5 * (a - c) / den if den != 0 else 0.0
    delay = (k - (n - 1) + frac) * dt
    p_d = np.interp(t - delay, t, predicted, left=0.0, right=predicted[-1])
    den = float(np.dot(p_d, p_d))
    return delay, (float(np.dot(measured, p_d)) / den if den > 0 else math.nan)


def pulse_metrics(t: np.ndarray, measured: np.ndarray, predicted: np.ndarray) -> dict:
    """Metrics of a measured against a predicted gauge-pressure pulse (Pa) on one uniform window t (s).
    Errors are measured - predicted; relative ones are divided by the predicted value (peak for RMS)."""
    def trapz(y):
        return float(np.sum(0.5 * (y[1:] + y[:-1]) * np.diff(t)))

    im, ip = int(np.argmax(measured)), int(np.argmax(predicted))
    pk_m, pk_p = float(measured[im]), float(predicted[ip])
    ta_m, ta_p = arrival_time(t, measured), arrival_time(t, predicted)
    imp_m, imp_p = trapz(measured), trapz(predicted)
    rms = float(np.sqrt(np.mean((measured - predicted) ** 2)))
    sm, sp = np.std(measured), np.std(predicted)
    corr = float(np.corrcoef(measured, predicted)[0, 1]) if sm > 0 and sp > 0 else math.nan
    delay, gain = delay_and_gain(t, measured, predicted)
    return {
        "peak_measured_Pa": pk_m, "peak_predicted_Pa": pk_p, "peak_error_Pa": pk_m - pk_p,
        "peak_error_rel": (pk_m - pk_p) / pk_p if pk_p > 0 else math.nan,
        "time_of_peak_measured_s": float(t[im]), "time_of_peak_predicted_s": float(t[ip]),
        "time_of_peak_shift_s": float(t[im] - t[ip]),
        "arrival_measured_s": ta_m, "arrival_predicted_s": ta_p, "arrival_shift_s": ta_m - ta_p,
        "rms_error_Pa": rms, "rms_error_rel": rms / pk_p if pk_p > 0 else math.nan,
        "impulse_measured_Pa_s": imp_m, "impulse_predicted_Pa_s": imp_p, "impulse_error_Pa_s": imp_m - imp_p,
        "impulse_error_rel": (imp_m - imp_p) / imp_p if imp_p > 0 else math.nan,
        "correlation": corr,
        "delay_s": delay, "gain": gain,
    }


def measured_vs_predicted(quantity: str, who: str, measured: float, uncertainty: float, predicted: float) -> dict:
    """One measured value (with its standard uncertainty) against the prediction, in the same unit."""
    err = measured - predicted
    return {"quantity": quantity, "of": who, "measured": measured, "uncertainty": uncertainty,
            "predicted": predicted, "error": err, "error_rel": err / predicted if predicted else math.nan,
            "z": err / uncertainty, "agrees": bool(abs(err) <= K_AGREE * uncertainty)}


# ----------------------------------------------------------------------------------------------
# The command


def _namespace(d):
    return SimpleNamespace(**{k: _namespace(v) if isinstance(v, dict) else v for k, v in d.items()})


def detonation_arrival(case_json: dict, joint: str, height_m: float) -> float:
    """Predicted detonation-front arrival time (s) at a station: the run's own ignition rule
    (gas.network.ignition_times: min over live detonators of delay + |s - s_det| / V)."""
    from plfsep_mb.physics.gas.network import ignition_times

    profile = profile_from_case(_namespace(case_json))
    s = float(np.atleast_1d(profile.s_at_height(height_m))[0])
    joints = ["J1", "J2", "J3"]
    dets = [(joints.index(d["joint"]), d["position"], float(d["delay"]), bool(d["enabled"]))
            for d in case_json["detonators"] if d["joint"] == joint]
    dets = [(0, pos, delay, on) for _, pos, delay, on in dets]
    return float(ignition_times(np.array([[s]]), np.array([profile.length]), dets,
                                case_json["joint"]["charge"]["detonation_velocity"])[0, 0])


def _station_index(run_heights: np.ndarray, height: float, test_path: Path, key: str) -> int:
    k = int(np.argmin(np.abs(run_heights - height)))
    if abs(run_heights[k] - height) > 0.0127:  # half an inch
        raise CompareError(f"{test_path}: key '{key}': expected a station of the run "
                           f"({', '.join(station_labels(run_heights))} in); given {height / 0.0254:g} in")
    return k


def compare(run_dir, test, out_dir, *, cutoff_hz: float | None = None, order: int = 4,
            window: tuple[float | None, float | None] = (None, None)) -> dict:
    """Compare a saved run with a TEST.toml (path or TestData); write compare.json, compare.md and the
    overlay into out_dir; return the compare.json content. cutoff_hz None = no filter; window (s) as
    (start, end), None = the default (0 and the end of the push phase)."""
    run_dir, out_dir = Path(run_dir), Path(out_dir)
    td = test if isinstance(test, TestData) else load_test(test)
    res = load_run(run_dir)
    ds, summary = res.dataset, res.summary
    case_json = json.loads(ds.attrs.get("case_json", "{}"))
    notes = []
    if td.spec.test.synthetic:
        notes.append("the test data are SYNTHETIC (declared synthetic = true in the TEST.toml), not a measurement")
    if td.spec.test.case and td.spec.test.case != summary.get("case"):
        notes.append(f"the test is declared for case {td.spec.test.case!r}, the run is {summary.get('case')!r}")

    out = {
        "run": str(run_dir), "case": summary.get("case"), "test": str(td.path), "test_name": td.spec.test.name,
        "synthetic": td.spec.test.synthetic,
        "sign_convention": "error = measured - predicted; error_rel = error / predicted",
        "time_alignment": {"detonation_s": 0.0, "trigger_offset_s": td.trigger_offset_s,
                           "rule": "model time t = test time - trigger_offset; the model detonates at t = 0"},
        "filter": None, "window": None, "time_base": None, "pressure_reference": None,
        "traces": [], "trace_summary": None, "rates": [], "release_times": [], "arrivals": [], "notes": notes,
    }

    if td.traces:
        if "station_pressure" not in ds.variables:
            raise RunDataError(f"{run_dir}: the run has no station_pressure to compare traces with")
        out.update(_compare_traces(ds, summary, case_json, td, out_dir, cutoff_hz, order, window, notes))

    sectors = {s["name"]: s for s in summary.get("sectors", [])}
    for s in td.spec.sectors:
        pred = sectors.get(s.name)
        if pred is None:
            raise CompareError(f"{td.path}: key 'sectors.{s.name}': expected a sector of the run "
                               f"({', '.join(sectors)}); given {s.name!r}")
        if s.cg_velocity:
            out["rates"].append(measured_vs_predicted("cg_velocity_m_s", s.name, s.cg_velocity.value,
                                                      s.cg_velocity.uncertainty, pred["cg_velocity_m_s"]))
        if s.pitch_rate:
            out["rates"].append(measured_vs_predicted("pitch_rate_deg_s", s.name, math.degrees(s.pitch_rate.value),
                                                      math.degrees(s.pitch_rate.uncertainty),
                                                      pred["pitch_rate_deg_s"]))
        if s.release_time:
            out["release_times"].append(measured_vs_predicted("release_time_s", s.name, s.release_time.value,
                                                              s.release_time.uncertainty, pred["release_time_s"]))
    mean = td.spec.mean
    if mean is not None:
        m = summary.get("mean", {})
        if mean.cg_velocity:
            out["rates"].append(measured_vs_predicted("cg_velocity_m_s", "mean", mean.cg_velocity.value,
                                                      mean.cg_velocity.uncertainty, m["cg_velocity_m_s"]))
        if mean.pitch_rate:
            out["rates"].append(measured_vs_predicted("pitch_rate_deg_s", "mean", math.degrees(mean.pitch_rate.value),
                                                      math.degrees(mean.pitch_rate.uncertainty),
                                                      m["pitch_rate_deg_s"]))
    if td.spec.arrivals:
        heights = np.asarray(case_json["outputs"]["stations"], dtype=float)
        for i, a in enumerate(td.spec.arrivals):
            _station_index(heights, a.station, td.path, f"arrivals.{i}.station")
            pred = detonation_arrival(case_json, a.joint, a.station)
            entry = measured_vs_predicted("detonation_arrival_s", f"{a.joint}@{station_labels([a.station])[0]}",
                                          a.time.value, a.time.uncertainty, pred)
            out["arrivals"].append(entry)

    out_dir.mkdir(parents=True, exist_ok=True)
    write_text_atomic(out_dir / COMPARE_FILE, json.dumps(_finite(out), indent=2) + "\n")
    write_text_atomic(out_dir / TABLE_FILE, markdown(out))
    return out


def _compare_traces(ds, summary, case_json, td: TestData, out_dir, cutoff_hz, order, window, notes) -> dict:
    time = ds["time"].values
    p_amb = float(case_json.get("environment", {}).get("ambient_pressure", 0.0))
    heights = np.asarray(case_json["outputs"]["stations"], dtype=float)
    joints = [str(j) for j in ds["joint"].values]
    push = ds["phase"].values == 0 if "phase" in ds.variables else np.ones(time.size, bool)
    dt = float(np.median(np.diff(time[push]))) if push.sum() > 1 else float(np.median(np.diff(time)))
    t0 = 0.0 if window[0] is None else window[0]
    t1 = push_end_time(ds) if window[1] is None else window[1]
    # the window cannot reach beyond the data of either side
    t0 = max(t0, time[0], max(tr.time_s[0] for tr in td.traces))
    t1 = min(t1, time[-1], min(tr.time_s[-1] for tr in td.traces))
    if not t1 - t0 > 20 * dt:
        raise CompareError(f"{td.path}: key 'pressure.traces': expected traces overlapping the run's pulse window "
                           f"by at least {20 * dt * 1e3:g} ms; given an overlap of {max(t1 - t0, 0) * 1e3:g} ms")
    grid = t0 + dt * np.arange(int(math.floor((t1 - t0) / dt + 1e-9)) + 1)
    chamber = td.spec.pressure.chamber_pressure
    if chamber is not None and abs(chamber - p_amb) > max(1000.0, 0.1 * p_amb):
        notes.append(f"the test's chamber pressure {chamber:g} Pa differs from the run's ambient pressure "
                     f"{p_amb:g} Pa; gauge pressures are taken against the run's")

    entries, series = [], []
    for i, tr in enumerate(td.traces):
        if tr.joint not in joints:
            raise CompareError(f"{td.path}: key 'pressure.traces.{i}.joint': expected a joint of the run "
                               f"({', '.join(joints)}); given {tr.joint!r}")
        k = _station_index(heights, tr.station_m, td.path, f"pressure.traces.{i}.station")
        pred = ds["station_pressure"].values[:, joints.index(tr.joint), k] - p_amb
        meas_t, meas = uniform(tr.time_s, tr.pressure_abs_Pa - p_amb)
        if cutoff_hz is None:
            p_grid = np.interp(grid, time, pred)
        else:
            # both traces through the same filter at the same (the measured) sampling, then onto the grid
            if cutoff_hz >= 0.8 * 0.5 / float(meas_t[1] - meas_t[0]):
                nyq = 0.5 / float(meas_t[1] - meas_t[0])
                raise CompareError(f"--lowpass: expected a cutoff below {0.8 * nyq:g} Hz (0.8 x the Nyquist frequency "
                                   f"of {td.path.name} pressure.traces.{i}); given {cutoff_hz:g} Hz")
            meas = lowpass(meas_t, meas, cutoff_hz, order)
            p_grid = np.interp(grid, meas_t, lowpass(meas_t, np.interp(meas_t, time, pred), cutoff_hz, order))
        m_grid = np.interp(grid, meas_t, meas)
        metrics = pulse_metrics(grid, m_grid, p_grid)
        entries.append({"joint": tr.joint, "station_in": float(station_labels([heights[k]])[0]), "label": tr.label,
                        "source": tr.source, **metrics})
        series.append((tr, m_grid, p_grid))

    def med(key):
        return float(np.nanmedian([e[key] for e in entries]))

    trace_summary = {"traces": len(entries), "median_arrival_shift_s": med("arrival_shift_s"),
                     "median_delay_s": med("delay_s"), "median_gain": med("gain"),
                     "median_peak_error_rel": med("peak_error_rel"),
                     "max_abs_peak_error_rel": float(np.nanmax([abs(e["peak_error_rel"]) for e in entries])),
                     "min_correlation": float(np.nanmin([e["correlation"] for e in entries]))}
    overlay = overlay_figure(grid, series, joints, summary.get("case", ""), td.spec.test.name,
                             td.spec.test.synthetic, cutoff_hz, order, out_dir / OVERLAY_FILE)
    return {
        "filter": None if cutoff_hz is None else {
            "type": "Butterworth low-pass, zero-phase (scipy.signal.butter(output='sos') + sosfiltfilt)",
            "order": order, "cutoff_hz": cutoff_hz,
            "applied_to": "measured and predicted alike, at the measured sampling, before resampling"},
        "window": {"start_s": float(grid[0]), "end_s": float(grid[-1]),
                   "rule": "given, or detonation (t = 0) to the end of the push phase, within the data of both"},
        "time_base": {"dt_s": dt, "samples": int(grid.size),
                      "rule": "the run's push-phase output interval; linear interpolation"},
        "pressure_reference": {"metrics_on": "gauge pressure = absolute - the run's ambient pressure",
                               "run_ambient_Pa": p_amb, "test_kind": td.spec.pressure.kind,
                               "test_chamber_Pa": chamber,
                               "arrival_rule": f"first rise through {ARRIVAL_FRACTION:g} x the trace's own peak"},
        "traces": entries, "trace_summary": trace_summary, "overlay": overlay.name,
    }


def overlay_figure(t, series, joints, case, test_name, synthetic, cutoff_hz, order, path: Path) -> Path:
    """Paper Fig 5/6 form: a panel per joint, measured (dashed, on top) over predicted (solid) at each
    station, gauge pressure (bar) vs time (ms); written atomically as PNG."""
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    used = [j for j in joints if any(tr.joint == j for tr, _, _ in series)]
    fig, axes = plt.subplots(len(used), 1, figsize=(8, 2.6 * len(used) + 1.0), sharex=True, squeeze=False)
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for ax, j in zip(axes[:, 0], used):
        for n, (tr, m, p) in enumerate([s for s in series if s[0].joint == j]):
            c = colors[n % len(colors)]
            st = tr.label.split("@")[1]
            ax.plot(1e3 * t, p / 1e5, color=c, lw=1.6, label=f"{st} in predicted")
            ax.plot(1e3 * t, m / 1e5, color=c, lw=1.0, ls="--", zorder=3, label=f"{st} in measured")
        ax.set_ylabel("gauge pressure (bar)")
        ax.set_title(f"joint {j}", fontsize=10)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="upper right", ncol=2)
    axes[-1, 0].set_xlabel("time after detonation (ms)")
    filt = "no filter" if cutoff_hz is None else f"both low-passed: Butterworth order {order}, {cutoff_hz:g} Hz, zero-phase"
    fig.suptitle(f"Bellows pressure: {test_name}{' (SYNTHETIC test data)' if synthetic else ''} on {case}\n"
                 f"measured dashed, predicted solid; {filt}", fontsize=10)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.stem + ".tmp.png")
    fig.savefig(tmp, dpi=110, bbox_inches="tight", metadata={"Software": None})
    plt.close(fig)
    tmp.replace(path)
    return path


# ----------------------------------------------------------------------------------------------
# Output files


def _finite(obj):
    """NaN/inf → None, so compare.json is strict JSON."""
    if isinstance(obj, dict):
        return {k: _finite(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_finite(v) for v in obj]
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def _fmt(x, spec: str, scale: float = 1.0) -> str:
    return "—" if x is None or (isinstance(x, float) and not math.isfinite(x)) else format(x * scale, spec)


def markdown(c: dict) -> str:
    """compare.json as Markdown tables (traces, rates and release times, arrival times)."""
    lines = [f"# {c['test_name']} against run {c['case']}", ""]
    if c.get("synthetic"):
        lines += ["**SYNTHETIC test data** (not a measurement).", ""]
    lines += [f"Sign convention: {c['sign_convention']}. Time: {c['time_alignment']['rule']} "
              f"(trigger offset {c['time_alignment']['trigger_offset_s'] * 1e3:g} ms).", ""]
    if c.get("traces"):
        f = c["filter"]
        w = c["window"]
        lines += [f"Pulse window {w['start_s'] * 1e3:.3f}–{w['end_s'] * 1e3:.3f} ms on a {c['time_base']['dt_s'] * 1e6:g} "
                  f"µs time base; filter: " + ("none" if f is None else
                                               f"{f['type']}, order {f['order']}, {f['cutoff_hz']:g} Hz") + ".", "",
                  "| trace | peak meas. bar | peak pred. bar | peak err. % | peak shift ms | arrival shift ms "
                  "| RMS err. bar | impulse err. % | corr. | delay ms | gain |",
                  "|---|---|---|---|---|---|---|---|---|---|---|"]
        for e in c["traces"]:
            lines.append(f"| {e['label']} | {_fmt(e['peak_measured_Pa'], '.2f', 1e-5)} | "
                         f"{_fmt(e['peak_predicted_Pa'], '.2f', 1e-5)} | {_fmt(e['peak_error_rel'], '+.1f', 100)} | "
                         f"{_fmt(e['time_of_peak_shift_s'], '+.3f', 1e3)} | {_fmt(e['arrival_shift_s'], '+.3f', 1e3)} | "
                         f"{_fmt(e['rms_error_Pa'], '.2f', 1e-5)} | {_fmt(e['impulse_error_rel'], '+.1f', 100)} | "
                         f"{_fmt(e['correlation'], '.3f')} | {_fmt(e['delay_s'], '+.3f', 1e3)} | "
                         f"{_fmt(e['gain'], '.3f')} |")
        lines.append("")
    rows = c.get("rates", []) + c.get("release_times", []) + c.get("arrivals", [])
    if rows:
        lines += [f"| quantity | of | measured | ± (1σ) | predicted | error | error % | z | within {K_AGREE:g}σ |",
                  "|---|---|---|---|---|---|---|---|---|"]
        for r in rows:
            is_time = r["quantity"] in ("release_time_s", "detonation_arrival_s")
            scale, spec = (1e3, ".3f") if is_time else (1.0, ".3f")
            name = r["quantity"][:-2] + "_ms" if is_time else r["quantity"]
            lines.append(f"| {name} | {r['of']} | {_fmt(r['measured'], spec, scale)} | "
                         f"{_fmt(r['uncertainty'], spec, scale)} | {_fmt(r['predicted'], spec, scale)} | "
                         f"{_fmt(r['error'], '+' + spec, scale)} | {_fmt(r['error_rel'], '+.1f', 100)} | "
                         f"{_fmt(r['z'], '+.2f')} | {'yes' if r['agrees'] else 'no'} |")
        lines.append("")
    for n in c.get("notes", []):
        lines.append(f"* {n}")
    return "\n".join(lines).rstrip() + "\n"
