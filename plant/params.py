"""Plant parameters: one TOML file, every value with its unit and its source.

The file (default ``plant/ehpv_plant.toml``) holds sections of entries of the form::

    [pump]
    displacement = { value = 21.0, unit = "cm^3/rev", source = "paper: steering pump 21 cc/rev" }

The schema (:data:`SCHEMA`) names every key, the unit the file must use, the factor to SI, and
the physical range; it is generated from what the components (the DAQ's sensors among them),
the solver and the effect catalogue declare (:data:`plant.layout.DECLARATIONS`), in that
order. Loading converts to SI once; the compiled model reads a flat ``float64`` array in
schema order (:meth:`PlantParams.array`). Keys of the optional ``[effects]`` and ``[sensors]``
tables have defaults (effects off), every other key is required (unless its declaration gives
a default).

A missing, unknown, garbled or out-of-range entry raises :class:`dbc.errors.ConfigError` naming
the key, the value and what was expected.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from dbc.errors import ConfigError
from plant.declare import Param
from plant.layout import DECLARATIONS, key_slots

DEFAULT_PATH = Path(__file__).with_name("ehpv_plant.toml")

# Order matters: it is the layout of the compiled parameter array.
SCHEMA: list[Param] = [p for d in DECLARATIONS for p in d.params]

BY_KEY: dict[str, Param] = {e.key: e for e in SCHEMA}
if len(BY_KEY) != len(SCHEMA):
    _twice = sorted({e.key for e in SCHEMA if sum(f.key == e.key for f in SCHEMA) > 1})
    raise ValueError(f"plant parameters {_twice}: each expected declared once")
INDEX: dict[str, int] = {e.key: i for i, e in enumerate(SCHEMA)}
N_PARAMS = len(SCHEMA)
#: the parameter array's slots by key: ``P[PARAM.oil.walther_a]`` (compile-time constants for numba)
PARAM = key_slots("ParamSlots", [e.key for e in SCHEMA])


def ix(key: str) -> int:
    """Index of ``key`` in the compiled parameter array."""
    return INDEX[key]


@dataclass
class PlantParams:
    """SI parameter values by key, with the file's unit and source text of each."""

    values: dict[str, float]
    sources: dict[str, str] = field(default_factory=dict)
    path: str = "<defaults>"

    def array(self) -> np.ndarray:
        """The flat float64 array the compiled model reads (schema order)."""
        return np.array([self.values[e.key] for e in SCHEMA], dtype=np.float64)

    def __getitem__(self, key: str) -> float:
        return self.values[key]

    def replace(self, overrides: dict[str, float], si: bool = True) -> PlantParams:
        """A copy with ``overrides`` (SI unless ``si=False``: file units), range-checked."""
        new = dict(self.values)
        for key, value in overrides.items():
            entry = _entry(key)
            v_file = float(value) if not si else float(value) / entry.si
            new[key] = _checked(entry, v_file, self.path) * entry.si
        return PlantParams(new, dict(self.sources), self.path)

    def file_value(self, key: str) -> float:
        """Value of ``key`` in the unit of the parameter file."""
        return self.values[key] / BY_KEY[key].si


def _entry(key: str) -> Param:
    if key not in BY_KEY:
        raise ConfigError(f"unknown plant parameter {key!r}: expected one of the schema keys")
    return BY_KEY[key]


def _checked(entry: Param, value: object, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ConfigError(
            f"{where}: parameter {entry.key!r} = {value!r}: expected a number in {entry.unit}"
        )
    v = float(value)
    if entry.count and math.isfinite(v) and not v.is_integer():
        raise ConfigError(
            f"{where}: parameter {entry.key!r} = {value!r}: expected a whole number (a count) "
            f"from {entry.lo:g} to {entry.hi:g}"
        )
    if not math.isfinite(v) or v < entry.lo or v > entry.hi:
        raise ConfigError(
            f"{where}: parameter {entry.key!r} = {v:g} {entry.unit}: expected "
            f"{entry.lo:g} to {entry.hi:g} {entry.unit}"
        )
    return v


def load_params(path: str | Path | None = None, overrides: dict | None = None) -> PlantParams:
    """Read the plant parameter file (default ``plant/ehpv_plant.toml``) into SI values.

    ``overrides`` maps schema keys to values in the *file's* units (``{"pump.displacement":
    23.0}`` means 23 cm^3/rev). Raises ConfigError on any missing, unknown, garbled or
    out-of-range entry.
    """
    p = Path(path) if path is not None else DEFAULT_PATH
    where = str(p)
    if p.exists() and not p.is_file():  # a FIFO or device would block the read
        raise ConfigError(f"plant parameter file {where}: not a regular file")
    try:
        raw = p.read_bytes()
    except OSError as exc:
        raise ConfigError(f"plant parameter file {where}: cannot read ({exc.strerror})") from None
    try:
        doc = tomllib.loads(raw.decode("utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ConfigError(f"plant parameter file {where}: not valid TOML ({exc})") from None

    values: dict[str, float] = {}
    sources: dict[str, str] = {}
    for section, table in doc.items():
        if not isinstance(table, dict):
            raise ConfigError(
                f"{where}: top-level key {section!r}: expected a [section] table of parameters"
            )
        for name, item in table.items():
            key = f"{section}.{name}"
            if key not in BY_KEY:
                raise ConfigError(f"{where}: unknown parameter {key!r}: expected a schema key")
            entry = BY_KEY[key]
            if not isinstance(item, dict) or "value" not in item:
                raise ConfigError(
                    f"{where}: parameter {key!r} = {item!r}: expected "
                    f'{{ value = <number>, unit = "{entry.unit}", source = "..." }}'
                )
            unit = item.get("unit")
            if unit != entry.unit:
                raise ConfigError(
                    f"{where}: parameter {key!r} unit {unit!r}: expected {entry.unit!r}"
                )
            src = item.get("source")
            if not isinstance(src, str) or not src.strip():
                raise ConfigError(
                    f"{where}: parameter {key!r} source {src!r}: expected a text naming a paper "
                    'figure, a datasheet or "assumption"'
                )
            extra = set(item) - {"value", "unit", "source"}
            if extra:
                raise ConfigError(
                    f"{where}: parameter {key!r} has unknown fields {sorted(extra)}: expected "
                    "value, unit, source"
                )
            values[key] = _checked(entry, item["value"], where) * entry.si
            sources[key] = src
    for entry in SCHEMA:
        if entry.key not in values:
            if entry.default is None:
                raise ConfigError(
                    f"{where}: missing parameter {entry.key!r}: expected a value in {entry.unit} "
                    f"({entry.lo:g} to {entry.hi:g})"
                )
            values[entry.key] = entry.default * entry.si
            sources[entry.key] = entry.source
    params = PlantParams(values, sources, where)
    _check_consistency(params)
    if overrides:
        params = params.replace(overrides, si=False)
        _check_consistency(params)
    return params


def _check_consistency(p: PlantParams) -> None:
    """Relations between parameters that single ranges cannot express."""
    if p["cylinder.rod"] >= p["cylinder.bore"]:
        raise ConfigError(
            f"{p.path}: parameter 'cylinder.rod' = {p.file_value('cylinder.rod'):g} mm: expected "
            f"less than cylinder.bore = {p.file_value('cylinder.bore'):g} mm"
        )
    if p["priority_valve.cf_area_min"] > p["priority_valve.cf_area_max"]:
        raise ConfigError(
            f"{p.path}: parameter 'priority_valve.cf_area_min' = "
            f"{p.file_value('priority_valve.cf_area_min'):g} mm^2: expected at most "
            "priority_valve.cf_area_max"
        )
