"""Co-simulation in virtual time: plant + firmware (+ navigation controller) over both CAN buses.

``run_scenario(scenario)`` builds

- :class:`plant.can_node.PlantNode` (hydraulics, sensors, vehicle, GNSS) on both buses,
- the firmware's MCU node (``firmware_sim.node.FirmwareNode``) on both buses,
- for ``mode = "guidance"`` an external navigation controller (:mod:`tools.cosim.navigation`),
- ``VirtualTimeBus("tractor", 250 kbit/s)`` and ``VirtualTimeBus("steering_io", 1 Mbit/s)``,
- a :class:`dbc.bus.virtual_time.VirtualTimeExecutor` over all of them,

runs it to the scenario's duration and returns a :class:`CosimResult`: the plant's 1 kHz trace,
the firmware's report, the steering controller's state/exit-reason history as broadcast on the
tractor bus, bus counters and the wall time. Every frame goes through encode, end-to-end
protection, the bus model and decode: there is no shortcut between the two sides.

Faults from the scenario's ``[[fault]]`` schedule act where they would on a tractor: on the bus
(dropped frames for a sensor timeout, corrupted payload for an end-to-end failure, bus-off, a
babbling node for RX overflow) or in the plant (operator steering, sensor offset, LVDT out of
range, a jammed spool, a frozen counter); the firmware's watchdog fault stops its main loop.
"""

from __future__ import annotations

import copy
import hashlib
import math
import time
from dataclasses import dataclass, field
from typing import Any

import can
import numpy as np

from dbc import Codec, load_database
from dbc.bus.virtual_time import Fault as BusFault
from dbc.bus.virtual_time import VirtualTimeBus, VirtualTimeExecutor
from dbc.dm1 import decode_dm1
from dbc.reassembly import Reassembler
from firmware_sim.config import load_firmware_config
from plant.can_node import PlantNode
from plant.gnss import GnssReceiver
from plant.params import load_params
from plant.vehicle import LocalFrame, Vehicle
from tools.cosim.faults import Staging, stage_faults
from tools.cosim.scenario import Scenario

TRACTOR_BITRATE = 250_000
STEERING_IO_BITRATE = 1_000_000

# The firmware's guidance mode for each scenario steering mode.
_FW_MODE = {"ramp": "test_ramp", "path": "path", "guidance": "iso_curvature", "idle": "hold"}


def _firmware_node_class():
    """The firmware's MCU node class (imported late: tools may run without the firmware)."""
    from firmware_sim.node import FirmwareNode

    return FirmwareNode


def deep_merge(base: dict, over: dict) -> dict:
    """``base`` updated by ``over``, nested tables merged key by key (copies, no aliasing)."""
    out = copy.deepcopy(base)
    for k, v in over.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = deep_merge(out[k], v)
        else:
            out[k] = copy.deepcopy(v)
    return out


def firmware_overrides(sc: Scenario, frame: LocalFrame, wheelbase: float) -> dict[str, Any]:
    """The firmware configuration a scenario implies (mode, engage time, path, vehicle)."""
    g: dict[str, Any] = {
        "mode": _FW_MODE[sc.mode],
        "engage_at_s": sc.engage_s if sc.mode != "idle" else -1.0,
    }
    if sc.ramp is not None:
        g["test_ramp"] = {
            "target_deg": sc.ramp["target_deg"],
            "rate_rad_s": sc.ramp["rate_rad_s"],
            "direction": sc.ramp["direction"],
        }
    if sc.path is not None and sc.mode == "path":
        path = sc.path
        if path.kind == "ab_line":
            pts = [frame.to_geodetic(*path.a), frame.to_geodetic(*path.b)]
            g["path"] = {"kind": "ab_line", "points_deg": [list(map(math.degrees, p)) for p in pts]}
        else:
            c = frame.to_geodetic(*path.centre)
            g["path"] = {
                "kind": "circle",
                "points_deg": [list(map(math.degrees, c))],
                "radius_m": path.radius,
                "turn": path.turn,
            }
    over = {
        "guidance": g,
        "vehicle": {
            "wheelbase_m": wheelbase,
            "gnss_antenna_forward_m": sc.gnss["antenna_offset_m"],
        },
    }
    return deep_merge(over, sc.firmware_overrides)


class _FaultSchedule:
    """A node without buses that switches plant/firmware faults on and off at their times."""

    buses = ()

    def __init__(self, actions: list[tuple[float, int, Any]]) -> None:
        self.name = "fault_schedule"
        self.period = 1e-3
        self._actions = sorted(actions, key=lambda a: (a[0], a[1]))
        self._i = 0
        self.next_t = self._actions[0][0] if self._actions else math.inf

    def step(self, t: float) -> list[can.Message]:
        if t + 1e-12 < self.next_t:
            return []
        acts = self._actions
        while self._i < len(acts) and acts[self._i][0] <= t + 1e-12:
            acts[self._i][2]()
            self._i += 1
        self.next_t = acts[self._i][0] if self._i < len(acts) else math.inf
        return []

    def receive(self, msg: can.Message, t: float) -> None:
        return None


class _StatusMonitor:
    """Bus listener: the controller's state and exit reason as broadcast, and frame arrivals."""

    def __init__(self, watch: dict[int, str]) -> None:
        self._codec = Codec(load_database("tractor"), node=None)
        self._status_pgn = self._codec.message("SteeringControllerStatus").pgn
        self._gms_pgn = self._codec.message("GuidanceMachineStatus").pgn
        self._dm1_pgn = self._codec.message("DM1").pgn
        self.states: list[tuple[float, int, int]] = []  # (t, State, ExitReason) on change
        self.gms: list[tuple[float, int, int]] = []  # (t, SteeringReadiness, ExitReasonCode)
        # (t, SPN, FMI) of every DTC of a DM1 whose DTC set changed (0, 0: none active); a
        # DM1 of several DTCs comes by the transport protocol (BAM), reassembled here
        self.dm1: list[tuple[float, int, int]] = []
        self._dm1_set: tuple[tuple[int, int], ...] | None = None
        self._tp = Reassembler("tractor")
        self._watch = watch  # arbitration id -> name, arrival times recorded
        self.arrivals: dict[str, list[float]] = {n: [] for n in watch.values()}

    def __call__(self, msg: can.Message) -> None:
        aid = msg.arbitration_id
        name = self._watch.get(aid)
        if name is not None:
            self.arrivals[name].append(msg.timestamp)
        if not msg.is_extended_id:
            return
        pgn = (aid >> 8) & 0x3FFFF
        if (pgn >> 8) & 0xFF < 240:
            pgn &= 0x3FF00
        if pgn == self._status_pgn:
            d = self._codec.decode(msg, msg.timestamp)
            if d is not None:
                s = (int(d["State"] or 0), int(d["ExitReason"] or 0))
                if not self.states or self.states[-1][1:] != s:
                    self.states.append((msg.timestamp, *s))
        elif pgn == self._gms_pgn:
            d = self._codec.decode(msg, msg.timestamp)
            if d is not None:
                # SPN 5725 raw (bits 33-38): 62 "error" and 63 "n/a" are codes of their own
                # here, which the codec reports as None like any J1939 error/n.a. value.
                s = (_int(d["SteeringReadiness"]), msg.data[4] & 0x3F)
                if not self.gms or self.gms[-1][1:] != s:
                    self.gms.append((msg.timestamp, *s))
        elif pgn == self._dm1_pgn:
            self._dm1(msg.data, msg.timestamp)
        else:
            for pg in self._tp.feed(msg, msg.timestamp) or ():
                if pg.pgn == self._dm1_pgn:
                    self._dm1(pg.data, pg.t)

    def _dm1(self, data: bytes, t: float) -> None:
        """A DM1 (J1939-73) received at ``t``: its DTCs recorded when the set changed."""
        try:
            dtcs = tuple((d["spn"], d["fmi"]) for d in decode_dm1(data)["dtcs"])
        except ValueError:
            return  # not a DM1 (too short): nothing it says
        if dtcs == self._dm1_set:
            return
        self._dm1_set = dtcs
        self.dm1.extend((t, spn, fmi) for spn, fmi in dtcs or ((0, 0),))


def _int(v: float | None) -> int:
    return -1 if v is None else int(v)


@dataclass
class CosimResult:
    """Everything a closed-loop run produced."""

    scenario: Scenario
    trace: dict[str, np.ndarray]
    firmware: dict[str, Any]
    states: list[tuple[float, int, int]]
    guidance_status: list[tuple[float, int, int]]
    dm1: list[tuple[float, int, int]]
    commands: list[tuple[float, float, bool]]
    arrivals: dict[str, list[float]]
    buses: dict[str, dict[str, Any]]
    sim_seconds: float
    wall_seconds: float
    firmware_config: Any = None
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def rtf(self) -> float:
        """Real-time factor: simulated seconds per wall-clock second."""
        return self.sim_seconds / self.wall_seconds if self.wall_seconds > 0 else math.inf

    def trace_hash(self) -> str:
        """sha256 over the full-resolution trace (channel names and float64 bytes)."""
        h = hashlib.sha256()
        for name in sorted(self.trace):
            h.update(name.encode())
            h.update(np.ascontiguousarray(self.trace[name], dtype=np.float64).tobytes())
        return h.hexdigest()

    def first_trip(self, after: float = 0.0) -> tuple[float, int, int] | None:
        """The first broadcast state change to FAULT (3) or an exit from ENGAGED after ``after``."""
        engaged = False
        for t, state, reason in self.states:
            if state == 2:
                engaged = True
            elif t >= after and (state == 3 or (engaged and reason != 0)):
                return t, state, reason
        return None


def _message_id(codec: Codec, name: str) -> int:
    return codec.encode(name, {}, 0.0).arbitration_id


def firmware_config_for(sc: Scenario, params: Any, extra: dict | None = None) -> Any:
    """The firmware configuration of scenario ``sc`` (mode, engagement, test ramp, path,
    vehicle from the plant parameters ``params``), with ``extra`` overrides merged in."""
    wheelbase = sc.wheelbase if sc.wheelbase is not None else params["linkage.wheelbase"]
    over = firmware_overrides(sc, LocalFrame(sc.origin_lat, sc.origin_lon), wheelbase)
    if extra:
        over = deep_merge(over, extra)
    return load_firmware_config(sc.firmware_config, over)


def build(
    sc: Scenario,
    firmware_extra: dict | None = None,
    plant_phases: tuple[float, float] = (0.0, 0.0),
) -> dict[str, Any]:
    """Construct nodes, buses and the executor for scenario ``sc`` (nothing runs yet).

    ``plant_phases``: the pump shaft angle and the priority-valve limit cycle's phase at t = 0
    [rad] (:class:`plant.model.Plant`)."""
    from plant.model import Plant

    try:
        from plant.sensors import Sensors
    except ImportError:  # pragma: no cover - sensors module not installed
        Sensors = None

    params = load_params(sc.plant_params, sc.plant_overrides or None)
    wheelbase = sc.wheelbase if sc.wheelbase is not None else params["linkage.wheelbase"]
    frame = LocalFrame(sc.origin_lat, sc.origin_lon)
    FirmwareNode = _firmware_node_class()
    fw_cfg = firmware_config_for(sc, params, firmware_extra)

    plant = Plant(
        params,
        seed=sc.seed,
        engine_speed=sc.engine_speed,
        oil_temp=sc.oil_temp,
        shaft_angle=plant_phases[0],
        oscillation_phase=plant_phases[1],
    )
    sensors = (  # the record is the scenario: the sensor drift effect spans it
        Sensors(params, seed=sc.seed + 1, record_length=sc.duration)
        if Sensors is not None
        else None
    )
    vehicle = Vehicle(wheelbase=wheelbase, x=sc.start_x, y=sc.start_y, psi=sc.start_heading)
    moving = sc.speed != 0.0 or sc.mode in ("path", "guidance")
    gnss = (
        GnssReceiver(
            frame,
            noise_m=sc.gnss["noise_m"],
            velocity_noise_m_s=sc.gnss["velocity_noise_m_s"],
            seed=sc.gnss["seed"],
            antenna_offset=sc.gnss["antenna_offset_m"],
            tau=sc.gnss["tau_s"],
        )
        if moving
        else None
    )
    pnode = PlantNode(
        plant,
        vehicle,
        gnss,
        engine_speed=sc.engine_speed,
        oil_temp=sc.oil_temp,
        speed=sc.speed,
        sensors=sensors,
        seed=sc.seed + 1,
        duration=sc.duration,
        decimation=sc.record_decimation,
        daq_frames=sc.daq_frames,
    )
    fnode = FirmwareNode(fw_cfg)
    nodes: list[Any] = [pnode, fnode]
    nav = None
    if sc.mode == "guidance":
        # lazy: cantools: only a guidance run has a navigation node
        from tools.cosim.navigation import NavigationNode

        nav = NavigationNode(sc.path, frame, engage_s=0.0)
        nav.buses = ("tractor",)
        nodes.append(nav)

    tr_codec = Codec(load_database("tractor"), node=None)
    io_codec = Codec(load_database("steering_io"), node=None)
    ids = {
        "LVDT": _message_id(io_codec, "LVDT"),
        "SolenoidDrive": _message_id(io_codec, "SolenoidDrive"),
        "CutoffCommand": _message_id(io_codec, "CutoffCommand"),
    }
    for name in (
        "WheelAngleLeft",
        "WheelAngleRight",
        "VDC2",
        "EEC1",
        "GNSSPositionRapid",
        "GNSSCogSogRapid",
        "GuidanceSystemCmd",
    ):
        ids[name] = _message_id(tr_codec, name)
    # each fault's injections stage themselves (tools.cosim.faults), in schedule order
    staged = stage_faults(sc.faults, Staging("virtual", pnode, fnode, nodes=nodes))
    tr_faults: list[BusFault] = [f for bus, f in staged.wire if bus != "steering_io"]
    io_faults: list[BusFault] = [f for bus, f in staged.wire if bus == "steering_io"]
    actions = staged.actions
    if actions:
        nodes.insert(0, _FaultSchedule(actions))
    tractor = VirtualTimeBus("tractor", TRACTOR_BITRATE, tr_faults)
    steering_io = VirtualTimeBus("steering_io", STEERING_IO_BITRATE, io_faults)
    ex = VirtualTimeExecutor(nodes, [tractor, steering_io])
    # Frame arrival times are needed only to time fault detection: watch them only then.
    watch = (
        {v: k for k, v in ids.items() if k not in ("SolenoidDrive", "LVDT")} if sc.faults else {}
    )
    monitor = _StatusMonitor(watch)
    ex.add_listener("tractor", monitor)
    if sc.faults:
        ex.add_listener("steering_io", _IoWatch(ids["LVDT"], monitor.arrivals))
    return {
        "executor": ex,
        "plant_node": pnode,
        "firmware_node": fnode,
        "navigation": nav,
        "monitor": monitor,
        "buses": (tractor, steering_io),
        "firmware_config": fw_cfg,
        "params": params,
        "frame": frame,
    }


class _IoWatch:
    """Steering I/O listener: arrival times of the LVDT frames (for timeout detection times)."""

    def __init__(self, lvdt_id: int, arrivals: dict[str, list[float]]) -> None:
        self.lvdt_id = lvdt_id
        self.times = arrivals.setdefault("LVDT", [])

    def __call__(self, msg: can.Message) -> None:
        if msg.arbitration_id == self.lvdt_id and msg.dlc == 4:
            self.times.append(msg.timestamp)


def run_scenario(sc: Scenario, firmware_extra: dict | None = None) -> CosimResult:
    """Run scenario ``sc`` in virtual time to its duration; see the module docstring."""
    parts = build(sc, firmware_extra)
    ex: VirtualTimeExecutor = parts["executor"]
    t0 = time.perf_counter()
    ex.run(sc.duration)
    wall = time.perf_counter() - t0
    pnode: PlantNode = parts["plant_node"]
    fnode = parts["firmware_node"]
    mon: _StatusMonitor = parts["monitor"]
    report_fn = getattr(fnode, "report", None)
    report = report_fn() if callable(report_fn) else {}
    buses = {b.name: {"load": b.load(sc.duration), **dict(b.counters)} for b in parts["buses"]}
    return CosimResult(
        scenario=sc,
        trace=pnode.trace(),
        firmware=report if isinstance(report, dict) else {"report": report},
        states=mon.states,
        guidance_status=mon.gms,
        dm1=mon.dm1,
        commands=pnode.cmd_log,
        arrivals=mon.arrivals,
        buses=buses,
        sim_seconds=sc.duration,
        wall_seconds=wall,
        firmware_config=parts["firmware_config"],
    )
