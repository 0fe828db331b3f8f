"""Exact geometry (tier 1 of the clearance check, DESIGN 2.6): the vehicle bodies as convex solids of
revolution about e_z, their exact signed distance field, and the signed distance between a triangle
mesh and such a solid by branch and bound.

Why not coal here (measured, benchmarks/bench_clearance.py): coal's BVH-vs-shape distance culls with
the shape's bounding *box*, whose corners (radius a√2) poke through the fairing that surrounds the
envelope, so nothing is culled and a query costs 1-2 ms instead of tens of µs. The exact field below
is the 2-D distance to the meridian section in the meridian half-plane of the point, minimised over
the triangles: an upper bound from mesh points, a lower bound per triangle from supporting planes of
the convex signed distance  sd(y) ≥ sd(x) + g(x)·(y - x)  at its corners, and 4-way subdivision of
the triangles whose lower bound is below the best value. Exact to `tol` for the true cylinder and
cone (no polygon approximation of the circles); to `far_tol` (a certified lower bound) above `band`.

Signs: sd > 0 outside, ≤ 0 inside (-sd is the depth of the deepest mesh point inside the solid).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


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


