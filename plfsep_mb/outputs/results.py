"""Run results: `summary.json` (DESIGN 4) and the time series in `timeseries.nc` (xarray / NetCDF).

A run directory holds everything a replay or a plot needs, so `replay` and `plots` read a saved
run only (they never re-simulate). The dataset layout (all SI; world frame = vehicle frame at t = 0,
e_z from the fairing base to the nose):

dims: time, joint (J1..J3), station (labels in inches), sector (S1..S3), xyz (3), quat (4: x y z w),
      rivet, pair, vertex, face, corner (3), mode, snapshot
time series (time):
  phase                  0 = push phase, 1 = free flight
  station_pressure       (time, joint, station)   bellows pressure at each station, Pa
  sector_position        (time, sector, xyz)      sector c.g., m
  sector_quaternion      (time, sector, quat)     body → world rotation
  sector_velocity        (time, sector, xyz)      c.g. velocity relative to the vehicle, m/s
  sector_omega           (time, sector, xyz)      angular velocity, world axes, rad/s
  cg_velocity, radial_velocity, pitch_rate, yaw_rate, roll_rate   (time, sector)   m/s, rad/s
  vehicle_position       (time, xyz)              vehicle reference point (base centre), m
  energy_<term>          (time)                   J (charge, gas_internal, rivet_work, kinetic,
                                                  strain, vented, heat_loss, closure_error, ...)
  clearance              (time, pair)             signed min distance, m
  witness_sector, witness_body (time, pair, xyz)  witness points, m
static:
  pair_sector, pair_body (pair)                   names
  rivet_s (rivet), rivet_failure_time (joint, rivet)   m, s (NaN = did not fail)
  mesh_vertices (vertex, xyz), mesh_faces (face, corner)   sector mesh in the sector body frame
                                                  (origin at the c.g.; the same mesh rotated for each
                                                  sector, see sector_mesh_rotation)
  sector_mesh_rotation (sector, xyz, xyz)         rotation taking the shared mesh to each sector's body frame
  mode_frequency_hz (mode)                        final modal frequencies of a sector
  snapshot_time (snapshot), snapshot_displacement (snapshot, sector, vertex, xyz)
                                                  elastic displacement of the mesh vertices, body frame, m
  payload_envelope_points (envelope_point, xyz), booster_points (booster_point, xyz)
                                                  vehicle-frame points whose convex hulls are the payload
                                                  envelope and the booster (geometry.Envelope.payload_points /
                                                  booster_points), drawn by the replay; without them the replay
                                                  rebuilds them from case_json
notes for the replay and the plots:
  * sector_mesh_rotation: xarray/netCDF cannot repeat a dimension name, so its second xyz axis is
    named xyz2.
  * energy_<term>: the plots stack every term except charge and closure_error, so the terms should
    partition the charge: charge = (sum of the other terms) + closure_error at every time (e.g.
    ignition_loss and damping are terms of their own).
  * positions, witness points and vehicle_position are in the world frame; the replay draws
    sector_position + R(sector_quaternion) (sector_mesh_rotation · mesh_vertices + amplified
    snapshot_displacement).
  * phase: the replay slows down the samples with phase 0 and plays those with phase 1 in real time.
attributes: case (name), strands, case_json (the resolved case), summary_json

A run hands its dataset over as a `Series` (plain NumPy arrays in this layout) and `save` writes
timeseries.nc from it with h5py (plfsep_mb.outputs.netcdf), so that `plfsep run` never imports
xarray (with pandas and dask, 0.5-0.7 s CPU of a 3 s run) nor h5netcdf's per-variable bookkeeping;
`Result.dataset` builds the xarray.Dataset on first use, and `load` reads one. The file is the one
xarray's `to_netcdf(engine="h5netcdf")` writes: the same variables, attributes, _FillValue NaN on
floats and compression.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import threading
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from plfsep_mb.outputs import netcdf

if TYPE_CHECKING:  # xarray only where a caller asks for a Dataset (import cost: see the docstring)
    import xarray as xr

SUMMARY_FILE = "summary.json"
TIMESERIES_FILE = "timeseries.nc"
REPLAY_FILE = "replay.html"   # plfsep_mb.outputs.replay
PLOTS_DIR = "plots"           # plfsep_mb.outputs.plots
PLOTS_SKIPPED = "skipped.txt"  # in PLOTS_DIR: the figures not drawn, one line each (plfsep_mb.outputs.plots)


@dataclass
class Series:
    """A results dataset as plain arrays (the layout above): `variables` and `coords` map a name
    to (dims, values, attrs); a coordinate may be given as its values alone (dims = its name)."""

    variables: dict
    coords: dict = field(default_factory=dict)
    attrs: dict = field(default_factory=dict)

    def __post_init__(self):
        self.coords = {name: c if isinstance(c, tuple) else (name, c) for name, c in self.coords.items()}

    def merged(self, other: Series) -> Series:
        """The union of two Series; a coordinate both hold must have equal values."""
        for name in self.coords.keys() & other.coords.keys():
            if not np.array_equal(np.asarray(self.coords[name][1]), np.asarray(other.coords[name][1])):
                raise ValueError(f"Series.merged: coordinate {name!r} differs between the two")
        return Series({**self.variables, **other.variables}, {**other.coords, **self.coords},
                      {**self.attrs, **other.attrs})

    def to_xarray(self) -> xr.Dataset:
        import xarray as xr

        return xr.Dataset(self.variables, coords=self.coords, attrs=dict(self.attrs))

    @classmethod
    def from_xarray(cls, ds: xr.Dataset) -> Series:
        extra = [name for name in ds.coords if name not in ds.dims]
        if extra:
            raise ValueError(f"Series.from_xarray: expected dimension coordinates only; given {extra}")
        def entry(v):
            return (v.dims, v.values, dict(v.attrs))
        return cls({name: entry(v) for name, v in ds.data_vars.items()},
                   {name: entry(v) for name, v in ds.coords.items()}, dict(ds.attrs))


class Result:
    """A finished (or partial) run: the summary dict and the time-series dataset (given as an
    xarray.Dataset or a Series; `dataset` is always the xarray.Dataset, built on first use)."""

    def __init__(self, summary: dict, dataset: xr.Dataset | Series):
        self.summary = summary
        self._data = dataset

    @property
    def dataset(self) -> xr.Dataset:
        if isinstance(self._data, Series):
            self._data = self._data.to_xarray()
        return self._data

    @property
    def series(self) -> Series:
        return self._data if isinstance(self._data, Series) else Series.from_xarray(self._data)

    @property
    def case(self) -> str:
        return self.summary["case"]


class RunDataError(ValueError):
    """A run directory that cannot be replayed or plotted (missing file or variable); one message."""


class Interrupted(KeyboardInterrupt):
    """SIGINT or SIGTERM during a run or a write (a KeyboardInterrupt, so that every caller that
    stops on Ctrl-C also stops on SIGTERM); `signum` says which."""

    def __init__(self, signum: int = signal.SIGINT):
        super().__init__(signal.Signals(signum).name)
        self.signum = int(signum)


#: the signals a run stops on (DESIGN 4: the files left are complete and say so)
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)


@contextlib.contextmanager
def deferred_interrupt():
    """Hold SIGINT and SIGTERM until the block ends, then raise Interrupted.

    h5py can be left with its global lock taken when a KeyboardInterrupt lands inside its code (a
    read, a write, or the garbage collection of its objects at any later moment), and the process
    then hangs instead of stopping. Inside this block a signal only sets a flag; it is raised when
    the block is left, so file I/O and replay building finish whole (a few seconds)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    hit = []
    previous = {s: signal.signal(s, lambda signum, frame: hit.append(signum)) for s in STOP_SIGNALS}
    try:
        yield
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)
    if hit:
        raise Interrupted(hit[0])


def _tmp_name(path: Path) -> Path:
    """A temporary sibling of `path` (hidden, per process: two writers never share one)."""
    return path.with_name(f".{path.name}.{os.getpid()}.tmp")


@contextlib.contextmanager
def atomic_path(path: Path):
    """Yield a temporary path to write; on success rename it to `path`, on failure remove it
    (DESIGN 4: every output file appears whole or not at all)."""
    path = Path(path)
    tmp = _tmp_name(path)
    try:
        yield tmp
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def write_text_atomic(path: Path, text: str) -> Path:
    """Write a text file through a temporary name and a rename (DESIGN 4: every output atomic)."""
    with atomic_path(path) as tmp:
        tmp.write_text(text, encoding="utf-8")
    return Path(path)


def write_summary(summary: dict, out_dir: Path) -> Path:
    """Write summary.json (SI; names carry the unit) atomically."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    return write_text_atomic(out_dir / SUMMARY_FILE, json.dumps(_jsonable(summary), indent=2) + "\n")


def write_timeseries(data: Series | xr.Dataset, out_dir: Path, compress: bool = True,
                     deflation: netcdf.Deflation | None = None) -> Path:
    """Write timeseries.nc (plfsep_mb.outputs.netcdf: float data variables of more than 64 values
    zlib level 4, unless `compress` is False; `deflation`: chunks deflated before), atomically."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / TIMESERIES_FILE
    series = data if isinstance(data, Series) else Series.from_xarray(data)
    with atomic_path(path) as tmp:
        netcdf.write(tmp, series.coords, series.variables, series.attrs, compress, deflation)
    return path


def clear_run_dir(out_dir: Path) -> None:
    """Remove the outputs of an earlier run from `out_dir` (summary.json, timeseries.nc, replay.html,
    plots/*.png, plots/skipped.txt), so that a run that stops early cannot leave an earlier run's results
    beside its own."""
    out_dir = Path(out_dir)
    for name in (SUMMARY_FILE, TIMESERIES_FILE, REPLAY_FILE, f"{PLOTS_DIR}/{PLOTS_SKIPPED}"):
        (out_dir / name).unlink(missing_ok=True)
    for png in (out_dir / PLOTS_DIR).glob("*.png"):
        png.unlink()


def save(result: Result, out_dir: Path, compress: bool = True, deflation: netcdf.Deflation | None = None) -> None:
    """Save a Result as summary.json + timeseries.nc (SIGINT/SIGTERM are held until both are written;
    the summary goes last, so a summary on disk always has its time series). `compress` False: the
    time series without compression (a file soon replaced, e.g. the intermediate one of a run);
    `deflation`: the chunks of (some of) its variables deflated before (netcdf.Deflation)."""
    series = result.series
    series = Series(series.variables, series.coords,
                    {**series.attrs, "summary_json": json.dumps(_jsonable(result.summary))})
    with deferred_interrupt():
        write_timeseries(series, out_dir, compress, deflation)
        write_summary(result.summary, out_dir)


def load(run_dir: Path) -> Result:
    """Load a saved run directory (summary.json + timeseries.nc)."""
    run_dir = Path(run_dir)
    summary_path = run_dir / SUMMARY_FILE
    ts_path = run_dir / TIMESERIES_FILE
    for p in (summary_path, ts_path):
        if not p.is_file():
            raise FileNotFoundError(f"{run_dir}: expected a run directory with {SUMMARY_FILE} and "
                                    f"{TIMESERIES_FILE}; {p.name} is missing")
    import xarray as xr

    summary = json.loads(summary_path.read_text())
    ds = xr.load_dataset(ts_path, engine="h5netcdf")
    return Result(summary=summary, dataset=ds)


def _jsonable(obj):
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _jsonable(obj.tolist())
    if isinstance(obj, (np.floating,)):
        return float(obj)
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, (np.bool_,)):
        return bool(obj)
    return obj


SUMMARY_KEYS = {
    "case": str, "strands": int, "sectors": list, "mean": dict, "peak_pressure_bar": dict,
    "energy_J": dict, "clearance": dict, "solver": dict, "status": str,
}
#: summary["status"] (DESIGN 4). Besides it: "interrupted" carries "t_reached_s" (the last time
#: computed) and "signal"; "failed" carries "error" (the SimulationError message, which names the
#: time, the place and the quantity) and "t_reached_s"; "intermediate": true marks the summary
#: written at the end of the push phase, before the free flight (its status is "interrupted" until
#: the run finishes, so a run killed outright leaves a file that says what it is).
STATUSES = ("complete", "interrupted", "failed")
SECTOR_KEYS = ("name", "cg_velocity_m_s", "radial_velocity_m_s", "pitch_rate_deg_s", "yaw_rate_deg_s",
               "roll_rate_deg_s", "release_time_s")
ENERGY_KEYS = ("charge", "gas_initial", "rivet_work", "fold_work", "kinetic", "strain", "vented", "heat_loss",
               "closure_error")
CLEARANCE_KEYS = ("min_m", "time_s", "sector", "body", "required_m", "recontact", "verdict")
SOLVER_KEYS = ("dt_s", "steps", "wall_s")


def status_line(summary: dict) -> str | None:
    """None for a complete run; else one line saying what the summary is (interrupted or failed,
    the time reached, the error), for every view of a run (show, replay, report)."""
    status = summary.get("status", "complete")  # summaries from before issue 17 are complete runs
    if status == "complete":
        return None
    t = summary.get("t_reached_s")
    line = f"NOT A RESULT: run {status.upper()}" + (f" at t = {t:.6f} s" if isinstance(t, (int, float)) else "")
    if summary.get("intermediate"):
        line += " (intermediate summary written at the end of the push phase)"
    if summary.get("signal"):
        line += f" by {summary['signal']}"
    if summary.get("error"):
        line += f": {summary['error']}"
    return line


def validate_summary(summary: dict) -> list[str]:
    """Problems with a summary against the DESIGN 4 contract (empty list = conforms)."""
    problems = []
    for key, typ in SUMMARY_KEYS.items():
        if key not in summary:
            problems.append(f"missing key {key!r}")
        elif not isinstance(summary[key], typ):
            problems.append(f"{key!r} should be {typ.__name__}")
    for sec in summary.get("sectors", []):
        for key in SECTOR_KEYS:
            if key not in sec:
                problems.append(f"sector missing {key!r}")
    for group, keys in (("energy_J", ENERGY_KEYS), ("clearance", CLEARANCE_KEYS), ("solver", SOLVER_KEYS)):
        for key in keys:
            if key not in summary.get(group, {}):
                problems.append(f"{group} missing {key!r}")
    if summary.get("status") not in STATUSES:
        problems.append(f"'status' should be one of {', '.join(STATUSES)}")
    elif summary["status"] != "complete" and "t_reached_s" not in summary:
        problems.append(f"status {summary['status']!r} without 't_reached_s'")
    if summary.get("status") == "failed" and not summary.get("error"):
        problems.append("status 'failed' without 'error'")
    for key in ("cg_velocity_m_s", "pitch_rate_deg_s"):
        if key not in summary.get("mean", {}):
            problems.append(f"mean missing {key!r}")
    return problems
