"""The one channel schema of every run, measured or simulated, and its unit conversions.

Files (CSV, MDF4, CAN logs, reports) carry engineering units; everything inside ehpv is SI.
The conversion between the two happens here and nowhere else: ``to_si`` on the way in,
``from_si`` on the way out. A unit is affine: ``si = file_value * scale + offset``.

Hydraulic power follows the reference study's Eq. 1,
``P[W] = p[bar] * Q[L/min] / (600 * eta) * 1000`` with eta = 0.9, which in SI is
``P = p * Q / eta``; it is taken on the supply hose (the one carrying oil to the cylinder).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dbc.errors import DataError

HYDRAULIC_EFFICIENCY = 0.9  # the reference study's hydraulic efficiency for Eq. 1


@dataclass(frozen=True)
class Unit:
    """An engineering unit and its affine map to SI: ``si = value * scale + offset``."""

    name: str
    si: str
    scale: float
    offset: float = 0.0
    aliases: tuple[str, ...] = ()


@dataclass(frozen=True)
class Channel:
    """One channel of the schema: its name, file unit and physical meaning."""

    name: str
    unit: Unit
    description: str
    kind: str  # "time", "input" (drives the replay) or "output" (compared with the simulation)


_UNITS = {
    "s": Unit("s", "s", 1.0, aliases=("sec", "second", "seconds")),
    "rpm": Unit("rpm", "rad/s", 2.0 * np.pi / 60.0, aliases=("1/min", "min-1", "r/min")),
    "degC": Unit("degC", "K", 1.0, 273.15, aliases=("°C", "C", "deg C", "celsius")),
    "mm": Unit("mm", "m", 1e-3),
    "bar": Unit("bar", "Pa", 1e5),
    "L/min": Unit("L/min", "m^3/s", 1e-3 / 60.0, aliases=("l/min", "lpm", "LPM", "l/mn")),
    "deg": Unit("deg", "rad", np.pi / 180.0, aliases=("°", "degree", "degrees")),
    "W": Unit("W", "W", 1.0, aliases=("watt",)),
    "1": Unit("1", "1", 1.0, aliases=("-", "bool", "on/off")),
}

CHANNELS: dict[str, Channel] = {
    c.name: c
    for c in (
        Channel("time", _UNITS["s"], "time since the start of the record", "time"),
        Channel("engine_speed", _UNITS["rpm"], "engine (= steering pump, 1:1) speed", "input"),
        Channel("oil_temp", _UNITS["degC"], "steering oil temperature in the tank", "input"),
        Channel("spool_command", _UNITS["mm"], "EHPV spool set-point from the controller", "input"),
        Channel(
            "cutoff_open",
            _UNITS["1"],
            "cut-off valve commanded open (1) or closed (0) by the controller",
            "input",
        ),
        Channel("spool_position", _UNITS["mm"], "EHPV spool position from the LVDT", "output"),
        Channel("pressure_a", _UNITS["bar"], "pressure in hose A (EHPV to cylinder)", "output"),
        Channel("pressure_b", _UNITS["bar"], "pressure in hose B (EHPV to cylinder)", "output"),
        Channel("flow_a", _UNITS["L/min"], "flow in hose A, + towards the cylinder", "output"),
        Channel("flow_b", _UNITS["L/min"], "flow in hose B, + towards the cylinder", "output"),
        Channel("wheel_angle_left", _UNITS["deg"], "left front wheel angle, + = left", "output"),
        Channel("wheel_angle_right", _UNITS["deg"], "right front wheel angle, + = left", "output"),
        Channel(
            "hydraulic_power",
            _UNITS["W"],
            "hydraulic power on the supply hose, Eq. 1 with eta = 0.9",
            "output",
        ),
    )
}

CHANNEL_NAMES: tuple[str, ...] = tuple(CHANNELS)
INPUT_CHANNELS: tuple[str, ...] = tuple(n for n, c in CHANNELS.items() if c.kind == "input")
OUTPUT_CHANNELS: tuple[str, ...] = tuple(n for n, c in CHANNELS.items() if c.kind == "output")
# channels a file may omit because they are computed from others (Eq. 1)
DERIVED_CHANNELS: tuple[str, ...] = ("hydraulic_power",)
# inputs a file may omit: without them the replay takes their default (the cut-off valve open
# throughout, as a record made while the steering stays engaged)
OPTIONAL_CHANNELS: tuple[str, ...] = ("cutoff_open",)


def _norm(unit: str) -> str:
    return unit.strip().replace(" ", "").lower()


def unit_matches(channel: str, unit: str) -> bool:
    """True if ``unit`` (as written in a file) is the schema's unit of ``channel``."""
    u = CHANNELS[channel].unit
    return _norm(unit) in {_norm(a) for a in (u.name, *u.aliases)}


def check_unit(channel: str, unit: str, source: str) -> None:
    """Raise DataError unless ``unit`` is the file unit of ``channel``."""
    if channel not in CHANNELS:
        raise DataError(
            f"{source}: unknown channel {channel!r}; expected one of {', '.join(CHANNEL_NAMES)}"
        )
    if not unit_matches(channel, unit):
        raise DataError(
            f"{source}: channel {channel!r} has unit {unit!r}; expected "
            f"{CHANNELS[channel].unit.name!r}"
        )


def to_si(channel: str, values: np.ndarray) -> np.ndarray:
    """File (engineering) units -> SI for ``channel``."""
    u = CHANNELS[channel].unit
    return np.asarray(values, dtype=float) * u.scale + u.offset


def from_si(channel: str, values: np.ndarray) -> np.ndarray:
    """SI -> file (engineering) units for ``channel``."""
    u = CHANNELS[channel].unit
    return (np.asarray(values, dtype=float) - u.offset) / u.scale


def file_unit(channel: str) -> str:
    """The unit string written to files for ``channel``."""
    return CHANNELS[channel].unit.name


def hydraulic_power(
    pressure_a: np.ndarray,
    pressure_b: np.ndarray,
    flow_a: np.ndarray,
    flow_b: np.ndarray,
    eta: float = HYDRAULIC_EFFICIENCY,
) -> np.ndarray:
    """Hydraulic power [W] on the supply hose, the reference study's Eq. 1 in SI: P = p Q / eta.

    The supply hose is the one whose flow goes towards the cylinder (flow > 0); its pressure
    times that flow is the power the EHPV delivers to the steering cylinder.
    """
    pa, pb = np.asarray(pressure_a, float), np.asarray(pressure_b, float)
    qa, qb = np.asarray(flow_a, float), np.asarray(flow_b, float)
    return (pa * np.clip(qa, 0.0, None) + pb * np.clip(qb, 0.0, None)) / eta


def schema_table() -> list[dict[str, str]]:
    """The schema as rows of name, file unit, SI unit and description (for docs and reports)."""
    return [
        {"name": c.name, "unit": c.unit.name, "si_unit": c.unit.si, "description": c.description}
        for c in CHANNELS.values()
    ]
