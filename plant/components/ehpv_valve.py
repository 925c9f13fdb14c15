"""The EHPV: proportional 4/3 closed-centre spool valve driven by the solenoid, LVDT on the spool.

Spool: second order to its set-point (x_ref = drive * stroke, limited to the rated stroke),
x'' = wn^2 (x_ref - x) - 2 zeta wn x', held inside +-(stroke + over-travel) by a stiff stop: the
mechanical stop (solenoid pole face) sits a little beyond the rated 4 mm so that the controller can
always reach full opening, and a lightly damped step may carry the spool past the rated stroke.
Four metering edges P->A, B->T (open for x > 0) and
P->B, A->T (open for x < 0), each with its own area gradient (width) and overlap (+ dead band,
- underlap), plus laminar radial-clearance leakage.
"""

from __future__ import annotations

import math

from numba import njit

from plant.components.orifice import softplus
from plant.declare import LPM_100BAR, Declaration, Param, Slot

DECLARATION = Declaration(
    "ehpv_valve",
    params=(
        Param("ehpv.stroke", "mm", 1e-3, 1.0, 10.0),
        Param("ehpv.natural_frequency", "Hz", 2 * math.pi, 1.0, 200.0),
        Param("ehpv.damping_ratio", "-", 1.0, 0.1, 3.0),
        Param("ehpv.width_pa", "mm", 1e-3, 0.1, 50.0, doc="P->A area gradient"),
        Param("ehpv.width_bt", "mm", 1e-3, 0.1, 50.0),
        Param("ehpv.width_pb", "mm", 1e-3, 0.1, 50.0),
        Param("ehpv.width_at", "mm", 1e-3, 0.1, 50.0),
        Param("ehpv.overlap_pa", "mm", 1e-3, -1.0, 2.0, doc="+ overlap (dead band), - underlap"),
        Param("ehpv.overlap_bt", "mm", 1e-3, -1.0, 2.0),
        Param("ehpv.overlap_pb", "mm", 1e-3, -1.0, 2.0),
        Param("ehpv.overlap_at", "mm", 1e-3, -1.0, 2.0),
        Param("ehpv.edge_smoothing", "mm", 1e-3, 0.0005, 0.1),
        Param("ehpv.edge_hydraulic_diameter", "mm", 1e-3, 0.1, 20.0),
        Param("ehpv.clearance_leakage", "L/min/100bar", LPM_100BAR, 0.0, 5.0, doc="per edge"),
        Param("ehpv.ls_pickup_travel", "mm", 1e-3, 0.01, 2.0),
        Param("ehpv.overtravel", "mm", 1e-3, 0.0, 2.0, doc="end stop beyond the rated stroke"),
    ),
    states=(
        Slot("spool_position", "m", "", 1e-3),
        Slot("spool_velocity", "m/s", "", 1e-2),
    ),
    outputs=(
        Slot("spool_position", "m", "the LVDT's quantity"),
        Slot("flow_a", "m^3/s", "into hose A: metering edges and LS pick-up"),
        Slot("flow_b", "m^3/s", "into hose B"),
    ),
)


@njit(cache=True)
def spool_acceleration(
    x: float, v: float, x_ref: float, stroke: float, wn: float, zeta: float, overtravel: float
) -> float:
    """x'' of the spool [m/s^2] (mass-spring-damper, second order to the set-point).

    The set-point is limited to +-stroke (the rated stroke); the mechanical end stop, 100x
    stiffer than the drive, acts beyond +-(stroke + overtravel).
    """
    if x_ref > stroke:
        x_ref = stroke
    elif x_ref < -stroke:
        x_ref = -stroke
    a = wn * wn * (x_ref - x) - 2.0 * zeta * wn * v
    x_stop = stroke + overtravel
    if x > x_stop:
        a -= 100.0 * wn * wn * (x - x_stop) + 20.0 * wn * v
    elif x < -x_stop:
        a -= 100.0 * wn * wn * (x + x_stop) + 20.0 * wn * v
    return a


@njit(cache=True)
def edge_area(travel: float, width: float, overlap: float, smoothing: float) -> float:
    """Metering-edge area [m^2] = width * max(travel - overlap, 0) (rounded by ``smoothing``)."""
    return width * softplus(travel - overlap, smoothing)


@njit(cache=True)
def ls_weights(x: float, pickup_travel: float) -> tuple:
    """Share of the LS gallery connected to (A, B); the rest goes to tank (spool centred)."""
    wa = x / pickup_travel
    wa = 0.0 if wa < 0.0 else (1.0 if wa > 1.0 else wa)
    wb = -x / pickup_travel
    wb = 0.0 if wb < 0.0 else (1.0 if wb > 1.0 else wb)
    return wa, wb
