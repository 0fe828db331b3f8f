"""Benchmark of a coupled run (not a test): wall time per phase, steps per second, and the per-step
breakdown of the push phase (gas, joint kinematics, joint loads, rivets, modal, rigid).

    python benchmarks/bench_run.py [CASE] [--set key=value ...]
"""

from __future__ import annotations

import cProfile
import pstats
import sys
import time

from plfsep_mb.inputs.case import load_case
from plfsep_mb.run.runner import run_case
from plfsep_mb.run.simulate import build_coupled, run_push
from plfsep_mb.physics.structure.build import modal_model_and_hit

PARTS = {
    "gas network": "network.py:.*\\(step\\)",
    "joint kinematics": "simulate.py:.*\\(joint_kinematics\\)",
    "joint loads (Sᵀ, Φᵀ, wrench)": "simulate.py:.*\\(joint_loads\\)",
    "rivets": "rivets.py:.*\\(rivet_step\\)",
    "modal recurrence": "flexible.py:.*\\(modal_step\\)",
    "rigid (aba + integrate)": "model.py:.*\\(rigid_step_momentum\\)",
    "fext assembly": "model.py:.*\\(world_wrenches_to_fext\\)",
}


def main(argv: list[str]) -> None:
    name = argv[0] if argv and not argv[0].startswith("--") else "titan4-flight"
    sets = [a.split("=", 1)[0] and a for a in argv[1:] if "=" in a]
    case = load_case(name, sets)
    t0 = time.perf_counter()
    modal, hit = modal_model_and_hit(case)
    t_modal = time.perf_counter() - t0
    t0 = time.perf_counter()
    cm = build_coupled(case, modal=modal)
    t_build = time.perf_counter() - t0

    prof = cProfile.Profile()
    t0 = time.perf_counter()
    prof.enable()
    st, _, info = run_push(cm)
    prof.disable()
    t_push_prof = time.perf_counter() - t0
    stats = pstats.Stats(prof)
    t0 = time.perf_counter()
    st, _, info = run_push(cm)
    t_push = time.perf_counter() - t0

    t0 = time.perf_counter()
    result = run_case(case, None)
    t_total = time.perf_counter() - t0

    print(f"case {case.name}: {info['steps']} push steps of {cm.dt * 1e6:.1f} us, "
          f"push phase {st.t * 1e3:.2f} ms, {cm.rec_push.omega.size // 3} modes per sector")
    print(f"modal model ({'cache hit' if hit else 'built'}): {t_modal:.2f} s; coupled model build: {t_build:.2f} s")
    print(f"push phase: {t_push:.2f} s = {info['steps'] / t_push:.0f} steps/s ({t_push / info['steps'] * 1e6:.0f} us/step)")
    print(f"whole run (run_case: push + free flight + clearance, no files): {t_total:.2f} s; "
          f"free flight {result.summary['solver'].get('free_flight_wall_s', float('nan')):.2f} s")
    print(f"per-step breakdown (profiled run, {t_push_prof:.2f} s with profiler overhead):")
    import re
    for label, pattern in PARTS.items():
        cum = sum(v[3] for k, v in stats.stats.items() if re.search(pattern, f"{k[0]}:{k[1]}({k[2]})"))
        print(f"  {label:32s} {cum / info['steps'] * 1e6:7.1f} us/step  ({100 * cum / t_push_prof:4.1f} %)")


if __name__ == "__main__":
    main(sys.argv[1:])
