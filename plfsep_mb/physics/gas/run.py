"""`plfsep gas` job: the joint gas network alone, rails blocked or following a prescribed opening.

`run_gas(case, out_dir, opening="blocked" | path) -> dict` writes into out_dir:

* `pressures.csv` - `t_s`, then one column per station `<joint>@<station_in>` (J1@0 ... J3@653):
  bellows (subcell C) pressure in Pa, sampled every `solver.output_interval`.
* `gas.json` - case, settings, `mass_closure` and `energy_closure` (relative errors of
  initial + charge = in gas + vented, and initial + charge = in gas + vented + heat loss + p dV work),
  `peak_pressure_bar` and `peak_time_s` per station (peaks taken over every step, not only the
  samples), the energy/mass ledger (J, kg), the charge gas state, wall time.
* `station_pressures.png` - the station pressures, one panel per joint.

The run lasts `solver.push_t_max` at step `solver.dt` (overridable).

Opening CSV format (`--opening FILE.csv`), all SI:

    # lines starting with '#' are comments
    t_s,0.0,8.0,17.68
    0.000,0.0,0.0,0.0
    0.005,0.002,0.004,0.002
    0.010,0.040,0.045,0.040

The header's first field is `t_s`; every other field is an arc length s (m) along the joint from
the base. A field may be prefixed with a joint name (`J2:8.0`) to apply to that joint only;
unprefixed columns apply to every joint without prefixed columns of its own. Each row is a time
(s, strictly increasing) and the rail opening delta (m) at those s. The opening of a gas cell is
linearly interpolated in s (held constant beyond the first/last column) and in t (held constant
before the first and after the last row); its rate is the slope of the time interval.
"""
from __future__ import annotations

import csv
import json
import math
import time
from pathlib import Path

import numpy as np

from . import network as nw
from .params import JOINTS, setup_from_case

__all__ = ["GasInputError", "OpeningHistory", "read_opening_csv", "run_gas"]


class GasInputError(ValueError):
    """Bad input to the gas job (opening file), reported as one message."""


class OpeningHistory:
    """Prescribed opening delta(s, t) per joint: `at(t) -> (delta (J, n) m, rate (J, n) m/s)`."""

    def __init__(self, times, values):
        self.times = np.asarray(times, dtype=float)       # (nt,)
        self.values = np.asarray(values, dtype=float)     # (nt, J, n) on the cell centres

    def at(self, t):
        """(delta (J, n) m, d delta/dt (J, n) m/s) at time t (s): piecewise linear in t."""
        tt = self.times
        if t <= tt[0] or tt.size == 1:
            return self.values[0], np.zeros_like(self.values[0])
        if t >= tt[-1]:
            return self.values[-1], np.zeros_like(self.values[-1])
        k = int(np.searchsorted(tt, t, side="right")) - 1
        slope = (self.values[k + 1] - self.values[k]) / (tt[k + 1] - tt[k])
        return self.values[k] + slope * (t - tt[k]), slope


def read_opening_csv(path, s_cells, joint_names=JOINTS) -> OpeningHistory:
    """Read an opening history (format in the module docstring) onto cell centres s_cells (J, n) m."""
    path = Path(path)
    if not path.is_file():
        raise GasInputError(f"opening file {path}: no such file (expected a CSV of t_s and arc lengths s in m)")
    with path.open(newline="") as f:
        rows = [r for r in csv.reader(f) if r and not r[0].lstrip().startswith("#")]
    if len(rows) < 2:
        raise GasInputError(f"opening file {path}: expected a header row and at least one data row")
    header = [h.strip() for h in rows[0]]
    if header[0] != "t_s" or len(header) < 2:
        raise GasInputError(f"opening file {path}: header must start with 't_s' followed by arc lengths "
                            f"(m); got {','.join(header)!r}")
    cols = []  # (joint or None, s)
    for h in header[1:]:
        joint, _, sval = h.rpartition(":")
        joint = joint.strip() or None
        if joint is not None and joint not in joint_names:
            raise GasInputError(f"opening file {path}: column {h!r}: unknown joint {joint!r} "
                                f"(expected one of {', '.join(joint_names)})")
        try:
            s = float(sval)
        except ValueError:
            raise GasInputError(f"opening file {path}: column {h!r}: expected an arc length in m") from None
        if not math.isfinite(s) or s < 0:
            raise GasInputError(f"opening file {path}: column {h!r}: arc length must be >= 0 m")
        cols.append((joint, s))
    try:
        data = np.array([[float(x) for x in r] for r in rows[1:]], dtype=float)
    except ValueError as exc:
        raise GasInputError(f"opening file {path}: non-numeric value ({exc})") from None
    if data.ndim != 2 or data.shape[1] != len(header):
        raise GasInputError(f"opening file {path}: every row needs {len(header)} values")
    if not np.all(np.isfinite(data)):
        raise GasInputError(f"opening file {path}: values must be finite")
    t = data[:, 0]
    if np.any(np.diff(t) <= 0):
        raise GasInputError(f"opening file {path}: t_s must be strictly increasing")
    J = len(joint_names)
    s_cells = np.asarray(s_cells, dtype=float)
    values = np.empty((len(t), J, s_cells.shape[1]))
    for j, name in enumerate(joint_names):
        own = [k for k, (jn, _) in enumerate(cols) if jn == name]
        use = own or [k for k, (jn, _) in enumerate(cols) if jn is None]
        if not use:
            raise GasInputError(f"opening file {path}: no column applies to joint {name} "
                                f"(add unprefixed columns or '{name}:<s>' columns)")
        s = np.array([cols[k][1] for k in use])
        order = np.argsort(s)
        s = s[order]
        if np.any(np.diff(s) <= 0):
            raise GasInputError(f"opening file {path}: repeated arc length for joint {name}")
        v = data[:, 1:][:, np.array(use)[order]]
        for r in range(len(t)):
            values[r, j] = np.interp(s_cells[j], s, v[r])
    return OpeningHistory(t, values)


def _plot(path, t, p, labels):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    joints = sorted({lab.split("@")[0] for lab in labels})
    fig, axes = plt.subplots(len(joints), 1, figsize=(8, 2.6 * len(joints)), sharex=True, squeeze=False)
    for ax, jn in zip(axes[:, 0], joints):
        for k, lab in enumerate(labels):
            if lab.startswith(jn + "@"):
                ax.plot(t * 1e3, p[:, k] / 1e5, label=f"{lab.split('@')[1]} in")
        ax.set_ylabel(f"{jn} bellows p (bar)")
        ax.grid(True, alpha=0.3)
        ax.legend(loc="upper right", fontsize=8, title="station")
    axes[-1, 0].set_xlabel("t (ms)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def run_gas(case, out_dir, opening="blocked", *, t_end=None, dt=None, mixing_rule=None, method="euler",
            plot=True) -> dict:
    """Run the gas network for a Case (or case name/path) and write the job files; returns gas.json.

    opening: "blocked" (rails held, delta = 0) or a CSV path (module docstring). t_end, dt (s)
    default to case.solver.push_t_max and case.solver.dt; mixing_rule to case.gas.mixing_rule.
    """
    if isinstance(case, (str, Path)):
        from plfsep_mb.inputs.case import load_case
        case = load_case(case)
    setup = setup_from_case(case, mixing_rule=mixing_rule, method=method)
    model = setup.model
    dt = float(dt or case.solver.dt)
    t_end = float(t_end or case.solver.push_t_max)
    every = max(1, int(round(case.solver.output_interval / dt)))
    if isinstance(opening, str) and opening == "blocked":
        history = None
        opening_desc = "blocked"
    else:
        history = read_opening_csv(opening, model.s_center, model.joint_names)
        opening_desc = str(opening)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)

    J, n = model.n_joints, model.n_cells
    zero = np.zeros((J, n))
    delta0 = zero if history is None else history.at(0.0)[0]
    state = nw.initial_state(model, opening=delta0)
    sj, scell = setup.station_joint, setup.station_cell
    n_steps = int(math.ceil(t_end / dt - 1e-9))
    peak = np.zeros(len(setup.station_labels))
    peak_t = np.zeros_like(peak)
    ts, ps = [0.0], [nw.bellows_pressure(model, state)[sj, scell]]
    wall0 = time.perf_counter()
    t = 0.0
    for k in range(n_steps):
        if history is None:
            delta, rate = zero, zero
        else:
            delta, rate = history.at(t)
        nw.step(model, state, t, dt, delta, rate)
        t = (k + 1) * dt
        pc = nw.bellows_pressure(model, state)[sj, scell]
        up = pc > peak
        if up.any():
            peak = np.where(up, pc, peak)
            peak_t = np.where(up, t, peak_t)
        if (k + 1) % every == 0 or k + 1 == n_steps:
            ts.append(t)
            ps.append(pc)
    wall = time.perf_counter() - wall0
    ts = np.array(ts)
    ps = np.array(ps)

    labels = list(setup.station_labels)
    with (out_dir / "pressures.csv").open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["t_s"] + labels)
        for tk, row in zip(ts, ps):
            w.writerow([f"{tk:.9g}"] + [f"{x:.6g}" for x in row])
    audit = nw.energy_audit(model, state)
    g = setup.charge
    result = {
        "case": case.name,
        "opening": opening_desc,
        "mixing_rule": model.mixing_rule,
        "method": model.method,
        "dt_s": dt, "t_end_s": t_end, "steps": n_steps, "substeps": state.substeps,
        "cells_per_joint": n, "joint_length_m": setup.joint_length,
        "mass_closure": audit["mass_closure"],
        "energy_closure": audit["energy_closure"],
        "peak_pressure_bar": {lab: float(p / 1e5) for lab, p in zip(labels, peak)},
        "peak_time_s": {lab: float(tp) for lab, tp in zip(labels, peak_t)},
        "station_s_m": {lab: float(s) for lab, s in zip(labels, setup.station_s)},
        "energy_J": {"charge": audit["charge_energy_J"], "chemical": audit["chemical_energy_J"],
                     "gas_initial": audit["initial_energy_J"], "gas_final": audit["gas_energy_J"],
                     "vented": audit["vented_energy_J"], "heat_loss": audit["heat_loss_J"],
                     "work": audit["work_J"]},
        "mass_kg": {"charge": audit["charge_mass_kg"], "gas_initial": audit["initial_mass_kg"],
                    "gas_final": audit["gas_mass_kg"], "vented": audit["vented_mass_kg"]},
        "charge_gas": {"temperature_K": g.temperature, "pressure_bar": g.pressure / 1e5,
                       "density_kg_m3": g.density, "mass_per_length_kg_m": g.mass_per_length,
                       "T1_prime_K": g.T1_prime, "T12_K": g.T12, "R_J_kgK": g.R, "cv_J_kgK": g.cv,
                       "gamma": g.gamma},
        "wall_s": wall,
    }
    (out_dir / "gas.json").write_text(json.dumps(result, indent=2) + "\n")
    if plot:
        _plot(out_dir / "station_pressures.png", ts, ps, labels)
    return result
