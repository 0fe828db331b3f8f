"""Mesh convergence of the push phase (issue 14, step 0): v and pitch rate of a case on a sequence of
sector meshes refined by the same factor in both directions, with the Richardson estimate of what
remains.

    python studies/mesh_convergence.py [CASE] [--levels 24x60,36x90,48x120]

For three meshes refined by the constant ratio r with results f1, f2, f3 (coarse to fine), the
observed order is p = ln((f1 - f2) / (f2 - f3)) / ln r and the Richardson extrapolate
f_inf = f3 + (f3 - f2) / (r^p - 1) (Roache, "Verification and Validation in Computational Science
and Engineering", 1998, ch. 5). Writes studies/out/mesh_convergence/<case>.json as each level
finishes.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

import numpy as np

from plfsep_mb.inputs.case import load_case
from plfsep_mb.run.simulate import build_coupled, run_push, sector_rates


def richardson(f1: float, f2: float, f3: float, r: float) -> dict:
    """Observed order and extrapolated value of three results on meshes refined by ratio r."""
    d12, d23 = f1 - f2, f2 - f3
    if d23 == 0.0 or d12 / d23 <= 0.0:
        return {"order": None, "extrapolated": None, "note": "not monotone: no Richardson estimate"}
    p = math.log(d12 / d23) / math.log(r)
    return {"order": p, "extrapolated": f3 + (f3 - f2) / (r ** p - 1.0)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("case", nargs="?", default="titan4-flight")
    ap.add_argument("--levels", default="24x60,36x90,48x120", help="circumferential x meridional elements")
    args = ap.parse_args()
    out = Path("studies/out/mesh_convergence")
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    for level in args.levels.split(","):
        nc, nm = (int(x) for x in level.split("x"))
        case = load_case(args.case, [f"structure.elements_circumferential={nc}",
                                     f"structure.elements_meridional={nm}"])
        t0 = time.perf_counter()
        cm = build_coupled(case)
        t1 = time.perf_counter()
        st, _, info = run_push(cm)
        r = sector_rates(cm, st.q, st.v, st.t)
        rows.append({"mesh": level, "modes_per_sector": int(cm.rec_push.omega.size // 3),
                     "cg_velocity_m_s": float(np.mean(r["cg_velocity"])),
                     "pitch_rate_deg_s": float(np.degrees(np.mean(r["pitch_rate"]))),
                     "modal_build_s": t1 - t0, "push_s": time.perf_counter() - t1, "steps": info["steps"]})
        print(json.dumps(rows[-1]), flush=True)
        (out / f"{args.case}.json").write_text(json.dumps({"case": args.case, "levels": rows}, indent=1))
    if len(rows) >= 3:
        a, b, c = rows[-3:]
        ratio = int(c["mesh"].split("x")[0]) / int(b["mesh"].split("x")[0])
        est = {k: richardson(a[k], b[k], c[k], ratio) for k in ("cg_velocity_m_s", "pitch_rate_deg_s")}
        for k, e in est.items():
            last = rows[-1][k]
            move = (rows[-1][k] - rows[-2][k]) / rows[-2][k]
            left = (e["extrapolated"] - last) / last if e.get("extrapolated") is not None else None
            print(f"{k}: last refinement moves {100 * move:+.3f} %, observed order {e['order']}, "
                  f"Richardson remainder {None if left is None else f'{100 * left:+.3f} %'}")
        (out / f"{args.case}.json").write_text(json.dumps({"case": args.case, "levels": rows,
                                                            "richardson": est}, indent=1))


if __name__ == "__main__":
    main()
