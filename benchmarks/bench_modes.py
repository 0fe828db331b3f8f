"""Benchmark (not a test): sector modal model build time (target <= 60 s) and cached reload
(target <= 1 s) for the default case, plus the numbers reported in issue 4.

    python benchmarks/bench_modes.py [CASE] [--set key=value ...]

Uses a fresh temporary cache directory so the first build is a real build.
"""
from __future__ import annotations

import os
import sys
import tempfile
import time

import numpy as np


def main(argv):
    """Build once (fresh cache), reload once; print the numbers; exit 1 if a target is missed."""
    case_name = argv[0] if argv and not argv[0].startswith("--") else "titan4-flight"
    sets = [argv[i + 1] for i, a in enumerate(argv) if a == "--set"]
    os.environ["PLFSEP_CACHE"] = tempfile.mkdtemp(prefix="plfsep_bench_")
    from plfsep_mb.inputs.case import load_case
    from plfsep_mb.physics.structure.build import modal_model_and_hit

    case = load_case(case_name, overrides=tuple(sets))
    t0 = time.perf_counter()
    mm, hit = modal_model_and_hit(case)
    t_build = time.perf_counter() - t0
    assert not hit
    t0 = time.perf_counter()
    mm2, hit2 = modal_model_and_hit(case)
    t_load = time.perf_counter() - t0
    assert hit2
    i = mm.info
    print(f"case {case_name}: mesh {i['n_circ']} x {i['n_rows'] - 1} quads "
          f"({i['n_quads']} shells, {i['n_beams']} beams), {i['n_nodes']} nodes, {i['n_dof']} DOF")
    print(f"modes: {mm.n_normal} elastic normal below {mm.cutoff_hz:.0f} Hz (+6 rigid, Sturm "
          f"{i['sturm_below_cutoff']}), {mm.n_attachment} attachment "
          f"({i['joint_nodes_per_edge']} joint nodes per edge), {mm.n_modes} final modes")
    print("rigid (Hz):", np.array2string(mm.rigid_frequencies_hz, precision=2))
    print("first 10 elastic (Hz):", np.array2string(mm.normal_frequencies_hz[:10], precision=3))
    print("first 10 final (Hz):  ", np.array2string(mm.final_frequencies_hz[:10], precision=3))
    print(f"highest final: {mm.final_frequencies_hz[-1]:.0f} Hz; mass {mm.mass:.1f} kg, "
          f"c.g. {np.array2string(mm.cg_vehicle, precision=3)} m")
    print(f"timings: assembly {i['assembly_s']:.2f} s, eigen {i['eig_s']:.2f} s, attachment + "
          f"reduction {i['attachment_s']:.2f} s")
    print(f"build {t_build:.2f} s (target <= 60 s); cached reload {t_load:.3f} s (target <= 1 s)")
    return 0 if (t_build <= 60 and t_load <= 1) else 1


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
