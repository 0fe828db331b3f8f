"""Benchmark (not a test): 30 ms of the three-joint titan4-flight gas network at 2 us.

Times `gas.network.step` alone for the blocked rails (opening 0) and for moving rails (every cell
opening at 1 m/s, the coupled simulator's situation: volumes, areas and limiter terms are refreshed
every step), then prints the cProfile top entries of a short moving-rail run. Target: <= 5 s on the
2-core build machine.

    python benchmarks/bench_gas.py [--ms 30] [--method euler|heun] [--repeat 2]
"""
from __future__ import annotations

import argparse
import cProfile
import io
import pstats
import time

import numpy as np

from plfsep_mb.inputs.case import load_case
from plfsep_mb.physics.gas import network as nw
from plfsep_mb.physics.gas.params import setup_from_case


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


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--ms", type=float, default=30.0)
    ap.add_argument("--method", default="euler")
    ap.add_argument("--repeat", type=int, default=2)
    a = ap.parse_args()
    setup = setup_from_case(load_case("titan4-flight"), method=a.method)
    m = setup.model
    dt = 2e-6
    print(f"network: {m.n_joints} joints x {m.n_cells} cells x 3 subcells = {m.n_subcells} subcells, "
          f"{m.link_a.size} links, method {m.method}, dt {dt * 1e6:g} us, {a.ms:g} ms")
    for label, rate in (("blocked rails", 0.0), ("moving rails (1 m/s)", 1.0)):
        # best of `repeat`: the machine is shared, the minimum is the least disturbed run
        runs = [_run(m, a.ms * 1e-3, dt, rate) for _ in range(a.repeat)]
        wall, steps, st, cpu = min(runs, key=lambda r: r[0])
        print(f"{label:22s}: {wall:6.2f} s wall, {cpu:6.2f} s CPU (best of {a.repeat}; walls "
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


if __name__ == "__main__":
    main()
