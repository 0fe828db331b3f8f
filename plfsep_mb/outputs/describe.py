"""Derived quantities of a case that an analyst checks before running: masses, joint, charge."""

from __future__ import annotations

import numpy as np

from plfsep_mb.physics.geometry import (JOINTS, SECTORS, cell_centers, profile_from_case, rivet_positions,
                                sector_mass_properties)


def derived_quantities(case) -> dict:
    """Sector mass properties (kg, m, kg m²), joint length (m), charge mass (kg) and chemical energy
    (J) per joint, for a validated Case. Charge mass per joint = N q L (strands × core load × length)."""
    profile = profile_from_case(case)
    sectors = {}
    for name in SECTORS:
        mp = sector_mass_properties(case, name)
        sectors[name] = {
            "mass_kg": mp.mass,
            "cg_m": mp.cg.tolist(),
            "cg_height_m": float(mp.cg[2]),
            "cg_height_fraction": float(mp.cg[2] / profile.height),
            "inertia_kg_m2": mp.inertia.tolist(),
        }
    charge = case.joint.charge
    length = profile.length
    charge_mass = charge.strands * charge.core_load * length
    return {
        "fairing_height_m": profile.height,
        "cylinder_length_m": profile.cylinder_length,
        "nose_length_m": profile.nose_length,
        "surface_area_m2": profile.surface_area(),
        "joint_length_m": length,
        "joints": list(JOINTS),
        "sectors": sectors,
        "charge_core_diameter_m": charge.core_diameter,
        "charge_mass_per_joint_kg": charge_mass,
        "charge_energy_per_joint_J": charge_mass * charge.explosion_energy,
        "gas_cells_per_joint": case.joint.cells,
        "gas_cell_length_m": length / case.joint.cells,
        "rivets_per_joint": int(len(rivet_positions(profile, case.joint.rivets.pitch))),
        "station_arc_length_m": np.asarray(profile.s_at_height(np.asarray(case.outputs.stations))).tolist(),
        "first_cell_center_m": float(cell_centers(profile, case.joint.cells)[0]),
    }
