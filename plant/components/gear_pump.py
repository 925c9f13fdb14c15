"""Engine-driven external gear pump (paper: 21 cc/rev, 1:1 on the engine)."""

from __future__ import annotations

import math

from numba import njit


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
