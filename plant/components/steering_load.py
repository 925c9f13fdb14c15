"""Steering load of the front tyres on the ground (tractor stationary in the paper's tests).

Scrub torque of the turning tyres opposes the steering rate and grows with the steering angle
(tyre twist-up); king-pin inclination adds a centring torque. Rolling changes the load: the
factor (1 + k v) carries the speed dependence the paper names (k = 0 for the stationary tests).
"""

from __future__ import annotations

import math

from numba import njit

from plant.declare import Declaration, Param, Slot

DECLARATION = Declaration(
    "steering_load",
    params=(  # of the tyres on the ground
        Param("steering_load.scrub_torque", "N*m", 1.0, 0.0, 20000.0, doc="at centre"),
        Param("steering_load.scrub_gradient", "N*m/rad", 1.0, 0.0, 50000.0),
        Param("steering_load.centring_stiffness", "N*m/rad", 1.0, -10000.0, 20000.0),
        Param("steering_load.scrub_rate", "rad/s", 1.0, 1e-4, 1.0, doc="tanh smoothing"),
        Param("steering_load.breakaway_ratio", "-", 1.0, 0.0, 5.0, doc="static/kinetic scrub - 1"),
        Param("steering_load.breakaway_rate", "rad/s", 1.0, 1e-3, 2.0, doc="Stribeck rate"),
        Param("steering_load.speed_factor", "1/(m/s)", 1.0, -0.5, 2.0, doc="load x (1 + k v)"),
    ),
    outputs=(Slot("steering_torque", "N*m", "load torque on the front axle"),),
)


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
