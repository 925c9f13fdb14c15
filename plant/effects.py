"""Catalogue of named, parameterised model extensions the diagnosis can switch on.

Each effect maps its parameters onto ``effects.*`` keys of the plant parameters (all off by
default), so it acts inside :func:`plant.solve.batch.run_open_loop` and :class:`plant.model.Plant`
alike; sensor effects act on one DAQ channel in :mod:`plant.sensors`. Units of the effect
parameters are engineering units (as in the parameter file); ranges are where the effect is
clearly visible in the paper's conditions without being absurd.

    apply_effects(params, {"pump_ripple": {"amplitude": 0.2}, "delay": {"time": 0.03}})
"""

from __future__ import annotations

from dataclasses import dataclass, field

from dbc.errors import ConfigError
from plant.params import BY_KEY, PlantParams
from plant.sensors import DAQ_CHANNELS


@dataclass(frozen=True)
class EffectParam:
    """One parameter of an effect: name, unit (engineering), range, default, the key it sets."""

    name: str
    unit: str
    min: float
    max: float
    default: float
    key: str  # parameter key (file units); "{channel}" is replaced for channel effects
    doc: str = ""


@dataclass(frozen=True)
class Effect:
    """A named model extension: its parameters, physical meaning and residual signature."""

    name: str
    meaning: str
    signature: str
    params: tuple[EffectParam, ...]
    channels: tuple[str, ...] = field(default_factory=tuple)  # for sensor effects

    def param(self, name: str) -> EffectParam:
        for p in self.params:
            if p.name == name:
                return p
        raise KeyError(name)


CATALOGUE: dict[str, Effect] = {
    "delay": Effect(
        "delay",
        "transport delay of the spool command (CAN, driver, solenoid current build-up)",
        "cross-correlation peak of measured vs simulated flow at a non-zero lag",
        (EffectParam("time", "s", 0.0, 0.2, 0.0, "effects.delay", "pure delay"),),
    ),
    "deadband": Effect(
        "deadband",
        "extra overlap of all four EHPV metering edges (worn/other spool)",
        "gain lost only at small spool commands, no phase shift",
        (EffectParam("overlap", "mm", 0.0, 1.0, 0.0, "effects.deadband", "extra overlap"),),
    ),
    "hysteresis": Effect(
        "hysteresis",
        "spool backlash/stiction: play between set-point and spool of the given total width",
        "phase lag and a direction-dependent offset",
        (EffectParam("width", "mm", 0.0, 1.0, 0.0, "effects.hysteresis", "backlash width"),),
    ),
    "pump_ripple": Effect(
        "pump_ripple",
        "gear-pump flow ripple at z n / 60 Hz (peak-to-peak fraction of the mean flow)",
        "spectral peak at z * rpm / 60 and harmonics, scaling with engine speed",
        (
            EffectParam("amplitude", "-", 0.0, 0.3, 0.0, "effects.pump_ripple", "peak-to-peak"),
            EffectParam("teeth", "-", 7.0, 20.0, 11.0, "effects.pump_ripple_teeth", "z"),
        ),
    ),
    "priority_instability": Effect(
        "priority_instability",
        "limit cycle of the priority (load-sense compensator) spool at its own frequency: the "
        "regulated margin p_CF - p_LS, and with it the pressure-compensated EHPV flow and the "
        "hose pressures, oscillate (the reference study's 'pressure fluctuations and "
        "instability of the tractor hydraulics')",
        "narrow spectral peak of the flow and pressure residuals at one frequency (10-60 Hz) "
        "that does not scale with engine speed, its amplitude proportional to the flow",
        (
            EffectParam(
                "amplitude",
                "-",
                0.0,
                0.5,
                0.0,
                "effects.priority_instability",
                "margin oscillation amplitude / mean margin",
            ),
            EffectParam(
                "frequency",
                "Hz",
                10.0,
                60.0,
                30.0,
                "effects.priority_instability_frequency",
                "limit-cycle frequency",
            ),
        ),
    ),
    "leakage": Effect(
        "leakage",
        "internal leakage across the cylinder piston (laminar, ~ dp / viscosity)",
        "flow deficit proportional to dp / viscosity",
        (EffectParam("coefficient", "L/min/100bar", 0.0, 5.0, 0.0, "effects.leakage", "at 40 C"),),
    ),
    "oil_temperature": Effect(
        "oil_temperature",
        "true oil temperature differs from the measured one (sensor position, warm-up)",
        "residual correlates with oil temperature",
        (EffectParam("offset", "K", -20.0, 20.0, 0.0, "effects.oil_temperature", "true - meas."),),
    ),
    "air": Effect(
        "air",
        "entrained air volume fraction at atmospheric pressure (bulk modulus collapse)",
        "pressure dynamics slower and softer at low pressure",
        (EffectParam("fraction", "-", 0.0, 0.05, 0.0, "effects.air", "added to oil.air_fraction"),),
    ),
    "steering_load": Effect(
        "steering_load",
        "extra tyre scrub torque growing with the steering angle (soil, tyre pressure)",
        "pressure offset growing with steering angle or speed",
        (
            EffectParam(
                "gradient", "N*m/rad", -2000.0, 10000.0, 0.0, "effects.steering_load", "extra"
            ),
        ),
    ),
    "sensor_offset": Effect(
        "sensor_offset",
        "zero offset of one DAQ channel (bar for pressures, L/min for flows)",
        "constant error in one channel only",
        (
            EffectParam(
                "offset", "bar|L/min", -5.0, 5.0, 0.0, "effects.sensor_offset_{channel}", ""
            ),
        ),
        DAQ_CHANNELS,
    ),
    "sensor_gain": Effect(
        "sensor_gain",
        "gain (span) error of one DAQ channel",
        "proportional error in one channel only",
        (EffectParam("gain", "-", 0.8, 1.2, 1.0, "effects.sensor_gain_{channel}", ""),),
        DAQ_CHANNELS,
    ),
    "sensor_lag": Effect(
        "sensor_lag",
        "first-order lag of one DAQ channel: the sensor's or its amplifier's bandwidth "
        "(tau dy/dt = x - y, cut-off 1 / (2 pi tau))",
        "residual ~ -tau d/dt of that channel, in that channel only (a delay of the plant "
        "would move the linked channels too)",
        (EffectParam("tau", "s", 0.0, 0.1, 0.0, "effects.sensor_lag_{channel}", "time constant"),),
        DAQ_CHANNELS,
    ),
    "sensor_drift": Effect(
        "sensor_drift",
        "zero drift of one DAQ channel over a record, from the tare at its start (bar for "
        "pressures, L/min for flows, the change from start to end)",
        "slow trend of the residual within each record, growing with time from the start, in "
        "one channel only",
        (EffectParam("drift", "bar|L/min", -5.0, 5.0, 0.0, "effects.sensor_drift_{channel}", ""),),
        DAQ_CHANNELS,
    ),
    "sensor_hum": Effect(
        "sensor_hum",
        "fixed-frequency interference picked up by one DAQ channel (mains hum, PWM drive); "
        "above the DAQ's Nyquist frequency it shows at its alias",
        "narrow spectral peak at one frequency in every record of one channel only, whatever "
        "the engine speed, absent from the physically linked channels",
        (
            EffectParam(
                "amplitude", "bar|L/min", 0.0, 2.0, 0.0, "effects.sensor_hum_{channel}", "peak"
            ),
            EffectParam(
                "frequency", "Hz", 1.0, 5000.0, 50.0, "effects.sensor_hum_frequency_{channel}", ""
            ),
        ),
        DAQ_CHANNELS,
    ),
}

SENSOR_EFFECTS: tuple[str, ...] = tuple(n for n, e in CATALOGUE.items() if e.channels)


#: effect parameters that count something (teeth): whole numbers only
COUNT_PARAMS = ("teeth",)


def apply_effects(params: PlantParams, effects: dict[str, dict] | None) -> PlantParams:
    """Parameters with the named effects switched on (values in the effect's units).

    ``effects`` maps effect names to their parameters, e.g. ``{"pump_ripple": {"amplitude":
    0.2}, "sensor_offset": {"channel": "pressure_a", "offset": 2.0}}``; parameters left out take
    their defaults. A channel effect on a second channel is keyed ``NAME@CHANNEL`` (e.g.
    ``"sensor_offset@flow_a"``): both act. Unknown names, missing channels, out-of-range or
    non-integer counts, and two entries setting the same parameter raise ConfigError.
    """
    if not effects:
        return params
    overrides: dict[str, float] = {}
    set_by: dict[str, str] = {}
    for key_name, values in effects.items():
        name = key_name.split("@", 1)[0]
        if name not in CATALOGUE:
            raise ConfigError(
                f"unknown effect {name!r}: expected one of {', '.join(sorted(CATALOGUE))}"
            )
        eff = CATALOGUE[name]
        values = dict(values or {})
        channel = None
        if eff.channels:
            channel = values.pop("channel", None)
            if channel not in eff.channels:
                raise ConfigError(
                    f"effect {name!r} channel {channel!r}: expected one of "
                    + ", ".join(eff.channels)
                )
        known = {p.name for p in eff.params}
        for k in values:
            if k not in known:
                raise ConfigError(
                    f"effect {name!r} parameter {k!r}: expected one of {', '.join(sorted(known))}"
                )
        for p in eff.params:
            v = values.get(p.name, p.default)
            if isinstance(v, bool) or not isinstance(v, int | float) or not (p.min <= v <= p.max):
                raise ConfigError(
                    f"effect {name!r} parameter {p.name!r} = {v!r}: expected {p.min:g} to "
                    f"{p.max:g} {p.unit}"
                )
            if p.name in COUNT_PARAMS and float(v) != int(v):
                raise ConfigError(
                    f"effect {name!r} parameter {p.name!r} = {v!r}: expected a whole number "
                    f"(a count) from {p.min:g} to {p.max:g}"
                )
            key = p.key.format(channel=channel)
            if key in set_by:
                raise ConfigError(
                    f"effect {name!r} parameter {p.name!r}"
                    + (f" on {channel!r}" if channel else "")
                    + f" is also set by {set_by[key]!r}; expected each effect once"
                )
            set_by[key] = key_name
            overrides[key] = float(v)
    for key in overrides:
        if key not in BY_KEY:  # a catalogue/schema mismatch is a programming error
            raise KeyError(key)
    return params.replace(overrides, si=False)
