"""Steering linkage: cylinder position -> front-axle (bicycle) angle -> left/right wheels.

The cylinder acts on the steering arms with an effective lever r = (stroke/2) / delta_max, so
the end stops are the maximum front-axle angle (54 deg = 100 %). Left and right wheel angles
follow ideal Ackermann geometry about the rear axle: tan(delta_i,o) = L / (R -+ t/2),
R = L / tan(delta). Angles + = left turn.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from plant.declare import DEG, Declaration, Param, Slot

DECLARATION = Declaration(
    "steering_linkage",
    params=(
        Param("linkage.track_width", "mm", 1e-3, 1000.0, 3000.0),
        Param("linkage.wheelbase", "mm", 1e-3, 1000.0, 5000.0),
        Param("linkage.max_angle", "deg", DEG, 20.0, 70.0, doc="front-axle angle at the end stop"),
    ),
    outputs=(
        Slot("front_axle_angle", "rad", "bicycle-model angle, + = left"),
        Slot("wheel_angle_left", "rad", "Ackermann"),
        Slot("wheel_angle_right", "rad", "Ackermann"),
    ),
)


@njit(cache=True)
def front_axle_angle(x: float, lever: float) -> float:
    """Front-axle angle [rad] from cylinder position [m]."""
    return x / lever


@njit(cache=True)
def wheel_angles(delta: float, track: float, wheelbase: float) -> tuple:
    """(left, right) wheel angles [rad] for front-axle angle ``delta`` (Ackermann)."""
    if abs(delta) < 1e-9:
        return delta, delta
    t = math.tan(delta)
    # 1/tan(d_l) = 1/tan(d) - t/(2L); 1/tan(d_r) = 1/tan(d) + t/(2L); right angle d > 0 = left
    c = 1.0 / t
    k = track / (2.0 * wheelbase)
    left = math.atan(1.0 / (c - k))
    right = math.atan(1.0 / (c + k))
    if left < 0.0 and delta > 0.0:
        left += math.pi
    if right > 0.0 and delta < 0.0:
        right -= math.pi
    return left, right


def wheel_angles_array(delta: np.ndarray, track: float, wheelbase: float) -> tuple:
    """Vectorised :func:`wheel_angles`."""
    left = np.empty_like(delta)
    right = np.empty_like(delta)
    for i, d in enumerate(delta):
        left[i], right[i] = wheel_angles(float(d), track, wheelbase)
    return left, right
