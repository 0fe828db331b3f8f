"""Units at the case boundary: parse "200 in", "10 gr/ft", "1.5 g0" into SI floats with pint.

This is the only module that touches unit objects; everything downstream sees plain floats in SI
(m, kg, s, K, rad, and their products). pint is imported when a string is first converted that no
earlier process converted (`to_si` keeps its results on disk: `Conversions`).
"""

from __future__ import annotations

import functools
import hashlib
import importlib.util
import json
import math
import os
import shutil
import sys
from pathlib import Path

from plfsep_mb.inputs.paths import cache_dir


def _import_pint():
    """pint, imported without its optional dask support: pint.compat imports dask.base whenever
    dask is installed (0.09 s CPU of every command), and the units here never meet a dask array."""
    if "pint" in sys.modules or "dask" in sys.modules:
        import pint
        return pint
    sys.modules["dask"] = None  # importlib.util.find_spec("dask") is then None: pint.compat.HAS_DASK False
    try:
        import pint
    finally:
        del sys.modules["dask"]
    return pint


def __getattr__(name: str):
    if name == "pint":  # units.pint: the module, imported on first use
        return _import_pint()
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


@functools.lru_cache(maxsize=1)
def registry() -> pint.UnitRegistry:
    """The shared pint registry, built once per process. pint keeps its parsed definitions on disk
    under cache_dir()/pint (0.02 s CPU against 0.19 s parsed afresh); a cache file it cannot read
    (cut short by a killed process) is rebuilt, and an unusable folder means no cache."""
    folder = cache_dir() / "pint"

    def build(cache_folder):
        if cache_folder is not None:
            cache_folder.mkdir(parents=True, exist_ok=True)
        return _import_pint().UnitRegistry(autoconvert_offset_to_baseunit=True, cache_folder=cache_folder)

    try:
        return build(folder)
    except Exception:  # pint/flexcache raise OSError, EOFError, UnpicklingError ... from a bad cache
        shutil.rmtree(folder, ignore_errors=True)
    try:
        return build(folder)
    except Exception:
        return build(None)


# Named dimensions used by the case schema: pint dimensionality strings, and an example for messages.
DIMENSIONS: dict[str, tuple[str, str]] = {
    "length": ("[length]", "200 in"),
    "area": ("[length]**2", "2 cm^2"),
    "second_moment": ("[length]**4", "150 cm^4"),
    "mass": ("[mass]", "1200 kg"),
    "line_mass": ("[mass]/[length]", "10 gr/ft"),
    "areal_mass": ("[mass]/[length]**2", "14 kg/m^2"),
    "density": ("[mass]/[length]**3", "1.6 g/cm^3"),
    "time": ("[time]", "2 us"),
    "frequency": ("1/[time]", "250 Hz"),
    "velocity": ("[length]/[time]", "7000 m/s"),
    "acceleration": ("[length]/[time]**2", "1.5 g0"),
    "temperature": ("[temperature]", "3788 K"),
    "pressure": ("[mass]/[length]/[time]**2", "1.1 kPa"),
    "specific_energy": ("[length]**2/[time]**2", "5.81 MJ/kg"),
    "gas_constant": ("[length]**2/[time]**2/[temperature]", "289 J/(kg*K)"),
    "heat_transfer": ("[mass]/[time]**3/[temperature]", "2000 W/(m^2*K)"),
    "thermal_effusivity": ("[mass]/[time]**2.5/[temperature]", "7500 W*s^0.5/(m^2*K)"),
    "angle": ("", "15 deg"),
    "angular_rate": ("1/[time]", "19 deg/s"),
}


#: SI unit shown for each named dimension (the unit of the floats a Case holds).
SI_UNITS: dict[str, str] = {
    "length": "m", "area": "m^2", "second_moment": "m^4", "mass": "kg", "line_mass": "kg/m",
    "areal_mass": "kg/m^2", "density": "kg/m^3", "time": "s", "frequency": "Hz", "velocity": "m/s",
    "acceleration": "m/s^2", "temperature": "K", "pressure": "Pa", "specific_energy": "J/kg",
    "gas_constant": "J/(kg K)", "heat_transfer": "W/(m^2 K)", "angle": "rad",
    "thermal_effusivity": "W s^0.5/(m^2 K)",
    "angular_rate": "rad/s",
}


class UnitError(ValueError):
    """A value that is not a quantity of the expected dimension."""


class Conversions:
    """The results of `to_si` (value string and dimension → SI float) of earlier processes, in one JSON
    file under cache_dir()/pint named by this module's source and the installed pint: a case whose
    quantities were all converted before is read without importing pint (0.1 s of every command,
    measured). Only conversions that succeeded are kept (an error is pint's, every time); `save`
    merges the new ones into the file atomically; an unreadable file is an empty one; past
    MAX_ENTRIES (e.g. a study's many overrides) the file starts again."""

    MAX_ENTRIES = 5_000  # ~0.3 MB of JSON, read in ~3 ms

    def __init__(self, path: Path | None):
        self.path, self.new = path, {}
        self.known = self._read()

    def _read(self) -> dict:
        if self.path is None:
            return {}
        try:
            data = json.loads(self.path.read_text(encoding="utf-8"))
        except (OSError, ValueError):
            return {}
        return {k: v for k, v in data.items() if isinstance(v, float)} if isinstance(data, dict) else {}

    def get(self, value: str, dimension: str) -> float | None:
        return self.known.get(f"{dimension}:{value}")

    def add(self, value: str, dimension: str, x: float) -> None:
        self.known[f"{dimension}:{value}"] = self.new[f"{dimension}:{value}"] = x

    def save(self) -> None:
        if not self.new or self.path is None:
            return
        merged = self._read()
        merged = {**(merged if len(merged) + len(self.new) <= self.MAX_ENTRIES else {}), **self.new}
        tmp = self.path.with_name(f".{self.path.name}.{os.getpid()}.tmp")
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            tmp.write_text(json.dumps(merged), encoding="utf-8")
            os.replace(tmp, self.path)
            self.new = {}
        except (OSError, ValueError):
            pass  # an unwritable cache: converted by pint each time
        finally:
            tmp.unlink(missing_ok=True)


@functools.lru_cache(maxsize=1)
def conversions() -> Conversions:
    """The process's Conversions, named by the bytes of this module and the installed pint's
    __init__.py and default_en.txt (path, size and time: a reinstall, an upgrade or an edited unit
    definition names another file)."""
    spec = importlib.util.find_spec("pint")
    if spec is None or spec.origin is None:
        return Conversions(None)
    # pint's package file and its unit definitions (an edited default_en.txt names another file too)
    stamps = []
    for f in (Path(spec.origin), Path(spec.origin).with_name("default_en.txt")):
        try:
            st = os.stat(f)
            stamps.append(f"{f}:{st.st_size}:{st.st_mtime_ns}")
        except OSError:
            stamps.append(f"{f}:missing")
    key = hashlib.sha256(Path(__file__).read_bytes() + ";".join(stamps).encode())
    return Conversions(cache_dir() / "pint" / f"to_si-{key.hexdigest()[:24]}.json")


def to_si(value: object, dimension: str) -> float:
    """Convert a string with units (e.g. "200 in") to a float in SI base units.

    `dimension` is a key of DIMENSIONS. Angles must name an angle unit (deg, rad) and come back
    in radians; a bare number is refused for every dimensional quantity so that no unit is
    silently assumed. A string converted before (`conversions`) gives the same float without pint.
    """
    pint_dim, example = DIMENSIONS[dimension]
    if isinstance(value, bool) or not isinstance(value, str):
        raise UnitError(f"a {dimension.replace('_', ' ')} as a string with units, e.g. {example!r}")
    known = conversions().get(value, dimension)
    if known is not None:
        return known
    x = _pint_to_si(value, dimension, pint_dim, example)
    if math.isfinite(x):
        conversions().add(value, dimension, x)
    return x


def _pint_to_si(value: str, dimension: str, pint_dim: str, example: str) -> float:
    """to_si by pint (a string not converted before)."""
    pint = _import_pint()
    ureg = registry()
    try:
        q = ureg.Quantity(value.strip())
    except Exception as exc:  # pint raises several unrelated types for unparsable text
        raise UnitError(
            f"a {dimension.replace('_', ' ')} with units, e.g. {example!r} (could not parse: {exc})"
        ) from None
    if not isinstance(q, pint.Quantity) or q.unitless:
        raise UnitError(f"a {dimension.replace('_', ' ')} with units, e.g. {example!r} (no unit given)")
    if dimension == "angle":
        if not q.check(ureg.radian.dimensionality) or str(q.units) == "dimensionless":
            raise UnitError(f"an angle with units, e.g. {example!r}")
        return float(q.to(ureg.radian).magnitude)
    if dimension == "angular_rate":  # like an angle, the angle unit must be named ("19 deg/s", not "19 1/s")
        named = any(w in str(q.units) for w in ("radian", "degree", "revolution", "turn", "arc"))
        if not named or q.dimensionality != ureg.get_dimensionality(pint_dim):
            raise UnitError(f"an angular rate with an angle unit, e.g. {example!r}")
        return float(q.to(ureg.radian / ureg.second).magnitude)
    if q.dimensionality != ureg.get_dimensionality(pint_dim):
        raise UnitError(
            f"a {dimension.replace('_', ' ')} ({pint_dim}), e.g. {example!r}; "
            f"{value!r} has dimension {q.dimensionality}"
        )
    return float(q.to_base_units().magnitude)


def unit_system(text: str) -> tuple[float, float, float]:
    """SI values (m, N, s) of a model's unit system "length, force, time", e.g. "in, lbf, s",
    "mm, N, s"; "SI" is "m, N, s". Raises UnitError naming the part that is wrong."""
    parts = ["m", "N", "s"] if text.strip().upper() == "SI" else [p.strip() for p in text.split(",")]
    if len(parts) != 3:
        raise UnitError(f'a unit system "length, force, time", e.g. "in, lbf, s" or "SI"; '
                        f"given {text!r}")
    ureg = registry()
    out = []
    for part, dim, name in zip(parts, ("[length]", "[length]*[mass]/[time]**2", "[time]"),
                               ("length", "force", "time")):
        try:
            q = ureg.Quantity(1.0, part)
        except Exception:
            raise UnitError(f"a {name} unit in {text!r}; could not parse {part!r}") from None
        if q.dimensionality != ureg.get_dimensionality(dim):
            raise UnitError(f"a {name} unit as part {len(out) + 1} of {text!r}; {part!r} is "
                            f"{q.dimensionality}")
        out.append(float(q.to_base_units().magnitude))
    return out[0], out[1], out[2]
