"""ISO VG 46 hydraulic oil: viscosity (Walther / ASTM D341), density and effective bulk modulus."""

from __future__ import annotations

import math

from numba import njit

from plant.declare import Declaration, Param

DECLARATION = Declaration(
    "oil",
    params=(
        Param("oil.walther_a", "-", 1.0, 5.0, 15.0, doc="Walther constant A"),
        Param("oil.walther_b", "-", 1.0, 2.0, 6.0, doc="Walther constant B"),
        Param("oil.density_15c", "kg/m^3", 1.0, 800.0, 950.0),
        Param("oil.thermal_expansion", "1/K", 1.0, 0.0, 1.5e-3),
        Param("oil.bulk_modulus", "MPa", 1e6, 500.0, 2500.0, doc="air-free oil"),
        Param("oil.air_fraction", "-", 1.0, 0.0, 0.2, doc="entrained air volume fraction at p_atm"),
        Param("oil.polytropic_index", "-", 1.0, 1.0, 1.4),
        Param("oil.atmospheric_pressure", "bar", 1e5, 0.8, 1.1),
        Param("oil.reference_temperature", "degC", 1.0, 0.0, 100.0, doc="of leakage data"),
    ),
)

P_ABS_FLOOR = 0.3e5  # Pa absolute, floor of the air-compression law


@njit(cache=True)
def kinematic_viscosity(temperature: float, walther_a: float, walther_b: float) -> float:
    """Kinematic viscosity [m^2/s] at ``temperature`` [K] by Walther's equation (ASTM D341).

    log10(log10(nu + 0.7)) = A - B log10(T), nu in cSt.
    """
    nu_cst = 10.0 ** (10.0 ** (walther_a - walther_b * math.log10(temperature))) - 0.7
    return nu_cst * 1e-6


@njit(cache=True)
def density(temperature: float, density_15c: float, thermal_expansion: float) -> float:
    """Density [kg/m^3]: rho(T) = rho15 (1 - alpha (T - 15 C))."""
    return density_15c * (1.0 - thermal_expansion * (temperature - 288.15))


@njit(cache=True)
def bulk_modulus(
    pressure: float, beta_oil: float, air_fraction: float, poly_n: float, p_atm: float
) -> float:
    """Effective bulk modulus [Pa] of oil with entrained air at gauge ``pressure`` [Pa].

    1/beta_e = (1 - X)/beta_oil + X/(n p),  X = X0 (p0/p)^(1/n)  (p absolute).
    """
    if air_fraction <= 0.0:
        return beta_oil
    p_abs = pressure + p_atm
    if p_abs < P_ABS_FLOOR:
        # below ~0.3 bar abs the released gas is not modelled: holding the stiffness there keeps
        # the node equation well conditioned when a chamber is drained (assumption)
        p_abs = P_ABS_FLOOR
    x = air_fraction * (p_atm / p_abs) ** (1.0 / poly_n)
    if x > 0.99:
        x = 0.99
    return 1.0 / ((1.0 - x) / beta_oil + x / (poly_n * p_abs))
