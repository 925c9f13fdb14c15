"""Engine-driven external gear pump (paper: 21 cc/rev, 1:1 on the engine)."""

from __future__ import annotations

import math

from numba import njit

from plant.declare import LPM_100BAR, Declaration, Param, Slot

DECLARATION = Declaration(
    "gear_pump",
    params=(
        Param("pump.displacement", "cm^3/rev", 1e-6, 1.0, 200.0),
        Param("pump.volumetric_efficiency", "-", 1.0, 0.5, 1.0),
        Param(
            "pump.leakage", "L/min/100bar", LPM_100BAR, 0.0, 10.0, doc="at reference temperature"
        ),
        Param(
            "pump.ripple_amplitude", "-", 1.0, 0.0, 0.5, doc="peak-to-peak fraction of mean flow"
        ),
        Param("pump.teeth", "-", 1.0, 5.0, 30.0, count=True),
        Param("pump.outlet_volume", "L", 1e-3, 0.005, 5.0),
    ),
    states=(Slot("pump_pressure", "Pa", "pump outlet / priority inlet", 1e5, 5e5),),
    outputs=(Slot("pump_flow", "m^3/s", "delivered flow"), Slot("pump_pressure", "Pa")),
)


@njit(cache=True)
def pump_flow(
    engine_speed: float,
    shaft_angle: float,
    pressure: float,
    displacement: float,
    volumetric_efficiency: float,
    leakage: float,
    mu_ref: float,
    mu: float,
    ripple: float,
    teeth: float,
) -> float:
    """Delivered flow [m^3/s]: Q = D n/(2 pi) eta_v (1 + r/2 sin(z theta)) - C_l p mu_ref/mu.

    ``engine_speed`` [rad/s], ``shaft_angle`` [rad] (the ripple phase, frequency z n / 60 in
    rpm terms), ``ripple`` the peak-to-peak fraction of mean flow, ``leakage`` [m^3/s/Pa] at mu_ref.
    """
    q = displacement * engine_speed / (2.0 * math.pi) * volumetric_efficiency
    if ripple > 0.0:
        q *= 1.0 + 0.5 * ripple * math.sin(teeth * shaft_angle)
    q -= leakage * pressure * mu_ref / mu
    return q


def nominal_flow_lpm(engine_rpm: float, displacement_cc: float = 21.0) -> float:
    """Geometric flow [L/min] of the pump at ``engine_rpm`` (volumetric efficiency 1)."""
    return displacement_cc * engine_rpm / 1000.0
