"""Isentropic orifice mass flow, choked and unchoked (paper Eqs 16-18, corrected per DESIGN 2.3).

All quantities SI: area m^2, pressure Pa, temperature K, gas constant J/(kg K), mass flow kg/s.
The kernel is a plain NumPy function, vectorized over every argument by broadcasting.
"""
from __future__ import annotations

import numpy as np

__all__ = ["critical_pressure_ratio", "flow_function", "choked_flow_function", "mass_flow"]


def critical_pressure_ratio(gamma):
    """pr* = (2/(gamma+1))^(gamma/(gamma-1)), the ratio p_d/p_u at which the throat chokes.

    Paper's c3 (Eq 18 condition; the paper prints c4 in one place). Anderson, Modern
    Compressible Flow, Eq 5.21 with M = 1.
    """
    gamma = np.asarray(gamma, dtype=float)
    return (2.0 / (gamma + 1.0)) ** (gamma / (gamma - 1.0))  # paper c3 / DESIGN 2.3


def choked_flow_function(gamma):
    """psi* = sqrt(gamma (2/(gamma+1))^((gamma+1)/(gamma-1))), dimensionless (paper c4 * sqrt(R)).

    Choked flux: mdot = Cd A p_u psi* / sqrt(R T_u) (Anderson, Modern Compressible Flow, Eq 5.38).
    """
    gamma = np.asarray(gamma, dtype=float)
    return np.sqrt(gamma * (2.0 / (gamma + 1.0)) ** ((gamma + 1.0) / (gamma - 1.0)))  # paper Eq 18


def flow_function(pr, gamma):
    """psi(pr) such that mdot = Cd A p_u psi / sqrt(R T_u); pr = p_d/p_u in [0, 1].

    Unchoked (pr >= pr*): psi = sqrt(2 gamma/(gamma-1) (pr^(2/gamma) - pr^((gamma+1)/gamma)))
    (paper Eq 17 corrected, DESIGN 2.3); choked (pr < pr*): psi = psi* (paper Eq 18).
    The two branches are equal at pr* and psi is maximal there (Shapiro, The Dynamics and
    Thermodynamics of Compressible Fluid Flow, vol. 1, sec. 4.5).
    """
    pr = np.clip(np.asarray(pr, dtype=float), 0.0, 1.0)
    gamma = np.asarray(gamma, dtype=float)
    a = pr ** (1.0 / gamma)
    # pr^(2/g) - pr^((g+1)/g) = a (a - pr); one power instead of two (hot loop).
    sub = np.sqrt(np.maximum(2.0 * gamma / (gamma - 1.0) * a * (a - pr), 0.0))  # paper Eq 17
    return np.where(pr < critical_pressure_ratio(gamma), choked_flow_function(gamma), sub)  # Eq 16/18


def mass_flow(area, p_up, T_up, p_down, gamma, R, cd=1.0, T_down=None):
    """Mass flow (kg/s) through an orifice of `area` (m^2), signed, positive from `up` to `down`.

    `p_up`/`T_up` are the pressure (Pa) and temperature (K) on the side called up, `p_down` the
    pressure on the other side. If p_down > p_up the flow reverses and the result is negative; the
    gas then comes from the down side, whose temperature is `T_down` (defaults to `T_up` when not
    given). Exactly zero for equal pressures; zero (no NaN, no warning) when both sides are empty;
    a vacuum downstream (p_down = 0) is choked flow.

    mdot = Cd A p_u psi(p_d/p_u) / sqrt(R T_u)  (paper Eqs 16-18; Anderson, MCF Eq 5.38).
    """
    if T_down is None:
        T_down = T_up
    area, p_up, T_up, p_down, gamma, R, cd, T_down = np.broadcast_arrays(
        *(np.asarray(x, dtype=float) for x in (area, p_up, T_up, p_down, gamma, R, cd, T_down)))
    hi = np.maximum(p_up, p_down)
    lo = np.minimum(p_up, p_down)
    sign = np.sign(p_up - p_down)
    safe_hi = np.where(hi > 0.0, hi, 1.0)  # empty on both sides: avoid 0/0, flow is zero anyway
    pr = lo / safe_hi  # paper Eq 16
    psi = flow_function(pr, gamma)
    T_src = np.where(p_up >= p_down, T_up, T_down)  # the gas leaves the higher-pressure side
    rt = np.where(T_src > 0.0, R * T_src, 1.0)
    return sign * cd * area * hi * psi / np.sqrt(rt)  # paper Eqs 17-18
