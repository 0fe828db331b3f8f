"""The nose cap of the sector model (issue 14): the push phase of a case with the top node row a free
edge (``structure.nose_cap = "free"``, the model before session 5) and closed by the rigid cap lune
(``"rigid"``, fe.cap_ring) on a sequence of meridional meshes.

    python studies/nose_cap.py [CASE ...] [--meshes 60,90,120]

Per run: mean c.g. velocity and pitch rate of the sectors, the failure time of J1's tip rivet (the
rivet nearest the nose) and the first failure among J1's rivets beyond the last FE row (the cap),
modal-build and push CPU times. Writes studies/out/nose_cap/<case>.json as each run finishes.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from plfsep_mb.inputs.case import load_case
from plfsep_mb.physics.structure.build import modal_model_and_hit
from plfsep_mb.run.simulate import build_coupled, run_push, sector_rates


def run_one(case_name: str, cap: str, n_meridional: int) -> dict:
    case = load_case(case_name, [f"structure.nose_cap={cap}",
                                 f"structure.elements_meridional={n_meridional}"])
    c0 = time.process_time()
    mm, hit = modal_model_and_hit(case)
    c1 = time.process_time()
    cm = build_coupled(case, modal=mm)
    st, _, info = run_push(cm)
    r = sector_rates(cm, st.q, st.v, st.t)
    fail = np.asarray(st.rivet_failure_time[0])
    s_top = float(mm.joint_s[0][-1])
    cap_rivets = cm.rivet_s > s_top
    return {"cap": cap, "elements_meridional": n_meridional, "modes_per_sector": int(mm.n_modes),
            "cg_velocity_m_s": float(np.mean(r["cg_velocity"])),
            "pitch_rate_deg_s": float(np.degrees(np.mean(r["pitch_rate"]))),
            "tip_rivet_failure_ms": float(1e3 * fail[int(np.argmax(cm.rivet_s))]),
            "cap_rivets_first_failure_ms": float(1e3 * np.min(fail[cap_rivets])),
            "first_elastic_hz": float(mm.normal_frequencies_hz[0]),
            "modal_build_cpu_s": c1 - c0, "cache_hit": bool(hit),
            "push_cpu_s": time.process_time() - c1, "steps": info["steps"]}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("cases", nargs="*", default=["titan4-flight", "titan4-force-margin"])
    ap.add_argument("--meshes", default="60,90,120", help="meridional element counts (24 across)")
    ap.add_argument("--caps", default="free,rigid", help="structure.nose_cap values to run")
    args = ap.parse_args()
    out = Path(__file__).resolve().parent / "out" / "nose_cap"
    out.mkdir(parents=True, exist_ok=True)
    meshes = [int(m) for m in args.meshes.split(",")]
    rows = {c: [] for c in args.cases}
    for cap in args.caps.split(","):
        for nm in meshes:                 # both cases share each modal model: build it once
            for name in args.cases:
                rows[name].append(run_one(name, cap, nm))
                print(name, json.dumps(rows[name][-1]), flush=True)
                (out / f"{name}.json").write_text(json.dumps({"case": name, "runs": rows[name]}, indent=1))


if __name__ == "__main__":
    main()
