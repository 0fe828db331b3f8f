"""In-situ per-step profile of the push phase (not a test), thread CPU time in us/step.

    python benchmarks/bench_push_step.py [CASE] [--repeat N] [--steps N]

* real: the push loop as `run_push` runs it (`simulate.push_step`'s parts timed one by one):
  step_forces (core.push.forces_and_loads), step_rigid (pin.aba + rigid_increment + pin.integrate),
  step_advance (core.push.advance: modes, openings, bellows path, gas) and check_elastic_limit (a
  call of its own before issue 13's session 6, since then inside advance);
* gas: the same push with `core.gas.gas_step` timed on its own (advance replayed as its kernels:
  the modes, kinematics, v, bellows_gas_opening, then gas_step), to split the gas off;
  non-gas = the real loop's total - that gas (gas_step does the same work in both pushes);
  replay non-gas = the replay's total - its gas, the figure before session 7 (its extra kernel
  calls and NumPy steps make it an upper bound).
Windows: steps 1-1500 (every rivet intact; titan4-flight's fail by step ~1965), 3000-4000 (all
failed) and all the --steps (5596 by default: titan4-flight's whole push). Each figure is the minimum over --repeat pushes in one warm process (a first untimed push
loads the numba cache), to take the least disturbed run on a shared machine; with --per-step-min,
each step's minimum over the pushes, then their mean over the window (steadier under a varying load:
a disturbance costs only the steps it hits in the push it hits).
"""
from __future__ import annotations

import argparse
import inspect
import time

import numpy as np

from plfsep_mb.core import gas as core_gas, modal as core_modal, push as core
from plfsep_mb.inputs.case import load_case
from plfsep_mb.physics.gas import network as gasnet
from plfsep_mb.run import simulate as sim

# before this change the push loop checked the elastic limit in a call of its own
CHECK_SEPARATE = "check_elastic_limit(" in inspect.getsource(sim.push_step)
WINDOWS = {"early 1-1500": (1, 1500), "late 3000-4000": (3000, 4000), "all": (1, None)}
clock = time.thread_time


def _advance_replayed(cm, st, w, out):
    """step_advance as its kernels, gas_step timed alone (out['gas'] += its time)."""
    dt = cm.dt
    gm, gs = cm.gas.model, st.gas
    par, ipar, cells, link_ab, link_cda = gm.packed
    fm = w.f_modal.ravel()
    Qf, Vf = st.Q.reshape(-1), st.V.reshape(-1)
    core_modal.modal_step(cm.rec_push.coef, Qf, Vf, fm, fm, Qf, Vf)
    st.delta_prev[:] = st.delta
    sim._kinematics(cm, st)
    for k in range(3):
        st.v[6 * k:6 * k + 3] = st.R[k].T @ w.v_w[k]
        st.v[6 * k + 3:6 * k + 6] = w.w[k]
    n = 3 * cm.n_cells
    d0, rate = np.empty(n), np.empty(n)
    core.bellows_gas_opening(cm.bellows_rule, st.steps, dt, cm.n_cells, st.delta, st.delta_prev, st.engaged,
                             st.f_bellows, cm.engage_limit, cm.min_gas_opening, st.d_gas, d0, rate, st.ledger)
    t0 = clock()
    status = core_gas.gas_step(par, ipar, cells, link_ab, link_cda, gs.m.reshape(-1), gs.U.reshape(-1),
                               gs.opening.reshape(-1), gs.ignited.reshape(-1), gs.ledger, gs.wall,
                               *gasnet.work_arrays(gm, gs), st.t, dt, d0, rate, w.info)
    out["gas"] += clock() - t0
    assert status == 0, status
    gs.t = st.t + dt
    st.t += dt
    st.steps += 1


def push_profile(cm, n_steps: int, replay: bool) -> dict:
    """{part: (n_steps,) us} of one push of n_steps, step by step."""
    st = sim.initial_push_state(cm)
    data = cm.pin_model.createData()
    w = sim._Work(cm)
    acc = {}
    for n in range(1, n_steps + 1):
        t = {"gas": 0.0}
        t0 = clock()
        sim.step_forces(cm, st, w)
        t1 = clock()
        sim.step_rigid(cm, data, st, w)
        t2 = clock()
        if replay:
            _advance_replayed(cm, st, w, t)
        else:
            sim.step_advance(cm, st, w)
        t3 = clock()
        if CHECK_SEPARATE or replay:
            sim.check_elastic_limit(cm, st.t, st.Q, w.info)
        t4 = clock()
        parts = {"forces": t1 - t0, "rigid": t2 - t1, "advance": t3 - t2, "check": t4 - t3,
                 "total": t4 - t0, "gas": t["gas"]}
        for k, v in parts.items():
            acc.setdefault(k, np.empty(n_steps))[n - 1] = v * 1e6
    return acc


def windows(per_step: dict) -> dict:
    """{window: {part: mean us/step over the window}} of push_profile's step-by-step times (WINDOWS and
    the whole profile, "all")."""
    return {name: {k: float(v[a - 1:b].mean()) for k, v in per_step.items()} for name, (a, b) in WINDOWS.items()}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("case", nargs="?", default="titan4-flight")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--steps", type=int, default=5596)
    ap.add_argument("--per-step-min", action="store_true",
                    help="each step's minimum over the pushes, then the window mean (else the minimum of the window means)")
    a = ap.parse_args(argv)
    cm = sim.build_coupled(load_case(a.case))
    push_profile(cm, 200, False)            # warm: numba cache loads
    best = {}
    for replay in (False, True):
        runs = [push_profile(cm, a.steps, replay) for _ in range(a.repeat)]
        if a.per_step_min:
            runs = [{k: np.min([r[k] for r in runs], axis=0) for k in runs[0]}]
        for run in runs:
            for name, parts in windows(run).items():
                # the gas and the same push's total without it (the load is common to both) from the
                # replay; the parts of the step from the real loop
                parts = ({"gas": parts["gas"], "replay non-gas": parts["total"] - parts["gas"]} if replay
                         else {k: v for k, v in parts.items() if k != "gas"})
                for k, v in parts.items():
                    best[(name, k)] = min(best.get((name, k), np.inf), v)
    for name in WINDOWS:
        best[(name, "non-gas")] = best[(name, "total")] - best[(name, "gas")]
    how = "per-step min" if a.per_step_min else "min"
    print(f"{a.case}: us/step (thread CPU, {how} of {a.repeat} pushes)")
    cols = ("forces", "rigid", "advance", "check", "total", "gas", "non-gas", "replay non-gas")
    print(f"{'window':16s}" + "".join(f"{c:>9s}" for c in cols[:-1]) + f"{cols[-1]:>16s}")
    for name in WINDOWS:
        print(f"{name:16s}" + "".join(f"{best[(name, c)]:9.1f}" for c in cols[:-1]) + f"{best[(name, cols[-1])]:16.1f}")


if __name__ == "__main__":
    main()
