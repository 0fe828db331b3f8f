"""Built-in finite-element model of a fairing sector (paper Eq 8: M u'' + K u = F).

Kernel module: plain NumPy/SciPy in SI units (m, kg, N, s), no I/O, no case objects.

Elements come from pyfe3d 0.11 (Cython):

* skin: ``Quad4`` (4-node FSDT shell, Hughes et al. 1977 mixed integration, Allman /
  Hughes-Brezzi drilling stiffness, ``drilling_model=0``), with an isogrid *smeared*
  section: membrane stiffness ``A = E t_m/(1-nu^2) [..]`` from the membrane thickness,
  bending stiffness ``D = E t_b^3/(12(1-nu^2)) [..]`` from the bending thickness, transverse
  shear ``A44 = A55 = 5/6 G t_m`` (web material only), mass per area = the case's areal mass;
* rails and ring frames: ``BeamC`` (Timoshenko beam, consistent mass), axis on the skin
  mid-surface (no offset), line mass from the case;
* non-structural mass (e.g. the nose cap, see :func:`sector_mesh`): lumped translational
  masses on nodes;
* the nose cap's stiffness (optional, see :data:`RIGID_CAP_FACTOR`): a massless penalty
  "cap ring" of ``BeamC`` along the top node row that makes the row move rigidly.

Each node has 6 DOF ``(u_x, u_y, u_z, r_x, r_y, r_z)``; DOF ``6*i + k`` is component ``k`` of
node ``i`` (the *DOF map*). Coordinates are vehicle axes: a point is
``(r cos(theta), r sin(theta), z)``, ``z`` up from the fairing base.

Assembly loops over elements in Python because pyfe3d's element objects are filled one
by one; it runs once per model build (about 0.1-0.5 s for 10-20k DOF), never per time step.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    import scipy.sparse as sp

# pyfe3d and scipy.sparse (0.1-0.2 s of import with the scipy they pull in) only where a model is
# built: a run whose modal model comes from the cache never imports them

DOF = 6

#: section stiffness (EA, EI, GJ) of the rigid cap ring over the rail's (see :func:`cap_ring`).
#: Penalty convergence (tests/test_structure_cap.py): x10 moves the lowest elastic frequencies
#: and the joint-node static flexibility by < 2e-4 relative (24x90: 3.6e-5 and 1.1e-4); x100
#: (1e5) breaks the eigen solution (the penalty's round-off lifts the rigid modes), so no more.
RIGID_CAP_FACTOR = 1.0e3


# --------------------------------------------------------------------------- sections
def smeared_shell_prop(E, nu, t_membrane, t_bending, areal_mass):
    """pyfe3d ``ShellProp`` of a smeared isogrid skin.

    A = E t_m/(1-nu^2) [1 nu 0; nu 1 0; 0 0 (1-nu)/2]     (membrane, N/m)
    D = E t_b^3/(12(1-nu^2)) [same pattern]                 (bending, N m; Timoshenko &
        Woinowsky-Krieger, plate rigidity with the equivalent bending thickness)
    A44 = A55 = 5/6 G t_m                                   (transverse shear, N/m)
    intrho = areal_mass (kg/m^2); intrhoz2 = areal_mass t_b^2/12 (rotary inertia, kg).
    """
    from pyfe3d.shellprop_utils import isotropic_plate

    prop = isotropic_plate(thickness=t_membrane, E=E, nu=nu, rho=areal_mass / t_membrane)
    d = E * t_bending**3 / (12.0 * (1.0 - nu**2))
    prop.D11 = d
    prop.D22 = d
    prop.D12 = nu * d
    prop.D66 = 0.5 * (1.0 - nu) * d
    prop.D16 = prop.D26 = 0.0
    prop.intrho = areal_mass
    prop.intrhoz = 0.0
    prop.intrhoz2 = areal_mass * t_bending**2 / 12.0
    return prop


def beam_prop(E, nu, area, inertia, line_mass, torsion=None):
    """pyfe3d ``BeamProp`` for a rail or frame with equal second moments about both axes.

    EA, EI (both axes) from ``area`` (m^2) and ``inertia`` (m^4); GJ with J = ``torsion``
    (default: ``inertia``, an open-section estimate); line mass ``line_mass`` (kg/m) with
    rotary inertia line_mass*I/A about each axis (consistent with the section).
    """
    from pyfe3d.beamprop import BeamProp

    p = BeamProp()
    p.A = area
    p.E = E
    p.G = E / (2.0 * (1.0 + nu))
    p.Iyy = inertia
    p.Izz = inertia
    p.J = inertia if torsion is None else torsion
    p.intrho = line_mass
    p.intrhoy2 = line_mass * inertia / area
    p.intrhoz2 = line_mass * inertia / area
    return p


# --------------------------------------------------------------------------- assembly
def assemble(coords, quads, quad_prop_index, shell_props, beams=None, beam_prop_index=None,
             beam_props=(), beam_vxy=None, nsm_nodes=None, nsm_mass=None):
    """Assemble the global sparse stiffness K (N/m ...) and consistent mass M (kg ...).

    coords: (n, 3) node coordinates (m). quads: (nq, 4) node indices, counter-clockwise about
    the outward normal. quad_prop_index: (nq,) index into ``shell_props``. beams: (nb, 2)
    node indices; beam_vxy: (nb, 3) a vector in each beam's local xy plane; beam_prop_index:
    (nb,) index into ``beam_props``. nsm_nodes/nsm_mass: lumped translational masses (kg).
    Returns (K, M) as CSR matrices of size 6n (Eq 8).
    """
    import pyfe3d
    import scipy.sparse as sp
    from pyfe3d import BeamC, BeamCData, BeamCProbe, Quad4, Quad4Data, Quad4Probe

    coords = np.ascontiguousarray(coords, dtype=float)
    n = coords.shape[0]
    x = coords.ravel().copy()
    quads = np.asarray(quads, dtype=int).reshape(-1, 4)
    beams = np.zeros((0, 2), int) if beams is None else np.asarray(beams, int).reshape(-1, 2)
    qd, bd = Quad4Data(), BeamCData()
    nq, nb = len(quads), len(beams)
    nK = nq * qd.KC0_SPARSE_SIZE + nb * bd.KC0_SPARSE_SIZE
    nM = nq * qd.M_SPARSE_SIZE + nb * bd.M_SPARSE_SIZE
    Kr = np.zeros(nK, dtype=pyfe3d.INT)
    Kc = np.zeros(nK, dtype=pyfe3d.INT)
    Kv = np.zeros(nK, dtype=pyfe3d.DOUBLE)
    Mr = np.zeros(nM, dtype=pyfe3d.INT)
    Mc = np.zeros(nM, dtype=pyfe3d.INT)
    Mv = np.zeros(nM, dtype=pyfe3d.DOUBLE)
    qp = Quad4Probe()
    ik = im = 0
    for e in range(nq):
        q = Quad4(qp)
        n1, n2, n3, n4 = (int(v) for v in quads[e])
        q.n1, q.n2, q.n3, q.n4 = n1, n2, n3, n4
        q.c1, q.c2, q.c3, q.c4 = DOF * n1, DOF * n2, DOF * n3, DOF * n4
        q.init_k_KC0, q.init_k_M = ik, im
        q.update_rotation_matrix(x)
        q.update_probe_xe(x)
        q.update_area()
        prop = shell_props[int(quad_prop_index[e])]
        q.update_KC0(Kr, Kc, Kv, prop)
        q.update_M(Mr, Mc, Mv, prop)
        ik += qd.KC0_SPARSE_SIZE
        im += qd.M_SPARSE_SIZE
    bp = BeamCProbe()
    for e in range(nb):
        b = BeamC(bp)
        n1, n2 = int(beams[e, 0]), int(beams[e, 1])
        b.n1, b.n2 = n1, n2
        b.c1, b.c2 = DOF * n1, DOF * n2
        b.init_k_KC0, b.init_k_M = ik, im
        v = beam_vxy[e]
        b.update_rotation_matrix(float(v[0]), float(v[1]), float(v[2]), x)
        b.update_probe_xe(x)
        prop = beam_props[int(beam_prop_index[e])]
        b.update_KC0(Kr, Kc, Kv, prop)
        b.update_M(Mr, Mc, Mv, prop)
        ik += bd.KC0_SPARSE_SIZE
        im += bd.M_SPARSE_SIZE
    N = DOF * n
    K = sp.coo_matrix((Kv, (Kr, Kc)), shape=(N, N)).tocsr()
    M = sp.coo_matrix((Mv, (Mr, Mc)), shape=(N, N)).tocsr()
    if nsm_nodes is not None and len(nsm_nodes):
        d = np.zeros(N)
        for k in range(3):
            np.add.at(d, DOF * np.asarray(nsm_nodes, int) + k, nsm_mass)
        M = M + sp.diags(d, format="csr")
    # pyfe3d writes symmetric element matrices; symmetrise to remove round-off asymmetry
    K = ((K + K.T) * 0.5).tocsr()
    M = ((M + M.T) * 0.5).tocsr()
    return K, M


# --------------------------------------------------------------------------- sector mesh
@dataclass(frozen=True)
class SectorFEParams:
    """Plain parameters of the built-in sector model (all SI).

    Meridian nodes: arc length ``s`` (m) and ``r``, ``z`` (m) at each node row, base first;
    the skin ends at the last row (the nose-cap tangency, see :func:`sector_mesh`).
    ``theta_start``/``theta_end`` (rad): the sector's joint edges; ``n_circ`` skin elements
    across. ``frame_rows``: node-row indices carrying a ring frame. ``nsm_top`` (kg): mass
    lumped on the top row (the cap), spread by tributary arc length.
    ``base_frame_line_mass`` (kg/m): line mass of a frame on row 0 (the base ring; default:
    ``frame_line_mass``); its section stiffness is the frames' one.
    ``cap_factor``: section stiffness of the massless cap ring on the top row over the rail's
    (:func:`cap_ring`; :data:`RIGID_CAP_FACTOR` for a rigid cap); 0: no cap ring, the top
    row is a free edge with its regular frame.
    """
    s: tuple
    r: tuple
    z: tuple
    theta_start: float
    theta_end: float
    n_circ: int
    E: float
    nu: float
    t_membrane: float
    t_bending: float
    areal_mass: float
    rail_area: float
    rail_inertia: float
    rail_line_mass: float
    frame_area: float
    frame_inertia: float
    frame_line_mass: float
    frame_rows: tuple
    nsm_top: float = 0.0
    base_frame_line_mass: float | None = None
    cap_factor: float = 0.0


@dataclass(frozen=True)
class FEModel:
    """Assembled FE model of one sector (vehicle axes, SI).

    K, M: CSR (6 n_nodes square). coords: (n_nodes, 3). DOF map: DOF ``6 i + k``.
    quads: (nq, 4) skin connectivity. joint_nodes: two int arrays (edge 0 at theta_start,
    edge 1 at theta_end), ordered by arc length; joint_s: their arc lengths (m);
    joint_dirs: two (n_j, 3) unit vectors, the separation-force direction at each joint node
    (in-surface, normal to the joint line, pointing into the sector).
    dofs: ``None`` for the full map (DOF ``6 i + k``), or (N, 2) int rows ``(node, component
    0..5)`` of each row of K and M, for imported models that keep only some DOFs (condensed
    rotations, a-set models); nodes without DOFs (surface-only vertices) move rigidly.
    """
    K: sp.csr_matrix
    M: sp.csr_matrix
    coords: np.ndarray
    quads: np.ndarray
    joint_nodes: tuple
    joint_s: tuple
    joint_dirs: tuple
    assembly_s: float = 0.0
    info: dict = field(default_factory=dict)
    dofs: np.ndarray | None = None


def sector_mesh(s, r, z, theta_start, theta_end, n_circ):
    """Structured quad mesh of a surface-of-revolution sector.

    Nodes on rows (meridian stations s, r, z) x columns (theta linearly from theta_start to
    theta_end, n_circ elements). Node (i_row, j_col) has index i_row*(n_circ+1) + j_col.
    Quads are ordered (i,j), (i,j+1), (i+1,j+1), (i+1,j): first along +theta, then up the
    meridian, so the element normal e_theta x t_meridian points outward. Returns (coords
    (n, 3) m, quads (nq, 4), theta of the columns (rad)).

    Apex treatment: r -> 0 at the nose tip would degenerate the quads; the caller ends the
    mesh at the spherical cap's tangency (r about 0.4 m) and lumps the cap (skin + rail
    lengths) on the top row as non-structural mass. The cap is a small, stiff dome
    (~0.6 % of the sector mass) whose own flexibility is far above the cutoff: with
    ``cap_factor`` > 0 it closes the top row rigidly (:func:`cap_ring`); otherwise the top
    row is a free edge with its frame.
    """
    r = np.asarray(r, float)
    z = np.asarray(z, float)
    th = np.linspace(theta_start, theta_end, n_circ + 1)
    R, TH = np.meshgrid(r, th, indexing="ij")
    Z = np.broadcast_to(z[:, None], R.shape)
    coords = np.column_stack([(R * np.cos(TH)).ravel(), (R * np.sin(TH)).ravel(), Z.ravel()])
    nr, nc = len(r), n_circ + 1
    ii, jj = np.meshgrid(np.arange(nr - 1), np.arange(n_circ), indexing="ij")
    a = (ii * nc + jj).ravel()
    quads = np.column_stack([a, a + 1, a + 1 + nc, a + nc])
    return coords, quads, th


def cap_ring(p: SectorFEParams, top_nodes, theta, tangent):
    """Massless penalty beams that make the top node row (the nose cap's rim) move rigidly.

    ``theta`` (rad): the columns' angles; ``tangent``: (dr, dz) of the meridian at the row.
    Returns (beams (nc, 2), vxy (nc, 3), BeamProp): one ``BeamC`` between each pair of
    neighbouring top-row nodes, with EA, EI (both axes) and GJ ``p.cap_factor`` times the
    rail's and no mass. A chain of rigid beams joined in all six DOFs is one rigid body, so
    the ring alone makes the row rigid (no spokes needed); mass properties are unchanged.

    Why a rigid cap (first principles, titan4 values). The lune above the tangency closes the
    sector's top edge: its two rails (A_r = 12 cm^2, 0.51 m each) run from the top-row corners
    to the apex, where they meet, and its doubly curved skin (R_c = 0.45 m) carries rim loads
    in membrane action. Corners pulled apart in the separation direction are then held by the
    rails' axial stiffness, E A_r / L ~ 72 GPa * 12 cm^2 / 0.51 m = 1.7e8 N/m, and the skin's
    membrane stiffness E t_m ~ 2.5e8 N/m. Without the lune they are held only by in-plane
    bending of the 120-deg top frame (r_t = 0.41 m, I_f = 60 cm^4),
    E I_f / r_t^3 ~ 6e5 N/m, and by bending of the cone's edge: 2-3 orders of magnitude
    less. The lune's own deformation is therefore negligible against the free edge's, and
    it is modelled as rigid; its elastic modes lie far above the cutoff.
    """
    beams = np.column_stack([top_nodes[:-1], top_nodes[1:]])
    tm = 0.5 * (theta[:-1] + theta[1:])
    # local xy plane: the beam (along e_theta) and the meridian tangent at the tangency
    vxy = np.column_stack([tangent[0] * np.cos(tm), tangent[0] * np.sin(tm),
                           np.full(len(tm), tangent[1])])
    f = p.cap_factor
    prop = beam_prop(p.E, p.nu, f * p.rail_area, f * p.rail_inertia, 0.0)
    return beams, vxy, prop


def build_sector_fe(p: SectorFEParams) -> FEModel:
    """Assemble the built-in sector model from :class:`SectorFEParams` (Eq 8 K and M).

    Skin mass is made exact for the curved surface: each element row gets the areal mass
    scaled by (exact area of the conical band of revolution)/(flat chordal quad area), so
    the rigid-body mass from M equals the smooth sector's mass (not the faceted one).
    Frame line mass is scaled by arc/chord likewise.
    """
    import time
    t0 = time.perf_counter()
    s = np.asarray(p.s, float)
    r = np.asarray(p.r, float)
    z = np.asarray(p.z, float)
    nc = p.n_circ
    coords, quads, th = sector_mesh(s, r, z, p.theta_start, p.theta_end, nc)
    nrow = len(s)
    ncol = nc + 1
    dth = (p.theta_end - p.theta_start) / nc
    # exact band area (frustum between two rows) / chordal trapezoid area
    ds = np.hypot(np.diff(r), np.diff(z))
    a_exact = dth * 0.5 * (r[:-1] + r[1:]) * ds
    c0 = 2 * r[:-1] * np.sin(dth / 2)
    c1 = 2 * r[1:] * np.sin(dth / 2)
    h_trap = np.sqrt(np.maximum(ds**2 - (0.5 * (c1 - c0)) ** 2, 0.0))
    a_chord = 0.5 * (c0 + c1) * h_trap
    scale = a_exact / a_chord
    shell_props = [smeared_shell_prop(p.E, p.nu, p.t_membrane, p.t_bending, p.areal_mass * f)
                   for f in scale]
    quad_prop_index = np.repeat(np.arange(nrow - 1), nc)

    # rails along both edges (columns 0 and nc), oriented with local y along e_theta
    beams, bvxy, bpi = [], [], []
    bprops = [beam_prop(p.E, p.nu, p.rail_area, p.rail_inertia, p.rail_line_mass)]
    for j, t in ((0, th[0]), (nc, th[-1])):
        et = np.array([-np.sin(t), np.cos(t), 0.0])
        for i in range(nrow - 1):
            beams.append((i * ncol + j, (i + 1) * ncol + j))
            bvxy.append(et)
            bpi.append(0)
    # frames along rows, local y along the meridian tangent (a vector not along the beam)
    arc_over_chord = (dth) / (2 * np.sin(dth / 2))
    bprops.append(beam_prop(p.E, p.nu, p.frame_area, p.frame_inertia,
                            p.frame_line_mass * arc_over_chord))
    base_mu = p.frame_line_mass if p.base_frame_line_mass is None else p.base_frame_line_mass
    bprops.append(beam_prop(p.E, p.nu, p.frame_area, p.frame_inertia, base_mu * arc_over_chord))
    for i in p.frame_rows:
        i = int(i)
        pid = 2 if i == 0 else 1
        k = min(i, nrow - 2)
        tvec = np.array([0.0, 0.0, 0.0])
        for j in range(nc):
            tm = 0.5 * (th[j] + th[j + 1])
            dr, dz = r[k + 1] - r[k], z[k + 1] - z[k]
            tvec = np.array([dr * np.cos(tm), dr * np.sin(tm), dz])
            beams.append((i * ncol + j, i * ncol + j + 1))
            bvxy.append(tvec)
            bpi.append(pid)
    beams = np.array(beams, int)
    bvxy = np.array(bvxy, float)
    bpi = np.array(bpi, int)
    if p.cap_factor > 0:
        top = (nrow - 1) * ncol + np.arange(ncol)
        cb, cv, cprop = cap_ring(p, top, th, (r[-1] - r[-2], z[-1] - z[-2]))
        bprops.append(cprop)
        beams, bvxy = np.vstack([beams, cb]), np.vstack([bvxy, cv])
        bpi = np.r_[bpi, np.full(len(cb), len(bprops) - 1)]

    nsm_nodes = nsm_mass = None
    if p.nsm_top > 0:
        top = (nrow - 1) * ncol + np.arange(ncol)
        w = np.full(ncol, 1.0)
        w[0] = w[-1] = 0.5  # tributary arc length of each top-row node
        nsm_nodes, nsm_mass = top, p.nsm_top * w / w.sum()

    K, M = assemble(coords, quads, quad_prop_index, shell_props, beams, bpi,
                    bprops, bvxy, nsm_nodes, nsm_mass)
    e0 = np.arange(nrow) * ncol
    e1 = np.arange(nrow) * ncol + nc
    t0v, t1v = th[0], th[-1]
    d0 = np.tile([-np.sin(t0v), np.cos(t0v), 0.0], (nrow, 1))     # +e_theta: into the sector
    d1 = np.tile([np.sin(t1v), -np.cos(t1v), 0.0], (nrow, 1))     # -e_theta: into the sector
    dt = time.perf_counter() - t0
    return FEModel(K=K, M=M, coords=coords, quads=quads, joint_nodes=(e0, e1),
                   joint_s=(s.copy(), s.copy()), joint_dirs=(d0, d1), assembly_s=dt,
                   info={"n_nodes": len(coords), "n_dof": K.shape[0], "n_quads": len(quads),
                         "n_beams": len(beams), "n_rows": nrow, "n_circ": nc})
