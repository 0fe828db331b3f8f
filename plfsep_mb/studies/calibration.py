"""Bayesian calibration on measured data: `plfsep calibrate SPEC.toml --out DIR`.

SPEC.toml (every path relative to the spec; README "Calibrating on your own test"):

    [calibration]  case (built-in name or TOML path), set (fixed --set overrides), model ("push-phase":
                   the simulator without the free flight; "analytic-stand-in": the cheap analytic summary
                   of plfsep_mb.studies.montecarlo, for trying a spec out), seed
    [data]         file (a TEST.toml, plfsep_mb/outputs/testdata.py), observables ("mean.cg_velocity",
                   "mean.pitch_rate", "S1.cg_velocity", "S2.release_time", ...), uncertainty_scale
                   (multiplies the TEST.toml standard uncertainties)
    [discrepancy]  optional model-discrepancy sd per observable: "2 %" of the measured value, or with units
    [[parameters]] key (dotted case key), unit, prior (uniform | log-uniform | normal | truncated-normal |
                   lognormal) with low/high, mean/sd or median/sigma_log in `unit`, reason
    [[constraints]] quantity (sector_mass | sector_cg_fraction), low, high, reason: hard prior constraints
                   on derived quantities, evaluated without a run
    [design]       points, holdout, method (lhs | sobol)
    [surrogate]    max_heldout_error (relative, each observable), restarts
    [mcmc]         walkers, steps, burn_fraction, thin (of the stored samples), groups (walker groups for
                   R-hat), max_rhat, min_ess
    [[predictions]] name, case (default: the calibration case), set, draws

Steps: a space-filling design over the priors (inside the constraints) and held-out points; one push
phase per point, each written to DIR/runs/ as it finishes (a rerun skips what is there); a Gaussian-
process surrogate per observable checked on the held-out runs; emcee on the surrogate (likelihood
widened by the surrogate's own sd); R-hat over walker groups and the effective sample size; the MAP
and one run of it; then posterior-predictive runs for each [[predictions]] entry (DIR/predictions/,
also resumable). Written into DIR: posterior.npz, posterior.json, diagnostics.json, map_case.toml,
map_overrides.txt, plots/*.png.

Structural mass parameters (fairing.areal_mass and the rail / frame line masses) move the rigid mass
properties of each sector exactly (they are linear in them, MassModel) while the elastic modes stay those
of the nominal case (the case with every parameter at its prior median): a modal rebuild per design point (tens of seconds and tens of MB of cache each) is
not budgeted. Bad input raises CalibrationError (exit 2: file, key, expected, given).
"""

from __future__ import annotations

import json
import math
import os
import threading
import time
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Literal, Optional

import numpy as np
from threadpoolctl import threadpool_limits
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from plfsep_mb.inputs.case import Case, CaseError, _format_validation, load_case
from plfsep_mb.inputs.units import UnitError, to_si
from plfsep_mb.outputs.results import write_text_atomic
from plfsep_mb.studies import bayes


class CalibrationError(CaseError):
    """A calibration spec (or output directory) that cannot be used: file, key, expected, given."""


#: observables: name -> (summary field, TEST.toml field, dimension, display unit, display factor from SI)
QUANTITIES = {"cg_velocity": ("cg_velocity_m_s", "velocity", "m/s", 1.0),
              "pitch_rate": ("pitch_rate_deg_s", "angular_rate", "deg/s", 180.0 / math.pi),
              "release_time": ("release_time_s", "time", "ms", 1e3)}
#: case keys that move the rigid mass properties linearly (and their dimension)
MASS_KEYS = {"fairing.areal_mass": "areal_mass", "fairing.rail_line_mass": "line_mass",
             "fairing.frame_line_mass": "line_mass", "fairing.base_frame_line_mass": "line_mass"}
DERIVED = {"sector_mass": ("mass", "t", 1e-3), "sector_cg_fraction": (None, "L", 1.0)}
MODELS = ("push-phase", "analytic-stand-in")


# ----------------------------------------------------------------------------------------------
# The spec


class _S(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class CalibrationSection(_S):
    case: str
    set: list[str] = []
    model: Literal["push-phase", "analytic-stand-in"] = "push-phase"
    seed: int = 0
    #: whose fairing masses the one modal model of the runs has: the priors' medians, or the case's own
    #: (e.g. the MAP of a previous round, where the rigid-mass approximation is then exact)
    modes_at: Literal["prior-median", "case"] = "prior-median"


class DataSection(_S):
    file: str
    observables: list[str] = Field(min_length=1)
    uncertainty_scale: float = Field(1.0, gt=0)


class ParameterSpec(_S):
    key: str
    unit: str = ""
    prior: Literal["uniform", "log-uniform", "normal", "truncated-normal", "lognormal"]
    low: Optional[float] = None
    high: Optional[float] = None
    mean: Optional[float] = None
    sd: Optional[float] = None
    median: Optional[float] = None
    sigma_log: Optional[float] = None
    reason: str = Field(min_length=1)

    def make_prior(self) -> bayes.Prior:
        return bayes.make_prior(self.prior, low=self.low, high=self.high, mean=self.mean, sd=self.sd,
                                median=self.median, sigma_log=self.sigma_log)

    def override(self, value: float) -> str:
        """The --set override of a value in `unit` ('joint.charge.core_load=9.8 gr/ft')."""
        return f"{self.key}={value:.8g}{' ' + self.unit if self.unit else ''}"


class ConstraintSpec(_S):
    quantity: Literal["sector_mass", "sector_cg_fraction"]
    low: float | str
    high: float | str
    reason: str = ""


class DesignSection(_S):
    points: int = Field(ge=4, le=5000)
    holdout: int = Field(ge=2, le=5000)
    method: Literal["lhs", "sobol"] = "lhs"


class SurrogateSection(_S):
    max_heldout_error: float = Field(0.005, gt=0)
    restarts: int = Field(4, ge=0, le=50)


class McmcSection(_S):
    walkers: int = Field(32, ge=8, le=1000)
    steps: int = Field(4000, ge=100, le=1_000_000)
    burn_fraction: float = Field(0.25, ge=0, lt=0.9)
    thin: int = Field(1, ge=1, le=10000)
    groups: int = Field(4, ge=2, le=32)
    max_rhat: float = Field(1.01, gt=1)
    min_ess: float = Field(1000, gt=0)

    @model_validator(mode="after")
    def _groups(self):
        if self.walkers % self.groups:
            raise ValueError(f"expected walkers ({self.walkers}) divisible by groups ({self.groups})")
        return self


class PredictionSpec(_S):
    name: str = Field(pattern=r"^[A-Za-z0-9_.-]+$")
    case: Optional[str] = None
    set: list[str] = []
    draws: int = Field(60, ge=2, le=10000)


class SpecFile(_S):
    calibration: CalibrationSection
    data: DataSection
    discrepancy: dict[str, str] = {}
    parameters: list[ParameterSpec] = Field(min_length=1)
    constraints: list[ConstraintSpec] = []
    design: DesignSection
    surrogate: SurrogateSection = SurrogateSection()
    mcmc: McmcSection = McmcSection()
    predictions: list[PredictionSpec] = []


@dataclass
class Spec:
    """A validated calibration spec: priors, observed values and sds (SI), the base case."""

    path: Path
    raw: SpecFile
    case_ref: str          # built-in name or absolute path
    base: Case             # the case with the fixed overrides (parameters at their priors' medians)
    priors: list[bayes.Prior]
    observables: list[str]
    observed: np.ndarray   # SI
    sigma_meas: np.ndarray
    sigma_disc: np.ndarray
    constraint: Optional["MassConstraint"]

    @property
    def parameters(self) -> list[ParameterSpec]:
        return self.raw.parameters

    def overrides(self, x) -> list[str]:
        return list(self.raw.calibration.set) + [p.override(v) for p, v in zip(self.parameters, x)]

    @property
    def sigma(self) -> np.ndarray:
        return np.sqrt(self.sigma_meas ** 2 + self.sigma_disc ** 2)


def _err(path, key: str, expected: str, given) -> CalibrationError:
    return CalibrationError(f"{path}: key '{key}': expected {expected}; given {given!r}")


def _relative_ref(ref: str, spec_path: Path) -> str:
    """A case reference: a built-in name as is, a path relative to the spec made absolute."""
    from plfsep_mb.inputs.case import builtin_cases

    if ref in builtin_cases():
        return ref
    p = Path(ref)
    return str(p if p.is_absolute() else (spec_path.parent / p).resolve())


def _read_spec(path: Path) -> SpecFile:
    try:
        raw = tomllib.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise CalibrationError(f"{path}: expected a readable SPEC.toml; given {exc.strerror}") from None
    except UnicodeDecodeError as exc:
        raise CalibrationError(f"{path}: expected a UTF-8 SPEC.toml; given a byte that is not UTF-8 at offset "
                               f"{exc.start}") from None
    except tomllib.TOMLDecodeError as exc:
        raise CalibrationError(f"{path}: expected valid TOML; given malformed TOML ({exc})") from None
    try:
        return SpecFile.model_validate(raw)
    except ValidationError as err:
        raise CalibrationError(_format_validation(err, path)) from None


def _priors(sf: SpecFile, path: Path) -> list[bayes.Prior]:
    priors = []
    for i, p in enumerate(sf.parameters):
        try:
            priors.append(p.make_prior())
        except ValueError as exc:
            raise _err(path, f"parameters.{i}", f"a valid {p.prior} prior ({exc})", p.model_dump(exclude_none=True)) \
                from None
    keys = [p.key for p in sf.parameters]
    if len(set(keys)) != len(keys):
        raise _err(path, "parameters", "each key once", keys)
    fixed = {t.split("=", 1)[0].strip() for t in sf.calibration.set}
    if fixed & set(keys):
        raise _err(path, "calibration.set", "no override of a calibrated parameter", sorted(fixed & set(keys)))
    return priors


def _checked_cases(sf: SpecFile, priors: list[bayes.Prior], path: Path) -> tuple[str, Case]:
    """(case reference, base case at the priors' medians); every key, unit and bound goes through the case
    schema (the same checks as --set), and so does each prediction's case."""
    case_ref = _relative_ref(sf.calibration.case, path)
    fixed = list(sf.calibration.set)
    try:
        base = load_case(case_ref, fixed + [p.override(float(pr.ppf(0.5))) for p, pr in zip(sf.parameters, priors)])
        for p, pr in zip(sf.parameters, priors):
            for v in (pr.low, pr.high):
                load_case(case_ref, fixed + [p.override(v)])
    except CaseError as exc:
        raise CalibrationError(f"{path}: [calibration] case / [[parameters]]: {exc}") from None
    for j, pr in enumerate(sf.predictions):
        try:
            load_case(_relative_ref(pr.case or sf.calibration.case, path), list(pr.set))
        except CaseError as exc:
            raise CalibrationError(f"{path}: key 'predictions.{j}': {exc}") from None
    return case_ref, base


def load_spec(path) -> Spec:
    """Read and validate SPEC.toml, its case, priors, TEST.toml and constraints (CalibrationError)."""
    from plfsep_mb.outputs.testdata import load_test

    path = Path(path)
    sf = _read_spec(path)
    priors = _priors(sf, path)
    case_ref, base = _checked_cases(sf, priors, path)
    test_path = Path(sf.data.file) if Path(sf.data.file).is_absolute() else path.parent / sf.data.file
    if not test_path.is_file():
        raise _err(path, "data.file", "an existing TEST.toml", sf.data.file)
    test = load_test(test_path)
    obs, sm = [], []
    for name in sf.data.observables:
        o, s = _measured(test, name, path)
        obs.append(o)
        sm.append(s * sf.data.uncertainty_scale)
    disc = np.zeros(len(obs))
    for name, text in sf.discrepancy.items():
        if name not in sf.data.observables:
            raise _err(path, f"discrepancy.{name}", f"an observable of data.observables {sf.data.observables}", name)
        disc[sf.data.observables.index(name)] = _sd(text, obs[sf.data.observables.index(name)],
                                                   QUANTITIES[name.split(".")[1]][1], path, f"discrepancy.{name}")
    constraint = MassConstraint.from_spec(sf, base, path) if sf.constraints else None
    return Spec(path, sf, case_ref, base, priors, list(sf.data.observables), np.array(obs), np.array(sm), disc,
                constraint)


def _measured(test, name: str, path: Path) -> tuple[float, float]:
    """(value, standard uncertainty) in SI of an observable 'mean.cg_velocity' / 'S2.pitch_rate' in a TEST.toml."""
    where, _, qty = name.partition(".")
    if qty not in QUANTITIES or where not in ("mean", "S1", "S2", "S3") or (where == "mean" and qty == "release_time"):
        raise _err(path, "data.observables", "names like mean.cg_velocity, mean.pitch_rate, S1.cg_velocity, "
                   "S1.pitch_rate, S1.release_time", name)
    src = test.spec.mean if where == "mean" else next((s for s in test.spec.sectors if s.name == where), None)
    m = getattr(src, qty, None) if src is not None else None
    if m is None:
        raise _err(test.path, f"{'mean' if where == 'mean' else 'sectors'}.{qty}",
                   f"a measured {qty} with its uncertainty (observable {name} of {path.name})", "nothing")
    return float(m.value), float(m.uncertainty)


def _sd(text: str, measured: float, dimension: str, path: Path, key: str) -> float:
    """An sd given as '2 %' of the measured value or as a quantity with units → SI."""
    t = str(text).strip()
    if t.endswith("%"):
        try:
            return abs(measured) * float(t[:-1]) / 100.0
        except ValueError:
            raise _err(path, key, "a percentage such as '2 %' or a quantity with units", text) from None
    try:
        return to_si(t, dimension)
    except UnitError as exc:
        raise _err(path, key, f"'2 %' or {exc}", text) from None


# ----------------------------------------------------------------------------------------------
# Rigid mass properties and the hard constraints on them


class MassModel:
    """Mass and c.g. of sector S1 as functions of the fairing's areal and line masses: both are linear
    in them at fixed geometry (m = Σ μ_j m_j, ∫x dm = Σ μ_j S_j), so five evaluations of
    physics.geometry.sector_mass_properties give them exactly for any values."""

    def __init__(self, case: Case):
        from plfsep_mb.physics.geometry import SECTOR_SPANS, profile_from_case, sector_mass_properties_from

        f = case.fairing
        self.mu0 = np.array([f.areal_mass, f.rail_line_mass, f.frame_line_mass, f.base_frame_line_mass])
        self.height = profile_from_case(case).height
        prof, span = profile_from_case(case), SECTOR_SPANS["S1"]

        def props(mu):
            mp = sector_mass_properties_from(prof, span, mu[0], mu[1], mu[2], f.frame_spacing,
                                             base_frame_line_mass=mu[3])
            return mp.mass, mp.mass * mp.cg

        self.m0, self.s0 = props(self.mu0)
        cols = [props(self.mu0 + np.eye(4)[j]) for j in range(4)]
        self.dm = np.array([c[0] - self.m0 for c in cols])          # kg per SI unit of μ_j
        self.ds = np.array([c[1] - self.s0 for c in cols])          # kg m per SI unit of μ_j (4, 3)

    def evaluate(self, mu: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """mu (n, 4) SI → mass (n,) kg, c.g. (n, 3) m of sector S1."""
        d = np.atleast_2d(mu) - self.mu0
        m = self.m0 + d @ self.dm
        return m, (self.s0 + d @ self.ds) / m[:, None]


def _mass_columns(parameters: list[ParameterSpec]) -> list[tuple[int, int, float]]:
    """(parameter index, MassModel column, SI factor of the parameter's unit) of the mass parameters."""
    cols = []
    for i, p in enumerate(parameters):
        if p.key in MASS_KEYS:
            cols.append((i, list(MASS_KEYS).index(p.key), to_si(f"1 {p.unit}", MASS_KEYS[p.key])))
    return cols


@dataclass
class MassConstraint:
    """[[constraints]] on sector_mass (kg) and sector_cg_fraction (c.g. height / fairing height)."""

    model: MassModel
    columns: list[tuple[int, int, float]]
    bounds: list[tuple[str, float, float]]

    @classmethod
    def from_spec(cls, sf: SpecFile, base: Case, path: Path) -> "MassConstraint":
        for i, p in enumerate(sf.parameters):
            if p.key.startswith("fairing.") and p.key not in MASS_KEYS:
                raise _err(path, f"parameters.{i}.key", f"with [[constraints]], fairing parameters among "
                           f"{', '.join(MASS_KEYS)} (the mass properties of a changed geometry need a run)", p.key)
        bounds = []
        for j, c in enumerate(sf.constraints):
            dim = DERIVED[c.quantity][0]
            lim = []
            for side in ("low", "high"):
                v = getattr(c, side)
                try:
                    lim.append(to_si(v, dim) if dim else float(v))
                except (UnitError, ValueError, TypeError):
                    raise _err(path, f"constraints.{j}.{side}", f"a {dim} with units, e.g. '1.2 t'" if dim
                               else "a number", v) from None
            if not lim[1] > lim[0]:
                raise _err(path, f"constraints.{j}.high", f"> low ({c.low})", c.high)
            bounds.append((c.quantity, lim[0], lim[1]))
        return cls(MassModel(base), _mass_columns(sf.parameters), bounds)

    def derived(self, x: np.ndarray) -> dict[str, np.ndarray]:
        x = np.atleast_2d(x)
        mu = np.tile(self.model.mu0, (len(x), 1))
        for i, col, factor in self.columns:
            mu[:, col] = x[:, i] * factor
        m, cg = self.model.evaluate(mu)
        return {"sector_mass": m, "sector_cg_fraction": cg[:, 2] / self.model.height}

    def __call__(self, x: np.ndarray) -> np.ndarray:
        d = self.derived(x)
        ok = np.ones(len(np.atleast_2d(x)), dtype=bool)
        for q, lo, hi in self.bounds:
            ok &= (d[q] >= lo) & (d[q] <= hi)
        return ok


# ----------------------------------------------------------------------------------------------
# The model runs

ModelFn = Callable[[Case], dict]


class RunModel:
    """case → summary dict. "push-phase": run_case without the free flight on the modal model of the
    case's nominal (its fairing masses at the calibration base's values; built once per geometry), the
    rigid mass and c.g. of each sector set from the case's own fairing masses (MassModel; inertia scaled
    with the mass, as the Monte Carlo does); "analytic-stand-in": montecarlo.surrogate_summary with the
    same mass dispersion (not physics: for trying a spec out). `structural`: a calibrated structure.*
    key changes the modes, so each case gets its own (cached) modal model and mass properties."""

    def __init__(self, kind: str, base: Case, structural: bool):
        self.kind, self.base, self.structural = kind, base, structural
        self._nominal: dict[str, list] = {}

    def nominal(self, case: Case) -> list:
        """[nominal case, its MassModel, its modal model or None until needed], one per geometry."""
        f0 = self.base.fairing
        fixed = {k.split(".")[1]: getattr(f0, k.split(".")[1]) for k in MASS_KEYS}
        nom = case.model_copy(update={"fairing": case.fairing.model_copy(update=fixed)})
        key = nom.fairing.model_dump_json() + nom.structure.model_dump_json()
        if key not in self._nominal:
            self._nominal[key] = [nom, MassModel(nom), None]
        return self._nominal[key]

    def dispersion(self, case: Case) -> tuple[np.ndarray, np.ndarray]:
        """(mass scale (3,), c.g. offset (3, 3) m) of the sectors of `case` from its nominal."""
        from plfsep_mb.run.simulate import rot_z

        mm = self.nominal(case)[1]
        f = case.fairing
        m, cg = mm.evaluate(np.array([[f.areal_mass, f.rail_line_mass, f.frame_line_mass, f.base_frame_line_mass]]))
        m0, cg0 = mm.evaluate(mm.mu0[None])
        offset = np.stack([rot_z(2.0 * math.pi / 3.0 * k) @ (cg[0] - cg0[0]) for k in range(3)])
        return np.full(3, m[0] / m0[0]), offset

    def __call__(self, case: Case) -> dict:
        if self.kind == "analytic-stand-in":
            from plfsep_mb.studies.montecarlo import surrogate_summary

            return surrogate_summary(case, None, *self.dispersion(case))
        from plfsep_mb.run.runner import run_case

        if self.structural:
            return run_case(case, None, free_flight=False).summary
        scale, offset = self.dispersion(case)
        entry = self.nominal(case)
        if entry[2] is None:
            from plfsep_mb.physics.structure.build import modal_model_from_case

            entry[2] = modal_model_from_case(entry[0])
        return run_case(case, None, free_flight=False, modal=entry[2], sector_mass_scale=scale,
                        sector_cg_offset=offset).summary


def observables_of(summary: dict, names: list[str]) -> list[float | None]:
    """SI values of the observables in a summary.json (None where the run has none)."""
    out = []
    for name in names:
        where, _, qty = name.partition(".")
        field = QUANTITIES[qty][0]
        if where == "mean":
            v = summary["mean"][field]
        else:
            v = next(s for s in summary["sectors"] if s["name"] == where)[field]
        if v is not None and qty == "pitch_rate":
            v = math.radians(v)
        out.append(None if v is None else float(v))
    return out


@dataclass
class RunPlan:
    """One planned run: where its record goes, the case and its overrides, the parameter vector."""

    path: Path
    case_ref: str
    overrides: list[str]
    x: np.ndarray


def _run_record(model: ModelFn, plan: RunPlan, observables: list[str]) -> dict:
    """One run → its record (x, overrides, observables, status, error, cpu_s); a failed run is a result
    of the design, recorded with its error."""
    rec = {"case": plan.case_ref, "overrides": plan.overrides, "x": plan.x.tolist(),
           "observables": dict.fromkeys(observables), "status": "ok", "error": None}
    c0 = time.process_time()
    try:
        summary = model(load_case(plan.case_ref, plan.overrides))
        rec["observables"] = dict(zip(observables, observables_of(summary, observables)))
        rec["summary_mean"] = summary["mean"]
        if None in rec["observables"].values():
            rec["status"], rec["error"] = "failed", "an observable is missing from the summary"
    except Exception as exc:  # noqa: BLE001 (recorded, the design goes on)
        rec["status"], rec["error"] = "failed", f"{type(exc).__name__}: {exc}"[:2000]
    rec["cpu_s"] = time.process_time() - c0
    return rec


_WORKER_MODEL: ModelFn | None = None


def _exit_with_parent(parent_pid: int, period_s: float = 0.5) -> None:
    """End this worker process once its parent is gone (killed by SIGTERM or SIGKILL, which run no
    clean-up): an orphaned worker would otherwise go on computing design runs nobody collects."""
    while os.getppid() == parent_pid:
        time.sleep(period_s)
    os._exit(1)


def _init_worker(model: ModelFn, parent_pid: int) -> None:
    """Worker set-up: the model, and a watchdog that ends the worker with its parent (`parent_pid`
    from the parent itself: the worker may be orphaned before this runs)."""
    global _WORKER_MODEL
    _WORKER_MODEL = model
    threading.Thread(target=_exit_with_parent, args=(parent_pid,), daemon=True).start()


def _worker_record(plan: RunPlan, observables: list[str]) -> dict:
    return _run_record(_WORKER_MODEL, plan, observables)


def _records_as_completed(model: ModelFn, plans: list[RunPlan], observables: list[str], workers: int):
    """(plan index, record) as each run finishes: in this process, or in `workers` spawned processes
    that each hold one copy of the model (its modal model is loaded once per process)."""
    if workers <= 1:
        for i, plan in enumerate(plans):
            yield i, _run_record(model, plan, observables)
        return
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor, as_completed

    with ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn"),
                             initializer=_init_worker, initargs=(model, os.getpid())) as pool:
        futures = {pool.submit(_worker_record, plan, observables): i for i, plan in enumerate(plans)}
        for fut in as_completed(futures):
            yield futures[fut], fut.result()


def run_all(plans: list[RunPlan], model: ModelFn, observables: list[str], label: str,
            progress: bool = True, redo_other: bool = False, workers: int = 1) -> list[dict]:
    """Run each plan whose record file is missing (on `workers` processes), writing the record (JSON: x,
    overrides, observables, status, cpu_s) as soon as it finishes. A record with other inputs is an
    error (another calibration in DIR), or with `redo_other` (runs that follow the posterior: the MAP,
    the predictive draws) is run again. Returns every record in plan order. A failed run is recorded
    with its error and skipped."""
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    records: list[dict | None] = []
    for plan in plans:
        rec = json.loads(plan.path.read_text()) if plan.path.is_file() else None
        if rec is not None and (rec["overrides"] != plan.overrides or rec["case"] != plan.case_ref):
            if redo_other:
                records.append(None)
                continue
            raise CalibrationError(f"{plan.path}: expected the run of this spec ({plan.case_ref} with "
                                   f"{plan.overrides}); given a run of other inputs ({rec['case']} with "
                                   f"{rec['overrides']}): the directory holds another calibration; use another "
                                   f"--out")
        records.append(rec)
    todo = [i for i, r in enumerate(records) if r is None]
    bar = Progress(TextColumn(f"[bold]{label}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                   console=Console(stderr=True), disable=not progress)
    task = bar.add_task(label, total=len(plans), completed=len(plans) - len(todo))
    with bar:
        pending = [plans[i] for i in todo]
        for k, rec in _records_as_completed(model, pending, observables, min(workers, len(pending))):
            plan = pending[k]
            plan.path.parent.mkdir(parents=True, exist_ok=True)
            write_text_atomic(plan.path, json.dumps(rec, indent=1) + "\n")
            records[todo[k]] = rec
            bar.update(task, advance=1)
    return records  # type: ignore[return-value]


def _xy(records: list[dict], observables: list[str]) -> tuple[np.ndarray, np.ndarray]:
    ok = [r for r in records if r["status"] == "ok"]
    return (np.array([r["x"] for r in ok]).reshape(len(ok), -1),
            np.array([[r["observables"][o] for o in observables] for r in ok]).reshape(len(ok), -1))


def constrained_design(spec: Spec, n: int, seed: int) -> np.ndarray:
    """n space-filling points over the priors that satisfy the constraints: the first n accepted of a
    design grown until enough are (the prior density is zero outside them: runs there are wasted)."""
    m = n
    for _ in range(20):
        x = bayes.design(spec.priors, m, seed, spec.raw.design.method)
        if spec.constraint is not None:
            x = x[spec.constraint(x)]
        if len(x) >= n:
            return x[:n]
        m = int(m * max(1.5, 1.2 * n / max(len(x), 1)))
    raise CalibrationError(f"{spec.path}: key 'constraints': expected constraints that admit part of the "
                           f"prior; given ones that reject nearly all of {m} design points")


# ----------------------------------------------------------------------------------------------
# The pipeline


@dataclass
class Calibration:
    """What run_calibration found (also written into DIR)."""

    spec: Spec
    surrogate: bayes.Surrogate
    chain: bayes.Chain
    map_x: np.ndarray
    posterior: dict
    diagnostics: dict
    predictions: dict
    files: list[Path]


def in_display_units(name: str, si) -> np.ndarray:
    """SI values of an observable in its display unit (QUANTITIES: m/s, deg/s, ms)."""
    return np.asarray(si, dtype=float) * QUANTITIES[name.split(".")[1]][3]


def modes_base(spec: Spec) -> Case:
    """The case whose fairing masses the runs' modal model has ([calibration] modes_at)."""
    if spec.raw.calibration.modes_at == "case":
        return load_case(spec.case_ref, list(spec.raw.calibration.set))
    return spec.base


def run_calibration(spec_path, out, *, model: ModelFn | None = None, progress: bool = True,
                    predictions: bool = True, plots: bool = True, log: Callable[[str], None] = print,
                    workers: int = 1) -> Calibration:
    """The whole calibration of SPEC into DIR (see the module docstring); `model` replaces the spec's
    model (case → summary dict), e.g. an analytic function in tests; `plots` False skips plots/;
    `workers` processes run the design and the predictive draws (the model must then be picklable)."""
    spec = load_spec(spec_path)
    out = Path(out)
    (out / "plots").mkdir(parents=True, exist_ok=True)
    sf, seed = spec.raw, spec.raw.calibration.seed
    structural = any(p.key.startswith("structure.") for p in spec.parameters)
    model = model or RunModel(sf.calibration.model, modes_base(spec), structural)
    names = spec.observables
    x_design = constrained_design(spec, sf.design.points, seed)
    x_hold = constrained_design(spec, sf.design.holdout, seed + 1)
    plans = [RunPlan(out / "runs" / f"design-{i:04d}.json", spec.case_ref, spec.overrides(x), x)
             for i, x in enumerate(x_design)]
    plans += [RunPlan(out / "runs" / f"holdout-{i:04d}.json", spec.case_ref, spec.overrides(x), x)
              for i, x in enumerate(x_hold)]
    records = run_all(plans, model, names, "design runs", progress, workers=workers)
    xd, yd = _xy(records[: len(x_design)], names)
    xh, yh = _xy(records[len(x_design):], names)
    failed = sum(r["status"] != "ok" for r in records)
    if len(xd) < max(4, len(spec.priors) + 1) or len(xh) < 2:
        raise CalibrationError(f"{spec.path}: key 'design': expected enough successful runs to fit and check "
                               f"a surrogate; given {len(xd)} design and {len(xh)} held-out runs ({failed} failed, "
                               f"see {out / 'runs'})")
    # small dense algebra: BLAS threads only cost (x10 per posterior call on 2 busy cores)
    with threadpool_limits(1):
        surrogate, held, chain, rhat, tau, ess, map_x, mcmc_cpu = _fit_and_sample(spec, xd, yd, xh, yh, log)
    map_rec = run_all([RunPlan(out / "runs" / "map.json", spec.case_ref, spec.overrides(map_x), map_x)],
                      model, names, "MAP run", progress, redo_other=True)[0]
    diagnostics = _diagnostics(spec, held, records, failed, chain, rhat, tau, ess, surrogate, mcmc_cpu)
    flat, rng = chain.flat, np.random.default_rng([seed, 1])
    with threadpool_limits(1):
        posterior = _posterior_summary(spec, flat, map_x, surrogate, map_rec, rng)
    files = _write_outputs(spec, out, chain, map_x, posterior, diagnostics)
    preds = {}
    if predictions and sf.predictions:
        preds = run_predictions(spec, out, flat, model, rng, progress, workers)
        posterior["predictions"] = preds
        files.append(write_text_atomic(out / "posterior.json", json.dumps(posterior, indent=2) + "\n"))
    if plots:
        from plfsep_mb.studies.calibration_plots import make_plots

        files += make_plots(spec, out, flat, map_x, surrogate, xd, yd, posterior)
    return Calibration(spec, surrogate, chain, map_x, posterior, diagnostics, preds, sorted(set(files)))


def _fit_and_sample(spec: Spec, xd, yd, xh, yh, log):
    """GP surrogate checked on the held-out runs, then emcee on it, its diagnostics and the MAP."""
    sf, seed, names = spec.raw, spec.raw.calibration.seed, spec.observables
    surrogate = bayes.Surrogate(spec.priors).fit(xd, yd, seed=seed, restarts=sf.surrogate.restarts)
    held = bayes.heldout_errors(surrogate, xh, yh)
    log("surrogate on held-out runs: " + ", ".join(
        f"{n} max {100 * e:.3f} % (rms {100 * r:.3f} %)" for n, e, r in zip(names, held["max_rel"], held["rms_rel"])))

    post = bayes.Posterior(spec.priors, surrogate.predict, spec.observed, spec.sigma, spec.constraint)
    rng = np.random.default_rng(seed)
    x0 = bayes.draw_prior(spec.priors, sf.mcmc.walkers, rng, spec.constraint)
    t0 = time.process_time()
    chain = bayes.run_mcmc(post, x0, sf.mcmc.steps, seed, sf.mcmc.burn_fraction)
    rhat = bayes.split_rhat(chain.chain, sf.mcmc.groups)
    tau, ess = bayes.effective_sample_size(chain.chain)
    map_x = bayes.find_map(post, chain.flat[int(np.argmax(chain.log_prob))], spec.priors)
    chain = chain.thinned(sf.mcmc.thin)
    mcmc_cpu = time.process_time() - t0
    log(f"MCMC: {sf.mcmc.walkers} walkers x {sf.mcmc.steps} steps, acceptance {chain.acceptance:.2f}, "
        f"max R-hat {rhat.max():.4f}, min ESS {ess.min():.0f} ({mcmc_cpu:.1f} s CPU)")

    return surrogate, held, chain, rhat, tau, ess, map_x, mcmc_cpu


def _diagnostics(spec, held, records, failed, chain, rhat, tau, ess, surrogate, mcmc_cpu) -> dict:
    m = spec.raw.mcmc
    surrogate_ok = max(held["max_rel"]) < spec.raw.surrogate.max_heldout_error
    mcmc_ok = bool(rhat.max() < m.max_rhat or ess.min() >= m.min_ess)
    return {
        "surrogate": {"heldout": {n: {"max_rel": e, "rms_rel": r, "within_2sd": w} for n, e, r, w in
                                  zip(spec.observables, held["max_rel"], held["rms_rel"], held["within_2sd"])},
                      "n_heldout": held["n"], "required_max_rel": spec.raw.surrogate.max_heldout_error,
                      "pass": bool(surrogate_ok), "kernels": surrogate.kernels(),
                      "fit_warnings": surrogate.fit_warnings},
        "mcmc": {"walkers": m.walkers, "steps": m.steps, "burn": chain.burn, "thin": m.thin, "groups": m.groups,
                 "acceptance": chain.acceptance, "split_rhat": dict(zip(_names(spec), rhat.tolist())),
                 "autocorr_time_steps": dict(zip(_names(spec), tau.tolist())),
                 "ess": dict(zip(_names(spec), ess.tolist())), "max_rhat": float(rhat.max()),
                 "min_ess": float(ess.min()), "required": f"R-hat < {m.max_rhat} or ESS >= {m.min_ess:g}",
                 "pass": mcmc_ok, "cpu_s": mcmc_cpu,
                 "chain_long_enough": bool((m.steps - chain.burn) > 50 * tau.max())},
        "runs": {"total": len(records), "failed": failed,
                 "cpu_s": float(sum(r.get("cpu_s") or 0.0 for r in records)),
                 "errors": [r["error"] for r in records if r["status"] != "ok"][:10]},
        "pass": bool(surrogate_ok and mcmc_ok),
    }


def _names(spec: Spec) -> list[str]:
    return [p.key for p in spec.parameters]


def percentile_band(v) -> dict:
    """Median and the 5 / 95 % percentiles of v."""
    q = np.percentile(v, [5, 50, 95])
    return {"median": float(q[1]), "p5": float(q[0]), "p95": float(q[2])}


def _posterior_summary(spec: Spec, flat, map_x, surrogate, map_rec: dict, rng) -> dict:
    """prior → posterior per parameter (display units), the posterior-predictive check on the data, and
    the derived (constrained) quantities."""
    prior_draws = bayes.draw_prior(spec.priors, 20000, rng, spec.constraint)
    params = []
    for i, (p, pr) in enumerate(zip(spec.parameters, spec.priors)):
        post_i = flat[:, i]
        params.append({
            "key": p.key, "unit": p.unit, "reason": p.reason,
            "prior": {"kind": p.prior, **p.model_dump(include={"low", "high", "mean", "sd", "median", "sigma_log"},
                                                      exclude_none=True),
                      "support": [pr.low, pr.high], **percentile_band(prior_draws[:, i])},
            "posterior": {**percentile_band(post_i), "map": float(map_x[i]), "sd": float(post_i.std())},
            "shrinkage": float(1.0 - post_i.std() / prior_draws[:, i].std()),
            "at_bound": bayes.edge_pile(pr, post_i),
        })
    sub = flat[rng.choice(len(flat), size=min(len(flat), 4000), replace=False)]
    g, s = surrogate.predict(sub)
    noisy = g + rng.standard_normal(g.shape) * np.sqrt(spec.sigma ** 2 + s ** 2)
    check = {}
    for k, name in enumerate(spec.observables):
        unit = QUANTITIES[name.split(".")[1]][2]
        check[name] = {"unit": unit, "measured": float(in_display_units(name, spec.observed[k])),
                       "measurement_sd": float(in_display_units(name, spec.sigma_meas[k])),
                       "discrepancy_sd": float(in_display_units(name, spec.sigma_disc[k])),
                       "model": percentile_band(in_display_units(name, g[:, k])),
                       "model_plus_noise": percentile_band(in_display_units(name, noisy[:, k])),
                       "map_run": None if map_rec["observables"][name] is None else
                       float(in_display_units(name, map_rec["observables"][name]))}
    out = {"spec": str(spec.path), "case": spec.case_ref, "fixed_overrides": list(spec.raw.calibration.set),
           "parameters": params, "predictive_check": check, "map_overrides": spec.overrides(map_x),
           "samples": int(len(flat))}
    if spec.constraint is not None:
        d_post, d_map = spec.constraint.derived(flat), spec.constraint.derived(map_x[None])
        out["derived"] = {q: {"unit": DERIVED[q][1], **{k: v * DERIVED[q][2] for k, v in percentile_band(d_post[q]).items()},
                              "map": float(d_map[q][0] * DERIVED[q][2])} for q in d_post}
    return out


def run_predictions(spec: Spec, out: Path, flat: np.ndarray, model: ModelFn, rng, progress: bool,
                    workers: int = 1) -> dict:
    """Posterior-predictive runs: for each [[predictions]] entry, `draws` posterior samples run with the
    entry's case and overrides (DIR/predictions/NAME/draw-*.json, resumable) → median and 5-95 % per
    observable. The draws are a fixed function of the chain and the seed (a rerun picks the same)."""
    pick = np.random.default_rng([spec.raw.calibration.seed, 7]).permutation(len(flat))
    result = {}
    for pr in spec.raw.predictions:
        ref = _relative_ref(pr.case or spec.raw.calibration.case, spec.path)
        xs = flat[pick[: pr.draws]]
        plans = [RunPlan(out / "predictions" / pr.name / f"draw-{i:04d}.json", ref,
                         spec.overrides(x) + list(pr.set), x) for i, x in enumerate(xs)]
        recs = run_all(plans, model, spec.observables, f"predict {pr.name}", progress, redo_other=True,
                       workers=workers)
        ok = [r for r in recs if r["status"] == "ok"]
        entry = {"case": ref, "set": list(pr.set), "draws": len(recs), "ok": len(ok)}
        for name in spec.observables:
            vals = [r["observables"][name] for r in ok]
            entry[name] = {"unit": QUANTITIES[name.split(".")[1]][2], **percentile_band(in_display_units(name, vals))} if vals \
                else None
        result[pr.name] = entry
    return result


def _write_outputs(spec: Spec, out: Path, chain, map_x, posterior: dict, diagnostics: dict) -> list[Path]:
    tmp = out / ".posterior.npz.tmp.npz"
    np.savez_compressed(tmp, samples=chain.flat, chain=chain.chain, log_prob=chain.log_prob, map=map_x,
                        names=np.array(_names(spec)), units=np.array([p.unit for p in spec.parameters]))
    tmp.replace(out / "posterior.npz")
    files = [out / "posterior.npz",
             write_text_atomic(out / "posterior.json", json.dumps(posterior, indent=2) + "\n"),
             write_text_atomic(out / "diagnostics.json", json.dumps(diagnostics, indent=2) + "\n"),
             write_text_atomic(out / "map_overrides.txt", "\n".join(spec.overrides(map_x)) + "\n"),
             write_text_atomic(out / "map_case.toml", map_case_toml(spec, map_x, posterior))]
    return files


def map_case_toml(spec: Spec, map_x, posterior: dict) -> str:
    """A case file: `extends` the calibrated case, the fixed overrides and the MAP values, each parameter
    with its prior, posterior and reason in a comment."""
    from plfsep_mb.inputs.case import parse_override

    lines = [f"# MAP of the calibration {spec.path} (plfsep calibrate); prior -> posterior median [5-95 %] per value",
             f"extends = {json.dumps(spec.case_ref)}", ""]
    tables: dict[str, list[str]] = {}
    for text in spec.raw.calibration.set:
        parts, value = parse_override(text)
        tables.setdefault(".".join(parts[:-1]), []).append(f"{parts[-1]} = {_toml_value(value)}   # fixed override")
    for p, entry in zip(spec.parameters, posterior["parameters"]):
        parts, value = parse_override(p.override(entry["posterior"]["map"]))
        pr, po = entry["prior"], entry["posterior"]
        note = (f"# [calibrated] prior {pr['kind']} median {pr['median']:.4g} [{pr['p5']:.4g}-{pr['p95']:.4g}] -> "
                f"posterior {po['median']:.4g} [{po['p5']:.4g}-{po['p95']:.4g}] {p.unit}"
                f"{'; AT THE ' + entry['at_bound'].upper() + ' BOUND' if entry['at_bound'] else ''}; {p.reason}")
        tables.setdefault(".".join(parts[:-1]), []).append(f"{parts[-1]} = {_toml_value(value)}   {note}")
    for name, rows in sorted(tables.items(), key=lambda kv: kv[0] != ""):  # top-level keys before any table
        lines += ([f"[{name}]"] if name else []) + rows + [""]
    return "\n".join(lines)


def _toml_value(v) -> str:
    return json.dumps(v) if isinstance(v, str) else ("true" if v is True else "false" if v is False else repr(v))
