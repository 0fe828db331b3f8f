"""`plfsep` command line: cases, check, geometry, run (and the jobs of the other modules).

Every command takes CASE as a built-in name or a TOML path plus `--set dotted.key=value`
overrides. Bad input exits with code 2 and one message (file, key, expected, given), no traceback.
"""

from __future__ import annotations

import contextlib
import gc
import json
import os
import re
import sys
import time
from pathlib import Path
from typing import Annotated, Optional

import typer
from rich.console import Console
from rich.table import Table

from plfsep_mb.inputs.case import Case, CaseError, builtin_descriptions, case_to_dict, field_units, load_case

DEFAULT_CASE = "titan4-flight"

app = typer.Typer(add_completion=False, no_args_is_help=True, pretty_exceptions_enable=False,
                  help="Payload-fairing separation dynamics (thrusting joints, flexible sectors, recontact).")
console = Console(width=120)

CaseArg = Annotated[str, typer.Argument(help="built-in case name (see `plfsep cases`) or a TOML path")]
SetOpt = Annotated[Optional[list[str]], typer.Option("--set", help="override: dotted.key=value (repeatable)")]
OutOpt = Annotated[Path, typer.Option("--out", help="output directory")]


class UsageError(Exception):
    """Bad command-line input that is not a case error (exit 2)."""


def resolve(case: str, sets: Optional[list[str]]) -> Case:
    """Load and validate a case with overrides (raises CaseError)."""
    return load_case(case, tuple(sets or ()))


@app.command("cases")
def cmd_cases() -> None:
    """List the built-in cases, one line each."""
    for name, text in builtin_descriptions().items():
        typer.echo(f"{name:28s} {text}")


@app.command("check")
def cmd_check(case: CaseArg = DEFAULT_CASE, set_: SetOpt = None,
              as_json: Annotated[bool, typer.Option("--json", help="print the resolved case as JSON")] = False) -> None:
    """Validate a case; print it resolved in SI with derived quantities."""
    from plfsep_mb.outputs.describe import derived_quantities

    c = resolve(case, set_)
    if as_json:
        sys.stdout.write(json.dumps(case_to_dict(c), indent=2) + "\n")
        return
    d = derived_quantities(c)
    _print_case(c)
    t = Table(title=f"{c.name}: derived quantities", show_header=True)
    t.add_column("quantity")
    t.add_column("value", justify="right")
    t.add_row("fairing height / cylinder / nose", f"{d['fairing_height_m']:.3f} / {d['cylinder_length_m']:.3f} / "
              f"{d['nose_length_m']:.3f} m")
    t.add_row("joint length (base to tip)", f"{d['joint_length_m']:.3f} m")
    for name, s in d["sectors"].items():
        cg = s["cg_m"]
        t.add_row(f"sector {name} mass", f"{s['mass_kg']:.1f} kg")
        t.add_row(f"sector {name} c.g. (x, y, z)", f"({cg[0]:.3f}, {cg[1]:.3f}, {cg[2]:.3f}) m  "
                  f"= {s['cg_height_fraction']:.3f} L")
        inertia = s["inertia_kg_m2"]
        t.add_row(f"sector {name} inertia diag (about c.g.)",
                  f"{inertia[0][0]:.0f}, {inertia[1][1]:.0f}, {inertia[2][2]:.0f} kg m^2")
    t.add_row("charge mass per joint", f"{d['charge_mass_per_joint_kg'] * 1e3:.1f} g "
              f"({c.joint.charge.strands} strands, D0 = {d['charge_core_diameter_m'] * 1e3:.3f} mm)")
    t.add_row("chemical energy per joint", f"{d['charge_energy_per_joint_J'] / 1e3:.1f} kJ")
    t.add_row("gas cells / rivets per joint", f"{d['gas_cells_per_joint']} / {d['rivets_per_joint']}")
    t.add_row("stations (arc length)", ", ".join(f"{x:.3f}" for x in d["station_arc_length_m"]) + " m")
    console.print(t)


def _print_case(c: Case) -> None:
    data = case_to_dict(c)
    units = field_units()
    t = Table(title=f"{c.name} (SI)", show_header=True)
    t.add_column("key")
    t.add_column("value", justify="right")
    t.add_column("unit")

    def walk(prefix: str, node) -> None:
        if isinstance(node, dict):
            for k, v in node.items():
                walk(f"{prefix}.{k}" if prefix else k, v)
        elif isinstance(node, list) and node and isinstance(node[0], dict):
            for i, v in enumerate(node):
                walk(f"{prefix}.{i}", v)
        else:
            generic = re.sub(r"\.\d+\.", ".*.", prefix)
            shown = f"{node:.6g}" if isinstance(node, float) else (
                ", ".join(f"{x:.6g}" for x in node) if isinstance(node, list) else str(node))
            t.add_row(prefix, shown, units.get(generic, ""))

    walk("", data)
    console.print(t)


@app.command("geometry")
def cmd_geometry(case: CaseArg = DEFAULT_CASE, out: OutOpt = Path("geometry"), set_: SetOpt = None) -> None:
    """Write sector meshes (GLB, STL) and joint lines/stations (JSON)."""
    from plfsep_mb.outputs.geometry_export import write_geometry

    c = resolve(case, set_)
    files = write_geometry(c, out)
    for f in files:
        console.print(f"wrote {f}", highlight=False)


@app.command("modes")
def cmd_modes(case: CaseArg = DEFAULT_CASE, out: OutOpt = Path("modes"), set_: SetOpt = None,
              export: Annotated[Optional[Path], typer.Option(
                  "--export", help="also write the reduced model as OUTPUT4 + NPZ here")] = None) -> None:
    """Sector modal model (normal + attachment modes): modes.json and mode-shape PNGs."""
    from plfsep_mb.physics.structure.report import run_modes

    c = resolve(case, set_)
    d = run_modes(c, out, export_dir=export)
    imp = d.get("import")
    if imp:
        console.print(f"imported {imp['source']} ({', '.join(imp['matrices'])}, WTMASS {imp['wtmass']:g}): "
                      f"{imp['condensed_massless_dofs']} massless DOFs condensed, {imp['dropped_null_dofs']} "
                      f"null DOFs dropped; largest rigid / first elastic frequency "
                      f"{d['rigid_to_first_elastic_frequency_ratio']:.1e}", highlight=False)
    el = d["elastic_frequencies_hz"]
    console.print(f"{c.name}: {d['n_dof']} DOF, {len(el)} normal modes below {d['cutoff_hz']:.0f} Hz + "
                  f"{d['attachment_modes']} attachment modes; mass {d['mass_kg']:.1f} kg; "
                  f"{'cached' if d['cache_hit'] else 'built'} in {d['load_s']:.1f} s", highlight=False)
    console.print("first elastic modes: " + ", ".join(f"{f:.2f}" for f in el[:5]) + " Hz", highlight=False)
    ac = d.get("attachment_check")
    if ac:
        def pct(model, key):
            v = 100 * ac[model][key]["max"]
            return f"{v:.1e} %" if v < 0.01 else f"{v:.3g} %"
        console.print("joint flexibility against the full FE, unit load at each joint node (worst node), "
                      "reduced model / normal modes alone:", highlight=False)
        console.print(f"  joint open:    deflection {pct('reduced', 'free_deflection_error')} / "
                      f"{pct('normal_only', 'free_deflection_error')}", highlight=False)
        if "riveted_opening_error" in ac["reduced"]:
            console.print(f"  joint riveted: opening {pct('reduced', 'riveted_opening_error')} / "
                          f"{pct('normal_only', 'riveted_opening_error')}, peak rivet force "
                          f"{pct('reduced', 'riveted_peak_rivet_force_error')} / "
                          f"{pct('normal_only', 'riveted_peak_rivet_force_error')}", highlight=False)
        else:
            console.print(f"  joint riveted: {ac['riveted']}", highlight=False)
    console.print(f"wrote {Path(out) / 'modes.json'} and {len(d['pngs'])} PNGs", highlight=False)
    for f in d.get("exported", []):
        console.print(f"wrote {f}", highlight=False)


#: exit codes of `plfsep run` (DESIGN 4; README "Outputs and failures")
EXIT_BAD_INPUT, EXIT_NUMERICAL_FAULT, EXIT_MISSING_PART = 2, 3, 4


@app.command("run")
def cmd_run(case: CaseArg = DEFAULT_CASE,
            out: Annotated[Optional[Path], typer.Option("--out", help="run directory (default runs/<case>)")] = None,
            set_: SetOpt = None,
            no_replay: Annotated[bool, typer.Option("--no-replay", help="skip replay.html and plots/")] = False) -> None:
    """Run the coupled separation simulation; write summary.json, timeseries.nc, replay.html, plots/.

    Exit 0: complete; 2: bad input (nothing run); 3: numerical fault (what was computed is written,
    "status": "failed"); 4: a part of the package is missing or broken (named); 128 + signal number on
    SIGINT / SIGTERM (what was computed is written, "status": "interrupted")."""
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    with _gc_paused(to_exit=True):  # the imports, the case and the run
        from plfsep_mb.run.runner import run_case

        c = resolve(case, set_)
        out = out or Path("runs") / c.name
        with _run_errors(out):
            views = None if no_replay else _view_builders()  # before the run: a missing part must not cost one
            with Progress(TextColumn("[bold]{task.description:12s}"), BarColumn(), TextColumn("{task.fields[t]}"),
                          TimeElapsedColumn(), console=console, transient=False) as bar:
                progress, flush = _progress_callback(bar)
                try:
                    run_case(c, out, progress=progress)
                finally:
                    flush()
    outputs = [out / "summary.json", out / "timeseries.nc"]
    if views is not None:
        build_replay, make_plots = views
        with _run_errors(out):
            outputs += [build_replay(out)] + _plots(make_plots, out)
    from plfsep_mb.outputs.report import show_summary

    show_summary(out, console=console)
    for f in outputs:
        console.print(f"wrote {f}", highlight=False)


@contextlib.contextmanager
def _run_errors(out: Path):
    """The errors of a run (and of its views) as one line and their exit code (cmd_run's docstring)."""
    from plfsep_mb.outputs.results import Interrupted
    from plfsep_mb.run.runner import MissingPartError
    from plfsep_mb.run.simulate import SimulationError

    try:
        yield
    except SimulationError as exc:
        _fail(EXIT_NUMERICAL_FAULT, f"numerical fault: {exc}; what was computed is in {out} (\"status\": \"failed\")")
    except MissingPartError as exc:
        _fail(EXIT_MISSING_PART, str(exc))
    except Interrupted as exc:
        written = (f"{out}/summary.json says what was written (\"status\": \"interrupted\" with t_reached_s, "
                   f"or \"complete\")") if (out / "summary.json").exists() else "nothing was written"
        _fail(128 + exc.signum, f"interrupted by {exc}; {written}")


#: set by main(): the process ends when the command returns (see _gc_paused)
_PROCESS_ENDS_WITH_COMMAND = False


@contextlib.contextmanager
def _gc_paused(to_exit: bool = False):
    """No garbage collection inside the block: a run leaves only ~2500 objects of cyclic garbage,
    while the collector's full passes over the objects of numba, scipy and pinocchio took 0.3 s CPU
    of the run and 0.1 s of the imports and the case load before it (measured). The collector's
    state is restored after the block, unless `to_exit` and the process ends with the command
    (main): then its first pass would scan every object made in the block (0.1 s), for memory
    freed at exit anyway."""
    enabled = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if enabled and not (to_exit and _PROCESS_ENDS_WITH_COMMAND):
            gc.enable()


def _progress_callback(bar):
    """(progress(phase, t, t_end), flush()) for run_case's progress on the rich Progress `bar`.

    The bar redraws at 10 Hz: updates between two redraws are never seen, and one per free-flight
    step cost ~30 ms of a run (measured), so they are held back to one per 0.05 s; a phase's last
    update is shown when the next phase starts, or by flush()."""
    tasks: dict[str, int] = {}
    last = {"shown": 0.0, "pending": None}  # perf_counter of the last update; the update held back

    def show(phase: str, t: float) -> None:
        bar.update(tasks[phase], completed=t, t=f"t = {t * 1e3:9.3f} ms")

    def progress(phase: str, t: float, t_end: float) -> None:
        now = time.perf_counter()
        if phase in tasks and now - last["shown"] < 0.05 and t < t_end:
            last["pending"] = (phase, t)
            return
        flush()
        last["shown"] = now
        if phase not in tasks:
            tasks[phase] = bar.add_task(phase, total=t_end, t="")
        show(phase, t)

    def flush() -> None:
        if last["pending"]:
            show(*last["pending"])
            last["pending"] = None

    return progress, flush


def _fail(code: int, message: str) -> None:
    """One line on stderr, then exit with `code` (no traceback)."""
    print(f"error: {' '.join(message.split())}", file=sys.stderr)
    raise typer.Exit(code)


def _plots(make_plots, run_dir: Path) -> list[Path]:
    """make_plots(run_dir) with each figure it could not draw printed as one warning line on stderr;
    returns the files written (plots/skipped.txt, the list of those figures, among them)."""
    import warnings

    from plfsep_mb.outputs.plots import PlotSkipped
    from plfsep_mb.outputs.results import PLOTS_DIR, PLOTS_SKIPPED

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", PlotSkipped)
        written = make_plots(run_dir)
    for w in caught:
        if issubclass(w.category, PlotSkipped):
            print(f"warning: {w.message}", file=sys.stderr)
        else:  # not ours: as it would have been shown
            warnings.showwarning(w.message, w.category, w.filename, w.lineno)
    skipped = Path(run_dir) / PLOTS_DIR / PLOTS_SKIPPED
    return written + ([skipped] if skipped.is_file() else [])


def _view_builders():
    """(build_replay, make_plots); an optional part that does not import is an error naming it
    (`--no-replay` is how a user asks for less), never a quietly missing file."""
    from plfsep_mb.run.runner import MissingPartError

    try:
        from plfsep_mb.outputs.plots import make_plots
        from plfsep_mb.outputs.replay import build_replay
    except ImportError as exc:
        raise MissingPartError(f"replay.html and plots/: expected module {exc.name or '?'} to import; given "
                               f"{type(exc).__name__}: {exc} (repair the installation, or pass --no-replay)") from None
    return build_replay, make_plots


@app.command("gas")
def cmd_gas(case: CaseArg = DEFAULT_CASE, out: OutOpt = Path("runs/gas"), set_: SetOpt = None,
            opening: Annotated[str, typer.Option("--opening", help="'blocked' (rails held) or an opening "
                                                 "history CSV (format: plfsep_mb/gas/run.py)")] = "blocked") -> None:
    """Gas network alone (issue 3): blocked-joint bench test or a prescribed opening history."""
    from plfsep_mb.physics.gas.network import GasNetworkError
    from plfsep_mb.physics.gas.run import GasInputError, run_gas

    c = resolve(case, set_)
    try:
        res = run_gas(c, out, opening=opening)
    except (GasInputError, GasNetworkError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        raise typer.Exit(2)
    peaks = ", ".join(f"{k} {v:.1f}" for k, v in res["peak_pressure_bar"].items())
    console.print(f"wrote {out}/pressures.csv, gas.json, station_pressures.png", highlight=False)
    console.print(f"peak bellows pressure (bar): {peaks}", highlight=False)
    console.print(f"mass closure {res['mass_closure']:.2e}, energy closure {res['energy_closure']:.2e}, "
                  f"wall {res['wall_s']:.1f} s", highlight=False)


RunDirArg = Annotated[Path, typer.Argument(help="a saved run directory (summary.json, timeseries.nc)")]


@app.command("replay")
def cmd_replay(run_dir: RunDirArg) -> None:
    """Rebuild replay.html and plots/ of a saved run directory (no re-simulation)."""
    from plfsep_mb.outputs.plots import make_plots
    from plfsep_mb.outputs.replay import RunDataError, build_replay

    try:
        files = [build_replay(run_dir)] + _plots(make_plots, run_dir)
    except RunDataError as exc:
        raise UsageError(str(exc)) from None
    for f in files:
        console.print(f"wrote {f}", highlight=False)


@app.command("show")
def cmd_show(run_dir: RunDirArg) -> None:
    """Print a saved run's summary as tables."""
    from plfsep_mb.outputs.replay import RunDataError
    from plfsep_mb.outputs.report import show_summary

    try:
        show_summary(run_dir, console)
    except RunDataError as exc:
        raise UsageError(str(exc)) from None


def _si_option(option: str, value: Optional[str], dimension: str) -> Optional[float]:
    """An option given as a string with units ('5 kHz', '12 ms') → SI float (UsageError if not one)."""
    from plfsep_mb.inputs.units import UnitError, to_si

    if value is None:
        return None
    try:
        return to_si(value, dimension)
    except UnitError as exc:
        raise UsageError(f"{option}: expected {exc}; given {value!r}") from None


@app.command("compare")
def cmd_compare(run_dir: RunDirArg,
                test: Annotated[Path, typer.Argument(help="measured data: a TEST.toml (format: README, "
                                                          "plfsep_mb/outputs/testdata.py)")],
                out: OutOpt = Path("compare"),
                lowpass: Annotated[Optional[str], typer.Option(
                    "--lowpass", help="low-pass both traces first: cutoff with units, e.g. '5 kHz' "
                                      "(zero-phase Butterworth, scipy.signal.sosfiltfilt)")] = None,
                order: Annotated[int, typer.Option("--order", help="Butterworth order of --lowpass")] = 4,
                window_start: Annotated[Optional[str], typer.Option(
                    "--window-start", help="pulse window start, e.g. '0 ms' (default: detonation, t = 0)")] = None,
                window_end: Annotated[Optional[str], typer.Option(
                    "--window-end", help="pulse window end, e.g. '12 ms' (default: end of the push phase)")] = None,
                ) -> None:
    """Compare a saved run with measured data: compare.json, compare.md, overlay_pressure.png (paper Figs 5/6)."""
    from plfsep_mb.outputs.compare import COMPARE_FILE, OVERLAY_FILE, TABLE_FILE, compare
    from plfsep_mb.outputs.replay import RunDataError

    cutoff = _si_option("--lowpass", lowpass, "frequency")
    if cutoff is not None and cutoff <= 0:
        raise UsageError(f"--lowpass: expected a cutoff > 0 Hz; given {lowpass!r}")
    if not 1 <= order <= 10:
        raise UsageError(f"--order: expected a Butterworth order from 1 to 10; given {order}")
    window = (_si_option("--window-start", window_start, "time"), _si_option("--window-end", window_end, "time"))
    if None not in window and window[1] <= window[0]:
        raise UsageError(f"--window-end: expected a time after --window-start {window_start!r}; given {window_end!r}")
    try:
        c = compare(run_dir, test, out, cutoff_hz=cutoff, order=order, window=window)
    except RunDataError as exc:
        raise UsageError(str(exc)) from None
    ts = c.get("trace_summary")
    if ts:
        console.print(f"{ts['traces']} pressure traces: median delay {ts['median_delay_s'] * 1e3:+.3f} ms, gain "
                      f"{ts['median_gain']:.3f}, peak error {100 * ts['median_peak_error_rel']:+.1f} %, "
                      f"min correlation {ts['min_correlation']:.3f} (measured - predicted)", highlight=False)
    for r in c["rates"] + c["release_times"]:
        console.print(f"{r['quantity']} {r['of']}: measured {r['measured']:.4g} ± {r['uncertainty']:.2g}, predicted "
                      f"{r['predicted']:.4g}, z = {r['z']:+.2f}", highlight=False)
    files = [COMPARE_FILE, TABLE_FILE] + ([OVERLAY_FILE] if ts else [])
    for f in files:
        console.print(f"wrote {Path(out) / f}", highlight=False)


@app.command("report")
def cmd_report(run_dir: RunDirArg,
               out: Annotated[Path, typer.Option("--out", help="the HTML file to write")] = Path("report.html"),
               compare_dir: Annotated[Optional[Path], typer.Option(
                   "--compare", help="a `plfsep compare` output directory to include")] = None) -> None:
    """One self-contained HTML report of a saved run: case, summary, energy, clearance, plots, comparison."""
    import time

    from plfsep_mb.outputs.replay import RunDataError
    from plfsep_mb.outputs.run_report import build_report

    t0 = time.perf_counter()
    try:
        path = build_report(run_dir, out, compare_dir)
    except RunDataError as exc:
        raise UsageError(str(exc)) from None
    console.print(f"wrote {path} ({path.stat().st_size / 1e6:.2f} MB, {time.perf_counter() - t0:.1f} s)",
                  highlight=False)


@app.command("calibrate")
def cmd_calibrate(spec: Annotated[Path, typer.Argument(help="calibration SPEC.toml (format: README "
                                                       "\"Calibrating on your own test\")")],
                  out: OutOpt = Path("calibration"),
                  no_predictions: Annotated[bool, typer.Option(
                      "--no-predictions", help="skip the posterior-predictive runs (the predictions of the spec)")] = False,
                  workers: Annotated[int, typer.Option(
                      "--workers", min=1, help="processes for the design and predictive runs")] = 1) -> None:
    """Bayesian calibration on measured data: design runs, GP surrogate, MCMC; posterior, MAP case, plots.

    Resumable: rerun the same command and the finished runs in DIR are kept. Exit 2: bad spec."""
    from plfsep_mb.studies.calibration import run_calibration

    try:
        res = run_calibration(spec, out, predictions=not no_predictions, workers=workers,
                              log=lambda s: console.print(s, highlight=False))
    except KeyboardInterrupt:
        print(f"interrupted: finished runs kept in {out}/runs; run the same command to resume", file=sys.stderr)
        raise typer.Exit(130)
    for p in res.posterior["parameters"]:
        po = p["posterior"]
        flag = f"  AT THE {p['at_bound'].upper()} BOUND" if p["at_bound"] else ""
        console.print(f"{p['key']:40s} prior {p['prior']['median']:.4g} [{p['prior']['p5']:.4g}, "
                      f"{p['prior']['p95']:.4g}] -> posterior {po['median']:.4g} [{po['p5']:.4g}, {po['p95']:.4g}],"
                      f" MAP {po['map']:.4g} {p['unit']}{flag}", highlight=False)
    for name, e in res.predictions.items():
        bands = ", ".join(f"{k} {v['median']:.4g} [{v['p5']:.4g}, {v['p95']:.4g}] {v['unit']}"
                          for k, v in e.items() if isinstance(v, dict))
        console.print(f"prediction {name} ({e['ok']}/{e['draws']} runs): {bands}", highlight=False)
    if not res.diagnostics["pass"]:
        d = res.diagnostics
        console.print(f"[bold red]diagnostics FAIL[/]: surrogate {'pass' if d['surrogate']['pass'] else 'FAIL'} "
                      f"(max held-out error {100 * max(v['max_rel'] for v in d['surrogate']['heldout'].values()):.2f} "
                      f"%, required < {100 * d['surrogate']['required_max_rel']:.2g} %), MCMC "
                      f"{'pass' if d['mcmc']['pass'] else 'FAIL'} ({d['mcmc']['required']}); see "
                      f"{out / 'diagnostics.json'}")
    for f in res.files:
        console.print(f"wrote {f}", highlight=False)


study_app = typer.Typer(add_completion=False, no_args_is_help=True,
                        help="Dispersion studies (Monte Carlo on dask.distributed).")
app.add_typer(study_app, name="study")


@study_app.command("montecarlo")
def cmd_montecarlo(
    case: CaseArg,
    n: Annotated[int, typer.Option("-n", help="number of runs (indices 0..N-1)")],
    out: Annotated[Path, typer.Option("--out", help="study directory (re-run to resume)")],
    seed: Annotated[int, typer.Option("--seed", help="run i draws from numpy default_rng((seed, i))")] = 0,
    workers: Annotated[Optional[int], typer.Option("--workers", help="local worker processes "
                                                   "(default: CPU count)")] = None,
    scheduler: Annotated[Optional[str], typer.Option("--scheduler", help="address of an existing dask "
                                                     "scheduler, e.g. tcp://host:8786")] = None,
    dispersions: Annotated[Optional[str], typer.Option("--dispersions", help="dispersion TOML (default: "
                                                       "titan4-default)")] = None,
    set_: Annotated[Optional[list[str]], typer.Option("--set", help="override of the base case: "
                                                      "dotted.key=value (repeatable)")] = None,
    retry_failed: Annotated[bool, typer.Option("--retry-failed", help="re-run runs recorded as failed")] = False,
) -> None:
    """Monte Carlo of CASE under dispersions: Parquet table, stats.json, report.md, plots/ (issue 9)."""
    from plfsep_mb.studies.montecarlo import print_outcome, run_study  # scipy, dask: only for a study

    try:
        res = run_study(case, n, out, seed=seed, workers=workers, scheduler=scheduler,
                        dispersions=dispersions, overrides=tuple(set_ or ()), retry_failed=retry_failed)
    except KeyboardInterrupt:
        print(f"interrupted: finished runs kept in {out}/results.parquet; run the same command to resume",
              file=sys.stderr)
        raise typer.Exit(130)
    print_outcome(res)


def _show_model_warnings() -> None:
    """Print each ModelGeometryWarning once, as one 'warning:' line on stderr."""
    import warnings
    from plfsep_mb.physics.structure.build import ModelGeometryWarning

    default = warnings.showwarning

    def show(message, category, *args, **kwargs):
        if issubclass(category, ModelGeometryWarning):
            print(f"warning: {message}", file=sys.stderr)
        else:
            default(message, category, *args, **kwargs)

    warnings.showwarning = show
    warnings.simplefilter("once", ModelGeometryWarning)


def main() -> None:
    """Console entry point: turn CaseError / UsageError into exit code 2 with one message."""
    global _PROCESS_ENDS_WITH_COMMAND
    gc_enabled, _PROCESS_ENDS_WITH_COMMAND = gc.isenabled(), True
    with _gc_paused():  # it imports the structure package (numba ...)
        _show_model_warnings()
    try:
        app(standalone_mode=True)
    except (CaseError, UsageError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        sys.exit(EXIT_BAD_INPUT)
    finally:
        # the process ends here: spare the interpreter's last full garbage collection over the
        # objects of numba, scipy and pinocchio (0.3-0.9 s at exit on a loaded machine, measured;
        # every output is written and closed by now, and memory is freed all the same). The collector
        # is switched back on as it was for a caller in the same process (e.g. a test), but the frozen
        # objects stay out of its reach for good (gc.freeze is permanent)
        gc.freeze()
        _PROCESS_ENDS_WITH_COMMAND = False
        if gc_enabled:
            gc.enable()


def main_and_exit() -> None:
    """The `plfsep` process: main(), then the end of the process without the interpreter's teardown
    of the modules and objects of numba, pinocchio, h5py ... (0.04 s of every command, measured):
    every output is written, closed and renamed into place by the time main() returns, and the
    standard streams are flushed here. The exit code is sys.exit's: None 0, an int itself, any other
    value printed on stderr and 1. An exception main() does not handle ends the process as usual
    (its traceback); a caller in the same process (a test) calls main()."""
    try:
        main()
        code = 0
    except SystemExit as exc:
        code = exc.code
    if code is not None and not isinstance(code, int):
        print(code, file=sys.stderr)
        code = 1
    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(Exception):  # a closed or broken pipe: nothing more can be said
            stream.flush()
    os._exit(code or 0)


if __name__ == "__main__":  # pragma: no cover
    main_and_exit()
