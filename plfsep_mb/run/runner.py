"""One run, end to end: case → coupled push phase → free flight with clearance → run directory.

Writes into the run directory (every file atomically, DESIGN 4): `summary.json` and `timeseries.nc`
at the end of the push phase as an intermediate result ("intermediate": true, "status":
"interrupted", so that a run killed outright leaves a file that says what it is; the time series
uncompressed), then again at the
end with the clearance and "status": "complete". A SimulationError (a located numerical fault)
writes what was computed with "status": "failed" and the message, then propagates; SIGINT or
SIGTERM during the time loop stops the run at the next step and writes what was computed with
"status": "interrupted", then raises results.Interrupted. Replay and plots are built from the
saved files only.
"""

from __future__ import annotations

import contextlib
import math
import signal
import threading
import time
from pathlib import Path

import numpy as np

from plfsep_mb.outputs import netcdf, results
from plfsep_mb.physics.geometry import quads_to_triangles
from plfsep_mb.physics.topology import JOINTS, SECTORS, sector_joint_indices
from plfsep_mb.run.simulate import (ENERGY_TERMS, RATE_KEYS, RATE_UNITS, CoupledModel, PushState, Recorder,
                                   SimulationError, build_coupled, energies, load_push_kernels, run_free_flight, run_push)


def sector_summary(rates: np.ndarray, rivet_failure_time: np.ndarray | None) -> list[dict]:
    """Per-sector separation quantities at the end of the push phase (DESIGN 4); rates (5, 3):
    c.g. speed, radial speed, pitch, yaw, roll rate per sector. Without rivet failure times (a push
    phase that failed) the release times are None."""
    out = []
    for k, name in enumerate(SECTORS):
        # a sector is released when the rivets of both its joints have all failed
        release = None
        if rivet_failure_time is not None:
            times = rivet_failure_time[list(sector_joint_indices(k))]
            release = float(np.nanmax(times)) if np.all(np.isfinite(times)) else None
        out.append({
            "name": name,
            "cg_velocity_m_s": float(rates[0, k]),
            "radial_velocity_m_s": float(rates[1, k]),
            "pitch_rate_deg_s": math.degrees(rates[2, k]),
            "yaw_rate_deg_s": math.degrees(rates[3, k]),
            "roll_rate_deg_s": math.degrees(rates[4, k]),
            "release_time_s": release,
        })
    return out


def build_summary(cm: CoupledModel, case, rec: Recorder, st: PushState | None, push_index: int, energy: dict,
                  clearance: dict | None, solver: dict, status: str = "complete", **extra) -> dict:
    """summary.json of a run (DESIGN 4) from the samples up to `push_index` (the end of the push
    phase, or the last sample of a push phase that stopped); `st` None: the push state is not
    available (a fault inside run_push), so rivet failure and release are unknown. `extra` (e.g.
    t_reached_s, error, intermediate) is added as is."""
    sectors = sector_summary(rec.rates[push_index], st.rivet_failure_time if st is not None else None)
    pressures = np.asarray(rec.pressure[: push_index + 1])
    peaks = pressures.max(axis=0) / 1e5
    summary = {
        "case": cm.case_name,
        "strands": cm.strands,
        "sectors": sectors,
        "mean": {"cg_velocity_m_s": float(np.mean([s["cg_velocity_m_s"] for s in sectors])),
                 "pitch_rate_deg_s": float(np.mean([s["pitch_rate_deg_s"] for s in sectors]))},
        "peak_pressure_bar": {label: float(p) for label, p in zip(cm.gas.station_labels, peaks)},
        "energy_J": {k: float(energy[k]) for k in ENERGY_TERMS},
        "clearance": clearance or {"min_m": None, "time_s": None, "sector": None, "body": None,
                                   "required_m": case.vehicle.required_clearance, "recontact": None,
                                   "verdict": None},
        "status": status,
        "solver": solver,
        "push_end_s": float(rec.t[push_index]),
        "released": bool(np.all(np.isfinite(st.rivet_failure_time))) if st is not None else None,
        **extra,
    }
    return summary


def energy_partition(energy: np.ndarray):
    """Energy time series for the results: `energy_*` partition the chemical charge energy,
    charge = Σ (energy_* sinks) + closure_error at every time; `transfer_*` are internal transfers
    (not part of the partition). Yields (name, values, note)."""
    e = {name: energy[:, i] for i, name in enumerate(ENERGY_TERMS)}
    yield "energy_charge", e["charge"], "chemical energy of the ignited charge (source)"
    yield "energy_ignition_loss", e["charge"] - e["gas_initial"], "not retained by the gas at ignition (Eqs 1-6)"
    gas0 = e["gas_internal"][0]
    yield "energy_gas_internal", e["gas_internal"] - gas0, "gas internal energy (above the initial ambient gas)"
    for name in ("vented", "heat_loss", "ambient_work", "rivet_work", "fold_work", "contact", "kinetic", "strain", "modal_kinetic",
                 "damping"):
        yield f"energy_{name}", e[name], name.replace("_", " ")
    yield "energy_potential", -e["gravity_work"], "potential energy gained against gravity"
    # the ambient gas present at t = 0 is a (tiny) source of its own: it is in gas_internal's offset
    yield "energy_closure_error", e["closure_error"], "charge minus the sum of the energy_* sinks"
    yield "transfer_gas_initial", e["gas_initial"], "internal energy deposited in the gas at ignition"
    yield "transfer_gas_work", e["gas_work"], "p dV work of the bellows gas"
    yield "transfer_bellows_work", e["bellows_work"], "work of the bellows thrust on the rails"


def snapshot_variables(cm: CoupledModel, rec: Recorder, snapshots: int = 8) -> dict:
    """snapshot_time and snapshot_displacement of the results (the elastic displacement of the mesh
    vertices at `snapshots` push-phase samples); {} for a rigid run or no push sample."""
    push = np.flatnonzero(np.asarray(rec.phase) == 0)
    if not (cm.elastic and push.size):
        return {}
    pick = np.unique(np.linspace(0, push[-1], snapshots).round().astype(int))
    disp = np.stack([np.einsum("vim,km->kvi", cm.modal.vertex_shapes, rec.Q[i]) for i in pick])
    return {"snapshot_time": ("snapshot", np.asarray(rec.t)[pick], {"units": "s"}),
            "snapshot_displacement": (("snapshot", "sector", "vertex", "xyz"), disp, {"units": "m"})}


def results_series(cm: CoupledModel, case, rec: Recorder, st: PushState | None,
                   snapshot: dict | None = None) -> results.Series:
    """The results dataset of a run (layout: plfsep_mb.outputs.results), as a Series; `st` None (a
    push phase that failed): without rivet_failure_time. `snapshot`: snapshot_variables made before
    (the push samples they come from do not change after the push phase: 0.025 s a run saves)."""
    mm = cm.modal
    n_stations = len(case.outputs.stations)
    labels = [lab.split("@")[1] for lab in cm.gas.station_labels[:n_stations]]
    t = np.asarray(rec.t)
    pressure = np.asarray(rec.pressure).reshape(len(t), 3, n_stations)
    rates = np.asarray(rec.rates)
    energy = np.asarray(rec.energy)
    data = {
        "phase": ("time", np.asarray(rec.phase, dtype=np.int8)),
        "station_pressure": (("time", "joint", "station"), pressure, {"units": "Pa"}),
        "sector_position": (("time", "sector", "xyz"), np.asarray(rec.position), {"units": "m"}),
        "sector_quaternion": (("time", "sector", "quat"), np.asarray(rec.quaternion)),
        "sector_velocity": (("time", "sector", "xyz"), np.asarray(rec.velocity), {"units": "m/s"}),
        "sector_omega": (("time", "sector", "xyz"), np.asarray(rec.omega), {"units": "rad/s"}),
        **{key: (("time", "sector"), rates[:, i], {"units": unit})
           for i, (key, unit) in enumerate(zip(RATE_KEYS, RATE_UNITS))},
        "vehicle_position": (("time", "xyz"), np.asarray(rec.vehicle), {"units": "m"}),
        "rivet_s": ("rivet", cm.rivet_s, {"units": "m"}),
        **({"rivet_failure_time": (("joint", "rivet"), st.rivet_failure_time, {"units": "s"})}
           if st is not None else {}),
        "mesh_vertices": (("vertex", "xyz"), mm.vertices, {"units": "m"}),
        "mesh_faces": (("face", "corner"), quads_to_triangles(mm.faces).astype(np.int32)),
        "sector_mesh_rotation": (("sector", "row", "col"), cm.R0),
        "mode_frequency_hz": ("mode", mm.final_frequencies_hz, {"units": "Hz"}),
    }
    for name, values, note in energy_partition(energy):
        data[name] = ("time", values, {"units": "J", "note": note})
    data.update(snapshot_variables(cm, rec) if snapshot is None else snapshot)
    series = results.Series(
        data, coords={"time": ("time", t, {"units": "s"}), "joint": list(JOINTS), "station": labels,
                      "sector": list(SECTORS), "xyz": ["x", "y", "z"], "quat": ["qx", "qy", "qz", "qw"]},
        attrs={"case": cm.case_name, "strands": cm.strands, "case_json": case.model_dump_json()})
    return series


class MissingPartError(RuntimeError):
    """A part of the package a run was asked for does not import (named in the message)."""


class _StopSignals:
    """SIGINT / SIGTERM during a run (main thread only). Before the time loop (`live` False) a signal
    stops at once: nothing has been written. Inside it the signal is noted and `check`, called after
    every step, raises results.Interrupted there, so a step and a recorder sample are never cut in
    half and what was computed can be written whole."""

    def __init__(self):
        self.live = False
        self.hit: int | None = None

    def _handler(self, signum, frame):
        if not self.live:
            raise results.Interrupted(signum)
        self.hit = signum

    def check(self) -> None:
        if self.hit is not None:
            raise results.Interrupted(self.hit)

    @contextlib.contextmanager
    def installed(self):
        if threading.current_thread() is not threading.main_thread():  # e.g. a dask worker thread
            yield self
            return
        previous = {s: signal.signal(s, self._handler) for s in results.STOP_SIGNALS}
        try:
            yield self
        finally:
            for s, handler in previous.items():
                signal.signal(s, handler)


def check_free_flight_state(t: float, q, v, Q, V) -> None:
    """Raise a SimulationError naming the time, the sector and the quantity if the free-flight state
    is not finite (the push phase is checked by its kernels; the free flight has no kernel status)."""
    if math.isfinite(float(np.add.reduce(q)) + float(np.add.reduce(v)) + float(np.add.reduce(Q))
                     + float(np.add.reduce(V))):
        return  # a NaN or an infinity makes the sum one (3 of 7.5 µs per step; an overflow is looked at below)
    for name, x, width in (("pose", q, 7), ("twist", v, 6), ("modal coordinate", Q, None),
                           ("modal velocity", V, None)):
        x = np.asarray(x).reshape(3, -1) if width is None else np.asarray(x).reshape(3, width)
        if x.size and not np.isfinite(x).all():
            k, i = map(int, np.argwhere(~np.isfinite(x))[0])
            raise SimulationError(f"t = {t:.6f} s: non-finite {name} component {i} = {float(x[k, i])!r} "
                                  f"at sector {SECTORS[k]} (free flight)")


def run_case(case, out_dir: Path | None, progress=None, elastic: bool = True, free_flight: bool = True,
             clearance: bool = True, modal=None, sector_mass_scale=None, sector_cg_offset=None) -> results.Result:
    """Run a validated case end to end; write the run directory if `out_dir` is given.

    progress(phase: str, t: float, t_end: float) is called as the run advances. `modal` (a
    ModalModel), `sector_mass_scale` and `sector_cg_offset` go to `build_coupled` (studies share one
    modal model and disperse the rigid mass properties). Raises SimulationError (after writing the
    partial results, "status": "failed") or results.Interrupted (after writing them with "status":
    "interrupted"; or after the complete results, when the signal came once the time loop was done).
    """
    if out_dir is not None:
        results.clear_run_dir(out_dir)
    stop = _StopSignals()
    with stop.installed():
        result = _run(case, out_dir, progress, elastic, free_flight, clearance, modal, sector_mass_scale,
                      sector_cg_offset, stop)
        stop.check()  # a signal after the time loop: the complete results are written, then stop
    return result


def _run(case, out_dir, progress, elastic, free_flight, clearance, modal, sector_mass_scale, sector_cg_offset,
         stop: _StopSignals) -> results.Result:
    ClearanceCheck = None
    if free_flight and clearance:  # before the build: a missing part must not cost one
        try:
            from plfsep_mb.clearance.run_check import ClearanceCheck
        except ImportError as exc:  # never a quiet "clearance": null
            raise MissingPartError(f"clearance: expected module {exc.name or '?'} to import; given "
                                   f"{type(exc).__name__}: {exc} (repair the installation)") from None
    t_start = time.perf_counter()
    cm = build_coupled(case, elastic=elastic, modal=modal, sector_mass_scale=sector_mass_scale,
                       sector_cg_offset=sector_cg_offset)
    rec = Recorder()
    cb = (lambda t, tend: progress("push", t, tend)) if progress else None
    # the clearance check observes every integrator state of the run (plfsep_mb.clearance.run_check)
    checker = ClearanceCheck(cm, case) if ClearanceCheck is not None else None

    def on_push_step(t, q, Q, V):
        stop.check()
        if checker is not None:
            checker.on_push_step(t, q, Q, V)

    def on_free_flight_step(t, q, v, Q, V):
        stop.check()
        check_free_flight_state(t, q, v, Q, V)
        if checker is not None:
            checker.on_free_flight_step(t, q, v, Q, V)

    solver = {"dt_s": cm.dt, "steps": 0, "wall_s": 0.0, "push_wall_s": None, "free_flight_dt_s": cm.free_dt}
    st, e_push, push_index, snapshot = None, None, None, None
    run_series, deflation = None, None
    stop.live = True
    try:
        # the compiled push kernels loaded (or compiled) before the push's clock starts: a per-process
        # cost like the imports, reported apart
        solver["kernel_load_s"] = load_push_kernels(cm)
        st, data, info = run_push(cm, rec, cb, on_step=on_push_step)
        push_index = len(rec.t) - 1
        e_push = energies(cm, data, st)
        snapshot = snapshot_variables(cm, rec)
        solver.update({"steps": info["steps"], "wall_s": time.perf_counter() - t_start,
                       "push_wall_s": info["wall_s"]})
        if free_flight and out_dir is not None:
            # intermediate: the separation results survive a run killed in the free flight, and say what they
            # are; uncompressed, as the final write replaces it within a second (0.08 s less)
            summary = build_summary(cm, case, rec, st, push_index, e_push, None, solver, "interrupted",
                                    intermediate=True, t_reached_s=float(rec.t[push_index]))
            results.save(results.Result(summary, results_series(cm, case, rec, st, snapshot=snapshot)), out_dir,
                         compress=False)
        clearance_summary, clearance_series = None, None
        if free_flight:
            cb = (lambda t, tend: progress("free flight", t, tend)) if progress else None
            if checker is not None:
                checker.push_finished(st.v)
            ff = run_free_flight(cm, st, rec, cb, on_sample=on_free_flight_step)
            solver["steps"] += ff["steps"]
            solver["free_flight_wall_s"] = ff["wall_s"]
            if ff["groups"]:
                solver["locked_groups"] = ff["groups"]
                solver["lock_loss_J"] = ff["lock_loss_J"]
            if checker is not None:
                groups = [[SECTORS.index(s) for s in g] for g in ff["groups"]]
                # the run's series is final: its chunks are deflated on a second thread while the check runs
                run_series = results_series(cm, case, rec, st, snapshot=snapshot)
                deflation = netcdf.Deflation(run_series.variables) if out_dir is not None else None
                clearance_summary, clearance_series = checker.finish(groups, t_run=np.asarray(rec.t))
    except SimulationError as exc:
        st = st if st is not None else getattr(exc, "push_state", None)
        _save_partial(cm, case, rec, st, push_index, e_push, solver, out_dir, t_start, "failed", error=str(exc))
        raise
    except results.Interrupted as exc:
        st = st if st is not None else getattr(exc, "push_state", None)
        _save_partial(cm, case, rec, st, push_index, e_push, solver, out_dir, t_start, "interrupted",
                      signal=signal.Signals(exc.signum).name)
        raise
    solver["wall_s"] = time.perf_counter() - t_start
    summary = build_summary(cm, case, rec, st, push_index, e_push, clearance_summary, solver)
    series = (run_series.merged(clearance_series) if run_series is not None
              else results_series(cm, case, rec, st, snapshot=snapshot))
    result = results.Result(summary, series)
    if out_dir is not None:
        results.save(result, out_dir, deflation=deflation)
    return result


def _save_partial(cm, case, rec: Recorder, st, push_index, e_push, solver: dict, out_dir, t_start: float,
                  status: str, **extra) -> None:
    """Write what was computed up to the last recorded sample, marked `status` (no clearance: a
    verdict on part of the flight is not one). Nothing to write before the first sample."""
    if out_dir is None or not rec.t:
        return
    if push_index is None:  # stopped inside the push phase: run_push handed its state to the error
        push_index = len(rec.t) - 1
        e_push = dict(zip(ENERGY_TERMS, rec.energy[push_index]))
        steps = st.steps if st is not None else int(round(rec.t[push_index] / cm.dt))
        solver = {**solver, "steps": steps}
    else:  # in the free flight every step is a sample
        solver = {**solver, "steps": solver["steps"] + int(np.sum(np.asarray(rec.phase) == 1))}
    solver["wall_s"] = time.perf_counter() - t_start
    summary = build_summary(cm, case, rec, st, push_index, e_push, None, solver, status,
                            t_reached_s=float(rec.t[-1]), **extra)
    results.save(results.Result(summary, results_series(cm, case, rec, st)), out_dir)
