"""Force margin of the separation system, three-strand (flight) vs two-strand (force-margin test).

    python studies/force_margin.py [--out DIR]

For each configuration: the energy the bellows deliver to the rails and the peak bellows thrust
per joint, against what shearing every rivet needs (energy: rivets × area under the shear curve;
force: rivets × peak shear force), and the paper's criterion: the two-strand test succeeding
shows at least 50 % force margin in flight when the flight thrust is ≥ 1.5 × the two-strand
thrust. Writes force_margin.md / .json into DIR (default studies/out/force_margin).
"""

from __future__ import annotations

import argparse
import json
import sys

import numpy as np
import xarray as xr

from _common import markdown_table, out_dir, rivet_needs, run_into

from plfsep_mb.inputs.case import load_case
from plfsep_mb.physics.geometry import profile_from_case

CASES = {"3 strands (titan4-flight)": "titan4-flight", "2 strands (titan4-force-margin)": "titan4-force-margin"}


def peak_joint_thrust(run_dir) -> float:
    """Peak over time of the bellows thrust of one joint (N), estimated as the mean of the four station
    gauge pressures × w × joint length (the stations span the joint; max over the joints)."""
    ds = xr.load_dataset(run_dir / "timeseries.nc", engine="h5netcdf")
    case = load_case(ds.attrs["case"])
    p = ds["station_pressure"].values - case.environment.ambient_pressure          # (time, joint, station)
    length = profile_from_case(case).length
    return float((np.clip(p, 0.0, None).mean(axis=2) * case.joint.bellows.width * length).max())


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out")
    args = ap.parse_args(argv)
    folder = out_dir("force_margin", args.out)
    rows, data = [], {}
    for label, name in CASES.items():
        s = run_into(folder, name, free_flight=False)
        need_energy, need_force = rivet_needs(load_case(name))
        e = s["energy_J"]
        have_energy = e["bellows_work"]
        thrust = peak_joint_thrust(folder / name)
        data[name] = {"strands": s["strands"], "bellows_work_J": have_energy, "rivet_energy_needed_J": need_energy,
                      "rivet_work_J": e["rivet_work"], "peak_joint_thrust_N": thrust,
                      "rivet_force_needed_per_joint_N": need_force,
                      "energy_margin": have_energy / need_energy - 1.0, "force_margin": thrust / need_force - 1.0,
                      "released": s["released"], "mean_cg_velocity_m_s": s["mean"]["cg_velocity_m_s"]}
        d = data[name]
        rows.append([label, f"{have_energy / 1e3:.1f}", f"{need_energy / 1e3:.2f}", f"{100 * d['energy_margin']:.0f} %",
                     f"{thrust / 1e3:.0f}", f"{need_force / 1e3:.0f}", f"{100 * d['force_margin']:.0f} %",
                     "yes" if d["released"] else "no"])
    f3 = data["titan4-flight"]["peak_joint_thrust_N"]
    f2 = data["titan4-force-margin"]["peak_joint_thrust_N"]
    criterion = f3 / f2 - 1.0
    text = ("# Force margin\n\n"
            + markdown_table(["configuration", "bellows work on rails kJ", "energy to shear all rivets kJ",
                              "energy margin", "peak thrust per joint kN", "all rivets' peak shear kN",
                              "force margin", "all rivets sheared"], rows)
            + f"\nPaper's criterion: flight thrust / two-strand thrust − 1 = {100 * criterion:.0f} % "
              f"({'≥' if criterion >= 0.5 else '<'} 50 %): a successful two-strand test "
              f"{'demonstrates' if criterion >= 0.5 else 'does not demonstrate'} a 50 % force margin.\n")
    (folder / "force_margin.md").write_text(text)
    (folder / "force_margin.json").write_text(json.dumps({"cases": data, "thrust_ratio_minus_1": criterion}, indent=2))
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
