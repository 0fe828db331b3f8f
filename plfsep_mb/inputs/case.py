"""Case files: TOML with units → a validated, immutable `Case` in SI.

A case is a TOML file (built-in ones live in assets/cases/). Every dimensional value is a string
with units, converted once here with pint (plfsep_mb.inputs.units) and validated with pydantic (types,
dimensions, ranges, cross-field consistency). A case may say `extends = "<built-in name or path>"`
and override keys; `--set dotted.key=value` overrides are applied to the raw TOML before
validation, so they pass the same checks.

Bad input raises `CaseError` with one message naming the file, the key, what was expected and
what was given; the CLI turns it into exit code 2.
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass
import tomllib
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import BaseModel, BeforeValidator, ConfigDict, Field, ValidationError, model_validator

from plfsep_mb.inputs.paths import asset_dir
from plfsep_mb.inputs.units import SI_UNITS, UnitError, conversions, to_si, unit_system


class CaseError(Exception):
    """A case that cannot be used: message names file, key, expected and given."""


#: largest magnitude of any quantity in SI (the largest in the built-in cases: 7.2e10 Pa)
MAX_MAGNITUDE = 1e15
#: largest counts a case may imply (steps, samples, frames, rivets): each is far above the
#: built-in cases (4.5e3 push steps at 2 us, 1.4e3 rivets, 30 frames) and keeps one run within memory
MAX_STEPS, MAX_SAMPLES, MAX_ITEMS = 50_000_000, 2_000_000, 200_000


# ----------------------------------------------------------------------------------------------
# Quantity fields: strings with units in, SI floats out.


def _quantity(dimension: str, gt: float | None = None, ge: float | None = None,
              lt: float | None = None, le: float | None = None):
    """Annotated float parsed from a unit string; range limits apply to the SI value."""

    def parse(value: Any) -> float:
        try:
            x = to_si(value, dimension)
        except UnitError as exc:
            raise ValueError(f"expected {exc}") from None
        if not math.isfinite(x):
            raise ValueError(f"expected a finite {dimension}")
        if abs(x) > MAX_MAGNITUDE:  # beyond any hardware; the meshes and loops built from it would not end
            raise ValueError(f"expected a {dimension.replace('_', ' ')} of magnitude <= {MAX_MAGNITUDE:g} (SI)")
        for bound, ok, word in ((gt, lambda a, b: a > b, ">"), (ge, lambda a, b: a >= b, ">="),
                                (lt, lambda a, b: a < b, "<"), (le, lambda a, b: a <= b, "<=")):
            if bound is not None and not ok(x, bound):
                raise ValueError(f"expected a {dimension.replace('_', ' ')} {word} {bound:g} (SI)")
        return x

    return Annotated[float, BeforeValidator(parse), SIUnit(SI_UNITS[dimension])]


@dataclass(frozen=True)
class SIUnit:
    """Marker on a quantity field: the SI unit of its float."""

    unit: str


def field_units(model: type[BaseModel] = None, prefix: str = "") -> dict[str, str]:
    """Dotted key → SI unit for every quantity field of the schema (lists as key.*)."""
    model = model or Case
    out: dict[str, str] = {}
    for name, field in model.model_fields.items():
        key = f"{prefix}{name}"
        ann = field.annotation
        inner = ann.__args__[0] if getattr(ann, "__origin__", None) is list else ann
        marks = [m for m in field.metadata if isinstance(m, SIUnit)]
        inner_meta = getattr(inner, "__metadata__", ())
        marks += [m for m in inner_meta if isinstance(m, SIUnit)]
        if marks:
            out[key] = marks[0].unit
        elif isinstance(inner, type) and issubclass(inner, BaseModel):
            out.update(field_units(inner, f"{key}.*." if inner is not ann else f"{key}."))
    return out


Length = _quantity("length", gt=0)
LengthGE0 = _quantity("length", ge=0)
Area = _quantity("area", gt=0)
SecondMoment = _quantity("second_moment", gt=0)
LineMass = _quantity("line_mass", ge=0)
ArealMass = _quantity("areal_mass", gt=0)
Density = _quantity("density", gt=0)
Time = _quantity("time", gt=0)
TimeGE0 = _quantity("time", ge=0)
Frequency = _quantity("frequency", gt=0)
Velocity = _quantity("velocity", gt=0)
AccelerationGE0 = _quantity("acceleration", ge=0)
Temperature = _quantity("temperature", gt=0)
Pressure = _quantity("pressure", gt=0)
PressureGE0 = _quantity("pressure", ge=0)
SpecificEnergy = _quantity("specific_energy", gt=0)
SpecificEnergyGE0 = _quantity("specific_energy", ge=0)
GasConstant = _quantity("gas_constant", gt=0)
HeatTransfer = _quantity("heat_transfer", ge=0)
Effusivity = _quantity("thermal_effusivity", gt=0)
HalfAngle = _quantity("angle", gt=0, lt=math.pi / 2)


class _Section(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, strict=False)


def _fraction(lo_open: bool = False, hi_open: bool = False):
    return Field(gt=0 if lo_open else None, ge=None if lo_open else 0,
                 lt=1 if hi_open else None, le=None if hi_open else 1)


# ----------------------------------------------------------------------------------------------
# Sections


class Fairing(_Section):
    """Surface of revolution: cylinder + biconic nose + spherical cap, and its mass data."""

    length: Length
    diameter: Length
    nose: Literal["biconic"] = "biconic"
    cone1_half_angle: HalfAngle
    cone_break_radius: Length
    cone2_half_angle: HalfAngle
    cap_radius: Length
    areal_mass: ArealMass
    rail_line_mass: LineMass
    frame_line_mass: LineMass
    base_frame_line_mass: LineMass
    frame_spacing: Length

    @model_validator(mode="after")
    def _consistent(self):
        radius = self.diameter / 2
        if not self.cone_break_radius < radius:
            raise ValueError(f"cone_break_radius ({self.cone_break_radius:g} m) must be smaller than "
                             f"diameter/2 ({radius:g} m)")
        if not self.cap_radius * math.cos(self.cone2_half_angle) < self.cone_break_radius:
            raise ValueError("cap_radius too large: the cap must be tangent to the forward cone below the "
                             "cone break (cap_radius*cos(cone2_half_angle) < cone_break_radius)")
        from plfsep_mb.physics.geometry import make_profile  # the one profile rule (lazy: no import cycle)

        try:
            profile = make_profile(self.length, self.diameter, self.cone1_half_angle, self.cone_break_radius,
                                   self.cone2_half_angle, self.cap_radius)
        except ValueError as exc:
            raise ValueError(f"expected a fairing that closes: {exc}") from None
        if profile.height / self.frame_spacing > MAX_ITEMS:
            raise ValueError(f"expected at most {MAX_ITEMS} ring frames (length / frame_spacing)")
        return self


class Charge(_Section):
    """Linear explosive assembly: PETN strands in polyester sheaths (paper Eqs 1-7)."""

    strands: int = Field(ge=1, le=8)
    core_load: _quantity("line_mass", gt=0)
    packing_density: Density
    detonation_velocity: Velocity
    explosion_temperature: Temperature
    explosion_energy: SpecificEnergy
    gamma: float = Field(gt=1.0, lt=1.7)
    gas_constant: GasConstant
    sheath_inner_diameter: Length
    sheath_outer_diameter: Length
    sheath_density: Density
    sheath_gasified_fraction: float = _fraction()
    sheath_gas_cv: GasConstant
    sheath_gas_constant: GasConstant
    sheath_heat_of_gasification: SpecificEnergyGE0

    @property
    def core_diameter(self) -> float:
        """Packed PETN diameter D0 (m): q = rho * pi D0^2 / 4."""
        return math.sqrt(4.0 * self.core_load / (math.pi * self.packing_density))

    @model_validator(mode="after")
    def _consistent(self):
        if not self.core_diameter < self.sheath_inner_diameter < self.sheath_outer_diameter:
            raise ValueError(
                f"expected packed core diameter D0 ({self.core_diameter * 1e3:.3f} mm, from core_load and "
                f"packing_density) < sheath_inner_diameter ({self.sheath_inner_diameter * 1e3:.3f} mm) < "
                f"sheath_outer_diameter ({self.sheath_outer_diameter * 1e3:.3f} mm)")
        return self


class Bellows(_Section):
    """Bellows between the rails: subcell C, thrust (p_C - p_amb) w l, stroke, venting, and the folded
    walls whose plastic hinge lines resist the unfolding (physics.joint.bellows_fold)."""

    width: Length
    initial_area: Area
    stroke: Length
    vent_ramp: Length
    vent_area_per_length: Length
    wall_thickness: LengthGE0
    wall_flow_stress: Pressure
    fold_panels: int = Field(ge=1, le=20)
    developed_height: Length

    @property
    def initial_height(self) -> float:
        """h0 (m): the bellows height at zero rail opening, initial_area / width."""
        return self.initial_area / self.width

    @model_validator(mode="after")
    def _folds_reach(self):
        # the walls must not pull straight before the bellows lets go (the hinge force grows without bound)
        reach = self.initial_height + self.stroke + self.vent_ramp
        if not self.developed_height > reach:
            raise ValueError(f"expected developed_height > initial_area / width + stroke + vent_ramp "
                             f"= {reach * 1e3:.2f} mm (the folded walls reach the end of the stroke); "
                             f"developed_height is {self.developed_height * 1e3:.2f} mm")
        return self


class Rivets(_Section):
    """One row of rivets along the joint, with a shear force-displacement curve from assets/rivets."""

    curve: str
    pitch: Length
    strength_scale: float = Field(default=1.0, ge=0.0)
    enabled: bool = True

    @model_validator(mode="after")
    def _curve_exists(self):
        path = rivet_curve_path(self.curve)
        if not path.is_file():
            known = sorted(p.stem for p in (asset_dir() / "rivets").glob("*.csv"))
            raise ValueError(f"expected a rivet curve name in assets/rivets ({', '.join(known) or 'none'}); "
                             f"no file {path.name}")
        return self


class Joint(_Section):
    """A thrusting separation joint: tubes, vent holes, charge, bellows, rivets (same for J1-J3)."""

    cells: int = Field(ge=4, le=5000)
    inner_tube_outer_diameter: Length
    inner_tube_wall: Length
    outer_tube_inner_diameter: Length
    inner_vent_diameter: Length
    inner_vent_pitch: Length
    outer_vent_diameter: Length
    outer_vent_pitch: Length
    discharge_coefficient: float = Field(gt=0.0, le=1.0)
    rail_contact_stiffness: Pressure
    charge: Charge
    bellows: Bellows
    rivets: Rivets

    @property
    def inner_tube_inner_diameter(self) -> float:
        """Di (m), the bore of the inner tube (subcell A)."""
        return self.inner_tube_outer_diameter - 2.0 * self.inner_tube_wall

    @model_validator(mode="after")
    def _consistent(self):
        di = self.inner_tube_inner_diameter
        if di <= 0:
            raise ValueError("inner_tube_wall must be less than half of inner_tube_outer_diameter")
        if not self.outer_tube_inner_diameter > self.inner_tube_outer_diameter:
            raise ValueError("outer_tube_inner_diameter must exceed inner_tube_outer_diameter (annulus B)")
        strands_area = self.charge.strands * math.pi / 4 * self.charge.sheath_outer_diameter ** 2
        if not strands_area < math.pi / 4 * di ** 2:
            raise ValueError(f"{self.charge.strands} strands of {self.charge.sheath_outer_diameter * 1e3:g} mm "
                             f"do not fit in the inner tube bore of {di * 1e3:g} mm")
        return self


class Detonator(_Section):
    """A detonator at the base or the tip of one joint."""

    joint: Literal["J1", "J2", "J3"]
    position: Literal["base", "tip"]
    delay: TimeGE0 = 0.0
    enabled: bool = True


class Gas(_Section):
    """Gas network options. Wall heat transfer: "correlation" (core.heat, convective correlations from
    each subcell's state and flow) times heat_transfer_multiplier, or "constant" (h =
    wall_heat_transfer everywhere, the earlier model, kept to reproduce recorded results). Wall
    temperature: "semi-infinite" (the surface warms under the heat flux, core.heat, wall_effusivity
    = sqrt(k rho c) of the wall material) or "isothermal" (held at wall_temperature)."""

    mixing_rule: Literal["first-law", "paper"] = "first-law"
    heat_transfer: Literal["correlation", "constant"] = "correlation"
    heat_transfer_multiplier: float = Field(default=1.0, ge=0.0, le=10.0)
    wall_heat_transfer: HeatTransfer | None = None
    wall_temperature: Temperature
    wall_model: Literal["semi-infinite", "isothermal"] = "semi-infinite"
    wall_effusivity: Effusivity

    @model_validator(mode="after")
    def _consistent(self):
        if self.heat_transfer == "constant" and self.wall_heat_transfer is None:
            raise ValueError("expected wall_heat_transfer (W/(m^2*K)) with heat_transfer = \"constant\"")
        if self.heat_transfer == "correlation" and self.wall_heat_transfer is not None:
            raise ValueError("expected no wall_heat_transfer with heat_transfer = \"correlation\" (h comes "
                             "from the correlation; scale it with heat_transfer_multiplier)")
        return self


class NastranFrame(_Section):
    """How a NASTRAN model's basic system sits in the vehicle: the model axis along the vehicle
    axis (base -> nose), the model axial coordinate of the fairing base, the vehicle angle of
    the model's theta = 0 (about that axis), and which sector the model is."""

    axis: Literal["x", "y", "z", "-x", "-y", "-z"] = "z"
    station_datum: _quantity("length") = 0.0
    clocking: _quantity("angle") = 0.0
    sector: Literal["S1", "S2", "S3"] = "S1"


_MODEL_PATH_KEYS = ("matrices", "bulk", "dofs", "uset", "mesh")


class NastranModel(_Section):
    """A NASTRAN sector model (README "Using a NASTRAN model"; read by
    physics/structure/nastran.py). Paths are relative to the case file.

    matrices: OUTPUT4 file (``.op4``) or DMIG punch/bulk file; stiffness, mass: matrix names
    ('' = the first present of KAA/KGG/KAAX/KGGX and MAA/MGG/MAAX/MGGX). bulk: GRID, CORD2R/C/S,
    PARAM,WTMASS and (without ``mesh``) CQUAD4/CTRIA3 cards; mesh: bulk file with the
    surface's GRID/CQUAD4/CTRIA3 cards (reduced models). Rows of OUTPUT4 matrices: uset (an
    OUTPUT2 file with the USET and EQEXIN tables: a-set or g-set order) or dofs (a DOF list
    file: GRID and component of each row), default the g-set order of the bulk GRIDs. units:
    the model's "length, force, time" (e.g. "in, lbf, s"); wtmass: a number or "bulk"
    (PARAM,WTMASS of the bulk data). joint_grids_0/1: GRID IDs of the joint at the sector's
    start / end edge, or neither (nodes within joint_tolerance of the edge meridians).
    rigid_tolerance: largest rigid / first elastic frequency accepted (file round-off lifts
    the rigid modes). frame: where the model's basic system sits in the vehicle.
    """

    matrices: str
    bulk: str
    stiffness: str = ""
    mass: str = ""
    dofs: str | None = None
    uset: str | None = None
    mesh: str | None = None
    units: str = "SI"
    wtmass: Annotated[float, Field(gt=0)] | Literal["bulk"] = 1.0
    joint_grids_0: list[int] | None = None
    joint_grids_1: list[int] | None = None
    joint_tolerance: Length = 1e-3
    rigid_tolerance: float = Field(default=0.02, gt=0.0, lt=0.5)
    frame: NastranFrame = NastranFrame()

    @model_validator(mode="after")
    def _consistent(self):
        try:
            unit_system(self.units)
        except UnitError as exc:
            raise ValueError(f"expected {exc}") from None
        if self.dofs is not None and self.uset is not None:
            raise ValueError("give dofs or uset (the row order of the matrices), not both")
        if (self.joint_grids_0 is None) != (self.joint_grids_1 is None):
            raise ValueError("give both joint_grids_0 and joint_grids_1, or neither (geometric rule)")
        for key in _MODEL_PATH_KEYS:
            v = getattr(self, key)
            if v is not None and not Path(v).is_file():
                raise ValueError(f"expected an existing file for {key}; no file {v}")
        return self


class Structure(_Section):
    """Sector FE model: shells for the isogrid skin, beams for rails and frames (built-in), an
    external NPZ/Matrix Market model (a path), or a NASTRAN model (a table)."""

    model: str | NastranModel = "builtin"
    elements_circumferential: int = Field(ge=4, le=400)
    elements_meridional: int = Field(ge=8, le=1000)
    youngs_modulus: Pressure
    poisson_ratio: float = Field(gt=0.0, lt=0.5)
    membrane_thickness: Length
    bending_thickness: Length
    rail_area: Area
    rail_inertia: SecondMoment
    frame_area: Area
    frame_inertia: SecondMoment
    cutoff: Frequency
    damping_ratio: float = Field(ge=0.0, lt=1.0)
    # built-in model: the nose cap lune closes the top row rigidly ("rigid"), or the top row is a
    # free edge with its frame ("free", the model before session 5); see fe.cap_ring
    nose_cap: Literal["rigid", "free"] = "rigid"
    # validity limit of the linear modal model: the run stops (exit 3) once the elastic displacement
    # of any mesh vertex exceeds it (core.modal.elastic_displacement_check)
    max_elastic_displacement: Length

    @model_validator(mode="after")
    def _external_readable(self):
        if isinstance(self.model, str) and self.model != "builtin":
            check_external_model(Path(self.model))
        return self


def check_external_model(path: Path) -> None:
    """An external model (physics/structure/external.py) must be an .npz that reads whole with plain
    arrays (numpy refuses object arrays without pickle), or a directory holding K.mtx, M.mtx and one:
    found here, before a run starts, not mid-build. ValueError names what is wrong."""
    import zipfile

    import numpy as np

    npz = path / "model.npz" if path.is_dir() else path
    if path.is_dir():
        missing = [n for n in ("K.mtx", "M.mtx", "model.npz") if not (path / n).is_file()]
        if missing:
            raise ValueError(f"expected \"builtin\" or an external model directory with K.mtx, M.mtx, model.npz; "
                             f"{path} lacks {', '.join(missing)}")
    elif not path.is_file():
        raise ValueError(f"expected \"builtin\" or an existing external model (.npz file or directory); no file {path}")
    try:
        with zipfile.ZipFile(npz) as zf:
            bad = zf.testzip()  # reads every member and checks its CRC: a truncated file fails here
            if bad is not None:
                raise ValueError(f"member {bad} is corrupt")
            for name in zf.namelist():
                with zf.open(name) as fh:
                    version = np.lib.format.read_magic(fh)
                    read = np.lib.format.read_array_header_1_0 if version == (1, 0) else \
                        np.lib.format.read_array_header_2_0
                    _, _, dtype = read(fh)
                if dtype.hasobject:
                    raise ValueError(f"array {name.removesuffix('.npy')} holds Python objects (dtype {dtype})")
    except (zipfile.BadZipFile, EOFError, OSError, ValueError) as exc:
        raise ValueError(f"expected an external model .npz of plain numeric arrays; {npz} is not one ({exc})") from None


class Environment(_Section):
    kind: Literal["ground", "flight"]
    gravity: AccelerationGE0
    vehicle_acceleration: AccelerationGE0
    ambient_pressure: PressureGE0
    ambient_temperature: Temperature


class Vehicle(_Section):
    """Payload dynamic envelope (cylinder + cone frustum) and booster, for recontact."""

    payload_envelope_diameter: Length
    payload_envelope_cylinder_length: Length
    payload_envelope_cone_length: Length
    payload_envelope_tip_diameter: LengthGE0
    booster_diameter: Length
    booster_length: Length
    required_clearance: LengthGE0

    @model_validator(mode="after")
    def _consistent(self):
        if not self.payload_envelope_tip_diameter < self.payload_envelope_diameter:
            raise ValueError("payload_envelope_tip_diameter must be smaller than payload_envelope_diameter")
        return self


class Solver(_Section):
    dt: Time
    push_t_max: Time
    free_flight_dt: Time
    t_end: Time
    output_interval: Time

    @model_validator(mode="after")
    def _consistent(self):
        if not self.dt <= self.output_interval:
            raise ValueError("output_interval must be at least dt")
        if not self.push_t_max < self.t_end:
            raise ValueError("t_end must exceed push_t_max")
        return self


class Outputs(_Section):
    stations: list[LengthGE0] = Field(min_length=1)


class Case(_Section):
    """A validated case in SI. `name` is the built-in name or the file stem."""

    name: str
    description: str = ""
    fairing: Fairing
    joint: Joint
    detonators: list[Detonator]
    gas: Gas
    structure: Structure
    environment: Environment
    vehicle: Vehicle
    solver: Solver
    outputs: Outputs

    @model_validator(mode="after")
    def _consistent(self):
        if self.vehicle.payload_envelope_diameter >= self.fairing.diameter:
            raise ValueError("vehicle.payload_envelope_diameter must be smaller than fairing.diameter")
        height = self.fairing.length
        if max(self.outputs.stations) > height:
            raise ValueError(f"expected outputs.stations at heights within the fairing (<= {height:g} m), "
                             f"not up to {max(self.outputs.stations):g} m")
        j, sv = self.joint, self.solver
        counts = (("joint.rivets.pitch", height / j.rivets.pitch, MAX_ITEMS, "rivets per joint"),
                  ("joint.inner_vent_pitch", height / j.inner_vent_pitch, MAX_ITEMS, "inner vents per joint"),
                  ("joint.outer_vent_pitch", height / j.outer_vent_pitch, MAX_ITEMS, "outer vents per joint"),
                  ("solver.dt", sv.push_t_max / sv.dt, MAX_STEPS, "push-phase steps (push_t_max / dt)"),
                  ("solver.free_flight_dt", sv.t_end / sv.free_flight_dt, MAX_STEPS,
                   "free-flight steps (t_end / free_flight_dt)"),
                  ("solver.output_interval", sv.push_t_max / sv.output_interval, MAX_SAMPLES,
                   "push-phase samples (push_t_max / output_interval)"))
        for key, n, limit, what in counts:
            if n > limit:
                raise ValueError(f"expected at most {limit:g} {what}; {key} gives {n:.3g}")
        return self


# ----------------------------------------------------------------------------------------------
# Loading: built-in registry, extends, overrides, error messages.

SECTION_MODELS: dict[str, type[BaseModel]] = {
    name: field.annotation for name, field in Case.model_fields.items()  # type: ignore[misc]
    if isinstance(field.annotation, type) and issubclass(field.annotation, BaseModel)
}


def cases_dir() -> Path:
    return asset_dir() / "cases"


def rivet_curve_path(name: str) -> Path:
    """Path of a rivet shear curve in assets/rivets by name (without .csv)."""
    return asset_dir() / "rivets" / f"{name}.csv"


def builtin_cases() -> dict[str, Path]:
    """Built-in case names → TOML paths."""
    return {p.stem: p for p in sorted(cases_dir().glob("*.toml"))}


def builtin_descriptions() -> dict[str, str]:
    """Built-in case names → one-line description (from the resolved case)."""
    out = {}
    for name in builtin_cases():
        raw, _ = _resolve_raw(name, set())
        out[name] = str(raw.get("description", ""))
    return out


def _locate(spec: str, relative_to: Path | None) -> Path:
    known = builtin_cases()
    if spec in known:
        return known[spec]
    path = Path(spec)
    if not path.is_absolute() and relative_to is not None and not path.exists():
        path = relative_to.parent / path
    if not path.is_file():
        where = f"{relative_to}: key 'extends'" if relative_to else "case"
        raise CaseError(f"{where}: expected a built-in case name ({', '.join(known)}) or an existing TOML "
                        f"file; given {spec!r} (no such file)")
    return path


def _read_toml(path: Path) -> dict:
    try:
        with open(path, "rb") as fh:
            return tomllib.load(fh)
    except tomllib.TOMLDecodeError as exc:
        raise CaseError(f"{path}: expected valid TOML; given malformed TOML ({exc})") from None
    except UnicodeDecodeError as exc:
        raise CaseError(f"{path}: expected a UTF-8 TOML file; given a byte {exc.object[exc.start:exc.start + 1]!r} "
                        f"at offset {exc.start} that is not UTF-8") from None
    except OSError as exc:
        raise CaseError(f"{path}: expected a readable case file; given {exc.strerror}") from None


def _merge(base: dict, over: dict) -> dict:
    """Deep merge: tables merge key by key, everything else (lists included) is replaced."""
    out = copy.deepcopy(base)
    for key, value in over.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = _merge(out[key], value)
        else:
            out[key] = copy.deepcopy(value)
    return out


def _resolve_raw(spec: str, seen: set[Path], relative_to: Path | None = None) -> tuple[dict, Path]:
    path = _locate(spec, relative_to).resolve()
    if path in seen:
        raise CaseError(f"{path}: key 'extends': expected a chain without cycles; given a cycle through "
                        f"{path.name}")
    raw = _read_toml(path)
    parent = raw.pop("extends", None)
    if parent is not None:
        if not isinstance(parent, str):
            raise CaseError(f"{path}: key 'extends': expected a case name or path string; given {parent!r}")
        base, _ = _resolve_raw(parent, seen | {path}, relative_to=path)
        base.pop("name", None)
        raw = _merge(base, raw)
    return raw, path


def parse_override(text: str) -> tuple[list[str], Any]:
    """'joint.charge.strands=2' → (['joint','charge','strands'], 2). Values are TOML literals when
    they parse as such (numbers, booleans, quoted strings, arrays), else plain strings ('5 m')."""
    if "=" not in text:
        raise CaseError(f"--set {text!r}: expected dotted.key=value; given no '='")
    key, value = text.split("=", 1)
    key = key.strip()
    if not key or any(not part for part in key.split(".")):
        raise CaseError(f"--set {text!r}: expected dotted.key=value; given an empty key part")
    try:
        parsed = tomllib.loads(f"v = {value.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        parsed = value.strip()
    return key.split("."), parsed


def _apply_override(raw: dict, parts: list[str], value: Any, source: str) -> None:
    """Set raw[parts] = value, refusing keys the schema does not have."""
    model: Any = Case
    node: Any = raw
    dotted = ".".join(parts)
    for i, part in enumerate(parts):
        last = i == len(parts) - 1
        if isinstance(node, list):
            if not part.isdigit() or int(part) >= len(node):
                raise CaseError(f"{source}: --set key '{dotted}': expected an index below {len(node)}; "
                                f"given {part!r}")
            if last:
                node[int(part)] = value
                return
            node = node[int(part)]
            continue
        fields = model.model_fields if isinstance(model, type) and issubclass(model, BaseModel) else {}
        if part not in fields:
            raise CaseError(f"{source}: --set key '{dotted}': expected one of {', '.join(fields) or '(none)'}"
                            f" at '{'.'.join(parts[:i]) or 'top level'}'; given unknown key {part!r}")
        ann = fields[part].annotation
        if last:
            node[part] = value
            return
        node = node.setdefault(part, {})
        origin = getattr(ann, "__origin__", None)
        model = ann.__args__[0] if origin is list else ann


def _format_validation(err: ValidationError, path: Path) -> str:
    lines = []
    for item in err.errors():
        loc = ".".join(str(p) for p in item["loc"])
        given = item.get("input")
        kind = item["type"]
        if kind == "extra_forbidden":
            lines.append(f"{path}: key '{loc}': unknown key (expected a key of the schema); given {given!r}")
        elif kind == "missing":
            lines.append(f"{path}: key '{loc}': missing (expected a value); given nothing")
        else:
            msg = item["msg"].removeprefix("Value error, ")
            if not msg.startswith("expected"):
                msg = "expected " + msg[0].lower() + msg[1:]
            shown = given if not isinstance(given, dict) else "{...}"
            lines.append(f"{path}: key '{loc or '(top)'}': {msg}; given {shown!r}")
    return lines[0] if len(lines) == 1 else lines[0] + f" (and {len(lines) - 1} more: " + \
        "; ".join(lines[1:]) + ")"


def load_case(spec: str | Path, overrides: tuple[str, ...] | list[str] = ()) -> Case:
    """Load a built-in case by name or a TOML file, resolve `extends`, apply `--set` overrides,
    validate and convert to SI."""
    raw, path = _resolve_raw(str(spec), set())
    for text in overrides:
        parts, value = parse_override(text)
        _apply_override(raw, parts, value, str(path))
    raw.setdefault("name", path.stem)
    model = raw.get("structure", {}).get("model") if isinstance(raw.get("structure"), dict) else None
    if isinstance(model, dict):  # NASTRAN model files are relative to the case file
        for key in _MODEL_PATH_KEYS:
            if isinstance(model.get(key), str) and not Path(model[key]).is_absolute():
                model[key] = str(path.parent / model[key])
    try:
        return Case.model_validate(raw)
    except ValidationError as err:
        raise CaseError(_format_validation(err, path)) from None
    finally:
        conversions().save()  # the next process reads this case without pint


def case_to_dict(case: Case) -> dict:
    """The resolved case as plain JSON-able data (SI floats)."""
    return case.model_dump(mode="json")
