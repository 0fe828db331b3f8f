"""Calibration on the AEDC three-strand test (paper Table 1) and the blind two-strand prediction."""

import pytest

from plfsep_mb.studies.calibration import (CG_FRACTION_RANGE, PARAMETERS, TARGET_CG_VELOCITY_M_S, TARGET_PITCH_RATE_DEG_S,
                                   case_value)
from plfsep_mb.inputs.case import case_to_dict, load_case
from plfsep_mb.physics.geometry import sector_mass_properties
from plfsep_mb.run.runner import run_case
from plfsep_mb.inputs.units import to_si


def test_calibrated_parameters_stay_inside_their_ranges():
    case = load_case("titan4-flight")
    for p in PARAMETERS:
        value = case_value(case, p.key)
        assert to_si(f"{p.low} {p.unit}", p.dimension) * (1 - 1e-9) <= value <= to_si(f"{p.high} {p.unit}", p.dimension) * (1 + 1e-9), p.key
    mp = sector_mass_properties(case, "S1")
    assert CG_FRACTION_RANGE[0] <= mp.cg[2] / case.fairing.length <= CG_FRACTION_RANGE[1]


def test_force_margin_case_is_the_flight_case_with_two_strands():
    a, b = case_to_dict(load_case("titan4-flight")), case_to_dict(load_case("titan4-force-margin"))
    assert (a["joint"]["charge"]["strands"], b["joint"]["charge"]["strands"]) == (3, 2)
    for d in (a, b):
        for key in ("name", "description"):
            d.pop(key)
        d["joint"]["charge"].pop("strands")
    assert a == b


@pytest.mark.slow
def test_three_strand_case_reproduces_the_aedc_test():
    # Paper Table 1, three-strand test column: c.g. velocity 5.64 m/s, pitch rate 19.00 deg/s.
    s = run_case(load_case("titan4-flight"), None, free_flight=False).summary
    assert s["mean"]["cg_velocity_m_s"] == pytest.approx(TARGET_CG_VELOCITY_M_S, rel=0.02)
    assert s["mean"]["pitch_rate_deg_s"] == pytest.approx(TARGET_PITCH_RATE_DEG_S, rel=0.05)
