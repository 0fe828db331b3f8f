"""The ``plfsep modes CASE --out DIR`` job: modal model summary (modes.json) and pictures of
the first elastic mode shapes (mode_<k>.png). Reads a Case, writes files, returns the dict."""
from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from .build import modal_model_and_hit
from .flexibility import attachment_check
from .modes import ModalModel


def summary(mm: ModalModel, build_s: float, cache_hit: bool) -> dict:
    """modes.json content (SI; names carry the unit). Frame: ModalModel docstring."""
    info = mm.info
    return {
        "rigid_frequencies_hz": [float(f) for f in mm.rigid_frequencies_hz],
        "elastic_frequencies_hz": [float(f) for f in mm.normal_frequencies_hz],
        "cutoff_hz": mm.cutoff_hz,
        "normal_modes": int(mm.n_normal),
        "attachment_modes": int(mm.n_attachment),
        "joint_nodes_per_edge": [int(len(s)) for s in mm.joint_s],
        "mass_kg": float(mm.mass),
        "cg_m": [float(x) for x in mm.cg_vehicle],
        "cg_frame": "vehicle axes, reference sector S1 (theta 0..120 deg)",
        "inertia_kg_m2": np.asarray(mm.inertia).tolist(),
        "inertia_frame": "about the c.g., body axes (e_r, e_t, e_z) of the sector",
        "final_frequencies_hz": [float(f) for f in mm.final_frequencies_hz],
        "damping_ratio": float(mm.zeta[0]) if len(mm.zeta) else None,
        "n_nodes": int(info.get("n_nodes", len(mm.vertices))),
        "n_dof": int(info.get("n_dof", 6 * len(mm.vertices))),
        "n_quads": int(info.get("n_quads", len(mm.faces))),
        "build_s": float(info.get("build_s", build_s)),
        "rigid_to_first_elastic_frequency_ratio": info.get("rigid_to_first_elastic"),
        "import": {k: info[k] for k in ("source", "matrices", "wtmass", "dropped_null_dofs",
                                         "condensed_massless_dofs", "geometry_check")
                   if k in info} or None,
        "load_s": float(build_s),
        "cache_hit": bool(cache_hit),
    }


def case_attachment_check(case, mm: ModalModel) -> dict | None:
    """:func:`~plfsep_mb.physics.structure.flexibility.attachment_check` with the case's rivets (stations
    at the pitch along the joint, stiffness = the curve's elastic slope x strength scale)."""
    from plfsep_mb.inputs.case import rivet_curve_path
    from plfsep_mb.physics.geometry import profile_from_case
    from plfsep_mb.physics.joint.rivets import load_rivet_curve, rivet_stations

    rv = case.joint.rivets
    rivet_s = rivet_stations(profile_from_case(case).length, rv.pitch)
    k = load_rivet_curve(rivet_curve_path(rv.curve)).stiffness * rv.strength_scale
    return attachment_check(mm, rivet_s, k)


def plot_mode(mm: ModalModel, k: int, path, title: str = ""):
    """Final mode k drawn on the sector (body frame), coloured by |u|, from outside (along
    -e_r) and from the side (along e_t); the undeformed outline is grey (PNG)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    X = np.asarray(mm.vertices)
    u = np.asarray(mm.vertex_shapes[:, :, k])
    mag = np.linalg.norm(u, axis=1)
    scale = 0.1 * np.ptp(X, axis=0).max() / max(mag.max(), 1e-30)
    Y = X + scale * u
    faces = np.asarray(mm.faces)
    cmap = plt.get_cmap("viridis")
    fig = plt.figure(figsize=(9, 7))
    lo, hi = np.minimum(X.min(0), Y.min(0)), np.maximum(X.max(0), Y.max(0))
    c, h = 0.5 * (lo + hi), 0.5 * (hi - lo).max()
    for i, (elev, azim, name) in enumerate(((5, 0, "outside view (along -e_r)"),
                                            (5, -90, "side view (along +e_t)"))):
        ax = fig.add_subplot(1, 2, i + 1, projection="3d")
        if len(faces):
            ax.add_collection3d(Poly3DCollection(X[faces], facecolors="none",
                                                 edgecolor=(0.6, 0.6, 0.6, 0.3), linewidths=0.2))
            col = cmap(mag[faces].mean(1) / max(mag.max(), 1e-30))
            ax.add_collection3d(Poly3DCollection(Y[faces], facecolors=col, edgecolor="k",
                                                 linewidths=0.05))
        else:
            ax.scatter(*Y.T, c=mag, s=2)
        ax.set_xlim(c[0] - h, c[0] + h)
        ax.set_ylim(c[1] - h, c[1] + h)
        ax.set_zlim(c[2] - h, c[2] + h)
        ax.set_box_aspect((1, 1, 1))
        ax.set_xlabel("e_r (m)")
        ax.set_ylabel("e_t (m)")
        ax.set_zlabel("e_z (m)")
        ax.view_init(elev=elev, azim=azim)
        ax.set_title(name, fontsize=9)
    fig.suptitle(title or f"sector mode {k + 1}: {mm.final_frequencies_hz[k]:.2f} Hz "
                 f"(shape exaggerated, colour = |u|)")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def run_modes(case, out_dir, n_plots: int = 6, export_dir=None) -> dict:
    """Build (or load) the sector's modal model, write ``modes.json`` and ``mode_<k>.png``;
    with ``export_dir``, also the reduced model as OUTPUT4 and NPZ (nastran.write_reduced)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    mm, hit = modal_model_and_hit(case)
    dt = time.perf_counter() - t0
    data = {"case": getattr(case, "name", ""), **summary(mm, dt, hit),
            "attachment_check": case_attachment_check(case, mm)}
    (out / "modes.json").write_text(json.dumps(data, indent=2))
    pngs = []
    for k in range(min(n_plots, mm.n_modes)):
        p = out / f"mode_{k + 1}.png"
        plot_mode(mm, k, p)
        pngs.append(str(p))
    data["pngs"] = pngs
    if export_dir is not None:
        from .nastran import write_reduced
        data["exported"] = [str(p) for p in write_reduced(mm, export_dir)]
    return data
