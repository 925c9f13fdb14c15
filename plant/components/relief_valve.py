"""Direct-acting relief valve of the add-on block (CF line to tank)."""

from __future__ import annotations

from numba import njit

from plant.components.orifice import softplus


@njit(cache=True)
def relief_flow(pressure: float, cracking: float, gradient: float, smoothing: float) -> float:
    """Q = g max(p - p_crack, 0) [m^3/s] (linear override characteristic, rounded corner)."""
    return gradient * softplus(pressure - cracking, smoothing)
