"""Import of a NASTRAN sector model (OUTPUT4 or DMIG matrices + bulk data) as an FEModel, and
export of the reduced model as OUTPUT4 (paper Eq 8: M and K "from NASTRAN").

Kernel module: files in, SI arrays out; no case objects (build.py turns the case keys into a
:class:`NastranSpec` with SI unit factors). Reading uses pyyeti (optional extra ``[nastran]``):
``pyyeti.nastran.op4`` (OUTPUT4: ASCII or binary, either endianness, dense or sparse/BIGMAT) and
``pyyeti.nastran.bulk`` (DMIG, GRID, CORD2R/CORD2C, CQUAD4/CTRIA3, PARAM).

Pipeline of :func:`load_nastran`:

1. K and M by name (OUTPUT4 ``KAA``/``MAA`` or ``KGG``/``MGG``; DMIG ``KAAX``/``MAAX`` as
   ``PARAM,EXTOUT,DMIGPCH`` punches them), square, same size, symmetric (1e-8 relative).
2. Row labels (GRID, component 1-6): the DMIG's own column labels; for OUTPUT4 an explicit DOF
   list file (one row per matrix row: GRID ID, component), or, without one, the g-set order
   (every GRID by ascending ID, six components each). Every GRID must be in the bulk data.
3. Units: K, M in the declared (length, force, time) units -> SI; M times WTMASS.
4. Frames: GRID coordinates to basic through the CP systems (CORD2R/CORD2C), displacement
   components from the CD systems to basic, then basic -> vehicle axes of sector S1 (axis,
   station datum, clocking, sector).
5. DOFs with neither stiffness nor mass are dropped; massless DOFs (no mass row: drilling
   rotations, RBE-dependent DOFs of a lumped-mass model) are condensed statically (Guyan,
   exact for massless DOFs) onto the DOFs with mass and the joint translations.
6. M positive definite on the kept DOFs; every joint node has its three translations.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import scipy.sparse as sp

from .external import joint_lines
from .fe import DOF, FEModel


class NastranError(ValueError):
    """A NASTRAN file that cannot be used: the message names the file and the matrix or card."""


@dataclass(frozen=True)
class NastranSpec:
    """Plain description of a NASTRAN sector model (paths, SI unit factors, frame).

    matrices: OUTPUT4 file (``.op4``) or DMIG punch/bulk file; stiffness/mass: matrix names
    ('' = the first present of KAA/KGG/KAAX/KGGX and MAA/MGG/MAAX/MGGX). bulk: GRID, CORD2R,
    CORD2C, PARAM,WTMASS and (without ``mesh``) CQUAD4/CTRIA3 cards; mesh: optional bulk file
    with the surface's GRID/CQUAD4/CTRIA3 cards (reduced models). dofs: optional DOF list
    file for OUTPUT4. length_m, force_n, time_s: SI value of the model's units. wtmass: None =
    PARAM,WTMASS of the bulk data (default 1). joint_grids: two GRID ID lists (edge at
    theta_start, edge at theta_end) or None for the geometric rule (DOF-carrying nodes within
    ``joint_tolerance_m`` of the edge meridian plane). axis: model axis along the vehicle axis
    (base -> nose), one of x, y, z, -x, -y, -z; station_datum_m: model axial coordinate of the
    fairing base (m); clocking_rad: vehicle angle of the model's theta = 0; span: the
    sector's (theta_start, theta_end) in vehicle axes (rad).
    """
    matrices: Path
    bulk: Path
    stiffness: str = ""
    mass: str = ""
    mesh: Path | None = None
    dofs: Path | None = None
    length_m: float = 1.0
    force_n: float = 1.0
    time_s: float = 1.0
    wtmass: float | None = 1.0
    joint_grids: tuple | None = None
    joint_tolerance_m: float = 1e-3
    axis: str = "z"
    station_datum_m: float = 0.0
    clocking_rad: float = 0.0
    span: tuple = (0.0, 2 * math.pi / 3)


def _pyyeti():
    try:
        from pyyeti.nastran import bulk, op4
    except ImportError:  # pragma: no cover - depends on the install
        raise NastranError("reading NASTRAN files needs pyyeti: pip install 'plfsep_mb[nastran]'") \
            from None
    return bulk, op4


# --------------------------------------------------------------------------- matrices
_K_NAMES = ("kaa", "kgg", "kaax", "kggx")
_M_NAMES = ("maa", "mgg", "maax", "mggx")


def _pick(names, wanted, defaults, path, what):
    if wanted:
        if wanted.lower() not in names:
            raise NastranError(f"{path}: no {what} matrix {wanted.upper()}; the file has "
                               f"{', '.join(n.upper() for n in names) or 'none'}")
        return wanted.lower()
    for n in defaults:
        if n in names:
            return n
    raise NastranError(f"{path}: expected a {what} matrix named "
                       f"{'/'.join(d.upper() for d in defaults)}; the file has "
                       f"{', '.join(n.upper() for n in names) or 'none'}")


def read_matrices(spec: NastranSpec):
    """(K, M, labels or None, (K name, M name)) from the OUTPUT4 or DMIG file, as read
    (model units). DMIG labels: (N, 2) int (GRID, component 1..6)."""
    bulk, op4 = _pyyeti()
    path = Path(spec.matrices)
    if not path.is_file():
        raise NastranError(f"{path}: no such matrix file")
    if path.suffix.lower() == ".op4":
        try:
            mats = op4.read(str(path), sparse=(True, sp.coo_matrix.tocsr))
        except Exception as exc:  # pyyeti raises several types on a damaged file
            raise NastranError(f"{path}: unreadable OUTPUT4 file (truncated or damaged record?): "
                               f"{type(exc).__name__}: {exc}") from None
        kn = _pick(list(mats), spec.stiffness, _K_NAMES, path, "stiffness")
        mn = _pick(list(mats), spec.mass, _M_NAMES, path, "mass")
        return sp.csr_matrix(mats[kn], dtype=float), sp.csr_matrix(mats[mn], dtype=float), \
            None, (kn.upper(), mn.upper())
    try:
        mats = bulk.rddmig(str(path), square=True)
    except Exception as exc:
        raise NastranError(f"{path}: unreadable DMIG file: {type(exc).__name__}: {exc}") from None
    kn = _pick(list(mats), spec.stiffness, _K_NAMES, path, "stiffness DMIG")
    mn = _pick(list(mats), spec.mass, _M_NAMES, path, "mass DMIG")
    Kd, Md = mats[kn], mats[mn]
    labels = np.array(list(Kd.index), int).reshape(-1, 2)
    # one DOF set for both: the union of the two matrices' labels, in K's order then M's
    lab_m = np.array(list(Md.index), int).reshape(-1, 2)
    if not (len(labels) == len(lab_m) and np.array_equal(labels, lab_m)):
        allk = Kd.index.union(Md.index, sort=False)
        Kd = Kd.reindex(index=allk, columns=allk, fill_value=0.0)
        Md = Md.reindex(index=allk, columns=allk, fill_value=0.0)
        labels = np.array(list(allk), int).reshape(-1, 2)
    return sp.csr_matrix(Kd.to_numpy(float)), sp.csr_matrix(Md.to_numpy(float)), labels, \
        (f"DMIG {kn.upper()}", f"DMIG {mn.upper()}")


def check_square_symmetric(A, path, name, n=None, rtol=1e-8):
    """Raise NastranError unless A is square (of size n) and symmetric to ``rtol`` of max|A|."""
    if A.shape[0] != A.shape[1] or (n is not None and A.shape[0] != n):
        raise NastranError(f"{path}: matrix {name}: expected a square matrix"
                           f"{f' of size {n}' if n is not None else ''}; given {A.shape[0]} x "
                           f"{A.shape[1]}")
    scale = abs(A).max()
    asym = abs(A - A.T).max() if A.nnz else 0.0
    if asym > rtol * scale:
        raise NastranError(f"{path}: matrix {name}: expected symmetric (|A - A^T| <= {rtol:g} "
                           f"max|A|); given |A - A^T| = {asym / scale:.3g} max|A|")


def read_dof_list(path):
    """(N, 2) int (GRID, component 1..6) from a DOF list file: one matrix row per line,
    ``GRID C`` (whitespace or comma separated, ``$``/``#`` comments)."""
    rows = []
    for i, line in enumerate(Path(path).read_text().splitlines(), 1):
        line = line.split("$")[0].split("#")[0].replace(",", " ").strip()
        if not line:
            continue
        parts = line.split()
        try:
            g, c = int(parts[0]), int(parts[1])
        except (ValueError, IndexError):
            raise NastranError(f"{path}: line {i}: expected 'GRID component'; given {line!r}") \
                from None
        if not 1 <= c <= 6:
            raise NastranError(f"{path}: line {i}: expected a component 1..6 (scalar points are "
                               f"not supported); given {c}")
        rows.append((g, c))
    return np.array(rows, int).reshape(-1, 2)


# --------------------------------------------------------------------------- bulk data
def read_grids(files):
    """GRID cards of ``files`` in basic coordinates: (ids (n,), xyz (n, 3), T (n, 3, 3) with
    u_basic = T u_cd for the grid's CD system at its location). CORD2R/CORD2C supported."""
    bulk, _ = _pyyeti()
    files = [str(f) for f in files]
    try:
        uset, _ = bulk.bulk2uset(*files)
    except Exception as exc:
        raise NastranError(f"{files[0]}: GRID/CORD cards unreadable: {type(exc).__name__}: {exc}") \
            from None
    if uset is None or len(uset) == 0:
        raise NastranError(f"{files[0]}: expected GRID cards; given none")
    a = uset.to_numpy(float)[:, 1:].reshape(-1, 6, 3)
    ids = np.asarray(uset.index.get_level_values(0), int)[::6]
    xyz = a[:, 0, :]
    T = np.empty((len(ids), 3, 3))
    for i in range(len(ids)):
        ctype, origin, Tc = int(a[i, 1, 1]), a[i, 2], a[i, 3:6]   # basic = Tc @ local
        if ctype == 1 or int(a[i, 1, 0]) == 0:
            T[i] = Tc
        elif ctype == 2:
            # cylindrical CD: (r, theta, z) unit vectors at the grid's location
            p = Tc.T @ (xyz[i] - origin)
            th = math.atan2(p[1], p[0])
            c, s = math.cos(th), math.sin(th)
            T[i] = Tc @ np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        else:
            raise NastranError(f"{files[0]}: GRID {ids[i]}: CD system {int(a[i, 1, 0])} is "
                               f"spherical; expected CORD2R or CORD2C")
    return ids, xyz, T


def read_faces(path, id_index):
    """Surface faces (nf, 4) node indices from CQUAD4 and CTRIA3 cards (a triangle repeats its
    last node); ``id_index`` maps GRID ID -> node index."""
    bulk, _ = _pyyeti()
    faces = []
    for card, nn in (("CQUAD4", 4), ("CTRIA3", 3)):
        rows = bulk.rdcards(str(path), card, blank=0)
        if rows is None:
            continue
        for r in np.atleast_2d(rows):
            g = [int(v) for v in r[2:2 + nn]]
            missing = [x for x in g if x not in id_index]
            if missing:
                raise NastranError(f"{path}: {card} {int(r[0])}: GRID {missing[0]} is not in the "
                                   f"bulk data (no GRID card)")
            faces.append([id_index[x] for x in (g + [g[-1]])[:4]])
    return np.array(faces, int).reshape(-1, 4)


def read_wtmass(path):
    """PARAM,WTMASS of the bulk file (1.0 if absent)."""
    bulk, _ = _pyyeti()
    params = bulk.rdcards(str(path), "PARAM", return_var="list") or []
    for p in params:
        if str(p[0]).strip().upper() == "WTMASS":
            return float(p[1])
    return 1.0


# --------------------------------------------------------------------------- frames, units
def axis_rotation(axis):
    """Proper rotation R (3x3): vehicle = R @ model for the model axis ``axis`` along the
    vehicle's e_z (cyclic permutations keep the frame right-handed; '-a' turns by 180 deg)."""
    perms = {"x": (1, 2, 0), "y": (2, 0, 1), "z": (0, 1, 2)}
    sign = -1.0 if axis.startswith("-") else 1.0
    R = np.zeros((3, 3))
    for row, col in enumerate(perms[axis.lstrip("+-")]):
        R[row, col] = 1.0
    if sign < 0:
        R = np.diag([1.0, -1.0, -1.0]) @ R      # 180 deg about vehicle x
    return R


def rotation_z(angle):
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def unit_scales(comp, length_m, force_n):
    """Per-DOF (force unit, displacement unit) in SI: translations (N, m), rotations
    (N m, rad), so K_SI = D_f K D_d^-1 and M_SI = t^2 D_f M D_d^-1 (comp 0..5)."""
    rot = np.asarray(comp) >= 3
    f = np.where(rot, force_n * length_m, force_n)
    d = np.where(rot, 1.0, length_m)
    return f, d


def condense_massless(K, M, keep):
    """Static condensation onto ``keep`` (bool) of the DOFs outside it, which must carry no
    mass: K_kk - K_kc K_cc^-1 K_ck (Guyan 1965; exact for massless DOFs), M_kk."""
    import scipy.sparse.linalg as spla
    c = ~keep
    Kkk, Kkc, Kcc = K[keep][:, keep], K[keep][:, c], K[c][:, c]
    lu = spla.splu(sp.csc_matrix(Kcc))
    X = lu.solve(Kkc.T.toarray())
    Kr = Kkk.toarray() - Kkc @ X
    Kr = 0.5 * (Kr + Kr.T)
    if not np.all(np.isfinite(Kr)):
        raise ValueError("singular")
    return sp.csr_matrix(Kr), sp.csr_matrix(M[keep][:, keep])


# --------------------------------------------------------------------------- load
def load_nastran(spec: NastranSpec) -> FEModel:
    """Read a NASTRAN sector model (see the module docstring) as an FEModel in SI, vehicle
    axes of sector S1. ``info`` reports the source, the condensed/dropped DOF counts and
    WTMASS. Raises NastranError (file + matrix/card named) on bad input."""
    from .modes import factor_symmetric

    K, M, labels, (kname, mname) = read_matrices(spec)
    mfile = spec.matrices
    check_square_symmetric(K, mfile, kname)
    check_square_symmetric(M, mfile, mname, n=K.shape[0])
    if labels is None:
        labels = read_dof_list(spec.dofs) if spec.dofs is not None else None
    files = [spec.bulk] + ([spec.mesh] if spec.mesh is not None else [])
    ids, xyz, T = read_grids(files)
    id_index = {int(g): i for i, g in enumerate(ids)}
    if labels is None:
        if K.shape[0] != DOF * len(ids):
            raise NastranError(f"{mfile}: matrix {kname}: {K.shape[0]} rows, but the g-set order "
                               f"of the {len(ids)} GRIDs of {spec.bulk} has {DOF * len(ids)}; "
                               f"give structure.model.dofs (DOF list file: GRID and component "
                               f"of each row)")
        labels = np.column_stack([np.repeat(ids, DOF), np.tile(np.arange(1, 7), len(ids))])
    elif len(labels) != K.shape[0]:
        raise NastranError(f"{spec.dofs}: {len(labels)} DOFs listed; matrix {kname} of {mfile} "
                           f"has {K.shape[0]} rows")
    if np.any(labels[:, 1] < 1) or np.any(labels[:, 1] > 6):
        raise NastranError(f"{mfile}: matrix {kname}: scalar points (component 0) are not "
                           f"supported; expected GRID components 1..6")
    missing = [int(g) for g in np.unique(labels[:, 0]) if int(g) not in id_index]
    if missing:
        raise NastranError(f"{spec.bulk}: no GRID card for GRID {missing[0]} (a DOF of matrix "
                           f"{kname} of {mfile}; {len(missing)} GRIDs missing)")
    # ---- units (pint-converted factors from the case) and WTMASS
    wtmass = read_wtmass(spec.bulk) if spec.wtmass is None else float(spec.wtmass)
    gnode = np.array([id_index[int(g)] for g in labels[:, 0]])
    comp = labels[:, 1] - 1
    f, d = unit_scales(comp, spec.length_m, spec.force_n)
    K = sp.diags(f) @ K @ sp.diags(1.0 / d)
    M = (wtmass * spec.time_s ** 2) * (sp.diags(f) @ M @ sp.diags(1.0 / d))
    # ---- frames: basic -> vehicle (axis, datum) -> sector S1 (clocking, span)
    R = rotation_z(spec.clocking_rad - spec.span[0]) @ axis_rotation(spec.axis)
    X = (xyz * spec.length_m) @ R.T
    X[:, 2] -= spec.station_datum_m
    # component transform: vehicle components of each (node, block) from the file's CD ones
    N = len(labels)
    rows, cols, vals = [], [], []
    out_labels = {}
    have = {}
    for i, (n, c) in enumerate(zip(gnode, comp)):
        have.setdefault((int(n), int(c) // 3), []).append((i, int(c) % 3))
    for (n, b), members in have.items():
        A = R @ T[n]                                  # u_vehicle = A u_cd (per 3-block)
        if len(members) < 3 and not np.allclose(A, np.eye(3), atol=1e-12):
            raise NastranError(f"{mfile}: GRID {ids[n]}: only components "
                               f"{sorted(3 * b + a + 1 for _, a in members)} are in matrix "
                               f"{kname}; a rotated CD system or frame needs all three of a "
                               f"{'translation' if b == 0 else 'rotation'}")
        ks = range(3) if len(members) == 3 else [a for _, a in members]
        for k in ks:
            key = (n, 3 * b + k)
            out_labels[key] = len(out_labels)
            for i, a in members:
                if A[k, a] != 0.0:
                    rows.append(out_labels[key])
                    cols.append(i)
                    vals.append(A[k, a])
    keys = np.array(list(out_labels), int)            # in row order of the transform
    order = np.lexsort((keys[:, 1], keys[:, 0]))       # sort by (node, component)
    Tm = sp.csr_matrix((vals, (rows, cols)), shape=(N, N))[order]
    K, M = Tm @ K @ Tm.T, Tm @ M @ Tm.T
    dofs = keys[order]
    # ---- nodes of the FEModel: those with DOFs plus surface vertices
    faces_src = spec.mesh if spec.mesh is not None else spec.bulk
    faces = read_faces(faces_src, id_index)
    used = np.unique(np.r_[dofs[:, 0], faces.ravel()]).astype(int)
    new = -np.ones(len(ids), int)
    new[used] = np.arange(len(used))
    coords, node_ids = X[used], ids[used]
    dofs[:, 0] = new[dofs[:, 0]]
    faces = new[faces] if len(faces) else faces
    # ---- joint nodes (GRID lists, or nodes with translations on the edge meridian planes)
    trans = {int(n) for n, c in dofs if c == 0}
    nid = {int(g): i for i, g in enumerate(node_ids)}
    joint = []
    for e, th in enumerate((0.0, spec.span[1] - spec.span[0])):
        if spec.joint_grids is not None:
            gl = [int(g) for g in spec.joint_grids[e]]
            bad = [g for g in gl if g not in nid or nid[g] not in trans]
            if bad:
                raise NastranError(f"{spec.bulk}: joint edge {e} GRID {bad[0]}: expected a GRID "
                                   f"with its three translations in matrix {kname} of {mfile}")
            jn = np.array([nid[g] for g in gl], int)
        else:
            cand = np.array(sorted(trans), int)
            nrm = np.array([-math.sin(th), math.cos(th), 0.0])
            dist = np.abs(coords[cand] @ nrm)
            on = (dist < spec.joint_tolerance_m) & (coords[cand] @ np.array(
                [math.cos(th), math.sin(th), 0.0]) > 0)
            jn = cand[on]
            if len(jn) < 2:
                raise NastranError(f"{spec.bulk}: joint edge {e}: expected nodes with "
                                   f"translations within {spec.joint_tolerance_m:g} m of the "
                                   f"edge meridian at {math.degrees(th + spec.span[0]):.1f} deg; "
                                   f"found {len(jn)} (check axis, clocking, sector)")
        joint.append(jn[np.argsort(coords[jn, 2], kind="stable")])
    # translations of joint nodes have three components only if all three were in the matrix
    for e, jn in enumerate(joint):
        tset = {(int(n), int(c)) for n, c in dofs if c < 3}
        for n in jn:
            if any((int(n), k) not in tset for k in range(3)):
                raise NastranError(f"{mfile}: joint GRID {node_ids[n]}: expected its three "
                                   f"translations in matrix {kname}")
    # ---- half-trisector models are out of scope
    th = np.degrees(np.arctan2(coords[:, 1], coords[:, 0]))
    span_deg = math.degrees(spec.span[1] - spec.span[0])
    if np.ptp(th) < 0.75 * span_deg:
        raise NastranError(f"{spec.bulk}: the model spans {np.ptp(th):.1f} deg about the "
                           f"vehicle axis; expected a full {span_deg:.0f}-deg sector (half-"
                           f"trisector models with a symmetry plane are out of scope for now)")
    # ---- drop DOFs with neither stiffness nor mass, condense massless ones
    kdiag = np.abs(K).max(axis=1).toarray().ravel()
    mrow = np.abs(M).max(axis=1).toarray().ravel()
    jt = np.zeros(len(dofs), bool)
    jset = {int(n) for jn in joint for n in jn}
    jt[[i for i, (n, c) in enumerate(dofs) if int(n) in jset and c < 3]] = True
    null = (kdiag == 0) & (mrow == 0) & ~jt
    massless = (mrow == 0) & ~null & ~jt
    keep = ~null & ~massless
    if massless.any():
        try:
            K, M = condense_massless(K[~null][:, ~null], M[~null][:, ~null], keep[~null])
        except (RuntimeError, ValueError):
            raise NastranError(f"{mfile}: matrix {kname}: the {int(massless.sum())} massless "
                               f"DOFs cannot be condensed (their stiffness block is singular: "
                               f"a mechanism among massless DOFs)") from None
    else:
        K, M = K[keep][:, keep], M[keep][:, keep]
    dofs = dofs[keep]
    # ---- M positive definite on the kept DOFs (LDL^T pivots all > 0)
    try:
        piv = factor_symmetric(M).U.diagonal()
        n_bad = int(np.count_nonzero(piv <= 0))
    except RuntimeError:
        n_bad = -1
    if n_bad:
        raise NastranError(f"{mfile}: matrix {mname}: expected positive definite on the "
                           f"{len(dofs)} kept DOFs; given "
                           f"{'singular' if n_bad < 0 else f'{n_bad} non-positive pivots'}")
    full = len(dofs) == DOF * len(coords) and np.array_equal(
        dofs, np.column_stack([np.repeat(np.arange(len(coords)), DOF),
                               np.tile(np.arange(DOF), len(coords))]))
    jn, js, jd = joint_lines(coords, joint)
    return FEModel(K=sp.csr_matrix(K), M=sp.csr_matrix(M), coords=coords, quads=faces,
                   joint_nodes=jn, joint_s=js, joint_dirs=jd, dofs=None if full else dofs,
                   info={"n_nodes": len(coords), "n_dof": int(K.shape[0]),
                         "n_quads": len(faces), "source": str(mfile),
                         "matrices": [kname, mname], "wtmass": wtmass,
                         "dropped_null_dofs": int(null.sum()),
                         "condensed_massless_dofs": int(massless.sum()),
                         "grid_ids": node_ids.tolist()})


# --------------------------------------------------------------------------- export
def reduced_model_arrays(mm) -> dict:
    """The reduced model of a ModalModel as named arrays (SI, body frame; OUTPUT4 names):
    KRED, MRED (Eq 11-12 matrices in T = [phi_n phi_a]), PHIRED (Eq 12 eigenvectors),
    OMEGA2, FREQHZ, ZETA (m x 1, Eq 13), TVERT (3 n x m: the basis T's translations at the
    vertices, rows x, y, z of each vertex), PSIVERT (3 n x m final modes), PSIJNT (3 nj x m
    final modes at the joint nodes, edge 0 then edge 1), JNTMAP (nj x 4: edge, vertex index,
    GRID ID (or vertex index), arc length m), VERTS (n x 3 m), NORMHZ (normal-mode Hz)."""
    m = mm.n_modes
    Phi, Mr = np.asarray(mm.reduced_eigenvectors), np.asarray(mm.reduced_mass)
    vs = np.asarray(mm.vertex_shapes).reshape(-1, m)
    gid = mm.info.get("grid_ids")
    jmap = []
    for e in (0, 1):
        for j, s in zip(mm.joint_nodes[e], mm.joint_s[e]):
            jmap.append([e, j, gid[j] if gid else j, s])
    return {"KRED": np.asarray(mm.reduced_stiffness), "MRED": Mr, "PHIRED": Phi,
            "OMEGA2": (np.asarray(mm.omega) ** 2)[:, None],
            "FREQHZ": np.asarray(mm.final_frequencies_hz)[:, None],
            "ZETA": np.asarray(mm.zeta)[:, None],
            "TVERT": vs @ (Phi.T @ Mr) if Phi.size else np.zeros((len(vs), 0)),
            "PSIVERT": vs,
            "PSIJNT": np.concatenate([np.asarray(a).reshape(-1, m) for a in mm.joint_shapes]),
            "JNTMAP": np.array(jmap, float).reshape(-1, 4),
            "VERTS": np.asarray(mm.vertices, float),
            "NORMHZ": np.asarray(mm.normal_frequencies_hz)[:, None]}


def write_reduced(mm, out_dir):
    """Write the reduced model (:func:`reduced_model_arrays`) as ``reduced.op4`` (binary
    OUTPUT4, pyyeti / NASTRAN INPUTT4-readable) and ``reduced.npz``; returns both paths."""
    _, op4 = _pyyeti()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    arrays = reduced_model_arrays(mm)
    paths = []
    for name in ("reduced.op4", "reduced.npz"):
        tmp = out / (name + ".tmp")            # atomic: temporary name, then rename
        if name.endswith(".op4"):
            op4.write(str(tmp), arrays, binary=True)
        else:
            with open(tmp, "wb") as fh:
                np.savez(fh, **arrays)
        tmp.replace(out / name)
        paths.append(out / name)
    return paths
