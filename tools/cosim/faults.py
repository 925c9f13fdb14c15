"""Fault kinds of a scenario's ``[[fault]]`` schedule: one table of each kind's fields and of how
every executor injects it.

A kind (:class:`FaultKind`) names the fields a scenario gives it (the scenario loader checks
them; every fault also has ``at_s`` and an optional ``duration_s``) and turns a fault's fields
into what happens on a tractor, as injections:

- :class:`PlantFault`: a plant-side fault the plant node switches on at the fault's start and off
  at its end (:meth:`plant.can_node.PlantNode.set_fault`: operator steering, a wheel-angle
  sensor offset, an LVDT reading out of range, a jammed spool, a frozen rolling counter);
- :class:`WireFault`: the frames of one message dropped or corrupted, or a whole bus off
  (:class:`dbc.bus.virtual_time.Fault`, built by :func:`bus_fault`);
- :class:`MainLoopHang`: the firmware's main loop stops kicking its watchdog;
- :class:`Babbler`: a faulty node floods a bus with frames the firmware accepts.

Each injection stages itself (``stage``, into a :class:`Staging` that an executor hands it, by
:func:`stage_faults`): virtual time (:func:`tools.cosim.engine.build`) puts wire faults on the
virtual buses and adds the babbling node; real time (:func:`tools.hil.run.realtime_faults`)
applies wire faults to the frames each node sends (the same as on the bus when every frame has
one sender), plant faults in the plant process and the hang in the firmware process. A kind the
real-time HIL cannot stage says why in ``realtime_refused``. A new kind of injection is one
class here with its ``stage``; the executors do not change.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import cache
from typing import Any

import can

from dbc import Codec, load_database
from dbc.errors import ConfigError

# A scenario field: (type, required, default, range or choices), as tools.cosim.scenario checks it.
Field = tuple[str, bool, Any, Any]


@dataclass
class Staging:
    """What an executor hands a fault's injections to stage them: the nodes it runs here (None
    where this process does not run that node: a real-time plant or firmware process), the
    timed actions ``(t, fault index, fn)``, the wire faults ``(bus, dbc.bus.virtual_time.Fault)``
    and extra nodes (virtual time only: a babbling node)."""

    executor: str  # "virtual" or "realtime"
    plant: Any | None
    firmware: Any | None
    actions: list[tuple[float, int, Callable[[], None]]] = field(default_factory=list)
    wire: list[tuple[str, Any]] = field(default_factory=list)
    nodes: list[Any] = field(default_factory=list)


@dataclass(frozen=True)
class PlantFault:
    """``PlantNode.set_fault(kind, active, **args)`` at the start (on) and the end (off)."""

    kind: str
    args: dict[str, Any] = field(default_factory=dict)

    def stage(self, st: Staging, i: int, start: float, end: float) -> None:
        """Switch it on at ``start`` and off at ``end`` (if finite) in the plant's process."""
        plant = st.plant
        if plant is None:
            return
        kind, args = self.kind, self.args
        st.actions.append((start, i, lambda: plant.set_fault(kind, True, **args)))
        if math.isfinite(end):
            st.actions.append((end, i, lambda: plant.set_fault(kind, False, **args)))


@dataclass(frozen=True)
class WireFault:
    """Frames of ``message`` dropped or corrupted (``xor`` on a data byte), or ``bus`` off."""

    action: str  # "drop" | "corrupt" | "bus_off"
    message: str | None = None
    bus: str | None = None
    xor: int = 0

    def stage(self, st: Staging, i: int, start: float, end: float) -> None:
        """On the bus in virtual time; in real time on the frames this node sends."""
        st.wire.append(bus_fault(self, start, end))


@dataclass(frozen=True)
class MainLoopHang:
    """The firmware's main loop hangs (``FirmwareNode.hang_main_loop``)."""

    def stage(self, st: Staging, i: int, start: float, end: float) -> None:
        """The main loop stops kicking the watchdog from ``start`` to ``end``."""
        if st.firmware is not None:
            st.firmware.hang_main_loop(start, end)


@dataclass(frozen=True)
class Babbler:
    """A node sending ``per_ms`` short frames a millisecond with the id of ``message``."""

    message: str
    per_ms: int

    def stage(self, st: Staging, i: int, start: float, end: float) -> None:
        """A babbling node on the bus (virtual time: the real-time HIL runs no third node)."""
        if st.executor != "virtual":
            raise ConfigError(f"a babbling node ({self.message}) has no real-time injection")
        st.nodes.append(BabblerNode(frame_id(self.message)[1], start, end, self.per_ms))


class BabblerNode:
    """A faulty node flooding the steering I/O bus with short frames the firmware accepts."""

    buses = ("steering_io",)

    def __init__(self, arbitration_id: int, start: float, end: float, per_ms: int) -> None:
        self.name = "babbler"
        self.period = 1e-3 / per_ms
        self.start, self.end = start, end
        self.arbitration_id = arbitration_id
        self.sent = 0

    def step(self, t: float) -> list[can.Message]:
        if not (self.start <= t < self.end):
            return []
        self.sent += 1
        return [
            can.Message(
                timestamp=t,
                arbitration_id=self.arbitration_id,
                is_extended_id=False,
                dlc=0,
                data=b"",
                channel="steering_io",
                check=False,
            )
        ]

    def receive(self, msg: can.Message, t: float) -> None:
        return None


Injection = PlantFault | WireFault | MainLoopHang | Babbler


@dataclass(frozen=True)
class FaultKind:
    """One kind: what it is, its fields, its injections, where it cannot run."""

    doc: str
    fields: dict[str, Field]
    inject: Callable[[dict[str, Any]], tuple[Injection, ...]]
    realtime_refused: str | None = None  # why the real-time HIL cannot stage it
    needs_mode: str | None = None  # the scenario steering mode it needs


def _plant(kind: str) -> Callable[[dict[str, Any]], tuple[Injection, ...]]:
    return lambda args: (PlantFault(kind, dict(args)),)


def _e2e(args: dict[str, Any]) -> tuple[Injection, ...]:
    if args["how"] == "checksum":
        return (WireFault("corrupt", message=args["message"], xor=0x10),)
    return (PlantFault("counter_freeze", {"message": args["message"]}),)


KINDS: dict[str, FaultKind] = {
    "operator_override": FaultKind(
        "operator turns the steering wheel: the hydrostatic unit moves the cylinder, the column "
        "SASA sees it",
        {"rate_rad_s": ("float", False, 2.0, (-20.0, 20.0))},
        _plant("operator_override"),
    ),
    "sensor_timeout": FaultKind(
        "frames of one message stop (dropped on the bus)",
        {
            "message": (
                "str",
                True,
                None,
                ("LVDT", "WheelAngleLeft", "WheelAngleRight", "VDC2", "EEC1", "GNSSPositionRapid"),
            )
        },
        lambda args: (WireFault("drop", message=args["message"]),),
    ),
    "wheel_disagreement": FaultKind(
        "one wheel-angle sensor reads off by offset_deg (plant-side sensor fault)",
        {
            "side": ("str", True, None, ("left", "right")),
            "offset_deg": ("float", False, 8.0, (-60.0, 60.0)),
        },
        _plant("wheel_disagreement"),
    ),
    "lvdt_out_of_range": FaultKind(
        "the LVDT reads an impossible spool position",
        {"value_mm": ("float", False, 6.0, (-6.5, 6.5))},
        _plant("lvdt_out_of_range"),
    ),
    "spool_stuck": FaultKind(
        "the spool jams where it is (solenoid or spool stuck): it stops following its set-point",
        {"drive": ("float", False, 0.3, (-1.0, 1.0))},
        _plant("spool_stuck"),
    ),
    "e2e_failure": FaultKind(
        "end-to-end protection failure of one message: bad checksum (corrupted frames) or a "
        "frozen counter (the sender repeats its last frame)",
        {
            "message": ("str", True, None, ("LVDT", "WheelAngleLeft", "WheelAngleRight")),
            "how": ("str", False, "checksum", ("checksum", "counter")),
        },
        _e2e,
    ),
    "stale_guidance": FaultKind(
        "the navigation controller stops sending GuidanceSystemCmd",
        {},
        lambda args: (WireFault("drop", message="GuidanceSystemCmd"),),
        realtime_refused="needs the navigation controller, which the real-time HIL does not run",
        needs_mode="guidance",
    ),
    "rx_overflow": FaultKind(
        "a babbling node floods the steering I/O bus with frames the firmware's filters accept",
        {"frames_per_ms": ("int", False, 20, (1, 200))},
        lambda args: (Babbler("LVDT", args["frames_per_ms"]),),
        realtime_refused="needs a babbling node on the bus, which the real-time HIL does not run",
    ),
    "watchdog": FaultKind(
        "the firmware's main loop hangs: its watchdog must bite",
        {},
        lambda args: (MainLoopHang(),),
    ),
    "bus_off": FaultKind(
        "a bus goes bus-off",
        {"bus": ("str", True, None, ("tractor", "steering_io"))},
        lambda args: (WireFault("bus_off", bus=args["bus"]),),
    ),
}

#: the fields of each kind, as the scenario loader checks them
FAULT_KINDS: dict[str, dict[str, Field]] = {k: v.fields for k, v in KINDS.items()}
COMMON_FIELDS: dict[str, Field] = {
    "kind": ("str", True, None, tuple(KINDS)),
    "at_s": ("float", True, None, (0.0, 7200.0)),
    "duration_s": ("float", False, math.inf, (1e-4, math.inf)),
}


def injections(kind: str, args: dict[str, Any]) -> tuple[Injection, ...]:
    """What a fault of ``kind`` with fields ``args`` does, in the order to stage it."""
    return KINDS[kind].inject(args)


def stage_faults(faults: Any, st: Staging) -> Staging:
    """Every injection of the scenario's ``faults``, in schedule order, staged into ``st`` (each
    injection knows how: :meth:`PlantFault.stage` and the others); ``st`` returned."""
    for i, f in enumerate(faults):
        for inj in injections(f.kind, f.args):
            inj.stage(st, i, f.at_s, f.end_s)
    return st


@cache
def frame_id(message: str) -> tuple[str, int]:
    """(bus, arbitration id) of ``message`` as its sender puts it on the wire."""
    # lazy: cantools: loaded on first use
    from dbc.database import BUS_NAMES

    for bus in BUS_NAMES:
        db = load_database(bus)
        if message in db.message_names():
            return bus, Codec(db, node=None).encode(message, {}, 0.0).arbitration_id
    raise KeyError(message)


def bus_fault(w: WireFault, start: float, end: float) -> tuple[str, Any]:
    """(bus, :class:`dbc.bus.virtual_time.Fault`) of a wire fault from ``start`` to ``end`` [s]."""
    # lazy: python-can: loaded on first use
    from dbc.bus.virtual_time import Fault

    if w.action == "bus_off":
        return str(w.bus), Fault("bus_off", start=start, end=end)
    assert w.message is not None
    bus, fid = frame_id(w.message)
    if w.action == "corrupt":
        return bus, Fault("corrupt", start=start, end=end, ids=frozenset({fid}), xor=w.xor)
    return bus, Fault(w.action, start=start, end=end, ids=frozenset({fid}))
