"""What the attachment modes add: joint-node flexibility of the reduced model against the full FE.

The paper adds attachment modes "to enhance the interface force resolution at the separation
joints" (Eq 9 and its Conclusion). This module measures that on a built
:class:`~plfsep_mb.physics.structure.modes.ModalModel`, for a unit separation force at each joint node
in turn, balanced by rigid-body inertia (inertia relief). Kernel module: NumPy, SI units.

Flexibilities of the joint nodes in their separation directions (m/N, edge 0 then edge 1),
``u_i = sum_j G_ij f_j``:

* full FE: ``G = F^T U`` (the inertia-relief solutions of the build, ``mm.joint_flexibility``);
* normal modes alone: ``G_n = F^T Phi_n Lambda_n^-1 Phi_n^T F`` (``mm.joint_flexibility_normal``);
* reduced model (what the time loop integrates): ``G_r = A Omega^-2 A^T`` with
  ``A = d . Psi`` the final mass-normalised modes at the joint nodes along the separation
  directions ``d`` (Eqs 12-14).

Two configurations:

* **free** -- the joint open: the error of the deflection of all joint nodes,
  ``|G_x e_c - G e_c| / |G e_c|``.
* **riveted** -- the joint closed by its rivets, as it is until release: the edge-1 side of one
  sector meets the edge-0 side of the next (identical sectors), so the opening flexibility is
  ``G_pair = G_11 + G_00``; a unit pair of forces at node c opens the joint by
  ``delta = G_pair (e_c - K_r delta)``, ``K_r = k S^T S`` (rivet stiffness k at the rivet
  stations, S the joint-node -> rivet cubic spline of the time loop). The rivet forces are
  ``k S delta``. Errors of the opening and of the peak rivet force.

Simplifications of the riveted check: only the loaded joint is closed (the sector's other edge is
left free, and the coupling G_01 between its two edges does not enter), and the neighbour is the
same model. The reduced model's errors are zero by construction — residual-flexibility attachment
modes reproduce the static flexibility exactly for loads at the joint DOFs — so its column checks
the reduction (Eqs 11-14); the normal-modes-alone column is the measurement.

In the free configuration the deflection is dominated by the bending of the whole sector, which
the low modes carry; riveted, the rivets (stiffer than that bending) carry the load, and the
distribution among them follows the local flexibility at the joint, which only the attachment
modes (the truncated modes' static part) represent.
"""
from __future__ import annotations

import numpy as np

from .interp import spline_matrix
from .modes import ModalModel


def reduced_joint_flexibility(mm: ModalModel) -> np.ndarray:
    """G_r = A Omega^-2 A^T (m/N) of the final modes at the joint nodes (edge 0 then edge 1)."""
    A = np.concatenate([np.einsum("jc,jcm->jm", np.asarray(d), np.asarray(s))
                        for d, s in zip(mm.joint_dirs, mm.joint_shapes)])
    return (A / mm.omega ** 2) @ A.T


def _column_errors(G_x, G):
    """Relative 2-norm error of each column (one unit load per column)."""
    return np.linalg.norm(G_x - G, axis=0) / np.linalg.norm(G, axis=0)


def riveted_response(G_pair, s_nodes, rivet_s, rivet_stiffness):
    """Joint openings (n, n) m and rivet forces (n_r, n) N for a unit pair force at each joint
    node (columns): delta = (I + G_pair K_r)^-1 G_pair, K_r = k S^T S, rivet forces k S delta."""
    S = spline_matrix(s_nodes, rivet_s)
    K_r = rivet_stiffness * (S.T @ S)
    delta = np.linalg.solve(np.eye(len(G_pair)) + G_pair @ K_r, G_pair)
    return delta, rivet_stiffness * (S @ delta)


def attachment_check(mm: ModalModel, rivet_s, rivet_stiffness) -> dict | None:
    """Both configurations (see the module docstring) for the reduced model and for the normal
    modes alone; each error as its median and maximum over the loaded joint nodes (fractions).
    ``rivet_s`` (m) rivet arc lengths from the base, ``rivet_stiffness`` (N/m) per rivet.
    None for a model built without attachment modes. The riveted configuration needs the two
    edges' joint nodes at the same arc lengths (an external model may not have them): without,
    its entries are left out and ``riveted`` says why."""
    G = np.asarray(mm.joint_flexibility)
    if G.size == 0:
        return None
    n0 = len(mm.joint_s[0])
    paired = len(mm.joint_s[1]) == n0 and np.allclose(mm.joint_s[0], mm.joint_s[1])
    models = {"reduced": reduced_joint_flexibility(mm),
              "normal_only": np.asarray(mm.joint_flexibility_normal)}

    def pair(g):
        return g[n0:, n0:] + g[:n0, :n0]

    out = {"rivet_stiffness_N_per_m": float(rivet_stiffness), "rivets": int(len(rivet_s)),
           "loaded_nodes": int(len(G)),
           "riveted": "edge 1 of a sector against edge 0 of the next" if paired else
           "not evaluated: the two edges' joint nodes are not at the same arc lengths"}
    if paired:
        s = np.asarray(mm.joint_s[0])
        d_ref, r_ref = riveted_response(pair(G), s, rivet_s, rivet_stiffness)
        peak_ref = np.abs(r_ref).max(axis=0)
    for name, g in models.items():
        out[name] = {"free_deflection_error": _stats(_column_errors(g, G))}
        if paired:
            d, r = riveted_response(pair(g), s, rivet_s, rivet_stiffness)
            out[name]["riveted_opening_error"] = _stats(_column_errors(d, d_ref))
            ratio = np.abs(r).max(axis=0) / peak_ref
            out[name]["riveted_peak_rivet_force_error"] = _stats(np.abs(ratio - 1.0))
            out[name]["riveted_peak_rivet_force_ratio_median"] = float(np.median(ratio))
    return out


def _stats(e):
    return {"median": float(np.median(e)), "max": float(np.max(e))}
