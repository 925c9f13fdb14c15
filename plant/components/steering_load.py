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
    breakaway: float = 0.0,
    breakaway_rate: float = 1.0,
) -> float:
    """Resisting torque about the king pins [N m], + opposing a left-going motion.

    Scrub (Stribeck form): M = (M0 + k |delta|) (1 + b exp(-(w/w_b)^2)) tanh(w/w_s): the
    stationary tyre breaks away at (1 + b) times its sliding scrub.
    """
    r = rate / breakaway_rate
    stribeck = 1.0 + breakaway * math.exp(-r * r)
    m_scrub = (scrub + scrub_gradient * abs(delta)) * stribeck * math.tanh(rate / rate_smooth)
    return (m_scrub + centring * delta) * (1.0 + speed_factor * abs(speed))
