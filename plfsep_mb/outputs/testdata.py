"""Measured test data: `TEST.toml` (units on every value) → validated `TestData` in SI.

The one format for measured data (DESIGN 4), read by `plfsep compare` and by `plfsep calibrate`.
Layout (every dimensional value a string with units, parsed once here with pint):

    [test]      name, description, synthetic (bool: true for made-up data), case (informational)
    [time]      trigger_offset: the test-clock time at which the detonators fired (default "0 s");
                model time t = t_test - trigger_offset (the model detonates at t = 0)
    [pressure]  kind = "gauge" | "absolute"; chamber_pressure (required for gauge data: absolute =
                gauge + chamber_pressure); defaults for the traces: file (CSV, relative to the TOML),
                time_column, time_unit, pressure_unit
    [[pressure.traces]]  joint ("J1".."J3"), station (height above the fairing base, e.g. "437 in"),
                column; optional file / time_column / time_unit / pressure_unit of its own
                (one wide CSV, or one CSV per joint and station)
    [[sectors]] name ("S1".."S3"), cg_velocity, pitch_rate, release_time: each optional, each
                {value = "...", uncertainty = "..."} (standard uncertainty, 1 sigma)
    [mean]      cg_velocity, pitch_rate (the sector average, as the paper's Table 1 gives it)
    [[arrivals]] joint, station, time = {value, uncertainty}: detonation-front arrival time

CSV files: a header line with the column names, then numbers; lines starting with '#' are comments.
Bad input raises TestDataError (a CaseError: the CLI exits 2 with one line naming the file, the key,
what was expected and what was given).
"""

from __future__ import annotations

import csv
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal, Optional

import numpy as np
from pydantic import BaseModel, ConfigDict, ValidationError, model_validator

from plfsep_mb.inputs.case import CaseError, _format_validation, _quantity
from plfsep_mb.inputs.units import UnitError, to_si
from plfsep_mb.physics.geometry import station_labels

MIN_SAMPLES = 16


class TestDataError(CaseError):
    """A TEST.toml (or one of its CSV files) that cannot be used: file, key, expected, given."""

    __test__ = False  # not a pytest class


Time = _quantity("time")
Uncertainty = {"velocity": _quantity("velocity", gt=0), "angular_rate": _quantity("angular_rate", gt=0),
               "time": _quantity("time", gt=0)}
PressureGE0 = _quantity("pressure", ge=0)
Height = _quantity("length", ge=0)


class _Section(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class VelocityValue(_Section):
    value: _quantity("velocity")
    uncertainty: Uncertainty["velocity"]


class RateValue(_Section):
    value: _quantity("angular_rate")
    uncertainty: Uncertainty["angular_rate"]


class TimeValue(_Section):
    value: Time
    uncertainty: Uncertainty["time"]


class TestInfo(_Section):
    __test__ = False
    name: str
    description: str = ""
    synthetic: bool = False
    case: str = ""


class TimeSection(_Section):
    trigger_offset: Time = 0.0


def _unit_factor(unit: str, dimension: str) -> float:
    """SI value of one `unit` (e.g. 'ms' → 1e-3); ValueError with the expectation if it is not one."""
    try:
        return to_si(f"1 {unit}", dimension)
    except UnitError as exc:
        raise ValueError(f"expected a {dimension} unit name such as {'ms' if dimension == 'time' else 'psi'}"
                         f" ({exc})") from None


class Trace(_Section):
    joint: Literal["J1", "J2", "J3"]
    station: Height
    column: str
    file: Optional[str] = None
    time_column: Optional[str] = None
    time_unit: Optional[str] = None
    pressure_unit: Optional[str] = None


class PressureSection(_Section):
    kind: Literal["gauge", "absolute"]
    chamber_pressure: Optional[PressureGE0] = None
    file: Optional[str] = None
    time_column: Optional[str] = None
    time_unit: Optional[str] = None
    pressure_unit: Optional[str] = None
    traces: list[Trace]

    @model_validator(mode="after")
    def _check(self):
        if self.kind == "gauge" and self.chamber_pressure is None:
            raise ValueError("expected chamber_pressure (e.g. '1.1 kPa') with gauge data")
        seen = set()
        for i, t in enumerate(self.traces):
            for key in ("file", "time_column", "time_unit", "pressure_unit"):
                if getattr(t, key) is None and getattr(self, key) is None:
                    raise ValueError(f"expected traces.{i}.{key} or a default pressure.{key}")
            for key, dim in (("time_unit", "time"), ("pressure_unit", "pressure")):
                _unit_factor(getattr(t, key) or getattr(self, key), dim)
            ident = (t.joint, round(t.station, 4))
            if ident in seen:
                raise ValueError(f"expected one trace per joint and station; traces.{i} repeats "
                                 f"{t.joint} at {t.station / 0.0254:g} in")
            seen.add(ident)
        return self


class SectorMeasured(_Section):
    name: Literal["S1", "S2", "S3"]
    cg_velocity: Optional[VelocityValue] = None
    pitch_rate: Optional[RateValue] = None
    release_time: Optional[TimeValue] = None


class MeanMeasured(_Section):
    cg_velocity: Optional[VelocityValue] = None
    pitch_rate: Optional[RateValue] = None


class Arrival(_Section):
    joint: Literal["J1", "J2", "J3"]
    station: Height
    time: TimeValue


class TestFile(_Section):
    """The TEST.toml schema."""

    __test__ = False
    test: TestInfo
    time: TimeSection = TimeSection()
    pressure: Optional[PressureSection] = None
    sectors: list[SectorMeasured] = []
    mean: Optional[MeanMeasured] = None
    arrivals: list[Arrival] = []


@dataclass(frozen=True)
class MeasuredTrace:
    """One measured station-pressure trace in SI: time on the model clock (s), absolute pressure (Pa)."""

    joint: str
    station_m: float
    time_s: np.ndarray
    pressure_abs_Pa: np.ndarray
    source: str  # "file.csv:column"

    @property
    def label(self) -> str:
        """'J1@437' (station in whole inches, as summary.json's peak_pressure_bar keys)."""
        return f"{self.joint}@{station_labels([self.station_m])[0]}"


@dataclass(frozen=True)
class TestData:
    """A validated TEST.toml in SI (plain floats and arrays)."""

    __test__ = False
    path: Path
    spec: TestFile
    traces: list[MeasuredTrace] = field(default_factory=list)

    @property
    def trigger_offset_s(self) -> float:
        return self.spec.time.trigger_offset


def _read_csv(path: Path, source: Path, key: str) -> tuple[list[str], np.ndarray]:
    """Header names and the (rows, columns) float array of a CSV file (comments '#')."""
    if not path.is_file():
        raise TestDataError(f"{source}: key '{key}': expected an existing CSV file; given {str(path)!r} "
                            f"(no such file)")
    lines = [ln for ln in path.read_text().splitlines() if ln.strip() and not ln.lstrip().startswith("#")]
    if len(lines) < 2:
        raise TestDataError(f"{path}: key '{key}': expected a header line and data rows; given {len(lines)} line(s)")
    rows = list(csv.reader(lines))
    header = [h.strip() for h in rows[0]]
    try:
        data = np.array([[float(x) for x in r] for r in rows[1:]], dtype=float)
    except ValueError as exc:
        raise TestDataError(f"{path}: key '{key}': expected numbers below the header; given {exc}") from None
    if data.ndim != 2 or data.shape[1] != len(header):
        raise TestDataError(f"{path}: key '{key}': expected {len(header)} values on every row; given rows of "
                            f"unequal length")
    return header, data


def _trace(spec: PressureSection, i: int, t: Trace, source: Path, cache: dict) -> MeasuredTrace:
    key = f"pressure.traces.{i}"
    fname = t.file or spec.file
    path = Path(fname) if Path(fname).is_absolute() else source.parent / fname
    if path not in cache:
        cache[path] = _read_csv(path, source, f"{key}.file")
    header, data = cache[path]
    cols = {}
    for what, name in (("time_column", t.time_column or spec.time_column), ("column", t.column)):
        if name not in header:
            raise TestDataError(f"{source}: key '{key}.{what}': expected a column of {path.name} "
                                f"({', '.join(header)}); given {name!r}")
        cols[what] = data[:, header.index(name)]
    time = cols["time_column"] * _unit_factor(t.time_unit or spec.time_unit, "time")
    p = cols["column"] * _unit_factor(t.pressure_unit or spec.pressure_unit, "pressure")
    if time.size < MIN_SAMPLES:
        raise TestDataError(f"{path}: key '{key}': expected at least {MIN_SAMPLES} samples; given {time.size}")
    if not (np.all(np.isfinite(time)) and np.all(np.isfinite(p))):
        raise TestDataError(f"{path}: key '{key}.column': expected finite numbers; given NaN or inf")
    if np.any(np.diff(time) <= 0):
        raise TestDataError(f"{path}: key '{key}.time_column': expected strictly increasing times; given a "
                            f"time that repeats or goes back")
    if spec.kind == "gauge":
        p = p + spec.chamber_pressure
    return MeasuredTrace(joint=t.joint, station_m=t.station, time_s=time, pressure_abs_Pa=p,
                         source=f"{path.name}:{t.column}")


def load_test(path) -> TestData:
    """Read and validate a TEST.toml and its CSV traces (raises TestDataError)."""
    path = Path(path)
    try:
        with open(path, "rb") as fh:
            raw = tomllib.load(fh)
    except tomllib.TOMLDecodeError as exc:
        raise TestDataError(f"{path}: expected valid TOML; given malformed TOML ({exc})") from None
    except OSError as exc:
        raise TestDataError(f"{path}: expected a readable TEST.toml; given {exc.strerror}") from None
    try:
        spec = TestFile.model_validate(raw)
    except ValidationError as err:
        raise TestDataError(_format_validation(err, path)) from None
    traces = []
    if spec.pressure is not None:
        cache: dict = {}
        for i, t in enumerate(spec.pressure.traces):
            mt = _trace(spec.pressure, i, t, path, cache)
            # test clock → model clock: the model detonates at t = 0
            traces.append(MeasuredTrace(mt.joint, mt.station_m, mt.time_s - spec.time.trigger_offset,
                                        mt.pressure_abs_Pa, mt.source))
    if not traces and not spec.sectors and spec.mean is None and not spec.arrivals:
        raise TestDataError(f"{path}: key '(top)': expected measured data ([pressure], [[sectors]], [mean] or "
                            f"[[arrivals]]); given none")
    return TestData(path=path, spec=spec, traces=traces)
