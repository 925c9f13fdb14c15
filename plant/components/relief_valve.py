"""Direct-acting relief valve of the add-on block (CF line to tank)."""

from __future__ import annotations

from numba import njit

from plant.components.orifice import softplus
from plant.declare import LPM, Declaration, Param, Slot

DECLARATION = Declaration(
    "relief_valve",
    params=(
        Param("relief_valve.cracking_pressure", "bar", 1e5, 20.0, 400.0),
        Param("relief_valve.gradient", "L/min/bar", LPM / 1e5, 0.1, 100.0),
        Param("relief_valve.smoothing", "bar", 1e5, 0.1, 20.0),
    ),
    outputs=(Slot("relief_flow", "m^3/s", "CF line to tank"),),
)


@njit(cache=True)
def relief_flow(pressure: float, cracking: float, gradient: float, smoothing: float) -> float:
    """Q = g max(p - p_crack, 0) [m^3/s] (linear override characteristic, rounded corner)."""
    return gradient * softplus(pressure - cracking, smoothing)
