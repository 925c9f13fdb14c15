"""Firmware configuration: one TOML file, every key checked before anything runs.

``load_firmware_config(path=None, overrides=None)`` reads ``firmware_sim/firmware.toml`` (or
``path``), applies ``overrides`` (a nested dict with the same shape, e.g.
``{"steering_angle_loop": {"kp": 0.01}}``) and returns a frozen :class:`FirmwareConfig`.
A file must be complete; overrides may be partial but may only name keys that exist. An unknown
key, a missing field, a wrong type or an impossible value raises
:class:`dbc.errors.ConfigError` naming the key (``tasks.lvdt_loop.period_s``) and what was
expected. The task set is then checked for schedulability (``scheduler.check_schedulable``)
when the MCU is built, so nothing runs half-configured.

The common sections (``mcu``, ``can``, ``tasks``, ``vehicle``, ``guidance``) are defined here;
each task's own section is the ``config`` dataclass of its module, collected from the task
registry (:data:`firmware_sim.tasks.registry.TASKS`) into :class:`FirmwareConfig`, and each
task's :meth:`~firmware_sim.tasks.base.Task.check_config` adds its cross-checks. ``[tasks.*]``
must name exactly the registry's tasks.

Units: SI inside (s, m, rad, Hz). Keys ending in ``_deg`` / ``_rpm`` are engineering units at
the edge, converted where they are read. Every default value is an engineering assumption unless
its comment names a source.
"""

from __future__ import annotations

import copy
import dataclasses
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, get_args, get_origin, get_type_hints

from dbc.errors import ConfigError
from firmware_sim.settings import setting
from firmware_sim.tasks.registry import TASKS

DEFAULT_PATH = Path(__file__).with_name("firmware.toml")


@dataclass(frozen=True)
class AdcConfig:
    """The LVDT demodulator's ADC: ``bits`` over the symmetric range +-``full_scale_m``."""

    bits: int = setting(8, 24)
    full_scale_m: float = setting(1e-4, 0.1)


@dataclass(frozen=True)
class PwmConfig:
    """Solenoid PWM timer: duty resolution = clock_hz / frequency_hz counts."""

    frequency_hz: float = setting(100.0, 1e6)


@dataclass(frozen=True)
class McuConfig:
    clock_hz: float = setting(1e6, 1e10)
    tick_s: float = setting(1e-6, 0.01)
    watchdog_timeout_s: float = setting(1e-4, 10.0)
    adc: AdcConfig = field()
    pwm: PwmConfig = field()


@dataclass(frozen=True)
class CanBusConfig:
    """One CAN controller: hardware RX FIFO depth and TX queue depth. Its acceptance filters
    pass the messages the tasks consume (their receive handlers), so they are not configured."""

    rx_fifo_depth: int = setting(1, 1024)
    tx_queue_depth: int = setting(1, 1024)


@dataclass(frozen=True)
class CanConfig:
    tractor: CanBusConfig = field()
    steering_io: CanBusConfig = field()


@dataclass(frozen=True)
class TaskConfig:
    """One periodic task: release at offset + k*period, fixed priority (1 = highest), WCET."""

    period_s: float = setting(1e-6, 100.0)
    offset_s: float = setting(0.0, 100.0)
    priority: int = setting(1, 255)
    cycles: int = setting(1, 10**9)


@dataclass(frozen=True)
class VehicleConfig:
    wheelbase_m: float = setting(0.5, 10.0)
    track_m: float = setting(0.3, 5.0)
    max_angle_deg: float = setting(1.0, 89.0)
    gnss_antenna_forward_m: float = setting(-10.0, 10.0)


@dataclass(frozen=True)
class TestRampConfig:
    target_deg: float = setting(0.0, 89.0)
    rate_rad_s: float = setting(1e-4, 10.0)
    direction: str = setting(choices=("left", "right"))
    accel_rad_s2: float = setting(1e-3, 1e6)


@dataclass(frozen=True)
class PathConfig:
    kind: str = setting(choices=("ab_line", "circle", "polyline"))
    points_deg: tuple[tuple[float, ...], ...] = field()
    radius_m: float = setting(0.1, 1e5)
    turn: str = setting(choices=("left", "right"))


@dataclass(frozen=True)
class GuidanceConfig:
    mode: str = setting(choices=("test_ramp", "path", "iso_curvature", "hold"))
    engage_at_s: float = setting(-1.0, 1e6)
    test_ramp: TestRampConfig = field()
    path: PathConfig = field()


# The sections every task may read; each task's own sections come from the task registry.
_COMMON = (
    ("mcu", McuConfig),
    ("can", CanConfig),
    ("tasks", dict[str, TaskConfig]),
    ("vehicle", VehicleConfig),
    ("guidance", GuidanceConfig),
)


def _sections() -> list[tuple[str, type]]:
    out = list(_COMMON)
    for name, task in TASKS.items():
        if task.config is not None:
            if any(name == k for k, _ in out):
                raise ImportError(f"firmware config: section {name!r} declared twice")
            out.append((name, task.config))
    return out


FirmwareConfig = dataclasses.make_dataclass(
    "FirmwareConfig",
    [(key, cls, field()) for key, cls in _sections()],
    frozen=True,
)
FirmwareConfig.__module__ = __name__
FirmwareConfig.__doc__ = (
    "The whole firmware configuration: the common sections (mcu, can, tasks, vehicle, "
    "guidance) and each task's own, by its name (see ``firmware.toml`` for every key and unit)."
)


def _merge(base: dict, over: dict, where: str) -> dict:
    out = copy.deepcopy(base)
    for key, val in over.items():
        name = f"{where}.{key}" if where else str(key)
        if key not in out:
            raise ConfigError(f"firmware config: unknown key {name!r} in overrides")
        if isinstance(val, dict) and isinstance(out[key], dict):
            out[key] = _merge(out[key], val, name)
        else:
            out[key] = val
    return out


def _number(val: Any, typ: type, name: str) -> float | int:
    if isinstance(val, bool) or not isinstance(val, int | float):
        raise ConfigError(f"firmware config: {name} must be a number, got {val!r}")
    if typ is int:
        if isinstance(val, float) and not val.is_integer():
            raise ConfigError(f"firmware config: {name} must be an integer, got {val!r}")
        return int(val)
    if not math.isfinite(val):
        raise ConfigError(f"firmware config: {name} must be finite, got {val!r}")
    return float(val)


def _build(cls: type, data: Any, where: str) -> Any:
    if not isinstance(data, dict):
        raise ConfigError(f"firmware config: {where or 'file'} must be a table, got {data!r}")
    hints = get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    for key in data:
        if key not in fields:
            known = ", ".join(fields)
            raise ConfigError(
                f"firmware config: unknown key {where + '.' if where else ''}{key!r} "
                f"(expected one of: {known})"
            )
    kwargs = {}
    for name, f in fields.items():
        full = f"{where}.{name}" if where else name
        if name not in data:
            raise ConfigError(f"firmware config: missing field {full!r}")
        kwargs[name] = _value(hints[name], data[name], full, f.metadata)
    return cls(**kwargs)


def _value(typ: Any, val: Any, name: str, meta: Any) -> Any:
    if dataclasses.is_dataclass(typ):
        return _build(typ, val, name)
    origin = get_origin(typ)
    if origin is dict:
        item_t = get_args(typ)[1]
        if not isinstance(val, dict):
            raise ConfigError(f"firmware config: {name} must be a table")
        return {k: _build(item_t, v, f"{name}.{k}") for k, v in val.items()}
    if origin is tuple:
        if not isinstance(val, list | tuple):
            raise ConfigError(f"firmware config: {name} must be a list, got {val!r}")
        item_t = get_args(typ)[0]
        return tuple(_value(item_t, v, f"{name}[{i}]", {}) for i, v in enumerate(val))
    if typ is str:
        if not isinstance(val, str):
            raise ConfigError(f"firmware config: {name} must be a string, got {val!r}")
        choices = meta.get("choices") or ()
        if choices and val not in choices:
            raise ConfigError(f"firmware config: {name} = {val!r}, expected one of {choices}")
        return val
    if typ is bool:
        if not isinstance(val, bool):
            raise ConfigError(f"firmware config: {name} must be true or false, got {val!r}")
        return val
    if typ in (int, float):
        num = _number(val, typ, name)
        lo, hi = meta.get("lo"), meta.get("hi")
        if (lo is not None and num < lo) or (hi is not None and num > hi):
            raise ConfigError(f"firmware config: {name} = {num!r} is out of range [{lo}, {hi}]")
        return num
    raise ConfigError(f"firmware config: {name} has an unsupported type")  # pragma: no cover


def _check_cross(cfg: FirmwareConfig) -> None:
    missing = [n for n in TASKS if n not in cfg.tasks]
    if missing:
        raise ConfigError(f"firmware config: missing field 'tasks.{missing[0]}'")
    unknown = [n for n in cfg.tasks if n not in TASKS]
    if unknown:
        raise ConfigError(
            f"firmware config: unknown key 'tasks.{unknown[0]}' (expected one of: "
            f"{', '.join(TASKS)})"
        )
    tick = cfg.mcu.tick_s
    for name, task in cfg.tasks.items():
        for key in ("period_s", "offset_s"):
            val = getattr(task, key)
            k = round(val / tick)
            if abs(k * tick - val) > 1e-9 * max(1.0, val):
                raise ConfigError(
                    f"firmware config: tasks.{name}.{key} = {val} is not a multiple of "
                    f"mcu.tick_s = {tick}"
                )
        if task.offset_s >= task.period_s:
            raise ConfigError(
                f"firmware config: tasks.{name}.offset_s = {task.offset_s} must be less than "
                f"its period_s = {task.period_s}"
            )
    prios: dict[int, str] = {}
    for name, task in cfg.tasks.items():
        if task.priority in prios:
            raise ConfigError(
                f"firmware config: tasks.{name}.priority = {task.priority} is already used by "
                f"tasks.{prios[task.priority]} (priorities must be unique)"
            )
        prios[task.priority] = name
    for task in TASKS.values():
        task.check_config(cfg)
    p = cfg.guidance.path
    need = {"ab_line": 2, "circle": 1, "polyline": 2}[p.kind]
    if len(p.points_deg) < need:
        raise ConfigError(
            f"firmware config: guidance.path.points_deg needs at least {need} [lat, lon] points "
            f"for kind {p.kind!r}, got {len(p.points_deg)}"
        )
    for i, pt in enumerate(p.points_deg):
        if len(pt) != 2 or not (-90 <= pt[0] <= 90 and -180 <= pt[1] <= 180):
            raise ConfigError(
                f"firmware config: guidance.path.points_deg[{i}] = {list(pt)} is not a "
                f"[lat, lon] pair in degrees"
            )
    if p.kind == "ab_line" and tuple(p.points_deg[0]) == tuple(p.points_deg[1]):
        raise ConfigError("firmware config: guidance.path.points_deg: A and B are the same point")
    if cfg.guidance.test_ramp.target_deg > cfg.vehicle.max_angle_deg + 1e-9:
        raise ConfigError(
            f"firmware config: guidance.test_ramp.target_deg = {cfg.guidance.test_ramp.target_deg}"
            f" exceeds vehicle.max_angle_deg = {cfg.vehicle.max_angle_deg}"
        )


def config_from_dict(data: dict, source: str = "firmware config") -> FirmwareConfig:
    """Build and check a :class:`FirmwareConfig` from a complete nested dict."""
    cfg = _build(FirmwareConfig, data, "")
    _check_cross(cfg)
    return cfg


def read_config_dict(path: str | Path | None = None) -> dict:
    """The raw nested dict of a firmware TOML file (the default file when ``path`` is None)."""
    p = Path(path) if path is not None else DEFAULT_PATH
    try:
        with open(p, "rb") as fh:
            return tomllib.load(fh)
    except FileNotFoundError:
        raise ConfigError(f"firmware config: file {str(p)!r} not found") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"firmware config: {p}: not valid TOML ({exc})") from None


def load_firmware_config(
    path: str | Path | None = None, overrides: dict | None = None
) -> FirmwareConfig:
    """Load, override and check the firmware configuration.

    ``path``: a complete firmware TOML (default: the shipped ``firmware.toml``).
    ``overrides``: a nested dict of partial replacements; keys must already exist.
    Raises :class:`ConfigError` naming the first bad key.
    """
    data = read_config_dict(path)
    if overrides:
        if not isinstance(overrides, dict):
            raise ConfigError("firmware config: overrides must be a nested dict")
        data = _merge(data, overrides, "")
    return config_from_dict(data)


def config_to_dict(cfg: FirmwareConfig) -> dict:
    """The plain nested dict of a configuration (for reports and golden traces)."""
    return dataclasses.asdict(cfg)
