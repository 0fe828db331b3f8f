"""Fairing geometry: the surface of revolution, sector meshes, joint lines, mass properties, envelopes.

Conventions (DESIGN 2.1, 2.7): vehicle axis e_z from the fairing base (z = 0) to the nose; a surface
point at meridian arc length s and azimuth θ is (r(s) cos θ, r(s) sin θ, z(s)). Joints J1, J2, J3
lie at θ = 0°, 120°, 240° and run along the meridian from the base (s = 0) to the tip
(s = Profile.length); positions along a joint are the meridian arc length s. Sector S1 spans
θ ∈ [0°, 120°] (between J1 and J2), S2 [120°, 240°], S3 [240°, 360°].

The meridian is: cylinder (radius R, length Lc), aft cone (half-angle θ1) to the break radius rb,
forward cone (half-angle θ2) to the tangency with a spherical cap of radius rc, cap to the tip.
Everything here is plain NumPy in SI; `profile_from_case` is the only bridge from a Case.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from plfsep_mb.physics import topology
from plfsep_mb.physics.topology import (JOINT_ANGLES, JOINT_SECTORS, JOINTS, SECTOR_JOINTS,  # noqa: F401
                                         SECTOR_SPANS, SECTORS)


@dataclass(frozen=True)
class Profile:
    """Meridian of the fairing: straight segments and one circular cap arc, by arc length s (m).

    Segment k spans s_starts[k] .. s_breaks[k]. Line segments go from (r0, z0) with direction
    (dr/ds, dz/ds) = (sin-like, cos-like) components stored in `dirs`. The last segment is the cap
    arc: centre on the axis at z = cap_center_z, radius cap_radius, from polar angle psi0 (measured
    from +z) down to 0 at the tip.
    """

    radius: float               # R, cylinder radius (m)
    cylinder_length: float      # Lc (m)
    cone1_length: float         # axial length of the aft cone (m)
    cone2_length: float         # axial length of the forward cone (m)
    cap_radius: float           # rc (m)
    cone1_half_angle: float     # θ1 (rad)
    cone2_half_angle: float     # θ2 (rad)
    cone_break_radius: float    # rb (m)

    # -- derived, as properties so the dataclass stays a pure record of inputs
    @property
    def nose_length(self) -> float:
        """Axial length of the nose: cones + cap height rc (1 - sin θ2) (m)."""
        return self.cone1_length + self.cone2_length + self.cap_radius * (1.0 - math.sin(self.cone2_half_angle))

    @property
    def height(self) -> float:
        """Total height base → tip (m)."""
        return self.cylinder_length + self.nose_length

    @property
    def _nodes(self) -> np.ndarray:
        """(r, z) at the start of each segment and at the tip: base, cyl top, break, tangency, tip."""
        R, rb = self.radius, self.cone_break_radius
        rt = self.cap_radius * math.cos(self.cone2_half_angle)
        z1 = self.cylinder_length
        z2 = z1 + self.cone1_length
        z3 = z2 + self.cone2_length
        return np.array([[R, 0.0], [R, z1], [rb, z2], [rt, z3], [0.0, self.height]])

    @property
    def segment_lengths(self) -> np.ndarray:
        """Meridian lengths of [cylinder, aft cone, forward cone, cap] (m)."""
        n = self._nodes
        lines = np.hypot(np.diff(n[:4, 0]), np.diff(n[:4, 1]))
        cap = self.cap_radius * (math.pi / 2.0 - self.cone2_half_angle)  # rc * psi0
        return np.append(lines, cap)

    @property
    def s_breaks(self) -> np.ndarray:
        """Arc length at the end of each segment: [cylinder top, cone break, cap tangency, tip] (m)."""
        return np.cumsum(self.segment_lengths)

    @property
    def length(self) -> float:
        """Meridian arc length base → tip (m): the length of each joint."""
        return float(self.s_breaks[-1])

    @property
    def cap_center_z(self) -> float:
        return self.height - self.cap_radius

    def rz(self, s: np.ndarray | float) -> tuple[np.ndarray, np.ndarray]:
        """Radius and height (m) at meridian arc length s (m), vectorized."""
        s = np.clip(np.asarray(s, dtype=float), 0.0, self.length)
        nodes = self._nodes
        starts = np.concatenate([[0.0], self.s_breaks[:-1]])
        seg = np.clip(np.searchsorted(self.s_breaks, s, side="left"), 0, 3)
        r = np.empty_like(s)
        z = np.empty_like(s)
        line = seg < 3
        k = seg[line]
        seglen = self.segment_lengths[k]
        t = (s[line] - starts[k]) / seglen
        r[line] = nodes[k, 0] + t * (nodes[k + 1, 0] - nodes[k, 0])
        z[line] = nodes[k, 1] + t * (nodes[k + 1, 1] - nodes[k, 1])
        psi = (self.length - s[~line]) / self.cap_radius  # polar angle from the tip
        r[~line] = self.cap_radius * np.sin(psi)
        z[~line] = self.cap_center_z + self.cap_radius * np.cos(psi)
        return r, z

    def tangent(self, s: np.ndarray | float) -> tuple[np.ndarray, np.ndarray]:
        """Unit meridian tangent (dr/ds, dz/ds) at s, vectorized."""
        s = np.clip(np.asarray(s, dtype=float), 0.0, self.length)
        nodes = self._nodes
        seg = np.clip(np.searchsorted(self.s_breaks, s, side="left"), 0, 3)
        dr = np.empty_like(s)
        dz = np.empty_like(s)
        line = seg < 3
        k = seg[line]
        seglen = self.segment_lengths[k]
        dr[line] = (nodes[k + 1, 0] - nodes[k, 0]) / seglen
        dz[line] = (nodes[k + 1, 1] - nodes[k, 1]) / seglen
        psi = (self.length - s[~line]) / self.cap_radius
        dr[~line] = -np.cos(psi)
        dz[~line] = np.sin(psi)
        return dr, dz

    def s_at_height(self, z: np.ndarray | float) -> np.ndarray:
        """Meridian arc length (m) of the point at height z (m) above the base; z is monotonic in s."""
        z = np.asarray(z, dtype=float)
        if np.any(z < 0) or np.any(z > self.height):
            raise ValueError(f"height outside the fairing (0 .. {self.height:.3f} m): {z}")
        grid = np.linspace(0.0, self.length, 20001)
        _, zg = self.rz(grid)
        s0 = np.interp(z, zg, grid)
        # one Newton correction on the exact profile (dz/ds > 0 everywhere but at the tip)
        _, zs = self.rz(s0)
        _, dz = self.tangent(s0)
        return np.clip(s0 - (zs - z) / np.maximum(dz, 1e-3), 0.0, self.length)

    def surface_area(self) -> float:
        """Exact area of the full surface of revolution (m²): Pappus for lines, 2π rc h for the cap."""
        n = self._nodes
        area = 0.0
        for k in range(3):
            area += math.pi * (n[k, 0] + n[k + 1, 0]) * self.segment_lengths[k]
        cap_h = self.cap_radius * (1.0 - math.sin(self.cone2_half_angle))
        return area + 2.0 * math.pi * self.cap_radius * cap_h


def make_profile(length: float, diameter: float, cone1_half_angle: float, cone_break_radius: float,
                 cone2_half_angle: float, cap_radius: float) -> Profile:
    """Biconic + cap profile of total height `length` (m) on a cylinder of `diameter` (m)."""
    R = diameter / 2.0
    L1 = (R - cone_break_radius) / math.tan(cone1_half_angle)
    rt = cap_radius * math.cos(cone2_half_angle)
    L2 = (cone_break_radius - rt) / math.tan(cone2_half_angle)
    nose = L1 + L2 + cap_radius * (1.0 - math.sin(cone2_half_angle))
    Lc = length - nose
    if Lc <= 0:
        raise ValueError(f"fairing length {length:.3f} m is shorter than its nose ({nose:.3f} m)")
    return Profile(radius=R, cylinder_length=Lc, cone1_length=L1, cone2_length=L2, cap_radius=cap_radius,
                   cone1_half_angle=cone1_half_angle, cone2_half_angle=cone2_half_angle,
                   cone_break_radius=cone_break_radius)


def profile_from_case(case) -> Profile:
    """The fairing meridian of a validated Case."""
    f = case.fairing
    return make_profile(f.length, f.diameter, f.cone1_half_angle, f.cone_break_radius,
                        f.cone2_half_angle, f.cap_radius)


# ----------------------------------------------------------------------------------------------
# Positions along a joint


def meridian_grid(profile: Profile, n: int) -> np.ndarray:
    """n+1 arc lengths from base to tip (m), distributed over the segments in proportion to their
    length with every segment break on a node (so facets never straddle a kink)."""
    lengths = profile.segment_lengths
    counts = np.maximum(1, np.round(n * lengths / lengths.sum()).astype(int))
    while counts.sum() > n and counts.max() > 1:
        counts[np.argmax(counts / lengths)] -= 1
    while counts.sum() < n:
        counts[np.argmin(counts / lengths)] += 1
    starts = np.concatenate([[0.0], profile.s_breaks[:-1]])
    parts = [np.linspace(a, a + L, c, endpoint=False) for a, L, c in zip(starts, lengths, counts)]
    return np.concatenate(parts + [[profile.length]])


def cell_centers(profile: Profile, cells: int) -> np.ndarray:
    """Centres (m) of `cells` equal gas cells along a joint (`topology.cell_centers`)."""
    return topology.cell_centers(profile.length, cells)


def rivet_positions(profile: Profile, pitch: float) -> np.ndarray:
    """Rivet arc lengths (m) at `pitch`, centred on the joint (`topology.rivet_stations`)."""
    return topology.rivet_stations(profile.length, pitch)


def station_labels(heights: list[float] | np.ndarray) -> list[str]:
    """Station heights (m) → labels in whole inches ('0', '52', '437', '653')."""
    return [f"{round(h / 0.0254):d}" for h in heights]


def frame_heights(profile: Profile, spacing: float) -> np.ndarray:
    """Ring-frame heights (m): the base, every `spacing` on the cylinder, and each profile break
    below the cap (cylinder top, cone break, cap tangency)."""
    cyl = np.arange(0.0, profile.cylinder_length - 0.25 * spacing, spacing)
    _, zb = profile.rz(profile.s_breaks[:3])
    return np.unique(np.round(np.concatenate([cyl, zb]), 9))


# ----------------------------------------------------------------------------------------------
# Sector surface mesh and exact mass properties


def revolution_mesh(r: np.ndarray, z: np.ndarray, span: tuple[float, float], n_theta: int):
    """Triangle mesh (vertices (V,3), faces (F,3)) of the surface swept by the meridian nodes (r, z)
    over θ ∈ span, outward normals. A last node on the axis (r = 0) becomes a single apex vertex."""
    r = np.asarray(r, dtype=float)
    z = np.asarray(z, dtype=float)
    apex = r[-1] == 0.0
    rr, zz = (r[:-1], z[:-1]) if apex else (r, z)
    theta = np.linspace(span[0], span[1], n_theta + 1)
    ring = np.stack([rr[:, None] * np.cos(theta)[None, :], rr[:, None] * np.sin(theta)[None, :],
                     np.broadcast_to(zz[:, None], (len(rr), len(theta)))], axis=-1).reshape(-1, 3)
    m = n_theta + 1
    i, j = np.meshgrid(np.arange(len(rr) - 1), np.arange(n_theta), indexing="ij")
    a = (i * m + j).ravel()
    b, c = a + 1, a + m
    d = c + 1
    # (a, b, d): b at larger θ, d above → counter-clockwise seen from outside → outward normal
    faces = np.concatenate([np.stack([a, b, d], 1), np.stack([a, d, c], 1)])
    if not apex:
        return ring, faces
    vertices = np.vstack([ring, [[0.0, 0.0, z[-1]]]])
    last = (len(rr) - 1) * m + np.arange(n_theta)
    tip = np.full(n_theta, len(vertices) - 1)
    return vertices, np.concatenate([faces, np.stack([last, last + 1, tip], 1)])


def sector_mesh(profile: Profile, span: tuple[float, float], n_theta: int, n_s: int):
    """Triangle mesh of one sector on an (n_s+1) × (n_theta+1) grid in (s, θ), outward normals;
    the tip row collapses to a single vertex."""
    r, z = profile.rz(meridian_grid(profile, n_s))
    r[-1] = 0.0
    return revolution_mesh(r, z, span, n_theta)


@dataclass(frozen=True)
class MassProperties:
    """Rigid-body mass properties: mass (kg), c.g. (m, world), inertia about the c.g. (kg m², world axes)."""

    mass: float
    cg: np.ndarray
    inertia: np.ndarray

    def __add__(self, other: "MassProperties") -> "MassProperties":
        m = self.mass + other.mass
        cg = (self.mass * self.cg + other.mass * other.cg) / m
        return MassProperties(m, cg, _shift(self, cg) + _shift(other, cg))


def _shift(mp: MassProperties, point: np.ndarray) -> np.ndarray:
    """Inertia of mp about `point` (parallel-axis theorem)."""
    d = mp.cg - point
    return mp.inertia + mp.mass * (np.dot(d, d) * np.eye(3) - np.outer(d, d))


def _from_moments(mass: float, first: np.ndarray, second: np.ndarray) -> MassProperties:
    """Mass properties from mass, first moment ∫x dm and second moment ∫x xᵀ dm (about the origin)."""
    cg = first / mass
    second_cg = second - mass * np.outer(cg, cg)
    inertia = np.trace(second_cg) * np.eye(3) - second_cg  # I = ∫(|x|² 1 - x xᵀ) dm
    return MassProperties(mass, cg, inertia)


def shell_mass_properties(vertices: np.ndarray, faces: np.ndarray, areal_mass: float) -> MassProperties:
    """Thin shell of uniform areal mass (kg/m²), integrated exactly over each flat triangle:
    ∫x dA = A (a+b+c)/3, ∫x xᵀ dA = A/12 (Σ vᵢvᵢᵀ + (Σ vᵢ)(Σ vᵢ)ᵀ)."""
    tri = vertices[faces]                                   # (F, 3 vertices, 3)
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    ssum = tri.sum(axis=1)
    second = (np.einsum("f,fvi,fvj->ij", area, tri, tri) + np.einsum("f,fi,fj->ij", area, ssum, ssum)) / 12.0
    mass = areal_mass * area.sum()
    return _from_moments(mass, areal_mass * (area[:, None] * ssum).sum(0) / 3.0, areal_mass * second)


def polyline_mass_properties(points: np.ndarray, line_mass: float) -> MassProperties:
    """Uniform line mass (kg/m) along a polyline, exact per straight segment:
    ∫x x ᵀ dl = L [(p pᵀ + q qᵀ)/3 + (p qᵀ + q pᵀ)/6]."""
    p, q = points[:-1], points[1:]
    length = np.linalg.norm(q - p, axis=1)
    mass = line_mass * length.sum()
    first = line_mass * (length[:, None] * (p + q) / 2.0).sum(0)
    second = line_mass * (np.einsum("s,si,sj->ij", length, p, p) / 3.0 + np.einsum("s,si,sj->ij", length, q, q) / 3.0
                          + (np.einsum("s,si,sj->ij", length, p, q) + np.einsum("s,si,sj->ij", length, q, p)) / 6.0)
    return _from_moments(mass, first, second)


def joint_line(profile: Profile, theta: float, s: np.ndarray) -> np.ndarray:
    """Points (len(s), 3) of the joint line at azimuth θ."""
    r, z = profile.rz(s)
    return np.stack([r * math.cos(theta), r * math.sin(theta), z], axis=1)


def sector_mass_properties_from(profile: Profile, span: tuple[float, float], areal_mass: float,
                                rail_line_mass: float, frame_line_mass: float, frame_spacing: float,
                                n_theta: int = 96, n_s: int = 400,
                                base_frame_line_mass: float | None = None) -> MassProperties:
    """Sector = shell (areal mass) + one rail along each edge + ring-frame arcs at frame_heights;
    the base frame (z = 0) has its own line mass (default: frame_line_mass)."""
    v, f = sector_mesh(profile, span, n_theta, n_s)
    total = shell_mass_properties(v, f, areal_mass)
    s = meridian_grid(profile, n_s)
    if rail_line_mass > 0:
        for theta in span:
            total = total + polyline_mass_properties(joint_line(profile, theta, s), rail_line_mass)
    base = frame_line_mass if base_frame_line_mass is None else base_frame_line_mass
    theta = np.linspace(span[0], span[1], n_theta + 1)
    for zf in frame_heights(profile, frame_spacing):
        mu = base if zf == 0.0 else frame_line_mass
        if mu > 0:
            r, _ = profile.rz(profile.s_at_height(zf))
            pts = np.stack([r * np.cos(theta), r * np.sin(theta), np.full_like(theta, zf)], axis=1)
            total = total + polyline_mass_properties(pts, mu)
    return total


def sector_mass_properties(case, sector: str) -> MassProperties:
    """Mass properties of one sector of a validated Case (world axes, c.g. about which inertia is taken)."""
    f = case.fairing
    return sector_mass_properties_from(profile_from_case(case), SECTOR_SPANS[sector], f.areal_mass,
                                       f.rail_line_mass, f.frame_line_mass, f.frame_spacing,
                                       base_frame_line_mass=f.base_frame_line_mass)


def sector_axes(sector: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(e_r, e_t, e_z) of a sector: outward radial through the middle of its arc, e_t = e_z × e_r."""
    a, b = SECTOR_SPANS[sector]
    mid = 0.5 * (a + b)
    e_r = np.array([math.cos(mid), math.sin(mid), 0.0])
    e_z = np.array([0.0, 0.0, 1.0])
    return e_r, np.cross(e_z, e_r), e_z


# ----------------------------------------------------------------------------------------------
# Vehicle: payload dynamic envelope and booster as convex shapes


@dataclass(frozen=True)
class Envelope:
    """Payload dynamic envelope: cylinder radius `radius` from z = 0 to `cylinder_length`, then a cone
    frustum to `tip_radius` over `cone_length`. Booster: cylinder `booster_radius` from
    z = -booster_length to 0. All in the vehicle frame (m)."""

    radius: float
    cylinder_length: float
    cone_length: float
    tip_radius: float
    booster_radius: float
    booster_length: float

    def payload_points(self, n: int = 64) -> np.ndarray:
        """Vertices of the envelope's convex hull (3 rings of n points)."""
        t = np.linspace(0.0, 2.0 * math.pi, n, endpoint=False)
        rings = []
        for rr, zz in ((self.radius, 0.0), (self.radius, self.cylinder_length),
                       (self.tip_radius, self.cylinder_length + self.cone_length)):
            rings.append(np.stack([rr * np.cos(t), rr * np.sin(t), np.full_like(t, zz)], axis=1))
        return np.vstack(rings)

    def booster_points(self, n: int = 64) -> np.ndarray:
        t = np.linspace(0.0, 2.0 * math.pi, n, endpoint=False)
        return np.vstack([np.stack([self.booster_radius * np.cos(t), self.booster_radius * np.sin(t),
                                    np.full_like(t, zz)], axis=1) for zz in (-self.booster_length, 0.0)])


def envelope_from_case(case) -> Envelope:
    v = case.vehicle
    return Envelope(v.payload_envelope_diameter / 2, v.payload_envelope_cylinder_length,
                    v.payload_envelope_cone_length, v.payload_envelope_tip_diameter / 2,
                    v.booster_diameter / 2, v.booster_length)


def coal_convex(points: np.ndarray):
    """A coal.Convex (convex hull) of the given points, for distance queries."""
    import coal  # local: geometry is importable without coal for pure-geometry work

    vec = coal.StdVec_Vec3s()
    for p in np.asarray(points, dtype=float):
        vec.append(p)
    return coal.Convex.convexHull(vec, False, "")


def quads_to_triangles(faces: np.ndarray) -> np.ndarray:
    """Split quads (nf, 4) into triangles (2 nf, 3); triangles pass through."""
    faces = np.asarray(faces, dtype=int)
    if faces.shape[1] == 3:
        return faces
    return np.concatenate([faces[:, [0, 1, 2]], faces[:, [0, 2, 3]]])
