"""Plant parameters: one TOML file, every value with its unit and its source.

The file (default ``plant/ehpv_plant.toml``) holds sections of entries of the form::

    [pump]
    displacement = { value = 21.0, unit = "cm^3/rev", source = "paper: steering pump 21 cc/rev" }

The schema below names every key, the unit the file must use, the factor to SI, and the physical
range. Loading converts to SI once; the compiled model reads a flat ``float64`` array in schema
order (:meth:`PlantParams.array`). Keys of the optional ``[effects]`` and ``[sensors]`` tables
have defaults (effects off), every other key is required.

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
from plant.layout import key_slots

DEFAULT_PATH = Path(__file__).with_name("ehpv_plant.toml")

_DEG = math.pi / 180.0
_LPM_100BAR = 1e-3 / 60.0 / 1e7  # (L/min per 100 bar) -> m^3/s/Pa


@dataclass(frozen=True)
class Entry:
    """One parameter: file unit, factor file->SI, physical range (file units), default or None."""

    key: str
    unit: str
    si: float
    lo: float
    hi: float
    default: float | None = None
    doc: str = ""


def _e(key, unit, si, lo, hi, default=None, doc=""):
    return Entry(key, unit, si, lo, hi, default, doc)


# Order matters: it is the layout of the compiled parameter array.
SCHEMA: list[Entry] = [
    # oil
    _e("oil.walther_a", "-", 1.0, 5.0, 15.0, doc="Walther constant A"),
    _e("oil.walther_b", "-", 1.0, 2.0, 6.0, doc="Walther constant B"),
    _e("oil.density_15c", "kg/m^3", 1.0, 800.0, 950.0),
    _e("oil.thermal_expansion", "1/K", 1.0, 0.0, 1.5e-3),
    _e("oil.bulk_modulus", "MPa", 1e6, 500.0, 2500.0, doc="air-free oil"),
    _e("oil.air_fraction", "-", 1.0, 0.0, 0.2, doc="entrained air volume fraction at p_atm"),
    _e("oil.polytropic_index", "-", 1.0, 1.0, 1.4),
    _e("oil.atmospheric_pressure", "bar", 1e5, 0.8, 1.1),
    _e("oil.reference_temperature", "degC", 1.0, 0.0, 100.0, doc="of leakage data"),
    # orifices (AMESim-type Cq(lambda) law)
    _e("orifice.cq_max", "-", 1.0, 0.5, 0.8),
    _e("orifice.critical_flow_number", "-", 1.0, 10.0, 5000.0),
    # pump
    _e("pump.displacement", "cm^3/rev", 1e-6, 1.0, 200.0),
    _e("pump.volumetric_efficiency", "-", 1.0, 0.5, 1.0),
    _e("pump.leakage", "L/min/100bar", _LPM_100BAR, 0.0, 10.0, doc="at reference temperature"),
    _e("pump.ripple_amplitude", "-", 1.0, 0.0, 0.5, doc="peak-to-peak fraction of mean flow"),
    _e("pump.teeth", "-", 1.0, 5.0, 30.0),
    _e("pump.outlet_volume", "L", 1e-3, 0.005, 5.0),
    # priority valve
    _e("priority_valve.spool_diameter", "mm", 1e-3, 5.0, 40.0),
    _e("priority_valve.spool_mass", "g", 1e-3, 1.0, 500.0),
    _e("priority_valve.spring_preload", "N", 1.0, 1.0, 2000.0),
    _e("priority_valve.spring_rate", "N/mm", 1e3, 0.1, 200.0),
    _e("priority_valve.stroke", "mm", 1e-3, 0.5, 20.0),
    _e("priority_valve.viscous_damping", "N*s/m", 1.0, 0.0, 1e4),
    _e("priority_valve.cf_area_max", "mm^2", 1e-6, 1.0, 500.0),
    _e("priority_valve.cf_area_min", "mm^2", 1e-6, 0.0, 500.0),
    _e("priority_valve.cf_closing_length", "mm", 1e-3, 0.5, 30.0),
    _e("priority_valve.ef_overlap", "mm", 1e-3, -2.0, 10.0),
    _e("priority_valve.ef_width", "mm", 1e-3, 0.1, 100.0, doc="EF area gradient"),
    _e("priority_valve.edge_hydraulic_diameter", "mm", 1e-3, 0.1, 20.0),
    _e("priority_valve.damping_orifice_diameter", "mm", 1e-3, 0.1, 5.0),
    _e("priority_valve.dynamic_orifice_diameter", "mm", 1e-3, 0.1, 5.0),
    _e("priority_valve.ls_line_length", "m", 1.0, 0.01, 10.0),
    _e("priority_valve.ls_line_diameter", "mm", 1e-3, 0.2, 10.0),
    _e("priority_valve.pilot_chamber_volume", "cm^3", 1e-6, 0.05, 100.0),
    _e("priority_valve.spring_chamber_volume", "cm^3", 1e-6, 0.05, 100.0),
    _e("priority_valve.ef_back_pressure", "bar", 1e5, 0.0, 50.0),
    _e("priority_valve.cf_line_volume", "L", 1e-3, 0.005, 5.0),
    # EHPV
    _e("ehpv.stroke", "mm", 1e-3, 1.0, 10.0),
    _e("ehpv.natural_frequency", "Hz", 2 * math.pi, 1.0, 200.0),
    _e("ehpv.damping_ratio", "-", 1.0, 0.1, 3.0),
    _e("ehpv.width_pa", "mm", 1e-3, 0.1, 50.0, doc="P->A area gradient"),
    _e("ehpv.width_bt", "mm", 1e-3, 0.1, 50.0),
    _e("ehpv.width_pb", "mm", 1e-3, 0.1, 50.0),
    _e("ehpv.width_at", "mm", 1e-3, 0.1, 50.0),
    _e("ehpv.overlap_pa", "mm", 1e-3, -1.0, 2.0, doc="+ overlap (dead band), - underlap"),
    _e("ehpv.overlap_bt", "mm", 1e-3, -1.0, 2.0),
    _e("ehpv.overlap_pb", "mm", 1e-3, -1.0, 2.0),
    _e("ehpv.overlap_at", "mm", 1e-3, -1.0, 2.0),
    _e("ehpv.edge_smoothing", "mm", 1e-3, 0.0005, 0.1),
    _e("ehpv.edge_hydraulic_diameter", "mm", 1e-3, 0.1, 20.0),
    _e("ehpv.clearance_leakage", "L/min/100bar", _LPM_100BAR, 0.0, 5.0, doc="per edge"),
    _e("ehpv.ls_pickup_travel", "mm", 1e-3, 0.01, 2.0),
    _e("ehpv.overtravel", "mm", 1e-3, 0.0, 2.0, doc="end stop beyond the rated stroke"),
    # cut-off valve and on/off solenoid
    _e("cutoff_valve.area_open", "mm^2", 1e-6, 1.0, 500.0),
    _e("cutoff_valve.switching_time", "ms", 1e-3, 1.0, 1000.0),
    _e("cutoff_valve.hydraulic_diameter", "mm", 1e-3, 0.5, 30.0),
    # relief valve
    _e("relief_valve.cracking_pressure", "bar", 1e5, 20.0, 400.0),
    _e("relief_valve.gradient", "L/min/bar", 1e-3 / 60.0 / 1e5, 0.1, 100.0),
    _e("relief_valve.smoothing", "bar", 1e5, 0.1, 20.0),
    # hoses EHPV -> cylinder and tank
    _e("hose.volume_a", "L", 1e-3, 0.005, 5.0),
    _e("hose.volume_b", "L", 1e-3, 0.005, 5.0),
    _e("hose.tank_pressure", "bar", 1e5, 0.0, 10.0),
    _e("hose.wall_bulk_modulus", "MPa", 1e6, 50.0, 1e5, doc="radial compliance of the hose wall"),
    # cylinder
    _e("cylinder.bore", "mm", 1e-3, 20.0, 200.0),
    _e("cylinder.rod", "mm", 1e-3, 0.0, 150.0, doc="double rod: both sides"),
    _e("cylinder.stroke", "mm", 1e-3, 50.0, 1000.0),
    _e("cylinder.dead_volume", "cm^3", 1e-6, 1.0, 1000.0, doc="each chamber"),
    _e("cylinder.mass", "kg", 1.0, 1.0, 10000.0, doc="equivalent moving mass"),
    _e("cylinder.coulomb_friction", "N", 1.0, 0.0, 20000.0),
    _e("cylinder.viscous_friction", "N*s/m", 1.0, 0.0, 1e6),
    _e("cylinder.friction_velocity", "mm/s", 1e-3, 0.01, 100.0),
    _e("cylinder.seal_leakage", "L/min/100bar", _LPM_100BAR, 0.0, 10.0),
    _e("cylinder.end_stop_stiffness", "N/mm", 1e3, 10.0, 1e6),
    _e("cylinder.end_stop_damping", "N*s/m", 1.0, 0.0, 1e7),
    # steering linkage
    _e("linkage.track_width", "mm", 1e-3, 1000.0, 3000.0),
    _e("linkage.wheelbase", "mm", 1e-3, 1000.0, 5000.0),
    _e("linkage.max_angle", "deg", _DEG, 20.0, 70.0, doc="front-axle angle at the end stop"),
    # steering load of the tyres on the ground
    _e("steering_load.scrub_torque", "N*m", 1.0, 0.0, 20000.0, doc="at centre"),
    _e("steering_load.scrub_gradient", "N*m/rad", 1.0, 0.0, 50000.0),
    _e("steering_load.centring_stiffness", "N*m/rad", 1.0, -10000.0, 20000.0),
    _e("steering_load.scrub_rate", "rad/s", 1.0, 1e-4, 1.0, doc="tanh smoothing"),
    _e("steering_load.breakaway_ratio", "-", 1.0, 0.0, 5.0, doc="static/kinetic scrub - 1"),
    _e("steering_load.breakaway_rate", "rad/s", 1.0, 1e-3, 2.0, doc="Stribeck rate"),
    _e("steering_load.speed_factor", "1/(m/s)", 1.0, -0.5, 2.0, doc="load x (1 + k v)"),
    # hydrostatic steering unit (operator)
    _e("hydrostatic_unit.displacement", "cm^3/rev", 1e-6, 10.0, 1000.0),
    # hydraulic power, paper Eq. 1
    _e("power.efficiency", "-", 1.0, 0.1, 1.0),
    # integrator
    _e("integrator.step", "ms", 1e-3, 0.01, 5.0),
    _e("integrator.newton_tolerance", "-", 1.0, 1e-12, 1e-2),
    _e("integrator.max_newton", "-", 1.0, 1.0, 20.0),
    # sensors (defaults: the datasheet-like values in the file)
    _e("sensors.lvdt_noise", "mm", 1e-3, 0.0, 1.0, 0.005),
    _e("sensors.lvdt_resolution", "mm", 1e-3, 0.0, 1.0, 0.001),
    _e("sensors.lvdt_rate", "Hz", 1.0, 1.0, 100000.0, 1000.0),
    _e("sensors.wheel_angle_noise", "deg", _DEG, 0.0, 5.0, 0.05),
    _e("sensors.wheel_angle_resolution", "deg", _DEG, 0.0, 5.0, 0.1),
    _e("sensors.wheel_angle_rate", "Hz", 1.0, 1.0, 10000.0, 100.0),
    _e("sensors.sasa_noise", "deg", _DEG, 0.0, 5.0, 0.05),
    _e("sensors.sasa_resolution", "deg", _DEG, 0.0, 5.0, 0.1),
    _e("sensors.sasa_rate", "Hz", 1.0, 1.0, 10000.0, 100.0),
    _e("sensors.pressure_noise", "bar", 1e5, 0.0, 10.0, 0.1),
    _e("sensors.pressure_resolution", "bar", 1e5, 0.0, 10.0, 0.01),
    _e("sensors.flow_noise", "L/min", 1e-3 / 60.0, 0.0, 5.0, 0.05),
    _e("sensors.flow_resolution", "L/min", 1e-3 / 60.0, 0.0, 5.0, 0.01),
    _e("sensors.daq_rate", "Hz", 1.0, 1.0, 100000.0, 1000.0),
    # effects (all off by default; see plant/effects.py)
    _e("effects.delay", "s", 1.0, 0.0, 0.5, 0.0),
    _e("effects.deadband", "mm", 1e-3, 0.0, 2.0, 0.0),
    _e("effects.hysteresis", "mm", 1e-3, 0.0, 2.0, 0.0),
    _e("effects.pump_ripple", "-", 1.0, 0.0, 0.5, 0.0),
    _e("effects.pump_ripple_teeth", "-", 1.0, 5.0, 30.0, 11.0),
    _e("effects.leakage", "L/min/100bar", _LPM_100BAR, 0.0, 20.0, 0.0),
    _e("effects.oil_temperature", "K", 1.0, -40.0, 40.0, 0.0),
    _e("effects.air", "-", 1.0, 0.0, 0.2, 0.0),
    _e("effects.steering_load", "N*m/rad", 1.0, -20000.0, 50000.0, 0.0),
    _e("effects.sensor_offset_pressure_a", "bar", 1e5, -50.0, 50.0, 0.0),
    _e("effects.sensor_offset_pressure_b", "bar", 1e5, -50.0, 50.0, 0.0),
    _e("effects.sensor_offset_flow_a", "L/min", 1e-3 / 60.0, -20.0, 20.0, 0.0),
    _e("effects.sensor_offset_flow_b", "L/min", 1e-3 / 60.0, -20.0, 20.0, 0.0),
    _e("effects.sensor_gain_pressure_a", "-", 1.0, 0.5, 1.5, 1.0),
    _e("effects.sensor_gain_pressure_b", "-", 1.0, 0.5, 1.5, 1.0),
    _e("effects.sensor_gain_flow_a", "-", 1.0, 0.5, 1.5, 1.0),
    _e("effects.sensor_gain_flow_b", "-", 1.0, 0.5, 1.5, 1.0),
    # priority-valve limit cycle (appended: the indices above stay as they were)
    _e(
        "effects.priority_instability",
        "-",
        1.0,
        0.0,
        1.0,
        0.0,
        doc="amplitude of the priority spool's regulating-force oscillation, fraction of the "
        "spring preload (= relative amplitude of the load-sense margin); the paper's case uses "
        "0.25, assumption: a limit cycle that swings the margin by a quarter of the spring "
        "setting (+-1.9 bar of 7.7 bar), small enough for the valve to keep regulating and the "
        "steering to follow, the order of the few-bar pressure fluctuations the study names; "
        "no measurement of this valve's oscillation is known",
    ),
    _e(
        "effects.priority_instability_frequency",
        "Hz",
        1.0,
        5.0,
        100.0,
        30.0,
        doc="frequency of that oscillation; assumption: the nominal priority-spool mode is at "
        "26-33 Hz (zeta 0.7-0.8, eigenvalues of the circuit Jacobian at 4-7 L/min, 900-2200 rpm)",
    ),
    # sensor dynamics of the DAQ channels (appended; they act in plant.sensor_effects only)
    *[
        e
        for ch, unit, si in (
            ("pressure_a", "bar", 1e5),
            ("pressure_b", "bar", 1e5),
            ("flow_a", "L/min", 1e-3 / 60.0),
            ("flow_b", "L/min", 1e-3 / 60.0),
        )
        for e in (
            _e(f"effects.sensor_lag_{ch}", "s", 1.0, 0.0, 1.0, 0.0, doc="first-order lag tau"),
            _e(f"effects.sensor_drift_{ch}", unit, si, -50.0, 50.0, 0.0, doc="zero drift/record"),
            _e(f"effects.sensor_hum_{ch}", unit, si, 0.0, 20.0, 0.0, doc="interference amplitude"),
            _e(f"effects.sensor_hum_frequency_{ch}", "Hz", 1.0, 0.1, 1e5, 50.0),
        )
    ],
]

#: parameters that count something: a whole number in the file (11 or 11.0, never 11.5)
COUNTS: frozenset[str] = frozenset(
    {"pump.teeth", "integrator.max_newton", "effects.pump_ripple_teeth"}
)

BY_KEY: dict[str, Entry] = {e.key: e for e in SCHEMA}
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


def _entry(key: str) -> Entry:
    if key not in BY_KEY:
        raise ConfigError(f"unknown plant parameter {key!r}: expected one of the schema keys")
    return BY_KEY[key]


def _checked(entry: Entry, value: object, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ConfigError(
            f"{where}: parameter {entry.key!r} = {value!r}: expected a number in {entry.unit}"
        )
    v = float(value)
    if entry.key in COUNTS and math.isfinite(v) and not v.is_integer():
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
            sources[entry.key] = "default (off)" if entry.key.startswith("effects.") else "default"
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
