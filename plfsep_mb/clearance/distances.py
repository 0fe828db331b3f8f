"""Distance queries (tier 1, coal part): the immutable clearance model (sector meshes in their body
frames, the vehicle solids of revolution, the pairs) and the signed clearance of every pair at one
state, exact or a certified lower bound (DESIGN 2.6).

* sector vs payload / booster: the exact signed distance field of plfsep_mb.clearance.geometry on the
  (deformed) vertices; exact to model.tol (1e-6 m) below the refine band, to far_tol (1 mm, a certified
  lower bound) above it. With more than N_LOW_MODES (32) modes, u = Φ Q is evaluated on every vertex
  for the low modes only and in full only near the witness (`_partial_body_distance`): the same value.
* sector vs sector: coal, in tiers, each only while the previous bound is below the refine band
  (refine_factor × required clearance): the two sectors' convex hulls (coal.Convex GJK, ~5 µs; hull ⊇
  sector) less the largest elastic displacements; the banded bound (meridional bands, rigid BVHs and
  hulls built once, less the largest displacement within each band; skipped when the two deformed
  vertices nearest the pair's last exact witnesses are within the band: then so is the distance,
  and the bound would be too); the exact distance of the
  deformed meshes: from the joint strips alone when the rest of each sector is provably farther
  (`_strip_distance`: u = Φ Q on the strip rows and a refit of the strips only), else the whole
  BVHModelOBBRSS meshes (vertices replaced + refit, a few ms). The displacement bounds of the first
  two tiers come from the low modes (`_Deformation`), so u = Φ Q in full is computed (and cached per
  state) only for the whole-mesh tier. coal's mesh–mesh distance is 0 once
  the meshes intersect (it measures no depth). A pin.GeometryModel is not used: its computeDistances
  would run the slow BVH-vs-shape queries for every pair and cannot express the tiered bound.
* symmetry: when the three sectors are one mesh rotated by 120° about e_z (vertices, faces and mode
  shapes to round-off) and a state is symmetric to round-off, only sector 0's pairs (S1-payload,
  S1-booster, S1-S2) are computed, and every other pair gets its representative's value less the
  state's measured asymmetry δ (`_Symmetry`), a rigorous lower bound because a distance is
  1-Lipschitz in the positions of the points; states that are not symmetric are evaluated in full.
* vehicle solids: the exact field (default, `vehicle="exact"`) or coal (`vehicle="coal"`: the sector
  BVH against circumscribed and inscribed polygonal coal.Convex of each solid, `_CoalVehicle`),
  selectable; the coal path is slower and brackets the exact value by the polygon sagitta.

Frames: world = vehicle frame at t = 0, e_z from the fairing base to the nose; a sector point x (body
frame, origin at the c.g.) with elastic displacement u (body frame) is at p + R (x + u).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple, Sequence

import numpy as np
from numba import njit

from plfsep_mb.clearance.bounds import elastic_bound, modal_displacement
from plfsep_mb.clearance.geometry import (RevolutionBody, _plane_lb, booster_body, mesh_revolution_distance,
                                          payload_body, revolution_sd)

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
                 n_bands: int = 8, symmetry: bool = True, vehicle: str = "exact", n_sides: int = 512,
                 mode_norms2: Sequence[np.ndarray] | None = None):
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
            # read-only views, not copies (3 × 16 MB on the default mesh): the caller keeps them unchanged
            modes = tuple(_read_only(np.asarray(m, dtype=float)) for m in modes)
            for name, v, m in zip(self.sector_names, self.vertices, modes):
                if m.shape[:2] != v.shape:
                    raise ValueError(f"sector {name}: modes must be (V, 3, nmodes) at its {len(v)} vertices")
            #: Σ_i φ_k,i(v)² (V, m) per sector (given by the caller, or computed on first use)
            self._norms2 = _PerSector(len(modes), lambda i: _frozen(np.einsum("vim,vim->vm", modes[i], modes[i]))
                                      if mode_norms2 is None else _frozen(mode_norms2[i]))
            self.phi_max = _PerSector(len(modes), lambda i: _frozen(np.sqrt(self._norms2[i].max(axis=0))))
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
        # (each made on first use: a symmetric case measures sector 0's pairs only)
        self._bvh = _PerSector(ns, lambda i: _bvh(self.vertices[i], self.faces[i]))
        # hulls only where a sector–sector pair needs them, and never of a flat point set (qhull crashes)
        in_pair = {q.sector for q in self.pairs if q.other >= 0} | {q.other for q in self.pairs if q.other >= 0}
        self._hull = _PerSector(ns, lambda i: _convex(self.vertices[i]) if i in in_pair and _solid(self.vertices[i])
                                else None)
        #: meridional bands of the sectors in a pair, for the banded bound (banded_bound)
        self._bands = _PerSector(ns, lambda i: _mesh_bands(self.vertices[i], self.faces[i], n_bands)
                                 if i in in_pair else ())
        self._band_phi = _PerSector(ns, lambda i: _band_phi(self._bands[i], self._norms2[i])
                                    if modes is not None and self._bands[i] else None)
        # workspace (Pinocchio's Data): BVHs whose vertices are replaced by the deformed ones
        self._scratch = [None] * ns
        #: joint strips of the sector–sector pairs, made at their first exact query (_JointStrips)
        self._strips = {}
        self._scratch_strip = {}
        #: per sector–sector pair (i, j): the vertices nearest the witnesses of its last exact distance
        self._witness_vertices = {}
        self._modal_cache = [dict() for _ in range(ns)]
        #: per sector: the mode split of the partial evaluation (_partial_body_distance), or None
        self._split = _PerSector(ns, lambda i: _mode_split(modes[i], self._norms2[i]) if modes is not None else None)
        self._coal = coal
        if vehicle not in ("exact", "coal"):
            raise ValueError(f"vehicle must be 'exact' or 'coal', got {vehicle!r}")
        #: sector–body distances: the exact field ('exact') or coal polygons ('coal', _CoalVehicle)
        self.vehicle = vehicle
        self._coal_vehicle = {b.name: _CoalVehicle(b, n_sides) for b in self.bodies} if vehicle == "coal" else None
        #: the 3-fold symmetry of the sectors if the meshes have it (None: every pair is evaluated)
        self.symmetry = _Symmetry.of(self) if symmetry else None
        #: work counters (load-independent cost): 'modal' evaluations u = Φ Q of one sector,
        #: 'body' sector–body kernel calls, 'refit' deformed-BVH refits, 'ss' sector–sector pairs,
        #: 'strip' joint-strip distances (_strip_distance: refits of the strips only)
        self.counters = {"modal": 0, "body": 0, "refit": 0, "ss": 0, "strip": 0}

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


class _PerSector:
    """A per-sector tuple whose item i is make(i), made on first use and kept."""

    def __init__(self, n: int, make):
        self._make, self._items = make, [None] * n
        self._made = [False] * n

    def __getitem__(self, i: int):
        if not self._made[i]:
            self._items[i], self._made[i] = self._make(i), True
        return self._items[i]

    def __len__(self) -> int:
        return len(self._items)

    def __iter__(self):
        return (self[i] for i in range(len(self)))


def _read_only(a: np.ndarray) -> np.ndarray:
    v = a.view()
    v.setflags(write=False)
    return v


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
    max |u|, sector–sector: the banded bound; an explicit vertex_displacement is still used as given
    for sector–body pairs); 'amplitude': as 'bound' with margins from the modal amplitudes alone, no
    evaluation of u (max |u| over a vertex set ≤ Σ_k |Q_k| max_set |φ_k|, _ModalBound); 'off':
    flexibility ignored.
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
    if elastic not in ("auto", "exact", "bound", "amplitude", "off"):
        raise ValueError(f"elastic must be 'auto', 'exact', 'bound', 'amplitude' or 'off', got {elastic!r}")
    amplitude = elastic == "amplitude"
    if amplitude:
        elastic = "bound"
    todo = range(len(model.pairs)) if only is None else sorted(set(int(k) for k in only))
    sym = model.symmetry
    delta = None
    if sym is not None and vehicle_R is None:
        delta = sym.asymmetry(sector_R, sector_p, vehicle_p, vertex_displacement,
                              None if elastic == "off" else modal_amplitudes)
        if delta is not None:
            todo = sorted({sym.rep[k] for k in todo})
    used = {s for k in todo for s in (model.pairs[k].sector, model.pairs[k].other) if s >= 0}
    disp, partial = _elastic_state(model, used, vertex_displacement, modal_amplitudes, elastic, amplitude)
    pose = _Pose(sector_R, sector_p, vehicle_p, Rv)
    bounded = elastic == "bound" and vertex_displacement is None
    npairs = len(model.pairs)
    out = PairDistances(np.full(npairs, np.nan), np.full((npairs, 3), np.nan), np.full((npairs, 3), np.nan),
                        np.zeros(npairs, dtype=bool), np.zeros(npairs))
    for k in todo:
        if model.pairs[k].other < 0:
            _body_pair(model, k, pose, disp, partial, bounded, far, out)
        else:
            image = None
            if delta is not None and (model.pairs[k].sector, model.pairs[k].other) == (0, 1):
                # a symmetric state: S2 is within δ_2 of the image G S1, whose deformed mesh is S1's
                # (one u = Φ Q and one refit instead of two for the last tier)
                image = (sym.G[1] @ sector_R[0], sym.G[1] @ sector_p[0], float(delta[1]))
            _sector_pair(model, k, pose, disp, math.inf if exact_pairs else model.refine_band, elastic, image, out)
    if delta is not None:
        sym.fill(*out, delta, [k for k in range(npairs) if sym.rep[k] in todo], model.tol)
    return out


class _Pose(NamedTuple):
    """Sector poses (body → world R (ns, 3, 3), c.g. p (ns, 3)) and the vehicle's (p (3,), R (3, 3))."""

    R: np.ndarray
    p: np.ndarray
    vehicle_p: np.ndarray
    vehicle_R: np.ndarray

    def body_to_vehicle(self, i: int):
        """(M, c): a body-frame point x of sector i is at x M + c in the vehicle frame."""
        return self.R[i].T @ self.vehicle_R, (self.p[i] - self.vehicle_p) @ self.vehicle_R

    def to_world(self, xv: np.ndarray) -> np.ndarray:
        return xv @ self.vehicle_R.T + self.vehicle_p


def _elastic_state(model, used, vertex_displacement, modal_amplitudes, elastic, amplitude):
    """Per sector: the elastic displacement of the vertices (body frame; None if rigid, or a
    _Deformation / _ModalBound standing for it), and, for the sectors whose sector–body pairs use the
    partial evaluation (_partial_body_distance), their amplitudes {i: q}."""
    ns = len(model.sector_names)
    disp: list = [None] * ns
    partial: dict[int, np.ndarray] = {}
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
            if amplitude:
                # margins from the amplitudes only, without evaluating u = Φ Q (_ModalBound)
                disp[i] = _ModalBound(model.phi_max[i], model._band_phi[i], np.asarray(modal_amplitudes[i], dtype=float))
            elif model._split[i] is not None:
                # u = Φ Q only as far as a query needs it: the partial evaluation for sector–body
                # pairs, low-mode bounds then the full u for sector–sector pairs (_Deformation)
                q = np.asarray(modal_amplitudes[i], dtype=float)
                if elastic != "bound":
                    partial[i] = q
                disp[i] = _Deformation(model, i, q)
            else:
                disp[i] = _modal_displacement_cached(model, i, modal_amplitudes[i])
    return disp, partial


def _body_pair(model, k, pose: _Pose, disp, partial, bounded, far, out: PairDistances) -> None:
    """Pair k (sector–payload or sector–booster) into out: the deformed sector (the partial evaluation,
    or the displaced vertices), or the rigid one less max |u| when bounded; exact to model.tol below
    the refine band, to far above it."""
    i = model.pairs[k].sector
    body = model.bodies[model._body_index[model.pairs[k].body]]
    M, c = pose.body_to_vehicle(i)
    if model.vehicle == "coal":
        u = disp[i].full() if isinstance(disp[i], _Deformation) else disp[i]
        if i in partial:
            u = _modal_displacement_cached(model, i, partial[i])
        lo, hi, w_m, w_b = model._coal_vehicle[body.name].distance(
            model, _deformed_bvh(model, i, None if bounded else u), M.T, c)
    elif i in partial:
        lo, hi, w_m, w_b = _partial_body_distance(model, i, body, partial[i], M, c, far)
    else:
        u = None if bounded or disp[i] is None else disp[i]
        X = (model.vertices[i] if u is None else model.vertices[i] + u) @ M + c
        lo, hi, w_m, w_b = mesh_revolution_distance(body, X, model.faces[i], model.tol, far, model.refine_band)
    model.counters["body"] += 1
    m = _umax(disp[i]) if bounded else 0.0
    out.d[k], out.margin[k], out.exact[k] = lo - m, m, m == 0.0 and lo >= hi - model.tol
    out.witness_sector[k], out.witness_body[k] = pose.to_world(w_m), pose.to_world(w_b)


def _sector_pair(model, k, pose: _Pose, disp, band, elastic, image, out: PairDistances) -> None:
    """Pair k (two sectors) into out, by _sector_sector; image (R, p, δ): the symmetry image of S1
    stands in for S2, and δ is subtracted from an exact value."""
    i, j = model.pairs[k].sector, model.pairs[k].other
    d, w_i, w_j, exact, margin = _sector_sector(model, i, j, pose.R, pose.p, disp, band, elastic, image=image)
    if image is not None and exact:
        d -= image[2]
        exact = image[2] <= model.symmetry.sym_tol
    out.d[k], out.witness_sector[k], out.witness_body[k], out.exact[k], out.margin[k] = d, w_i, w_j, exact, margin
    model.counters["ss"] += 1


class _CoalVehicle:
    """The coal path of a vehicle solid of revolution (DESIGN 2.6: the sector BVH against coal
    shapes): two coal.Convex polyhedra of n_sides per meridian vertex, circumscribed (apothem ρ: each
    cross-section is the n-gon around the circle, so the hull contains the solid) and inscribed
    (corners on the circles: contained in the convex solid). The distance to the solid is between
    the two, which differ by at most the sagitta ρ_max (1/cos(π/n) - 1) (0.048 mm for the 2.54 m
    radius at n = 512). coal's BVH–convex distance is ≥ 0 (0 once they intersect: no depth), so
    penetrations read 0: the exact field (the default) is the one that measures depth."""

    def __init__(self, body: RevolutionBody, n_sides: int):
        from plfsep_mb.physics.geometry import coal_convex

        ang = 2.0 * math.pi * (np.arange(n_sides) + 0.5) / n_sides
        ring = np.stack([np.cos(ang), np.sin(ang)], axis=1)

        def solid(scale):
            pts = [np.column_stack([rho * scale * ring, np.full(n_sides, z)]) if rho > 0 else np.array([[0.0, 0.0, z]])
                   for rho, z in body.chain]
            return coal_convex(np.vstack(pts))

        self.sagitta = body.max_radius * (1.0 / math.cos(math.pi / n_sides) - 1.0)
        self.outer = solid(1.0 / math.cos(math.pi / n_sides))
        self.inner = solid(1.0)

    def distance(self, model, bvh, R, p):
        """(lo, hi, witness on the sector, witness on the body), vehicle frame (m): the sector BVH at
        pose (R, p) in the vehicle frame against the circumscribed (lo) and inscribed (hi) polyhedra."""
        coal = model._coal
        req = coal.DistanceRequest()
        tf = coal.Transform3s(np.asarray(R), np.asarray(p))
        one = coal.Transform3s()
        res_o, res_i = coal.DistanceResult(), coal.DistanceResult()
        lo = coal.distance(bvh, tf, self.outer, one, req, res_o)
        hi = coal.distance(bvh, tf, self.inner, one, req, res_i)
        model.counters["body"] += 1
        return (max(lo, 0.0), max(hi, 0.0), np.array(res_i.getNearestPoint1()), np.array(res_i.getNearestPoint2()))


def _rz(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


class _Symmetry:
    """3-fold symmetry of a model: sector k is sector 0 rotated by G_k = R_z(2πk/3 · sense) (body-frame
    vertices ε_X and mode shapes ε_Φ,j per mode off by round-off, faces identical), the vehicle solids
    are of revolution about e_z, and the pairs are the full set (3 per body, the 3 sector–sector pairs).

    At a state, δ_k bounds |x_k - G_k x_0| over corresponding (deformed) points x = p + R (X + u):
      δ_k = |p_k - G_k p_0| + ‖R_k - G_k R_0 G_kᵀ‖_F (r_max + |u_k|) + ε_X + |u_k - G_k u_0|_max,
      |u_k - G_k u_0| ≤ Σ_j φmax_j |Q_k,j - Q_0,j| + Σ_j ε_Φ,j |Q_0,j|  (modal),  |u_k| ≤ Σ_j φmax_j |Q_k,j|,
    and the vehicle reference point off the axis adds 2 |p_veh,⊥| (the solids are then G_k-rotated
    about a parallel axis). A distance is 1-Lipschitz in each point, so
      d(S_k, body) ≥ d(S_0, body) - δ_k,   d(S_i, S_j) ≥ d(S_0, S_1) - 2 (δ_1 + δ_2)
    (the pair (i, j) is the G image of (0, 1) with each end off by at most δ_i + δ_j ≤ δ_1 + δ_2,
    counting the chain |x_2 - G x_1| ≤ δ_2 + δ_1), whatever δ: the copies are lower bounds. The representative S1–S2 pair's last tier (the
    deformed meshes) measures S1 against its own image G S1, within δ_1 of S2, and subtracts δ_1: one
    u = Φ Q and one BVH refit instead of two. Used only where every δ ≤ sym_tol (1e-8 m, a
    hundredth of the kernel tolerance: the built-in symmetric cases measure 1e-10 m (titan4-flight,
    -flight-env, -force-margin) and 3e-9 m (titan4-single-detonator, whose charges fire from the
    base only)); a copy of an exact value is flagged exact: within tol + 2δ ≤ 1.02 tol of the
    distance (the flag steers the accuracy of reported minima; every value is a lower bound)."""

    sym_tol = 1e-8

    def __init__(self, G, eps_x, eps_phi, rep, shift, swap):
        self.G, self.eps_x, self.eps_phi = G, eps_x, eps_phi
        self.rep, self.shift, self.swap = rep, shift, swap
        self.phi_max = None
        self.r_max = None

    @classmethod
    def of(cls, model) -> "_Symmetry | None":
        if len(model.sector_names) != 3 or any(len(f) != len(model.faces[0]) or np.any(f != model.faces[0])
                                               for f in model.faces[1:]):
            return None
        ns = 3
        full = {(p.sector, p.body if p.other < 0 else p.other) for p in model.pairs}
        want = {(i, b.name) for i in range(ns) for b in model.bodies}
        ss = {(i, j) for i in range(ns) for j in range(i + 1, ns)}
        if full != want | ss and full != want:
            return None
        X0 = model.vertices[0]
        for sense in (1.0, -1.0):
            G = [_rz(sense * 2.0 * math.pi * k / 3.0) for k in range(ns)]
            eps_x = np.array([float(np.abs(model.vertices[k] - X0 @ G[k].T).max()) for k in range(ns)])
            if eps_x.max() <= 1e-3 * cls.sym_tol:
                break
        else:
            return None
        eps_phi = None
        if model.modes is not None:
            if any(m.shape != model.modes[0].shape for m in model.modes):
                return None
            eps_phi = np.zeros((ns, model.modes[0].shape[-1]))
            for k in range(1, ns):
                _rotated_mode_error(model.modes[k], model.modes[0], G[k], eps_phi[k])
        index = {(p.sector, p.body if p.other < 0 else p.other): k for k, p in enumerate(model.pairs)}
        rep, shift, swap = [], [], []
        for p in model.pairs:
            if p.other < 0:
                rep.append(index[(0, p.body)]), shift.append(p.sector), swap.append(False)
            else:
                # (i, i+1 mod 3) is G_i (0, 1); (0, 2) is G_2 (0, 1) with the ends swapped
                i, j = p.sector, p.other
                fwd = (j - i) % 3 == 1
                rep.append(index[(0, 1)]), shift.append(i if fwd else j), swap.append(not fwd)
        sym = cls(np.array(G), eps_x, eps_phi, np.array(rep), np.array(shift), np.array(swap))
        sym.phi_max = model.phi_max
        sym.r_max = model.r_max
        sym.ss_rep = index.get((0, 1), -1)
        return sym

    def asymmetry(self, sector_R, sector_p, vehicle_p, vertex_displacement, modal_amplitudes):
        """δ (3,) per sector (m, class docstring), or None if any δ exceeds sym_tol."""
        G = self.G
        delta = np.zeros(3)
        off_axis = 2.0 * math.hypot(vehicle_p[0], vehicle_p[1])
        for k in (1, 2):
            dp = float(np.linalg.norm(sector_p[k] - G[k] @ sector_p[0]))
            dR = float(np.linalg.norm(sector_R[k] - G[k] @ sector_R[0] @ G[k].T))
            if vertex_displacement is not None and (vertex_displacement[0] is not None
                                                    or vertex_displacement[k] is not None):
                if vertex_displacement[0] is None or vertex_displacement[k] is None:
                    return None
                u0, uk = np.asarray(vertex_displacement[0]), np.asarray(vertex_displacement[k])
                du = float(np.sqrt(((uk - u0 @ G[k].T) ** 2).sum(1)).max())
                uk_max = float(np.sqrt((uk * uk).sum(1)).max())
            elif modal_amplitudes is not None and self.phi_max is not None:
                Q0, Qk = np.abs(modal_amplitudes[0]), np.asarray(modal_amplitudes[k])
                du = float(self.phi_max[k] @ np.abs(Qk - modal_amplitudes[0]) + self.eps_phi[k] @ Q0)
                uk_max = float(self.phi_max[k] @ np.abs(Qk))
            else:
                du, uk_max = 0.0, 0.0
            delta[k] = dp + dR * (self.r_max[k] + uk_max) + self.eps_x[k] + du + off_axis
        return delta if delta.max() <= self.sym_tol else None

    def fill(self, d, ws, wb, exact, margin, delta, ks, tol) -> None:
        """Pairs ks from their representatives (already computed), less δ; witnesses rotated by G."""
        for k in ks:
            r, s = self.rep[k], self.shift[k]
            if r == k:
                continue
            dk = 2.0 * (delta[1] + delta[2]) if r == self.ss_rep else delta[s]
            d[k], margin[k], exact[k] = d[r] - dk, margin[r], exact[r] and dk <= 2 * self.sym_tol
            a, b = self.G[s] @ ws[r], self.G[s] @ wb[r]
            ws[k], wb[k] = (b, a) if self.swap[k] else (a, b)


@njit(cache=True, error_model="numpy")
def _rotated_mode_error(modes_k, modes_0, G, out):
    """out[m] = max_v |φ_k,m(v) - G φ_0,m(v)| (m) of mode shapes (V, 3, m), in one pass."""
    for v in range(modes_k.shape[0]):
        for m in range(modes_k.shape[2]):
            s = 0.0
            for a in range(3):
                d = modes_k[v, a, m] - (G[a, 0] * modes_0[v, 0, m] + G[a, 1] * modes_0[v, 1, m] + G[a, 2] * modes_0[v, 2, m])
                s += d * d
            out[m] = max(out[m], math.sqrt(s))


def _sector_sector(model, i, j, sector_R, sector_p, disp, band, elastic, image=None):
    """Sector i vs sector j (deformed by disp[i], disp[j] or rigid): the convex-hull bound, the banded
    bound, and the exact (deformed) BVH distance, each only while the previous one is below the band.
    image = (R, p, δ): the last tier measures sector i against its own deformed mesh at pose (R, p)
    (the symmetry image standing in for j, within δ of it; the caller subtracts δ).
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
    # the banded bound (a lower bound of the distance) is below the band, and so not needed, when two
    # vertices are: those nearest the pair's last witnesses (the push phase's attached and separating
    # pairs skip it)
    if elastic == "bound" or (flexible and math.isfinite(band)
                              and not _witness_upper_bound(model, i, j, sector_R, sector_p, disp) < band - SKIP_MARGIN):
        # adjacent sectors' hulls overlap, and a BVH refit of the deformed meshes costs several times
        # the banded bound (the vibrating nose does not widen the margin at the base)
        d_b, w_i, w_j, m = banded_bound(model, i, j, tf_i, tf_j, disp[i], disp[j],
                                        stop=-math.inf if elastic == "bound" else band)
        if elastic == "bound" or d_b >= band:
            return d_b, w_i, w_j, not flexible, m
    if image is not None:
        tf_j = coal.Transform3s(image[0], image[1])
    exact = _strip_distance(model, i, j, tf_i, tf_j, disp, image)
    if exact is None:
        res.clear()
        bvh_i = _deformed_bvh(model, i, disp[i])
        bvh_j = bvh_i if image is not None else _deformed_bvh(model, j, disp[j])
        dist = coal.distance(bvh_i, tf_i, bvh_j, tf_j, req, res)
        exact = dist, np.array(res.getNearestPoint1()), np.array(res.getNearestPoint2()), True, 0.0
    # (the image stands for j: it is sector i's mesh, whose vertices are j's rotated, in the same order)
    model._witness_vertices[(i, j)] = (_nearest_vertex(model, i, tf_i, exact[1]),
                                       _nearest_vertex(model, i if image is not None else j, tf_j, exact[2]))
    return exact


#: how far (m) below the band the witness upper bound must be for the banded bound to be skipped
#: (the bounds' round-off is ~1e-12 m)
SKIP_MARGIN = 1e-9


def _nearest_vertex(model, i: int, tf, w: np.ndarray) -> int:
    """The vertex of sector i's rigid mesh nearest the world point w, with sector i at the pose tf."""
    X = tf.getRotation().T @ (np.asarray(w) - tf.getTranslation())
    return int(np.argmin(((model.vertices[i] - X) ** 2).sum(axis=1)))


def _witness_upper_bound(model, i, j, sector_R, sector_p, disp) -> float:
    """The distance (m) between the deformed vertices of sectors i and j kept from the pair's last
    exact distance: vertices are points of the meshes, so it bounds their distance from above; ∞
    before the first exact distance, or when only a bound of the displacement is known."""
    kept = model._witness_vertices.get((i, j))
    if kept is None:
        return math.inf
    x = []
    for s, v in ((i, kept[0]), (j, kept[1])):
        u = disp[s]
        if isinstance(u, _ModalBound):
            return math.inf
        if isinstance(u, _Deformation):
            u = u.vertex(v)
        elif u is not None:
            u = u[v]
        X = model.vertices[s][v] if u is None else model.vertices[s][v] + u
        x.append(sector_R[s] @ X + sector_p[s])
    return float(np.linalg.norm(x[0] - x[1]))


#: vertices of a sector within this distance (m) of the other sector at the first exact query form
#: its joint strip (_JointStrips); a wider strip costs more, a narrower one fails the rest bound sooner
STRIP_WIDTH = 0.3


class _Side(NamedTuple):
    """One sector's side of a joint strip: the strip's vertex ids (n,), its faces in local ids, its
    rigid BVH (replaced by the deformed strip per state), and the rest of the mesh (the faces with no
    strip vertex): its vertex ids and the convex hull of their rigid positions."""

    rows: np.ndarray
    faces: np.ndarray
    bvh: object
    rest_rows: np.ndarray
    rest_hull: object
    #: the strip's rows of the mode shapes (3 n, m), contiguous (one BLAS product per state), or None
    modes: np.ndarray | None = None


class _JointStrips(NamedTuple):
    """The joint strips of a sector pair (a: sector i, b: sector j or, for the symmetry image, sector i
    again at the image pose)."""

    a: _Side
    b: _Side


def _near(X: np.ndarray, Y: np.ndarray, r: float, chunk: int = 256) -> np.ndarray:
    """(len(X),) True where a point of X lies within r of a point of Y (to round-off: the strip is a
    choice, the rest bound of _strip_distance proves its use), in chunks of a BLAS product: a strip is
    made once or twice per run, and this spares the check the import of scipy.spatial (0.3 s)."""
    out = np.zeros(len(X), dtype=bool)
    lo, hi = Y.min(axis=0) - r, Y.max(axis=0) + r
    cand = np.flatnonzero(((X >= lo) & (X <= hi)).all(axis=1))
    c = Y.mean(axis=0)              # |x - y|² = |x|² + |y|² - 2 x·y about a centre (less cancellation)
    Yc = Y - c
    y2 = (Yc * Yc).sum(axis=1)
    for n in range(0, len(cand), chunk):
        idx = cand[n:n + chunk]
        Xc = X[idx] - c
        d2 = (Xc * Xc).sum(axis=1)[:, None] + y2[None, :] - 2.0 * (Xc @ Yc.T)
        out[idx] = (d2 <= r * r).any(axis=1)
    return out


def _joint_side(model, i: int, X_self: np.ndarray, X_other: np.ndarray) -> _Side | None:
    """Sector i's strip: the vertices within STRIP_WIDTH of the other sector's vertices (world X),
    and every face touching them; None if the strip or the rest is empty or flat."""
    near = _near(X_self, X_other, STRIP_WIDTH)
    F = model.faces[i]
    in_strip = near[F].any(axis=1)
    rest_rows = np.unique(F[~in_strip])
    if not in_strip.any() or not len(rest_rows) or not _solid(model.vertices[i][rest_rows]):
        return None
    rows, local = np.unique(F[in_strip], return_inverse=True)
    modes = None if model.modes is None else _frozen(model.modes[i][rows].reshape(3 * len(rows), -1))
    return _Side(_frozen(rows), _frozen(local.reshape(-1, 3)), _bvh(model.vertices[i][rows], local.reshape(-1, 3)),
                 _frozen(rest_rows), _convex(model.vertices[i][rest_rows]), modes)


def _joint_strips(model, i, j, tf_i, tf_j, image, renew=False) -> _JointStrips | None:
    """The strips of the pair (i, j), made from the poses of its first exact query (or again, renew)."""
    key = (i, j, image is not None)
    if key not in model._strips or renew:
        k = i if image is not None else j
        Xi = model.vertices[i] @ tf_i.getRotation().T + tf_i.getTranslation()
        Xk = model.vertices[k] @ tf_j.getRotation().T + tf_j.getTranslation()
        a, b = _joint_side(model, i, Xi, Xk), _joint_side(model, k, Xk, Xi)
        if a is not None and b is not None or not renew:   # a failed renewal keeps the strips it had
            model._strips[key] = None if a is None or b is None else _JointStrips(a, b)
            for side in "ab":
                model._scratch_strip.pop(key + (side,), None)
    return model._strips[key]


def _strip_distance(model, i, j, tf_i, tf_j, disp, image, renew=True):
    """The exact distance of deformed sectors i and j from their joint strips alone, or None.

    A sector is its strip S (the faces touching a vertex near the other sector) and the rest R, so
      d(A, B) ≥ min(d(S_A, S_B), d(A, R_B), d(R_A, B)),
    and d(R_A, B) ≥ d(hull R_A, hull B) - m(R_A) - m(B) (rigid hulls; a deformed point lies within the
    largest displacement m of its rigid triangle, bounded per vertex by _vertex_umax). When both rest
    bounds are at least d(S_A, S_B) (the strips' deformed BVHs: u = Φ q on the strip rows only),
    d(A, B) = d(S_A, S_B): it is also an upper bound (S ⊂ A). Otherwise None (the caller measures the
    whole meshes), after one retry with strips made afresh at this pose if a rigid rest hull is within
    STRIP_WIDTH / 2 of the other sector (the strips were made where the joint was open: a sector pair
    first measured exactly at a later time). image: as in _sector_sector (B is sector i's mesh at the
    image pose)."""
    coal = model._coal
    k = i if image is not None else j
    if model._hull[i] is None or model._hull[k] is None:
        return None
    strips = _joint_strips(model, i, j, tf_i, tf_j, image)
    if strips is None:
        return None
    req, res = coal.DistanceRequest(), coal.DistanceResult()
    n_a, n_b = _vertex_umax(disp[i], len(model.vertices[i])), _vertex_umax(disp[k], len(model.vertices[k]))
    h_a = coal.distance(strips.a.rest_hull, tf_i, model._hull[k], tf_j, req, res)
    res.clear()
    h_b = coal.distance(model._hull[i], tf_i, strips.b.rest_hull, tf_j, req, res)
    res.clear()
    rest = min(h_a - n_a[strips.a.rest_rows].max() - n_b.max(), h_b - n_a.max() - n_b[strips.b.rest_rows].max())
    tag = (i, j, image is not None)
    d = coal.distance(_deformed_strip(model, tag + ("a",), i, strips.a, disp[i]), tf_i,
                      _deformed_strip(model, tag + ("b",), k, strips.b, disp[k]), tf_j, req, res)
    model.counters["strip"] += 1
    if d <= rest:
        return d, np.array(res.getNearestPoint1()), np.array(res.getNearestPoint2()), True, 0.0
    if renew and min(h_a, h_b) < 0.5 * STRIP_WIDTH:
        _joint_strips(model, i, j, tf_i, tf_j, image, renew=True)
        return _strip_distance(model, i, j, tf_i, tf_j, disp, image, renew=False)
    return None


def _vertex_umax(u, n: int) -> np.ndarray:
    """Bound (m) of the displacement at every vertex (n,): |u|, or the low-mode bound (_Deformation)."""
    if u is None:
        return np.zeros(n)
    if isinstance(u, _Deformation):
        return u.norms()
    if isinstance(u, _ModalBound):
        raise TypeError("per-vertex bounds need the displacement, not only its amplitudes")
    return np.sqrt((u * u).sum(1))


def _deformed_strip(model, key, i, side: _Side, u):
    """The strip BVH of sector i with vertices x + u on its rows (replaced in place, then refit)."""
    if u is None:
        return side.bvh
    tag = u.q.tobytes() if isinstance(u, _Deformation) else id(u)
    if model._scratch_strip.get(key) == tag:
        return side.bvh
    if isinstance(u, _Deformation):
        X = model.vertices[i][side.rows] + (side.modes @ u.q).reshape(-1, 3)
        model.counters["modal"] += len(side.rows) / len(model.vertices[i])
    elif isinstance(u, _ModalBound):
        raise TypeError("a strip BVH needs the displacement, not only its bound")
    else:
        X = model.vertices[i][side.rows] + u[side.rows]
    vec = model._coal.StdVec_Vec3s()
    vec.extend(list(X))
    side.bvh.beginReplaceModel()
    side.bvh.replaceSubModel(vec)
    side.bvh.endReplaceModel(True, True)
    model._scratch_strip[key] = tag
    return side.bvh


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


class _ModalBound(NamedTuple):
    """The elastic state of a sector known only by its modal amplitudes q (elastic='bound'): the
    displacement of any point of a vertex set is at most Σ_k |q_k| max_(v in set) |φ_k(v)| (triangle
    inequality; one mode: exactly max |u|). phi_max (nmodes,) over the sector, band_phi (nbands, nmodes)."""

    phi_max: np.ndarray
    band_phi: np.ndarray
    q: np.ndarray


def _band_phi(bands, norms2) -> np.ndarray:
    """max over each band's vertices of |φ_k(v)| (nbands, nmodes), from norms2 (V, m) = Σ_i φ_k,i(v)²."""
    return _frozen(np.sqrt(np.array([norms2[b.vertices].max(axis=0) for b in bands]).reshape(len(bands), -1)))


def _band_margins(bands, u) -> np.ndarray:
    if u is None:
        return np.zeros(len(bands))
    if isinstance(u, _ModalBound):
        return u.band_phi @ np.abs(u.q)
    if isinstance(u, _Deformation):
        n = u.norms()
        return np.array([float(n[b.vertices].max()) for b in bands])
    n = np.sqrt((u * u).sum(1))
    return np.array([float(n[b.vertices].max()) for b in bands])


def _umax(u) -> float:
    if isinstance(u, _ModalBound):
        return elastic_bound(u.phi_max, u.q)
    if isinstance(u, _Deformation):
        return float(u.norms().max())
    return 0.0 if u is None else float(np.sqrt((u * u).sum(1)).max())


#: modes evaluated on every vertex by the partial evaluation (_partial_body_distance), and the
#: groups of the remaining modes bounded by Cauchy–Schwarz each: on titan4-flight the largest bound
#: of the high part in the push is 19 mm with 16 groups, 74 mm with one (64 modes cost as much)
N_LOW_MODES = 32
N_HIGH_GROUPS = 16


def _mode_split(modes: np.ndarray | None, norms2: np.ndarray | None = None):
    """(low mode shapes (V, 3, m0), group edges (G+1,) of the remaining modes, c_H (V, G) =
    √(Σ_(k in group g) |φ_k(v)|²)) for the partial evaluation, or None. norms2 (V, m): Σ_i φ_k,i(v)²."""
    if modes is None or modes.shape[-1] <= N_LOW_MODES:
        return None
    m = modes.shape[-1]
    low = _frozen(np.ascontiguousarray(modes[:, :, :N_LOW_MODES]))
    if norms2 is None:
        norms2 = np.einsum("vim,vim->vm", modes, modes)
    edges = np.unique(np.linspace(N_LOW_MODES, m, N_HIGH_GROUPS + 1).round().astype(np.int64))
    c_h = np.sqrt(np.add.reduceat(norms2[:, N_LOW_MODES:], edges[:-1] - N_LOW_MODES, axis=1))
    return low, _frozen(edges), _frozen(c_h)


def _low_displacement(model: ClearanceModel, i: int, q: np.ndarray):
    """(u_L (V, 3) = Φ_L q_L of the first N_LOW_MODES modes, r (V,) = Σ_g c_H,g |q_g| bounding the rest:
    |Σ_(k in g) φ_k q_k| ≤ √(Σ |φ_k|²) |q_g| per group g (Cauchy–Schwarz))."""
    low, edges, c_h = model._split[i]
    key = ("low", q.tobytes())
    cache = model._modal_cache[i]
    hit = cache.get(key)
    if hit is None:
        u_low = (low.reshape(-1, low.shape[-1]) @ q[:N_LOW_MODES]).reshape(low.shape[:-1])
        u_low.setflags(write=False)
        q_g = np.sqrt(np.add.reduceat(q[N_LOW_MODES:] ** 2, edges[:-1] - N_LOW_MODES))
        r = c_h @ q_g
        r.setflags(write=False)
        model.counters["modal"] += N_LOW_MODES / len(q)
        hit = (u_low, r)
        _cache_put(cache, key, hit)
    return hit


def _low_norm_bound(model: ClearanceModel, i: int, q: np.ndarray) -> np.ndarray:
    """|u_L(v)| + r_v ≥ |u(v)| (V,) from _low_displacement, cached with it."""
    key = ("norm", q.tobytes())
    cache = model._modal_cache[i]
    n = cache.get(key)
    if n is None:
        u_low, r = _low_displacement(model, i, q)
        n = np.sqrt(np.einsum("vi,vi->v", u_low, u_low)) + r
        n.setflags(write=False)
        _cache_put(cache, key, n)
    return n


class _Deformation:
    """The elastic displacement u = Φ q of sector i at one state, evaluated only as far as a query
    needs it: bounds of |u| per vertex from the low modes, |u(v)| ≤ |u_L(v)| + c_H(v) |q_H| (the split of
    _partial_body_distance), for the hull and banded bounds; the full u (cached) for a deformed BVH,
    after which the bounds are the exact |u(v)|."""

    def __init__(self, model: ClearanceModel, i: int, q: np.ndarray):
        self.model, self.i, self.q = model, i, q
        self._u = None

    def full(self) -> np.ndarray:
        if self._u is None:
            self._u = _modal_displacement_cached(self.model, self.i, self.q)
        return self._u

    def vertex(self, v: int) -> np.ndarray:
        """u (3,) at vertex v: its rows of Φ times q."""
        return self._u[v] if self._u is not None else self.model.modes[self.i][v] @ self.q

    def norms(self) -> np.ndarray:
        """Bound (m) of |u| at every vertex (V,)."""
        if self._u is not None:
            return np.sqrt((self._u * self._u).sum(1))
        return _low_norm_bound(self.model, self.i, self.q)


def _partial_body_distance(model: ClearanceModel, i: int, body: RevolutionBody, q: np.ndarray, M, c, far_tol):
    """mesh_revolution_distance of the deformed sector i (amplitudes q) without u = Φ q on every vertex.

    Split u = Φ_L q_L + Φ_H q_H (the first N_LOW_MODES modes, the rest): at vertex v the high part is
    at most r_v = Σ_g c_H,g(v) |q_g| (Cauchy–Schwarz over the modes of each group g), so a deformed triangle lies within
    r_T = max of its corners' r_v of the triangle of the vertices x̃ = x + Φ_L q_L, and sd on it is at
    least the lower bound of sd over the x̃ triangle (the supporting planes of _plane_lb, or min over
    its corners of sd(x̃) less its longest edge: |∇sd| ≤ 1) less r_T. The exact vertices (all
    modes, rows of Φ) are computed only for the triangles whose bound is below the best exact value
    less the tolerance (the tolerance rule of mesh_revolution_distance), and mesh_revolution_distance
    runs on them; the culled triangles' smallest bound joins its lower bound. Same contract (lo, hi,
    witnesses) and tolerance as mesh_revolution_distance on the fully deformed mesh.
    Body-frame points x are at x M + c in the vehicle frame (M (3, 3), c (3,))."""
    F = model.faces[i]
    u_low, r = _low_displacement(model, i, q)
    X0 = model.vertices[i]
    Xt = (X0 + u_low) @ M + c
    f, g, _ = revolution_sd(body, Xt)
    # an upper bound from exact vertices: the 16 of smallest sd(x̃) - r_v
    seed = np.argpartition(f - r, min(16, len(f) - 1))[:16]
    exact_rows = lambda rows: _displaced_rows(X0, model.modes[i], rows.astype(np.int64), q, M, c)
    Xs = exact_rows(seed)
    fs, _, ns_ = revolution_sd(body, Xs)
    j = int(np.argmin(fs))
    hi, w_seed = float(fs[j]), (Xs[j], ns_[j])
    band = model.refine_band
    tol = model.tol
    far_tol = max(far_tol, tol)
    cut = hi - (far_tol if hi - far_tol >= band else tol)
    lip = _triangle_lower_bound(Xt, f, g, r, F, cut)
    cand = lip < cut
    lo_culled = float(lip[~cand].min()) if not cand.all() else math.inf
    if not cand.any():          # every triangle is within the tolerance of the seeds' best value
        return min(lo_culled, hi), hi, w_seed[0], w_seed[1]
    rows, local = np.unique(F[cand], return_inverse=True)
    model.counters["modal"] += len(rows) / len(X0) * (1.0 - N_LOW_MODES / len(q))
    lo, hi_sub, w_m, w_b = mesh_revolution_distance(body, exact_rows(rows), local.reshape(-1, 3), tol, far_tol, band)
    if hi < hi_sub:
        hi_sub, (w_m, w_b) = hi, w_seed
    return min(lo, lo_culled), hi_sub, w_m, w_b


@njit(cache=True, error_model="numpy", fastmath={"reassoc", "contract"})
def _displaced_rows(X0, modes, rows, q, M, c):
    """(X0[rows] + Φ[rows] q) M + c (len(rows), 3): deformed vertices in the vehicle frame, without
    copying the rows of Φ (V, 3, m). (reassoc: the sums over the modes vectorize; a reordered sum is
    as accurate, and the distances built on it carry the kernel tolerance of 1e-6 m)"""
    out = np.empty((rows.shape[0], 3))
    y = np.empty(3)
    for n in range(rows.shape[0]):
        v = rows[n]
        for a in range(3):
            s = X0[v, a]
            for k in range(q.shape[0]):
                s += modes[v, a, k] * q[k]
            y[a] = s
        for b in range(3):
            out[n, b] = y[0] * M[0, b] + y[1] * M[1, b] + y[2] * M[2, b] + c[b]
    return out


@njit(cache=True, error_model="numpy")
def _triangle_lower_bound(X, f, g, r, F, cut):
    """Per triangle (F,): a lower bound of sd over the triangle of X grown by r: min over its corners
    of f - (its longest edge) (|∇sd| ≤ 1), and where that is below `cut` the larger of it and the
    supporting-plane bound (_plane_lb: sd convex), less the largest r of its corners."""
    out = np.empty(F.shape[0])
    P, fc, G = np.empty((3, 3)), np.empty(3), np.empty((3, 3))
    for t in range(F.shape[0]):
        e2, fmin, rmax = 0.0, math.inf, 0.0
        for a in range(3):
            va, vb = F[t, a], F[t, (a + 1) % 3]
            d2 = (X[vb, 0] - X[va, 0]) ** 2 + (X[vb, 1] - X[va, 1]) ** 2 + (X[vb, 2] - X[va, 2]) ** 2
            e2, fmin, rmax = max(e2, d2), min(fmin, f[va]), max(rmax, r[va])
        out[t] = fmin - math.sqrt(e2) - rmax
        if out[t] < cut:
            for a in range(3):
                va = F[t, a]
                P[a], fc[a], G[a] = X[va], f[va], g[va]
            out[t] = max(_plane_lb(P, fc, G) - rmax, out[t])
    return out


def _modal_displacement_cached(model: ClearanceModel, i: int, q) -> np.ndarray:
    """u = Φ_i Q (V, 3) for the amplitudes q of sector i, from a small cache keyed by the bytes of q:
    the certifier asks again at the same state (exact replacements, polish), and the same array
    object also lets _deformed_bvh skip the refit. Read-only, so a caller cannot alter the cache."""
    key = np.asarray(q, dtype=float).tobytes()
    cache = model._modal_cache[i]
    u = cache.get(key)
    if u is None:
        u = modal_displacement(model.modes[i], q)
        u.setflags(write=False)
        model.counters["modal"] += 1
        _cache_put(cache, key, u)
    return u


def _cache_put(cache: dict, key, value, size: int = 48) -> None:
    if len(cache) >= size:
        cache.pop(next(iter(cache)))      # oldest first (dicts keep insertion order)
    cache[key] = value


def _deformed_bvh(model: ClearanceModel, i: int, u):
    """The BVH of sector i with vertices x + u (replaced in a scratch copy, then refit)."""
    if u is None:
        return model._bvh[i]
    if isinstance(u, _Deformation):
        u = u.full()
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
    model.counters["refit"] += 1
    model._scratch[i] = (u, bvh)
    return bvh


