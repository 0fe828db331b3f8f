"""Monte Carlo dispersion studies on dask.distributed: resumable, one Parquet row per finished run,
statistics (stats.json), a Markdown report and plots.

    plfsep study montecarlo CASE -n N [--seed S] [--workers W | --scheduler ADDRESS]
                            [--dispersions FILE] [--set k=v ...] --out DIR

Layout of DIR::

    study.json          what the study is (case, overrides, seed, dispersions); a resumed study must match
    case.toml           the base case (with the --set overrides) as resolved when the study started; every
                        run is this snapshot plus its sampled overrides
    runs/run-000017.parquet   one row per finished run, written atomically as soon as the run finishes
    results.parquet     all finished runs with index < N, sorted by index (rewritten at the end and on
                        interrupt)
    stats.json, report.md, plots/*.png   statistics of the finished runs

How the work is shared: the client (this process) loads the base case and the dispersions, builds the
sector modal model ONCE and scatters it to every worker (broadcast); for each pending run it draws the
sample of run i from `default_rng([seed, i])` (plfsep_mb.studies.dispersions), validates the perturbed case
with load_case on DIR/case.toml (same checks as `--set`), and submits (case, modal future, mass scale,
c.g. offset) to the cluster. Only a small window of runs is in flight, so an interrupt wastes little
work and the client's memory does not grow with N. Results come back to the client, which writes the
Parquet rows: workers need no shared file system, so any dask cluster works (`dask scheduler` +
`dask worker ADDR`).

A run that raises is recorded with its error text (status "failed"); the study goes on. Running the
same command again skips every finished index (`retry_failed=True` re-runs the failed ones).
The table is a pure function of (case, overrides, dispersions, seed, N) except the columns in
NONDETERMINISTIC_COLUMNS (wall time, worker address).
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import math
import os
import signal
import sys
import time
import traceback
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np

from plfsep_mb.inputs.case import Case, CaseError, case_to_dict, load_case
from plfsep_mb.studies.dispersions import Dispersions, Sample, load_dispersions, locate_dispersions
from plfsep_mb.physics.geometry import SECTORS

#: columns that depend on the machine and the scheduling, not on the inputs
NONDETERMINISTIC_COLUMNS = ("wall_s", "cpu_s", "worker")

#: the statistics reported: column -> (label, unit)
STAT_OUTPUTS = {
    "cg_velocity_m_s": ("mean c.g. velocity", "m/s"),
    **{f"cg_velocity_m_s_{s}": (f"c.g. velocity {s}", "m/s") for s in SECTORS},
    "pitch_rate_deg_s": ("mean pitch rate", "deg/s"),
    **{f"pitch_rate_deg_s_{s}": (f"pitch rate {s}", "deg/s") for s in SECTORS},
    "radial_velocity_m_s": ("mean radial velocity", "m/s"),
    "min_clearance_m": ("min clearance", "m"),
    "release_time_s": ("last release time", "s"),
    "peak_pressure_bar": ("peak bellows pressure", "bar"),
    "wall_s": ("wall time per run", "s"),
    "cpu_s": ("CPU time per run", "s"),
}
#: the outputs ranked by sensitivity
SENSITIVITY_OUTPUTS = ("cg_velocity_m_s", "pitch_rate_deg_s", "min_clearance_m")

WILSON_Z95 = 1.959963984540054  # two-sided 95 % normal quantile


class StudyError(CaseError):
    """A study that cannot run as asked (e.g. DIR holds a different study). A CaseError, so that
    plfsep_mb.cli.main maps it to exit code 2 (also under `python -m plfsep_mb.cli`, where the cli
    module is loaded twice and its UsageError class is not the one main() catches)."""


RunFn = Callable[[Case, Any, tuple, tuple], dict]


# ----------------------------------------------------------------------------------------------
# The per-run functions (executed on the workers)


def coupled_summary(case: Case, modal, sector_mass_scale, sector_cg_offset) -> dict:
    """The real run: plfsep_mb.run.runner.run_case with the shared modal model → its summary dict."""
    from plfsep_mb.run.runner import run_case

    return run_case(case, None, modal=modal, sector_mass_scale=sector_mass_scale,
                    sector_cg_offset=sector_cg_offset).summary


def surrogate_summary(case: Case, modal, sector_mass_scale, sector_cg_offset) -> dict:
    """A cheap analytic stand-in for run_case (tests, dry runs of a cluster): a summary with the
    layout of DESIGN 4 whose numbers depend smoothly on the sampled inputs (impulse ~ core load x
    bellows width x vent area / rivet strength, shared by mass; pitch from the axial c.g. shift;
    clearance falling with pitch). Not physics: only for exercising the study machinery."""
    j = case.joint
    drive = (j.charge.core_load / 2.13e-3) * (j.bellows.width / 0.03) * (j.inner_vent_diameter / 3e-3) \
        * (j.outer_vent_diameter / 3e-3) ** 0.5 * (2.0 / (1.0 + case.gas.heat_transfer_multiplier)) ** 0.05
    drive /= j.rivets.strength_scale ** 0.3
    delays = np.array([d.delay for d in case.detonators])
    sectors = []
    for k, name in enumerate(SECTORS):
        mass = float(sector_mass_scale[k])
        v = 7.9 * drive / math.sqrt(mass)
        dz = float(sector_cg_offset[k][2])
        pitch = 9.2 * drive / mass * (1.0 - 4.0 * dz) + 2e4 * float(np.ptp(delays))
        sectors.append({"name": name, "cg_velocity_m_s": v, "radial_velocity_m_s": 0.999 * v,
                        "pitch_rate_deg_s": pitch, "yaw_rate_deg_s": 0.0, "roll_rate_deg_s": 0.0,
                        "release_time_s": 2.76e-3 / drive + float(delays.max())})
    pitch_mean = float(np.mean([s["pitch_rate_deg_s"] for s in sectors]))
    min_m = 0.30 - 0.02 * (pitch_mean - 9.2)
    req = case.vehicle.required_clearance
    return {
        "case": case.name, "strands": j.charge.strands, "sectors": sectors,
        "mean": {"cg_velocity_m_s": float(np.mean([s["cg_velocity_m_s"] for s in sectors])),
                 "pitch_rate_deg_s": pitch_mean},
        "peak_pressure_bar": {"J1@0": 42.9 * drive, "J1@653": 31.7 * drive},
        "clearance": {"min_m": min_m, "time_s": 1.2, "sector": "S1", "body": "payload", "required_m": req,
                      "recontact": bool(min_m < req), "verdict": "recontact" if min_m < req else "clear"},
        "solver": {"dt_s": case.solver.dt, "steps": 0, "wall_s": 0.0},
        "status": "complete",
    }


def _run_task(index: int, case: Case, modal, sector_mass_scale, sector_cg_offset, run_fn: RunFn) -> dict:
    """Worker side: run one sample; an exception becomes a value (recorded, never retried by dask)."""
    t0, c0 = time.perf_counter(), time.process_time()
    out: dict = {"index": index, "summary": None, "error": None}
    try:
        out["summary"] = run_fn(case, modal, sector_mass_scale, sector_cg_offset)
    except Exception as exc:  # any failure of the physics is a result of the study, not a crash
        tail = traceback.format_exception(exc)[-3:]
        out["error"] = f"{type(exc).__name__}: {exc}"[:2000] + " | " + "".join(tail).strip()[-1000:]
    out["wall_s"] = time.perf_counter() - t0
    # CPU time is the cost of a run whatever else shares the machine; wall time is what a study waits
    out["cpu_s"] = time.process_time() - c0
    try:
        from distributed import get_worker

        out["worker"] = get_worker().address
    except (ImportError, ValueError):
        out["worker"] = ""
    return out


# ----------------------------------------------------------------------------------------------
# Rows and the Parquet layout


def _schema(disp: Dispersions):
    import pyarrow as pa

    cols = [("index", pa.int64()), ("status", pa.string()), ("error", pa.string())]
    cols += [(c, pa.float64()) for c in disp.columns]
    for name in ("cg_velocity_m_s", "radial_velocity_m_s", "pitch_rate_deg_s", "release_time_s"):
        cols.append((name, pa.float64()))
        cols += [(f"{name}_{s}", pa.float64()) for s in SECTORS]
    cols += [("min_clearance_m", pa.float64()), ("clearance_time_s", pa.float64()),
             ("clearance_sector", pa.string()), ("clearance_body", pa.string()),
             ("required_clearance_m", pa.float64()), ("recontact", pa.bool_()),
             ("clearance_verdict", pa.string()),
             ("released", pa.bool_()), ("push_end_s", pa.float64()), ("peak_pressure_bar", pa.float64()),
             ("wall_s", pa.float64()), ("cpu_s", pa.float64()), ("worker", pa.string())]
    return pa.schema(cols)


def _f(x) -> float | None:
    return None if x is None else float(x)


def summary_row(index: int, sample: Sample | None, summary: dict | None, error: str | None,
                wall_s: float | None = None, worker: str = "", cpu_s: float | None = None) -> dict:
    """One table row: sampled inputs + the summary values of a run (None where unavailable)."""
    row: dict = {"index": int(index), "status": "ok" if error is None else "failed", "error": error,
                 "wall_s": _f(wall_s), "cpu_s": _f(cpu_s), "worker": worker}
    if sample is not None:
        row.update(sample.values)
    if summary is None:
        return row
    sectors = summary.get("sectors", [])
    for name in ("cg_velocity_m_s", "radial_velocity_m_s", "pitch_rate_deg_s", "release_time_s"):
        for s in sectors:
            row[f"{name}_{s['name']}"] = _f(s.get(name))
    row["cg_velocity_m_s"] = _f(summary["mean"]["cg_velocity_m_s"])
    row["pitch_rate_deg_s"] = _f(summary["mean"]["pitch_rate_deg_s"])
    radial = [s["radial_velocity_m_s"] for s in sectors]
    row["radial_velocity_m_s"] = float(np.mean(radial)) if radial else None
    releases = [s.get("release_time_s") for s in sectors]
    # the fairing is gone when its last sector is released (None: some sector never released)
    row["release_time_s"] = None if (not releases or None in releases) else float(max(releases))
    c = summary.get("clearance") or {}
    row["min_clearance_m"] = _f(c.get("min_m"))
    row["clearance_time_s"] = _f(c.get("time_s"))
    row["clearance_sector"] = c.get("sector")
    row["clearance_body"] = c.get("body")
    row["required_clearance_m"] = _f(c.get("required_m"))
    row["recontact"] = None if c.get("recontact") is None else bool(c["recontact"])
    # three-valued (DESIGN 4); summaries from before the verdict existed: from the boolean
    row["clearance_verdict"] = c.get("verdict") or (None if c.get("recontact") is None
                                                    else "recontact" if c["recontact"] else "clear")
    row["released"] = None if summary.get("released") is None else bool(summary["released"])
    row["push_end_s"] = _f(summary.get("push_end_s"))
    peaks = list((summary.get("peak_pressure_bar") or {}).values())
    row["peak_pressure_bar"] = float(max(peaks)) if peaks else None
    return row


def _write_atomic(table, path: Path) -> None:
    """Write a Parquet file so that an interrupt never leaves a half-written one under `path`."""
    import pyarrow.parquet as pq

    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    pq.write_table(table, tmp)
    os.replace(tmp, path)


def run_file(out: Path, index: int) -> Path:
    """Path of the Parquet row of run `index`."""
    return Path(out) / "runs" / f"run-{index:06d}.parquet"


def read_runs(out: Path, schema=None):
    """All rows in DIR/runs as one pyarrow Table sorted by index (empty table if none). A row file
    that does not read back as the one row of its run (truncated by a crash of the machine, or
    overwritten) is moved aside as `<name>.corrupt` with a note on stderr, so that its run is pending
    again and is redone."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    files = sorted((Path(out) / "runs").glob("run-*.parquet"))
    tables = []
    for f in files:
        try:
            t = pq.read_table(f)
            if t.num_rows != 1 or t["index"].to_pylist() != [int(f.stem.split("-")[1])]:
                raise ValueError(f"expected the one row of run {f.stem}; given {t.num_rows} row(s)")
        except (OSError, ValueError, KeyError, pa.ArrowException) as exc:
            os.replace(f, f.with_name(f.name + ".corrupt"))
            print(f"warning: {f}: unreadable row file ({type(exc).__name__}: {exc}); moved aside as "
                  f"{f.name}.corrupt, the run will be redone", file=sys.stderr)
            continue
        tables.append(t)
    if not tables:
        return schema.empty_table() if schema is not None else pa.table({"index": pa.array([], pa.int64())})
    if schema is not None:
        tables = [t.select(schema.names).cast(schema) if set(schema.names) <= set(t.column_names) else t
                  for t in tables]
    table = pa.concat_tables(tables, promote_options="default")
    return table.sort_by("index")


def consolidate(out: Path, n: int, schema=None):
    """Rewrite DIR/results.parquet from DIR/runs (rows with index < n); returns the table."""
    import pyarrow.compute as pc

    table = read_runs(out, schema)
    table = table.filter(pc.less(table["index"], n))
    _write_atomic(table, Path(out) / "results.parquet")
    return table


def comparable(table):
    """The table without NONDETERMINISTIC_COLUMNS (what must be identical across reruns)."""
    return table.drop_columns([c for c in NONDETERMINISTIC_COLUMNS if c in table.column_names])


# ----------------------------------------------------------------------------------------------
# Statistics


def wilson_interval(k: int, n: int, z: float = WILSON_Z95) -> tuple[float, float]:
    """Wilson score interval for a binomial proportion k/n (Wilson 1927, JASA 22:209; recommended by
    Agresti & Coull 1998, Am. Stat. 52:119): well-behaved at k = 0 or n, unlike the Wald interval."""
    if n <= 0:
        return (0.0, 1.0)
    p = k / n
    denom = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z / denom * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    # the closed form is exactly 0 at k = 0 and 1 at k = n; clamp the round-off
    lo = 0.0 if k == 0 else max(0.0, centre - half)
    hi = 1.0 if k == n else min(1.0, centre + half)
    return (lo, hi)


def describe(values) -> dict | None:
    """n, mean, sample std, min, max and the 0.135 / 99.865 percentiles (the ±3-sigma-equivalent
    tails; numpy's linear interpolation) of the finite values; None if there are none."""
    x = np.asarray([v for v in values if v is not None], dtype=float)
    x = x[np.isfinite(x)]
    if x.size == 0:
        return None
    lo, hi = np.percentile(x, [0.135, 99.865])
    return {"n": int(x.size), "mean": float(x.mean()), "std": float(x.std(ddof=1)) if x.size > 1 else 0.0,
            "min": float(x.min()), "max": float(x.max()), "p0.135": float(lo), "p99.865": float(hi)}


def spearman_ranking(inputs: dict[str, np.ndarray], output: np.ndarray) -> list[dict]:
    """Spearman rank correlation (scipy.stats.spearmanr) of each input with `output`, sorted by |rho|
    (largest first); inputs or outputs that are constant or have < 3 finite pairs are skipped."""
    from scipy.stats import spearmanr

    out = []
    y = np.asarray(output, dtype=float)
    for name, x in inputs.items():
        x = np.asarray(x, dtype=float)
        ok = np.isfinite(x) & np.isfinite(y)
        if ok.sum() < 3 or np.ptp(x[ok]) == 0 or np.ptp(y[ok]) == 0:
            continue
        res = spearmanr(x[ok], y[ok])
        out.append({"parameter": name, "rho": float(res.statistic), "p_value": float(res.pvalue),
                    "n": int(ok.sum())})
    out.sort(key=lambda d: -abs(d["rho"]))
    return out


def _column(table, name) -> np.ndarray:
    return np.array([np.nan if v is None else v for v in table[name].to_pylist()], dtype=float)


def compute_stats(table, disp: Dispersions, meta: dict) -> dict:
    """stats.json content from the results table."""
    import pyarrow.compute as pc

    ok = table.filter(pc.equal(table["status"], "ok"))
    failed = table.filter(pc.equal(table["status"], "failed"))
    outputs = {}
    for col, (label, unit) in STAT_OUTPUTS.items():
        d = describe(ok[col].to_pylist()) if col in ok.column_names else None
        outputs[col] = None if d is None else {"label": label, "unit": unit, **d}
    col = "clearance_verdict" if "clearance_verdict" in ok.column_names else "recontact"
    verdicts = [v if isinstance(v, str) or v is None else ("recontact" if v else "clear") for v in ok[col].to_pylist()]
    verdicts = [v for v in verdicts if v is not None]
    if verdicts:
        # undetermined runs are never counted as clear: the point estimate counts only the certified
        # recontacts, the upper Wilson bound counts the undetermined as recontacts
        k, u, n = verdicts.count("recontact"), verdicts.count("undetermined"), len(verdicts)
        lo, _ = wilson_interval(k, n)
        _, hi = wilson_interval(k + u, n)
        p_rec = {"k": k, "n": n, "undetermined": u, "clear": verdicts.count("clear"), "p": k / n,
                 "p_upper": (k + u) / n, "wilson95": [lo, hi]}
    else:
        p_rec = {"k": None, "n": 0, "p": None, "wilson95": None,
                 "note": "no clearance verdict in the summaries (clearance not computed)"}
    inputs = {c: _column(ok, c) for c in disp.columns}
    sens = {}
    for col in SENSITIVITY_OUTPUTS:
        y = _column(ok, col)
        sens[col] = spearman_ranking(inputs, y) if np.isfinite(y).sum() >= 3 else []
    return {
        **meta,
        "n_rows": table.num_rows, "n_ok": ok.num_rows, "n_failed": failed.num_rows,
        "outputs": outputs, "p_recontact": p_rec,
        "sensitivity": sens,
        "parameters": {c: {"unit": u} for c, u in disp.columns.items()},
        "failed": [{"index": i, "error": e} for i, e in zip(failed["index"].to_pylist(),
                                                             failed["error"].to_pylist())],
    }


# ----------------------------------------------------------------------------------------------
# Plots and report


def _param_axis(name: str, unit: str, x: np.ndarray) -> tuple[np.ndarray, str]:
    """A readable scale for a sampled perturbation: % of nominal, us, mm."""
    label = name.removeprefix("p.")
    if unit == "1":
        return 100 * x, f"{label} (% of nominal)"
    if unit == "s":
        return 1e6 * x, f"{label} offset (us)"
    if unit == "m":
        return 1e3 * x, f"{label} offset (mm)"
    return x, f"{label} offset ({unit})"


def make_plots(table, stats: dict, out: Path, top: int = 3) -> list[Path]:
    """Histograms of velocity, pitch rate and min clearance; scatter of the min clearance (or, without
    clearance, the velocity) against its `top` most rank-correlated parameters. PNGs in DIR/plots."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import pyarrow.compute as pc

    ok = table.filter(pc.equal(table["status"], "ok"))
    pdir = Path(out) / "plots"
    pdir.mkdir(parents=True, exist_ok=True)
    written = []
    n = ok.num_rows
    for col, scale, unit in (("cg_velocity_m_s", 1, "m/s"), ("pitch_rate_deg_s", 1, "deg/s"),
                             ("min_clearance_m", 1e3, "mm")):
        y = _column(ok, col) * scale
        y = y[np.isfinite(y)]
        if y.size == 0:
            continue
        fig, ax = plt.subplots(figsize=(6, 4))
        ax.hist(y, bins=max(5, min(40, int(2 * math.sqrt(y.size)))), color="tab:blue", edgecolor="white")
        ax.set_xlabel(f"{STAT_OUTPUTS[col][0]} ({unit})")
        ax.set_ylabel("runs")
        if col == "min_clearance_m":
            req = _column(ok, "required_clearance_m")
            if np.isfinite(req).any():
                ax.axvline(1e3 * np.nanmax(req), color="tab:red", ls="--", label="required")
                ax.legend()
        ax.set_title(f"{stats['case_name']}: {STAT_OUTPUTS[col][0]} ({y.size} of {n} runs)")
        fig.tight_layout()
        path = pdir / f"hist_{col}.png"
        fig.savefig(path, dpi=110)
        plt.close(fig)
        written.append(path)
    target = "min_clearance_m" if stats["sensitivity"].get("min_clearance_m") else "cg_velocity_m_s"
    yscale, yunit = (1e3, "mm") if target == "min_clearance_m" else (1, "m/s")
    y = _column(ok, target) * yscale
    for rank, item in enumerate(stats["sensitivity"].get(target, [])[:top], start=1):
        name = item["parameter"]
        x, xlabel = _param_axis(name, stats["parameters"][name]["unit"], _column(ok, name))
        fig, ax = plt.subplots(figsize=(6, 4))
        ax.scatter(x, y, s=14, color="tab:blue")
        if target == "min_clearance_m":
            req = _column(ok, "required_clearance_m")
            if np.isfinite(req).any():
                ax.axhline(1e3 * np.nanmax(req), color="tab:red", ls="--", label="required")
                ax.legend()
        ax.set_xlabel(xlabel)
        ax.set_ylabel(f"{STAT_OUTPUTS[target][0]} ({yunit})")
        ax.set_title(f"{STAT_OUTPUTS[target][0]} vs {name.removeprefix('p.')} "
                     f"(Spearman rho = {item['rho']:+.2f})", fontsize=10)
        fig.tight_layout()
        path = pdir / f"scatter_{target}_{rank}.png"
        fig.savefig(path, dpi=110)
        plt.close(fig)
        written.append(path)
    return written


def _fmt(x: float | None, scale: float = 1.0, digits: int = 4) -> str:
    return "–" if x is None else f"{x * scale:.{digits}g}"


def write_report(stats: dict, plots: list[Path], out: Path, top: int = 8) -> Path:
    """DIR/report.md: inputs, statistics, p_recontact, sensitivity ranking, figures, failures."""
    sets = ", ".join(f"`{o}`" for o in stats["overrides"]) or "none"
    lines = [f"# Monte Carlo study: {stats['case_name']}", "",
             f"- case `{stats['case']}` with overrides {sets}",
             f"- dispersions `{stats['dispersions']}`; seed {stats['seed']}; N = {stats['n']} requested, "
             f"{stats['n_rows']} finished ({stats['n_ok']} ok, {stats['n_failed']} failed)",
             "- run i draws from `numpy.random.default_rng([seed, i])`; percentiles by linear interpolation "
             "(with N < ~740 the 0.135/99.865 % points are close to the min/max)", "",
             "## Outputs", "",
             "| output | unit | n | mean | σ | min | max | P0.135 | P99.865 |",
             "|---|---|---:|---:|---:|---:|---:|---:|---:|"]
    for col, d in stats["outputs"].items():
        if d is None:
            lines.append(f"| {STAT_OUTPUTS[col][0]} | {STAT_OUTPUTS[col][1]} | 0 |" + " – |" * 6)
            continue
        lines.append(f"| {d['label']} | {d['unit']} | {d['n']} | " + " | ".join(
            _fmt(d[k]) for k in ("mean", "std", "min", "max", "p0.135", "p99.865")) + " |")
    p = stats["p_recontact"]
    lines += ["", "## Recontact", ""]
    if p["p"] is None:
        lines.append(f"p_recontact: not available ({p.get('note', '')}).")
    else:
        lo, hi = p["wilson95"]
        lines.append(f"p_recontact = {p['k']}/{p['n']} = {p['p']:.4f} ({p.get('clear', '?')} clear, "
                     f"{p.get('undetermined', 0)} undetermined, counted as recontact in the upper bound: "
                     f"{p.get('p_upper', p['p']):.4f}); 95 % Wilson interval [{lo:.4f}, {hi:.4f}] "
                     f"(Wilson 1927; Agresti & Coull 1998; lower from the recontacts, upper from recontacts + "
                     f"undetermined).")
    lines += ["", "## Sensitivity (Spearman rank correlation)", ""]
    n_ok = stats["n_ok"]
    if n_ok > 3:
        lines.append(f"With {n_ok} runs, |rho| above ≈ {1.96 / math.sqrt(n_ok - 1):.2f} is significant at "
                     "the 5 % level (one parameter at a time; with many parameters some cross it by "
                     "chance).")
    for col in SENSITIVITY_OUTPUTS:
        ranking = stats["sensitivity"].get(col) or []
        lines += ["", f"### {STAT_OUTPUTS[col][0]}", ""]
        if not ranking:
            lines.append("not available (fewer than 3 finite values)")
            continue
        lines += ["| rank | parameter | rho | p-value |", "|---:|---|---:|---:|"]
        for r, item in enumerate(ranking[:top], start=1):
            lines.append(f"| {r} | {item['parameter'].removeprefix('p.')} | {item['rho']:+.3f} | "
                         f"{item['p_value']:.3g} |")
    lines += ["", "## Cost", ""]
    wall, cpu, sess = stats["outputs"].get("wall_s"), stats["outputs"].get("cpu_s"), stats.get("session", {})
    if wall is not None:
        lines.append(f"Wall time per run {wall['mean']:.1f} s (σ {wall['std']:.1f} s)" +
                     (f", CPU time per run {cpu['mean']:.1f} s" if cpu is not None else "") + ".")
    if sess.get("ran"):
        lines.append(f"This session: {sess['ran']} runs on {sess['workers']} workers in "
                     f"{sess['elapsed_s']:.0f} s ({sess['elapsed_s'] / sess['ran']:.1f} s per run of elapsed "
                     "time, cluster start "
                     "and modal model included).")
    if plots:
        lines += ["", "## Figures", ""]
        lines += [f"![{p.stem}](plots/{p.name})" for p in plots]
    if stats["failed"]:
        lines += ["", "## Failed runs", "", "| index | error |", "|---:|---|"]
        lines += [f"| {f['index']} | {str(f['error']).splitlines()[0][:300].replace('|', '/')} |"
                  for f in stats["failed"]]
    path = Path(out) / "report.md"
    path.write_text("\n".join(lines) + "\n")
    return path


# ----------------------------------------------------------------------------------------------
# The study


@dataclass
class StudyOutcome:
    """What a call of run_study did: the table (index < n), stats, and this session's counts."""

    out: Path
    table: Any
    stats: dict
    ran: int = 0
    failed: int = 0
    skipped: int = 0
    elapsed_s: float = 0.0
    workers: int = 0
    files: list[Path] = field(default_factory=list)


def case_snapshot_toml(case: Case) -> str:
    """The validated case as TOML that load_case reads back to the same Case: every quantity written
    as its SI float (repr, exact) with its SI unit (a conversion factor of 1). A study runs from this
    snapshot, so an edit of the case file during a long study cannot mix two cases in one table."""
    from plfsep_mb.inputs.case import field_units

    units = field_units()

    def value(key: str, v) -> str:
        unit = units.get(key)
        if isinstance(v, list):
            return "[" + ", ".join(value(key, x) for x in v) + "]"
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, str):
            return json.dumps(v)  # a JSON string is a valid TOML basic string
        if unit is not None:
            return json.dumps(f"{float(v)!r} {unit}")
        return repr(v)

    def table(prefix: str, data: dict, header: str | None, lines: list[str]) -> None:
        scalars = {k: v for k, v in data.items() if not isinstance(v, dict)
                   and not (isinstance(v, list) and v and isinstance(v[0], dict))}
        if header:
            lines += ["", header]
        lines += [f"{k} = {value(prefix + k, v)}" for k, v in scalars.items() if v is not None]
        for k, v in data.items():
            if isinstance(v, dict):
                table(f"{prefix}{k}.", v, f"[{prefix}{k}]", lines)
            elif isinstance(v, list) and v and isinstance(v[0], dict):
                for item in v:
                    table(f"{prefix}{k}.*.", item, f"[[{prefix}{k}]]", lines)

    lines = [f"# snapshot of case {case.name!r} in SI, written by plfsep_mb.studies.montecarlo"]
    table("", case_to_dict(case), None, lines)
    return "\n".join(lines) + "\n"


def _identity(case_spec: str, overrides: tuple[str, ...], base: Case, disp_path: Path, seed: int) -> dict:
    """What makes two invocations the same study (N aside: extending N is a resume)."""
    case_hash = hashlib.sha256(json.dumps(case_to_dict(base), sort_keys=True).encode()).hexdigest()
    disp_hash = hashlib.sha256(disp_path.read_bytes()).hexdigest()
    return {"case": case_spec, "case_name": base.name, "overrides": list(overrides), "seed": int(seed),
            "dispersions": str(disp_path), "case_sha256": case_hash, "dispersions_sha256": disp_hash}


def _check_identity(out: Path, ident: dict) -> None:
    """Refuse to resume into DIR a study with other inputs (its rows would mix two studies)."""
    path = out / "study.json"
    if not path.is_file():
        return
    old = json.loads(path.read_text())
    for key, what, shown in (("seed", "seed", "seed"), ("case_sha256", "resolved case", "case"),
                             ("dispersions_sha256", "dispersion file content", "dispersions")):
        if old.get(key) != ident[key]:
            raise StudyError(f"{out}: expected the same {what} as the study already in this directory "
                             f"(to resume it: {shown} {old.get(shown)!r}, overrides {old.get('overrides')}); "
                             f"given a different one ({shown} {ident[shown]!r}, overrides "
                             f"{ident['overrides']}); use another --out")


@contextlib.contextmanager
def _sigint_ignored():
    """Ignore SIGINT inside the block (no-op outside the main thread, where signals cannot be set)."""
    try:
        previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    except ValueError:
        yield
        return
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


def _open_client(workers: int | None, scheduler: str | None, processes: bool):
    """(client, cluster or None): a LocalCluster of `workers` single-threaded processes, or a client of
    an existing scheduler."""
    import logging

    from distributed import Client, LocalCluster

    if scheduler:
        try:
            return Client(scheduler, timeout="20s"), None
        except (OSError, TimeoutError) as exc:
            raise StudyError(f"--scheduler: expected a reachable dask scheduler address "
                             f"(e.g. tcp://host:8786); given {scheduler!r} ({exc})") from None
    # A terminal's Ctrl-C goes to the whole process group: worker processes that inherit an ignored
    # SIGINT leave the interrupt to this process, which then closes the cluster in order (otherwise the
    # workers die mid-run, the nannies restart them, and the shutdown races the restarts).
    with _sigint_ignored():
        # no dashboard, and the scheduler's HTTP endpoint on a free port: several studies (or other
        # engineers' clusters) can share a machine without fighting over port 8787
        cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=processes,
                               dashboard_address=None, scheduler_kwargs={"dashboard_address": ":0"},
                               silence_logs=logging.ERROR)
    try:
        return Client(cluster), cluster
    except BaseException:
        cluster.close()
        raise


def _progress_bar(enabled: bool, total: int, done: int, description: str):
    from rich.console import Console
    from rich.progress import (BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn,
                               TimeRemainingColumn)

    bar = Progress(TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(),
                   TextColumn("{task.fields[failed]} failed"), TimeElapsedColumn(), TextColumn("ETA"),
                   TimeRemainingColumn(), console=Console(stderr=True), disable=not enabled)
    task = bar.add_task(description, total=total, completed=done, failed=0)
    return bar, task


def _check_study_args(n: int, workers: int | None, scheduler: str | None) -> None:
    if n < 1:
        raise StudyError(f"-n: expected a number of runs >= 1; given {n}")
    if workers is not None and scheduler:
        raise StudyError("--workers / --scheduler: expected one of them; given both")
    if workers is not None and workers < 1:
        raise StudyError(f"--workers: expected >= 1; given {workers}")


def _prepare_out(out: Path, ident: dict, n: int, base: Case) -> Path:
    """Check `out` belongs to this study, write study.json and the base-case snapshot; return the
    snapshot's path (every run starts from it)."""
    _check_identity(out, ident)
    (out / "runs").mkdir(parents=True, exist_ok=True)
    (out / "study.json").write_text(json.dumps({**ident, "n": int(n)}, indent=2) + "\n")
    snapshot = out / "case.toml"
    snapshot.write_text(case_snapshot_toml(base))
    if load_case(snapshot) != base:  # defensive: the runs must start from exactly the base case
        raise StudyError(f"{snapshot}: expected the snapshot to read back as case {base.name!r}; it does not")
    return snapshot


def _pending_runs(out: Path, schema, n: int, retry_failed: bool) -> list[int]:
    """Indices < n without a finished run file (failed ones too when retry_failed)."""
    existing = read_runs(out, schema)
    done = {i for i, s in zip(existing["index"].to_pylist(), existing["status"].to_pylist())
            if not (retry_failed and s == "failed")}
    return [i for i in range(n) if i not in done]


@dataclass
class _Batch:
    """The pending runs of one session on a dask client: submits at most `in_flight` at a time,
    writes each row as it arrives (one parquet file per run) and counts into `outcome`."""

    client: Any
    base: Case
    disp: Dispersions
    snapshot: Path
    seed: int
    tag: str
    schema: Any
    run_fn: RunFn
    outcome: StudyOutcome
    bar: Any
    task: Any
    on_row: Callable[[dict], None] | None
    modal_f: Any = None
    futures: dict = field(default_factory=dict)
    samples: dict = field(default_factory=dict)

    def record(self, i: int, sample, summary, error, wall, worker, cpu=None) -> None:
        import pyarrow as pa

        row = summary_row(i, sample, summary, error, wall, worker, cpu)
        _write_atomic(pa.Table.from_pylist([row], schema=self.schema), run_file(self.outcome.out, i))
        self.outcome.ran += 1
        self.outcome.failed += error is not None
        self.bar.update(self.task, advance=1, failed=self.outcome.failed)
        if self.on_row is not None:
            self.on_row(row)

    def submit_next(self, todo, ac) -> bool:
        """Submit the next valid sample of `todo` (a sample outside the schema's ranges is recorded as
        a failed run); False when none is left."""
        for i in todo:
            sample = self.disp.sample(self.base, self.seed, i)
            try:
                case_i = load_case(self.snapshot, sample.overrides)
            except CaseError as exc:
                self.record(i, sample, None, f"CaseError: {exc}", 0.0, "", 0.0)
                continue
            self.samples[i] = sample
            fut = self.client.submit(_run_task, i, case_i, self.modal_f, sample.sector_mass_scale,
                                     sample.sector_cg_offset, self.run_fn,
                                     key=f"plfsep-run-{self.tag}-s{self.seed}-{i}", pure=False)
            self.futures[fut.key] = fut
            ac.add(fut)
            return True
        return False

    def collect(self, fut) -> None:
        """Write the row of a finished (or lost) future."""
        self.futures.pop(fut.key, None)
        i = int(fut.key.rsplit("-", 1)[1])
        if fut.status == "finished":
            res = fut.result()
            self.record(i, self.samples.pop(i), res["summary"], res["error"], res["wall_s"], res["worker"],
                        res["cpu_s"])
            return
        try:  # the worker died (e.g. out of memory) or the task was lost
            fut.result()
            err = f"task {fut.status}"
        except BaseException as exc:
            err = f"{type(exc).__name__}: {exc}"
        self.record(i, self.samples.pop(i), None, err[:2000], None, "")

    def run(self, pending: list[int], modal, window: int | None) -> None:
        from distributed import as_completed

        self.outcome.workers = len(self.client.nthreads())
        self.modal_f = self.client.scatter(modal, broadcast=True, hash=False) if modal is not None else None
        todo = iter(pending)
        in_flight = window or max(4, 2 * sum(self.client.nthreads().values()))
        ac = as_completed()
        with self.bar:
            for _ in range(in_flight):
                if not self.submit_next(todo, ac):
                    break
            for fut in ac:
                self.collect(fut)
                self.submit_next(todo, ac)


def run_study(case: str | Path, n: int, out: str | Path, *, seed: int = 0, workers: int | None = None,
              scheduler: str | None = None, dispersions: str | Path | None = None,
              overrides: tuple[str, ...] | list[str] = (), run_fn: RunFn | None = None, modal: Any = None,
              retry_failed: bool = False, progress: bool = True, processes: bool = True,
              on_row: Callable[[dict], None] | None = None, window: int | None = None) -> StudyOutcome:
    """Run (or resume) a Monte Carlo study of `n` runs of `case` into `out`; see the module docstring.

    `workers`: local worker processes (default: CPU count); `scheduler`: address of an existing dask
    scheduler instead. `run_fn(case, modal, sector_mass_scale, sector_cg_offset) -> summary` is the
    per-run function (default coupled_summary; tests inject a surrogate); `modal` the shared object
    (default: the case's modal model, built once here). `on_row(row)` is called on the client after
    each row is written. KeyboardInterrupt: the finished rows are kept, results.parquet is rewritten,
    the cluster is closed, and the interrupt is re-raised.
    """
    _check_study_args(n, workers, scheduler)
    overrides = tuple(overrides)
    t_start = time.perf_counter()
    base = load_case(case, overrides)
    disp_path = locate_dispersions(dispersions)
    disp = load_dispersions(disp_path, base)
    out = Path(out)
    ident = _identity(str(case), overrides, base, disp_path, seed)
    snapshot = _prepare_out(out, ident, n, base)
    schema = _schema(disp)
    pending = _pending_runs(out, schema, n, retry_failed)
    outcome = StudyOutcome(out=out, table=None, stats={}, skipped=n - len(pending))
    run_fn = run_fn or coupled_summary
    interrupted = False
    if pending:
        if modal is None and run_fn is coupled_summary:
            from plfsep_mb.physics.structure.build import modal_model_from_case

            modal = modal_model_from_case(base)  # structural inputs are not dispersed: one model for all
        client, cluster = _open_client(workers if workers is not None else (os.cpu_count() or 1),
                                       scheduler, processes)
        bar, task = _progress_bar(progress, n, n - len(pending), f"{base.name} Monte Carlo")
        batch = _Batch(client, base, disp, snapshot, seed, ident["case_sha256"][:8], schema, run_fn, outcome,
                       bar, task, on_row)
        try:
            batch.run(pending, modal, window)
        except KeyboardInterrupt:
            interrupted = True
        finally:
            # a second Ctrl-C must not cut the shutdown short (it would leave worker processes behind)
            with _sigint_ignored():
                for fut in batch.futures.values():
                    fut.cancel()
                client.close(timeout=30)
                if cluster is not None:
                    cluster.close(timeout=30)
                outcome.table = consolidate(out, n, schema)
    outcome.elapsed_s = time.perf_counter() - t_start
    if outcome.table is None:
        outcome.table = consolidate(out, n, schema)
    if interrupted:
        raise KeyboardInterrupt
    meta = {**ident, "n": int(n), "session": {"ran": outcome.ran, "failed": outcome.failed,
                                              "skipped": outcome.skipped, "workers": outcome.workers,
                                              "elapsed_s": outcome.elapsed_s}}
    outcome.stats = compute_stats(outcome.table, disp, meta)
    (out / "stats.json").write_text(json.dumps(outcome.stats, indent=2) + "\n")
    plots = make_plots(outcome.table, outcome.stats, out)
    report = write_report(outcome.stats, plots, out)
    outcome.files = [out / "results.parquet", out / "stats.json", report, *plots]
    return outcome


def print_outcome(res: StudyOutcome) -> None:
    """A few lines on stdout: counts, the main statistics, p_recontact, the files written."""
    s = res.stats
    print(f"{s['case_name']}: {s['n_rows']} of {s['n']} runs finished ({s['n_ok']} ok, {s['n_failed']} "
          f"failed); this session ran {res.ran} on {res.workers} workers in {res.elapsed_s:.1f} s, "
          f"skipped {res.skipped}")
    for col in ("cg_velocity_m_s", "pitch_rate_deg_s", "min_clearance_m"):
        d = s["outputs"][col]
        if d is not None:
            print(f"  {d['label']:22s} mean {d['mean']:.4g} {d['unit']}, sigma {d['std']:.3g}, "
                  f"[{d['min']:.4g}, {d['max']:.4g}], "
                  f"P0.135..P99.865 [{d['p0.135']:.4g}, {d['p99.865']:.4g}]")
        else:
            print(f"  {STAT_OUTPUTS[col][0]:22s} not available")
    p = s["p_recontact"]
    if p["p"] is not None:
        print(f"  p_recontact {p['k']}/{p['n']} = {p['p']:.3f} ({p.get('undetermined', 0)} undetermined, upper "
              f"{p.get('p_upper', p['p']):.3f}), 95% Wilson [{p['wilson95'][0]:.3f}, {p['wilson95'][1]:.3f}]")
    else:
        print("  p_recontact not available (no clearance verdicts)")
    for f in res.files:
        print(f"wrote {f}")

