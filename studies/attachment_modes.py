"""What the attachment modes change: the push phase with normal + attachment modes (the default)
against the normal modes alone, for the flight and the force-margin configurations.

    python studies/attachment_modes.py [--out DIR]

For each configuration and modal basis: c.g. velocity, pitch rate, the times of the first and of the
last rivet failure on J1 and the end of the push phase; and, once per case, the joint flexibility
check of `plfsep modes` (unit load at each joint node, joint open and riveted, against the full FE).
Writes attachment_modes.json (after every run) and attachment_modes.md into DIR (default
studies/out/attachment_modes).
"""

from __future__ import annotations

import argparse
import json
import sys

import numpy as np

from _common import markdown_table, out_dir

from plfsep_mb.inputs.case import load_case
from plfsep_mb.run.simulate import build_coupled, run_push, sector_rates
from plfsep_mb.physics.structure.build import fe_params_from_case, modal_model_and_hit
from plfsep_mb.physics.structure.fe import build_sector_fe
from plfsep_mb.physics.structure.modes import modal_model
from plfsep_mb.physics.structure.report import case_attachment_check

CASES = ("titan4-flight", "titan4-force-margin")


def push_result(case, mm) -> dict:
    """Push phase of `case` on the modal model `mm`: rates at its end, J1 rivet failure times."""
    cm = build_coupled(case, modal=mm)
    st, _, info = run_push(cm)
    r = sector_rates(cm, st.q, st.v, st.t)
    fail = st.rivet_failure_time[0]
    return {"modes": int(mm.n_modes), "cg_velocity_m_s": float(r["cg_velocity"].mean()),
            "pitch_rate_deg_s": float(np.degrees(r["pitch_rate"].mean())),
            "first_rivet_failure_ms": float(np.nanmin(fail) * 1e3),
            "last_rivet_failure_ms": float(np.nanmax(fail) * 1e3),
            "push_end_ms": float(st.t * 1e3), "wall_s": float(info["wall_s"])}


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out")
    args = ap.parse_args(argv)
    folder = out_dir("attachment_modes", args.out)
    data, rows = {}, []
    for name in CASES:
        case = load_case(name)
        full, _ = modal_model_and_hit(case)
        normal = modal_model(build_sector_fe(fe_params_from_case(case)), case.structure.cutoff,
                             case.structure.damping_ratio, with_attachment=False)
        data[name] = {"flexibility_check": case_attachment_check(case, full)}
        for label, mm in (("normal + attachment", full), ("normal only", normal)):
            print(f"  {name}: push phase with {label} modes", flush=True)
            res = push_result(case, mm)
            data[name][label] = res
            (folder / "attachment_modes.json").write_text(json.dumps(data, indent=2))
            ref = data[name]["normal + attachment"]
            rows.append([name, label, res["modes"], f"{res['cg_velocity_m_s']:.3f}",
                         f"{100 * (res['cg_velocity_m_s'] / ref['cg_velocity_m_s'] - 1):+.1f} %",
                         f"{res['pitch_rate_deg_s']:.2f}",
                         f"{100 * (res['pitch_rate_deg_s'] / ref['pitch_rate_deg_s'] - 1):+.1f} %",
                         f"{res['first_rivet_failure_ms']:.2f}", f"{res['last_rivet_failure_ms']:.2f}",
                         f"{res['push_end_ms']:.2f}"])
    table = markdown_table(["case", "modal basis", "modes", "v (m/s)", "Δv", "pitch (deg/s)", "Δpitch",
                            "J1 first rivet fails (ms)", "J1 last (ms)", "push end (ms)"], rows)
    chk = []
    for name in CASES:
        c = data[name]["flexibility_check"]
        for label, key in (("reduced", "reduced"), ("normal only", "normal_only")):
            e = c[key]
            chk.append([name, label, f"{100 * e['free_deflection_error']['max']:.2g} %",
                        f"{100 * e['riveted_opening_error']['median']:.3g} %",
                        f"{100 * e['riveted_peak_rivet_force_error']['median']:.3g} %"])
    table2 = markdown_table(["case", "model", "joint open: deflection error (worst node)",
                             "riveted: opening error (median node)",
                             "riveted: peak rivet force error (median node)"], chk)
    text = ("# Attachment modes: what they change\n\n## Push phase\n\n" + table
            + "\n## Joint flexibility against the full FE (unit load at each joint node)\n\n" + table2)
    (folder / "attachment_modes.md").write_text(text)
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
