"""Import of an external sector FE model (e.g. from NASTRAN) as M, K + geometry (Eq 8).

Kernel module: reads arrays only, SI units, no case objects.

Format A: one NumPy ``.npz`` file with

=================  ==========================================================================
key                content
=================  ==========================================================================
``K``, ``M``       either dense (N, N) arrays, or sparse in COO form as ``K_row``, ``K_col``,
                   ``K_val`` (and ``M_row``...) plus ``n_dof`` -- N/m-consistent and kg SI.
``coords``         (n_nodes, 3) node coordinates (m), vehicle axes of sector S1
                   (theta in [0, 120 deg], point = (r cos theta, r sin theta, z), z from base).
``dof_map``        (n_nodes, 6) int: global DOF index of (u_x, u_y, u_z, r_x, r_y, r_z) of each
                   node (all six required; default: 6 i + k).
``joint_nodes_0``  node indices (into coords) of the joint at theta = 0, ordered base -> tip;
``joint_nodes_1``  same for the joint at theta = 120 deg.
``joint_s_0/1``    optional arc lengths (m); default: cumulative distance along the nodes.
``joint_dirs_0/1`` optional (n_j, 3) separation directions; default: +e_theta at edge 0,
                   -e_theta at edge 1 (in-surface, normal to the joint, into the sector).
``quads``          optional (nf, 4) faces for plots / clearance (default none).
=================  ==========================================================================

Format B: a directory with ``K.mtx`` and ``M.mtx`` (Matrix Market) plus ``model.npz`` holding
the other keys. The model's DOF ordering is converted to this package's ``6 i + k`` map.
Every node must carry all six DOFs (shell/beam models do: NASTRAN CQUAD4 with K6ROT, CBAR);
3-DOF solid models are not supported (rejected with a message), because the rigid-body
check uses the rotational DOFs.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import scipy.io
import scipy.sparse as sp

from .fe import DOF, FEModel


def _matrix(d, name):
    if name in d:
        return sp.csr_matrix(np.asarray(d[name], float))
    n = int(d["n_dof"])
    return sp.coo_matrix((d[f"{name}_val"], (d[f"{name}_row"], d[f"{name}_col"])),
                         shape=(n, n)).tocsr()


def joint_lines(coords, joint_nodes, joint_s=(None, None), joint_dirs=(None, None)):
    """Joint arrays of the two edges from node indices (ordered base -> tip): arc lengths (m,
    default: cumulative distance along the nodes) and unit separation directions (default:
    +e_theta at edge 0, -e_theta at edge 1: in-surface, normal to the joint, into the sector).
    Returns (joint_nodes, joint_s, joint_dirs), each a tuple of two arrays."""
    out_n, out_s, out_d = [], [], []
    for e in (0, 1):
        jn = np.asarray(joint_nodes[e], int)
        pts = coords[jn]
        if joint_s[e] is not None:
            s = np.asarray(joint_s[e], float)
        else:
            s = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))]
        if joint_dirs[e] is not None:
            dirs = np.asarray(joint_dirs[e], float)
        else:
            th = np.arctan2(pts[:, 1], pts[:, 0])
            sign = 1.0 if e == 0 else -1.0
            dirs = sign * np.column_stack([-np.sin(th), np.cos(th), np.zeros_like(th)])
        out_n.append(jn)
        out_s.append(s)
        out_d.append(dirs / np.linalg.norm(dirs, axis=1)[:, None])
    return tuple(out_n), tuple(out_s), tuple(out_d)


def load_external(path) -> FEModel:
    """Read an external model (``.npz`` file or directory with ``K.mtx``, ``M.mtx``,
    ``model.npz``) and return an :class:`~plfsep_mb.physics.structure.fe.FEModel` in the 6-DOF map."""
    path = Path(path)
    if path.is_dir():
        d = dict(np.load(path / "model.npz"))
        K = sp.csr_matrix(scipy.io.mmread(path / "K.mtx"))
        M = sp.csr_matrix(scipy.io.mmread(path / "M.mtx"))
    else:
        d = dict(np.load(path))
        K, M = _matrix(d, "K"), _matrix(d, "M")
    coords = np.asarray(d["coords"], float)
    n = len(coords)
    dof_map = np.asarray(d.get("dof_map", np.arange(n * DOF).reshape(n, DOF)), int)
    if np.any(dof_map < 0) or len(np.unique(dof_map)) != n * DOF or K.shape[0] != n * DOF:
        raise ValueError(f"{path}: dof_map must give all six DOFs (u_x..r_z) of every node, "
                         f"each DOF of K and M exactly once (K is {K.shape[0]} square, "
                         f"{n} nodes)")
    # permutation P: row 6 i + k of the result <- external DOF dof_map[i, k]
    P = sp.coo_matrix((np.ones(n * DOF), (np.arange(n * DOF), dof_map.ravel())),
                      shape=(n * DOF, n * DOF)).tocsr()
    Kf, Mf = P @ K @ P.T, P @ M @ P.T
    joint_nodes, joint_s, joint_dirs = joint_lines(
        coords, [np.asarray(d[f"joint_nodes_{e}"], int) for e in (0, 1)],
        [d.get(f"joint_s_{e}") for e in (0, 1)], [d.get(f"joint_dirs_{e}") for e in (0, 1)])
    quads = np.asarray(d.get("quads", np.zeros((0, 4), int)), int)
    return FEModel(K=sp.csr_matrix(Kf), M=sp.csr_matrix(Mf), coords=coords, quads=quads,
                   joint_nodes=joint_nodes, joint_s=joint_s, joint_dirs=joint_dirs,
                   info={"n_nodes": n, "n_dof": int(Kf.shape[0]), "source": str(path)})


def save_external(path, fe: FEModel):
    """Write an FEModel in format A (sparse COO ``.npz``); the inverse of :func:`load_external`."""
    K, M = fe.K.tocoo(), fe.M.tocoo()
    out = {"n_dof": K.shape[0], "K_row": K.row, "K_col": K.col, "K_val": K.data,
           "M_row": M.row, "M_col": M.col, "M_val": M.data, "coords": fe.coords,
           "dof_map": np.arange(len(fe.coords) * DOF).reshape(-1, DOF), "quads": fe.quads}
    for e in (0, 1):
        out[f"joint_nodes_{e}"] = fe.joint_nodes[e]
        out[f"joint_s_{e}"] = fe.joint_s[e]
        out[f"joint_dirs_{e}"] = fe.joint_dirs[e]
    np.savez(path, **out)
