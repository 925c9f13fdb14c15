"""The operator's hydrostatic steering unit (orbitrol) in parallel with the EHPV.

Turning the steering wheel at omega meters Q_hsu = D omega / (2 pi) into hose A (out of B, for
omega > 0): the circuit's ``hsu_flow`` input, made from the steering-wheel rate by the batch
runner's input grid and by the stepwise plant (an operator override in the fault scenarios).
"""

from __future__ import annotations

import math

from plant.declare import Declaration, Param

DECLARATION = Declaration(
    "hydrostatic_unit",
    params=(Param("hydrostatic_unit.displacement", "cm^3/rev", 1e-6, 10.0, 1000.0),),
)


def flow_per_rate(displacement: float) -> float:
    """D / (2 pi) [m^3/rad]: the flow metered per steering-wheel rate (Q_hsu = D omega / (2 pi)).

    The one form both the batch runner and the stepwise plant multiply the rate by, so the two
    give the same flow to the last bit."""
    return displacement / (2.0 * math.pi)
