"""Fleet study: the 56, 66, 76 and 86-ft fairings with the same joint design, in the flight
environment (titan4-flight-env): velocity, pitch rate, push duration, peak pressure, min clearance
and force margin.

    python studies/fleet.py [--out DIR]

The payload envelope grows with the fairing (its cylinder ends as far below the fairing's cylinder
top as in the 56-ft case). Writes fleet.md, fleet.json, fleet.png and one run per length into DIR
(default studies/out/fleet).
"""

from __future__ import annotations

import argparse
import json
import sys

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from _common import markdown_table, out_dir, rivet_needs, run_into, save_figure  # noqa: E402

from plfsep_mb.inputs.case import load_case  # noqa: E402
from plfsep_mb.physics.geometry import profile_from_case  # noqa: E402

LENGTHS_FT = (56, 66, 76, 86)
BASE = "titan4-flight-env"


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out")
    args = ap.parse_args(argv)
    folder = out_dir("fleet", args.out)
    base = load_case(BASE)
    gap = profile_from_case(base).cylinder_length - base.vehicle.payload_envelope_cylinder_length
    rows, data = [], []
    for ft in LENGTHS_FT:
        sets = [f"fairing.length={ft} ft"]
        lc = profile_from_case(load_case(BASE, sets)).cylinder_length
        sets.append(f"vehicle.payload_envelope_cylinder_length={lc - gap:.4f} m")
        s = run_into(folder, BASE, sets, label=f"{ft}ft")
        c = s["clearance"]
        peak = max(s["peak_pressure_bar"].values())
        e = s["energy_J"]
        need_energy, _ = rivet_needs(load_case(BASE, sets))
        d = {"length_ft": ft, "cg_velocity_m_s": s["mean"]["cg_velocity_m_s"],
             "pitch_rate_deg_s": s["mean"]["pitch_rate_deg_s"], "push_duration_ms": 1e3 * s["push_end_s"],
             "peak_pressure_bar": peak, "min_clearance_m": c["min_m"], "min_clearance_pair": f"{c['sector']}-{c['body']}",
             "recontact": c["recontact"], "released": s["released"],
             "energy_margin": e["bellows_work"] / need_energy - 1.0}
        data.append(d)
        rows.append([ft, f"{d['cg_velocity_m_s']:.2f}", f"{d['pitch_rate_deg_s']:.1f}", f"{d['push_duration_ms']:.1f}",
                     f"{peak:.1f}", f"{1e3 * c['min_m']:.0f} ({d['min_clearance_pair']})",
                     "yes" if c["recontact"] else "no", f"{100 * d['energy_margin']:.0f} %"])
    text = ("# Fleet: same joint design, fairing lengths 56-86 ft, flight environment\n\n"
            + markdown_table(["length ft", "c.g. velocity m/s", "pitch deg/s", "push ms", "peak bellows bar",
                              "min clearance mm (pair)", "recontact",
                              "energy margin (bellows work / rivet shear energy - 1)"], rows))
    (folder / "fleet.md").write_text(text)
    (folder / "fleet.json").write_text(json.dumps(data, indent=2))
    print(text)
    fig, ax = plt.subplots(1, 3, figsize=(11, 3.4))
    L = [d["length_ft"] for d in data]
    ax[0].plot(L, [d["cg_velocity_m_s"] for d in data], "o-")
    ax[0].set_ylabel("c.g. velocity (m/s)")
    ax[1].plot(L, [d["pitch_rate_deg_s"] for d in data], "o-")
    ax[1].set_ylabel("pitch rate (deg/s)")
    ax[2].plot(L, [1e3 * d["min_clearance_m"] for d in data], "o-")
    ax[2].axhline(1e3 * base.vehicle.required_clearance, color="k", lw=1, label="required")
    ax[2].set_ylabel("min clearance (mm)")
    ax[2].legend(fontsize=8)
    for a in ax:
        a.set_xlabel("fairing length (ft)")
        a.grid(alpha=0.3)
    save_figure(fig, folder / "fleet.png", "Fleet study (flight environment, 1.5 g0)")
    print(f"wrote {folder / 'fleet.md'}, fleet.json, fleet.png")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
