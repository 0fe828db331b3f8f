"""Bounds (tier 2 of the clearance check): elastic displacement and point speed bounds (SI).

Flexibility: with modal amplitudes Q and mode shapes φ at the vertices, u = Φ Q. A deformed
triangle point is the barycentric mean of its displaced corners, so no point of a set of triangles
moves farther than the largest displacement of their corners.
"""

from __future__ import annotations

import numpy as np


def mode_shape_max(modes: np.ndarray) -> np.ndarray:
    """max_v |φ_k(v)| (per mode) of mode shapes at the vertices (V, 3, nmodes) (m per unit amplitude)."""
    return np.sqrt((np.asarray(modes, dtype=float) ** 2).sum(axis=1)).max(axis=0)


def elastic_bound(phi_max: np.ndarray, amplitudes: np.ndarray) -> float:
    """Proven bound (m) of the elastic displacement of any sector point, u = Σ_k φ_k Q_k:
    |u| ≤ Σ_k |Q_k| max_v |φ_k(v)| (triangle inequality; surface points interpolate vertices)."""
    return float(np.abs(np.asarray(amplitudes, dtype=float)) @ np.asarray(phi_max, dtype=float))


def modal_displacement(modes: np.ndarray, amplitudes: np.ndarray) -> np.ndarray:
    """Vertex displacements u (V, 3) = Σ_k φ_k Q_k (body frame, m)."""
    modes = np.asarray(modes, dtype=float)
    # one matrix-vector product over (3 V, m): a stacked (V, 3, m) @ (m,) runs V small ones
    return (modes.reshape(-1, modes.shape[-1]) @ np.asarray(amplitudes, dtype=float)).reshape(modes.shape[:-1])


def modal_energy_envelope(q: np.ndarray, qdot: np.ndarray, omega: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Bounds valid for all later times of damped free vibration q̈ + 2ζΩq̇ + Ω²q = 0 (ζ ≥ 0): the
    energy E = ½q̇² + ½Ω²q² does not grow (dE/dt = -2ζΩq̇²), so |q| ≤ √(q² + (q̇/Ω)²) and
    |q̇| ≤ √(q̇² + Ω²q²). Returns (amplitude bound, rate bound) per mode (omega in rad/s)."""
    q, qdot, omega = (np.asarray(a, dtype=float) for a in (q, qdot, omega))
    amp = np.sqrt(q**2 + (qdot / omega) ** 2)
    return amp, omega * amp


def torque_free_omega_bound(inertia: np.ndarray, omega: np.ndarray) -> float:
    """Bound (rad/s) of |ω| for all later times of a torque-free rigid body: the angular momentum
    H = I ω is conserved in magnitude, and |ω| ≤ |H| / λ_min(I) (Euler's equations)."""
    inertia = np.asarray(inertia, dtype=float)
    return float(np.linalg.norm(inertia @ np.asarray(omega, dtype=float)) / np.linalg.eigvalsh(inertia).min())


def point_speed_bound(v_rel: float, omega: float, r_max: float, u_max: float = 0.0, udot_max: float = 0.0) -> float:
    """Bound (m/s) of the speed of any sector point relative to the vehicle: the point
    p + R(x + u) moves at  v + ω × R(x + u) + R u̇, so |·| ≤ |v_rel| + |ω| (r_max + u_max) + |u̇|_max."""
    return float(v_rel + omega * (r_max + u_max) + udot_max)


