"""Calibration of uncertain hardware parameters on the AEDC three-strand test (paper Table 1).

Only the three-strand (flight configuration) test data are used: mean c.g. velocity 5.64 m/s and
pitch rate 19.00 deg/s. The two-strand case is then a blind prediction with the same parameters.

The calibrated parameters are estimates (EST) of shared/reference/titan4_public_data.md, each kept
inside a physically plausible range:

* joint.charge.core_load — PETN core load per strand, EST 10 gr/ft, range 5–20 gr/ft. It sets the
  charge energy and so mostly the c.g. velocity.
* fairing.base_frame_line_mass — line mass of the aft ring frame at the fairing base (which carries
  the base separation interface). EST prior 1.7 kg/m (like the other frames). It moves the sector
  c.g. (EST 0.4 L, range 0.35–0.45 L) and so the lever arm of the joint thrust about the c.g.,
  which mostly sets the pitch rate. Range 1.7–60 kg/m, and the resulting c.g. must stay within
  0.35–0.45 L.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from plfsep_mb.inputs.units import to_si

#: AEDC Jan 1988 full-scale test, flight configuration (paper Table 1, test column).
TARGET_CG_VELOCITY_M_S = 5.64
TARGET_PITCH_RATE_DEG_S = 19.00
#: c.g. height range of the estimate (fraction of the fairing length).
CG_FRACTION_RANGE = (0.35, 0.45)


@dataclass(frozen=True)
class Parameter:
    """A calibrated case key: prior and allowed range in the given display unit."""

    key: str
    unit: str
    dimension: str
    prior: float
    low: float
    high: float

    def text(self, value: float) -> str:
        """Override value with units, e.g. '7.2 gr/ft'."""
        return f"{value:.6g} {self.unit}"

    def si(self, value: float) -> float:
        return to_si(self.text(value), self.dimension)


PARAMETERS = (
    Parameter("joint.charge.core_load", "gr/ft", "line_mass", 10.0, 5.0, 20.0),
    Parameter("fairing.base_frame_line_mass", "kg/m", "line_mass", 1.7, 1.7, 60.0),
)


def overrides(values) -> list[str]:
    """--set overrides for parameter values (display units)."""
    return [f"{p.key}={p.text(v)}" for p, v in zip(PARAMETERS, values)]


def residuals(summary: dict) -> np.ndarray:
    """Relative misfit of the mean c.g. velocity and pitch rate to the three-strand test."""
    m = summary["mean"]
    return np.array([m["cg_velocity_m_s"] / TARGET_CG_VELOCITY_M_S - 1.0,
                     m["pitch_rate_deg_s"] / TARGET_PITCH_RATE_DEG_S - 1.0])


def case_value(case, key: str) -> float:
    """The SI value of a dotted key of a validated Case."""
    node = case
    for part in key.split("."):
        node = getattr(node, part)
    return float(node)
