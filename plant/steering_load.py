"""Steering load of the front tyres on the ground (tractor stationary in the paper's tests).

Scrub torque of the turning tyres opposes the steering rate and grows with the steering angle
(tyre twist-up); king-pin inclination adds a centring torque. Rolling changes the load: the
factor (1 + k v) carries the speed dependence the paper names (k = 0 for the stationary tests).
"""

from __future__ import annotations

import math

from numba import njit


@njit(cache=True)
def steering_torque(
    delta: float,
    rate: float,
    scrub: float,
    scrub_gradient: float,
    centring: float,
    rate_smooth: float,
    speed_factor: float,
    speed: float,
) -> float:
    """Resisting torque about the king pins [N m], + opposing a left-going motion."""
    m_scrub = (scrub + scrub_gradient * abs(delta)) * math.tanh(rate / rate_smooth)
    return (m_scrub + centring * delta) * (1.0 + speed_factor * abs(speed))
