"""`plfsep show`: a saved run's summary.json printed as rich tables (SI values in readable units)."""

from __future__ import annotations

import json
from pathlib import Path

from rich.console import Console
from rich.table import Table

from plfsep_mb.outputs.results import SUMMARY_FILE, RunDataError, status_line


def read_summary(run_dir) -> dict:
    """summary.json of a run directory (RunDataError with one message if missing or unreadable)."""
    path = Path(run_dir) / SUMMARY_FILE
    if not Path(run_dir).is_dir():
        raise RunDataError(f"{run_dir}: no such directory (expected a run directory with {SUMMARY_FILE})")
    if not path.is_file():
        raise RunDataError(f"{run_dir}: not a run directory ({SUMMARY_FILE} missing)")
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise RunDataError(f"{path}: cannot read ({exc})") from None
    if not isinstance(data, dict):
        raise RunDataError(f"{path}: expected a JSON object, got {type(data).__name__}")
    return data


def _f(x, fmt: str) -> str:
    return format(x, fmt) if isinstance(x, (int, float)) and not isinstance(x, bool) else str(x)


def _kv_table(title: str, rows) -> Table:
    """A two-column (quantity, value) table."""
    t = Table(title=title)
    t.add_column("quantity")
    t.add_column("value", justify="right")
    for key, value in rows:
        t.add_row(key, value)
    return t


def summary_tables(summary: dict) -> list[Table]:
    """The summary as tables: sectors, means, peak pressures, energy budget, clearance, solver."""
    tables = []
    t = Table(title=f"{summary.get('case', '?')} ({summary.get('strands', '?')} strands): sectors at the end "
                    f"of the push phase, relative to the vehicle")
    for col in ("sector", "c.g. velocity (m/s)", "radial (m/s)", "pitch (deg/s)", "yaw (deg/s)", "roll (deg/s)",
                "release (ms)"):
        t.add_column(col, justify="left" if col == "sector" else "right")
    for s in summary.get("sectors", []):
        rel = s.get("release_time_s")
        t.add_row(str(s.get("name", "?")), _f(s.get("cg_velocity_m_s"), ".3f"), _f(s.get("radial_velocity_m_s"), ".3f"),
                  _f(s.get("pitch_rate_deg_s"), ".2f"), _f(s.get("yaw_rate_deg_s"), ".2f"),
                  _f(s.get("roll_rate_deg_s"), ".2f"), _f(rel * 1e3 if isinstance(rel, (int, float)) else rel, ".3f"))
    mean = summary.get("mean", {})
    if mean:
        t.add_row("mean", _f(mean.get("cg_velocity_m_s"), ".3f"), "", _f(mean.get("pitch_rate_deg_s"), ".2f"),
                  "", "", "", style="bold")
    tables.append(t)

    peaks = summary.get("peak_pressure_bar", {})
    if peaks:
        t = Table(title="peak bellows pressure (bar)")
        t.add_column("joint @ station (in)")
        t.add_column("peak (bar)", justify="right")
        for key, val in peaks.items():
            t.add_row(key, _f(val, ".2f"))
        tables.append(t)

    energy = summary.get("energy_J", {})
    if energy:
        t = Table(title="energy budget")
        t.add_column("term")
        t.add_column("energy (kJ)", justify="right")
        t.add_column("of charge", justify="right")
        charge = energy.get("charge")
        for key, val in energy.items():
            share = (f"{100 * val / charge:.3f} %" if isinstance(val, (int, float)) and charge else "")
            t.add_row(key.replace("_", " "), _f(val / 1e3 if isinstance(val, (int, float)) else val, ".3f"), share)
        tables.append(t)

    clr = summary.get("clearance", {})
    if clr:
        mm = lambda x: f"{_f(None if x is None else x * 1e3, '.1f')} mm"
        tables.append(_kv_table("clearance", [
            ("minimum", mm(clr.get("min_m"))),
            ("at", f"{_f(clr.get('time_s'), '.4f')} s, {clr.get('sector', '?')} / {clr.get('body', '?')}"),
            ("required", mm(clr.get("required_m"))),
            ("verdict", _verdict(clr)),
        ]))

    solver = summary.get("solver", {})
    if solver:
        dt = solver.get("dt_s")
        tables.append(_kv_table("solver", [
            ("push-phase step", f"{_f(None if dt is None else dt * 1e6, '.3g')} µs"),
            ("steps", _f(solver.get("steps"), "d")),
            ("wall time", f"{_f(solver.get('wall_s'), '.1f')} s"),
        ]))
    return tables


def show_summary(run_dir, console: Console | None = None) -> None:
    """Print a run directory's summary.json as rich tables."""
    console = console or Console(width=120)
    summary = read_summary(run_dir)
    line = status_line(summary)
    if line:
        console.print(f"[bold red]{line}[/bold red]", highlight=False)
    for table in summary_tables(summary):
        console.print(table)


def _verdict(clr: dict) -> str:
    """The three-valued clearance verdict (DESIGN 4), with the reason when undetermined."""
    v = clr.get("verdict") or (None if clr.get("recontact") is None else ("recontact" if clr["recontact"] else "clear"))
    if v == "recontact":
        return "[bold red]RECONTACT[/]"
    if v == "clear":
        return "[green]clear (no recontact)[/]"
    if v == "undetermined":
        return f"[bold yellow]UNDETERMINED[/] ({clr.get('verdict_reason') or 'certificate incomplete'})"
    return "not computed"
