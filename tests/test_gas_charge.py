"""Charge ignition thermodynamics (paper Eqs 1-7, corrected per DESIGN 2.2)."""
import math

import pytest

from plfsep_mb.physics.gas.charge import charge_gas, packed_diameter

BASE = dict(strands=3, core_load=10 * 64.80e-6 / 0.3048, packing_density=1600.0, explosion_temperature=3788.0,
            gamma=1.25, gas_constant=289.0, sheath_inner_diameter=1.6e-3, sheath_outer_diameter=3.2e-3,
            sheath_density=1390.0, sheath_gasified_fraction=0.2, sheath_gas_cv=1500.0, sheath_gas_constant=166.0,
            sheath_heat_of_gasification=1.5e6, ambient_temperature=294.0, inner_tube_bore=7.7e-3,
            explosion_energy=5.81e6)


def test_packed_diameter():
    # q = rho pi D0^2 / 4: 10 gr/ft = 2.126 g/m (titan4_public_data.md) at 1.60 g/cm^3 -> D0 = 1.3007 mm.
    assert packed_diameter(BASE["core_load"], 1600.0) == pytest.approx(math.sqrt(4 * 2.1260e-3 / (math.pi * 1600)), rel=2e-4)
    assert BASE["core_load"] == pytest.approx(0.2126e-3 * 10, rel=2e-4)


def test_pure_petn_isentropic_expansions():
    # No sheath gas: Eq 4 reduces to T12 = T1'; Eqs 1 and 6 are isentropic expansions T V^(gamma-1) = const
    # (ideal gas; Cengel & Boles, Thermodynamics, ch. 7, isentropic relations) with V proportional to D^2.
    g = charge_gas(**{**BASE, "sheath_gasified_fraction": 0.0})
    D0 = packed_diameter(BASE["core_load"], 1600.0)
    assert g.T1_prime == pytest.approx(3788.0 * (D0 / 1.6e-3) ** 0.5, rel=1e-12)  # 2 (gamma - 1) = 0.5
    assert g.T12 == pytest.approx(g.T1_prime, rel=1e-12)
    assert g.R == pytest.approx(289.0) and g.gamma == pytest.approx(1.25)
    # Eq 6: T12 (N A_strand)^(g-1) = T A_bore^(g-1)
    assert g.T12 * (3 * 3.2e-3 ** 2) ** 0.25 == pytest.approx(g.temperature * 7.7e-3 ** 0.5, rel=1e-12)
    # Eq 7: p = R rho T with rho = N q / (pi Di^2/4)
    rho = 3 * BASE["core_load"] / (math.pi / 4 * 7.7e-3 ** 2)
    assert g.density == pytest.approx(rho, rel=1e-12)
    assert g.pressure == pytest.approx(289.0 * rho * g.temperature, rel=1e-12)


def test_mixing_energy_balance_eq3():
    # Paper Eq 3 (with the DESIGN 2.2 correction): (M1+M2) C12 T12 = M1 C1 T1' + M2 C2 Ta - M2 Hg2.
    g = charge_gas(**BASE)
    M1 = BASE["core_load"]
    M2 = 0.2 * 1390.0 * math.pi / 4 * (3.2e-3 ** 2 - 1.6e-3 ** 2)
    C1 = 289.0 / 0.25
    lhs = (M1 * C1 + M2 * 1500.0) * g.T12  # (M1 + M2) C12 by Eq 5
    rhs = M1 * C1 * g.T1_prime + M2 * 1500.0 * 294.0 - M2 * 1.5e6
    assert lhs == pytest.approx(rhs, rel=1e-12)
    # Eq 5 mass-fraction law and mixture R; mixture gamma = 1 + R12 / C12
    assert g.cv == pytest.approx((M1 * C1 + M2 * 1500.0) / (M1 + M2), rel=1e-12)
    assert g.R == pytest.approx((M1 * 289.0 + M2 * 166.0) / (M1 + M2), rel=1e-12)
    assert g.gamma == pytest.approx(1 + g.R / g.cv, rel=1e-12)
    assert g.mass_per_length == pytest.approx(3 * (M1 + M2), rel=1e-12)
    assert g.energy_per_length == pytest.approx(g.mass_per_length * g.cv * g.temperature, rel=1e-12)
    # The sheath takes energy: the mixture is colder than the PETN gas alone.
    assert g.T12 < g.T1_prime


def test_default_numbers():
    # Hand evaluation of Eqs 1-7 for the titan4-flight values (numbers in the issue note):
    # T1' = 3415 K, T12 = 1331 K, T = 1183 K, p = 680 bar in a 7.7 mm bore.
    g = charge_gas(**BASE)
    assert g.T1_prime == pytest.approx(3415.4, abs=0.5)
    assert g.T12 == pytest.approx(1330.8, abs=0.5)
    assert g.temperature == pytest.approx(1182.6, abs=0.5)
    assert g.pressure / 1e5 == pytest.approx(680.2, abs=0.5)
    assert g.chemical_energy_per_length == pytest.approx(3 * BASE["core_load"] * 5.81e6, rel=1e-12)


def test_fewer_strands_lower_pressure():
    # Two strands (force-margin case): 2/3 of the gas in the same bore; Eq 6 gives a colder gas, T ~ N^(gamma-1).
    g3 = charge_gas(**BASE)
    g2 = charge_gas(**{**BASE, "strands": 2})
    assert g2.density == pytest.approx(g3.density * 2 / 3, rel=1e-12)
    assert g2.temperature < g3.temperature
    assert g2.temperature == pytest.approx(g3.temperature * (2 / 3) ** (g3.gamma - 1), rel=1e-12)


def test_rejects_nonphysical():
    with pytest.raises(ValueError, match="T12"):
        charge_gas(**{**BASE, "sheath_heat_of_gasification": 2e7})
    with pytest.raises(ValueError, match="D0"):
        charge_gas(**{**BASE, "sheath_inner_diameter": 1.0e-3})
    with pytest.raises(ValueError, match="fit"):
        charge_gas(**{**BASE, "strands": 8})
