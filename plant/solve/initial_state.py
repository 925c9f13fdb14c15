"""The rough rest state every run settles from, made of the rest values the states declare."""

from __future__ import annotations

import numpy as np

from plant.layout import STATE, STATE_REST
from plant.params import PlantParams


def initial_state(params: PlantParams, cylinder_position: float = 0.0) -> np.ndarray:
    """A rough rest state (tank pressures, spools centred, cut-off open); settle it before use.

    Each state's rest value is declared beside its component's equations
    (:data:`plant.layout.STATE_REST`); the cylinder stands at ``cylinder_position`` [m].
    ``params`` is taken for the call's sake: no rest value depends on a parameter yet.
    """
    z = STATE_REST.copy()
    z[STATE.cylinder_position] = cylinder_position
    return z
