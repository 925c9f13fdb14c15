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
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from dbc.errors import ConfigError
from plant.effects import CATALOGUE, apply_effects
from plant.layout import INPUT
from plant.paper_matrix import FIELD_RECORD, FIRMWARE_RECORD, RATES, TARGET_DEG
from plant.params import SCHEMA, load_params
from plant.sensors import Sensors, apply_calibration
from tools.cosim.scenario import scenario_from_dict
from tools.data import channels as ch
from tools.data.datafiles import RUN_SUFFIX_TEXT, RUN_SUFFIXES, Run, write_run
from tools.data.outputs import check_file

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
    # lazy: numba kernels: compiled or loaded from cache only when a run needs them
    from plant.solve.batch import integrate_chunk

    return integrate_chunk(st, t, U, P).T


def _inputs(params, t, cmd, n_eng, temp, phase: float, cutoff_open=None) -> np.ndarray:
    # lazy: numba kernels: compiled or loaded from cache only when a run needs them
    from plant.solve.batch import input_grid

    U = input_grid(params, t, cmd, n_eng, temp, cutoff_open)
    U[:, INPUT.shaft_angle] += phase  # pump shaft angle at t[0]: the ripple phase
    return U


def _outputs(params, out: np.ndarray) -> dict[str, np.ndarray]:
    # lazy: numba kernels: compiled or loaded from cache only when a run needs them
    from plant.layout import OUTPUT_NAMES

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
    # lazy: numba kernels: compiled or loaded from cache only when a run needs them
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
    # lazy: numba kernels: compiled or loaded from cache only when a run needs them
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
    two virtual CAN buses in virtual time (:func:`tools.cosim.engine.build`), with ``effects`` on in
    the plant. It engages at t = 0 and ramps at once: the firmware commands the cut-off valve
    open within its first 25 ms and drives the spool in the same cycle, while the valve (50 ms
    switching time) is still opening. The DAQ channels are the plant's true outputs through the
    same sensor model as :func:`field_run`; the spool command is the solenoid drive the plant
    received, times the stroke, and ``cutoff_open`` the valve's command (a replay that took
    the valve as open throughout would let oil through it during its first 25 ms and leave the
    hold's pressures up to 3 x the sensor noise off). The pump's shaft angle and the limit
    cycle's phase start at random values.
    """
    # lazy: the closed loop loads the numba plant, the firmware and python-can
    from tools.cosim.engine import build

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


def write_simulated_run(
    scenario: str,
    effects: Sequence[str] = (),
    *,
    out: str | Path,
    seed: int = 0,
    noise: bool = True,
    duration: float | None = None,
    oil_temp_c: float = 50.0,
    controller: str = "tracker",
    force: bool = False,
) -> tuple[Path, Run]:
    """Simulate the paper case ``scenario`` (``paper:RPM:RATE:left|right``) with the catalogue
    ``effects`` (``NAME:param=value,...``, catalogue units) and write it to ``out``: the run of
    ``ehpv simulate``. ``controller``: ``tracker`` (:func:`field_run`) or ``firmware``
    (:func:`firmware_field_run`). Every argument is checked before anything runs; an existing
    ``out`` is kept unless ``force``. Returns the path written and the run."""
    case = parse_scenario(scenario)
    eff = parse_effects(effects)
    if duration is not None and not 1.0 <= duration <= 600.0:
        raise ConfigError(f"--duration {duration:g}: expected 1 to 600 s")
    if seed < 0:
        raise ConfigError(f"--seed {seed}: expected a whole number >= 0")
    if controller not in ("tracker", "firmware"):
        raise ConfigError(f"--controller {controller!r}: expected tracker or firmware")
    if Path(out).suffix.lower() not in RUN_SUFFIXES:  # refused before the run is simulated
        raise ConfigError(
            f"--out {out}: unknown suffix {Path(out).suffix!r}; expected {RUN_SUFFIX_TEXT}"
        )
    check_file(out, force, "run file")
    apply_effects(load_params(), eff)  # every effect checked before the run is simulated
    make = firmware_field_run if controller == "firmware" else field_run
    run = make(case, eff, noise=noise, seed=seed, duration=duration, oil_temp_c=oil_temp_c)
    return write_run(run, out, force=force), run
