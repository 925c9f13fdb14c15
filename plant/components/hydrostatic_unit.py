"""The operator's hydrostatic steering unit (orbitrol) in parallel with the EHPV.

Turning the steering wheel at omega meters Q_hsu = D omega / (2 pi) into hose A (out of B, for
omega > 0): the circuit's ``hsu_flow`` input, made from the steering-wheel rate by the batch
runner's input grid and by the stepwise plant (an operator override in the fault scenarios).
"""

from __future__ import annotations

from plant.declare import Declaration, Param

DECLARATION = Declaration(
    "hydrostatic_unit",
    params=(Param("hydrostatic_unit.displacement", "cm^3/rev", 1e-6, 10.0, 1000.0),),
)
