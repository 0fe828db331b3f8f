"""Record what the runner hands the clearance check (every integrator state), per built-in case, so
that benchmarks/bench_clearance.py --replay can time the check alone.

Run:  PLFSEP_CACHE=... python benchmarks/record_clearance_inputs.py CASE [CASE ...] --out DIR
"""

from __future__ import annotations

import argparse
import pickle
import time
from pathlib import Path

from plfsep_mb.clearance import run_check
from plfsep_mb.inputs.case import load_case
from plfsep_mb.run import runner


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("cases", nargs="+")
    ap.add_argument("--out", type=Path, default=Path("/tmp/plfsep_clearance_inputs"))
    args = ap.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    finish = run_check.ClearanceCheck.finish
    for name in args.cases:
        def recording(self, groups=(), t_run=None, _name=name):
            t0 = time.perf_counter()
            out = finish(self, groups, t_run)
            wall = time.perf_counter() - t0
            blob = {"check": {k: v for k, v in self.__dict__.items() if k not in ("model", "result", "_table")},
                    "groups": groups, "t_run": t_run, "summary": out[0], "wall_s": wall}
            with open(args.out / f"{_name}.pkl", "wb") as f:
                pickle.dump(blob, f)
            print(f"{_name}: check {wall:.2f} s, {out[0]['verdict']}, min {out[0]['min_m'] * 1e3:.1f} mm "
                  f"{out[0]['sector']}-{out[0]['body']} at {out[0]['time_s']:.4f} s, {out[0]['evaluations']} evaluations",
                  flush=True)
            return out
        run_check.ClearanceCheck.finish = recording
        runner.run_case(load_case(name), None)
    run_check.ClearanceCheck.finish = finish


if __name__ == "__main__":
    main()
