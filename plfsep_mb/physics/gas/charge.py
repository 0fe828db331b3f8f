"""Charge ignition: the gas state a cell's inner tube (subcell A) receives (paper Eqs 1-7, DESIGN 2.2).

Plain SI floats in, plain SI floats out (a `ChargeGas` record). Per unit length of joint:
N strands of PETN core (core load q, kg/m per strand) in polyester sheaths (D1 inside, D2
outside), inside the inner tube of bore Di.

Sequence (all instantaneous, ideal gas, isentropic expansions):
  1. PETN gas expands from the packed diameter D0 to the sheath bore D1        (Eq 1)
  2. a fraction of the sheath gasifies and mixes (energy balance, corrected)  (Eqs 2-5)
  3. the N strands' mixed gas expands to the inner-tube bore Di               (Eq 6)
  4. p = R rho T with the mixture's R from the constituents' mass fractions    (Eq 7)

Choices made where the paper is silent (documented here, used by gas.network):
  * C1, the constant-volume specific heat of the PETN gas, is R1/(gamma1 - 1).
  * Eq 6 uses the mixture's ratio gamma12 = 1 + R12/C12 (the gas expanding there is the mixture);
    the network then carries that same single gas (R12, C12, gamma12), so the energy that the
    charge puts into subcell A, M C12 T, is exactly the internal energy the network starts from.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

__all__ = ["ChargeGas", "packed_diameter", "charge_gas"]


@dataclass(frozen=True)
class ChargeGas:
    """Mixed charge gas per unit joint length, after expansion into the inner tube (SI).

    mass_per_length  kg/m   gas mass in the inner tube, all N strands (PETN + gasified sheath)
    temperature      K      T of Eq 6
    density          kg/m^3 rho in the inner-tube bore
    pressure         Pa     p of Eq 7
    R, cv, gamma            mixture gas constant J/(kg K), C12 J/(kg K), cp/cv
    energy_per_length J/m   internal energy deposited, M C12 T
    chemical_energy_per_length J/m  N q e_explosion (for the budget only, not used by the network)
    T1_prime, T12    K      intermediate temperatures of Eqs 1 and 4
    """

    mass_per_length: float
    temperature: float
    density: float
    pressure: float
    R: float
    cv: float
    gamma: float
    energy_per_length: float
    chemical_energy_per_length: float
    T1_prime: float
    T12: float
    petn_mass_per_length: float
    sheath_gas_mass_per_length: float


def packed_diameter(core_load, packing_density):
    """D0 (m) of the packed PETN core: q = rho0 pi D0^2 / 4 (q kg/m, rho0 kg/m^3)."""
    return math.sqrt(4.0 * core_load / (math.pi * packing_density))


def charge_gas(*, strands, core_load, packing_density, explosion_temperature, gamma, gas_constant,
               sheath_inner_diameter, sheath_outer_diameter, sheath_density, sheath_gasified_fraction,
               sheath_gas_cv, sheath_gas_constant, sheath_heat_of_gasification, ambient_temperature,
               inner_tube_bore, explosion_energy=0.0):
    """Gas state in the inner tube right after ignition, per unit length (paper Eqs 1-7).

    Arguments (SI): strands N; core_load q (kg/m per strand); packing_density rho0 (kg/m^3);
    explosion_temperature T0 (K); gamma gamma1 and gas_constant R1 (J/(kg K)) of the PETN gas;
    sheath_inner/outer_diameter D1, D2 (m); sheath_density (kg/m^3); sheath_gasified_fraction
    (-); sheath_gas_cv C2 and sheath_gas_constant R2 (J/(kg K)); sheath_heat_of_gasification
    Hg2 (J/kg); ambient_temperature Ta (K); inner_tube_bore Di (m); explosion_energy (J/kg,
    budget only).
    """
    g1 = gamma
    D0 = packed_diameter(core_load, packing_density)
    D1, D2, Di = sheath_inner_diameter, sheath_outer_diameter, inner_tube_bore
    if not (0.0 < D0 < D1 < D2):
        raise ValueError(f"need 0 < D0 ({D0:g} m) < D1 ({D1:g} m) < D2 ({D2:g} m)")
    if not strands * D2 ** 2 < Di ** 2:
        raise ValueError(f"{strands} strands of diameter {D2:g} m do not fit in a bore of {Di:g} m")

    C1 = gas_constant / (g1 - 1.0)  # ideal gas: cv = R/(gamma-1)
    M1 = core_load  # PETN gas mass per strand per unit length (kg/m)
    M2 = sheath_gasified_fraction * sheath_density * math.pi / 4.0 * (D2 ** 2 - D1 ** 2)  # gasified sheath
    C2 = sheath_gas_cv

    T1p = explosion_temperature * (D0 / D1) ** (2.0 * (g1 - 1.0))  # paper Eq 1
    C12 = (M1 * C1 + M2 * C2) / (M1 + M2)  # paper Eq 5 (mass-fraction law)
    # Eq 3 -> Eq 4: the sheath gas enters at Ta, pays Hg2; the 815 K gasification point cancels.
    T12 = (M1 * C1 * T1p + M2 * (C2 * ambient_temperature - sheath_heat_of_gasification)) \
        / ((M1 + M2) * C12)  # paper Eq 4, corrected (DESIGN 2.2)
    if not T12 > 0.0:
        raise ValueError(f"mixed charge gas temperature T12 = {T12:g} K is not positive: the sheath "
                         f"gasification (fraction {sheath_gasified_fraction:g}, Hg2 "
                         f"{sheath_heat_of_gasification:g} J/kg) takes more energy than the PETN gas has")
    R12 = (M1 * gas_constant + M2 * sheath_gas_constant) / (M1 + M2)  # Eq 7's R by mass fractions
    g12 = 1.0 + R12 / C12  # ideal-gas mixture: cp - cv = R
    T = T12 * (strands * (D2 / Di) ** 2) ** (g12 - 1.0)  # paper Eq 6 (area ratio = volume ratio)
    m = strands * (M1 + M2)  # total gas per unit length in the tube
    rho = m / (math.pi / 4.0 * Di ** 2)  # density in the bore
    p = R12 * rho * T  # paper Eq 7
    return ChargeGas(mass_per_length=m, temperature=T, density=rho, pressure=p, R=R12, cv=C12,
                     gamma=g12, energy_per_length=m * C12 * T,
                     chemical_energy_per_length=strands * core_load * explosion_energy,
                     T1_prime=T1p, T12=T12, petn_mass_per_length=strands * M1,
                     sheath_gas_mass_per_length=strands * M2)
