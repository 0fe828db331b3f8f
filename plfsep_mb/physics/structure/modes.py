"""Free-free modal model of a sector: normal + inertia-relief attachment modes (paper Eqs 8-13).

Kernel module (NumPy/SciPy, SI units, no I/O). Pipeline of :func:`modal_model`:

1. Normal modes of Eq 8, ``K phi = omega^2 M phi``, by sparse shift-invert Lanczos (ARPACK)
   with a negative shift (K is singular, free-free), up to the cutoff; the number of
   eigenvalues below the cutoff is confirmed by a Sturm count (Sylvester's law of inertia:
   negative pivots of the LDL^T factors of ``K - omega_c^2 M``).
2. Exactly six rigid-body modes: the Sturm count below (rigid_ratio omega_1)^2 (1e-3 for
   assembled models) must be six, and the six lowest modes must span the geometric rigid-body
   space (translations, rotations about the c.g.), which is then used (refined against K);
   rigid mass, c.g. and inertia come from ``Phi_r^T M Phi_r``.
3. One attachment mode per joint node (paper Eq 9), load = unit force in the separation
   direction, with inertia relief ``f_e = (I - M Phi_r Phi_r^T) f`` (free-interface residual
   flexibility: MacNeal 1971, Craig & Chang 1977), solved for the M-orthogonal-to-rigid
   displacement (refined iteratively when K's rigid modes are not exactly zero-energy), then
   minus the retained normal modes' static part ``Phi_n Lambda_n^-1 Phi_n^T f``
   (residual-flexibility attachment mode).
4. Reduced matrices in ``[phi_n phi_a]`` (Eq 11), small eigenproblem -> Omega^2, Phi (Eq 12),
   modal damping zeta (Eq 13). Final mass-normalised shapes ``Psi = [phi_n phi_a] Phi``
   (Eq 14) are stored at the joint nodes and at every mesh vertex.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

# scipy (0.1-0.2 s of import) only in the functions that compute modes: a run whose modal model
# comes from the cache never imports it (plfsep_mb.physics.multibody.flexible keeps its expm on disk)

DOF = 6


class RigidModeError(ValueError):
    """The model does not have exactly six rigid-body modes (bad input, not a code fault)."""


# --------------------------------------------------------------------------- rigid body
def dof_rows(n_nodes, dofs=None):
    """Row of each DOF in the full ``6 i + k`` layout: ``arange(6 n)`` for ``dofs=None``, else
    ``6 node + component`` of the (N, 2) DOF table (see fe.FEModel)."""
    if dofs is None:
        return np.arange(DOF * n_nodes)
    dofs = np.asarray(dofs, int)
    return DOF * dofs[:, 0] + dofs[:, 1]


def rigid_body_modes(coords, origin=(0.0, 0.0, 0.0), dofs=None):
    """Geometric rigid-body modes (N, 6): unit translations x, y, z, then unit rotations
    about x, y, z through ``origin`` (u = t + w x (x - origin); rotation DOFs = w); N = 6 n,
    or the rows of the DOF table ``dofs`` (see fe.FEModel)."""
    coords = np.asarray(coords, float)
    n = len(coords)
    d = coords - np.asarray(origin, float)
    R = np.zeros((n, DOF, 6))
    for k in range(3):
        R[:, k, k] = 1.0
        e = np.zeros(3)
        e[k] = 1.0
        R[:, 0:3, 3 + k] = np.cross(e, d)
        R[:, 3 + k, 3 + k] = 1.0
    return R.reshape(n * DOF, 6)[dof_rows(n, dofs)]


def rigid_mass_properties(M, coords, dofs=None):
    """Mass (kg), c.g. (m) and inertia tensor about the c.g. (kg m^2), in the axes of
    ``coords``, from the rigid-body mass matrix ``Phi_r^T M Phi_r`` (Phi_r about the origin).

    Translation-rotation block = -m [c]x gives the c.g.; the rotation block is the inertia
    about the origin, shifted to the c.g. by the parallel-axis theorem.
    """
    Phi = rigid_body_modes(coords, dofs=dofs)
    Mrr = Phi.T @ (M @ Phi)
    m = Mrr[0, 0]
    S = Mrr[0:3, 3:6]
    c = np.array([S[1, 2], S[2, 0], S[0, 1]]) / m
    Io = Mrr[3:6, 3:6]
    Icg = Io - m * (np.dot(c, c) * np.eye(3) - np.outer(c, c))
    return float(m), c, 0.5 * (Icg + Icg.T)


# --------------------------------------------------------------------------- eigen
def sturm_count(K, M, sigma):
    """Number of eigenvalues of K phi = lam M phi below ``sigma`` (rad^2/s^2).

    Sylvester's law of inertia: with a symmetric permutation and no row pivoting, the LU
    factors of the symmetric matrix ``K - sigma M`` are ``L (D L^T)`` and the number of
    negative entries of diag(U) is the number of negative eigenvalues.
    """
    lu = factor_symmetric(K - sigma * M)
    return int(np.count_nonzero(lu.U.diagonal() < 0))


def factor_symmetric(A):
    """SuperLU factors of a symmetric sparse matrix with a symmetric fill-reducing ordering
    and diagonal pivots only (LDL^T-like; fast and inertia-preserving)."""
    import scipy.sparse as sp
    import scipy.sparse.linalg as spla

    return spla.splu(sp.csc_matrix(A), permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0,
                     options={"SymmetricMode": True, "Equil": False})


def zero_energy_count(K, M, lam, rigid_ratio):
    """(number of zero-energy modes, threshold Hz): the Sturm count below
    ``rigid_ratio * f_1``, f_1 the first computed eigenvalue ``lam`` (rad^2/s^2, ascending)
    above the largest relative gap among the lowest twelve. The count is exact for that
    threshold whatever the accuracy of the clustered near-zero eigenvalues."""
    sigma = rigid_ratio ** 2 * first_elastic(lam)
    return sturm_count(K, M, sigma), float(np.sqrt(sigma) / (2 * np.pi))


def first_elastic(lam):
    """omega_1^2 (rad^2/s^2): the first of the lowest twelve eigenvalues ``lam`` (ascending)
    above their largest relative frequency gap (the rigid / elastic boundary). Frequencies
    are floored at 1e-6 of the twelfth, so round-off inside the zero cluster (exact zeros
    next to 1e-5 Hz) makes no gap."""
    w = np.sqrt(np.abs(np.sort(np.asarray(lam, float))[:12]))
    gap = w[1:] / np.maximum(w[:-1], 1e-6 * max(w.max(), 1e-300))
    return float(w[int(np.argmax(gap)) + 1] ** 2) if len(w) > 1 else float(w[-1] ** 2)


def _eigsh(K, M, k, sigma):
    import scipy.sparse.linalg as spla

    k = min(k, K.shape[0] - 2)
    ncv = min(K.shape[0] - 1, max(2 * k + 1, k + 40))
    # our own symmetric-ordering factorization of K - sigma M (several times faster than
    # the default column-pivoted SuperLU that eigsh would build)
    lu = factor_symmetric(K - sigma * M)
    opinv = spla.LinearOperator(K.shape, matvec=lu.solve, dtype=float)
    # fixed start vector: the same inputs give the same modes (and signs) on every build
    v0 = np.random.default_rng(12345).standard_normal(K.shape[0])
    lam, vec = spla.eigsh(K, k=k, M=M, sigma=sigma, which="LM", ncv=ncv, tol=1e-10,
                          OPinv=opinv, v0=v0)
    o = np.argsort(lam)
    return lam[o], vec[:, o]


def normal_modes(K, M, cutoff_hz, n_rigid=6, max_modes=3000):
    """All eigenpairs of Eq 8 with frequency below ``cutoff_hz``, rigid ones included.

    Shift sigma = -omega_1^2/2 (a first small solve estimates omega_1): a shift too close to
    0 makes K - sigma M nearly singular on the rigid modes and spoils the Lanczos basis.
    Returns (lam (rad^2/s^2), vectors (6n, k) M-orthonormal, sturm count below cutoff).
    """
    lam0, _ = _eigsh(K, M, n_rigid + 6, sigma=-(2 * np.pi * 0.5) ** 2)
    # omega_1^2 above the zero cluster, whatever its size (a mechanism adds zero modes)
    w1sq = max(first_elastic(lam0), 1e-6)
    sigma = -0.5 * w1sq
    lam_c = (2 * np.pi * cutoff_hz) ** 2
    n_below = sturm_count(K, M, lam_c)
    if n_below > max_modes:
        raise ValueError(f"{n_below} modes below {cutoff_hz} Hz exceed max_modes={max_modes}")
    lam, vec = _eigsh(K, M, n_below + 4, sigma=sigma)
    keep = lam < lam_c
    if keep.sum() != n_below:
        raise RuntimeError(f"eigen solution found {keep.sum()} modes below {cutoff_hz} Hz, "
                           f"Sturm count says {n_below}")
    return lam[keep], vec[:, keep], n_below


# --------------------------------------------------------------------------- attachment
def clamp_dofs(Phi_r, n_nodes, dofs=None):
    """Six DOFs forming a statically determinate support (their rigid-mode rows independent):
    the six of the middle node in the full map; otherwise the six best-conditioned rows of
    ``Phi_r`` (QR with column pivoting), e.g. a 3-2-1 support of a translations-only model."""
    if dofs is None:
        c = int(n_nodes // 2)
        return np.arange(DOF * c, DOF * c + DOF)
    import scipy.linalg as sla

    _, _, piv = sla.qr(np.asarray(Phi_r).T, mode="economic", pivoting=True)
    return np.sort(piv[:6])


_REFINE_STEPS = 3


def attachment_modes(K, M, Phi_r, Phi_n, lam_n, F, clamp):
    """Inertia-relief residual-flexibility attachment modes (paper Eq 9), one per column of F.

    Phi_r: (6n, 6) M-orthonormal rigid modes; Phi_n, lam_n: retained elastic modes.
    f_e = F - M Phi_r Phi_r^T F is self-equilibrated; K u = f_e is solved with the six DOFs
    ``clamp`` held (any statically determinate support: the reactions vanish), then made
    M-orthogonal to the rigid modes; the normal-mode static part Phi_n Lambda^-1 Phi_n^T F is
    removed. Returns (psi_a (6n, na), u_ir (6n, na) the full inertia-relief deflections).
    """
    N = K.shape[0]
    Fe = F - M @ (Phi_r @ (Phi_r.T @ F))
    free = np.ones(N, bool)
    free[np.asarray(clamp, int)] = False
    lu = factor_symmetric(K[free][:, free])

    def relieved_solve(R):          # clamped solve of the self-equilibrated part of R
        R = R - M @ (Phi_r @ (Phi_r.T @ R))
        X = np.zeros_like(R)
        X[free] = lu.solve(np.asarray(R[free]))
        return X - Phi_r @ (Phi_r.T @ (M @ X))

    U = relieved_solve(Fe)
    # a K whose rigid modes are not exactly zero-energy leaves support reactions
    # ~ (f_r/f_1)^2 |f|: 1e-10 |f| for an assembled model (2e-10 in Omega), 1e-4 |f| for
    # matrices rounded to 10 digits in a DMIG file (7.6e-4 in Omega, 300x the normal modes'
    # error). Iterative refinement of K U = f_e on the elastic subspace removes them (each
    # step divides the residual by ~(f_1/f_r)^2, down to round-off ~3e-12 |f|).
    for _ in range(_REFINE_STEPS):
        R = Fe - K @ U
        if np.abs(R).max() <= 1e-11 * np.abs(Fe).max():
            break
        U = U + relieved_solve(R)
    psi = U - Phi_n @ ((Phi_n.T @ F) / lam_n[:, None])
    return psi, U


def joint_load_vectors(n_dof, joint_nodes, joint_dirs, dofs=None):
    """Unit nodal forces (N, sum n_j) in the separation directions at the joint nodes (N = 6 n,
    or the rows of the DOF table ``dofs``; joint nodes must have their three translations)."""
    nodes = np.concatenate(joint_nodes)
    dirs = np.concatenate(joint_dirs)
    F = np.zeros((n_dof, len(nodes)))
    cols = np.arange(len(nodes))
    if dofs is None:
        row = {}
    else:
        row = {(int(a), int(b)): i for i, (a, b) in enumerate(np.asarray(dofs, int))}
    for k in range(3):
        r = DOF * nodes + k if dofs is None else np.array([row[(int(j), k)] for j in nodes], int)
        F[r, cols] = dirs[:, k]
    return F


# --------------------------------------------------------------------------- model
@dataclass(frozen=True)
class ModalModel:
    """Immutable reduced model of one sector for the time loop (paper Eqs 11-15).

    Frame: the sector *body frame* -- origin at the sector's c.g. (from M), axes
    ``(e_r, e_t, e_z)`` with e_z the vehicle axis (base -> nose), e_r the outward radial unit
    vector through the middle of the sector's arc, e_t = e_z x e_r. ``body_rotation`` (3x3)
    has these axes as columns in vehicle coordinates of the reference sector (``ref_theta``
    span), ``cg_vehicle`` is that sector's c.g. in vehicle coordinates: x_vehicle =
    cg_vehicle + body_rotation @ x_body. The three sectors share the model; sector k is the
    reference one turned by its angle about e_z. Elastic modes are M-orthogonal to the rigid
    modes, i.e. this is a mean-axis (Tisserand) frame.

    Arrays (all SI, body frame):
      omega (m,) rad/s final frequencies Omega (Eq 12); zeta (m,) modal damping (Eq 13);
      modal masses are 1 (shapes mass-normalised).
      joint_shapes: tuple of 2 arrays (n_j, 3, m): translations of the final modes at the
        joint nodes of edge 0 (theta_start side) and edge 1 (theta_end side); u = shapes @ Q.
      joint_s: tuple of 2 (n_j,) arc lengths from the base (m); joint_nodes: vertex indices;
      joint_dirs: tuple of 2 (n_j, 3) separation-force directions (into the sector).
      vertices (n, 3) m; faces (nf, 4) quads (vertex indices); vertex_shapes (n, 3, m).
      rigid_shapes (n, 3, 6): vertex translations for unit rigid motions (translations along
        the body axes, rotations about body axes through the c.g.; not mass-normalised);
        joint_rigid_shapes: same at the joint nodes (tuple of 2 (n_j, 3, 6)).
      mass kg; cg_vehicle m; inertia (3, 3) kg m^2 about the c.g. in body axes.
      normal_frequencies_hz (elastic normal modes of Eq 8 below cutoff), rigid_frequencies_hz
      (6, numerical rigid eigenvalues, should be ~0), n_normal, n_attachment, cutoff_hz.
      joint_flexibility (n0+n1, n0+n1) m/N: full-FE inertia-relief flexibility of the joint
        nodes (edge 0 then edge 1) in their separation directions, G = F^T U (step 3);
        joint_flexibility_normal: the same from the retained normal modes alone,
        F^T Phi_n Lambda_n^-1 Phi_n^T F. Empty without attachment modes. They let
        :mod:`plfsep_mb.physics.structure.flexibility` show what the attachment modes add.
      reduced_stiffness, reduced_mass (m, m): Eq 11-12 matrices in T = [phi_n phi_a] (attachment
        columns scaled to unit modal mass); reduced_eigenvectors Phi (m, m): Psi = T Phi, so the
        basis T at the vertices is vertex_shapes @ Phi^T M_r (Phi^T M_r Phi = I).
    """
    omega: np.ndarray
    zeta: np.ndarray
    joint_shapes: tuple
    joint_s: tuple
    joint_nodes: tuple
    joint_dirs: tuple
    joint_rigid_shapes: tuple
    vertices: np.ndarray
    faces: np.ndarray
    vertex_shapes: np.ndarray
    rigid_shapes: np.ndarray
    mass: float
    cg_vehicle: np.ndarray
    inertia: np.ndarray
    body_rotation: np.ndarray
    normal_frequencies_hz: np.ndarray
    rigid_frequencies_hz: np.ndarray
    n_normal: int
    n_attachment: int
    cutoff_hz: float
    ref_theta: tuple = (0.0, 2 * np.pi / 3)
    joint_flexibility: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    joint_flexibility_normal: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    info: dict = field(default_factory=dict)
    reduced_stiffness: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    reduced_mass: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    reduced_eigenvectors: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))

    def __post_init__(self):
        # immutable model: freeze every array so per-run code cannot alter shared data
        for v in self.__dict__.values():
            for a in (v if isinstance(v, tuple) else (v,)):
                if isinstance(a, np.ndarray):
                    a.flags.writeable = False

    @property
    def final_frequencies_hz(self):
        """Final frequencies Omega/(2 pi) after Eq 13 (Hz)."""
        return self.omega / (2 * np.pi)

    @property
    def n_modes(self):
        """Number of final modes (normal + attachment)."""
        return len(self.omega)

    def joint_displacements(self, Q):
        """Elastic joint-node displacements (m, body axes) for modal coordinates Q (m,):
        u = Psi Q (Eq 14), as (edge-0 (n0, 3), edge-1 (n1, 3))."""
        return tuple(a @ Q for a in self.joint_shapes)

    def modal_forces(self, f0, f1):
        """Generalised forces Psi^T F (N, the right-hand side of Eq 13/15) of joint-node
        forces f0 (n0, 3), f1 (n1, 3) in body axes."""
        return (np.einsum("jcm,jc->m", self.joint_shapes[0], f0)
                + np.einsum("jcm,jc->m", self.joint_shapes[1], f1))

    def strain_energy(self, Q):
        """Elastic strain energy (J) 1/2 sum Omega_k^2 Q_k^2 (mass-normalised modes)."""
        return 0.5 * float(np.sum((self.omega * Q) ** 2))


def body_rotation_for_span(theta_start, theta_end):
    """Columns (e_r, e_t, e_z) of the sector spanning [theta_start, theta_end] (rad)."""
    tm = 0.5 * (theta_start + theta_end)
    er = np.array([np.cos(tm), np.sin(tm), 0.0])
    ez = np.array([0.0, 0.0, 1.0])
    return np.column_stack([er, np.cross(ez, er), ez])


def reduce_model(K, M, Phi_n, lam_n, psi_a):
    """Eqs 11-13: reduced matrices in T = [phi_n phi_a] and their eigen solution.

    Attachment modes are first scaled to unit modal mass (conditioning only). Returns
    (Omega^2, Psi = T Phi (6n, m) mass-normalised, (K_r, M_r, Phi) the Eq 11-12 matrices
    in T with the mass-scaled attachment columns and the sign-fixed eigenvectors).
    """
    mm = np.sqrt(np.einsum("ij,ij->j", psi_a, M @ psi_a))
    T = np.hstack([Phi_n, psi_a / mm])
    Kr = T.T @ (K @ T)
    Mr = T.T @ (M @ T)
    Kr = 0.5 * (Kr + Kr.T)
    Mr = 0.5 * (Mr + Mr.T)
    import scipy.linalg as sla

    w2, Phi = sla.eigh(Kr, Mr)
    Psi, sign = _sign_convention(T @ Phi, with_signs=True)
    return w2, Psi, (Kr, Mr, Phi * sign)


def _sign_convention(Psi, with_signs=False):
    """Make the largest-magnitude entry of each mode positive (reproducible mode signs)."""
    sign = np.sign(Psi[np.argmax(np.abs(Psi), axis=0), np.arange(Psi.shape[1])])
    return (Psi * sign, sign) if with_signs else Psi * sign


def reduced_modes(fe, cutoff_hz, with_attachment=True, rigid_ratio=1e-3):
    """Steps 1-4 of the module on an ``fe.FEModel`` (vehicle axes, full DOF vectors).

    Returns a dict: ``w2`` (Omega^2, rad^2/s^2), ``Psi`` (6n, m) final mass-normalised modes
    (Eqs 12, 14), ``Phi_r`` (6n, 6) M-orthonormal rigid modes about the c.g., ``Phi_n``,
    ``lam_n`` (retained elastic normal modes), ``lam_r`` (6 numerical rigid eigenvalues),
    ``mass``, ``cg``, ``inertia`` (vehicle axes), ``n_attachment``, ``joint_flexibility`` and
    ``joint_flexibility_normal`` (see :class:`ModalModel`), timings.
    Raises RigidModeError unless exactly six modes lie below ``rigid_ratio`` times the first
    elastic frequency (1e-3 for models assembled here; an imported model's matrices carry
    the round-off of their file, e.g. 10 digits in DMIG, which lifts the rigid modes).
    """
    t0 = time.perf_counter()
    K, M, X, dofs = fe.K, fe.M, np.asarray(fe.coords, float), fe.dofs
    N = K.shape[0]
    lam, vec, n_below = normal_modes(K, M, cutoff_hz)
    t_eig = time.perf_counter() - t0
    mass, cg, inertia = rigid_mass_properties(M, X, dofs)
    lam_r, lam_e = lam[:6], lam[6:]
    n_zero, f_zero = zero_energy_count(K, M, lam, rigid_ratio)
    if n_zero != 6 or len(lam_e) == 0:
        f = np.sort(np.sqrt(np.abs(lam))) / (2 * np.pi)
        raise RigidModeError(
            f"expected exactly 6 rigid-body (zero-energy) modes; found {n_zero} below "
            f"{f_zero:.3g} Hz ({rigid_ratio:g} f_1, Sturm count; largest zero-energy "
            f"{f[n_zero - 1]:.3g} Hz, first elastic {f[min(n_zero, len(f) - 1)]:.3g} Hz)"
            + (": a mechanism (an unconstrained DOF or part)" if n_zero > 6 else ""))
    def m_orthonormal(P):
        Mrr = P.T @ (M @ P)
        return P @ np.linalg.inv(np.linalg.cholesky(0.5 * (Mrr + Mrr.T))).T

    Phi_g = m_orthonormal(rigid_body_modes(X, cg, dofs))
    # the solver's 6 lowest vectors must span the geometric rigid space
    resid = vec[:, :6] - Phi_g @ (Phi_g.T @ (M @ vec[:, :6]))
    rig_err = float(np.sqrt(np.einsum("ij,ij->j", resid, M @ resid)).max())
    if rig_err > 1e-3:
        raise RigidModeError(f"expected the lowest six modes to be the rigid-body modes of the "
                             f"node coordinates; given an M-norm residual {rig_err:.3g} (> 1e-3: "
                             f"a mechanism, i.e. more than six zero-energy modes, or coordinates "
                             f"that do not match K)")
    # two inverse-iteration steps put the geometric modes into the null space of the K at
    # hand: coordinates written with 10 digits (NASTRAN large field) leave a component
    # along the stiff modes that would leak into the attachment modes (~3e-7 in Omega);
    # each step divides it by (lam_k - sigma)/(-sigma) >= 3
    lu = factor_symmetric(K + 0.5 * lam_e[0] * M)
    Phi_r = Phi_g
    for _ in range(2):
        Phi_r = lu.solve(np.asarray(M @ Phi_r))
    Phi_r = m_orthonormal(Phi_r)
    Phi_n = vec[:, 6:]
    Phi_n = Phi_n - Phi_r @ (Phi_r.T @ (M @ Phi_n))
    t1 = time.perf_counter()
    if with_attachment:
        F = joint_load_vectors(N, fe.joint_nodes, fe.joint_dirs, dofs)
        psi_a, U = attachment_modes(K, M, Phi_r, Phi_n, lam_e, F,
                                    clamp=clamp_dofs(Phi_r, len(X), dofs))
        w2, Psi, reduced = reduce_model(K, M, Phi_n, lam_e, psi_a)
        na = psi_a.shape[1]
        # joint flexibility of the full FE and of the normal modes alone (structure.flexibility)
        G_full = F.T @ U
        FPhi = F.T @ Phi_n
        G_normal = (FPhi / lam_e) @ FPhi.T
    else:
        w2, Psi, na = lam_e.copy(), _sign_convention(Phi_n), 0
        reduced = (np.diag(w2), np.eye(len(w2)), np.eye(len(w2)))
        G_full = G_normal = np.zeros((0, 0))
    t_att = time.perf_counter() - t1
    if np.any(w2 <= 0):
        raise RuntimeError(f"non-positive reduced eigenvalue {w2.min()}")
    return {"w2": w2, "Psi": Psi, "Phi_r": Phi_r, "Phi_n": Phi_n, "lam_n": lam_e,
            "lam_r": lam_r, "mass": mass, "cg": cg, "inertia": inertia, "n_attachment": na,
            "reduced": reduced,
            "joint_flexibility": 0.5 * (G_full + G_full.T),
            "joint_flexibility_normal": 0.5 * (G_normal + G_normal.T),
            "info": {"eig_s": t_eig, "attachment_s": t_att, "sturm_below_cutoff": n_below,
                     "rigid_subspace_residual": rig_err,
                     "rigid_to_first_elastic": float(np.sqrt(np.abs(lam_r).max() / lam_e[0]))}}


def modal_model(fe, cutoff_hz, damping_ratio, theta_span=(0.0, 2 * np.pi / 3),
                with_attachment=True, rigid_ratio=1e-3):
    """Build the :class:`ModalModel` of an assembled sector (an ``fe.FEModel``).

    ``theta_span`` (rad) defines the body axes (sector mid-arc). ``damping_ratio``: scalar
    zeta for every final mode (Eq 13). Raises if there are not exactly six rigid modes
    (``rigid_ratio``: see :func:`reduced_modes`).
    """
    X = np.asarray(fe.coords, float)
    red = reduced_modes(fe, cutoff_hz, with_attachment, rigid_ratio)
    w2, Psi, cg, lam_r, lam_e = red["w2"], red["Psi"], red["cg"], red["lam_r"], red["lam_n"]
    R = body_rotation_for_span(*theta_span)
    n = len(X)
    # translations of every node (zero elastic motion at nodes without DOFs: they move rigidly)
    full = np.zeros((n * DOF, Psi.shape[1]))
    full[dof_rows(n, fe.dofs)] = Psi
    Psi3 = full.reshape(n, DOF, -1)[:, 0:3, :]
    vshape = np.einsum("ji,njm->nim", R, Psi3)             # vehicle -> body components
    rig = np.zeros((n, 3, 6))
    Xb = (X - cg) @ R
    for k in range(3):
        rig[:, k, k] = 1.0
        e = np.zeros(3)
        e[k] = 1.0
        rig[:, :, 3 + k] = np.cross(e, Xb)
    inertia = R.T @ red["inertia"] @ R
    jn = tuple(np.asarray(j, int) for j in fe.joint_nodes)
    info = dict(fe.info)
    info.update(red["info"])
    info.update({"assembly_s": fe.assembly_s, "joint_nodes_per_edge": [len(j) for j in jn]})
    return ModalModel(
        omega=np.sqrt(w2), zeta=np.full(len(w2), float(damping_ratio)),
        joint_shapes=tuple(vshape[j] for j in jn),
        joint_s=tuple(np.asarray(s, float) for s in fe.joint_s),
        joint_nodes=jn, joint_dirs=tuple(np.asarray(d) @ R for d in fe.joint_dirs),
        joint_rigid_shapes=tuple(rig[j] for j in jn),
        vertices=Xb, faces=np.asarray(fe.quads, int), vertex_shapes=vshape,
        rigid_shapes=rig, mass=red["mass"], cg_vehicle=cg, inertia=inertia, body_rotation=R,
        normal_frequencies_hz=np.sqrt(lam_e) / (2 * np.pi),
        rigid_frequencies_hz=np.sqrt(np.abs(lam_r)) / (2 * np.pi),
        n_normal=len(lam_e), n_attachment=red["n_attachment"], cutoff_hz=float(cutoff_hz),
        ref_theta=tuple(float(t) for t in theta_span),
        joint_flexibility=red["joint_flexibility"],
        joint_flexibility_normal=red["joint_flexibility_normal"], info=info,
        reduced_stiffness=red["reduced"][0], reduced_mass=red["reduced"][1],
        reduced_eigenvectors=red["reduced"][2])
