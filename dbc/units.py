"""The one table that converts DBC engineering units to SI and back.

Every signal value crosses the codec's Python API in SI (rad, rad/s, m, m/s, Pa, m^3/s, K, s,
fraction); the DBC files keep the units their standards use (rpm, deg, bar, L/min, mm, km^-1,
%, degC, min). ``si = phys * factor + offset`` and ``phys = (si - offset) / factor``.
"""

from __future__ import annotations

import math

from dbc.errors import ConfigError

#: DBC unit -> (factor, offset) with si = phys * factor + offset.
UNIT_TO_SI: dict[str, tuple[float, float]] = {
    # dimensionless, counts, enumerations
    "": (1.0, 0.0),
    "turns": (1.0, 0.0),  # whole steering-wheel turns (a count, not an angle)
    # already SI
    "rad": (1.0, 0.0),
    "rad/s": (1.0, 0.0),
    "m": (1.0, 0.0),
    "m/s": (1.0, 0.0),
    "m/s^2": (1.0, 0.0),
    "s": (1.0, 0.0),
    "K": (1.0, 0.0),
    "Pa": (1.0, 0.0),
    "m^3/s": (1.0, 0.0),
    "1/m": (1.0, 0.0),
    # engineering units
    "rpm": (2.0 * math.pi / 60.0, 0.0),  # rev/min -> rad/s
    "deg": (math.pi / 180.0, 0.0),  # -> rad
    "deg/s": (math.pi / 180.0, 0.0),  # -> rad/s
    "bar": (1e5, 0.0),  # -> Pa
    "L/min": (1e-3 / 60.0, 0.0),  # -> m^3/s
    "mm": (1e-3, 0.0),  # -> m
    "km^-1": (1e-3, 0.0),  # curvature -> 1/m
    "%": (1e-2, 0.0),  # -> fraction
    "degC": (1.0, 273.15),  # -> K
    "ms": (1e-3, 0.0),  # -> s
    "min": (60.0, 0.0),  # -> s
    "km/h": (1.0 / 3.6, 0.0),  # -> m/s
}


def si_conversion(unit: str) -> tuple[float, float]:
    """Return ``(factor, offset)`` so that ``si = value_in_unit * factor + offset``.

    Raises :class:`ConfigError` for a unit the table does not know.
    """
    try:
        return UNIT_TO_SI[unit.strip()]
    except KeyError:
        raise ConfigError(
            f"unknown DBC unit {unit!r}: expected one of {sorted(UNIT_TO_SI)}"
        ) from None


def to_si(value: float, unit: str) -> float:
    """Convert ``value`` in the DBC ``unit`` to SI."""
    factor, offset = si_conversion(unit)
    return value * factor + offset


def from_si(value: float, unit: str) -> float:
    """Convert an SI ``value`` to the DBC ``unit``."""
    factor, offset = si_conversion(unit)
    return (value - offset) / factor
