"""Why the pitch rate moves with the sector mesh (issue 14, step 0): one push phase per variant, each
changing one thing (the mesh in one direction, the cutoff, the attachment modes, rigid sectors), with
what the pitch rate is made of.

    python studies/mesh_sensitivity.py [CASE] [--variants NAME,...] [--list] [--rerun]

Per variant: the sector mass properties of the modal model (mass, c.g. height, pitch inertia about
the c.g.), the mode counts, v and pitch at the end of the push phase for the flexible and for the rigid
sectors on the same mass properties, the joint impulse and angular impulse about the pitch axis with
their ratio (the effective moment arm of the joint thrust about the c.g.), and the rivet release
profile (failure time of J1's rivets at the 0/10/25/50/75/90/100 % arc-length quantiles). The
decomposition pitch = H_t / I_t (H_t the angular impulse about the c.g. along the pitch axis, I_t
the pitch inertia) separates what the mesh does to the load (H_t) from what it does to the inertia.
Along the joint (8 equal arc-length bins): bellows and rivet impulse, their pitch moment on the
assembled levers, bellows disengagement and rivet release times; J1 rivet openings at a few times
near the nose, where the built-in mesh ends (the cap tangency, 17.17 m of 17.68 m on titan4-flight).
Writes studies/out/mesh_sensitivity/<case>.json after every variant; a finished variant is reused.
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np

from _common import STUDIES_OUT, markdown_table

from plfsep_mb.inputs.case import load_case
from plfsep_mb.physics.structure.build import fe_params_from_case, modal_model_and_hit
from plfsep_mb.physics.structure.fe import build_sector_fe
from plfsep_mb.physics.structure.modes import modal_model
from plfsep_mb.run.simulate import (_Work, build_coupled, initial_push_state, push_finished, push_step, rivet_openings,
                                   sector_rates)


def mesh(nc: int, nm: int) -> list[str]:
    return [f"structure.elements_circumferential={nc}", f"structure.elements_meridional={nm}"]


# name: (overrides, options); options: "normal_only" drops the attachment modes
VARIANTS = {
    "24x60": (mesh(24, 60), {}),
    "36x90": (mesh(36, 90), {}),
    "48x120": (mesh(48, 120), {}),
    "36x60 (circ only)": (mesh(36, 60), {}),
    "48x60 (circ only)": (mesh(48, 60), {}),
    "24x90 (merid only)": (mesh(24, 90), {}),
    "24x120 (merid only)": (mesh(24, 120), {}),
    "24x60 cutoff 400 Hz": (mesh(24, 60) + ["structure.cutoff=400 Hz"], {}),
    "48x120 cutoff 400 Hz": (mesh(48, 120) + ["structure.cutoff=400 Hz"], {}),
    "24x60 normal only": (mesh(24, 60), {"normal_only": True}),
    "24x90 normal only": (mesh(24, 90), {"normal_only": True}),
    "48x120 normal only": (mesh(48, 120), {"normal_only": True}),
}
QUANTILES = (0.0, 0.1, 0.25, 0.5, 0.75, 0.9, 1.0)
BINS = 8   # equal arc-length bins along the joint for the profiles
SNAP_MS = (0.2, 0.4, 0.6, 1.0, 1.5, 2.0)          # times of the opening snapshots
SNAP_S = (15.0, 16.5, 17.0, 17.17, 17.4, 17.67)  # arc lengths (m) of the snapshots: the last joint node of
#                                                 the built-in mesh is at 17.17 m (the cap tangency)


def modal_of(case, normal_only: bool):
    if not normal_only:
        return modal_model_and_hit(case)[0]
    st = case.structure
    return modal_model(build_sector_fe(fe_params_from_case(case)), st.cutoff, st.damping_ratio,
                       with_attachment=False)


def run_push_profiled(cm):
    """The push phase (as run_push) accumulating, per joint cell, the bellows impulse Σ F dt (N s) and
    the time its bellows disengages, and per rivet the impulse of its force."""
    st, data, work = initial_push_state(cm), cm.pin_model.createData(), _Work(cm)  # work: the loop's scratch
    bellows_impulse, rivet_impulse = np.zeros_like(st.f_bellows), np.zeros_like(st.f_rivet)
    disengaged = np.full(st.engaged.shape, np.nan)
    near = [int(np.argmin(abs(cm.rivet_s - x))) for x in SNAP_S]
    snaps, pending = {}, list(SNAP_MS)
    n_max = int(np.ceil(cm.push_t_max / cm.dt - 1e-9))
    t0 = time.perf_counter()
    for _ in range(n_max):
        push_step(cm, data, st, work)
        bellows_impulse += st.f_bellows * cm.dt
        rivet_impulse += st.f_rivet * cm.dt
        disengaged[~st.engaged & np.isnan(disengaged)] = st.t
        if pending and st.t * 1e3 >= pending[0] - 1e-9:
            openings = rivet_openings(cm, st)   # failed rivets included
            snaps[f"{pending.pop(0):g} ms"] = [float(1e3 * openings[0, i]) for i in near]
        if push_finished(cm, st):
            break
    snaps["rivet_s_m"] = [float(cm.rivet_s[i]) for i in near]
    return st, bellows_impulse, rivet_impulse, disengaged, snaps, time.perf_counter() - t0


def binned(s, values, length):
    """Sum of values (3 joints, n) over BINS equal bins of s in [0, length], mean over the joints."""
    idx = np.minimum((s / length * BINS).astype(int), BINS - 1)
    return [float(values[:, idx == b].sum(axis=1).mean()) for b in range(BINS)]


def binned_mean(s, values, length):
    idx = np.minimum((s / length * BINS).astype(int), BINS - 1)
    return [float(np.nanmean(values[:, idx == b])) for b in range(BINS)]


def pitch_levers(cm) -> np.ndarray:
    """(3 sectors, 3 joints, n_cells + n_rivets) m: pitch moment about the sector c.g. of a unit net
    separating force at each joint point, sign (X0 × n_j) · e_t on the assembled geometry (the sectors
    turn by < 0.3 deg and the rails deflect by mm in the push phase)."""
    lev = np.zeros((3, 3, cm.side_X0.shape[1]))
    for s in range(6):
        j, k = s // 2, cm.side_sector[s]
        lev[k, j] = cm.side_sign[s] * np.cross(cm.side_X0[s], cm.normals[j]) @ cm.sector_axes[k, 1]
    return lev


def pitch_moment_bins(cm, bellows_impulse, rivet_impulse, length) -> dict:
    """Angular impulse about the pitch axis (N m s, sector mean) of the bellows and of the rivets per
    arc-length bin, on the levers of pitch_levers; their sum estimates H_pitch."""
    lev = pitch_levers(cm)
    n = cm.n_cells
    hb = np.einsum("kji,ji->ki", lev[:, :, :n], bellows_impulse).mean(axis=0)
    hr = -np.einsum("kji,ji->ki", lev[:, :, n:], rivet_impulse).mean(axis=0)
    return {"bellows": binned(cm.cell_s, hb[None], length), "rivets": binned(cm.rivet_s, hr[None], length),
            "estimate_total": float(hb.sum() + hr.sum())}


def push_measures(cm) -> dict:
    """v, pitch, the impulse decomposition and the release profile of one push phase (sector means)."""
    st, bi, ri, dis, snaps, wall = run_push_profiled(cm)
    r = sector_rates(cm, st.q, st.v, st.t)
    e_t = cm.sector_axes[:, 1]
    i_t = np.einsum("ki,kij,kj->k", e_t, cm.inertia_world, e_t)
    h_t = np.einsum("ki,ki->k", st.angular_impulse, e_t)
    j_mag = np.linalg.norm(st.impulse, axis=1)
    fail = st.rivet_failure_time[0]
    order = np.argsort(cm.rivet_s)
    length = float(cm.cell_s[-1] + 0.5 * cm.cell_length)
    tail = cm.cell_s > SNAP_S[0]   # the cells near the nose, where the mesh matters
    return {"cg_velocity_m_s": float(r["cg_velocity"].mean()),
            "pitch_rate_deg_s": float(np.degrees(r["pitch_rate"].mean())),
            "pitch_inertia_kg_m2": float(i_t.mean()), "angular_impulse_pitch_Nms": float(h_t.mean()),
            "impulse_Ns": float(j_mag.mean()), "moment_arm_m": float((h_t / j_mag).mean()),
            "H_over_I_deg_s": float(np.degrees((h_t / i_t).mean())),
            "release_profile_ms": [float(np.quantile(fail[order], q) * 1e3) if np.all(np.isfinite(fail))
                                   else None for q in QUANTILES],
            "release_first_ms": float(np.nanmin(fail) * 1e3), "release_last_ms": float(np.nanmax(fail) * 1e3),
            "release_first_s_m": float(cm.rivet_s[np.nanargmin(fail)]),
            "bellows_impulse_per_joint_Ns": float(bi.sum(axis=1).mean()),
            "rivet_impulse_per_joint_Ns": float(ri.sum(axis=1).mean()),
            "bellows_impulse_centroid_m": float((bi * cm.cell_s).sum() / bi.sum()),
            "bins_m": [length * (b + 0.5) / BINS for b in range(BINS)],
            "bellows_impulse_bins_Ns": binned(cm.cell_s, bi, length),
            "rivet_impulse_bins_Ns": binned(cm.rivet_s, ri, length),
            "disengage_bins_ms": [1e3 * x for x in binned_mean(cm.cell_s, dis, length)],
            "release_bins_ms": [1e3 * x for x in binned_mean(cm.rivet_s, st.rivet_failure_time, length)],
            "j1_rivet_opening_mm": snaps, "pitch_moment_bins_Nms": pitch_moment_bins(cm, bi, ri, length),
            "tail_cells": {"s_m": cm.cell_s[tail].tolist(), "bellows_impulse_Ns": bi[:, tail].mean(axis=0).tolist(),
                           "disengage_ms": (1e3 * dis[:, tail].mean(axis=0)).tolist()},
            "joint_length_m": length, "push_end_ms": float(st.t * 1e3), "push_s": wall}


def run_variant(case_name: str, overrides: list[str], opts: dict) -> dict:
    case = load_case(case_name, overrides)
    t0 = time.perf_counter()
    mm = modal_of(case, opts.get("normal_only", False))
    build_s = time.perf_counter() - t0
    flex = push_measures(build_coupled(case, modal=mm))
    rigid = push_measures(build_coupled(case, modal=mm, elastic=False))
    return {"overrides": overrides, "options": opts, "modal_s": build_s,
            "n_normal": int(mm.n_normal), "n_attachment": int(mm.n_attachment),
            "joint_nodes": [len(s) for s in mm.joint_s], "mass_kg": float(mm.mass),
            "cg_height_m": float(mm.cg_vehicle[2]), "flexible": flex, "rigid": rigid}


def table(results: dict) -> str:
    rows = []
    for name, r in results.items():
        f, g = r["flexible"], r["rigid"]
        rows.append([name, f"{r['n_normal']}+{r['n_attachment']}", f"{r['mass_kg']:.2f}", f"{r['cg_height_m']:.4f}",
                     f"{f['pitch_inertia_kg_m2']:.1f}", f"{f['cg_velocity_m_s']:.5f}", f"{f['pitch_rate_deg_s']:.4f}",
                     f"{f['angular_impulse_pitch_Nms']:.3f}", f"{f['moment_arm_m']:.4f}",
                     f"{g['cg_velocity_m_s']:.5f}", f"{g['pitch_rate_deg_s']:.4f}",
                     f"{f['release_first_ms']:.2f}-{f['release_last_ms']:.2f}", f"{f['push_end_ms']:.2f}"])
    return markdown_table(["variant", "modes n+a", "mass kg", "c.g. z m", "I_pitch kg m²", "v flex", "pitch flex",
                           "H_pitch N m s", "arm m", "v rigid", "pitch rigid", "J1 release ms", "push end ms"],
                          rows)


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("case", nargs="?", default="titan4-flight")
    ap.add_argument("--variants", help="comma-separated names (default: all); --list shows them")
    ap.add_argument("--list", action="store_true")
    ap.add_argument("--rerun", action="store_true", help="recompute the named variants even if stored")
    args = ap.parse_args(argv)
    if args.list:
        print("\n".join(VARIANTS))
        return 0
    names = args.variants.split(",") if args.variants else list(VARIANTS)
    folder = STUDIES_OUT / "mesh_sensitivity"
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"{args.case}.json"
    results = json.loads(path.read_text()) if path.is_file() else {}
    for name in names:
        overrides, opts = VARIANTS[name]
        stored = results.get(name, {})
        if not args.rerun and stored.get("overrides") == overrides and stored.get("options") == opts:
            continue
        print(f"  {name}", flush=True)
        results[name] = run_variant(args.case, overrides, opts)
        path.write_text(json.dumps(results, indent=1))
    print(table({n: results[n] for n in VARIANTS if n in results}))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
