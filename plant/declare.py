"""What a part of the plant declares about itself: its parameters and the slots it adds.

A component module (``plant/components/*.py``), the sensors, the solver and each effect of the
catalogue hold one :class:`Declaration` beside their equations. :mod:`plant.layout` iterates
them and generates the state and output vectors' slots, the states' Newton scales and rest
values, and :mod:`plant.params` the parameter schema (file unit, factor to SI, range, default),
so a fact about a component is written once, where its equations are (as a Hopsan component
declares its ports and parameters with unit and default beside its equations).
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class Param:
    """One plant parameter: dotted key, file unit, factor file -> SI, physical range (file
    units), default (file units; None: the parameter file must give it).

    ``count``: a whole number in the file (teeth, iterations); ``source``: where the default
    comes from, recorded when the file leaves the key out.
    """

    key: str
    unit: str
    si: float
    lo: float
    hi: float
    default: float | None = None
    doc: str = ""
    count: bool = False
    source: str = "default"


@dataclass(frozen=True)
class Slot:
    """One slot of the state or the output vector: name, SI unit, meaning.

    For a state, ``scale`` is its unit's typical size (the Newton and tolerance scale of the
    integrators) and ``rest`` its value in the rough rest state the settling run starts from.
    """

    name: str
    unit: str
    doc: str = ""
    scale: float = 1.0
    rest: float = 0.0


@dataclass(frozen=True)
class Declaration:
    """What one part of the plant adds to the layout: parameters, states, outputs (in order)."""

    name: str
    params: tuple[Param, ...] = ()
    states: tuple[Slot, ...] = ()
    outputs: tuple[Slot, ...] = ()


#: file unit -> SI factors that are not a power of ten
DEG = math.pi / 180.0  # deg -> rad
LPM = 1e-3 / 60.0  # L/min -> m^3/s
LPM_100BAR = 1e-3 / 60.0 / 1e7  # (L/min per 100 bar) -> m^3/s/Pa
