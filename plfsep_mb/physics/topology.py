"""Topology of the trisector fairing: joints, sectors, the sides of each joint (the one definition).

Joints J1, J2, J3 at 0°, 120°, 240°; sector S1 spans J1 → J2, S2 spans J2 → J3, S3 spans J3 → J1
(counter-clockwise about e_z). At joint j the minus side is the sector that ENDS there (with its
edge 1), the plus side the sector that STARTS there (edge 0); the rail opening is positive when the
plus side moves along e_θ(θ_j) relative to the minus side.
"""

from __future__ import annotations

import math

import numpy as np

JOINTS = ("J1", "J2", "J3")
SECTORS = ("S1", "S2", "S3")
JOINT_ANGLES = (0.0, 2.0 * math.pi / 3.0, 4.0 * math.pi / 3.0)
#: (start, end) angle of each sector (rad)
SECTOR_SPANS = {"S1": (0.0, 2.0 * math.pi / 3.0), "S2": (2.0 * math.pi / 3.0, 4.0 * math.pi / 3.0),
                "S3": (4.0 * math.pi / 3.0, 2.0 * math.pi)}
#: JOINT_SIDES[j] = (minus-side sector index, plus-side sector index)
JOINT_SIDES = ((2, 0), (0, 1), (1, 2))
SECTOR_JOINTS = {SECTORS[k]: (JOINTS[k], JOINTS[(k + 1) % 3]) for k in range(3)}
JOINT_SECTORS = {JOINTS[j]: (SECTORS[JOINT_SIDES[j][0]], SECTORS[JOINT_SIDES[j][1]]) for j in range(3)}


def joint_normal(theta: float) -> np.ndarray:
    """The world-fixed separation normal e_θ(θ) = (-sin θ, cos θ, 0) of the joint at angle θ."""
    return np.array([-math.sin(theta), math.cos(theta), 0.0])


def side_table() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(sector, edge, sign) of the six joint sides, side 2 j + 0 (minus) / 1 (plus) of joint j."""
    sector, edge, sign = [], [], []
    for minus, plus in JOINT_SIDES:
        sector += [minus, plus]
        edge += [1, 0]
        sign += [-1.0, 1.0]
    return np.array(sector, dtype=np.int64), np.array(edge, dtype=np.int64), np.array(sign)


def sector_joint_indices(k: int) -> tuple[int, int]:
    """The two joints bounding sector k (its start and its end joint)."""
    return k, (k + 1) % 3


def cell_centers(joint_length: float, cells: int) -> np.ndarray:
    """Arc lengths s (m) of the centres of `cells` equal gas cells along a joint of length (m)."""
    return (np.arange(cells) + 0.5) * (joint_length / cells)


def rivet_stations(joint_length: float, pitch: float) -> np.ndarray:
    """Arc lengths s (m) of the rivets along a joint of length ``joint_length`` (m).

    ``n = floor(L / pitch)`` rivets at exactly ``pitch`` spacing, centred on the joint so the end
    margins are equal (``joint.rivets.pitch`` of the case).
    """
    if joint_length <= 0.0 or pitch <= 0.0:
        raise ValueError(f"rivet_stations: need positive length and pitch, got {joint_length}, {pitch}")
    n = int(np.floor(joint_length / pitch + 1e-9))
    if n == 0:
        return np.empty(0)
    margin = 0.5 * (joint_length - (n - 1) * pitch)
    return margin + pitch * np.arange(n)
