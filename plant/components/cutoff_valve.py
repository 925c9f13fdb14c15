"""Cut-off valve and the on/off solenoid valve that pilots it.

The cut-off valve sits between the EHPV work ports and the cylinder hoses (both lines). It opens
only while the controller commands it open AND the on/off solenoid is energised; the pilot
makes it move with a first-order lag whose 95 % time is the switching time.
"""

from __future__ import annotations

from numba import njit

from plant.declare import Declaration, Param, Slot

DECLARATION = Declaration(
    "cutoff_valve",
    params=(
        Param("cutoff_valve.area_open", "mm^2", 1e-6, 1.0, 500.0),
        Param("cutoff_valve.switching_time", "ms", 1e-3, 1.0, 1000.0),
        Param("cutoff_valve.hydraulic_diameter", "mm", 1e-3, 0.5, 30.0),
    ),
    states=(Slot("cutoff_opening", "-", "0 closed, 1 open", 1.0, 1.0),),
    outputs=(Slot("cutoff_opening", "-"),),
)


def cutoff_target(cutoff_open: bool, onoff_solenoid_on: bool) -> float:
    """Commanded opening (1 open, 0 closed) from the two digital commands."""
    return 1.0 if (cutoff_open and onoff_solenoid_on) else 0.0


@njit(cache=True)
def opening_rate(c: float, target: float, switching_time: float) -> float:
    """dc/dt of the opening fraction: (target - c) / tau, tau = switching time / 3."""
    return (target - c) * 3.0 / switching_time


@njit(cache=True)
def area(c: float, area_open: float) -> float:
    """Flow area [m^2] at opening fraction c (clipped to 0..1)."""
    if c < 0.0:
        c = 0.0
    elif c > 1.0:
        c = 1.0
    return c * area_open
