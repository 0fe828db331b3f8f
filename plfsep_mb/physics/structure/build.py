"""Case -> plain FE parameters -> cached :class:`~plfsep_mb.physics.structure.modes.ModalModel`.

The only module of ``structure`` that reads a Case (DESIGN 3: a small builder turns a Case
into the kernels' plain parameters). Usage::

    from plfsep_mb.inputs.case import load_case
    from plfsep_mb.physics.structure.build import modal_model_from_case
    mm = modal_model_from_case(load_case("titan4-flight"))

The three sectors are identical (shared model, body frame of :class:`ModalModel`); the model
is built for S1 (theta in [0, 120 deg]) and used by S2, S3 turned about e_z.

Built-in mesh: meridian rows from the base to the spherical cap's tangency, with rows at
every ring frame and profile break; element length ~ Profile.length/elements_meridional
(so the case's element count is the base-to-tip count); the cap above the tangency is lumped
as non-structural mass on the top row (see fe.sector_mesh) and, with ``structure.nose_cap =
"rigid"`` (the default), closes that row rigidly (fe.cap_ring).
"""
from __future__ import annotations

import dataclasses
import hashlib
import importlib.metadata
import math
import warnings
import time
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from plfsep_mb.physics.geometry import SECTOR_SPANS, frame_heights, profile_from_case
from . import cache as _cache
from .fe import RIGID_CAP_FACTOR, SectorFEParams, build_sector_fe
from .modes import RigidModeError, modal_model

if TYPE_CHECKING:  # the external and NASTRAN readers (scipy) only where such a model is read
    from .nastran import NastranSpec

#: mass and c.g. of an imported model against the case geometry: warn beyond these
MASS_WARN_FRACTION = 0.05          # of the geometry's sector mass
CG_WARN_FRACTION = 0.02            # of the fairing length


def meridian_stations(profile, n_elements, required_s):
    """Node-row arc lengths (m) on [0, s_top]: the ``required_s`` (sorted, first 0, last s_top)
    plus uniform subdivisions of each interval, ~``n_elements`` over the full profile length.
    Largest-remainder rounding keeps the total element count close to the target."""
    req = np.unique(np.asarray(required_s, float))
    h = profile.length / n_elements
    # stations closer than h/10 (e.g. a frame next to a profile break) share one row, so no
    # sliver elements appear; the later station (a break) wins
    keep = np.r_[np.diff(req) > 0.1 * h, True]
    keep[0] = True
    req = req[keep]
    seg = np.diff(req)
    want = seg / h
    k = np.maximum(1, np.floor(want).astype(int))
    target = max(len(seg), int(round(req[-1] / h)))
    rem = want - k
    for i in np.argsort(-rem):
        if k.sum() >= target:
            break
        k[i] += 1
    s = [req[0]]
    for a, b, n in zip(req[:-1], req[1:], k):
        s.extend(np.linspace(a, b, n + 1)[1:])
    return np.array(s)


def fe_params_from_case(case, sector="S1") -> SectorFEParams:
    """Plain :class:`SectorFEParams` of the built-in model of ``sector`` from a Case."""
    f, st = case.fairing, case.structure
    prof = profile_from_case(case)
    s_top = float(prof.s_breaks[2])                       # cap tangency: top structural row
    s_frames = prof.s_at_height(frame_heights(prof, f.frame_spacing))
    s_frames = s_frames[s_frames <= s_top + 1e-9]
    required = np.r_[0.0, prof.s_breaks[:3], s_frames]
    required = np.unique(np.round(required, 9))
    s = meridian_stations(prof, st.elements_meridional, required)
    r, z = prof.rz(s)
    frame_rows = tuple(int(np.argmin(np.abs(s - sf))) for sf in s_frames)
    span = SECTOR_SPANS[sector]
    dth = span[1] - span[0]
    # cap (s_top .. tip): skin area = dth * rc * h_cap (sphere zone), plus both rails
    cap_h = prof.cap_radius * (1.0 - math.sin(prof.cone2_half_angle))
    nsm = f.areal_mass * dth * prof.cap_radius * cap_h + 2 * f.rail_line_mass * (prof.length - s_top)
    return SectorFEParams(
        s=tuple(s.tolist()), r=tuple(r.tolist()), z=tuple(z.tolist()),
        theta_start=float(span[0]), theta_end=float(span[1]),
        n_circ=int(st.elements_circumferential), E=st.youngs_modulus, nu=st.poisson_ratio,
        t_membrane=st.membrane_thickness, t_bending=st.bending_thickness,
        areal_mass=f.areal_mass, rail_area=st.rail_area, rail_inertia=st.rail_inertia,
        rail_line_mass=f.rail_line_mass, frame_area=st.frame_area,
        frame_inertia=st.frame_inertia, frame_line_mass=f.frame_line_mass,
        frame_rows=frame_rows, nsm_top=float(nsm),
        base_frame_line_mass=getattr(f, "base_frame_line_mass", None),
        cap_factor=RIGID_CAP_FACTOR if st.nose_cap == "rigid" else 0.0)


def nastran_spec_from_case(case) -> NastranSpec:
    """Plain :class:`~plfsep_mb.physics.structure.nastran.NastranSpec` of the case's NASTRAN
    model (``structure.model`` table): units converted to SI factors here, once."""
    from plfsep_mb.inputs.units import unit_system

    from .nastran import NastranSpec
    nm = case.structure.model
    L, F, T = unit_system(nm.units)
    fr = nm.frame
    opt = lambda v: None if v is None else Path(v)  # noqa: E731
    return NastranSpec(
        matrices=Path(nm.matrices), bulk=Path(nm.bulk), stiffness=nm.stiffness, mass=nm.mass,
        mesh=opt(nm.mesh), dofs=opt(nm.dofs), uset=opt(nm.uset), length_m=L, force_n=F,
        time_s=T,
        wtmass=None if nm.wtmass == "bulk" else float(nm.wtmass),
        joint_grids=None if nm.joint_grids_0 is None else (tuple(nm.joint_grids_0),
                                                           tuple(nm.joint_grids_1)),
        joint_tolerance_m=nm.joint_tolerance, axis=fr.axis, station_datum_m=fr.station_datum,
        clocking_rad=fr.clocking, span=tuple(float(t) for t in SECTOR_SPANS[fr.sector]))


def _inputs(case):
    st = case.structure
    common = {"cutoff_hz": st.cutoff, "damping_ratio": st.damping_ratio}
    if not isinstance(st.model, str):
        spec = nastran_spec_from_case(case)
        files = [p for p in (spec.matrices, spec.bulk, spec.mesh, spec.dofs, spec.uset)
                 if p is not None]
        digest = hashlib.sha256(b"".join(p.read_bytes() for p in files)).hexdigest()
        fields = {k: (str(v) if isinstance(v, Path) else v)
                  for k, v in dataclasses.asdict(spec).items()}
        return {"nastran": digest, "spec": fields, "rigid_tolerance": st.model.rigid_tolerance,
                **common}, spec
    if st.model == "builtin":
        p = fe_params_from_case(case)
        fields = dataclasses.asdict(p)
        if not fields["cap_factor"]:      # the free cap keeps the key it had before the field
            del fields["cap_factor"]
        # the installed version without importing pyfe3d (and the scipy it imports) on a cache hit
        return {"builtin": fields, "pyfe3d": importlib.metadata.version("pyfe3d"), **common}, p
    path = Path(st.model)
    if not (path.is_file() or (path / "model.npz").is_file()):
        from plfsep_mb.inputs.case import CaseError
        raise CaseError(f"{getattr(case, 'name', 'case')}: structure.model: expected \"builtin\" "
                        f"or an existing external model (.npz file, or a directory with K.mtx, "
                        f"M.mtx, model.npz; see structure/external.py), given {st.model!r}")
    digest = hashlib.sha256(path.read_bytes() if path.is_file() else b"".join(
        (path / n).read_bytes() for n in ("K.mtx", "M.mtx", "model.npz"))).hexdigest()
    return {"external": digest, **common}, path


def _load_external(case, path):
    from .external import load_external

    try:
        return load_external(path)
    except (ValueError, KeyError) as exc:  # a malformed user file is bad input (exit 2)
        from plfsep_mb.inputs.case import CaseError
        raise CaseError(f"{getattr(case, 'name', 'case')}: structure.model {str(path)!r}: "
                        f"expected the format of plfsep_mb/structure/external.py; {exc}") from None


class ModelGeometryWarning(UserWarning):
    """An imported model's sector mass or c.g. differs from the case geometry by more than
    MASS_WARN_FRACTION of the mass or CG_WARN_FRACTION of the fairing length."""


def geometry_check(case, mm):
    """Mass and c.g. of the model against the case geometry (geometry.sector_mass_properties):
    the relative differences and ``warning`` (the ModelGeometryWarning text, or None)."""
    from plfsep_mb.physics.geometry import sector_mass_properties
    ref = sector_mass_properties(case, "S1")
    dm = float(mm.mass / ref.mass - 1.0)
    dcg = float(np.linalg.norm(np.asarray(mm.cg_vehicle) - ref.cg) / case.fairing.length)
    text = None
    if abs(dm) > MASS_WARN_FRACTION or dcg > CG_WARN_FRACTION:
        text = (f"{mm.info.get('source', 'structure.model')}: sector mass {mm.mass:.1f} kg and "
                f"c.g. differ from the case geometry ({ref.mass:.1f} kg) by {dm:+.1%} and "
                f"{dcg:.1%} of the fairing length (warning beyond {MASS_WARN_FRACTION:.0%} / "
                f"{CG_WARN_FRACTION:.0%})")
    return {"mass_rel_diff": dm, "cg_offset_per_length": dcg, "warning": text}


def modal_model_from_case(case, use_cache=True, cache_dir=None):
    """ModalModel of a sector of ``case`` (built-in FE or external model), through the cache.

    Returns the ModalModel; ``mm.info["cache_hit"]`` tells whether it was loaded.
    """
    mm, _ = modal_model_and_hit(case, use_cache, cache_dir)
    return mm


def modal_model_and_hit(case, use_cache=True, cache_dir=None):
    """(ModalModel, cache hit?) -- see :func:`modal_model_from_case`."""
    inputs, src = _inputs(case)
    st = case.structure

    def build():
        t0 = time.perf_counter()
        if isinstance(src, SectorFEParams):
            return _timed(modal_model(build_sector_fe(src), st.cutoff, st.damping_ratio,
                                      theta_span=SECTOR_SPANS["S1"]), t0)
        from plfsep_mb.inputs.case import CaseError

        from .nastran import NastranError, NastranSpec, load_nastran
        where = f"{getattr(case, 'name', 'case')}: structure.model"
        try:
            fe = load_nastran(src) if isinstance(src, NastranSpec) else _load_external(case, src)
            rr = st.model.rigid_tolerance if isinstance(src, NastranSpec) else 1e-3
            mm = modal_model(fe, st.cutoff, st.damping_ratio, theta_span=SECTOR_SPANS["S1"],
                             rigid_ratio=rr)
        except NastranError as exc:       # bad NASTRAN input: exit 2 with the file named
            raise CaseError(f"{where}: {exc}") from None
        except RigidModeError as exc:
            src_file = src.matrices if isinstance(src, NastranSpec) else src
            raise CaseError(f"{where}: {src_file}: {exc}") from None
        if isinstance(src, NastranSpec):
            mm.info["geometry_check"] = geometry_check(case, mm)
        return _timed(mm, t0)

    mm, hit = (build(), False) if not use_cache else _cache.cached(inputs, build, cache_dir)
    text = mm.info.get("geometry_check", {}).get("warning")
    if text:                              # on every load, built or cached
        warnings.warn(text, ModelGeometryWarning, stacklevel=2)
    return mm, hit


def _timed(mm, t0):
    mm.info["build_s"] = time.perf_counter() - t0
    return mm


def sector_placement(mm, sector):
    """(cg (3,), R (3, 3)) of ``sector`` in vehicle axes for the shared ModalModel ``mm``:
    the reference sector's c.g. and body axes turned about e_z by the angle between the
    sectors' start edges, so x_vehicle = cg + R @ x_body for that sector. The model's edge 0
    is the sector's start-edge joint, edge 1 its end-edge joint (geometry.SECTOR_JOINTS)."""
    a = SECTOR_SPANS[sector][0] - mm.ref_theta[0]
    c, s = math.cos(a), math.sin(a)
    Rz = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return Rz @ np.asarray(mm.cg_vehicle), Rz @ np.asarray(mm.body_rotation)
