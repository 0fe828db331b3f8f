"""Clearance kernels: distance queries between the fairing sectors and the vehicle, and the
certified recontact check (DESIGN 2.6).

Frames and signs (SI throughout):

* world frame = vehicle frame at t = 0, e_z from the fairing base to the nose.
* sector body frame: origin at the sector c.g.; a sector point x (body) is at  p + R x  in the world
  (R: body → world rotation, p: c.g. position). Elastic displacement u is given in the body frame,
  so the deformed point is  p + R (x + u).
* vehicle frame: origin at the vehicle reference point (the fairing base centre) `vehicle_p`, axes
  `vehicle_R` (default: the world axes; the vehicle only translates). The payload envelope
  (cylinder radius a for 0 ≤ z ≤ Lc, then a frustum to radius b at Lc + Lf) and the booster
  (cylinder radius Rb for -Lb ≤ z ≤ 0) are convex solids of revolution about its e_z axis.
* clearance d of a pair: the signed minimum distance, > 0 apart, ≤ 0 in contact (for a sector
  against the payload or booster, -d is the depth of the deepest sector point inside the solid).

Which method where (measured, see benchmarks/bench_clearance.py):

* sector vs payload / booster: coal's BVH-vs-shape distance culls with the shape's bounding *box*,
  whose corners (radius a√2) poke through the fairing that surrounds the envelope, so nothing is
  culled and a query costs 1-2 ms instead of tens of µs. We use instead the exact signed distance
  field of a convex solid of revolution (2-D distance to its meridian section in the meridian
  half-plane of the point) in NumPy, minimised over the triangles by branch and bound: an upper
  bound from mesh points, a lower bound per triangle from supporting planes of the convex signed
  distance  sd(y) ≥ sd(x) + g(x)·(y - x)  at its corners, and 4-way subdivision of the triangles whose
  lower bound is below the best value. It is exact to model.tol (1e-6 m) for the true cylinder and
  cone (no polygon approximation of the circles) below the refine band, to far_tol (1 mm, a
  certified lower bound) above it, and deformed vertices cost nothing extra (~2-5 ms per call for
  the three sectors, 1500 vertices each).
* sector vs sector: coal, in tiers, each only while the previous bound is below the refine band
  (refine_factor × required clearance): a lower bound from the two sectors' convex hulls (coal.Convex
  GJK, ~5 µs; hull ⊇ sector) less the largest elastic displacements; the banded bound — the sector
  meshes cut into meridional bands (rigid BVHs and hulls built once), min over band pairs of their
  rigid distance less the largest displacement within each band, so a vibrating nose does not widen
  the margin at the base; and the exact BVHModelOBBRSS-vs-BVHModelOBBRSS distance of the deformed
  meshes (vertices replaced with beginReplaceModel / replaceSubModel / endReplaceModel + refit, a few
  ms). A pin.GeometryModel is not used: its computeDistances would run the slow BVH-vs-shape queries
  for every pair and cannot express the tiered bound.

Flexibility: with modal amplitudes Q (per sector) and mode shapes φ at the vertices, the vertex
displacements u = Φ Q are one matrix-vector product per sector. A deformed triangle point is the
barycentric mean of its displaced corners, so no point of a set of triangles moves farther than the
largest displacement of their corners: the margins above are exact bounds.

Between samples, certify() bounds the clearance with the relative speed (d(t) ≥ d_k - V |t - t_k|)
and bisects where that does not exclude a contact; pairs in contact at the start (the joints, the
base ring on the booster) count only once they have opened to the required clearance.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Callable, NamedTuple, Sequence

import numpy as np

#: name of the vehicle bodies, in pair order after the sector
BODIES = ("payload", "booster")


# ----------------------------------------------------------------------------------------------
# Convex solids of revolution: exact signed distance field


@dataclass(frozen=True)
class RevolutionBody:
    """A convex solid of revolution about the vehicle e_z axis, by its meridian chain (m):
    (ρ, z) points from the axis at the bottom, counter-clockwise in the (ρ, z) plane, back to the
    axis at the top, e.g. a cylinder [(0, z0), (a, z0), (a, z1), (0, z1)]."""

    name: str
    chain: np.ndarray  # (k+1, 2)

    def __post_init__(self):
        c = np.asarray(self.chain, dtype=float)
        object.__setattr__(self, "chain", c)
        if c.ndim != 2 or c.shape[1] != 2 or len(c) < 3 or c[0, 0] != 0.0 or c[-1, 0] != 0.0:
            raise ValueError(f"{self.name}: chain must be (k+1, 2) from the axis (ρ = 0) to the axis")
        e = np.diff(c, axis=0)
        if np.any(np.hypot(e[:, 0], e[:, 1]) == 0.0):
            raise ValueError(f"{self.name}: repeated chain point")
        # closing edge along the axis makes a polygon; convex ⇔ every turn is a left turn
        poly = np.vstack([c, c[:1]])
        ed = np.diff(poly, axis=0)
        cross = ed[:, 0] * np.roll(ed[:, 1], -1) - ed[:, 1] * np.roll(ed[:, 0], -1)
        if np.any(cross < -1e-12):
            raise ValueError(f"{self.name}: meridian chain is not convex and counter-clockwise")

    @property
    def max_radius(self) -> float:
        return float(self.chain[:, 0].max())

    @property
    def z_range(self) -> tuple[float, float]:
        return float(self.chain[:, 1].min()), float(self.chain[:, 1].max())


def payload_body(radius: float, cylinder_length: float, cone_length: float, tip_radius: float) -> RevolutionBody:
    """Payload dynamic envelope: cylinder radius a on 0 ≤ z ≤ Lc, frustum to radius b at Lc + Lf (m)."""
    top = cylinder_length + cone_length
    return RevolutionBody("payload", np.array([[0.0, 0.0], [radius, 0.0], [radius, cylinder_length],
                                               [tip_radius, top], [0.0, top]]))


def booster_body(radius: float, length: float) -> RevolutionBody:
    """Booster / adaptor: cylinder radius Rb on -Lb ≤ z ≤ 0 (m)."""
    return RevolutionBody("booster", np.array([[0.0, -length], [radius, -length], [radius, 0.0], [0.0, 0.0]]))


def revolution_sd(body: RevolutionBody, x: np.ndarray):
    """Exact signed distance (m) from points x (N, 3, vehicle frame) to a convex solid of revolution,
    with a subgradient g (N, 3) and the nearest boundary point (N, 3).

    sd(x) = 2-D signed distance from (ρ, z), ρ = |x_⊥|, to the meridian section (the nearest point of
    a solid of revolution lies in the meridian half-plane of x). Outside: distance to the chain,
    g = (x - x*)/|x - x*|; inside: max over faces of n_k·(p - A_k), g = n_k (a supporting plane).
    sd is convex, so  sd(y) ≥ sd(x) + g·(y - x)  for all y.
    """
    x = np.asarray(x, dtype=float)
    px, py, pz = x[:, 0], x[:, 1], x[:, 2]
    rho = np.hypot(px, py)
    safe = rho > 1e-12
    inv = 1.0 / np.where(safe, rho, 1.0)
    er_x = np.where(safe, px * inv, 1.0)  # on the axis any radial direction is a subgradient
    er_y = np.where(safe, py * inv, 0.0)
    chain = body.chain
    n_edges = len(chain) - 1
    best_d2 = np.full(len(x), np.inf)
    smax = np.full(len(x), -np.inf)
    dr = np.zeros(len(x))      # p - nearest chain point, (ρ, z) components
    dz = np.zeros(len(x))
    nr_in = np.zeros(len(x))   # normal of the nearest face from inside
    nz_in = np.zeros(len(x))
    nr_on = np.zeros(len(x))   # normal of the edge nearest from outside (used when on the boundary)
    nz_on = np.zeros(len(x))
    for k in range(n_edges):
        (ar, az), (br, bz) = chain[k], chain[k + 1]
        er, ez = br - ar, bz - az
        L2 = er * er + ez * ez
        L = math.sqrt(L2)
        nr, nz = ez / L, -er / L                      # outward normal of a CCW chain
        rr, rz = rho - ar, pz - az
        sk = rr * nr + rz * nz
        t = np.clip((rr * er + rz * ez) / L2, 0.0, 1.0)
        qr, qz = rr - t * er, rz - t * ez
        d2 = qr * qr + qz * qz
        closer = d2 < best_d2
        best_d2 = np.where(closer, d2, best_d2)
        dr = np.where(closer, qr, dr)
        dz = np.where(closer, qz, dz)
        nr_on = np.where(closer, nr, nr_on)
        nz_on = np.where(closer, nz, nz_on)
        deeper = sk > smax
        smax = np.where(deeper, sk, smax)
        nr_in = np.where(deeper, nr, nr_in)
        nz_in = np.where(deeper, nz, nz_in)
    inside = smax <= 0.0
    dmin = np.sqrt(best_d2)
    on = dmin <= 1e-14
    invd = 1.0 / np.where(on, 1.0, dmin)
    g_r = np.where(inside, nr_in, np.where(on, nr_on, dr * invd))
    g_z = np.where(inside, nz_in, np.where(on, nz_on, dz * invd))
    sd = np.where(inside, smax, dmin)
    near_r = np.where(inside, rho - smax * nr_in, rho - dr)
    near_z = np.where(inside, pz - smax * nz_in, pz - dz)
    g = np.stack([g_r * er_x, g_r * er_y, g_z], axis=1)
    near = np.stack([near_r * er_x, near_r * er_y, near_z], axis=1)
    return sd, g, near


def _plane_lb(Pa, Pb, Pc, fa, fb, fc, ga, gb, gc) -> np.ndarray:
    """Lower bound (m) of a convex sd over triangles with corners P (K, 3), values f (K,) and
    subgradients g (K, 3): max over corners i of [f_i + min_j g_i·(P_j - P_i)] (a linear function's
    minimum over a triangle is at a corner; j = i contributes 0)."""
    ab, ac, bc = Pb - Pa, Pc - Pa, Pc - Pb

    def dot(u, v):
        return u[:, 0] * v[:, 0] + u[:, 1] * v[:, 1] + u[:, 2] * v[:, 2]

    la = fa + np.minimum(0.0, np.minimum(dot(ga, ab), dot(ga, ac)))
    lb = fb + np.minimum(0.0, np.minimum(-dot(gb, ab), dot(gb, bc)))
    lc = fc + np.minimum(0.0, np.minimum(-dot(gc, ac), -dot(gc, bc)))
    return np.maximum(la, np.maximum(lb, lc))


def mesh_revolution_distance(body: RevolutionBody, X: np.ndarray, faces: np.ndarray, tol: float = 1e-7,
                             far_tol: float | None = None, band: float = math.inf,
                             max_levels: int = 40, max_active: int = 200_000):
    """Signed distance (m) between a triangle mesh (vertices X (V, 3) in the vehicle frame, faces
    (F, 3)) and a convex solid of revolution: min over the triangles of sd, by branch and bound
    (upper bound: sd at mesh points; lower bound per triangle: _plane_lb; 4-way midpoint subdivision
    of the triangles whose lower bound is below the upper bound - tol).

    Returns (lo, hi, witness_mesh, witness_body): lo ≤ true distance ≤ hi, hi attained by the
    mesh point witness_mesh (its nearest body point witness_body), and hi - lo ≤ tol unless the
    level or size cap was hit (then lo is still a certified lower bound). While hi - far_tol ≥ band
    (the pair is far from contact) the search stops at hi - lo ≤ far_tol instead.
    """
    far_tol = tol if far_tol is None else max(far_tol, tol)
    f, g, near = revolution_sd(body, X)
    k = int(np.argmin(f))
    hi, w_m, w_b = float(f[k]), X[k].copy(), near[k].copy()
    fi, fj, fk = faces[:, 0], faces[:, 1], faces[:, 2]
    # cheap Lipschitz cull first (|∇sd| ≤ 1): a triangle lies within its longest edge of each corner
    Pa, Pb, Pc = X[fi], X[fj], X[fk]
    edge = np.sqrt(np.maximum(np.maximum(((Pb - Pa) ** 2).sum(1), ((Pc - Pa) ** 2).sum(1)), ((Pc - Pb) ** 2).sum(1)))
    lip = np.minimum(np.minimum(f[fi], f[fj]), f[fk]) - edge
    cand = lip < hi - (far_tol if hi - far_tol >= band else tol)
    lo_discarded = float(lip[~cand].min()) if not cand.all() else math.inf
    fi, fj, fk = fi[cand], fj[cand], fk[cand]
    T = [X[fi], X[fj], X[fk], f[fi], f[fj], f[fk], g[fi], g[fj], g[fk]]
    lb = _plane_lb(*T)
    level = 0
    while True:
        keep = lb < hi - (far_tol if hi - far_tol >= band else tol)
        if not keep.all():
            lo_discarded = min(lo_discarded, float(lb[~keep].min()))
            T = [a[keep] for a in T]
            lb = lb[keep]
        if not len(lb) or level >= max_levels or 4 * len(lb) > max_active:
            break
        level += 1
        Pa, Pb, Pc, fa, fb, fc, ga, gb, gc = T
        K = len(lb)
        # 4-way midpoint subdivision; the new corners are the edge midpoints
        mids = np.concatenate([0.5 * (Pa + Pb), 0.5 * (Pb + Pc), 0.5 * (Pc + Pa)])
        fm, gm, nm = revolution_sd(body, mids)
        j = int(np.argmin(fm))
        if fm[j] < hi:
            hi, w_m, w_b = float(fm[j]), mids[j].copy(), nm[j].copy()
        s0, s1, s2 = slice(0, K), slice(K, 2 * K), slice(2 * K, 3 * K)
        Pab, Pbc, Pca = mids[s0], mids[s1], mids[s2]
        fab, fbc, fca = fm[s0], fm[s1], fm[s2]
        gab, gbc, gca = gm[s0], gm[s1], gm[s2]
        cat = np.concatenate
        T = [cat([Pa, Pab, Pca, Pab]), cat([Pab, Pb, Pbc, Pbc]), cat([Pca, Pbc, Pc, Pca]),
             cat([fa, fab, fca, fab]), cat([fab, fb, fbc, fbc]), cat([fca, fbc, fc, fca]),
             cat([ga, gab, gca, gab]), cat([gab, gb, gbc, gbc]), cat([gca, gbc, gc, gca])]
        # a child lies inside its parent, so the parent's bound holds too
        lb = np.maximum(_plane_lb(*T), np.tile(lb, 4))
    lo = min(hi, lo_discarded, float(lb.min()) if len(lb) else math.inf)
    return lo, hi, w_m, w_b


# ----------------------------------------------------------------------------------------------
# Elastic deflection bounds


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


# ----------------------------------------------------------------------------------------------
# Model


@dataclass(frozen=True)
class Pair:
    """A clearance pair: sector index and the other body ('payload', 'booster' or a sector index)."""

    sector: int
    body: str
    other: int = -1     # sector index for sector–sector pairs


class ClearanceModel:
    """Immutable collision model (built once): the sector meshes in their body frames, the vehicle
    solids of revolution in the vehicle frame, the pairs and the required clearance (m).

    sector_vertices[i] (V_i, 3): body-frame vertices (origin at the c.g.), faces[i] (F_i, 3).
    modes[i] (V_i, 3, nmodes), optional: mode shapes at the vertices (body frame, m per unit Q).
    """

    def __init__(self, sector_names: Sequence[str], sector_vertices: Sequence[np.ndarray],
                 faces: Sequence[np.ndarray], bodies: Sequence[RevolutionBody], required_clearance: float,
                 modes: Sequence[np.ndarray] | None = None, refine_factor: float = 3.0,
                 sector_pairs: bool = True, tol: float = 1e-6, far_tol: float = 1e-3, skip_pairs=(),
                 n_bands: int = 8):
        import coal

        if not (len(sector_names) == len(sector_vertices) == len(faces)):
            raise ValueError("one name, vertex array and face array per sector")
        if required_clearance < 0 or refine_factor < 1:
            raise ValueError("required_clearance must be ≥ 0 and refine_factor ≥ 1")
        self.sector_names = tuple(sector_names)
        self.vertices = tuple(_frozen(np.asarray(v, dtype=float)) for v in sector_vertices)
        self.faces = tuple(_frozen(np.asarray(f, dtype=np.int64)) for f in faces)
        for name, v, f in zip(self.sector_names, self.vertices, self.faces):
            if v.ndim != 2 or v.shape[1] != 3 or f.ndim != 2 or f.shape[1] != 3 or f.min() < 0 or f.max() >= len(v):
                raise ValueError(f"sector {name}: vertices must be (V, 3) and faces (F, 3) indices into them")
        self.bodies = tuple(bodies)
        self.required = float(required_clearance)
        self.refine_factor = float(refine_factor)
        #: accuracy (m) of sector–body distances below the refine band, and above it
        self.tol = float(tol)
        self.far_tol = float(far_tol)
        #: radius (m) of the sphere about the c.g. holding the whole rigid sector
        self.r_max = _frozen(np.array([np.linalg.norm(v, axis=1).max() for v in self.vertices]))
        if modes is not None:
            modes = tuple(_frozen(np.asarray(m, dtype=float)) for m in modes)
            for name, v, m in zip(self.sector_names, self.vertices, modes):
                if m.shape[:2] != v.shape:
                    raise ValueError(f"sector {name}: modes must be (V, 3, nmodes) at its {len(v)} vertices")
            self.phi_max = tuple(_frozen(mode_shape_max(m)) for m in modes)
        else:
            self.phi_max = None
        self.modes = modes
        ns = len(self.sector_names)
        pairs = [Pair(i, b.name) for i in range(ns) for b in self.bodies]
        if sector_pairs:
            # sectors that fly as one rigid body (a joint that did not release) are not a pair
            skip = {tuple(sorted(p)) for p in skip_pairs}
            pairs += [Pair(i, self.sector_names[j], j) for i in range(ns) for j in range(i + 1, ns)
                      if (i, j) not in skip]
        self.pairs = tuple(pairs)
        self.pair_sector = tuple(self.sector_names[p.sector] for p in self.pairs)
        self.pair_body = tuple(p.body for p in self.pairs)
        self._body_index = {b.name: k for k, b in enumerate(self.bodies)}
        # coal objects for the sector–sector pairs; the rigid ones are never modified
        self._bvh = tuple(_bvh(v, f) for v, f in zip(self.vertices, self.faces))
        # hulls only where a sector–sector pair needs them, and never of a flat point set (qhull crashes)
        in_pair = {q.sector for q in self.pairs if q.other >= 0} | {q.other for q in self.pairs if q.other >= 0}
        self._hull = tuple(_convex(v) if i in in_pair and _solid(v) else None for i, v in enumerate(self.vertices))
        #: meridional bands of the sectors in a pair, for the banded bound (banded_bound)
        self._bands = tuple(_mesh_bands(v, f, n_bands) if i in in_pair else ()
                            for i, (v, f) in enumerate(zip(self.vertices, self.faces)))
        # workspace (Pinocchio's Data): BVHs whose vertices are replaced by the deformed ones
        self._scratch = [None] * ns
        self._coal = coal

    @property
    def pair_names(self) -> list[str]:
        return [f"{s}-{b}" for s, b in zip(self.pair_sector, self.pair_body)]

    @property
    def refine_band(self) -> float:
        """Clearance (m) below which distances are computed exactly: refine_factor × required."""
        return self.refine_factor * self.required

    @classmethod
    def from_case(cls, case, sector_vertices: Sequence[np.ndarray], faces: Sequence[np.ndarray],
                  modes: Sequence[np.ndarray] | None = None, **kwargs) -> "ClearanceModel":
        """Model for a validated Case: its payload envelope, booster and required clearance, with the
        caller's sector meshes (body frame, one per sector in geometry.SECTORS order)."""
        from plfsep_mb.physics.geometry import SECTORS, envelope_from_case

        env = envelope_from_case(case)
        bodies = (payload_body(env.radius, env.cylinder_length, env.cone_length, env.tip_radius),
                  booster_body(env.booster_radius, env.booster_length))
        return cls(SECTORS, sector_vertices, faces, bodies, case.vehicle.required_clearance, modes=modes, **kwargs)


def sector_meshes_from_case(case, n_theta: int = 24, n_s: int = 60):
    """Sector meshes of a Case for the clearance model: (vertices in body frames with world-aligned
    axes and origin at each c.g., faces, c.g. positions (3, 3) in the vehicle frame at t = 0)."""
    from plfsep_mb.physics.geometry import SECTOR_SPANS, SECTORS, profile_from_case, sector_mass_properties, sector_mesh

    profile = profile_from_case(case)
    verts, faces, cgs = [], [], []
    for s in SECTORS:
        v, f = sector_mesh(profile, SECTOR_SPANS[s], n_theta, n_s)
        cg = sector_mass_properties(case, s).cg
        verts.append(v - cg)
        faces.append(f)
        cgs.append(cg)
    return verts, faces, np.array(cgs)


def _frozen(a: np.ndarray) -> np.ndarray:
    a = np.array(a)
    a.setflags(write=False)
    return a


def _bvh(vertices: np.ndarray, faces: np.ndarray):
    import coal

    m = coal.BVHModelOBBRSS()
    m.beginModel(len(faces), len(vertices))
    m.addVertices(np.ascontiguousarray(vertices))
    m.addTriangles(np.ascontiguousarray(faces))
    m.endModel()
    return m


def _solid(points: np.ndarray) -> bool:
    """True if the points span three dimensions (a convex hull exists)."""
    c = points - points.mean(0)
    sv = np.linalg.svd(c, compute_uv=False)
    return bool(sv[-1] > 1e-9 * max(sv[0], 1e-300))


def _convex(points: np.ndarray):
    from plfsep_mb.physics.geometry import coal_convex

    return coal_convex(points)


# ----------------------------------------------------------------------------------------------
# Distance queries


class PairDistances(NamedTuple):
    """Per pair (npairs,): d (m), witness points on the sector and on the body (world, m), whether d is
    exact (to the model tol) or a certified lower bound, and the elastic margin subtracted (m)."""

    d: np.ndarray
    witness_sector: np.ndarray
    witness_body: np.ndarray
    exact: np.ndarray
    margin: np.ndarray


def distances(model: ClearanceModel, sector_R, sector_p, vehicle_p, vertex_displacement=None, **kwargs):
    """Signed clearance of every pair (model.pairs) in the world frame.

    sector_R (ns, 3, 3) body → world, sector_p (ns, 3) c.g. positions (m), vehicle_p (3,) the vehicle
    reference point (m). vertex_displacement: per sector (V, 3) body-frame elastic displacements (or
    None): the exact deformed geometry is used. Keywords: see distances_detailed.

    Returns (d (npairs,), witness_sector (npairs, 3), witness_body (npairs, 3)), d ≥ 0 apart; d is the
    exact distance whenever it is below model.refine_band, else possibly a certified lower bound.
    """
    r = distances_detailed(model, sector_R, sector_p, vehicle_p, vertex_displacement, **kwargs)
    return r.d, r.witness_sector, r.witness_body


def distances_detailed(model: ClearanceModel, sector_R, sector_p, vehicle_p, vertex_displacement=None, *,
                       modal_amplitudes=None, vehicle_R=None, elastic: str = "auto",
                       far_tol: float | None = None, exact_pairs: bool = False,
                       only: Sequence[int] | None = None) -> PairDistances:
    """distances() with the exact flags and elastic margins.

    Elastic state: vertex_displacement (used as given), or modal_amplitudes (ns, nmodes) with
    model.modes, u = Φ Q at the vertices. elastic = 'auto': sector–body pairs on the deformed vertices
    (as cheap as the rigid ones once u is known); sector–sector pairs by a lower bound while it is at
    or above the refine band — the convex hulls, then the banded bound (rigid bands less the largest
    displacement in each band) — and from the deformed meshes (BVH refit) below it. 'exact': deformed
    geometry wherever a distance is computed (like 'auto': sector–sector pairs above the band still
    get the bounds unless exact_pairs); 'bound': margins only (sector–body: rigid distance less
    max |u|, sector–sector: the banded bound; explicit vertex_displacement is still used as given
    for sector–body pairs); 'off': flexibility ignored.
    far_tol (m) overrides model.far_tol, the accuracy of sector–body distances above the band.
    exact_pairs: sector–sector distances below every bound, i.e. from the (deformed) meshes unless
    elastic = 'bound'. only: indices of the pairs to evaluate (the others are NaN, not exact).
    """
    far = model.far_tol if far_tol is None else float(far_tol)
    ns = len(model.sector_names)
    sector_R = np.asarray(sector_R, dtype=float).reshape(ns, 3, 3)
    sector_p = np.asarray(sector_p, dtype=float).reshape(ns, 3)
    vehicle_p = np.asarray(vehicle_p, dtype=float).reshape(3)
    Rv = np.eye(3) if vehicle_R is None else np.asarray(vehicle_R, dtype=float)
    if elastic not in ("auto", "exact", "bound", "off"):
        raise ValueError(f"elastic must be 'auto', 'exact', 'bound' or 'off', got {elastic!r}")
    todo = range(len(model.pairs)) if only is None else sorted(set(int(k) for k in only))
    used = {s for k in todo for s in (model.pairs[k].sector, model.pairs[k].other) if s >= 0}

    # per sector: the elastic displacement of the vertices (body frame), None if rigid
    disp: list[np.ndarray | None] = [None] * ns
    if vertex_displacement is not None:
        for i in range(ns):
            if vertex_displacement[i] is not None:
                u = np.asarray(vertex_displacement[i], dtype=float)
                if u.shape != model.vertices[i].shape:
                    raise ValueError(f"sector {model.sector_names[i]}: vertex_displacement must be "
                                     f"{model.vertices[i].shape}, got {u.shape}")
                disp[i] = u
    elif modal_amplitudes is not None and elastic != "off":
        if model.modes is None:
            raise ValueError("modal_amplitudes given but the ClearanceModel has no mode shapes")
        for i in used:
            disp[i] = modal_displacement(model.modes[i], modal_amplitudes[i])
    bounded = elastic == "bound" and vertex_displacement is None

    def to_vehicle(i, u):
        x = model.vertices[i] if u is None else model.vertices[i] + u
        return (x @ sector_R[i].T + sector_p[i] - vehicle_p) @ Rv

    def to_world(xv):
        return xv @ Rv.T + vehicle_p

    npairs = len(model.pairs)
    d = np.full(npairs, np.nan)
    ws = np.full((npairs, 3), np.nan)
    wb = np.full((npairs, 3), np.nan)
    exact = np.zeros(npairs, dtype=bool)
    margin = np.zeros(npairs)
    band = model.refine_band
    # sector–body pairs see the deformed vertices, unless only bounded (then the rigid ones less max|u|)
    umax = [_umax(u) for u in disp]
    Xv = {i: to_vehicle(i, None if bounded else disp[i]) for i in used}

    for k in todo:
        pair = model.pairs[k]
        i = pair.sector
        if pair.other < 0:
            body = model.bodies[model._body_index[pair.body]]
            lo, hi, w_m, w_b = mesh_revolution_distance(body, Xv[i], model.faces[i], model.tol, far, band)
            m = umax[i] if bounded else 0.0
            d[k], margin[k], exact[k] = lo - m, m, m == 0.0 and lo >= hi - model.tol
            ws[k], wb[k] = to_world(w_m), to_world(w_b)
        else:
            d[k], ws[k], wb[k], exact[k], margin[k] = _sector_sector(
                model, i, pair.other, sector_R, sector_p, disp, math.inf if exact_pairs else band, elastic)
    return PairDistances(d, ws, wb, exact, margin)


def _sector_sector(model, i, j, sector_R, sector_p, disp, band, elastic):
    """Sector i vs sector j (deformed by disp[i], disp[j] or rigid): the convex-hull bound, the banded
    bound, and the exact (deformed) BVH distance, each only while the previous one is below the band.
    Returns (d, witness i, witness j, exact, margin subtracted)."""
    coal = model._coal
    req = coal.DistanceRequest()
    res = coal.DistanceResult()
    tf_i = coal.Transform3s(sector_R[i], sector_p[i])
    tf_j = coal.Transform3s(sector_R[j], sector_p[j])
    u_i, u_j = _umax(disp[i]), _umax(disp[j])
    if model._hull[i] is not None and model._hull[j] is not None:
        # deformed points lie within max|u| of the rigid mesh, hence of its hull
        d_hull = coal.distance(model._hull[i], tf_i, model._hull[j], tf_j, req, res) - u_i - u_j
        if d_hull >= band:
            return d_hull, np.array(res.getNearestPoint1()), np.array(res.getNearestPoint2()), False, u_i + u_j
    flexible = disp[i] is not None or disp[j] is not None
    if elastic == "bound" or (flexible and math.isfinite(band)):
        # adjacent sectors' hulls overlap, and a BVH refit of the deformed meshes costs several times
        # the banded bound (the vibrating nose does not widen the margin at the base)
        d_b, w_i, w_j, m = banded_bound(model, i, j, tf_i, tf_j, disp[i], disp[j],
                                        stop=-math.inf if elastic == "bound" else band)
        if elastic == "bound" or d_b >= band:
            return d_b, w_i, w_j, not flexible, m
    res.clear()
    dist = coal.distance(_deformed_bvh(model, i, disp[i]), tf_i, _deformed_bvh(model, j, disp[j]), tf_j, req, res)
    return dist, np.array(res.getNearestPoint1()), np.array(res.getNearestPoint2()), True, 0.0


def banded_bound(model, i, j, tf_i, tf_j, u_i, u_j, stop=-math.inf):
    """Lower bound (m) of the distance between deformed sectors i and j: min over pairs of meridional
    bands (a, b) of  dist(rigid band a, rigid band b) - m_a - m_b,  m = the largest vertex displacement
    in the band (a deformed band point lies within it of the rigid band). Band pairs are taken in
    increasing order of their convex-hull bound, and the search ends when the next hull bound is above
    the best value so far (then the best is the bound), or as soon as the best value is below ``stop``
    (then it is only known that the bound is below ``stop``: the caller needs no more).
    Returns (bound, witness on i, witness on j (world, rigid), margin of the minimising band pair)."""
    coal = model._coal
    req = coal.DistanceRequest()
    res = coal.DistanceResult()
    bands_i, bands_j = model._bands[i], model._bands[j]
    m_i = _band_margins(bands_i, u_i)
    m_j = _band_margins(bands_j, u_j)
    lb = np.full((len(bands_i), len(bands_j)), -math.inf)
    for a, ba in enumerate(bands_i):
        for b, bb in enumerate(bands_j):
            if ba.hull is not None and bb.hull is not None:
                res.clear()
                lb[a, b] = coal.distance(ba.hull, tf_i, bb.hull, tf_j, req, res) - m_i[a] - m_j[b]
    best, w_i, w_j, m_best = math.inf, np.full(3, np.nan), np.full(3, np.nan), 0.0
    for flat in np.argsort(lb, axis=None):
        a, b = np.unravel_index(flat, lb.shape)
        if lb[a, b] >= best or best < stop:
            break
        res.clear()
        dist = coal.distance(bands_i[a].bvh, tf_i, bands_j[b].bvh, tf_j, req, res) - m_i[a] - m_j[b]
        if dist < best:
            best, m_best = dist, m_i[a] + m_j[b]
            w_i, w_j = np.array(res.getNearestPoint1()), np.array(res.getNearestPoint2())
    return best, w_i, w_j, m_best


class _Band(NamedTuple):
    """A meridional band of a sector mesh: its vertex indices, rigid BVH and convex hull (or None)."""

    vertices: np.ndarray
    bvh: object
    hull: object


def _mesh_bands(vertices: np.ndarray, faces: np.ndarray, n_bands: int) -> tuple:
    """Split a sector mesh into ``n_bands`` bands of faces by the height of their centroid (body z),
    with equal numbers of faces."""
    zc = vertices[faces].mean(axis=1)[:, 2]
    edges = np.quantile(zc, np.linspace(0.0, 1.0, n_bands + 1))
    which = np.clip(np.searchsorted(edges, zc, side="right") - 1, 0, n_bands - 1)
    bands = []
    for b in range(n_bands):
        f = faces[which == b]
        if not len(f):
            continue
        idx, local = np.unique(f, return_inverse=True)
        pts = vertices[idx]
        bands.append(_Band(_frozen(idx), _bvh(pts, local.reshape(-1, 3)),
                           _convex(pts) if len(pts) >= 4 and _solid(pts) else None))
    return tuple(bands)


def _band_margins(bands, u) -> np.ndarray:
    if u is None:
        return np.zeros(len(bands))
    n = np.sqrt((u * u).sum(1))
    return np.array([float(n[b.vertices].max()) for b in bands])


def _umax(u) -> float:
    return 0.0 if u is None else float(np.sqrt((u * u).sum(1)).max())


def _deformed_bvh(model: ClearanceModel, i: int, u):
    """The BVH of sector i with vertices x + u (replaced in a scratch copy, then refit)."""
    if u is None:
        return model._bvh[i]
    coal = model._coal
    entry = model._scratch[i]
    if entry is not None and entry[0] is u:
        return entry[1]
    bvh = entry[1] if entry is not None else _bvh(model.vertices[i], model.faces[i])
    vec = coal.StdVec_Vec3s()
    vec.extend(list(model.vertices[i] + u))
    bvh.beginReplaceModel()
    bvh.replaceSubModel(vec)
    bvh.endReplaceModel(True, True)  # refit the bounding volumes bottom-up
    model._scratch[i] = (u, bvh)
    return bvh


# ----------------------------------------------------------------------------------------------
# Certified check over time


@dataclass
class State:
    """Everything the clearance check needs at one time: sector poses (body → world rotation (ns, 3, 3),
    c.g. (ns, 3), m), the vehicle reference point (3,) (and rotation), the elastic state (modal
    amplitudes (ns, nmodes) or vertex displacements, body frame), and optionally the c.g. velocities
    relative to the vehicle (ns, 3, m/s) used to retire pairs that can no longer meet."""

    sector_R: np.ndarray
    sector_p: np.ndarray
    vehicle_p: np.ndarray
    modal_amplitudes: np.ndarray | None = None
    vertex_displacement: Sequence[np.ndarray] | None = None
    sector_v: np.ndarray | None = None
    vehicle_R: np.ndarray | None = None


@dataclass
class CertifiedClearance:
    """Result of certify(), all SI. Per sample (nt, sorted): times, d (nt, npairs), witness points
    (world), exact flags (False: d is a certified lower bound, only above the refine band).

    Per pair: armed_time, the first sample with d ≥ arm_factor × required (a pair in contact at t0 — a sector
    against its neighbours or the booster it sits on — is attached, not in recontact); watch_time,
    the start of the min statistics (t0 for a pair clear at t0; for an attached pair the sample
    before the first one whose clearance, exactly evaluated, is more than d_tol below the running
    peak of the samples as first evaluated since arming — those are lower bounds, so the dip is
    real, but an approach smaller than their slack above the refine band can go unwatched: the
    separation itself is not the min clearance, nor are wiggles within d_tol; NaN if it never comes
    closer before it retires); pair_min / pair_min_time, the smallest sampled
    clearance while watched; pair_lower_bound, its certified lower bound over the watched span
    (pair_min - pair_lower_bound ≤ 2 d_tol + tol unless stopped by t_tol: the bisection leaves d_tol,
    the exact polish of the sampled min another d_tol); recontact: some time after
    arming with clearance < required is not excluded; pair_recontact_time: a certified lower bound
    of the first such time (within t_tol of it when the contact is confirmed); pair_confirmed: a
    sample is below the required clearance (exact geometry), not only "not excluded".
    """

    pair_sector: tuple
    pair_body: tuple
    required: float
    times: np.ndarray
    d: np.ndarray
    witness_sector: np.ndarray
    witness_body: np.ndarray
    exact: np.ndarray
    armed_time: np.ndarray
    watch_time: np.ndarray
    retired_time: np.ndarray
    pair_min: np.ndarray
    pair_min_time: np.ndarray
    pair_lower_bound: np.ndarray
    pair_recontact: np.ndarray
    pair_recontact_time: np.ndarray
    pair_confirmed: np.ndarray
    end_time: float
    end_reason: str
    evaluations: int
    wall_s: float

    @property
    def worst(self) -> int:
        """Index of the pair of the overall min clearance: a recontacting pair if any (earliest),
        else the smallest watched min; if no pair was ever watched, the smallest armed sample."""
        if self.pair_recontact.any():
            t = np.where(self.pair_recontact, self.pair_recontact_time, np.inf)
            m = np.where(t == t.min(), np.nan_to_num(self.pair_min, nan=np.inf), np.inf)
            return int(np.argmin(m)) if np.isfinite(m).any() else int(np.argmin(t))
        if np.isfinite(self.pair_min).any():
            return int(np.nanargmin(self.pair_min))
        return int(np.argmin(self._armed_min()[0]))

    def _armed_min(self):
        after = self.times[:, None] >= np.nan_to_num(self.armed_time, nan=np.inf)[None, :]
        dd = np.where(after, self.d, np.inf)
        n = dd.argmin(axis=0)
        return dd.min(axis=0), self.times[n]

    def _min_of(self, k: int) -> tuple[float, float]:
        if np.isfinite(self.pair_min[k]):
            return float(self.pair_min[k]), float(self.pair_min_time[k])
        m, t = self._armed_min()
        return float(m[k]), float(t[k])

    @property
    def recontact(self) -> bool:
        return bool(self.pair_recontact.any())

    @property
    def min_m(self) -> float:
        return self._min_of(self.worst)[0]

    @property
    def recontact_time(self) -> float:
        t = self.pair_recontact_time[self.pair_recontact]
        return float(t.min()) if len(t) else math.nan

    def witness(self) -> tuple[np.ndarray, np.ndarray]:
        """Witness points (world, m) of the overall min clearance."""
        k = self.worst
        n = int(np.argmin(np.abs(self.times - self._min_of(k)[1])))
        return self.witness_sector[n, k], self.witness_body[n, k]

    def summary(self) -> dict:
        """The DESIGN 4 summary.json 'clearance' block."""
        k = self.worst
        m, t = self._min_of(k)
        return {"min_m": m, "time_s": t,
                "sector": self.pair_sector[k], "body": self.pair_body[k], "required_m": self.required,
                "recontact": self.recontact}


def certify(model: ClearanceModel, state_at: Callable[[float], State], t0: float, t_end: float,
            speed_bound, *, dt: float = 0.01, t_tol: float = 1e-5, d_tol: float = 1e-3,
            relative_acceleration=None, reach_margin=0.0, elastic: str = "auto", arm_factor: float = 2.0,
            min_rel_tol: float = 0.05, refine_budget: int = 20_000,
            max_evaluations: int = 200_000) -> CertifiedClearance:
    """Certified clearance check on [t0, t_end] (s).

    speed_bound: float, or callable(ta, tb) → float or (ns,) array: a bound (m/s) on the speed, over
    [ta, tb], of any (deformed) point of each sector relative to the vehicle frame. The true clearance
    D of a sector–body pair is then V-Lipschitz (V_i + V_j for two sectors), so between samples
    D(t) ≥ max(d_a - V (t - t_a), d_b - V (t_b - t)) ≥ L = (d_a + d_b - V h)/2 (or min(d_a, d_b)).
    Intervals of a base step dt are bisected while, for an armed pair, L < required (down to t_tol:
    a contact between samples cannot be missed) or, for a watched pair, L < (its min so far) - d_tol
    (so the reported min is within d_tol of the certified lower bound). See CertifiedClearance for
    arming and watching.

    Retirement (free flight only, when relative_acceleration — the uniform acceleration (3,) of every
    sector c.g. relative to the vehicle, m/s², along e_z — and State.sector_v are given): a sector
    lies within the sphere of radius r = r_max + reach_margin about its c.g. forever (rigid motion
    keeps distances to the c.g.; reach_margin bounds |u| from now on, per sector or scalar). With no
    radial acceleration the c.g.'s distance ρ to the axis never decreases once v_⊥·x_⊥ ≥ 0, and its
    height never increases once v_z ≤ 0 and a_z ≤ 0. A sector–body pair retires when the sphere is
    beyond the body's radius, or below the body's lowest point, by the required clearance and
    moving away; a sector–sector pair when the two spheres are apart by it and separating (equal
    accelerations: |Δp + Δv t| is convex). The check ends when every pair retired, or at t_end.

    Refinement stops after refine_budget distance evaluations (the result then says so in
    end_reason: the verdict is no longer certified between the samples).

    The min of a watched pair is certified to within max(d_tol, min_rel_tol × (min − required)):
    1 mm near the required clearance, 5 % of the margin far from it.

    Arming has hysteresis: a pair in contact at t0 arms once its clearance reaches arm_factor ×
    required (default 2), so a sector still sliding off its seat, or vibrating about the threshold
    while it separates, is not a recontact; from then on any clearance below the required one is.
    """
    wall0 = time.perf_counter()
    ns = len(model.sector_names)
    arm = max(1.0, float(arm_factor)) * model.required
    npairs = len(model.pairs)
    req = model.required
    pairs = model.pairs
    sec_i = np.array([p.sector for p in pairs])
    sec_j = np.array([p.other for p in pairs])
    reach = model.r_max + np.broadcast_to(np.asarray(reach_margin, dtype=float), (ns,))

    samples: dict[float, PairDistances] = {}
    first: dict[float, np.ndarray] = {}     # d as first evaluated (before any exact replacement)
    states: dict[float, State] = {}

    def distances_at(st: State, **kw) -> PairDistances:
        return distances_detailed(model, st.sector_R, st.sector_p, st.vehicle_p, st.vertex_displacement,
                                  modal_amplitudes=st.modal_amplitudes, vehicle_R=st.vehicle_R, **kw)

    def evaluate(t: float) -> PairDistances:
        if t not in samples:
            if len(samples) >= max_evaluations:
                raise RuntimeError(f"certify: more than {max_evaluations} distance evaluations at t = {t:.6f} s "
                                   "(speed bound too loose or dt too long?)")
            st = state_at(t)
            states[t] = st
            samples[t] = distances_at(st, elastic=elastic)
            first[t] = samples[t].d.copy()
        return samples[t]

    exact_mode = "exact" if elastic == "auto" else elastic

    def make_exact(t: float, ks) -> PairDistances:
        """Replace the sample at t of the pairs ks by exact values (deformed geometry, model tol)."""
        st = states[t]
        r = distances_at(st, elastic=exact_mode, far_tol=model.tol, exact_pairs=True, only=ks)
        for name, arr in zip(PairDistances._fields, samples[t]):
            arr[ks] = getattr(r, name)[ks]
        return samples[t]

    def pair_speed(ta: float, tb: float) -> np.ndarray:
        v = speed_bound(ta, tb) if callable(speed_bound) else speed_bound
        v = np.broadcast_to(np.asarray(v, dtype=float), (ns,))
        return np.where(sec_j >= 0, v[sec_i] + v[np.maximum(sec_j, 0)], v[sec_i])

    armed = np.full(npairs, np.nan)     # first sample with d ≥ arm: recontact counted from here
    watch = np.full(npairs, np.nan)     # start of the min statistics (see below)
    runmax = np.full(npairs, -np.inf)   # largest clearance of an armed pair not yet watched
    retired = np.full(npairs, np.nan)
    pmin = np.full(npairs, np.inf)
    pmin_t = np.full(npairs, np.nan)
    plb = np.full(npairs, np.inf)
    rc = np.zeros(npairs, dtype=bool)
    rc_t = np.full(npairs, np.inf)
    confirmed = np.zeros(npairs, dtype=bool)
    tol = model.tol

    def interval(ta: float, tb: float):
        """Certify [ta, tb] by depth-first bisection, left half first: leaves are accepted in time
        order, so arming, the start of the watch and the first recontact are found in order."""
        stack = [(ta, tb)]
        while stack:
            a, b = stack.pop()
            sa, sb = evaluate(a), evaluate(b)
            h = b - a
            V = pair_speed(a, b)
            live = np.isnan(retired)
            armed_a = live & (~np.isnan(armed) | (sa.d >= arm))
            # a pair attached at t0 is departing until its clearance has decreased by more than d_tol
            # from its largest value since arming; its min is taken from then on (the separation itself
            # is not the min clearance); pairs clear at t0 are watched from t0. The running peak is of the
            # samples as first evaluated (lower bounds, so below the true peak) and a dip below it is
            # confirmed on an exact value at b: a lower bound also dips by its own slack (hull, margins).
            peak = np.maximum(runmax, first[a])
            start = live & np.isnan(watch) & armed_a & (first[b] < peak - d_tol)
            if (start & ~sb.exact).any():
                sb = make_exact(b, np.flatnonzero(start & ~sb.exact))
            start &= sb.d < peak - d_tol
            watch_a = live & (~np.isnan(watch) | start)
            lo_end = np.minimum(sa.d, sb.d)
            # min over [a, b] of max(d_a - V (t - a), d_b - V (b - t)), less the kernel tolerance
            L = np.where(np.abs(sa.d - sb.d) >= V * h, lo_end, 0.5 * (sa.d + sb.d - V * h)) - tol
            # the first contact may lie here: clear at a, no earlier contact known, not excluded
            need_verdict = armed_a & (L < req) & (sa.d >= req) & (a < rc_t)
            pm = np.minimum(pmin, np.where(watch_a, lo_end, np.inf))
            # the min of a pair far above the required clearance needs less absolute accuracy
            tol_min = np.maximum(d_tol, min_rel_tol * np.where(np.isfinite(pm), np.maximum(pm - req, 0.0), 0.0))
            # once a pair is in recontact its min (the depth) is not refined further
            need_min = watch_a & (L < pm - tol_min) & ~rc
            if (need_verdict.any() or need_min.any()) and h > t_tol and len(samples) < refine_budget:
                m = 0.5 * (a + b)
                evaluate(m)
                stack.append((m, b))
                stack.append((a, m))
                continue
            # accept the leaf [a, b]
            armed[armed_a & np.isnan(armed)] = a
            departing = armed_a & ~watch_a
            runmax[departing] = np.maximum(peak, first[b])[departing]
            newly = watch_a & np.isnan(watch)
            watch[newly] = a
            for t_s, d_s, use in ((a, sa.d, newly), (b, sb.d, watch_a)):
                better = use & (d_s < pmin)
                pmin[better], pmin_t[better] = d_s[better], t_s
            plb[watch_a] = np.minimum(plb[watch_a], L[watch_a])
            hit = armed_a & (sb.d < req)
            rc[hit] = True
            confirmed[hit] = True
            rc_t[hit] = np.minimum(rc_t[hit], b)
            if need_verdict.any():
                # not excluded within t_tol: a contact, no earlier than the left tent allows
                t_first = a + np.maximum(sa.d - req, 0.0) / np.maximum(V, 1e-300)
                rc[need_verdict] = True
                rc_t[need_verdict] = np.minimum(rc_t[need_verdict], t_first[need_verdict])

    def retire(t: float, st: State):
        if relative_acceleration is None or st.sector_v is None:
            return
        a = np.asarray(relative_acceleration, dtype=float)
        if abs(a[0]) > 1e-12 or abs(a[1]) > 1e-12:
            return  # the argument needs no radial acceleration
        Rv = np.eye(3) if st.vehicle_R is None else np.asarray(st.vehicle_R)
        x = (np.asarray(st.sector_p) - st.vehicle_p) @ Rv   # c.g. in the vehicle frame
        v = np.asarray(st.sector_v) @ Rv
        for k, p in enumerate(pairs):
            if not np.isnan(retired[k]):
                continue
            i = p.sector
            if p.other < 0:
                body = model.bodies[model._body_index[p.body]]
                rho = math.hypot(x[i, 0], x[i, 1])
                radial = (x[i, 0] * v[i, 0] + x[i, 1] * v[i, 1] >= 0.0) and rho - reach[i] >= body.max_radius + req
                below = (v[i, 2] <= 0.0 and a[2] <= 0.0) and x[i, 2] + reach[i] <= body.z_range[0] - req
                if radial or below:
                    retired[k] = t
            else:
                j = p.other
                dp, dv = x[j] - x[i], v[j] - v[i]
                if dp @ dv >= 0.0 and np.linalg.norm(dp) - reach[i] - reach[j] >= req:
                    retired[k] = t

    ta = float(t0)
    s0 = evaluate(ta)
    clear0 = s0.d >= req
    armed[clear0] = ta
    watch[clear0] = ta
    pmin[clear0], pmin_t[clear0], plb[clear0] = s0.d[clear0], ta, s0.d[clear0] - tol
    retire(ta, states[ta])
    reason = "t_end"
    while ta < t_end and np.isnan(retired).any():
        tb = min(ta + dt, float(t_end))
        interval(ta, tb)
        retire(tb, states[tb])
        ta = tb
    if not np.isnan(retired).any():
        reason = "all pairs out of reach"
    if len(samples) >= refine_budget:
        reason += f"; refinement budget of {refine_budget} evaluations exhausted (not certified between samples)"
    times = np.array(sorted(samples))
    # polish: the watched min of each pair from exact values. A sample's d is a lower bound (convex-hull
    # bound, elastic margin, geometry to far_tol above the band), so the samples are re-evaluated with the
    # exact deformed geometry, one pair at a time, in increasing order of d until the next lower bound is
    # within d_tol of the best exact value found (branch and bound over the samples): the reported min is
    # an exact sampled value within d_tol of the smallest one.
    all_t = np.array(sorted(samples))
    for k in range(npairs):
        if not np.isfinite(watch[k]) or rc[k]:
            continue
        end = retired[k] if np.isfinite(retired[k]) else np.inf
        ts = all_t[(all_t >= watch[k]) & (all_t <= end)]
        if not len(ts):
            continue
        lo = np.array([samples[t].d[k] for t in ts])
        best, best_t = np.inf, np.nan
        for n in np.argsort(lo):
            if lo[n] >= best - d_tol:
                break
            t = float(ts[n])
            if not samples[t].exact[k]:
                st = states[t]
                if sec_j[k] >= 0 and exact_mode == "exact" and st.modal_amplitudes is not None:
                    # two sectors: the banded bound first (no BVH refit of the deformed meshes)
                    rb = distances_at(st, elastic="bound", exact_pairs=True, only=(k,))
                    if rb.d[k] >= best - d_tol:
                        continue
                make_exact(t, [k])
            if samples[t].d[k] < best:
                best, best_t = samples[t].d[k], t
        if np.isfinite(best):
            pmin[k], pmin_t[k] = max(best, pmin[k]), best_t
    d = np.array([samples[t].d for t in times])
    ws = np.array([samples[t].witness_sector for t in times])
    wb = np.array([samples[t].witness_body for t in times])
    ex = np.array([samples[t].exact for t in times])
    never = np.isnan(watch)
    pmin[never] = np.nan
    plb[never] = np.nan
    rc_t[~rc] = np.nan
    return CertifiedClearance(model.pair_sector, model.pair_body, req, times, d, ws, wb, ex, armed, watch, retired,
                              pmin, pmin_t, plb, rc, rc_t, confirmed, ta, reason, len(samples),
                              time.perf_counter() - wall0)
