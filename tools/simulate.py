"""``ehpv simulate``: field-like runs of the paper's test, and the replay of measured runs.

Field-like run (:func:`field_run`): the reference study's stationary test. The target front-axle
angle ramps at RATE [rad/s] from 0 to 16 / 38 / 54 deg (for 0.16 / 0.21 / 0.26 rad/s) after the
engagement and holds (the wait and the hold: :data:`plant.paper_matrix.FIELD_RECORD`). A
rate-tracking controller (:class:`RateTracker`, 100 Hz, feed-forward from the target rate plus
PI on the angle error, the angle estimated from the two measured wheel angles) closes the loop
over the open-loop batch plant (:mod:`plant.solve.batch`), advanced 10 ms at a time with the
integrator's memory carried across, so that the recorded spool command, replayed at once,
reproduces the run sample for sample. The DAQ records at 1 kHz with the plant's sensor model
(:mod:`plant.sensors`: noise, resolution, sample-and-hold), EEC1-resolution engine speed and
DAQ_Status-resolution oil temperature. The pump shaft starts at a random angle (the ripple phase
of a real record is unknown), and so does the priority valve's limit cycle when that effect is
on. Effects switched on with ``--effect`` act in the plant; the file receives only their
consequences.

``--controller firmware`` (:func:`firmware_field_run`) records the same test through the
firmware model over the virtual CAN buses instead: engaged at t = 0, its spool command the
solenoid drive the plant received, and the cut-off valve's command (``cutoff_open``, which the
firmware switches open some 20 ms in) beside it. A record in which the firmware trips is
refused: it is not a record of the test any more.

Replay (:class:`PlantReplay`): drive the plant with a run's measured spool command, engine
speed and oil temperature, optionally with one catalogue effect, and return the channels as
the DAQ would record them without noise (wheel angles held at their sensor rate).
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from functools import partial
from pathlib import Path

import click
import numpy as np

from dbc.errors import ConfigError
from plant.paper_matrix import FIELD_RECORD, FIRMWARE_RECORD, RATES, TARGET_DEG
from tools import channels as ch
from tools import signatures as sg
from tools.datafiles import Run, write_run
from tools.diagnosis import JOINT, NONE, Candidate, Param

DAQ = ("pressure_a", "pressure_b", "flow_a", "flow_b")

CONTROL_PERIOD = 0.01  # s, the controller's loop period (the firmware's 100 Hz angle loop)
RPM_RES = 0.125  # rpm, EEC1 EngineSpeed resolution
TEMP_RES = 0.03125  # degC, DAQ_Status OilTemperature resolution


@dataclass(frozen=True)
class PaperCase:
    """One case of the reference study's test matrix."""

    rpm: float
    rate: float  # rad/s, target front-axle angular velocity
    direction: str  # "left" or "right"

    @property
    def target_deg(self) -> float:
        """Target front-axle angle [deg] of the case's rate, unsigned."""
        return TARGET_DEG[round(self.rate, 2)]

    @property
    def target(self) -> float:
        """Target front-axle angle [rad], signed (+ = left)."""
        return math.radians(self.target_deg) * (1.0 if self.direction == "left" else -1.0)

    @property
    def duration(self) -> float:
        """Length [s] of a field-like record (:data:`plant.paper_matrix.FIELD_RECORD`)."""
        return FIELD_RECORD.duration(self.target_deg, self.rate)

    @property
    def name(self) -> str:
        return f"paper_{self.rpm:g}_{self.rate:.2f}_{self.direction}"


def parse_scenario(text: str) -> PaperCase:
    """``paper:RPM:RATE:left|right`` -> :class:`PaperCase` (ConfigError on anything else)."""
    m = re.fullmatch(r"paper:([0-9.]+):([0-9.]+):(left|right)", text.strip())
    if not m:
        raise ConfigError(
            f"scenario {text!r}: expected paper:RPM:RATE:left|right, e.g. paper:1400:0.21:left"
        )
    rpm, rate, d = float(m.group(1)), float(m.group(2)), m.group(3)
    if not 500.0 <= rpm <= 2600.0:
        raise ConfigError(f"scenario {text!r}: engine speed {rpm:g} rpm: expected 500 to 2600")
    if round(rate, 2) not in TARGET_DEG:
        raise ConfigError(
            f"scenario {text!r}: rate {rate:g} rad/s: expected one of the paper's "
            f"{', '.join(f'{r:g}' for r in RATES)}"
        )
    return PaperCase(rpm, round(rate, 2), d)


def parse_effect(text: str) -> tuple[str, dict[str, float | str]]:
    """``NAME:param=value,...`` (catalogue units) -> (name, {param: value})."""
    from plant.effects import CATALOGUE

    name, _, rest = text.partition(":")
    name = name.strip()
    if name not in CATALOGUE:
        raise ConfigError(
            f"effect {text!r}: unknown effect {name!r}; expected one of {', '.join(CATALOGUE)}"
        )
    values: dict[str, float | str] = {}
    for item in filter(None, (s.strip() for s in rest.split(","))):
        k, eq, v = item.partition("=")
        if not eq:
            raise ConfigError(f"effect {text!r}: {item!r}: expected param=value")
        k = k.strip()
        if k in values:
            raise ConfigError(f"effect {text!r}: parameter {k!r} given twice; expected it once")
        if k == "channel":
            values[k] = v.strip()
            continue
        try:
            values[k] = float(v)
        except ValueError:
            raise ConfigError(f"effect {text!r}: {k} = {v!r}: expected a number") from None
    return name, values


def parse_effects(texts: Sequence[str]) -> dict[str, dict[str, float | str]]:
    """Several ``--effect`` texts -> the mapping :func:`plant.effects.apply_effects` takes; the
    same effect twice is refused, a channel effect on two channels acts on both."""
    out: dict[str, dict[str, float | str]] = {}
    seen: set[tuple[str, object]] = set()
    for text in texts:
        name, values = parse_effect(text)
        channel = values.get("channel")
        if (name, channel) in seen:
            where = f" on {channel!r}" if channel else ""
            raise ConfigError(f"effect {text!r}: {name!r}{where} given twice; expected it once")
        seen.add((name, channel))
        out[name if name not in out else f"{name}@{channel}"] = values
    return out


def paper_target(t: np.ndarray | float, case: PaperCase) -> np.ndarray:
    """Target front-axle angle [rad] at ``t``: 0 until the engagement, then the ramp, then the
    hold (:data:`plant.paper_matrix.FIELD_RECORD`)."""
    tt = np.asarray(t, dtype=float)
    s = np.clip((tt - FIELD_RECORD.engage_s) * case.rate, 0.0, abs(case.target))
    return np.sign(case.target) * s


# ----------------------------------------------------------------------------- plant access


def _integrate_chunk(st: dict, t: np.ndarray, U: np.ndarray, P: np.ndarray) -> np.ndarray:
    """Advance the batch loop over grid ``t`` from the integrator memory ``st`` (kept);
    ``out[sample, output]``."""
    from plant.solve.batch import integrate_chunk

    return integrate_chunk(st, t, U, P).T


def _inputs(params, t, cmd, n_eng, temp, phase: float, cutoff_open=None) -> np.ndarray:
    from plant.layout import INPUT
    from plant.solve.batch import input_grid

    U = input_grid(params, t, cmd, n_eng, temp, cutoff_open)
    U[:, INPUT.shaft_angle] += phase  # pump shaft angle at t[0]: the ripple phase
    return U


def _outputs(params, out: np.ndarray) -> dict[str, np.ndarray]:
    from plant.layout import OUTPUT_NAMES
    from plant.sensors import apply_calibration

    res = {name: out[:, k] for k, name in enumerate(OUTPUT_NAMES)}
    res.update(apply_calibration(params, res))
    return res


def _hold(x: np.ndarray, t: np.ndarray, rate: float) -> np.ndarray:
    """Sample-and-hold of ``x`` at ``rate`` [Hz] from t[0] (a sensor slower than the DAQ)."""
    if rate <= 0:
        return x
    k = np.floor((t - t[0]) * rate + 1e-9)
    idx = np.searchsorted(t, t[0] + k / rate - 1e-9)
    return x[np.clip(idx, 0, len(x) - 1)]


def replay_outputs(
    params,
    t: np.ndarray,
    cmd: np.ndarray,
    n_eng: np.ndarray,
    temp: np.ndarray,
    phase: float = 0.0,
    oscillation_phase: float = 0.0,
    cutoff_open: np.ndarray | None = None,
) -> dict[str, np.ndarray]:
    """One open-loop run of the plant on grid ``t`` as the DAQ sees it without noise (SI).

    ``phase``: pump shaft angle at t[0] [rad]; ``oscillation_phase``: phase of the
    priority-valve limit cycle at t[0] [rad] (both matter only with their effect on);
    ``cutoff_open``: the cut-off valve's command per sample (1 open), None for open throughout.
    The run starts settled at rest with the valve open.
    """
    from plant.solve.batch import settled_state
    from plant.solve.integrator import new_state

    U = _inputs(params, t, cmd, n_eng, temp, phase, cutoff_open)
    z0 = settled_state(params, float(n_eng[0]), float(temp[0]), oscillation_phase=oscillation_phase)
    st = new_state(z0)
    res = _outputs(params, _integrate_chunk(st, t, U, params.array()))
    rate = params["sensors.wheel_angle_rate"]
    for c in ("wheel_angle_left", "wheel_angle_right"):
        res[c] = _hold(res[c], t, rate)
    return res


# ----------------------------------------------------------------------------- field-like runs


class RateTracker:
    """Test-mode steering controller: u = x_ff(rate) + Kp e + Ki int e, clamped to the stroke.

    The front-axle angle is estimated from the measured wheel angles by inverting Ackermann
    (cot delta = (cot delta_l + cot delta_r) / 2). Feed-forward: overlap plus the target rate
    over the nominal valve gain (rad/s of front axle per m of spool travel).
    """

    def __init__(self, gain: float, overlap: float, stroke: float, kp: float, ki: float):
        self.gain, self.overlap, self.stroke = gain, overlap, stroke
        self.kp, self.ki = kp, ki
        self.integral = 0.0

    def command(self, target: float, rate: float, left: float, right: float, dt: float) -> float:
        est = _axle_from_wheels(left, right)
        e = target - est
        self.integral = float(np.clip(self.integral + e * dt, -0.05, 0.05))
        ff = 0.0 if rate == 0 else math.copysign(self.overlap + abs(rate) / self.gain, rate)
        u = ff + self.kp * e + self.ki * self.integral
        return float(np.clip(u, -self.stroke, self.stroke))


def _axle_from_wheels(left: float, right: float) -> float:
    if abs(left) < 1e-6 or abs(right) < 1e-6 or (left > 0) != (right > 0):
        return 0.5 * (left + right)
    c = 0.5 * (1.0 / math.tan(left) + 1.0 / math.tan(right))
    return math.atan(1.0 / c)


_GAIN_CACHE: dict[tuple[float, float], float] = {}


def valve_gain(params, rpm: float, temp_k: float) -> float:
    """Nominal front-axle rate per spool travel beyond the overlap [rad/s/m] (one calibration
    run of the nominal plant, cached)."""
    key = (round(rpm, 3), round(temp_k, 2))
    if key not in _GAIN_CACHE:
        t = np.arange(0.0, 1.5, 1e-3)
        ov = params["ehpv.overlap_pa"]
        x = ov + 0.6e-3
        res = replay_outputs(
            params, t, np.where(t > 0.2, x, 0.0), np.full(t.size, rpm * math.pi / 30),
            np.full(t.size, temp_k),
        )  # fmt: skip
        sel = t > 0.8
        w = np.polyfit(t[sel], res["front_axle_angle"][sel], 1)[0]
        _GAIN_CACHE[key] = max(abs(w) / 0.6e-3, 1.0)
    return _GAIN_CACHE[key]


def _daq_sensors(p, rng: np.random.Generator, noise: bool, record_length: float):
    """The run's random start (pump shaft angle, limit-cycle phase) and its DAQ sensor model,
    drawn in that order from ``rng`` (shaft, sensor seed, phase: runs without the limit cycle
    keep their noise); ``record_length`` [s] for the sensor drift effect."""
    from plant.sensors import Sensors

    phase = float(rng.uniform(0.0, 2.0 * math.pi))
    sensors = Sensors(p, seed=int(rng.integers(2**31)), record_length=record_length)
    osc_phase = float(rng.uniform(0.0, 2.0 * math.pi))
    if not noise:
        for c in [sensors.lvdt, sensors.wheel_left, sensors.wheel_right, *sensors.daq.values()]:
            c.noise = 0.0
            c.resolution = 0.0
    return phase, osc_phase, sensors


def _with_effects(effects, params=None):
    """(nominal parameters, the same with ``effects`` on); nominal = the plant file unless
    ``params`` is given."""
    from plant.effects import apply_effects
    from plant.params import load_params

    nominal = params if params is not None else load_params()
    return nominal, apply_effects(nominal, {k: dict(v) for k, v in (effects or {}).items()})


SENSED = ("spool_position", "wheel_angle_left", "wheel_angle_right", *DAQ)  # the DAQ's inputs


def _sense(
    sensors, true: Mapping[str, np.ndarray], t: np.ndarray, meas: dict, start: int, first: int = 0
) -> dict[str, float]:
    """DAQ readings of the true outputs ``true`` (sample k at t[start + k], from k = ``first``)
    into ``meas[c][start + k]``, one sample after the other; returns the last reading."""
    rd: dict[str, float] = {}
    for k in range(first, len(true[SENSED[0]])):
        rd = sensors.read({c: float(true[c][k]) for c in SENSED}, float(t[start + k]))
        for c in ch.OUTPUT_CHANNELS:
            meas[c][start + k] = rd[c]
    return rd


def _record(case: PaperCase, t: np.ndarray, n_eng, temp, cmd, meas, cutoff=None) -> Run:
    """The DAQ record: engine speed at EEC1 and oil temperature at DAQ_Status resolution; the
    cut-off valve's command when the controller switched it during the record."""
    data = {
        "engine_speed": ch.to_si("engine_speed", _q(ch.from_si("engine_speed", n_eng), RPM_RES)),
        "oil_temp": ch.to_si("oil_temp", _q(ch.from_si("oil_temp", temp), TEMP_RES)),
        "spool_command": cmd,
        **({} if cutoff is None else {"cutoff_open": cutoff}),
        **meas,
    }
    return Run(case.name, t, data)


def field_run(
    case: PaperCase,
    effects: Mapping[str, Mapping[str, float | str]] | None = None,
    *,
    noise: bool = True,
    seed: int = 0,
    duration: float | None = None,
    oil_temp_c: float = 50.0,
    params=None,
) -> Run:
    """A run of ``case`` as the paper's DAQ would record it (see the module docstring)."""
    from plant.solve.batch import settled_state
    from plant.solve.integrator import new_state

    nominal, p = _with_effects(effects, params)
    rng = np.random.default_rng(seed)
    dur = case.duration if duration is None else float(duration)
    dt = 1e-3
    n = round(dur / dt) + 1
    t = np.arange(n) * dt
    temp_k = oil_temp_c + 273.15
    omega = case.rpm * math.pi / 30.0
    n_eng = np.full(n, omega)
    temp = np.full(n, temp_k)
    phase, osc_phase, sensors = _daq_sensors(p, rng, noise, (n - 1) * dt)
    gain = valve_gain(nominal, case.rpm, temp_k)
    ctrl = RateTracker(
        gain, nominal["ehpv.overlap_pa"], 0.5 * nominal["ehpv.stroke"], kp=12.0 / gain * 1.0,
        ki=20.0 / gain,
    )  # fmt: skip
    P = p.array()
    st = new_state(settled_state(p, omega, temp_k, oscillation_phase=osc_phase))
    k_ctrl = round(CONTROL_PERIOD / dt)
    cmd = np.zeros(n)
    meas: dict[str, np.ndarray] = {c: np.zeros(n) for c in ch.OUTPUT_CHANNELS}
    engage = FIELD_RECORD.engage_s
    ramp_end = engage + abs(case.target) / case.rate
    rate_sign = case.rate * float(np.sign(case.target))
    u_now = 0.0
    rd: dict[str, float] = {}
    i = 0
    while i < n - 1:
        j = min(i + k_ctrl, n - 1)
        if i > 0 and t[i] >= engage - 1e-9:  # decided at t[i] from the reading at t[i]
            tgt = float(paper_target(t[i], case))
            r = rate_sign if t[i] < ramp_end else 0.0
            u_now = ctrl.command(
                tgt, r, rd["wheel_angle_left"], rd["wheel_angle_right"], CONTROL_PERIOD
            )
        cmd[i + 1 : j + 1] = u_now  # applied from the next sample on
        U = _inputs(p, t[: j + 1], cmd[: j + 1], n_eng[: j + 1], temp[: j + 1], phase)
        res = _outputs(p, _integrate_chunk(st, t[i : j + 1], U[i : j + 1], P))
        rd = _sense(sensors, res, t, meas, i, first=0 if i == 0 else 1)
        i = j
    return _record(case, t, n_eng, temp, cmd, meas)


def firmware_field_run(
    case: PaperCase,
    effects: Mapping[str, Mapping[str, float | str]] | None = None,
    *,
    noise: bool = True,
    seed: int = 0,
    duration: float | None = None,
    oil_temp_c: float = 50.0,
) -> Run:
    """A run of ``case`` through the firmware closed loop, as the paper's DAQ would record it.

    The steering controller is the firmware model (``firmware_sim``: SASA fusion, angle loop,
    LVDT spool loop, cut-off logic) in its test mode, coupled to the stepwise plant over the
    two virtual CAN buses in virtual time (:func:`tools.cosim.build`), with ``effects`` on in
    the plant. It engages at t = 0 and ramps at once: the firmware commands the cut-off valve
    open within its first 25 ms and drives the spool in the same cycle, while the valve (50 ms
    switching time) is still opening. The DAQ channels are the plant's true outputs through the
    same sensor model as :func:`field_run`; the spool command is the solenoid drive the plant
    received, times the stroke, and ``cutoff_open`` the valve's command (a replay that took
    the valve as open throughout would let oil through it during its first 25 ms and leave the
    hold's pressures up to 3 x the sensor noise off). The pump's shaft angle and the limit
    cycle's phase start at random values.
    """
    from plant.params import SCHEMA
    from tools.cosim import build
    from tools.scenario import scenario_from_dict

    nominal, p = _with_effects(effects)
    overrides = {
        e.key: p.values[e.key] / e.si for e in SCHEMA if p.values[e.key] != nominal.values[e.key]
    }
    rng = np.random.default_rng(seed)
    # engaged at once (FIRMWARE_RECORD), so the cut-off valve is open from about 20 ms
    timing = FIRMWARE_RECORD
    deg = math.degrees(abs(case.target))
    dur = timing.duration(case.target_deg, case.rate) if duration is None else float(duration)
    phase, osc_phase, sensors = _daq_sensors(p, rng, noise, dur)
    sc = scenario_from_dict(
        {
            "scenario": {"name": case.name, "duration_s": dur, "seed": int(rng.integers(2**31))},
            "tractor": {"engine_rpm": case.rpm, "oil_temp_c": oil_temp_c, "speed_m_s": 0.0},
            "steering": {
                "mode": "ramp",
                "engage_s": timing.engage_s,
                "target_deg": deg,
                "rate_rad_s": case.rate,
                "direction": case.direction,
            },
            "plant": {"overrides": overrides},
        },
        source=f"simulate --controller firmware {case.name}",
    )
    parts = build(sc, plant_phases=(phase, osc_phase))
    parts["executor"].run(dur)
    tr = parts["plant_node"].trace()
    t = tr["t"] - tr["t"][0]
    _check_engaged(case, t, tr, parts["firmware_node"])
    n = len(t)
    meas: dict[str, np.ndarray] = {c: np.zeros(n) for c in ch.OUTPUT_CHANNELS}
    _sense(sensors, tr, t, meas, 0)
    omega = np.full(n, case.rpm * math.pi / 30.0)
    temp = np.full(n, oil_temp_c + 273.15)
    # the valve opens when the firmware engages (about 20 ms in) and the spool moves at once:
    # the record carries the command, or its replay would let oil through a closed valve
    cutoff = ((tr["cutoff_cmd"] > 0.5) & (tr["onoff_cmd"] > 0.5)).astype(float)
    cmd = tr["solenoid_drive"] * p["ehpv.stroke"]
    return _record(case, t, omega, temp, cmd, meas, cutoff)


OPEN_WITHIN = 0.1  # s: the cut-off valve must be open by then in a firmware record


def _check_engaged(case: PaperCase, t: np.ndarray, tr: dict, firmware) -> None:
    """ConfigError unless the cut-off valve opened at once and stayed open: a record in which
    the firmware left ENGAGED stopped steering before the test's ramp and hold were done."""
    is_open = (tr["cutoff_cmd"] > 0.5) & (tr["onoff_cmd"] > 0.5)
    report = firmware.report() if hasattr(firmware, "report") else {}
    why = f"firmware state {report.get('state', '?')}, exit reason {report.get('exit_reason', '?')}"
    first = int(np.argmax(is_open)) if is_open.any() else -1
    if first < 0 or t[first] > OPEN_WITHIN:
        raise ConfigError(
            f"simulate --controller firmware {case.name}: the cut-off valve did not open within "
            f"{OPEN_WITHIN:g} s ({why}); expected the firmware to engage at once"
        )
    closed = np.nonzero(~is_open[first:])[0]
    if closed.size:
        raise ConfigError(
            f"simulate --controller firmware {case.name}: the firmware closed the cut-off valve "
            f"at t = {t[first + closed[0]]:.3f} s ({why}); the record would not be one of the "
            "test (the steering stopped before its ramp and hold); expected effects the "
            "firmware loop tolerates, or --controller tracker"
        )


# ----------------------------------------------------------------------------- replay


def _q(x: np.ndarray, res: float) -> np.ndarray:
    return np.round(x / res) * res


def catalogue_candidates() -> list[Candidate]:
    """Every catalogue effect as a diagnosis candidate (sensor effects once per channel)."""
    from plant.effects import CATALOGUE

    out = []
    for name, eff in CATALOGUE.items():
        params = tuple(Param(p.name, p.unit, p.min, p.max, p.default) for p in eff.params)
        if name == "pump_ripple":  # the tooth count comes from the spectral peak, not a fit
            params = tuple(p for p in params if p.name != "teeth")
        if name in ("priority_instability", "sensor_hum"):  # so do fixed frequencies
            params = tuple(p for p in params if p.name != "frequency")
        if eff.channels:
            for c in eff.channels:
                unit = "bar" if c.startswith("pressure") else "L/min"
                ps = tuple(
                    Param(p.name, p.unit.replace("bar|L/min", unit), p.lo, p.hi, p.neutral)
                    for p in params
                )
                out.append(Candidate(name, ps, eff.signature, (("channel", c),)))
        else:
            out.append(Candidate(name, params, eff.signature))
    return out


OSCILLATING = ("pump_ripple", "priority_instability")  # effects with a phase unknown per record
HUM_MIN = 5.0  # Hz: lowest interference frequency looked for (slower is a drift's business)


class PlantReplay:
    """The plant as the diagnosis sees it (:class:`tools.diagnosis.Replay`).

    The base model is the nominal parameter file unless ``params`` (e.g. an extended model
    written by ``ehpv diagnose --out-model``) is given; the diagnosis then looks for what that
    model still misses. Sensor-effect candidates act on the DAQ channels only, so they reuse the
    cached base replay of each run. The pump-ripple candidate takes its tooth count from the
    residual spectrum (:meth:`prepare`) and a ripple phase per run (the pump's shaft angle at
    the start of a record is unknown): a nuisance parameter found by least squares of the
    residual on the responses to a sine and a cosine ripple. The priority-valve limit cycle is
    treated the same way: its frequency from the summed fine periodograms of the training
    residuals (one frequency for every engine speed), its phase per run from two replays.

    An oscillating effect that the base model already has keeps its tooth count (a whole
    number); its phase in each record is fitted the same way (:meth:`base_phases`). Any effect
    of the base model is a candidate that starts, and is "off", at the base model's value; the
    candidate that refits a limit cycle or an interference already in the model (alone, or in
    the joint refit) also refits its frequency to the data (:meth:`prepare`,
    :func:`tools.signatures.matched_frequency`), with the phases at that frequency.
    """

    def __init__(self, params=None):
        from plant.params import load_params

        self.params = params if params is not None else load_params()
        self.teeth = round(self.params["pump.teeth"])
        self.ripple_teeth = self.teeth
        self.ripple_phase: dict[str, float] = {}
        self.oscillation_frequency = self.params["effects.priority_instability_frequency"]
        self.oscillation_phase: dict[str, float] = {}
        self.hum_frequency: dict[str, float] = {c: 50.0 for c in DAQ}
        self.base_oscillating = tuple(e for e in OSCILLATING if self.params[f"effects.{e}"] > 0)
        self._base_phase: dict = {}
        # frequencies [Hz] of the base model's limit cycle ("priority_instability") and
        # interferences ("sensor_hum[channel]") refitted by prepare(), and the limit cycle's
        # phase in each record at its refitted frequency
        self.refit: dict[str, float] = {}
        self._refit_phase: dict = {}
        self._cache: dict = {}
        self._map: Callable | None = None  # an executor's map for the replays of prepare()

    def __getstate__(self):
        d = dict(self.__dict__)
        d["_cache"] = {}
        d["_map"] = None  # an executor stays in the process that made it
        return d

    def candidates(self) -> list[Candidate]:
        """Every catalogue candidate; an effect the base model already has is a refit of its
        level, so its "off" point (``Param.neutral``) is the base model's value. With two or
        more plant effects in the base model, the joint refit of all their levels is one more
        candidate (its parameters named ``effect.parameter``)."""
        from dataclasses import replace

        from plant.effects import CATALOGUE
        from plant.params import BY_KEY

        out = []
        joint: list[Param] = []
        for c in catalogue_candidates():
            channel = dict(c.fixed).get("channel")
            ps = []
            in_base = False
            for q in c.params:
                key = CATALOGUE[c.effect].param(q.name).key.format(channel=channel)
                v = self.params[key] / BY_KEY[key].si
                if not math.isclose(v, q.neutral, rel_tol=1e-12, abs_tol=1e-12):
                    q = replace(q, neutral=min(max(v, q.lo), q.hi))
                    in_base = True
                ps.append(q)
            out.append(replace(c, params=tuple(ps)))
            if in_base and channel is None:  # sensor effects act after the replay: left out
                joint += [replace(q, name=f"{c.effect}.{q.name}") for q in ps]
        if len({q.name.split(".", 1)[0] for q in joint}) >= 2:
            sig = "the residuals of every effect already in the model, refitted together"
            out.append(Candidate(JOINT, tuple(joint), sig))
        return out

    def extra_dof(self, cand: Candidate, n_runs: int) -> int:
        """Parameters a candidate takes from the data besides its fitted ones (BIC's k)."""
        if cand.effect == JOINT:  # a refit: tooth count and the ripple's phases the base's
            return int("priority_instability" in self.refit)  # a refitted frequency
        if cand.effect in self.base_oscillating or self._hum_in_base(cand):
            return int(cand.key in self.refit)
        if cand.effect in OSCILLATING:
            return 1 + n_runs  # tooth count or frequency, and a phase per run
        if cand.effect == "sensor_hum":
            return 1 + n_runs  # its frequency, and a phase per run
        return 0

    def _hum_in_base(self, cand: Candidate) -> bool:
        ch = dict(cand.fixed).get("channel")
        return bool(self.params[f"effects.sensor_hum_{ch}"] > 0) if ch else False

    def reported(self, cand: Candidate, values: Mapping[str, float]) -> dict[str, float | int]:
        """The parameters as the catalogue names them (ripple: with its tooth count; a joint
        refit: ``effect.parameter`` for each member)."""
        if cand.effect == JOINT:
            return {
                f"{e}.{k}": v
                for e, vals in self._members(values).items()
                for k, v in self.reported(Candidate(e, ()), vals).items()
            }
        out = {k: float(v) for k, v in values.items() if not k.startswith("_")}
        base = cand.effect in self.base_oscillating
        if cand.effect == "pump_ripple":
            z = self.params["effects.pump_ripple_teeth"] if base else self.ripple_teeth
            out["teeth"] = round(z)  # a count (round of a float is an int)
        if cand.effect == "priority_instability":
            f = self.refit.get(cand.key, self.params["effects.priority_instability_frequency"])
            out["frequency"] = float(f if base else self.oscillation_frequency)
        if cand.effect == "sensor_hum":
            ch = dict(cand.fixed)["channel"]
            f = self.refit.get(cand.key, self.params[f"effects.sensor_hum_frequency_{ch}"])
            out["frequency"] = float(f if self._hum_in_base(cand) else self.hum_frequency[ch])
        return out

    @staticmethod
    def _members(values: Mapping[str, float]) -> dict[str, dict[str, float]]:
        """A joint refit's values ``{"effect.parameter": v}`` grouped by effect."""
        out: dict[str, dict[str, float]] = {}
        for k, v in values.items():
            e, name = k.split(".", 1)
            out.setdefault(e, {})[name] = float(v)
        return out

    def effect_params(self, cand: Candidate, values: Mapping[str, float]):
        from plant.effects import apply_effects

        if cand is NONE or cand.effect == "none":
            return self.params
        if cand.effect == JOINT:
            reported = self._members(self.reported(cand, values))
            return apply_effects(self.params, reported)
        v: dict[str, float | str] = dict(cand.fixed)
        v.update(self.reported(cand, values))
        return apply_effects(self.params, {cand.effect: v})

    def sensor_lags(self, cand: Candidate, values: Mapping[str, float]) -> dict[str, float]:
        """Time constants [s] of the sensor lags the model with ``cand`` declares, by channel."""
        p = self.effect_params(cand, values)
        return {c: p[f"effects.sensor_lag_{c}"] for c in DAQ if p[f"effects.sensor_lag_{c}"] > 0}

    @staticmethod
    def _key(run: Run) -> tuple:
        return (run.name, len(run.t), float(run.t[0]))

    def _nominal(self, run: Run) -> dict[str, np.ndarray]:
        key = self._key(run)
        if key not in self._cache:
            self._cache[key] = self._replay(self.params, run, memo=True)
        return self._cache[key]

    def _replay(
        self,
        p,
        run: Run,
        shaft: float | None = None,
        osc: float | None = None,
        memo: bool = False,
    ) -> dict[str, np.ndarray]:
        """Replay ``run`` with parameters ``p``; the pump's shaft angle and the limit cycle's
        phase at t[0] default to those fitted for the base model's oscillating effects.
        ``memo``: a replay that recurs (a base model, an oscillation's reference responses)
        is kept in the process's :data:`tools.replay_cache.REPLAYS`; a fit's trial values are
        not."""
        if shaft is None or osc is None:
            b_shaft, b_osc = self.base_phases(run)
            shaft = b_shaft if shaft is None else shaft
            osc = b_osc if osc is None else osc
        dynamics = self._sensor_dynamics(p)

        def run_it() -> dict[str, np.ndarray]:
            res = replay_outputs(
                p, run.t, run["spool_command"], run["engine_speed"], run["oil_temp"], shaft,
                osc, run.data.get("cutoff_open"),
            )  # fmt: skip
            return self._daq_view(p, run, res) if dynamics else res

        if not memo:
            return run_it()
        from tools.replay_cache import REPLAYS

        return REPLAYS.get(self._memo_key(p, run, shaft, osc), run_it)

    def _memo_key(self, p, run: Run, shaft: float, osc: float) -> tuple:
        """What a replay depends on (:mod:`tools.replay_cache`): parameters, inputs, phases,
        and the measured channels when a sensor effect's interference is fitted to them."""
        from tools.replay_cache import digest

        names = tuple(c for c in ch.INPUT_CHANNELS if c in run.data)
        inputs = [run.t, *(run.data[c] for c in names)]
        dynamics = self._sensor_dynamics(p)
        if dynamics:
            inputs += [run.data[c] for c in DAQ]
        return (digest([p.array()]), digest(inputs), names, dynamics, float(shaft), float(osc))

    @staticmethod
    def _sensor_dynamics(p) -> bool:
        from plant import sensor_effects as se

        return any(se.is_on(p, c) for c in DAQ)

    def _daq_view(self, p, run: Run, res: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
        """The DAQ channels of a plant replay ``res`` as parameters ``p`` sense them: static
        calibration, then lag, drift and interference (:mod:`plant.sensor_effects`), hydraulic
        power from the sensed channels. An interference's phase in the record is the least
        squares phase of the residual at its frequency (a nuisance parameter per run)."""
        from plant import sensor_effects as se
        from plant.sensors import apply_calibration, hydraulic_power

        out = dict(res)
        true = {c: res[f"{c}_true"] for c in DAQ}
        true["hydraulic_power"] = res["hydraulic_power_true"]
        out.update(apply_calibration(p, true))
        if not self._sensor_dynamics(p):
            return out
        for c in DAQ:
            if not se.is_on(p, c):
                continue
            y = se.apply_channel(p, c, out[c], run.t, hum_phase=None)
            st = se.channel_settings(p, c)
            if st["hum"] > 0.0:
                w = 2.0 * math.pi * st["frequency"] * (run.t - run.t[0])
                A = np.column_stack([np.sin(w), np.cos(w)])
                coef, *_ = np.linalg.lstsq(A, run[c] - y, rcond=None)
                y = se.apply_channel(p, c, out[c], run.t, math.atan2(coef[1], coef[0]))
            out[c] = y
        out["hydraulic_power"] = hydraulic_power(
            out["pressure_a"], out["flow_a"], out["pressure_b"], out["flow_b"],
            p["power.efficiency"],
        )  # fmt: skip
        return out

    def warm(self, runs: Sequence[Run], run_map: Callable = map) -> None:
        """The base model's phases (:meth:`base_phases`) and replay of each of ``runs``, one
        run per call of ``run_map`` (an executor's ``map`` spreads them over its workers; the
        results are the same as made here), into this object's caches; what the diagnosis
        replays from the base model is then taken from them."""
        from tools.replay_cache import REPLAYS

        self._map = run_map if run_map is not map else None  # prepare()'s replays too
        todo = [r for r in runs if self._key(r) not in self._cache]
        for run, (phases, sim) in zip(todo, run_map(self._warmed, todo), strict=True):
            self._base_phase[self._key(run)] = phases
            key = self._memo_key(self.params, run, *phases)
            self._cache[self._key(run)] = REPLAYS.get(key, lambda sim=sim: sim)

    def _warmed(self, run: Run) -> tuple[tuple[float, float], dict[str, np.ndarray]]:
        return self.base_phases(run), self._nominal(run)

    def base_phases(self, run: Run) -> tuple[float, float]:
        """Pump shaft angle and limit-cycle phase at t[0] [rad] for the base model's own
        oscillating effects in ``run`` (0 for an effect the base model does not have).

        Each is the least-squares phase of the record's residual against the base model with
        both oscillations off, on the responses to a sine and a cosine oscillation of the base
        model's level (:func:`_phase_fit`).
        """
        key = self._key(run)
        if key in self._base_phase:
            return self._base_phase[key]
        shaft = osc = 0.0
        if self.base_oscillating:
            p = self.params
            off = p.replace({"effects.pump_ripple": 0.0, "effects.priority_instability": 0.0})
            sim = self._replay(off, run, 0.0, 0.0, memo=True)
            if "pump_ripple" in self.base_oscillating:
                pr = p.replace({"effects.priority_instability": 0.0})
                z = p["effects.pump_ripple_teeth"]
                shaft = self._fitted_phase(run, sim, pr, "pump_ripple", osc=0.0) / z
            if "priority_instability" in self.base_oscillating:
                po = p.replace({"effects.pump_ripple": 0.0})
                osc = self._fitted_phase(run, sim, po, "priority_instability", shaft=0.0)
        self._base_phase[key] = (shaft, osc)
        return shaft, osc

    def simulate(
        self, run: Run, cand: Candidate, values: Mapping[str, float]
    ) -> dict[str, np.ndarray]:
        if cand is NONE or cand.effect == "none":
            return self._nominal(run)
        p = self.effect_params(cand, values)
        if cand.fixed:  # a sensor effect: the DAQ's view of the cached plant replay
            return self._daq_view(p, run, self._nominal(run))
        if cand.effect in self.base_oscillating or cand.effect == JOINT:  # the base's phases
            if "priority_instability" in self.refit and "priority_instability" in cand.effects:
                return self._replay(p, run, osc=self._refit_phase[self._key(run)])
            return self._replay(p, run)
        if cand.effect == "priority_instability":
            return self._replay(p, run, osc=self._oscillation_phase(run))
        if cand.effect == "pump_ripple":  # shaft angle offset: the ripple is sin(z * angle)
            return self._replay(p, run, shaft=self._phase(run) / self.ripple_teeth)
        return self._replay(p, run)

    def prepare(self, train: list[Run], held: list[Run], sims: list[dict]) -> None:
        """Tooth count of the ripple candidate from the training residual spectra."""
        from scipy import signal as sps

        from plant.effects import CATALOGUE
        from plant.sensors import apparent_frequency

        tp = CATALOGUE["pump_ripple"].param("teeth")
        score = np.zeros(int(tp.max) + 1)  # summed over runs and channels: one tooth count
        for run, sim in zip(train, sims[: len(train)], strict=True):
            f0 = float(np.mean(run["engine_speed"])) / (2 * math.pi)
            fs = 1.0 / run.dt
            for c in ("flow_a", "flow_b", "pressure_a", "pressure_b"):
                r = run[c] - sim[c]
                f, pxx = sps.welch(r - r.mean(), fs=fs, nperseg=min(2048, len(r)))
                med = np.median(pxx[1:])
                for z in range(int(tp.min), int(tp.max) + 1):
                    # where the DAQ shows the tooth frequency (folded above Nyquist); at the
                    # spectrum's ends a peak cannot be told from the slow error or the edge
                    fa = apparent_frequency(z * f0, fs)
                    if 0.02 * fs < fa < 0.49 * fs:
                        k = int(np.argmin(np.abs(f - fa)))
                        score[z] += float(np.max(pxx[max(k - 1, 0) : k + 2]) / med)
        self.ripple_teeth = int(np.argmax(score)) if np.any(score > 0) else self.teeth
        self.ripple_phase = {}
        self.oscillation_frequency = self._oscillation_frequency(train, sims[: len(train)])
        self.oscillation_phase = {}
        self.hum_frequency = {
            c: fixed_frequency(train, sims[: len(train)], (c,), HUM_MIN, None) for c in DAQ
        }
        self._refit_frequencies(train, held, sims[: len(train)])

    def _refit_frequencies(self, train: list[Run], held: list[Run], sims: list[dict]) -> None:
        """Frequencies of the base model's limit cycle and interferences refitted to the
        training runs (:func:`tools.signatures.matched_frequency` on the residual of the base
        model without that oscillation and the response it adds), and the limit cycle's phase
        in every run at its refitted frequency (:meth:`_fitted_phase`, from the base model
        without it, the ripple at the base model's phase). A frequency estimated in an earlier
        pass carried the errors the model did not have yet; this is its refit."""
        from plant import sensor_effects as se
        from plant.effects import CATALOGUE

        self.refit, self._refit_phase = {}, {}
        if "priority_instability" in self.base_oscillating:
            fp = CATALOGUE["priority_instability"].param("frequency")
            f0 = self.params["effects.priority_instability_frequency"]
            off_p = self.params.replace({"effects.priority_instability": 0.0})
            runs = [*train, *held]
            mapper = self._map if self._map is not None else map
            off = {
                self._key(run): sim
                for run, sim in zip(runs, mapper(partial(self._off, off_p), runs), strict=True)
            }
            recs = []
            for run, base in zip(train, sims, strict=True):
                o = off[self._key(run)]
                recs.append((run.t, _oscillation_rows(run, base, o, DAQ_PHYSICAL)))
            f = sg.matched_frequency(recs, f0, fp.min, fp.max)
            self.refit["priority_instability"] = f
            p = self.params.replace({"effects.priority_instability_frequency": f})
            sims = [off[self._key(run)] for run in runs]
            for run, ph in zip(runs, mapper(partial(self._refit_one, p), runs, sims), strict=True):
                self._refit_phase[self._key(run)] = ph
        for c in DAQ:
            if se.channel_settings(self.params, c)["hum"] <= 0.0:
                continue
            f0 = se.channel_settings(self.params, c)["frequency"]
            off_p = self.params.replace({f"effects.sensor_hum_{c}": 0.0})
            recs = []
            for run, base in zip(train, sims, strict=True):
                o = self._daq_view(off_p, run, self._nominal(run))
                recs.append((run.t, _oscillation_rows(run, base, o, (c,))))
            # refitted where the DAQ shows it, then unfolded the way f0 folds
            fs = 1.0 / train[0].dt
            k = round(f0 / fs)
            side = 1.0 if f0 >= k * fs else -1.0
            shown = sg.matched_frequency(recs, abs(f0 - k * fs), HUM_MIN, 0.49 * fs)
            self.refit[f"sensor_hum[{c}]"] = k * fs + side * shown

    def _off(self, p, run: Run) -> dict[str, np.ndarray]:
        """The replay of ``run`` with ``p`` (the base without its limit cycle), the ripple at
        the base model's phase."""
        return self._replay(p, run, self.base_phases(run)[0], 0.0, memo=True)

    def _refit_one(self, p, run: Run, off: Mapping[str, np.ndarray]) -> float:
        """The limit cycle's phase in ``run`` at the refitted frequency of ``p``."""
        shaft = self.base_phases(run)[0]
        return self._fitted_phase(run, off, p, "priority_instability", shaft=shaft)

    def _oscillation_frequency(self, train: list[Run], sims: list[dict]) -> float:
        """Frequency of the limit cycle in the training residuals [Hz]: :func:`fixed_frequency`
        over the flows and pressures together, inside the catalogue's range. One frequency for
        all runs: a limit cycle of the valve does not follow the engine speed."""
        from plant.effects import CATALOGUE

        fp = CATALOGUE["priority_instability"].param("frequency")
        return fixed_frequency(train, sims, DAQ_PHYSICAL, fp.min, fp.max, fp.default)

    def _fitted_phase(self, run: Run, sim, p, effect: str, **other: float) -> float:
        """Phase [rad] at t[0] of ``effect`` in ``run`` (the ripple's as z times the shaft
        angle): least squares of the residual against ``sim`` on the responses of parameters
        ``p`` to a sine and a cosine oscillation (two replays, :func:`_phase_fit`); ``other``
        holds the other oscillation's phase (default: the base model's)."""
        if effect == "pump_ripple":
            z = p["effects.pump_ripple_teeth"]
            d0 = self._replay(p, run, shaft=0.0, memo=True, **other)
            d90 = self._replay(p, run, shaft=0.5 * math.pi / z, memo=True, **other)  # cosine
            fr = z * float(np.mean(run["engine_speed"])) / (2 * math.pi)
        else:
            d0 = self._replay(p, run, osc=0.0, memo=True, **other)
            d90 = self._replay(p, run, osc=0.5 * math.pi, memo=True, **other)
            fr = p["effects.priority_instability_frequency"]
        return _phase_fit(run, sim, d0, d90, fr)

    def _oscillation_phase(self, run: Run) -> float:
        """Phase of the limit-cycle candidate at the start of a run, at the frequency found
        in the training residuals (:meth:`_fitted_phase`)."""
        if run.name not in self.oscillation_phase:
            from plant.effects import apply_effects

            eff = {"amplitude": 0.1, "frequency": self.oscillation_frequency}
            p_ref = apply_effects(self.params, {"priority_instability": eff})
            self.oscillation_phase[run.name] = self._fitted_phase(
                run, self._nominal(run), p_ref, "priority_instability"
            )
        return self.oscillation_phase[run.name]

    def _phase(self, run: Run) -> float:
        """Ripple phase of the ripple candidate in a run, with the tooth count found in the
        training residual spectra (:meth:`_fitted_phase`; the ripple also shifts pressure
        levels slowly, a part the band-pass leaves out)."""
        if run.name not in self.ripple_phase:
            from plant.effects import apply_effects

            eff = {"amplitude": 0.1, "teeth": float(self.ripple_teeth)}
            p_ref = apply_effects(self.params, {"pump_ripple": eff})
            self.ripple_phase[run.name] = self._fitted_phase(
                run, self._nominal(run), p_ref, "pump_ripple"
            )
        return self.ripple_phase[run.name]


DAQ_PHYSICAL = ("flow_a", "flow_b", "pressure_a", "pressure_b")  # summing order of the spectra


def _oscillation_rows(run: Run, base, off, channels) -> list[tuple]:
    """(residual without the oscillation, the oscillation's response, 1 / noise variance) of
    each channel: the rows of :func:`tools.signatures.matched_frequency`."""
    rows = []
    for c in channels:
        r = run[c] - off[c]
        sigma = sg.noise_floor(run[c] - base[c], run.dt)
        rows.append((r, np.asarray(base[c]) - off[c], 1.0 / max(sigma, 1e-30) ** 2))
    return rows


def fixed_frequency(
    train: list[Run],
    sims: list[dict],
    channels: tuple[str, ...],
    fmin: float,
    fmax: float | None,
    default: float = 50.0,
) -> float:
    """Frequency [Hz] of a fixed-frequency oscillation in the training residuals of
    ``channels``, as the DAQ shows it (at most its Nyquist frequency).

    The residuals, high-passed at ``fmin`` / 2 above the slow model error and scaled by their
    sensor noise, are Fourier-transformed with a Hann window and zero padding to 1 mHz bins; the
    periodograms add up over runs and channels (each run has its own phase) and the peak inside
    [``fmin``, ``fmax``] (default: up to just below Nyquist), refined by a parabola through three
    bins, is the frequency.
    """
    from scipy import signal as sps

    from tools.signatures import noise_floor

    total = None
    freqs = None
    hi = fmax
    for run, sim in zip(train, sims, strict=True):
        fs = 1.0 / run.dt
        hi = 0.49 * fs if fmax is None else fmax
        nfft = 1 << math.ceil(math.log2(fs / 1e-3))
        sos = sps.butter(2, 0.5 * fmin / (0.5 * fs), btype="highpass", output="sos")
        win = np.hanning(len(run.t))
        f = np.fft.rfftfreq(nfft, run.dt)
        sel = (f >= fmin) & (f <= hi)
        for c in channels:
            r = run[c] - sim[c]
            x = sps.sosfiltfilt(sos, r - r.mean()) / max(noise_floor(r, run.dt), 1e-30)
            pw = np.abs(np.fft.rfft(x * win, nfft)[sel]) ** 2
            if total is None or freqs is None or len(pw) != len(total):
                total, freqs = pw, f[sel]
            else:
                total = total + pw
    if total is None or freqs is None or hi is None or not np.any(total > 0):
        return float(default)
    i = int(np.argmax(total))
    fr = float(freqs[i])
    if 0 < i < len(total) - 1:
        a, b, d = np.log(total[i - 1 : i + 2] + 1e-300)
        den = a - 2 * b + d
        if den != 0:
            fr += 0.5 * (a - d) / den * float(freqs[1] - freqs[0])
    return float(min(max(fr, fmin), hi))


def _phase_fit(run: Run, sim, d0, d90, fr: float) -> float:
    """Phase [rad] of an oscillation at ``fr`` Hz in ``run`` from the responses ``d0`` (sine)
    and ``d90`` (cosine) against the nominal ``sim``: least squares over the flows and pressures,
    band-passed to +-15 % around the frequency at which the DAQ shows ``fr`` (its alias above
    the Nyquist frequency) and weighted by each channel's sensor noise."""
    from scipy import signal as sps

    from plant.sensors import apparent_frequency
    from tools.signatures import noise_floor

    nyq = 0.5 / run.dt
    fr = apparent_frequency(fr, 2.0 * nyq)  # where the DAQ shows it (folded above Nyquist)
    band = [0.85 * fr / nyq, min(1.15 * fr / nyq, 0.98)]
    if band[0] >= band[1]:
        return 0.0
    sos = sps.butter(2, band, btype="bandpass", output="sos")
    rows_a, rows_b, rhs = [], [], []
    for c in ("flow_a", "flow_b", "pressure_a", "pressure_b"):
        w = 1.0 / max(noise_floor(run[c] - sim[c], run.dt), 1e-30)
        rows_a.append(sps.sosfiltfilt(sos, d0[c] - sim[c]) * w)
        rows_b.append(sps.sosfiltfilt(sos, d90[c] - sim[c]) * w)
        rhs.append(sps.sosfiltfilt(sos, run[c] - sim[c]) * w)
    A = np.column_stack([np.concatenate(rows_a), np.concatenate(rows_b)])
    coef, *_ = np.linalg.lstsq(A, np.concatenate(rhs), rcond=None)
    return float(math.atan2(coef[1], coef[0]))


# ----------------------------------------------------------------------------- CLI


@click.command("simulate")
@click.option(
    "--scenario", required=True, help="paper:RPM:RATE:left|right, e.g. paper:1400:0.21:left"
)
@click.option("--effect", "effects", multiple=True, help="NAME:param=value,... (catalogue units)")
@click.option(
    "--noise", type=click.Choice(["default", "none"]), default="default", show_default=True
)
@click.option("--seed", type=int, default=0, show_default=True)
@click.option(
    "--duration", type=float, default=None, help="Record length [s] (default: ramp + 1 s)."
)
@click.option("--oil-temp", "oil_temp", type=float, default=50.0, show_default=True, help="[degC]")
@click.option(
    "--controller",
    type=click.Choice(["tracker", "firmware"]),
    default="tracker",
    show_default=True,
    help="tracker: 100 Hz rate tracker over the batch plant; firmware: the firmware model "
    "over the virtual CAN buses.",
)
@click.option("--out", "out", required=True, type=click.Path(dir_okay=False))
@click.option("--force", is_flag=True, help="Overwrite an existing output file.")
def simulate_cmd(
    scenario, effects, noise, seed, duration, oil_temp, controller, out, force
) -> None:
    """Write a field-like run of the paper's test (1 kHz DAQ record with sensor noise)."""
    from plant.effects import apply_effects
    from plant.params import load_params
    from tools.outputs import check_file

    case = parse_scenario(scenario)
    eff = parse_effects(effects)
    if duration is not None and not 1.0 <= duration <= 600.0:
        raise ConfigError(f"--duration {duration:g}: expected 1 to 600 s")
    if seed < 0:
        raise ConfigError(f"--seed {seed}: expected a whole number >= 0")
    if Path(out).suffix.lower() not in (".csv", ".mf4", ".mdf", ".asc", ".blf", ".log", ".trc"):
        raise ConfigError(
            f"--out {out}: unknown suffix {Path(out).suffix!r}; expected .csv, .mf4, .asc, "
            ".blf, .log or .trc"
        )
    check_file(out, force, "run file")
    apply_effects(load_params(), eff)  # every effect checked before the run is simulated
    make = firmware_field_run if controller == "firmware" else field_run
    run = make(
        case, eff, noise=noise == "default", seed=seed, duration=duration, oil_temp_c=oil_temp
    )
    path = write_run(run, out, force=force)
    click.echo(f"{path}: {case.name}, {run.duration:.3f} s at 1 kHz")
