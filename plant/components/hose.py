"""Hydraulic volumes: hoses and chambers as pressure nodes."""

from __future__ import annotations

from numba import njit

from plant.declare import Declaration, Param, Slot

DECLARATION = Declaration(
    "hose",
    params=(  # hoses EHPV -> cylinder and tank
        Param("hose.volume_a", "L", 1e-3, 0.005, 5.0),
        Param("hose.volume_b", "L", 1e-3, 0.005, 5.0),
        Param("hose.tank_pressure", "bar", 1e5, 0.0, 10.0),
        Param(
            "hose.wall_bulk_modulus",
            "MPa",
            1e6,
            50.0,
            1e5,
            doc="radial compliance of the hose wall",
        ),
    ),
    states=(
        Slot("pressure_a", "Pa", "hose + chamber A", 1e5, 2e5),
        Slot("pressure_b", "Pa", "hose + chamber B", 1e5, 2e5),
    ),
    outputs=(Slot("pressure_a", "Pa"), Slot("pressure_b", "Pa")),
)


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
