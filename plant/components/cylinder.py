"""Double-acting, double-rod steering cylinder: chambers, friction, end stops, seal leakage.

x = 0 at mid-stroke, + towards A extending (left turn); chamber A volume V_A0 + A (s/2 + x).
"""

from __future__ import annotations

import math

from numba import njit

from plant.declare import LPM_100BAR, Declaration, Param, Slot

DECLARATION = Declaration(
    "cylinder",
    params=(
        Param("cylinder.bore", "mm", 1e-3, 20.0, 200.0),
        Param("cylinder.rod", "mm", 1e-3, 0.0, 150.0, doc="double rod: both sides"),
        Param("cylinder.stroke", "mm", 1e-3, 50.0, 1000.0),
        Param("cylinder.dead_volume", "cm^3", 1e-6, 1.0, 1000.0, doc="each chamber"),
        Param("cylinder.mass", "kg", 1.0, 1.0, 10000.0, doc="equivalent moving mass"),
        Param("cylinder.coulomb_friction", "N", 1.0, 0.0, 20000.0),
        Param("cylinder.viscous_friction", "N*s/m", 1.0, 0.0, 1e6),
        Param("cylinder.friction_velocity", "mm/s", 1e-3, 0.01, 100.0),
        Param("cylinder.seal_leakage", "L/min/100bar", LPM_100BAR, 0.0, 10.0),
        Param("cylinder.end_stop_stiffness", "N/mm", 1e3, 10.0, 1e6),
        Param("cylinder.end_stop_damping", "N*s/m", 1.0, 0.0, 1e7),
    ),
    states=(
        # at rest where the run asks it to be (initial_state's cylinder_position)
        Slot("cylinder_position", "m", "0 = centre, + = left", 1e-2),
        Slot("cylinder_velocity", "m/s", "", 1e-2),
    ),
    outputs=(Slot("cylinder_position", "m"), Slot("cylinder_velocity", "m/s")),
)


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
