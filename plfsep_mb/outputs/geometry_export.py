"""`plfsep geometry`: sector meshes (GLB, STL) and joint lines / stations (JSON) of a case."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import trimesh

from plfsep_mb.physics.geometry import (JOINT_ANGLES, JOINTS, SECTOR_SPANS, cell_centers, envelope_from_case,
                                joint_line, meridian_grid, profile_from_case, rivet_positions, sector_mesh,
                                station_labels)


def sector_trimesh(case, sector: str, n_theta: int | None = None, n_s: int | None = None) -> trimesh.Trimesh:
    """Sector surface as a trimesh (outward normals), at the structure's mesh density × 2 by default."""
    profile = profile_from_case(case)
    n_theta = n_theta or 2 * case.structure.elements_circumferential
    n_s = n_s or 2 * case.structure.elements_meridional
    v, f = sector_mesh(profile, SECTOR_SPANS[sector], n_theta, n_s)
    return trimesh.Trimesh(vertices=v, faces=f, process=False)


def geometry_description(case) -> dict:
    """Joint lines (arc length s and points), FE joint nodes, gas cells, rivets and stations (SI)."""
    profile = profile_from_case(case)
    s_line = meridian_grid(profile, 200)
    stations = np.asarray(case.outputs.stations)
    s_stations = np.atleast_1d(profile.s_at_height(stations))
    joints = {}
    for name, theta in zip(JOINTS, JOINT_ANGLES):
        joints[name] = {
            "theta_rad": theta,
            "s_m": s_line.tolist(),
            "points_m": joint_line(profile, theta, s_line).tolist(),
            "stations": {f"{name}@{label}": {"height_m": float(h), "s_m": float(s),
                                             "point_m": joint_line(profile, theta, np.array([s]))[0].tolist()}
                         for label, h, s in zip(station_labels(stations), stations, s_stations)},
        }
    env = envelope_from_case(case)
    return {
        "case": case.name,
        "profile": {"height_m": profile.height, "cylinder_length_m": profile.cylinder_length,
                    "nose_length_m": profile.nose_length, "joint_length_m": profile.length,
                    "s_breaks_m": profile.s_breaks.tolist()},
        "joints": joints,
        "fe_joint_nodes_s_m": meridian_grid(profile, case.structure.elements_meridional).tolist(),
        "gas_cell_centers_s_m": cell_centers(profile, case.joint.cells).tolist(),
        "rivets_s_m": rivet_positions(profile, case.joint.rivets.pitch).tolist(),
        "payload_envelope": {"radius_m": env.radius, "cylinder_length_m": env.cylinder_length,
                             "cone_length_m": env.cone_length, "tip_radius_m": env.tip_radius},
        "booster": {"radius_m": env.booster_radius, "length_m": env.booster_length},
    }


def write_geometry(case, out: Path) -> list[Path]:
    """Write S1..S3 as .stl and .glb plus geometry.json into `out`; return the files written."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    files = []
    for sector in SECTOR_SPANS:
        mesh = sector_trimesh(case, sector)
        for ext in ("stl", "glb"):
            path = out / f"{sector}.{ext}"
            mesh.export(path)
            files.append(path)
    path = out / "geometry.json"
    path.write_text(json.dumps(geometry_description(case), indent=1))
    files.append(path)
    return files
