"""The default Monte Carlo dispersion study (issue 9): titan4-flight-env under the titan4-default
dispersions, on dask.distributed.

    python studies/monte_carlo.py [-n 100] [--seed 1] [--workers W | --scheduler tcp://host:8786]
                                  [--case NAME] [--out DIR]

Writes into DIR (default studies/out/monte-carlo/<case>-seed<S>; the folder is printed first):
results.parquet (one row per run: sampled inputs, summary values, error text), runs/ (the rows as they
finish), stats.json, report.md and plots/. Re-running the same command resumes: finished runs are
skipped, and a larger -n extends the study. Without the titan4-flight-env case (older trees), the
flight environment is set on titan4-flight with --set overrides.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from plfsep_mb.inputs.case import CaseError, builtin_cases
from plfsep_mb.studies.montecarlo import print_outcome, run_study

DEFAULT_CASE = "titan4-flight-env"
# the same environment as titan4-flight-env, for a tree where that case does not exist
FLIGHT_OVERRIDES = ("environment.kind=flight", "environment.gravity=0 m/s^2",
                    "environment.vehicle_acceleration=1.5 g0")


def main(argv: list[str] | None = None) -> int:
    """Run (or resume) the study; returns the process exit code."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("-n", type=int, default=100, help="number of runs (default 100)")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--case", default=DEFAULT_CASE)
    ap.add_argument("--dispersions", default=None, help="dispersion TOML (default titan4-default)")
    group = ap.add_mutually_exclusive_group()
    group.add_argument("--workers", type=int, default=None,
                       help="local worker processes (default: CPU count)")
    group.add_argument("--scheduler", default=None, help="address of a running dask scheduler")
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args(argv)

    case, overrides = args.case, ()
    if case == DEFAULT_CASE and case not in builtin_cases():
        case, overrides = "titan4-flight", FLIGHT_OVERRIDES
        print(f"{DEFAULT_CASE} is not a built-in case here: using titan4-flight with "
              + " ".join(f"--set '{o}'" for o in overrides))
    out = args.out or Path(__file__).resolve().parent / "out" / "monte-carlo" / f"{args.case}-seed{args.seed}"
    print(f"writing into {out}", flush=True)
    try:
        res = run_study(case, args.n, out, seed=args.seed, workers=args.workers, scheduler=args.scheduler,
                        dispersions=args.dispersions, overrides=overrides)
    except CaseError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"interrupted: finished runs kept in {out}; run the same command to resume", file=sys.stderr)
        return 130
    print_outcome(res)
    print(f"study folder: {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
