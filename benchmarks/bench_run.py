"""Benchmark of a coupled run (not a test): import time, cold (first compile) and warm runs in fresh
processes, per phase and per step, and the code before the compiled core side by side.

    python benchmarks/bench_run.py [CASE] [--old REF] [--repeat N] [--cli-only]

* end to end: `plfsep run CASE --no-replay --out TMP` in a fresh process, wall and CPU time (the
  child's user + system), best of N after one untimed run (numba and modal caches warm), split as
  import (the modules `plfsep run` imports, in a fresh process of their own), push phase, free flight
  (with the clearance observer), clearance certification (`check_wall_s`) and the rest (case, model
  build, clearance set-up, numba cache loads, files, tables, interpreter exit) from the run's
  summary.json; then each phase of the same command timed in a fresh process of its own (the case,
  model build, clearance set-up, numba's first kernel, push, writes, free flight, certification,
  tables, interpreter start-up and exit); --cli-only stops there;
* import: `import plfsep_mb.run.runner` in a fresh process (s);
* cold: a fresh process with an empty numba cache (NUMBA_CACHE_DIR) and the modal cache present:
  modal load + build + kernel compile (`simulate.load_push_kernels`, its own line) + push phase;
  warm: the same again with the compile cache present (the kernels then load from it),
  best of N fresh processes (--repeat), wall and CPU time (the CPU figure is the steadier one on a
  shared machine);
* per phase (warm, in process): modal model load, coupled-model build, push phase, free flight +
  clearance (run_case without files);
* per step (warm, CPU time of the thread): `simulate.step_forces` (core.push.forces_and_loads),
  `step_rigid` (pin.aba + rigid_increment + pin.integrate), `step_advance` (modes, kinematics, gas,
  ledger) and the rest, over steps 1500-2500 (on titan4-flight the rivets fail until step ~1965) and
  3000-4000 (every rivet failed, so their openings and loads are no longer evaluated);
* --old REF: the push phase of commit REF (a git worktree in a temporary folder, its own
  benchmarks/bench_run.py), e.g. 33b94be, the last commit before the compiled core.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

_CHILD = r"""
import json, sys, time
t0 = time.perf_counter()
from plfsep_mb.inputs.case import load_case
from plfsep_mb.run.simulate import build_coupled, load_push_kernels, run_push
from plfsep_mb.physics.structure.build import modal_model_and_hit
t1 = time.perf_counter()
case = load_case(sys.argv[1])
modal, hit = modal_model_and_hit(case)
t2 = time.perf_counter()
cm = build_coupled(case, modal=modal)
t3 = time.perf_counter()
load_push_kernels(cm)
t4 = time.perf_counter()
c4 = time.process_time()
st, _, info = run_push(cm)
t5 = time.perf_counter()
print(json.dumps({"import": t1 - t0, "modal": t2 - t1, "build": t3 - t2, "kernel_load": t4 - t3,
                  "push": t5 - t4, "push_cpu": time.process_time() - c4, "steps": info["steps"],
                  "modal_cache_hit": hit}))
"""


def fresh_process(case: str, env: dict) -> dict:
    out = subprocess.run([sys.executable, "-c", _CHILD, case], capture_output=True, text=True, env=env,
                         check=True, cwd=ROOT)
    return json.loads(out.stdout.strip().splitlines()[-1])


#: what `plfsep run` imports before it runs (cli.py, the runner, the clearance check, the tables)
_CLI_IMPORTS = ("import time; c, w = time.process_time(), time.perf_counter(); import plfsep_mb.cli, "
                "plfsep_mb.run.runner, plfsep_mb.clearance.run_check, plfsep_mb.outputs.report; "
                "print(time.perf_counter() - w, time.process_time() - c)")


def _child_cpu() -> float:
    ru = resource.getrusage(resource.RUSAGE_CHILDREN)
    return ru.ru_utime + ru.ru_stime


def cli_end_to_end(case: str, repeat: int) -> dict:
    """Best of `repeat` fresh-process `plfsep run CASE --no-replay` (after one untimed run), with the
    import time of a fresh process and the phases of the run's summary.json; seconds."""
    runs = []
    with tempfile.TemporaryDirectory() as tmp:
        for k in range(repeat + 1):
            out = Path(tmp) / f"run{k}"
            c0, w0 = _child_cpu(), time.perf_counter()
            subprocess.run([sys.executable, "-m", "plfsep_mb.cli", "run", case, "--no-replay", "--out", str(out)],
                           check=True, cwd=tmp, capture_output=True)  # not ROOT: PYTHONPATH says which code
            wall, cpu = time.perf_counter() - w0, _child_cpu() - c0
            summary = json.loads((out / "summary.json").read_text())
            imp = subprocess.run([sys.executable, "-c", _CLI_IMPORTS], check=True, cwd=tmp, capture_output=True,
                                 text=True).stdout.split()
            solver, check = summary["solver"], summary["clearance"].get("check_wall_s") or 0.0
            if k:  # the first run warms the caches
                runs.append({"wall": wall, "cpu": cpu, "import": float(imp[0]), "import_cpu": float(imp[1]),
                             "push": solver["push_wall_s"], "free_flight": solver.get("free_flight_wall_s", 0.0),
                             "check": check})
    best = min(runs, key=lambda r: r["wall"])
    best["cpu_best"] = min(r["cpu"] for r in runs)
    best["import_cpu_best"] = min(r["import_cpu"] for r in runs)
    best["rest"] = best["wall"] - best["import"] - best["push"] - best["free_flight"] - best["check"]
    best["n"] = len(runs)
    return best


def print_cli(case: str, r: dict) -> None:
    print(f"plfsep run {case} --no-replay, fresh process, warm (best of {r['n']}): {r['wall']:.2f} s wall, "
          f"{r['cpu_best']:.2f} s CPU (best)")
    print(f"  import {r['import']:.2f} s ({r['import_cpu_best']:.2f} s CPU, best) + push {r['push']:.2f} + free flight "
          f"{r['free_flight']:.2f} + clearance check {r['check']:.2f} + rest {r['rest']:.2f} s (case, model "
          f"build, clearance set-up, numba cache loads, files, tables, exit)")


#: a fresh `plfsep run CASE --no-replay --out OUT` whose phases are timed by wrapping the functions that
#: make them (one call each: the wrappers cost microseconds); prints [(phase, end wall time, end CPU
#: time)] from the child's first line, just before the process ends (cli.main_and_exit, as `plfsep` does)
_TIMELINE = r"""
import json, sys, time
t0, c0 = time.perf_counter(), time.process_time()
marks = []
def mark(label):
    marks.append((label, time.perf_counter() - t0, time.process_time() - c0))
import plfsep_mb.cli as cli, plfsep_mb.run.runner as R, plfsep_mb.run.simulate as S
import plfsep_mb.outputs.results as RES, plfsep_mb.outputs.report as REP, plfsep_mb.clearance.run_check as RC
mark("imports")
def timed(owner, name, before, after):
    f = getattr(owner, name)
    def g(*a, **k):
        if before:
            mark(before)
        try:
            return f(*a, **k)
        finally:
            mark(after)
    setattr(owner, name, g)
saves = iter(["intermediate write (push samples, uncompressed)", "final write (compressed)"])
before_saves = iter(["push-end results (ledger, snapshots, series)", "check's series, summary"])
timed(cli, "resolve", "cli start (typer, progress bar)", "case (load, validate, SI)")
timed(R, "build_coupled", None, "model build (modal cache, gas, geometry)")
timed(RC.ClearanceCheck, "__init__", None, "clearance set-up (collision meshes, speed weights)")
timed(S, "initial_push_state", None, "first numba kernel (numba's target set-up) + initial state")
timed(R, "load_push_kernels", None, "push kernels (cache load)")
timed(R, "run_push", None, "push phase (with the clearance observer)")
f = RES.save
def save(*a, **k):
    mark(next(before_saves))
    f(*a, **k)
    mark(next(saves))
RES.save = save
timed(R, "run_free_flight", None, "free flight (with the clearance observer)")
timed(RC.ClearanceCheck, "finish", None, "clearance certification")
timed(REP, "show_summary", None, "tables")
main = cli.main
def main_then_marks():
    try:
        main()
    finally:
        mark("end of main")
        print(json.dumps(marks), file=sys.stderr)
cli.main = main_then_marks
sys.argv = ["plfsep", "run", sys.argv[1], "--no-replay", "--out", sys.argv[2]]
(getattr(cli, "main_and_exit", None) or cli.main)()  # older code: the interpreter's own exit
"""


def timeline(case: str, out: Path) -> list[tuple[str, float, float]]:
    """One fresh-process `plfsep run CASE --no-replay` (_TIMELINE): [(phase, wall s, CPU s)], the last
    being interpreter start-up and exit (the child's wall and CPU time less its timed part)."""
    c0, w0 = _child_cpu(), time.perf_counter()
    err = subprocess.run([sys.executable, "-c", _TIMELINE, case, str(out)], check=True, cwd=out.parent,
                         capture_output=True, text=True).stderr
    wall, cpu = time.perf_counter() - w0, _child_cpu() - c0
    marks = json.loads(err.strip().splitlines()[-1])
    prev = [(0.0, 0.0)] + [(w, c) for _, w, c in marks[:-1]]
    phases = [(label, w - pw, c - pc) for (label, w, c), (pw, pc) in zip(marks, prev)]
    return phases + [("interpreter start-up and exit", wall - marks[-1][1], cpu - marks[-1][2])]


def cli_phases(case: str, repeat: int) -> list[tuple[str, float, float]]:
    """Per phase, the least wall and CPU time over `repeat` warm fresh processes (after one untimed)."""
    with tempfile.TemporaryDirectory() as tmp:
        runs = [timeline(case, Path(tmp) / f"run{k}") for k in range(repeat + 1)][1:]
    return [(label, min(r[i][1] for r in runs), min(r[i][2] for r in runs)) for i, (label, *_) in enumerate(runs[0])]


def print_phases(phases: list[tuple[str, float, float]], n: int) -> None:
    print(f"per phase (least of {n} fresh processes; wall / CPU s):")
    for label, w, c in phases:
        print(f"  {w:6.3f} {c:6.3f}  {label}")
    print(f"  {sum(w for _, w, _ in phases):6.3f} {sum(c for *_, c in phases):6.3f}  sum of the least")


def import_time() -> float:
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-c", "import plfsep_mb.run.runner"], check=True, cwd=ROOT)
    return time.perf_counter() - t0


def per_step(case_name: str, n_skip: int = 1500, n: int = 1000) -> dict:
    """Warm per-step breakdown (µs of thread CPU time) of the push loop, a manual loop mirroring push_step."""
    from plfsep_mb.inputs.case import load_case
    from plfsep_mb.run import simulate as S

    cm = S.build_coupled(load_case(case_name))
    st = S.initial_push_state(cm)
    data = cm.pin_model.createData()
    w = S._Work(cm)
    for _ in range(n_skip):
        S.push_step(cm, data, st, w)
    acc = {"forces_and_loads": 0.0, "rigid (aba + increment + integrate)": 0.0, "advance": 0.0}
    t_all = time.thread_time()
    for _ in range(n):
        t0 = time.thread_time()
        S.step_forces(cm, st, w)
        t1 = time.thread_time()
        S.step_rigid(cm, data, st, w)
        t2 = time.thread_time()
        S.step_advance(cm, st, w)
        t3 = time.thread_time()
        acc["forces_and_loads"] += t1 - t0
        acc["rigid (aba + increment + integrate)"] += t2 - t1
        acc["advance"] += t3 - t2
    total = time.thread_time() - t_all
    out = {k: v / n * 1e6 for k, v in acc.items()}
    out["Python around the calls"] = total / n * 1e6 - sum(out.values())
    out["total"] = total / n * 1e6
    return out


def old_push(ref: str, case: str) -> dict:
    """Push phase and per-step breakdown of commit `ref`, from its own benchmarks/bench_run.py."""
    with tempfile.TemporaryDirectory() as tmp:
        wt = Path(tmp) / "old"
        subprocess.run(["git", "worktree", "add", "--detach", "-q", str(wt), ref], check=True, cwd=ROOT)
        try:
            env = dict(os.environ, PYTHONPATH=str(wt))
            out = subprocess.run([sys.executable, str(wt / "benchmarks" / "bench_run.py"), case],
                                 capture_output=True, text=True, env=env, cwd=wt, check=True).stdout
        finally:
            subprocess.run(["git", "worktree", "remove", "--force", str(wt)], check=True, cwd=ROOT)
    push = re.search(r"push phase: ([\d.]+) s = \d+ steps/s \((\d+) us/step\)", out)
    whole = re.search(r"whole run .*?: ([\d.]+) s", out)
    parts = dict((m.group(1).strip(), float(m.group(2)))
                 for m in re.finditer(r"^\s{2}(.+?)\s+([\d.]+) us/step", out, re.M))
    return {"push": float(push.group(1)), "us_per_step": float(push.group(2)),
            "whole": float(whole.group(1)) if whole else float("nan"), "parts": parts}


def main(argv: list[str]) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("case", nargs="?", default="titan4-flight")
    ap.add_argument("--old", default=None, help="git ref of the code to compare with (e.g. 33b94be)")
    ap.add_argument("--repeat", type=int, default=3, help="warm fresh processes; the best is reported")
    ap.add_argument("--cli-only", action="store_true", help="only the end-to-end `plfsep run` figure")
    args = ap.parse_args(argv)

    print_cli(args.case, cli_end_to_end(args.case, max(1, args.repeat)))
    print_phases(cli_phases(args.case, max(1, args.repeat)), max(1, args.repeat))
    if args.cli_only:
        return
    imp = import_time()
    with tempfile.TemporaryDirectory() as numba_cache:
        env = dict(os.environ, NUMBA_CACHE_DIR=numba_cache)
        fresh_process(args.case, dict(os.environ))          # the modal cache is present for both
        cold = fresh_process(args.case, env)
        warms = [fresh_process(args.case, env) for _ in range(max(1, args.repeat))]
    warm = min(warms, key=lambda r: r["push"])
    warm_cpu = min(r["push_cpu"] for r in warms)

    from plfsep_mb.inputs.case import load_case
    from plfsep_mb.run.runner import run_case
    t0 = time.perf_counter()
    result = run_case(load_case(args.case), None)
    t_whole = time.perf_counter() - t0
    solver = result.summary["solver"]
    steps = per_step(args.case)
    steps_late = per_step(args.case, n_skip=3000)
    old = old_push(args.old, args.case) if args.old else None

    print(f"case {args.case}: {warm['steps']} push steps")
    print(f"import plfsep_mb.run.runner (fresh process): {imp:.2f} s")
    print(f"cold (empty compile cache): import {cold['import']:.2f} s + modal {cold['modal']:.2f} s + build "
          f"{cold['build']:.2f} s + kernel compile {cold['kernel_load']:.2f} s + push {cold['push']:.2f} s")
    print(f"warm (compile cache present): import {warm['import']:.2f} s + modal {warm['modal']:.2f} s + build "
          f"{warm['build']:.2f} s + kernel load {warm['kernel_load']:.2f} s (simulate.load_push_kernels: the "
          f"first kernel of the process and the push kernels from numba's cache) "
          f"+ push {warm['push']:.2f} s = {1e6 * warm['push'] / warm['steps']:.0f} us/step "
          f"(best of {len(warms)}; push CPU time {warm_cpu:.2f} s = {1e6 * warm_cpu / warm['steps']:.0f} us/step)")
    print(f"whole run in process (push + free flight + clearance, no files): {t_whole:.2f} s "
          f"(free flight + clearance {solver.get('free_flight_wall_s', float('nan')):.2f} s)")
    print("\n| per step (warm, CPU time), us | new | old |")
    print("|---|---|---|")
    for k, v in steps.items():
        print(f"| {k} | {v:.0f} | |")
    print("\n| per step over steps 3000-4000 (warm, CPU time), us | new |")
    print("|---|---|")
    for k, v in steps_late.items():
        print(f"| {k} | {v:.0f} |")
    if old:
        for k, v in old["parts"].items():
            print(f"| (old) {k} | | {v:.0f} |")
        print(f"| push phase, s | {warm['push']:.2f} | {old['push']:.2f} |")
        print(f"| per step, us | {1e6 * warm['push'] / warm['steps']:.0f} | {old['us_per_step']:.0f} |")
        print(f"| whole run in process, s | {t_whole:.2f} | {old['whole']:.2f} |")


if __name__ == "__main__":
    main(sys.argv[1:])
