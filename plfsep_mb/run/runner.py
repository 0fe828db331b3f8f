"""One run, end to end: case → coupled push phase → free flight with clearance → run directory.

Writes, as it goes, into the run directory: `summary.json` and `timeseries.nc` at the end of the
push phase (so an interrupted free flight loses nothing of the separation results), then again
with the clearance at the end. Replay and plots are built from the saved files only.
"""

from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np
import xarray as xr

from plfsep_mb.outputs import results
from plfsep_mb.physics.geometry import quads_to_triangles
from plfsep_mb.physics.topology import JOINTS, SECTORS, sector_joint_indices
from plfsep_mb.run.simulate import (ENERGY_TERMS, CoupledModel, PushState, Recorder, build_coupled, energies,
                                run_free_flight, run_push)


def sector_summary(rates: np.ndarray, st: PushState) -> list[dict]:
    """Per-sector separation quantities at the end of the push phase (DESIGN 4); rates (5, 3):
    c.g. speed, radial speed, pitch, yaw, roll rate per sector."""
    out = []
    for k, name in enumerate(SECTORS):
        # a sector is released when the rivets of both its joints have all failed
        joints = list(sector_joint_indices(k))
        times = st.rivet_failure_time[joints]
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


def build_summary(cm: CoupledModel, case, rec: Recorder, st: PushState, push_index: int, energy: dict,
                  clearance: dict | None, solver: dict) -> dict:
    sectors = sector_summary(rec.rates[push_index], st)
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
        "solver": solver,
        "push_end_s": float(rec.t[push_index]),
        "released": bool(np.all(np.isfinite(st.rivet_failure_time))),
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
    for name in ("vented", "heat_loss", "ambient_work", "rivet_work", "contact", "kinetic", "strain", "modal_kinetic",
                 "damping"):
        yield f"energy_{name}", e[name], name.replace("_", " ")
    yield "energy_potential", -e["gravity_work"], "potential energy gained against gravity"
    # the ambient gas present at t = 0 is a (tiny) source of its own: it is in gas_internal's offset
    yield "energy_closure_error", e["closure_error"], "charge minus the sum of the energy_* sinks"
    yield "transfer_gas_initial", e["gas_initial"], "internal energy deposited in the gas at ignition"
    yield "transfer_gas_work", e["gas_work"], "p dV work of the bellows gas"
    yield "transfer_bellows_work", e["bellows_work"], "work of the bellows thrust on the rails"


def to_dataset(cm: CoupledModel, case, rec: Recorder, st: PushState, snapshots: int = 8,
               clearance_ds: xr.Dataset | None = None) -> xr.Dataset:
    """The results dataset of a run (layout: plfsep_mb.outputs.results)."""
    mm = cm.modal
    n_stations = len(case.outputs.stations)
    labels = [lab.split("@")[1] for lab in cm.gas.station_labels[:n_stations]]
    t = np.asarray(rec.t)
    pressure = np.asarray(rec.pressure).reshape(len(t), 3, n_stations)
    rates = np.asarray(rec.rates)
    energy = np.asarray(rec.energy)
    ds = xr.Dataset(
        {
            "phase": ("time", np.asarray(rec.phase, dtype=np.int8)),
            "station_pressure": (("time", "joint", "station"), pressure, {"units": "Pa"}),
            "sector_position": (("time", "sector", "xyz"), np.asarray(rec.position), {"units": "m"}),
            "sector_quaternion": (("time", "sector", "quat"), np.asarray(rec.quaternion)),
            "sector_velocity": (("time", "sector", "xyz"), np.asarray(rec.velocity), {"units": "m/s"}),
            "sector_omega": (("time", "sector", "xyz"), np.asarray(rec.omega), {"units": "rad/s"}),
            "cg_velocity": (("time", "sector"), rates[:, 0], {"units": "m/s"}),
            "radial_velocity": (("time", "sector"), rates[:, 1], {"units": "m/s"}),
            "pitch_rate": (("time", "sector"), rates[:, 2], {"units": "rad/s"}),
            "yaw_rate": (("time", "sector"), rates[:, 3], {"units": "rad/s"}),
            "roll_rate": (("time", "sector"), rates[:, 4], {"units": "rad/s"}),
            "vehicle_position": (("time", "xyz"), np.asarray(rec.vehicle), {"units": "m"}),
            "rivet_s": ("rivet", cm.rivet_s, {"units": "m"}),
            "rivet_failure_time": (("joint", "rivet"), st.rivet_failure_time, {"units": "s"}),
            "mesh_vertices": (("vertex", "xyz"), mm.vertices, {"units": "m"}),
            "mesh_faces": (("face", "corner"), quads_to_triangles(mm.faces).astype(np.int32)),
            "sector_mesh_rotation": (("sector", "row", "col"), cm.R0),
            "mode_frequency_hz": ("mode", mm.final_frequencies_hz, {"units": "Hz"}),
        },
        coords={"time": ("time", t, {"units": "s"}), "joint": list(JOINTS), "station": labels,
                "sector": list(SECTORS), "xyz": ["x", "y", "z"], "quat": ["qx", "qy", "qz", "qw"]},
    )
    for name, values, note in energy_partition(energy):
        ds[name] = ("time", values, {"units": "J", "note": note})
    push = np.flatnonzero(np.asarray(rec.phase) == 0)
    if cm.elastic and push.size:
        pick = np.unique(np.linspace(0, push[-1], snapshots).round().astype(int))
        disp = np.stack([np.einsum("vim,km->kvi", mm.vertex_shapes, rec.Q[i]) for i in pick])
        ds["snapshot_time"] = ("snapshot", t[pick], {"units": "s"})
        ds["snapshot_displacement"] = (("snapshot", "sector", "vertex", "xyz"), disp, {"units": "m"})
    if clearance_ds is not None:
        ds = ds.merge(clearance_ds)
    ds.attrs.update({"case": cm.case_name, "strands": cm.strands, "case_json": case.model_dump_json()})
    return ds


def run_case(case, out_dir: Path | None, progress=None, elastic: bool = True, free_flight: bool = True,
             clearance: bool = True, modal=None, sector_mass_scale=None, sector_cg_offset=None) -> results.Result:
    """Run a validated case end to end; write the run directory if `out_dir` is given.

    progress(phase: str, t: float, t_end: float) is called as the run advances. `modal` (a
    ModalModel), `sector_mass_scale` and `sector_cg_offset` go to `build_coupled` (studies share one
    modal model and disperse the rigid mass properties).
    """
    t_start = time.perf_counter()
    cm = build_coupled(case, elastic=elastic, modal=modal, sector_mass_scale=sector_mass_scale,
                       sector_cg_offset=sector_cg_offset)
    rec = Recorder()
    cb = (lambda t, tend: progress("push", t, tend)) if progress else None
    # the clearance check observes every integrator state of the run (plfsep_mb.clearance.run_check)
    checker = None
    if free_flight and clearance:
        from plfsep_mb.clearance.run_check import ClearanceCheck

        checker = ClearanceCheck(cm, case)
    st, data, info = run_push(cm, rec, cb, on_step=checker.on_push_step if checker is not None else None)
    push_index = len(rec.t) - 1
    e_push = energies(cm, data, st)
    solver = {"dt_s": cm.dt, "steps": info["steps"], "wall_s": time.perf_counter() - t_start,
              "push_wall_s": info["wall_s"], "free_flight_dt_s": cm.free_dt}
    summary = build_summary(cm, case, rec, st, push_index, e_push, None, solver)
    if out_dir is not None:
        results.save(results.Result(summary, to_dataset(cm, case, rec, st)), out_dir)
    clearance_summary, clearance_ds = None, None
    if free_flight:
        cb = (lambda t, tend: progress("free flight", t, tend)) if progress else None
        if checker is not None:
            checker.push_finished(st.v)
        ff = run_free_flight(cm, st, rec, cb, on_sample=checker.on_free_flight_step if checker else None)
        solver["steps"] += ff["steps"]
        solver["free_flight_wall_s"] = ff["wall_s"]
        if ff["groups"]:
            solver["locked_groups"] = ff["groups"]
            solver["lock_loss_J"] = ff["lock_loss_J"]
        if checker is not None:
            groups = [[SECTORS.index(s) for s in g] for g in ff["groups"]]
            clearance_summary, clearance_ds = checker.finish(groups, t_run=np.asarray(rec.t))
    solver["wall_s"] = time.perf_counter() - t_start
    summary = build_summary(cm, case, rec, st, push_index, e_push, clearance_summary, solver)
    result = results.Result(summary, to_dataset(cm, case, rec, st, clearance_ds=clearance_ds))
    if out_dir is not None:
        results.save(result, out_dir)
    return result
