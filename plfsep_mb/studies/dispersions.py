"""Dispersions for Monte Carlo studies: a TOML schema, its validation, and per-run sampling.

A dispersion file is TOML with a `[dispersions]` table; each sub-table is keyed by the (quoted)
dotted key it disperses and gives a distribution::

    description = "..."

    [dispersions."joint.charge.core_load"]
    distribution = "normal"          # normal | uniform | truncnormal
    three_sigma = "5 %"              # relative: a percentage of the nominal value

    [dispersions."detonators.*.delay"]
    distribution = "normal"
    three_sigma = "50 us"            # absolute: a quantity of the key's dimension (parsed by to_si)

Spreads and bounds are written like case values: a percentage ("5 %") makes the perturbation
relative (value = nominal * (1 + x)); a quantity with units ("50 us") makes it absolute
(value = nominal + x) and must have the dimension of the key; a bare number is accepted only as an
absolute perturbation of a dimensionless key (no unit is ever assumed). Distributions, all centred
on the nominal value: `normal` (three_sigma), `uniform` (low, high), `truncnormal` (three_sigma,
low, high: a normal cut to [low, high]).

Keys: any float field of the case (e.g. `joint.rivets.strength_scale`, `detonators.2.delay`), plus
the special keys

* `detonators.*.delay`    one independent draw per detonator (absolute time). Only relative timing
  is physical, so the delays are re-referenced: the earliest enabled detonator fires at the nominal
  earliest delay (which also keeps every delay >= 0, as the case requires);
* `joint.inner_vent_area`, `joint.outer_vent_area`   relative area of the vent holes: the hole
  diameter scales by sqrt(1 + x);
* `sectors.*.mass`        one draw per sector, relative; applied as run_case's sector_mass_scale;
* `sectors.*.cg`          three draws per sector along its (e_r, e_t, e_z) axes (absolute length),
  applied as run_case's sector_cg_offset in vehicle axes (the modes are not rebuilt).

Run i of a study with seed S draws from `numpy.random.default_rng([S, i])`, one variate after the
other in file order, so a run's sample depends only on (S, i, the file), never on the number of
workers or the order in which runs finish.
"""

from __future__ import annotations

import math
import re
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any, Literal, Union

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError
from scipy.special import ndtr, ndtri

from plfsep_mb.inputs.case import Case, CaseError, SIUnit
from plfsep_mb.physics.geometry import SECTORS, sector_axes
from plfsep_mb.inputs.paths import asset_dir
from plfsep_mb.inputs.units import SI_UNITS, UnitError, to_si


class DispersionError(CaseError):
    """A dispersion file or key that cannot be used (a CaseError, so the CLI exits with code 2)."""


def dispersions_dir() -> Path:
    """assets/dispersions: the built-in dispersion sets."""
    return asset_dir() / "dispersions"


DEFAULT_DISPERSIONS = "titan4-default"

# Special keys: name -> (mode allowed, dimension of an absolute spread, per-variate column suffixes).
SPECIAL_KEYS = {
    "detonators.*.delay": ("absolute", "time"),
    "joint.inner_vent_area": ("relative", None),
    "joint.outer_vent_area": ("relative", None),
    "sectors.*.mass": ("relative", None),
    "sectors.*.cg": ("absolute", "length"),
}
CG_AXES = ("r", "t", "z")
# sections the modal model is built from (structure/build.py): not dispersible per run
MODAL_SECTIONS = ("fairing", "structure")

# ----------------------------------------------------------------------------------------------
# File schema (raw values; spreads are resolved against the key's dimension afterwards)

RawValue = Union[str, float]


class _Dist(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, strict=False)
    note: str = ""


class NormalSpec(_Dist):
    """Normal distribution centred on the nominal value, given by its 3-sigma spread."""

    distribution: Literal["normal"]
    three_sigma: RawValue


class UniformSpec(_Dist):
    """Uniform distribution of the perturbation between low and high."""

    distribution: Literal["uniform"]
    low: RawValue
    high: RawValue


class TruncNormalSpec(_Dist):
    """Normal (3-sigma spread) centred on the nominal value, truncated to [low, high]."""

    distribution: Literal["truncnormal"]
    three_sigma: RawValue
    low: RawValue
    high: RawValue


DistSpec = Annotated[Union[NormalSpec, UniformSpec, TruncNormalSpec], Field(discriminator="distribution")]


class DispersionFile(BaseModel):
    """Top level of a dispersion TOML file."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    description: str = ""
    dispersions: dict[str, DistSpec] = Field(min_length=1)


# ----------------------------------------------------------------------------------------------
# Resolved parameters


@dataclass(frozen=True)
class Parameter:
    """One dispersed key, resolved: mode, SI spread, and the sample columns it produces."""

    key: str
    distribution: str
    mode: str                 # "relative" (fraction of nominal) or "absolute" (SI offset)
    unit: str                 # unit of the sampled perturbation: "1" for relative, else SI
    sigma: float | None       # standard deviation of the underlying normal (normal, truncnormal)
    low: float | None
    high: float | None
    columns: tuple[str, ...]  # one per variate: "p.<key>" or "p.detonators.3.delay", "p.sectors.S1.cg_r"
    note: str = ""

    def draw(self, rng: np.random.Generator) -> float:
        """One variate of the perturbation (one generator call per variate, in a fixed order)."""
        if self.distribution == "normal":
            return float(self.sigma * rng.standard_normal())
        u = float(rng.random())
        if self.distribution == "uniform":
            return float(self.low + u * (self.high - self.low))
        # inverse-CDF sampling of the truncated normal (one uniform per variate, exact)
        a, b = ndtr(self.low / self.sigma), ndtr(self.high / self.sigma)
        return float(self.sigma * ndtri(a + u * (b - a)))


@dataclass(frozen=True)
class Sample:
    """One run's inputs: the sampled perturbations and how they apply to the base case."""

    index: int
    values: dict[str, float]                 # column -> perturbation (fraction or SI offset)
    overrides: tuple[str, ...]               # --set style, through load_case's validation
    sector_mass_scale: tuple[float, float, float]
    sector_cg_offset: tuple[tuple[float, float, float], ...]  # (3, 3) m, vehicle axes


@dataclass(frozen=True)
class Dispersions:
    """A validated dispersion set (file order kept: it fixes the order of the draws)."""

    source: str
    description: str
    parameters: tuple[Parameter, ...]

    @property
    def columns(self) -> dict[str, str]:
        """Sample column -> unit of the perturbation ("1" = fraction of nominal)."""
        return {c: p.unit for p in self.parameters for c in p.columns}

    def check_against(self, case: Case) -> None:
        """Raise DispersionError if a key does not fit `case` (e.g. a detonator index beyond the list)."""
        data = case.model_dump()
        for p in self.parameters:
            if p.key in SPECIAL_KEYS:
                continue
            try:
                _lookup(data, p.key)
            except (KeyError, IndexError):
                raise DispersionError(f"{self.source}: key 'dispersions.{p.key}': expected a key present "
                                      f"in case {case.name!r}; given {p.key!r} (not in the case)") from None

    def sample(self, case: Case, seed: int, index: int) -> Sample:
        """The sample of run `index` of a study with `seed`, applied to the base `case`."""
        rng = np.random.default_rng([int(seed), int(index)])
        data = case.model_dump()
        values: dict[str, float] = {}
        overrides: list[str] = []
        mass_scale = np.ones(3)
        cg_offset = np.zeros((3, 3))
        units = _dotted_units()
        for p in self.parameters:
            draws = [p.draw(rng) for _ in p.columns]
            values.update(zip(p.columns, draws))
            if p.key == "sectors.*.mass":
                mass_scale *= 1.0 + np.asarray(draws)
            elif p.key == "sectors.*.cg":
                for k, name in enumerate(SECTORS):
                    axes = np.stack(sector_axes(name))        # rows e_r, e_t, e_z in vehicle axes
                    cg_offset[k] += np.asarray(draws[3 * k: 3 * k + 3]) @ axes
            elif p.key == "detonators.*.delay":
                if len(draws) != len(case.detonators):
                    raise DispersionError(f"{self.source}: key 'dispersions.detonators.*.delay': expected "
                                          f"{len(draws)} detonators in the case; given "
                                          f"{len(case.detonators)}")
                overrides += _detonator_overrides(case, draws)
            elif p.key in ("joint.inner_vent_area", "joint.outer_vent_area"):
                field = p.key.replace("_area", "_diameter")
                # vent area ~ d^2: a relative area change x scales the diameter by sqrt(1 + x)
                d = _lookup(data, field) * math.sqrt(max(1.0 + draws[0], 0.0))
                overrides.append(_override(field, d, units))
            else:
                nominal = _lookup(data, p.key)
                value = nominal * (1.0 + draws[0]) if p.mode == "relative" else nominal + draws[0]
                overrides.append(_override(p.key, value, units))
        return Sample(index=int(index), values=values, overrides=tuple(overrides),
                      sector_mass_scale=tuple(float(x) for x in mass_scale),
                      sector_cg_offset=tuple(tuple(float(x) for x in row) for row in cg_offset))


def _detonator_overrides(case: Case, offsets: list[float]) -> list[str]:
    nominal = np.array([d.delay for d in case.detonators], dtype=float)
    delays = nominal + np.asarray(offsets)
    live = np.array([d.enabled for d in case.detonators])
    if live.any():
        # only relative timing is physical: the earliest live detonator keeps the nominal earliest delay
        delays += nominal[live].min() - delays[live].min()
    delays = np.maximum(delays, 0.0)  # a disabled detonator never fires; keep its delay valid
    return [f"detonators.{i}.delay={float(d)!r} s" for i, d in enumerate(delays)]


def _override(key: str, value: float, units: dict[str, str]) -> str:
    unit = units.get(re.sub(r"\.\d+\.", ".*.", key))
    # repr round-trips the float exactly; the SI unit converts with factor 1
    value = float(value)
    return f"{key}={value!r} {unit}" if unit else f"{key}={value!r}"


def _lookup(data: Any, key: str) -> float:
    node = data
    for part in key.split("."):
        node = node[int(part)] if isinstance(node, list) else node[part]
    return float(node)


# ----------------------------------------------------------------------------------------------
# Key resolution against the Case schema


def _dotted_units() -> dict[str, str]:
    from plfsep_mb.inputs.case import field_units

    return field_units()


def _field_dimension(key: str) -> tuple[bool, str | None]:
    """(is a float field?, named dimension or None for a dimensionless float) of a dotted case key."""
    model: Any = Case
    parts = key.split(".")
    i = 0
    while i < len(parts):
        part = parts[i]
        fields = model.model_fields if isinstance(model, type) and issubclass(model, BaseModel) else {}
        if part not in fields:
            raise KeyError(part)
        field = fields[part]
        ann = field.annotation
        last = i == len(parts) - 1
        if getattr(ann, "__origin__", None) is list:
            inner = ann.__args__[0]
            if last or not parts[i + 1].isdigit():
                raise KeyError(part)
            i += 2
            if isinstance(inner, type) and issubclass(inner, BaseModel):
                if i >= len(parts):
                    raise KeyError(part)
                model = inner
                continue
            ann, field = inner, None
            last = i >= len(parts)
            if not last:
                raise KeyError(part)
        else:
            i += 1
        if last:
            marks = [m for m in (field.metadata if field is not None else ()) if isinstance(m, SIUnit)]
            marks += [m for m in getattr(ann, "__metadata__", ()) if isinstance(m, SIUnit)]
            if marks:
                dims = [d for d, u in SI_UNITS.items() if u == marks[0].unit]
                return True, dims[0]
            return ann is float, None
        model = ann
    raise KeyError(key)


_PERCENT = re.compile(r"^\s*([-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?)\s*%\s*$")


def _parse_value(raw: RawValue, dimension: str | None, allowed: str | None) -> tuple[str, float]:
    """(mode, SI value) of a spread or bound; raises ValueError('expected ...')."""
    if isinstance(raw, str):
        m = _PERCENT.match(raw)
        if m:
            if allowed == "absolute":
                raise ValueError(f"expected an absolute {dimension} with units "
                                 "(this key takes no percentage)")
            return "relative", float(m.group(1)) / 100.0
        if allowed == "relative":
            raise ValueError("expected a percentage of the nominal value, e.g. '5 %'")
        if dimension is None:
            raise ValueError("expected a percentage ('5 %') or a bare number (the key is dimensionless)")
        try:
            return "absolute", to_si(raw, dimension)
        except UnitError as exc:
            raise ValueError(f"expected {exc}" if allowed == "absolute" else
                             f"expected a percentage ('5 %') or {exc}") from None
    if isinstance(raw, bool):
        raise ValueError("expected a percentage ('5 %') or a quantity with units")
    if dimension is not None or allowed == "relative":
        what = "a percentage of the nominal value, e.g. '5 %'" if allowed == "relative" or dimension is None \
            else (f"a percentage ('5 %') or a {dimension.replace('_', ' ')} with units "
                  "(a bare number has no unit)")
        raise ValueError(f"expected {what}")
    return "absolute", float(raw)


def _resolve(key: str, spec: _Dist, source: str, n_detonators: int) -> Parameter:
    def where(sub: str = "") -> str:
        return f"{source}: key 'dispersions.{key}{'.' + sub if sub else ''}'"

    if key in SPECIAL_KEYS:
        allowed, dimension = SPECIAL_KEYS[key]
    else:
        try:
            is_float, dimension = _field_dimension(key)
        except KeyError:
            specials = ", ".join(SPECIAL_KEYS)
            raise DispersionError(f"{where()}: expected a dotted case key (e.g. 'joint.charge.core_load', "
                                  f"'detonators.2.delay') or a special key ({specials}); given unknown key "
                                  f"{key!r}") from None
        if key.split(".")[0] in MODAL_SECTIONS:
            raise DispersionError(f"{where()}: expected a key that leaves the sector modal model unchanged "
                                  f"(a study builds it once and shares it; {', '.join(MODAL_SECTIONS)} keys "
                                  f"would need one per run); given {key!r} (disperse the sector mass and "
                                  f"c.g. with sectors.*.mass / sectors.*.cg)")
        if not is_float:
            raise DispersionError(f"{where()}: expected a key holding one number (a quantity or a float); "
                                  f"given {key!r}, which is not a single float")
        allowed = None
    modes, vals = {}, {}
    for name in ("three_sigma", "low", "high"):
        raw = getattr(spec, name, None)
        if raw is None:
            continue
        try:
            modes[name], vals[name] = _parse_value(raw, dimension, allowed)
        except ValueError as exc:
            raise DispersionError(f"{where(name)}: {exc}; given {raw!r}") from None
    if len(set(modes.values())) > 1:
        raise DispersionError(f"{where()}: expected all of {', '.join(modes)} relative (%) or all absolute; "
                              f"given a mix ({', '.join(f'{k}={getattr(spec, k)!r}' for k in modes)})")
    mode = next(iter(modes.values()))
    sigma = vals["three_sigma"] / 3.0 if "three_sigma" in vals else None
    if sigma is not None and not sigma > 0:
        raise DispersionError(f"{where('three_sigma')}: expected a positive spread; "
                              f"given {spec.three_sigma!r}")
    low, high = vals.get("low"), vals.get("high")
    if low is not None and not low < high:
        raise DispersionError(f"{where()}: expected low < high; given low={spec.low!r}, high={spec.high!r}")
    if spec.distribution == "truncnormal" and not (low <= 0.0 <= high):
        raise DispersionError(f"{where()}: expected low <= 0 <= high (the normal is centred on the nominal "
                              f"value); given low={spec.low!r}, high={spec.high!r}")
    if mode == "relative" and low is not None and low <= -1.0:
        raise DispersionError(f"{where('low')}: expected a relative bound above -100 %; given {spec.low!r}")
    if key == "sectors.*.mass":
        columns = tuple(f"p.sectors.{s}.mass" for s in SECTORS)
    elif key == "sectors.*.cg":
        columns = tuple(f"p.sectors.{s}.cg_{a}" for s in SECTORS for a in CG_AXES)
    elif key == "detonators.*.delay":
        columns = tuple(f"p.detonators.{i}.delay" for i in range(n_detonators))
    else:
        columns = (f"p.{key}",)
    unit = "1" if mode == "relative" else (SI_UNITS[dimension] if dimension else "1")
    return Parameter(key=key, distribution=spec.distribution, mode=mode, unit=unit, sigma=sigma, low=low,
                     high=high, columns=columns, note=spec.note)


def _format(err: ValidationError, source: str) -> str:
    lines = []
    for item in err.errors():
        loc = [str(p) for p in item["loc"]]
        # drop the discriminator tag pydantic inserts into the location
        loc = [p for i, p in enumerate(loc) if not (i == 2 and p in ("normal", "uniform", "truncnormal"))]
        dotted = ".".join(loc[:1] + ([f"{loc[1]}"] if len(loc) > 1 else []) + loc[2:])
        kind, given = item["type"], item.get("input")
        if kind == "extra_forbidden":
            lines.append(f"{source}: key '{dotted}': unknown key (expected one of distribution, three_sigma, "
                         f"low, high, note, as the distribution needs); given {given!r}")
        elif kind == "missing":
            lines.append(f"{source}: key '{dotted}': missing (expected a value); given nothing")
        elif kind.startswith("union_tag"):
            tag = given.get("distribution") if isinstance(given, dict) else given
            lines.append(f"{source}: key '{dotted}.distribution': expected 'normal', 'uniform' or "
                         f"'truncnormal'; given {tag!r}")
        else:
            lines.append(f"{source}: key '{dotted}': expected {item['msg'][0].lower() + item['msg'][1:]}; "
                         f"given {given!r}")
    if len(lines) == 1:
        return lines[0]
    return lines[0] + f" (and {len(lines) - 1} more: " + "; ".join(lines[1:]) + ")"


def parse_dispersions(data: dict, source: str = "dispersions", n_detonators: int = 6) -> Dispersions:
    """Validate raw TOML data (the whole file) into a Dispersions set; raises DispersionError.

    `n_detonators`: length of the case's detonator list (one draw each for `detonators.*.delay`)."""
    try:
        raw = DispersionFile.model_validate(data)
    except ValidationError as err:
        raise DispersionError(_format(err, source)) from None
    params = tuple(_resolve(k, spec, source, n_detonators) for k, spec in raw.dispersions.items())
    return Dispersions(source=source, description=raw.description, parameters=params)


def locate_dispersions(spec: str | Path | None) -> Path:
    """A dispersion file path from a built-in name (assets/dispersions/<name>.toml), a path, or None
    (the default set)."""
    spec = DEFAULT_DISPERSIONS if spec is None else str(spec)
    builtin = dispersions_dir() / f"{spec}.toml"
    if builtin.is_file():
        return builtin
    path = Path(spec)
    if not path.is_file():
        known = ", ".join(sorted(p.stem for p in dispersions_dir().glob("*.toml")))
        raise DispersionError(f"dispersions: expected a built-in dispersion set ({known}) or an existing "
                              f"TOML file; given {spec!r} (no such file)")
    return path


def load_dispersions(spec: str | Path | None = None, case: Case | None = None) -> Dispersions:
    """Load and validate a dispersion file (built-in name, path, or None for the default set); with
    `case`, also check that every key exists in it and size the per-detonator draws to its list."""
    path = locate_dispersions(spec)
    try:
        with open(path, "rb") as fh:
            data = tomllib.load(fh)
    except tomllib.TOMLDecodeError as exc:
        raise DispersionError(f"{path}: expected valid TOML; given malformed TOML ({exc})") from None
    disp = parse_dispersions(data, str(path), n_detonators=len(case.detonators) if case is not None else 6)
    if case is not None:
        disp.check_against(case)
    return disp
