"""Catalogue of named, parameterised model extensions the diagnosis can switch on.

The catalogue is the one table of each effect: its parameters (unit, the range the diagnosis
searches, the range a parameter file may hold, default), what it means physically, its residual
signature, how the diagnosis screens for it (its ``screen`` rule) and the states it adds. The
``effects.*`` keys of the plant parameters are generated from it (:mod:`plant.layout`,
:mod:`plant.params`; all off by default), so an effect acts inside
:func:`plant.solve.batch.run_open_loop` and :class:`plant.model.Plant` alike; sensor effects
act on one DAQ channel in :mod:`plant.sensors`. Units of the effect parameters are engineering
units (as in the parameter file); search ranges are where the effect is clearly visible in the
paper's conditions without being absurd. An entry without a screening rule fails at import.

    apply_effects(params, {"pump_ripple": {"amplitude": 0.2}, "delay": {"time": 0.03}})
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from dbc.errors import ConfigError
from plant.components.daq import DAQ_CHANNELS
from plant.declare import LPM, LPM_100BAR, Declaration, Param, Slot


class Params(Protocol):
    """What :func:`apply_effects` needs of :class:`plant.params.PlantParams` (which generates
    its effect keys from this catalogue, so this module cannot import it)."""

    def replace(self, overrides: dict[str, float], si: bool = True) -> Params: ...


#: a channel effect's unit and factor to SI on each DAQ channel (its unit "bar|L/min")
CHANNEL_UNITS: dict[str, tuple[str, float]] = {
    "pressure_a": ("bar", 1e5),
    "pressure_b": ("bar", 1e5),
    "flow_a": ("L/min", LPM),
    "flow_b": ("L/min", LPM),
}

#: the residual signatures by channel (tools.diagnosis.signatures) a screening rule reads
Signatures = Mapping[str, Mapping[str, float]]
#: a screening rule: (signatures, the channel of a channel effect or None) -> (score, evidence)
Screen = Callable[[Signatures, "str | None"], "tuple[float, dict]"]


@dataclass(frozen=True)
class EffectParam:
    """One parameter of an effect: name, unit (engineering), the diagnosis's search range
    ``min``..``max``, default, the key it sets; ``si`` the factor to SI and ``limits`` what a
    parameter file may hold (by unit for a channel effect whose unit depends on the channel).
    """

    name: str
    unit: str
    min: float
    max: float
    default: float
    key: str  # parameter key (file units); "{channel}" is replaced for channel effects
    doc: str = ""
    si: float = 1.0
    limits: tuple[float, float] | dict[str, tuple[float, float]] = (0.0, 0.0)
    source: str = ""  # where a typical value or the range comes from, if not the doc

    def entry(self, channel: str | None) -> Param:
        """The plant parameter this sets (on ``channel`` for a channel effect)."""
        unit, si = CHANNEL_UNITS[channel] if self.unit == "bar|L/min" else (self.unit, self.si)
        lo, hi = self.limits[unit] if isinstance(self.limits, dict) else self.limits
        return Param(
            self.key.format(channel=channel),
            unit,
            si,
            lo,
            hi,
            self.default,
            self.source or self.doc,
            self.name in COUNT_PARAMS,
            "default (off)",
        )


@dataclass(frozen=True)
class Effect:
    """A named model extension: its parameters, physical meaning, residual signature, the
    diagnosis's screening rule and the states it adds to the circuit."""

    name: str
    meaning: str
    signature: str
    params: tuple[EffectParam, ...]
    channels: tuple[str, ...] = field(default_factory=tuple)  # for sensor effects
    screen: Screen | None = None
    states: tuple[Slot, ...] = ()

    def __post_init__(self) -> None:
        if self.screen is None:  # a candidate the prescreen cannot score would never be fitted
            raise TypeError(f"effect {self.name!r}: expected a screening rule (screen=...)")

    def param(self, name: str) -> EffectParam:
        for p in self.params:
            if p.name == name:
                return p
        raise KeyError(name)

    def declaration(self) -> Declaration:
        """Its ``effects.*`` parameters (one per channel for a channel effect) and states."""
        chans = self.channels or (None,)
        entries = tuple(p.entry(c) for p in self.params for c in chans)
        return Declaration(self.name, entries, self.states)


# ------------------------------------------------------------------ screening rules
# Each reads the residual signatures by channel and follows the residual signature table of
# hydraulics_facts.md; the score is only a prescreen (larger = more plausible), the decision is
# made by the fits. Channel groups:
_FLOW = ("flow_a", "flow_b")
_PRESS = ("pressure_a", "pressure_b")
_MOTION = ("spool_position", "flow_a", "flow_b", "wheel_angle_left", "wheel_angle_right")


def _pick(sig: Signatures, chs, key: str) -> dict:
    return {c: sig[c][key] for c in chs if c in sig}


def _screen_delay(sig: Signatures, channel: str | None) -> tuple[float, dict]:
    ev = {f"lag_ms.{c}": v for c, v in _pick(sig, _MOTION, "lag_ms").items()}
    return float(np.median(np.abs(list(ev.values())))) / 3.0, ev


def _screen_pump_ripple(sig: Signatures, channel: str | None) -> tuple[float, dict]:
    ev = {
        f"order_prominence.{c}": v
        for c, v in _pick(sig, _PRESS + _FLOW, "order_prominence").items()
    }
    c = max(_PRESS, key=lambda c: sig[c]["order_prominence"])
    ev.update(
        spectral_peak_hz=sig[c]["spectral_peak_hz"],
        engine_order_hz=sig[c]["engine_order_hz"],
        peak_to_order_ratio=sig[c]["peak_to_order_ratio"],
    )
    return max(ev[f"order_prominence.{c}"] for c in _PRESS) / 8.0, ev


def _screen_priority_instability(sig: Signatures, channel: str | None) -> tuple[float, dict]:
    # the same narrow peak in every run (median prominence over runs), at one frequency
    # whatever the engine speed
    ev = {
        f"band_prominence.{c}": v for c, v in _pick(sig, _PRESS + _FLOW, "band_prominence").items()
    }
    c = max(_PRESS + _FLOW, key=lambda c: sig[c]["band_prominence"])
    spread = sig[c]["band_peak_spread_hz"]
    ev.update(
        band_peak_hz=sig[c]["band_peak_hz"],
        band_peak_spread_hz=spread,
        engine_speed_span=sig[c]["band_peak_engine_speed_span"],
    )
    score = sig[c]["band_prominence"] / 8.0
    if np.isfinite(spread) and spread > 2.0:  # it moves between runs: not one limit cycle
        score *= 0.3
    return score, ev


def _screen_deadband(sig: Signatures, channel: str | None) -> tuple[float, dict]:
    ev = {f"gain_small.{c}": sig[c]["gain_small"] for c in (*_FLOW, "wheel_angle_left")}
    ev.update({f"gain_large.{c}": sig[c]["gain_large"] for c in _FLOW})
    ratios = [
        sig[c]["gain_small"] / sig[c]["gain_large"]
        for c in _FLOW
        if np.isfinite(sig[c]["gain_small"]) and sig[c]["gain_large"]
    ]
    return ((1.0 - min(ratios)) / 0.15 if ratios else 0.0), ev


def _screen_hysteresis(sig: Signatures, channel: str | None) -> tuple[float, dict]:
    ev = {
        f"direction_offset_in_noise.{c}": sig[c]["direction_offset"] / sig[c]["noise"]
        for c in _MOTION
        if sig[c]["noise"] > 0
    }
    ev.update({f"lag_ms.{c}": sig[c]["lag_ms"] for c in _FLOW})
    return max((abs(v) for v in ev.values() if np.isfinite(v)), default=0.0) / 3.0, ev


def _correlation_rule(key: str, channels: tuple[str, ...] | None) -> Screen:
    """Screen by the largest |correlation| of the residual with one regressor (/ 0.3);
    ``channels`` None: every channel of the signatures."""

    def rule(sig: Signatures, channel: str | None) -> tuple[float, dict]:
        ev = {f"{key}.{c}": sig[c][key] for c in (sig if channels is None else channels)}
        return max(abs(v) for v in ev.values()) / 0.3, ev

    return rule


def _screen_air(sig: Signatures, channel: str | None) -> tuple[float, dict]:
    ev = {f"corr_pressure.{c}": sig[c]["corr_pressure"] for c in _PRESS}
    ev.update({f"lag_ms.{c}": sig[c]["lag_ms"] for c in _PRESS})
    return max(abs(sig[c]["corr_pressure"]) for c in _PRESS) / 0.3, ev


def _sensor_rule(extra: Callable[[Signatures, str, dict, float], float] | None = None) -> Screen:
    """Screen a sensor effect: a feature of one channel its linked channels do not share.

    ``extra(sig, channel, evidence, one)`` adds the effect's own evidence (its explained share)
    and returns the channel's excess over the others, possibly raised.
    """

    def rule(sig: Signatures, channel: str | None) -> tuple[float, dict]:
        c = channel or ""
        if c not in sig:
            return 0.0, {}
        others = [sig[o]["excess_ratio"] for o in sig if o != c]
        one = sig[c]["excess_ratio"] / max(np.median(others), 1e-9)
        ev = {"channel_excess_over_noise": sig[c]["excess_ratio"], "excess_vs_other_channels": one}
        if extra is not None:
            one = extra(sig, c, ev, one)
        return one * ev.get("explained_share", 0.0) / 1.5, ev

    return rule


def _offset_gain(sig: Signatures, c: str, ev: dict, one: float) -> float:
    ev.update(
        explained_share=sig[c]["sensor_explained"],
        offset=sig[c]["sensor_offset"],
        gain_error=sig[c]["sensor_gain_error"],
    )
    return one


def _lag_like(sig: Signatures, c: str, ev: dict, one: float) -> float:
    ev.update(explained_share=sig[c]["lag_like_explained"])
    ev.update(tau_ms=sig[c]["lag_like_tau_ms"])
    return one


def _trend(sig: Signatures, c: str, ev: dict, one: float) -> float:
    ev.update(explained_share=sig[c]["trend_explained"], drift=sig[c]["trend_drift"])
    return one


def _hum(sig: Signatures, c: str, ev: dict, one: float) -> float:
    # a narrow peak standing out of the channel's noise more than in the others'
    other_p = [sig[o]["hum_prominence"] for o in sig if o != c]
    share = 1.0 - 1.0 / max(sig[c]["hum_prominence"], 1.0)
    ev.update(
        explained_share=share,
        peak_hz=sig[c]["hum_peak_hz"],
        prominence=sig[c]["hum_prominence"],
        prominence_vs_other_channels=sig[c]["hum_prominence"]
        / max(float(np.median(other_p)), 1e-9),
    )
    return max(one, ev["prominence_vs_other_channels"] / 4.0)


CATALOGUE: dict[str, Effect] = {
    "delay": Effect(
        "delay",
        "transport delay of the spool command (CAN, driver, solenoid current build-up)",
        "cross-correlation peak of measured vs simulated flow at a non-zero lag",
        (
            EffectParam(
                "time", "s", 0.0, 0.2, 0.0, "effects.delay", "pure delay", limits=(0.0, 0.5)
            ),
        ),
        screen=_screen_delay,
    ),
    "deadband": Effect(
        "deadband",
        "extra overlap of all four EHPV metering edges (worn/other spool)",
        "gain lost only at small spool commands, no phase shift",
        (
            EffectParam(
                "overlap",
                "mm",
                0.0,
                1.0,
                0.0,
                "effects.deadband",
                "extra overlap",
                1e-3,
                (0.0, 2.0),
            ),
        ),
        screen=_screen_deadband,
    ),
    "hysteresis": Effect(
        "hysteresis",
        "spool backlash/stiction: play between set-point and spool of the given total width",
        "phase lag and a direction-dependent offset",
        (
            EffectParam(
                "width",
                "mm",
                0.0,
                1.0,
                0.0,
                "effects.hysteresis",
                "backlash width",
                1e-3,
                (0.0, 2.0),
            ),
        ),
        screen=_screen_hysteresis,
    ),
    "pump_ripple": Effect(
        "pump_ripple",
        "gear-pump flow ripple at z n / 60 Hz (peak-to-peak fraction of the mean flow)",
        "spectral peak at z * rpm / 60 and harmonics, scaling with engine speed",
        (
            EffectParam(
                "amplitude",
                "-",
                0.0,
                0.3,
                0.0,
                "effects.pump_ripple",
                "peak-to-peak",
                1.0,
                (0.0, 0.5),
            ),
            EffectParam(
                "teeth", "-", 7.0, 20.0, 11.0, "effects.pump_ripple_teeth", "z", 1.0, (5.0, 30.0)
            ),
        ),
        screen=_screen_pump_ripple,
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
                limits=(0.0, 1.0),
                source="amplitude of the priority spool's regulating-force oscillation, fraction "
                "of the spring preload (= relative amplitude of the load-sense margin); the "
                "paper's case uses 0.25, assumption: a limit cycle that swings the margin by a "
                "quarter of the spring setting (+-1.9 bar of 7.7 bar), small enough for the valve "
                "to keep regulating and the steering to follow, the order of the few-bar pressure "
                "fluctuations the study names; no measurement of this valve's oscillation is known",
            ),
            EffectParam(
                "frequency",
                "Hz",
                10.0,
                60.0,
                30.0,
                "effects.priority_instability_frequency",
                "limit-cycle frequency",
                limits=(5.0, 100.0),
                source="assumption: the nominal priority-spool mode is at 26-33 Hz (zeta 0.7-0.8, "
                "eigenvalues of the circuit Jacobian at 4-7 L/min, 900-2200 rpm)",
            ),
        ),
        screen=_screen_priority_instability,
        # the limit cycle's phase (off: frozen, so a run without the effect is unchanged)
        states=(Slot("priority_oscillation_phase", "rad", "of the priority-valve limit cycle"),),
    ),
    "leakage": Effect(
        "leakage",
        "internal leakage across the cylinder piston (laminar, ~ dp / viscosity)",
        "flow deficit proportional to dp / viscosity",
        (
            EffectParam(
                "coefficient",
                "L/min/100bar",
                0.0,
                5.0,
                0.0,
                "effects.leakage",
                "at 40 C",
                LPM_100BAR,
                (0.0, 20.0),
            ),
        ),
        screen=_correlation_rule("corr_pressure_diff", _FLOW + _MOTION),
    ),
    "oil_temperature": Effect(
        "oil_temperature",
        "true oil temperature differs from the measured one (sensor position, warm-up)",
        "residual correlates with oil temperature",
        (
            EffectParam(
                "offset",
                "K",
                -20.0,
                20.0,
                0.0,
                "effects.oil_temperature",
                "true - meas.",
                1.0,
                (-40.0, 40.0),
            ),
        ),
        screen=_correlation_rule("corr_temperature", None),
    ),
    "air": Effect(
        "air",
        "entrained air volume fraction at atmospheric pressure (bulk modulus collapse)",
        "pressure dynamics slower and softer at low pressure",
        (
            EffectParam(
                "fraction",
                "-",
                0.0,
                0.05,
                0.0,
                "effects.air",
                "added to oil.air_fraction",
                1.0,
                (0.0, 0.2),
            ),
        ),
        screen=_screen_air,
    ),
    "steering_load": Effect(
        "steering_load",
        "extra tyre scrub torque growing with the steering angle (soil, tyre pressure)",
        "pressure offset growing with steering angle or speed",
        (
            EffectParam(
                "gradient",
                "N*m/rad",
                -2000.0,
                10000.0,
                0.0,
                "effects.steering_load",
                "extra",
                1.0,
                (-20000.0, 50000.0),
            ),
        ),
        screen=_correlation_rule("corr_angle", _PRESS),
    ),
    "sensor_offset": Effect(
        "sensor_offset",
        "zero offset of one DAQ channel (bar for pressures, L/min for flows)",
        "constant error in one channel only",
        (
            EffectParam(
                "offset",
                "bar|L/min",
                -5.0,
                5.0,
                0.0,
                "effects.sensor_offset_{channel}",
                "",
                limits={"bar": (-50.0, 50.0), "L/min": (-20.0, 20.0)},
            ),
        ),
        DAQ_CHANNELS,
        screen=_sensor_rule(_offset_gain),
    ),
    "sensor_gain": Effect(
        "sensor_gain",
        "gain (span) error of one DAQ channel",
        "proportional error in one channel only",
        (
            EffectParam(
                "gain", "-", 0.8, 1.2, 1.0, "effects.sensor_gain_{channel}", "", limits=(0.5, 1.5)
            ),
        ),
        DAQ_CHANNELS,
        screen=_sensor_rule(_offset_gain),
    ),
    "sensor_lag": Effect(
        "sensor_lag",
        "first-order lag of one DAQ channel: the sensor's or its amplifier's bandwidth "
        "(tau dy/dt = x - y, cut-off 1 / (2 pi tau))",
        "residual ~ -tau d/dt of that channel, in that channel only (a delay of the plant "
        "would move the linked channels too)",
        (
            EffectParam(
                "tau",
                "s",
                0.0,
                0.1,
                0.0,
                "effects.sensor_lag_{channel}",
                "time constant",
                limits=(0.0, 1.0),
                source="first-order lag tau",
            ),
        ),
        DAQ_CHANNELS,
        screen=_sensor_rule(_lag_like),
    ),
    "sensor_drift": Effect(
        "sensor_drift",
        "zero drift of one DAQ channel over a record, from the tare at its start (bar for "
        "pressures, L/min for flows, the change from start to end)",
        "slow trend of the residual within each record, growing with time from the start, in "
        "one channel only",
        (
            EffectParam(
                "drift",
                "bar|L/min",
                -5.0,
                5.0,
                0.0,
                "effects.sensor_drift_{channel}",
                "",
                limits=(-50.0, 50.0),
                source="zero drift/record",
            ),
        ),
        DAQ_CHANNELS,
        screen=_sensor_rule(_trend),
    ),
    "sensor_hum": Effect(
        "sensor_hum",
        "fixed-frequency interference picked up by one DAQ channel (mains hum, PWM drive); "
        "above the DAQ's Nyquist frequency it shows at its alias",
        "narrow spectral peak at one frequency in every record of one channel only, whatever "
        "the engine speed, absent from the physically linked channels",
        (
            EffectParam(
                "amplitude",
                "bar|L/min",
                0.0,
                2.0,
                0.0,
                "effects.sensor_hum_{channel}",
                "peak",
                limits=(0.0, 20.0),
                source="interference amplitude",
            ),
            EffectParam(
                "frequency",
                "Hz",
                1.0,
                5000.0,
                50.0,
                "effects.sensor_hum_frequency_{channel}",
                "",
                limits=(0.1, 1e5),
            ),
        ),
        DAQ_CHANNELS,
        screen=_sensor_rule(_hum),
    ),
}

SENSOR_EFFECTS: tuple[str, ...] = tuple(n for n, e in CATALOGUE.items() if e.channels)


#: effect parameters that count something (teeth): whole numbers only
COUNT_PARAMS = ("teeth",)


def apply_effects(params: Params, effects: dict[str, dict] | None) -> Params:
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
    # every key exists: the schema's effect keys are generated from this catalogue
    return params.replace(overrides, si=False)
