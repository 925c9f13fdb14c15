"""Double-acting, double-rod steering cylinder: chambers, friction, end stops, seal leakage.

x = 0 at mid-stroke, + towards A extending (left turn); chamber A volume V_A0 + A (s/2 + x).
"""

from __future__ import annotations

import math

from numba import njit


def piston_area(bore: float, rod: float) -> float:
    """Annulus area [m^2] of the double-rod piston."""
    return math.pi / 4.0 * (bore * bore - rod * rod)


@njit(cache=True)
def friction_force(v: float, coulomb: float, viscous: float, v_smooth: float) -> float:
    """Seal friction [N]: Coulomb (tanh-smoothed) + viscous."""
    return coulomb * math.tanh(v / v_smooth) + viscous * v


@njit(cache=True)
def end_stop_force(x: float, v: float, half_stroke: float, k: float, c: float) -> float:
    """Contact force [N] of the end stops beyond +-half stroke (spring-damper, push only)."""
    if x > half_stroke:
        f = -k * (x - half_stroke) - c * v
        return f if f < 0.0 else 0.0
    if x < -half_stroke:
        f = -k * (x + half_stroke) - c * v
        return f if f > 0.0 else 0.0
    return 0.0
