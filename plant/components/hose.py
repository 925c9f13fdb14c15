"""Hydraulic volumes: hoses and chambers as pressure nodes."""

from __future__ import annotations

from numba import njit


@njit(cache=True)
def pressure_rate(beta: float, volume: float, net_inflow: float) -> float:
    """Pressure-node equation dp/dt = beta_e / V (sum Q_in - sum Q_out - dV/dt)."""
    return beta / volume * net_inflow


@njit(cache=True)
def node_rate(beta_oil: float, volume: float, hose_volume: float, beta_wall: float, net: float):
    """dp/dt of a node whose ``hose_volume`` part has a compliant wall.

    Capacitance C = V / beta_e + V_hose / beta_wall (oil and wall compliance in parallel).
    """
    return net / (volume / beta_oil + hose_volume / beta_wall)
