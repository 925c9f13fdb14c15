"""Hydraulic volumes: hoses and chambers as pressure nodes."""

from __future__ import annotations

from numba import njit


@njit(cache=True)
def pressure_rate(beta: float, volume: float, net_inflow: float) -> float:
    """Pressure-node equation dp/dt = beta_e / V (sum Q_in - sum Q_out - dV/dt)."""
    return beta / volume * net_inflow
