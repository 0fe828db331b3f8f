"""Benchmark (not a test) of the compiled gas step, `core.gas.gas_step`.

    python benchmarks/bench_gas.py kernel [CASE] [--at 1500 4000] [--repeat 300]
    python benchmarks/bench_gas.py cold [CASE] [--at 1500 4000] [--repeat 300] [--evict-mb 8]
    python benchmarks/bench_gas.py network [--ms 30] [--method euler|heun] [--repeat 2]
    python benchmarks/bench_gas.py end-state FILE [--save]

* kernel: gas_step alone on the states the coupled push of CASE (default titan4-flight) hands it at
  the given steps: the inputs are captured in situ (`capture`), checked to reproduce the push's own
  step bit for bit, then the call is repeated from a restored copy (of the gas state and of the work
  arrays, whose caches the previous step left as in the push). Thread CPU time per call, median
  and minimum, and the same for each of the kernel's parts (each run `--repeat` times in a compiled
  loop on the same inputs; the parts that update the state in place are run on a scratch copy).
* cold: gas_step called from a compiled loop (no Python call: as `core.push.advance` calls it), each call
  timed by the time-stamp counter (wall time, so the minimum is the figure to read; it splits by it),
  after restoring the captured state and work arrays: hot (all in cache), after streaming --evict-mb MB
  (data and code cold, as after the structure side's pass over Phi in the push), and after the stream then
  the restore and a read of the packed model (only the code cold). Their differences split the in-situ
  loss into data and code; `kernel`'s figure over this one's hot is the Python call.
* network: 30 ms of the stand-alone three-joint network (`physics.gas.network.step`), blocked and
  moving rails, and the cProfile top entries.
* end-state: the push phase of titan4-flight and titan4-late-detonator (and titan4-flight with the
  regression fixture's old heat model); --save writes the final gas state (m, U, opening, ledger,
  wall) and the rigid state (q, v) to FILE (.npz), without it they are compared with FILE: equal bit
  for bit, or the largest difference in ulp of each array. Compare like with like: the same code gives
  different round-off (v 8e-16, m 1e-14 relative on titan4-flight) in a process that compiles the
  kernels and in one that loads them from numba's cache, so record and compare either both in a fresh
  NUMBA_CACHE_DIR (cold) or both with that cache present (warm):

      NUMBA_CACHE_DIR=/tmp/nb_old PYTHONPATH=<old tree> python benchmarks/bench_gas.py end-state old.npz --save
      NUMBA_CACHE_DIR=/tmp/nb_new python benchmarks/bench_gas.py end-state old.npz     # cold vs cold

  A reference from before session 8 holds the wall modes as (N, N_WALL): they are compared with the modes
  of today's (WALL_ROWS, N) (their kept sum has no counterpart there).
"""
from __future__ import annotations

import argparse
import cProfile
import io
import json
import pstats
import sys
import time
from pathlib import Path

import numpy as np
from llvmlite import ir
from numba import njit, types
from numba.extending import intrinsic

from plfsep_mb.core import gas as G
from plfsep_mb.core import heat as H
from plfsep_mb.core import push as core_push
from plfsep_mb.inputs.case import load_case
from plfsep_mb.physics.gas import network as nw
from plfsep_mb.physics.gas.params import setup_from_case

ROOT = Path(__file__).resolve().parent.parent
GAS_ARRAYS = ("m", "U", "opening", "ignited", "ledger", "wall")
END_CASES = {"titan4-flight": [], "titan4-late-detonator": [],
             "titan4-flight-old-heat": json.loads(
                 (ROOT / "tests" / "data" / "push_regression_latched.json").read_text())["overrides"]}


# --- kernel: gas_step on captured push states ---------------------------------------------------

def _gas_args(cm, gas, wk, lw):
    par, ipar, cells, link_ab, link_cda = cm.gas.model.packed
    return (par, ipar, cells, link_ab, link_cda, gas.m.reshape(-1), gas.U.reshape(-1), gas.opening.reshape(-1),
            gas.ignited.reshape(-1), gas.ledger, gas.wall, wk, lw)


def capture(case_name: str, at: list[int]):
    """The inputs gas_step receives in step n of the push of `case_name`, for n in `at`: a list of
    (n, gas state before, (wk, lw) before, t, dt, delta0, rate, gas state after), and the model."""
    from plfsep_mb.run import simulate as S

    cm = S.build_coupled(load_case(case_name))
    st = S.initial_push_state(cm)
    data = cm.pin_model.createData()
    w = S._Work(cm)
    out = []
    for n in range(1, max(at) + 1):
        if n not in at:
            S.push_step(cm, data, st, w)
            continue
        before = st.gas.copy()
        scratch = tuple(a.copy() for a in nw.work_arrays(cm.gas.model, st.gas))
        engaged, d_gas, steps, t = st.engaged.copy(), st.d_gas.copy(), st.steps, st.t
        S.push_step(cm, data, st, w)
        # the opening path of this step exactly as core.push.advance hands it to gas_step
        nc = cm.gas.model.n_joints * cm.n_cells
        d0, rate = np.empty(nc), np.empty(nc)
        core_push.bellows_gas_opening(cm.bellows_rule, steps, cm.dt, cm.n_cells, st.delta, st.delta_prev, engaged,
                                      st.f_bellows, cm.engage_limit, cm.min_gas_opening, d_gas, d0, rate, np.zeros(8))
        out.append((n, before, scratch, t, cm.dt, d0, rate, st.gas.copy()))
    return cm, out


def _restore(dst, src):
    for k in GAS_ARRAYS:
        np.copyto(getattr(dst, k), getattr(src, k))


@njit
def _loop_refresh(n, par, ipar, cells, link_ab, link_cda, delta, h, wk, lw, full):
    for _ in range(n):
        G._refresh(par, ipar, cells, link_ab, link_cda, delta, h, wk, lw, full)


@njit
def _loop_count(n, par, ipar, link_ab, m, U, wk, lw, t, dt, info):
    k = 0
    for _ in range(n):
        k += G._substep_count(par, m, U, wk, t, dt, info)[0]
    return k


@njit
def _loop_count_before_7(n, par, ipar, link_ab, m, U, wk, lw, t, dt, info):
    """The same for the code before session 7 (the count re-summed the C links' Cd A): for --old
    comparisons in its tree."""
    k = 0
    for _ in range(n):
        k += G._substep_count(par, ipar, link_ab, m, U, wk, lw, t, dt, info)[0]
    return k


@njit
def _loop_count_before_5(n, par, ipar, link_ab, m, U, wk, lw, t, dt, info):
    """The same for the code before session 5 (no ipar): for --old comparisons in its tree."""
    k = 0
    for _ in range(n):
        k += G._substep_count(par, link_ab, m, U, wk, lw, t, dt, info)[0]
    return k


@njit
def _loop_isentropic(n, par, cells, U, d_old, d_new, ledger, t, info):
    for _ in range(n):
        G._isentropic_C(par, cells, U, d_old, d_new, ledger, t, info)


@njit
def _loop_rates(n, par, link_ab, m, U, wk, lw, dm, dU):
    for _ in range(n):
        G._rates(par, link_ab, m, U, wk, lw, dm, dU)


@njit
def _loop_conductance(n, hp, T, wall, V_A, mdot, delta, hA, work):
    for _ in range(n):
        H.wall_conductance(hp, T, wall, V_A, mdot, delta, hA, work)


@njit
def _loop_surface(n, hp, wall, T_w0, out):
    for _ in range(n):
        H.surface_temperatures(hp, wall, T_w0, out)


@njit
def _loop_update(n, par, m, U, dm, dU, h, heat, warm, wk):
    """The update pass before session 6 (`_update_with_wall_heat`): for --old comparisons in its tree."""
    for _ in range(n):
        G._update_with_wall_heat(par, m, U, dm, dU, h, heat, warm, wk)


@njit
def _loop_advance_cells(n, par, cells, m, U, dm, dU, h, heat, warm, wall, coef, wk, lw, delta):
    for _ in range(n):
        G._advance_cells(par, cells, m, U, dm, dU, h, heat, warm, wall, coef, wk, lw, delta)


@njit
def _loop_absorb(n, wall, coef, flux):
    for _ in range(n):
        H.wall_absorb(wall, coef, flux)


def _per_call_us(fn, n, *args):
    fn(1, *args)  # compile outside the timing
    t0 = time.thread_time()
    fn(n, *args)
    return (time.thread_time() - t0) / n * 1e6


def parts(cm, before, scratch, t, dt, d0, rate, n):
    """µs (thread CPU) per call of each part of one gas_step (a substep k = 1 with moving rails), each
    run n times in a compiled loop on the step's own inputs (the in-place parts on scratch copies)."""
    par, ipar, cells, link_ab, link_cda = cm.gas.model.packed
    gas = before.copy()
    wk, lw = (a.copy() for a in scratch)
    m, U = gas.m.reshape(-1), gas.U.reshape(-1)
    info = np.zeros(4)
    d1 = d0 + rate * dt
    hp = par[G.HEAT0:]
    out = {}
    # (gas_step skips this one while the openings move without a jump: the last step's refresh was there)
    out["refresh (areas, volumes) at t"] = _per_call_us(_loop_refresh, n, par, ipar, cells, link_ab, link_cda, d0, dt,
                                                        wk, lw, False)
    args = G._substep_count.py_func.__code__.co_varnames[:G._substep_count.py_func.__code__.co_argcount]
    count = _loop_count_before_5 if "ipar" not in args and "lw" in args else \
        _loop_count_before_7 if "ipar" in args else _loop_count
    out["substep count (T max, g_max)"] = _per_call_us(count, n, par, ipar, link_ab, m, U, wk, lw, t, dt, info)
    out["refresh (full: + limiter, walls)"] = _per_call_us(_loop_refresh, n, par, ipar, cells, link_ab, link_cda, d1,
                                                           dt, wk, lw, True)
    out["isentropic C"] = _per_call_us(_loop_isentropic, n, par, cells, U.copy(), gas.opening.reshape(-1), d1,
                                       np.zeros(9), t, info)
    dm, dU = wk[G.WDM], wk[G.WDU]
    out["rates (orifice flows)"] = _per_call_us(_loop_rates, n, par, link_ab, m, U, wk, lw, dm, dU)
    out["wall conductance"] = _per_call_us(_loop_conductance, n, hp, wk[G.WT], wk[G.WWALL], cells[G.V_A], lw[G.LFLOW], d1,
                                           wk[G.WHEAT], np.zeros((H.N_SCRATCH, wk.shape[1])))
    out["surface temperatures"] = _per_call_us(_loop_surface, n, hp, gas.wall, par[G.T_WALL], np.empty(m.size))
    heat = hp[H.MULT] > 0.0
    warm = heat and hp[H.INV_EFFUSIVITY] > 0.0
    coef = np.empty((2, H.N_WALL))
    H.wall_coefficients(dt, coef)
    if hasattr(G, "_advance_cells"):
        out["advance cells (conductance, update, wall)"] = _per_call_us(
            _loop_advance_cells, n, par, cells, m.copy(), U.copy(), dm * 0.0, dU * 0.0, dt, heat, warm,
            gas.wall.copy(), coef, wk, lw, d1)
    else:
        out["update with wall heat"] = _per_call_us(_loop_update, n, par, m.copy(), U.copy(), dm * 0.0, dU * 0.0,
                                                    dt, heat, warm, wk)
        out["wall absorb"] = _per_call_us(_loop_absorb, n, gas.wall.copy(), coef, wk[G.WHEAT])
    return out


@intrinsic
def _cycles(typingctx):
    """The time-stamp counter (llvm.readcyclecounter)."""
    def codegen(context, builder, sig, args):
        fnty = ir.FunctionType(ir.IntType(64), [])
        return builder.call(builder.module.declare_intrinsic("llvm.readcyclecounter", fnty=fnty), [])
    return types.int64(), codegen


@njit
def _ticks():
    return _cycles()


@njit
def _loop_cold(ticks, mode, buf, par, ipar, cells, link_ab, link_cda, m, U, op, ig, led, wall, wk, lw,
               ref, t, dt, d0, rate, info):
    """ticks[i] of the i-th call of gas_step after the restore of (m, U, op, ig, led, wall, wk, lw) from ref;
    mode 1: buf streamed after the restore (all cold), 2: before it, then the packed model read (code cold)."""
    m0, U0, op0, ig0, led0, wall0, wk0, lw0 = ref
    acc = 0.0
    for i in range(ticks.size):
        if mode == 2:
            buf += 1.0
        m[:] = m0
        U[:] = U0
        op[:] = op0
        ig[:] = ig0
        led[:] = led0
        wall[:] = wall0
        wk[:] = wk0
        lw[:] = lw0
        if mode == 1:
            buf += 1.0
        elif mode == 2:
            acc += cells.sum() + link_ab.sum() + link_cda.sum() + par.sum() + ipar.sum() + d0.sum() + rate.sum()
        t0 = _cycles()
        G.gas_step(par, ipar, cells, link_ab, link_cda, m, U, op, ig, led, wall, wk, lw, t, dt, d0, rate, info)
        ticks[i] = _cycles() - t0
    return acc


def cold(case_name: str, at: list[int], repeat: int, evict_mb: float) -> None:
    cm, snaps = capture(case_name, at)
    t0, c0 = time.perf_counter(), _ticks()
    time.sleep(0.2)
    per_us = (_ticks() - c0) / ((time.perf_counter() - t0) * 1e6)
    buf = np.ones(int(evict_mb * 1e6 / 8))
    print(f"{case_name}: gas_step from a compiled loop, {repeat} calls each, time-stamp counter ({per_us:.0f} "
          f"ticks/us): min / lower quartile / median us")
    for n, before, scratch, t, dt, d0, rate, after in snaps:
        gas = before.copy()
        wk, lw = (a.copy() for a in scratch)
        args = _gas_args(cm, gas, wk, lw)
        ref = _gas_args(cm, before, *scratch)[5:]
        info = np.zeros(4)
        ticks = np.zeros(repeat, dtype=np.int64)
        row = []
        for mode in (0, 1, 2):
            _loop_cold(ticks, mode, buf, *args, ref, t, dt, d0, rate, info)
            us = ticks / per_us
            row.append((us.min(), np.percentile(us, 25), np.median(us)))
        if not all(np.array_equal(getattr(gas, k), getattr(after, k)) for k in GAS_ARRAYS):
            sys.exit(f"step {n}: the captured inputs do not reproduce the push's step")
        f = "  ".join(f"{name} {a:6.1f} {b:6.1f} {c:6.1f}" for name, (a, b, c) in
                      zip(("hot", f"after {evict_mb:g} MB", "code cold"), row))
        # the minima: the counter's quartiles hold the preemptions of a loaded machine
        print(f"step {n}: {f}; data {row[1][0] - row[2][0]:5.1f} us, code {row[2][0] - row[0][0]:5.1f} us (minima)")


def kernel(case_name: str, at: list[int], repeat: int) -> None:
    cm, snaps = capture(case_name, at)
    print(f"{case_name}: gas_step alone on the push's own inputs; thread CPU time, {repeat} calls each")
    for n, before, scratch, t, dt, d0, rate, after in snaps:
        gas = before.copy()
        wk, lw = (a.copy() for a in scratch)
        args = _gas_args(cm, gas, wk, lw)
        info = np.zeros(4)
        st = G.gas_step(*args, t, dt, d0, rate, info)
        same = all(np.array_equal(getattr(gas, k), getattr(after, k)) for k in GAS_ARRAYS)
        if st != 0 or not same:
            sys.exit(f"step {n}: the captured inputs do not reproduce the push's step (status {st}, equal {same})")
        times = []
        for _ in range(repeat):
            _restore(gas, before)
            for a, b in zip((wk, lw), scratch):   # and what the previous step left in the work arrays
                np.copyto(a, b)
            t0 = time.thread_time_ns()
            G.gas_step(*args, t, dt, d0, rate, info)
            times.append(time.thread_time_ns() - t0)
        times = np.array(times) * 1e-3
        moving = bool(np.any(rate != 0.0))
        print(f"step {n} (t = {t * 1e3:.3f} ms, k = {int(after.ledger[G.SUBSTEPS] - before.ledger[G.SUBSTEPS])}, "
              f"moving {moving}): gas_step median {np.median(times):.1f} us, min {times.min():.1f} us "
              f"(reproduces the push's step bit for bit)")
        for name, us in parts(cm, before, scratch, t, dt, d0, rate, repeat).items():
            print(f"  {name:34s} {us:7.1f} us")


# --- end-state: the whole push, saved or compared ----------------------------------------------------

def _end_state(name: str, overrides: list[str]) -> dict:
    from plfsep_mb.run import simulate as S

    case = load_case(name.replace("-old-heat", ""), overrides)
    st, _, info = S.run_push(S.build_coupled(case))
    return {k: getattr(st.gas, k).copy() for k in GAS_ARRAYS} | {"q": st.q.copy(), "v": st.v.copy(),
                                                                "steps": np.array(info["steps"])}


def _ulp(a, b) -> float:
    if a.dtype == bool or a.dtype.kind in "iu":
        return 0.0 if np.array_equal(a, b) else np.inf
    d = np.abs(a - b)
    scale = np.spacing(np.maximum(np.abs(a), np.abs(b)))
    with np.errstate(invalid="ignore", divide="ignore"):
        r = np.where(d == 0, 0.0, d / scale)
    return float(np.nanmax(r)) if r.size else 0.0


def _relative(a, b) -> float:
    """max |a - b| / max |b| (an array's entries near 0, e.g. components of q and v, make ulp meaningless)."""
    if a.dtype == bool or a.dtype.kind in "iu":
        return 0.0 if np.array_equal(a, b) else np.inf
    fin = np.isfinite(a) & np.isfinite(b)
    if not np.array_equal(a[~fin], b[~fin], equal_nan=True):
        return np.inf
    if not fin.any():
        return 0.0
    d = np.max(np.abs(a[fin] - b[fin]))
    scale = np.max(np.abs(b[fin]))
    return float(d / scale) if scale > 0 else float(d)


def end_state(path: str, save: bool, cases: list[str]) -> None:
    res = {}
    for name in cases:
        ov = END_CASES[name]
        t0 = time.process_time()
        for k, v in _end_state(name, ov).items():
            res[f"{name}/{k}"] = v
        print(f"{name}: push {time.process_time() - t0:.2f} s CPU, {int(res[f'{name}/steps'])} steps")
    if save:
        np.savez(path, **res)
        print(f"saved {path}")
        return
    ref = np.load(path)
    worst = worst_rel = 0.0
    for k, v in res.items():
        if k not in ref:
            continue
        if k.endswith("/wall") and v.shape == (ref[k].shape[1] + 1, ref[k].shape[0]):
            v = v[:H.N_WALL].T   # a reference from before session 8: wall (N, N_WALL), the modes only
        same = v.shape == ref[k].shape and np.array_equal(v, ref[k])
        u = 0.0 if same else (_ulp(v, ref[k]) if v.shape == ref[k].shape else np.inf)
        worst = max(worst, u)
        rel = _relative(v, ref[k]) if not same and v.shape == ref[k].shape else 0.0
        worst_rel = max(worst_rel, rel)
        print(f"  {k:36s} {'identical' if same else f'differs, max {u:.3g} ulp, {rel:.2e} of the array max'}")
    print("ALL IDENTICAL" if worst == 0.0 else f"max difference {worst:.3g} ulp, {worst_rel:.2e} relative to the "
          f"largest entry of its array")


# --- network: the stand-alone network -----------------------------------------------------------------

def _run(model, t_end, dt, rate):
    st = nw.initial_state(model)
    J, n = model.n_joints, model.n_cells
    r = np.full((J, n), rate)
    steps = int(round(t_end / dt))
    t0 = time.perf_counter()
    c0 = time.process_time()
    t = 0.0
    for k in range(steps):
        nw.step(model, st, t, dt, st.opening, r)  # the state's own opening: no jumps
        t = (k + 1) * dt
        nw.bellows_pressure(model, st)  # what the simulator takes back each step
    return time.perf_counter() - t0, steps, st, time.process_time() - c0


def network(ms: float, method: str, repeat: int) -> None:
    setup = setup_from_case(load_case("titan4-flight"), method=method)
    m = setup.model
    dt = 2e-6
    print(f"network: {m.n_joints} joints x {m.n_cells} cells x 3 subcells = {m.n_subcells} subcells, "
          f"{m.link_a.size} links, method {m.method}, dt {dt * 1e6:g} us, {ms:g} ms")
    for label, rate in (("blocked rails", 0.0), ("moving rails (1 m/s)", 1.0)):
        # best of `repeat`: the machine is shared, the minimum is the least disturbed run
        runs = [_run(m, ms * 1e-3, dt, rate) for _ in range(repeat)]
        wall, steps, st, cpu = min(runs, key=lambda r: r[0])
        print(f"{label:22s}: {wall:6.2f} s wall, {cpu:6.2f} s CPU (best of {repeat}; walls "
              f"{', '.join(f'{r[0]:.2f}' for r in runs)}), {steps} steps, {st.substeps} substeps, "
              f"{wall / steps * 1e6:6.1f} us/step")
    prof = cProfile.Profile()
    prof.enable()
    _run(m, 3e-3, dt, 1.0)  # noqa: the profile, not the timing
    prof.disable()
    s = io.StringIO()
    pstats.Stats(prof, stream=s).sort_stats("tottime").print_stats(8)
    print("cProfile, 3 ms moving rails, by own time:")
    print("\n".join(line for line in s.getvalue().splitlines() if line.strip())[-1800:])


def main(argv):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="mode", required=True)
    k = sub.add_parser("kernel")
    k.add_argument("case", nargs="?", default="titan4-flight")
    k.add_argument("--at", type=int, nargs="+", default=[1500, 4000])
    k.add_argument("--repeat", type=int, default=300)
    c = sub.add_parser("cold")
    c.add_argument("case", nargs="?", default="titan4-flight")
    c.add_argument("--at", type=int, nargs="+", default=[1500, 4000])
    c.add_argument("--repeat", type=int, default=300)
    c.add_argument("--evict-mb", type=float, default=8.0)
    nw_ = sub.add_parser("network")
    nw_.add_argument("--ms", type=float, default=30.0)
    nw_.add_argument("--method", default="euler")
    nw_.add_argument("--repeat", type=int, default=2)
    e = sub.add_parser("end-state")
    e.add_argument("file")
    e.add_argument("--save", action="store_true")
    e.add_argument("--cases", nargs="+", default=list(END_CASES), choices=list(END_CASES))
    a = ap.parse_args(argv)
    if a.mode == "kernel":
        kernel(a.case, a.at, a.repeat)
    elif a.mode == "cold":
        cold(a.case, a.at, a.repeat, a.evict_mb)
    elif a.mode == "network":
        network(a.ms, a.method, a.repeat)
    else:
        end_state(a.file, a.save, a.cases)


if __name__ == "__main__":
    main(sys.argv[1:])
