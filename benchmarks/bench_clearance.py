"""Benchmark of the clearance kernels (plfsep_mb.clearance.certify) on the default case `titan4-flight`.

Measures (wall time, this machine):
  1. one distances() call (all 9 pairs) at a few instants of a plausible free flight;
  2. the certified check of a 3-s free flight: sectors leave at 5.6 m/s radially outward with a
     19 deg/s pitch rate (nose outward, ω = 19 deg/s e_t), the vehicle accelerates at 1.5 g0 along e_z
     (flight environment, no gravity), i.e. each sector c.g. accelerates at -1.5 g0 e_z relative to it.
     Target (issue 6): ≤ 5 s.

  3. --replay FILE...: the check alone on the states of a run recorded by
     benchmarks/record_clearance_inputs.py (every integrator state the runner handed it): wall and
     CPU time, sample evaluations and the model's work counters (u = Φ Q evaluations of one sector,
     sector–body kernels, BVH refits, sector–sector pairs: load-independent), against the recording.

Run:  python benchmarks/bench_clearance.py [--n-theta 24 --n-s 60]
      python benchmarks/bench_clearance.py --replay /tmp/plfsep_clearance_inputs/titan4-flight.pkl
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np

from plfsep_mb.inputs.case import load_case
from plfsep_mb.clearance import ClearanceModel, State, certify, distances, point_speed_bound, sector_meshes_from_case
from plfsep_mb.physics.geometry import SECTORS, sector_axes

G0 = 9.80665


def rotation(axis_angle: np.ndarray) -> np.ndarray:
    """Rodrigues' formula: R = I + sin θ K + (1 - cos θ) K², K the cross matrix of the unit axis."""
    th = float(np.linalg.norm(axis_angle))
    if th == 0.0:
        return np.eye(3)
    k = axis_angle / th
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + math.sin(th) * K + (1 - math.cos(th)) * K @ K


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--n-theta", type=int, default=24)
    ap.add_argument("--n-s", type=int, default=60)
    ap.add_argument("--v", type=float, default=5.6, help="radial c.g. velocity, m/s")
    ap.add_argument("--pitch", type=float, default=19.0, help="pitch rate, deg/s")
    ap.add_argument("--accel", type=float, default=1.5, help="vehicle acceleration, g0")
    ap.add_argument("--t-end", type=float, default=3.0)
    ap.add_argument("--dt", type=float, default=0.01)
    args = ap.parse_args()

    case = load_case("titan4-flight")
    t0 = time.perf_counter()
    verts, faces, cg = sector_meshes_from_case(case, args.n_theta, args.n_s)
    model = ClearanceModel.from_case(case, verts, faces)
    print(f"model: {sum(len(v) for v in verts)} vertices, {sum(len(f) for f in faces)} faces, "
          f"{len(model.pairs)} pairs, built in {time.perf_counter() - t0:.2f} s")

    a = args.accel * G0
    er = np.array([sector_axes(s)[0] for s in SECTORS])
    et = np.array([sector_axes(s)[1] for s in SECTORS])
    v0 = args.v * er
    w = math.radians(args.pitch) * et

    def state(t: float) -> State:
        R = np.array([rotation(wi * t) for wi in w])
        return State(R, cg + v0 * t, np.array([0.0, 0.0, 0.5 * a * t * t]),
                     sector_v=v0 - np.array([0.0, 0.0, a * t]))

    def speed(ta: float, tb: float) -> np.ndarray:
        # |v_rel(t)| ≤ |v0| + a t on [ta, tb]; constant ω here
        return np.array([point_speed_bound(np.linalg.norm(v0[i]) + a * tb, np.linalg.norm(w[i]), model.r_max[i])
                         for i in range(3)])

    for t in (0.0, 0.05, 0.5, 2.0):
        st = state(t)
        n = 20
        t1 = time.perf_counter()
        for _ in range(n):
            d, _, _ = distances(model, st.sector_R, st.sector_p, st.vehicle_p)
        print(f"distances() at t = {t:4.2f} s: {(time.perf_counter() - t1) / n * 1e3:6.2f} ms   "
              f"d = {np.array2string(d, precision=3)}")

    # flexible variant: 20 smooth breathing-like modes, 2 mm amplitudes (bound as margin, far from contact)
    rng = np.random.default_rng(0)
    modes = []
    for v in verts:
        x = v - v.mean(0)
        basis = np.stack([np.sin((k + 1) * np.pi * (x[:, 2] - x[:, 2].min()) / np.ptp(x[:, 2])) for k in range(20)], 1)
        modes.append(basis[:, None, :] * rng.standard_normal((1, 3, 20)) / 3.0)
    flex = ClearanceModel.from_case(case, verts, faces, modes=modes)
    st = state(0.05)
    for mode in ("auto", "exact"):
        n = 20
        t1 = time.perf_counter()
        for _ in range(n):
            d, _, _ = distances(flex, st.sector_R, st.sector_p, st.vehicle_p,
                                modal_amplitudes=np.full((3, 20), 2e-3), elastic=mode)
        print(f"distances(elastic={mode!r}, 20 modes) at t = 0.05 s: {(time.perf_counter() - t1) / n * 1e3:6.2f} ms")

    full = certify(model, state, 0.0, args.t_end, speed, dt=args.dt)
    print(f"certify {args.t_end:.1f} s without early end (to t_end): wall {full.wall_s:.2f} s, "
          f"{full.evaluations} evaluations, recontact {full.recontact}")
    res = certify(model, state, 0.0, args.t_end, speed, dt=args.dt,
                  relative_acceleration=np.array([0.0, 0.0, -a]))
    k = res.worst
    print(f"certify {args.t_end:.1f} s: wall {res.wall_s:.2f} s, {res.evaluations} evaluations, "
          f"ended at {res.end_time:.3f} s ({res.end_reason})")
    for j, name in enumerate(zip(res.pair_sector, res.pair_body)):
        print(f"  {name[0]}-{name[1]:8s} opened {res.opened_time[j]:.4f} s  min {res.pair_min[j]:.4f} m "
              f"at {res.pair_min_time[j]:.4f} s  (certified ≥ {res.pair_lower_bound[j]:.4f})  "
              f"retired {res.retired_time[j]:.3f} s  recontact {bool(res.pair_recontact[j])}")
    print("summary:", res.summary(), "worst pair", k)



def replay(paths):
    """Time the check alone on states recorded by benchmarks/record_clearance_inputs.py."""
    import pickle

    from plfsep_mb.clearance.run_check import ClearanceCheck

    for path in paths:
        with open(path, "rb") as f:
            blob = pickle.load(f)
        check = object.__new__(ClearanceCheck)
        check.__dict__.update(blob["check"])
        if "ff_twist" not in blob["check"]:
            raise SystemExit(f"{path}: recorded by an older check; re-record with "
                             "benchmarks/record_clearance_inputs.py")
        t0, c0 = time.perf_counter(), time.process_time()
        s, _ = check.finish(blob["groups"], blob["t_run"])
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
        r = check.result
        before = blob.get("summary", {})
        print(f"{path}: check {wall:.2f} s wall, {cpu:.2f} s CPU ({s['evaluations']} evaluations; work "
              f"{check.model.counters}; recorded run: {before.get('evaluations')} evaluations, "
              f"{blob.get('wall_s', float('nan')):.2f} s), {s['verdict']}"
              f"{' (' + s['verdict_reason'] + ')' if s['verdict_reason'] else ''}: min {s['min_m'] * 1e3:.1f} mm "
              f"{s['sector']}-{s['body']} at {s['time_s']:.4f} s; end {r.end_time:.3f} s ({r.end_reason})")
        for k, name in enumerate(check.model.pair_names):
            print(f"  {name:11s} opened {r.opened_time[k]:.5f} s  watched {r.watch_time[k]:.4f} s  "
                  f"min {r.pair_min[k] * 1e3:8.2f} mm at {r.pair_min_time[k]:.4f} s  recontact {bool(r.pair_recontact[k])}"
                  f" at {r.pair_recontact_time[k]:.5f} s")


if __name__ == "__main__" and len(__import__("sys").argv) > 2 and __import__("sys").argv[1] == "--replay":
    replay(__import__("sys").argv[2:])
    raise SystemExit


if __name__ == "__main__":
    main()
