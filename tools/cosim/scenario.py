"""Scenario files: what a closed-loop run does, in TOML, checked completely before anything runs.

A scenario names the manoeuvre (the paper's ramp test, a path to follow, or an external ISO 11783-7
guidance command), the tractor's operating point, the GNSS receiver, optional plant and firmware
overrides, and a schedule of faults. Every key is checked against the schema below: an unknown
key, a missing required field, a wrong type or an impossible value raises one
:class:`dbc.errors.ConfigError` naming ``file: section.key`` and what was expected. Only a fully
valid file yields a :class:`Scenario`; nothing runs half-configured.

How long a run lasts is ``[scenario] duration_s``; a ramp may instead give ``[steering]
hold_s``, the hold at the target after the ramp, and then lasts ``engage_s + target_deg /
rate_rad_s + hold_s`` (:meth:`plant.paper_matrix.Timing.duration`, the formula of the paper
matrix's run timings). Giving both is refused: they say one thing twice and could disagree.

Engineering units at this edge (rpm, degC, deg, mm), SI in the :class:`Scenario` object.
``[plant] overrides`` are plant parameter keys in the parameter file's units
(``"steering_load.scrub_torque" = 250.0``); ``[firmware.overrides]`` is a nested table of the
firmware configuration (``[firmware.overrides.steering_angle_loop] kp = 0.02``). Both are
loaded and checked with the scenario.

Example (the shipped ``tools/cosim/scenarios/ab_line.toml``)::

    [scenario]
    name = "ab_line"
    duration_s = 40.0

    [tractor]
    engine_rpm = 1400
    speed_m_s = 2.5
    start_y_m = 1.0          # 1 m left of the line

    [gnss]
    noise_m = 0.02

    [steering]
    mode = "path"
    path = "ab_line"
    a_m = [0.0, 0.0]
    b_m = [500.0, 0.0]
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from dbc.errors import ConfigError
from firmware_sim.config import load_firmware_config
from plant.paper_matrix import CLOSED_LOOP, Timing
from plant.params import load_params
from tools.cosim.faults import COMMON_FIELDS, FAULT_KINDS, KINDS

SCENARIO_DIR = Path(__file__).with_name("scenarios")

# Each field: (type, required, default, check). check is (lo, hi) for numbers, a tuple of
# allowed strings, or None. Types: "float", "int", "str", "bool", "xy" (two floats), "table".
_F = tuple[str, bool, Any, Any]

_SCENARIO: dict[str, _F] = {
    "name": ("str", True, None, None),
    "description": ("str", False, "", None),
    # required, except for a ramp that gives steering.hold_s instead (see _duration)
    "duration_s": ("float", False, None, (1e-3, 7200.0)),
    "seed": ("int", False, 0, (0, 2**32 - 1)),
}
_TRACTOR: dict[str, _F] = {
    "engine_rpm": ("float", False, 1400.0, (500.0, 3000.0)),
    "oil_temp_c": ("float", False, 50.0, (-30.0, 120.0)),
    "speed_m_s": ("float", False, 0.0, (-5.0, 10.0)),
    "wheelbase_m": ("float", False, None, (1.5, 4.5)),  # None: the plant's linkage.wheelbase
    "start_x_m": ("float", False, 0.0, (-1e5, 1e5)),
    "start_y_m": ("float", False, 0.0, (-1e5, 1e5)),
    "start_heading_deg": ("float", False, 90.0, (0.0, 360.0)),  # compass: clockwise from north
    "origin_lat_deg": ("float", False, 48.0, (-85.0, 85.0)),
    "origin_lon_deg": ("float", False, 11.0, (-180.0, 180.0)),
}
_GNSS: dict[str, _F] = {
    "noise_m": ("float", False, 0.02, (0.0, 5.0)),
    "velocity_noise_m_s": ("float", False, 0.01, (0.0, 2.0)),
    "antenna_offset_m": ("float", False, 0.0, (-5.0, 5.0)),
    "tau_s": ("float", False, 0.0, (0.0, 3600.0)),
    "seed": ("int", False, 1, (0, 2**32 - 1)),
}
_STEERING_COMMON: dict[str, _F] = {
    "mode": ("str", True, None, ("ramp", "path", "guidance", "idle")),
    "engage_s": ("float", False, 0.5, (0.0, 7200.0)),
}
_PATH: dict[str, _F] = {
    "path": ("str", True, None, ("ab_line", "circle")),
    "a_m": ("xy", False, None, (-1e5, 1e5)),
    "b_m": ("xy", False, None, (-1e5, 1e5)),
    "centre_m": ("xy", False, None, (-1e5, 1e5)),
    "radius_m": ("float", False, None, (5.0, 1e4)),
    "turn": ("str", False, "left", ("left", "right")),
}
_STEERING_MODE: dict[str, dict[str, _F]] = {
    "ramp": {
        "target_deg": ("float", True, None, (0.0, 54.0)),
        "rate_rad_s": ("float", True, None, (0.01, 1.0)),
        "direction": ("str", True, None, ("left", "right")),
        # the hold after the ramp: the run lasts engage_s + target / rate + hold_s
        "hold_s": ("float", False, None, (0.0, 600.0)),
    },
    "path": _PATH,
    # the navigation controller follows the same path and sends ISO 11783-7 curvature
    "guidance": _PATH,
    "idle": {},
}
_PLANT: dict[str, _F] = {
    "params": ("str", False, None, None),
    "overrides": ("table", False, None, None),
    "record_decimation": ("int", False, 1, (1, 1000)),
    # DAQ_Hydraulics (1 kHz) / DAQ_Status on the steering I/O bus: an observer's frames, not
    # part of the loop (the trace records the same channels); on for logs and real-time HIL.
    "daq_frames": ("bool", False, False, None),
}
_FIRMWARE: dict[str, _F] = {
    "config": ("str", False, None, None),
    "overrides": ("table", False, None, None),
}


@dataclass(frozen=True)
class Fault:
    """One scheduled fault: ``kind`` from :data:`tools.cosim.faults.KINDS`, start ``at_s``, its
    fields."""

    kind: str
    at_s: float
    duration_s: float
    args: dict[str, Any] = field(default_factory=dict)

    @property
    def end_s(self) -> float:
        """End of the fault [s] (inf = stays)."""
        return self.at_s + self.duration_s


@dataclass(frozen=True)
class Path2D:
    """A path in the local ENU frame: an AB line through ``a``, ``b`` or a circle."""

    kind: str  # "ab_line" | "circle"
    a: tuple[float, float] = (0.0, 0.0)
    b: tuple[float, float] = (1.0, 0.0)
    centre: tuple[float, float] = (0.0, 0.0)
    radius: float = 0.0
    turn: str = "left"  # circle: driven counter-clockwise (left) or clockwise (right)

    def cross_track(self, x: ArrayLike, y: ArrayLike) -> Any:
        """Signed cross-track error [m] of point(s) (x, y): + = left of the path's direction
        (scalars or arrays alike)."""
        if self.kind == "ab_line":
            ux, uy = self.b[0] - self.a[0], self.b[1] - self.a[1]
            n = math.hypot(ux, uy)
            return (ux * (y - self.a[1]) - uy * (x - self.a[0])) / n
        r = np.hypot(x - self.centre[0], y - self.centre[1])
        # Counter-clockwise circle: left of the direction of travel is inside.
        return (self.radius - r) if self.turn == "left" else (r - self.radius)


@dataclass(frozen=True)
class Scenario:
    """A validated scenario, SI units (rad, rad/s, K, m, s)."""

    name: str
    description: str
    duration: float
    seed: int
    engine_speed: float  # rad/s
    oil_temp: float  # K
    speed: float  # m/s ground speed
    wheelbase: float | None  # m; None = the plant's linkage.wheelbase
    start_x: float
    start_y: float
    start_heading: float  # ENU heading, rad, counter-clockwise from east
    origin_lat: float  # rad
    origin_lon: float  # rad
    gnss: dict[str, float]
    mode: str  # ramp | path | guidance | idle
    engage_s: float
    ramp: dict[str, Any] | None
    path: Path2D | None
    plant_params: str | None
    plant_overrides: dict[str, Any]
    record_decimation: int
    daq_frames: bool
    firmware_config: str | None
    firmware_overrides: dict[str, Any]
    faults: tuple[Fault, ...]
    source: str = "<dict>"

    @property
    def target_angle(self) -> float:
        """Ramp mode: signed target front-axle angle [rad] (+ = left)."""
        assert self.ramp is not None
        sign = 1.0 if self.ramp["direction"] == "left" else -1.0
        return sign * math.radians(self.ramp["target_deg"])


def _type_ok(kind: str, v: Any) -> bool:
    if kind == "float":
        return isinstance(v, int | float) and not isinstance(v, bool)
    if kind == "int":
        return isinstance(v, int) and not isinstance(v, bool)
    if kind == "str":
        return isinstance(v, str)
    if kind == "bool":
        return isinstance(v, bool)
    if kind == "table":
        return isinstance(v, dict)
    if kind == "xy":
        return (
            isinstance(v, list)
            and len(v) == 2
            and all(isinstance(e, int | float) and not isinstance(e, bool) for e in v)
        )
    raise AssertionError(kind)


_EXPECTED = {
    "float": "a number",
    "int": "an integer",
    "str": "a string",
    "bool": "true or false",
    "table": "a table",
    "xy": "two numbers [x, y]",
}


def _section(
    src: str, where: str, raw: Any, schema: dict[str, _F], extra_ok: set[str] | None = None
) -> dict[str, Any]:
    """Check one table against its schema; return the values with defaults filled in."""
    if not isinstance(raw, dict):
        raise ConfigError(f"{src}: [{where}] must be a table, got {type(raw).__name__}")
    allowed = set(schema) | (extra_ok or set())
    for key in raw:
        if key not in allowed:
            raise ConfigError(
                f"{src}: unknown key {where}.{key}; expected one of: {', '.join(sorted(allowed))}"
            )
    out: dict[str, Any] = {}
    for key, (kind, required, default, check) in schema.items():
        if key not in raw:
            if required:
                raise ConfigError(f"{src}: missing required field {where}.{key}")
            out[key] = default
            continue
        v = raw[key]
        if not _type_ok(kind, v):
            raise ConfigError(f"{src}: {where}.{key} = {v!r}: expected {_EXPECTED[kind]}")
        if kind == "float":
            v = float(v)
        if kind == "xy":
            v = (float(v[0]), float(v[1]))
        if isinstance(check, tuple) and check and isinstance(check[0], str):
            if v not in check:
                raise ConfigError(
                    f"{src}: {where}.{key} = {v!r}: expected one of {', '.join(check)}"
                )
        elif check is not None:
            lo, hi = check
            vals = v if kind == "xy" else (v,)
            for e in vals:
                if not (math.isfinite(e) or (e == math.inf and hi == math.inf)) or not (
                    lo <= e <= hi
                ):
                    raise ConfigError(f"{src}: {where}.{key} = {v!r}: expected {lo} to {hi}")
        out[key] = v
    return out


_TOP = {"scenario", "tractor", "gnss", "steering", "plant", "firmware", "fault"}


def check_sections(
    src: str, data: Any, what: str, allowed: set[str], required: tuple[str, ...]
) -> None:
    """The top level of a TOML document ``what`` (a scenario, a campaign): a table whose
    sections are all ``allowed`` and include every ``required`` one; else one ConfigError."""
    if not isinstance(data, dict):
        raise ConfigError(f"{src}: a {what} must be a TOML table")
    for key in data:
        if key not in allowed:
            raise ConfigError(
                f"{src}: unknown section [{key}]; expected one of: {', '.join(sorted(allowed))}"
            )
    for key in required:
        if key not in data:
            raise ConfigError(f"{src}: missing required section [{key}]")


def _path_from(src: str, where: str, s: dict[str, Any]) -> Path2D:
    if s["path"] == "ab_line":
        for k in ("a_m", "b_m"):
            if s[k] is None:
                raise ConfigError(f"{src}: missing required field {where}.{k} for path 'ab_line'")
        for k in ("centre_m", "radius_m"):
            if s[k] is not None:
                raise ConfigError(f"{src}: {where}.{k} is not used by path 'ab_line'")
        if math.hypot(s["b_m"][0] - s["a_m"][0], s["b_m"][1] - s["a_m"][1]) < 1.0:
            raise ConfigError(f"{src}: {where}.a_m and b_m must be at least 1 m apart")
        return Path2D("ab_line", a=s["a_m"], b=s["b_m"])
    for k in ("centre_m", "radius_m"):
        if s[k] is None:
            raise ConfigError(f"{src}: missing required field {where}.{k} for path 'circle'")
    for k in ("a_m", "b_m"):
        if s[k] is not None:
            raise ConfigError(f"{src}: {where}.{k} is not used by path 'circle'")
    return Path2D("circle", centre=s["centre_m"], radius=s["radius_m"], turn=s["turn"])


def _check_models(
    src: str, plant_path: str | None, plant_over: Any, fw_path: str | None, fw_over: Any
) -> None:
    """Load the plant parameters and firmware configuration the scenario names, with its
    overrides, so that a bad key or value there stops the scenario here, before anything runs."""
    try:
        load_params(plant_path, plant_over or None)
    except ConfigError as exc:
        raise ConfigError(f"{src}: [plant]: {exc}") from None
    try:
        load_firmware_config(fw_path, fw_over or None)
    except ConfigError as exc:
        raise ConfigError(f"{src}: [firmware]: {exc}") from None


def _duration(src: str, duration: float | None, engage: float, st: dict[str, Any]) -> float:
    """The run length [s]: ``scenario.duration_s``, or for a ramp given ``steering.hold_s``
    the wait, the ramp and the hold (:meth:`plant.paper_matrix.Timing.duration`); one of the
    two, never both (they would say the same thing twice, and could disagree)."""
    hold = st.pop("hold_s", None)
    if hold is None:
        if duration is None:
            also = " (or steering.hold_s, the hold after the ramp)" if "target_deg" in st else ""
            raise ConfigError(f"{src}: missing required field scenario.duration_s{also}")
        return duration
    if duration is not None:
        raise ConfigError(
            f"{src}: scenario.duration_s = {duration} and steering.hold_s = {hold} both given; "
            "expected one of them (the run lasts engage_s + target_deg / rate_rad_s + hold_s)"
        )
    d = Timing(engage, hold).duration(st["target_deg"], st["rate_rad_s"])
    lo, hi = _SCENARIO["duration_s"][3]
    if d > hi:
        raise ConfigError(
            f"{src}: steering.hold_s = {hold}: the run would last {d:g} s; expected {lo} to {hi}"
        )
    return d


def scenario_from_dict(data: dict[str, Any], source: str = "<dict>") -> Scenario:
    """Validate a parsed scenario table and return the :class:`Scenario` (SI units)."""
    src = source
    check_sections(src, data, "scenario", _TOP, ("scenario", "steering"))
    sc = _section(src, "scenario", data["scenario"], _SCENARIO)
    tr = _section(src, "tractor", data.get("tractor", {}), _TRACTOR)
    gn = _section(src, "gnss", data.get("gnss", {}), _GNSS)
    raw_st = data["steering"]
    if not isinstance(raw_st, dict):
        raise ConfigError(f"{src}: [steering] must be a table")
    common = _section(
        src,
        "steering",
        {k: v for k, v in raw_st.items() if k in _STEERING_COMMON},
        _STEERING_COMMON,
    )
    mode = common["mode"]
    rest = {k: v for k, v in raw_st.items() if k not in _STEERING_COMMON}
    for key in rest:
        if key not in _STEERING_MODE[mode] and any(key in m for m in _STEERING_MODE.values()):
            raise ConfigError(f"{src}: steering.{key} is not used by mode {mode!r}")
    st = _section(src, "steering", rest, _STEERING_MODE[mode], extra_ok=set(_STEERING_COMMON))
    sc["duration_s"] = _duration(src, sc["duration_s"], common["engage_s"], st)
    ramp = st if mode == "ramp" else None
    path = _path_from(src, "steering", st) if mode in ("path", "guidance") else None
    if mode in ("path", "guidance") and tr["speed_m_s"] == 0.0:
        raise ConfigError(f"{src}: tractor.speed_m_s = 0 cannot follow a path: expected > 0")
    pl = _section(src, "plant", data.get("plant", {}), _PLANT)
    fw = _section(src, "firmware", data.get("firmware", {}), _FIRMWARE)
    raw_faults = data.get("fault", [])
    if not isinstance(raw_faults, list):
        raise ConfigError(f"{src}: faults are written as [[fault]] tables")
    faults = []
    for i, rf in enumerate(raw_faults):
        where = f"fault[{i}]"
        if not isinstance(rf, dict):
            raise ConfigError(f"{src}: {where} must be a table")
        head = _section(
            src, where, {k: v for k, v in rf.items() if k in COMMON_FIELDS}, COMMON_FIELDS
        )
        args = _section(
            src,
            where,
            {k: v for k, v in rf.items() if k not in COMMON_FIELDS},
            FAULT_KINDS[head["kind"]],
            extra_ok=set(COMMON_FIELDS),
        )
        need = KINDS[head["kind"]].needs_mode
        if need is not None and mode != need:
            raise ConfigError(f"{src}: {where} {head['kind']} needs steering.mode = '{need}'")
        if head["at_s"] >= sc["duration_s"]:
            raise ConfigError(
                f"{src}: {where}.at_s = {head['at_s']} is not before scenario.duration_s "
                f"= {sc['duration_s']}"
            )
        faults.append(Fault(head["kind"], head["at_s"], head["duration_s"], args))
    if common["engage_s"] >= sc["duration_s"] and mode != "idle":
        raise ConfigError(
            f"{src}: steering.engage_s = {common['engage_s']} is not before scenario.duration_s"
        )
    base = Path(source).parent if source != "<dict>" else Path.cwd()

    def _resolve(p: str | None) -> str | None:
        if p is None:
            return None
        q = Path(p)
        q = q if q.is_absolute() else base / q
        if not q.is_file():
            raise ConfigError(f"{src}: file {p!r} not found (looked at {q})")
        return str(q)

    plant_params = _resolve(pl["params"])
    fw_config = _resolve(fw["config"])
    _check_models(src, plant_params, pl["overrides"], fw_config, fw["overrides"])
    heading = math.remainder(math.pi / 2.0 - math.radians(tr["start_heading_deg"]), 2 * math.pi)
    return Scenario(
        name=sc["name"],
        description=sc["description"],
        duration=sc["duration_s"],
        seed=sc["seed"],
        engine_speed=tr["engine_rpm"] * 2.0 * math.pi / 60.0,
        oil_temp=tr["oil_temp_c"] + 273.15,
        speed=tr["speed_m_s"],
        wheelbase=tr["wheelbase_m"],
        start_x=tr["start_x_m"],
        start_y=tr["start_y_m"],
        start_heading=heading,
        origin_lat=math.radians(tr["origin_lat_deg"]),
        origin_lon=math.radians(tr["origin_lon_deg"]),
        gnss=gn,
        mode=mode,
        engage_s=common["engage_s"],
        ramp=ramp,
        path=path,
        plant_params=plant_params,
        plant_overrides=dict(pl["overrides"] or {}),
        record_decimation=pl["record_decimation"],
        daq_frames=pl["daq_frames"],
        firmware_config=fw_config,
        firmware_overrides=dict(fw["overrides"] or {}),
        faults=tuple(sorted(faults, key=lambda f: f.at_s)),
        source=source,
    )


def load_scenario(path: str | Path) -> Scenario:
    """Read and validate a scenario TOML file; a shipped name (``ab_line``) also works."""
    p = Path(path)
    if not p.is_file() and not p.suffix and (SCENARIO_DIR / f"{p}.toml").is_file():
        p = SCENARIO_DIR / f"{p}.toml"
    if not p.is_file():
        raise ConfigError(f"scenario file {str(path)!r} not found")
    return scenario_from_dict(read_toml(p), source=str(p))


def read_toml(p: Path) -> dict[str, Any]:
    """The parsed TOML file ``p``; a ConfigError naming it if it is not UTF-8 TOML."""
    try:
        return tomllib.loads(p.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{p}: not valid TOML: {exc}") from None
    except UnicodeDecodeError:
        raise ConfigError(f"{p}: not a UTF-8 text file") from None


def paper_case(engine_rpm: float, rate_rad_s: float, target_deg: float, direction: str) -> Scenario:
    """The paper's stationary test-mode case as a scenario: ramp to the target, then hold, closed
    over CAN (:data:`plant.paper_matrix.CLOSED_LOOP`: engaged at 0.5 s, held 1.5 s)."""
    return scenario_from_dict(
        {
            "scenario": {"name": f"paper_{int(engine_rpm)}_{rate_rad_s:.2f}_{direction}"},
            "tractor": {"engine_rpm": engine_rpm, "speed_m_s": 0.0},
            "steering": {
                "mode": "ramp",
                "engage_s": CLOSED_LOOP.engage_s,
                "target_deg": target_deg,
                "rate_rad_s": rate_rad_s,
                "direction": direction,
                "hold_s": CLOSED_LOOP.hold_s,
            },
        },
        source=f"paper:{int(engine_rpm)}:{rate_rad_s}:{direction}",
    )
