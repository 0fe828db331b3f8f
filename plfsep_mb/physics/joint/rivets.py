"""Rivet shear law of the separation joint: per-rivet force F(delta) with plasticity and latched failure.

DESIGN 2.5 ("Rivets: force-displacement law from shear-test data, per rivet, with failure") and the
paper's numerical procedure ("The rivet-resistant forces are also a function of displacement. The
force-displacement relationship can be obtained from rivet shear test data").

Units: SI throughout (m, N, J). The CSV files in ``assets/rivets`` are in mm and N; ``load_rivet_curve``
converts them once.

Sign convention: ``delta`` is the shear displacement of the rivet, taken as the rail opening
(``core.push.kinematics``: positive when the rails move apart). The returned force is the
rivet's resistance, positive when it pulls the rails together; the net separating force at a rivet is
therefore ``-F`` (see ``core.push.forces_and_loads``).

Constitutive choice (documented; the test data give only the monotonic curve):

* Monotonic opening follows the test curve ("backbone") ``F_b(delta)`` exactly.
* Unloading and reloading are elastic with the curve's initial stiffness ``k = F_1 / d_1``
  (1-D elastoplasticity: ``F = k (delta - delta_p)``, ``delta_p`` the plastic set). The curve must be
  concave so this line never crosses the backbone.
* The yield level is ``Y = max(F_y, F_b(delta_max))`` in both directions (``F_y`` the end of the
  elastic segment, ``delta_max`` the largest opening so far): hardening is driven by the largest
  opening only. Forward loading below ``max(delta_max, d_1)`` is capped at ``Y``; beyond it the
  force follows the backbone. Reverse loading is capped at ``-Y`` (a thrusting joint opens almost
  monotonically; the cap only keeps a rail closing back onto a rivet from producing an unbounded
  force).
* Failure is latched: once ``|delta| >= d_f`` (the last row of the curve) the rivet carries zero
  force forever, even if the gap closes again.
* Work bookkeeping: ``work`` is the exact integral of ``F d(delta)`` along a path that is linear in
  each step (elastic energy ``F^2 / 2k`` plus plastic dissipation, both in closed form for the
  piecewise-linear law), counted up to failure. At failure the stored elastic energy is not given
  back (it goes into fracture), so a monotonic test to failure absorbs exactly the area under the
  curve, ``sum of trapezoids of the CSV``.

``strength_scale`` multiplies the force at a given displacement (so also the stiffness and the work);
the failure displacement is unchanged. It may be a scalar or one value per rivet (dispersions).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from plfsep_mb.core import rivets as core_rivets
from plfsep_mb.physics.topology import rivet_stations  # noqa: F401  (re-exported)


@dataclass(frozen=True)
class RivetCurve:
    """Monotonic shear-test curve of one rivet, in SI (model data, built once).

    Attributes: ``displacement`` [m] and ``force`` [N] knots (first knot (0, 0), last = failure),
    ``stiffness`` k [N/m] (first segment), ``yield_displacement`` d_1 [m], ``yield_force`` F_1 [N],
    ``failure_displacement`` d_f [m], ``cumulative_work`` [J] area under the curve at each knot.
    """

    displacement: np.ndarray
    force: np.ndarray
    stiffness: float
    yield_displacement: float
    yield_force: float
    failure_displacement: float
    cumulative_work: np.ndarray

    @property
    def failure_work(self) -> float:
        """Energy [J] one rivet absorbs when sheared monotonically to failure (area under the curve)."""
        return float(self.cumulative_work[-1])


def make_rivet_curve(displacement, force) -> RivetCurve:
    """Build and validate a ``RivetCurve`` from knots ``displacement`` [m], ``force`` [N].

    Raises ``ValueError`` naming the defect when the curve does not start at (0, 0), is not strictly
    increasing in displacement, has a negative force, or is not concave (a later segment stiffer than
    the elastic one would make elastic unloading cross the curve).
    """
    d = np.asarray(displacement, dtype=float).copy()
    f = np.asarray(force, dtype=float).copy()
    if d.ndim != 1 or d.shape != f.shape or d.size < 2:
        raise ValueError(f"rivet curve: need two 1-D arrays of equal length >= 2, got {d.shape} and {f.shape}")
    if not (np.all(np.isfinite(d)) and np.all(np.isfinite(f))):
        raise ValueError("rivet curve: non-finite value")
    if d[0] != 0.0 or f[0] != 0.0:
        raise ValueError(f"rivet curve: first point must be (0, 0), got ({d[0]}, {f[0]})")
    if np.any(np.diff(d) <= 0.0):
        raise ValueError("rivet curve: displacement must be strictly increasing")
    if np.any(f < 0.0):
        raise ValueError("rivet curve: negative force")
    slopes = np.diff(f) / np.diff(d)
    k = slopes[0]
    if k <= 0.0:
        raise ValueError("rivet curve: the first (elastic) segment must have a positive slope")
    if np.any(slopes[1:] > k * (1.0 + 1e-12)):
        raise ValueError("rivet curve: not concave (a segment is stiffer than the elastic one)")
    # Trapezoid rule is exact for the piecewise-linear curve.
    cum = np.concatenate([[0.0], np.cumsum(0.5 * (f[1:] + f[:-1]) * np.diff(d))])
    for a in (d, f, cum):
        a.setflags(write=False)
    return RivetCurve(
        displacement=d,
        force=f,
        stiffness=float(k),
        yield_displacement=float(d[1]),
        yield_force=float(f[1]),
        failure_displacement=float(d[-1]),
        cumulative_work=cum,
    )


def load_rivet_curve(path) -> RivetCurve:
    """Read a rivet curve CSV (``#`` comments, header ``displacement_mm,force_N``) and return it in SI.

    Units: file mm and N -> m and N. I/O lives here only; the kernels take a ``RivetCurve``.
    """
    path = Path(path)
    with path.open() as fh:
        lines = [ln.strip() for ln in fh if ln.strip() and not ln.lstrip().startswith("#")]
    header = [c.strip() for c in lines[0].split(",")]
    if header != ["displacement_mm", "force_N"]:
        raise ValueError(f"{path}: expected header 'displacement_mm,force_N', got {lines[0]!r}")
    rows = np.array([[float(c) for c in ln.split(",")] for ln in lines[1:]], dtype=float)
    if rows.ndim != 2 or rows.shape[1] != 2:
        raise ValueError(f"{path}: expected two columns")
    try:
        return make_rivet_curve(rows[:, 0] * 1e-3, rows[:, 1])
    except ValueError as exc:
        raise ValueError(f"{path}: {exc}") from None


def backbone_force(curve: RivetCurve, delta) -> np.ndarray:
    """Test-curve force F_b(delta) [N] for 0 <= delta <= d_f [m] (linear interpolation of the CSV)."""
    c = curve
    return np.vectorize(lambda x: core_rivets.backbone_force(c.displacement, c.force, float(x)))(delta)


def backbone_work(curve: RivetCurve, delta) -> np.ndarray:
    """Area under the test curve from 0 to delta [J] (exact for the piecewise-linear curve), 0 <= delta <= d_f."""
    c = curve
    return np.vectorize(lambda x: core_rivets.backbone_work(c.displacement, c.force, c.cumulative_work,
                                                            float(x)))(delta)


@dataclass
class RivetState:
    """Per-run state of a set of rivets (arrays of length n_rivets; mutable "data" of the Model/Data split).

    ``opening`` [m] last shear displacement, ``plastic`` [m] plastic set delta_p, ``max_opening`` [m]
    largest opening so far, ``failed`` latched failure flags, ``work`` [J] energy absorbed so far.
    """

    opening: np.ndarray
    plastic: np.ndarray
    max_opening: np.ndarray
    failed: np.ndarray
    work: np.ndarray

    @classmethod
    def zeros(cls, n: int) -> "RivetState":
        """Undeformed, unfailed state of ``n`` rivets."""
        z = np.zeros(n)
        return cls(z.copy(), z.copy(), z.copy(), np.zeros(n, dtype=bool), z.copy())

    def copy(self) -> "RivetState":
        return RivetState(*(a.copy() for a in (self.opening, self.plastic, self.max_opening, self.failed, self.work)))

    @property
    def total_work(self) -> float:
        """Energy absorbed by all rivets [J]."""
        return float(self.work.sum())


def rivet_force(curve: RivetCurve, state: RivetState, delta, strength_scale=1.0) -> np.ndarray:
    """Force [N] the rivets would carry at shear displacement ``delta`` [m], without changing ``state``.

    Same law as ``rivet_step`` (positive = resisting the opening); failed rivets, and rivets that would
    fail at ``delta``, give 0.
    """
    trial = state.copy()
    force, _ = rivet_step(curve, trial, delta, strength_scale)
    return force


def curve_arrays(curve: RivetCurve) -> tuple:
    """The curve as the plain arguments of ``core.rivets.rivet_step``: (d, F, W, k, d_1, F_1, d_f)."""
    return (curve.displacement, curve.force, curve.cumulative_work, curve.stiffness, curve.yield_displacement,
            curve.yield_force, curve.failure_displacement)


def rivet_step(curve: RivetCurve, state: RivetState, delta, strength_scale=1.0):
    """Advance every rivet to shear displacement ``delta`` [m] (array, one per rivet); update ``state`` in place.

    Implements the elastoplastic law of the module docstring (``core.rivets.rivet_step``, the kernel
    the coupled run calls): ``F = s * clip(k (delta - delta_p), -Y, upper)`` with ``upper = F_b(delta)``
    beyond ``max(delta_max, d_1)`` and ``Y`` below it, latched failure at ``|delta| >= d_f``, and the
    exact work increment ``dW = s * [(F_new^2 - F_old^2) / 2k + plastic dissipation]``.

    Returns ``(force, newly_failed)``: force [N] per rivet (positive = pulling the rails together) and a
    boolean mask of the rivets that failed in this step (the caller records the time).
    """
    d_new = np.ascontiguousarray(delta, dtype=float)
    if d_new.shape != state.opening.shape:
        raise ValueError(f"rivet_step: delta has shape {d_new.shape}, state has {state.opening.shape}")
    s = np.ascontiguousarray(np.broadcast_to(np.asarray(strength_scale, dtype=float), d_new.shape))
    force = np.empty_like(d_new)
    newly = np.zeros(d_new.shape, dtype=bool)
    info = np.zeros(3)
    st = core_rivets.rivet_step(*curve_arrays(curve), state.opening, state.plastic, state.max_opening,
                                state.failed, state.work, d_new, s, force, newly, info)
    if st != 0:
        raise FloatingPointError(f"rivet_step: non-finite shear displacement at rivet {int(info[1])}")
    return force, newly
