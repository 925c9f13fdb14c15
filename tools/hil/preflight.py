"""Preflight of a real-time HIL run: can this machine, now, hold the nodes' time budget?

Before ``hil run`` (and ``hil plant`` / ``hil firmware``) starts its nodes, :func:`measure`
spends about two seconds on this machine as it is (its load, the scheduling the nodes will get):

1. the wake-up lateness of a bare 1 kHz loop (:func:`tools.hil.rt_floor.floor_loop`, about 1 s);
2. each node's own work per step (:mod:`tools.hil.realtime` ``work``: its frames' reception and
   delivery, the step, packing and sending; the firmware's slow tasks run in its ``idle``
   after the output, as in a run) over some 600 steps of a throwaway copy of the
   node, fed the frames its peer would send (synthetic, encoded by the DBC codec) through a
   private udp_multicast group on this host (:mod:`dbc.bus.wire`, the real-time I/O path; where
   multicast is not available, as in the CI VM, a datagram socket pair per bus; for a run on
   ``ehpv_shm`` buses, channels of that interface), with a
   pause between steps as in a run, so that caches are as cold as they will be.

The budget. In a run both nodes send time-triggered (:func:`tools.hil.nodes.node_timing`): the plant
is released ``budget`` (0.5 ms) before its instant ``t_k`` and the firmware's LVDT loop at
``t_k`` + 0.2 ms; each node's frames should be out before the other node's next release for the
loop to keep its virtual-time order exactly. So the plant has 0.7 ms and the firmware 0.3 ms of
wall time at time scale 1 (``hold_ms``; ``1 / scale`` times that at a slower scale). Beyond that
a frame leaves late (counted as ``tx_late``) and the other node uses the previous one for a
step: a degradation, said in one warning line (``order_holds`` False, ``order_time_scale``).

The run itself holds (``holds``) when, for each node, wake-up lateness p99 + work p99 is at most
half its period (the tail beyond p99 then still ends before the next release: no skipped
steps), and the worst wake-up of the floor stays within half the firmware's shortest sensor
timeout (the LVDT's, 5 ms, in simulated time). ``max_time_scale`` is the largest scale at which
it would, rounded down to two digits.

``check(doc, ignore)`` turns a refused budget into one line (:class:`dbc.errors.ConfigError`,
exit status 2) naming the figures and the largest scale, unless ``--ignore-preflight``.
"""

from __future__ import annotations

import math
import socket
import time
from typing import Any

import numpy as np

from dbc import Codec, load_database
from dbc.bus.wire import SocketcanWire
from dbc.errors import ConfigError
from dbc.schedule import timetable
from tools.hil.buses import bus_specs, per_run_channels
from tools.hil.nodes import (
    BUDGET_S,
    build_firmware_node,
    build_nodes,
    firmware_response_s,
    node_timing,
)
from tools.hil.realtime import RealtimeRunner, idle_before_release
from tools.hil.rt_floor import floor_loop, normal_scheduling, quantiles_ms, scheduling_for
from tools.hil.vcan_vm import in_vm

STEPS = 600
PAUSE_S = 0.4e-3  # between steps: a run sleeps the rest of each period
FLOOR_S = 1.0
HOLD_FRACTION = 0.5  # of the period: wake-up p99 + work p99 of each node at most this


def hold_times(fnode: Any) -> dict[str, float]:
    """Wall s each node has from its release to the other's next release, at scale 1."""
    period = float(fnode.period)
    t = node_timing("firmware", fnode)
    fw_release = float(fnode.offset) + t.tx_phase_s - t.budget_s  # after t_k
    plant_hold = BUDGET_S["plant"] + fw_release
    return {"plant": plant_hold, "firmware": period - plant_hold}


def _peer_frames(role: str, sc: Any) -> Any:
    """A function ``k -> frames`` of what the other node sends at step ``k`` (synthetic values,
    on the message schedule of :mod:`dbc.schedule`)."""
    if role == "plant":  # the firmware's commands: a moving drive, the valve open
        io = Codec(load_database("steering_io"), node="SteeringController")
        fw_table = timetable(("SolenoidDrive", "CutoffCommand"), 1e-3)

        def fw(k: int) -> list:
            t = k * 1e-3
            due = fw_table[k % len(fw_table)]
            out = [io.encode("SolenoidDrive", {"Drive": 0.3 * math.sin(6.0 * t)}, t)]
            if "CutoffCommand" in due:
                out.append(io.encode("CutoffCommand", {"CutoffOpen": 1, "OnOffSolenoid": 1}, t))
            return out

        return fw
    io = Codec(load_database("steering_io"), node="ValveIO")
    tr = Codec(load_database("tractor"), node=None)
    sent = ("LVDT", "WheelAngleLeft", "WheelAngleRight", "VDC2", "EEC1", "WBSD")
    plant_table = timetable(sent, 1e-3)

    def plant(k: int) -> list:
        t = k * 1e-3
        a = 0.01 * math.sin(2.0 * t)
        signals = {
            "LVDT": (io, {"SpoolPosition": 0.0, "LvdtFault": 0}),
            "WheelAngleLeft": (tr, {"WheelAngle": a, "SensorStatus": 0}),
            "WheelAngleRight": (tr, {"WheelAngle": a, "SensorStatus": 0}),
            "VDC2": (tr, {"SteeringWheelAngle": 0.0, "YawRate": 0.0}),
            "EEC1": (tr, {"EngineSpeed": sc.engine_speed}),
            "WBSD": (tr, {"WheelBasedSpeed": 0.0, "MachineDirection": 1}),
        }
        out = []
        for name in plant_table[k % len(plant_table)]:
            codec, sig = signals[name]
            out.append(codec.encode(name, sig, t))
        return out

    return plant


def _node(role: str, sc: Any) -> Any:
    if role == "plant":  # its first steps load the compiled kernels: left out of the figures
        return build_nodes(sc)["plant_node"]
    return build_firmware_node(sc)


def step_work(
    role: str, sc: Any, steps: int = STEPS, interface: str = "udp_multicast"
) -> tuple[np.ndarray, Any]:
    """Wall s of a throwaway ``role`` node's own work in each of ``steps`` steps, and the
    node; on ``interface`` (``udp_multicast`` or ``ehpv_shm``, channels of its own)."""
    node = _node(role, sc)
    peer = _peer_frames(role, sc)
    try:
        specs = per_run_channels(bus_specs(interface))
        buses = {n: s.open() for n, s in specs.items()}
        pbuses = {n: s.open() for n, s in specs.items()}
    except ConfigError:  # no multicast here (a VM without a network): a socket pair per bus
        buses, pbuses = _socket_pairs()
    try:
        mine = RealtimeRunner(node, buses)
        other = RealtimeRunner(_Null(node.period), pbuses)
        for r in (mine, other):
            for n, b in r.buses.items():
                if isinstance(b, _PairBus):
                    r._wires[n] = SocketcanWire(b, n)
            if r.sort_buses():  # read as in a run: select set, looked at (ehpv_shm)
                raise ConfigError(f"preflight: {interface} buses need a notifier thread")
        other.start_clock()  # this node's clock is set at each of its steps (below)
        pc = time.perf_counter
        out = np.zeros(steps)
        offset = float(getattr(node, "offset", 0.0) or 0.0)
        release = offset - firmware_response_s(node)  # 0 for a node without an MCU
        for k in range(steps):
            for m in peer(k):
                item = other._prepare(m)
                if item is not None:
                    other._emit(item)
            time.sleep(PAUSE_S)
            mine.start_clock(k * node.period + offset)  # at its own pace: now is this step's
            # as a run: what came is delivered, the slow tasks' jobs due run in the wait, and
            # the reception belongs to the step's work (idle apart)
            r0 = pc()
            mine._poll(0.0)
            rx = pc() - r0
            idle_before_release(node, k * node.period + release)
            a = pc() - rx
            mine._poll(0.0)
            frames = node.step(k * node.period + offset)
            items = [it for it in map(mine._prepare, frames or ()) if it is not None]
            for it in items:
                mine._emit(it)
            out[k] = pc() - a
            other._poll(0.0)  # the peer drains what this node sent
        return out[steps // 10 :], node  # the first steps load code and caches once
    finally:
        for b in (*buses.values(), *pbuses.values()):
            b.shutdown()


class _PairBus:
    """One end of a datagram socket pair, standing for a bus where multicast is not available:
    the frames cross as Linux ``can_frame`` structs (:class:`dbc.bus.wire.SocketcanWire`), with the
    same system calls per frame as on SocketCAN."""

    def __init__(self, sock: socket.socket) -> None:
        self.socket = sock

    def fileno(self) -> int:
        return self.socket.fileno()

    def shutdown(self) -> None:
        self.socket.close()


def _socket_pairs() -> tuple[dict[str, _PairBus], dict[str, _PairBus]]:
    mine, peer = {}, {}
    for n in ("tractor", "steering_io"):
        a, b = socket.socketpair(socket.AF_UNIX, socket.SOCK_DGRAM)
        mine[n], peer[n] = _PairBus(a), _PairBus(b)
    return mine, peer


class _Null:
    """A node that sends nothing (the preflight's stand-in for the peer's runner)."""

    name = "peer"

    def __init__(self, period: float) -> None:
        self.period = period

    def step(self, t: float) -> list:
        return []

    def receive(self, msg: Any, t: float) -> None:
        return None


def measure(
    sc: Any,
    roles: tuple[str, ...] = ("plant", "firmware"),
    *,
    time_scale: float = 1.0,
    rt_priority: int = -1,
    keep_scheduling: bool = False,
    interface: str = "udp_multicast",
) -> dict[str, Any]:
    """Measure this machine for ``roles`` (module docstring) on the run's host transport
    ``interface``; the preflight document."""
    t_start = time.monotonic()
    sched = scheduling_for(rt_priority, mlock=False)
    try:
        floor = floor_loop(FLOOR_S, scheduling=sched["policy"], cpu_idle=sched["cpu_idle"])
        measured = {r: step_work(r, sc, interface=interface) for r in roles}
    finally:
        if not keep_scheduling:
            normal_scheduling()

    work = {r: w for r, (w, _) in measured.items()}
    fnode = measured["firmware"][1] if "firmware" in measured else build_firmware_node(sc)
    hold = hold_times(fnode)
    lat = floor.lateness_ms
    lat99 = (lat["p99"] or 0.0) * 1e-3
    lat_max = (lat["max"] or 0.0) * 1e-3
    lvdt_timeout = float(fnode.cfg.cutoff_logic.lvdt_timeout_s)
    nodes = {}
    scales: list[float] = []
    order: list[float] = []
    period = float(fnode.period)
    for r, w in work.items():
        q = quantiles_ms(w)
        need = lat99 + float(np.percentile(w, 99))
        run_r = HOLD_FRACTION * period / need if need > 0 else math.inf
        order_r = hold[r] / need if need > 0 else math.inf
        scales.append(run_r)
        order.append(order_r)
        nodes[r] = {
            "work_ms": q,
            "need_ms": round(need * 1e3, 4),
            "limit_ms": round(HOLD_FRACTION * period / time_scale * 1e3, 4),
            "hold_ms": round(hold[r] / time_scale * 1e3, 4),
            "max_time_scale": _round_down(run_r),
            "order_time_scale": _round_down(order_r),
        }
    # the worst wake-up must stay within half the LVDT timeout (simulated s = wall s * scale)
    if lat_max > 0:
        scales.append(0.5 * lvdt_timeout / lat_max)
    max_scale = _round_down(min(scales)) if scales else math.inf
    order_scale = _round_down(min([*order, max_scale]))
    return {
        "time_scale": time_scale,
        "holds": time_scale <= max_scale,
        "max_time_scale": max_scale,
        "order_holds": time_scale <= order_scale,
        "order_time_scale": order_scale,
        "scheduling": sched["policy"],
        "cpu_idle": sched["cpu_idle"],
        "transport": interface,
        "wakeup_lateness_ms": lat,
        "floor_interval_dev_pct_p99": floor.interval_dev_pct_p99,
        "nodes": nodes,
        "lvdt_timeout_ms": lvdt_timeout * 1e3,
        "in_vm": in_vm(),
        "seconds": round(time.monotonic() - t_start, 2),
    }


def _round_down(x: float) -> float:
    """``x`` rounded down to two significant digits (inf stays inf)."""
    if not math.isfinite(x) or x <= 0:
        return x
    e = math.floor(math.log10(x)) - 1
    return round(math.floor(x / 10.0**e) * 10.0**e, max(0, -e))


def _figures(doc: dict[str, Any], key: str) -> str:
    parts = []
    for r, n in doc["nodes"].items():
        parts.append(
            f"{r} step work p99 {n['work_ms']['p99']:.3f} ms + wake-up p99 "
            f"{doc['wakeup_lateness_ms']['p99']:.3f} ms = {n['need_ms']:.3f} ms of "
            f"{n[key]:.3f} ms"
        )
    return "; ".join(parts)


def refusal(doc: dict[str, Any]) -> str:
    """The one line that says why the run cannot be held, figures included."""
    lat_max = doc["wakeup_lateness_ms"]["max"]
    return (
        f"this machine cannot hold time scale {doc['time_scale']:g} now "
        f"({doc['scheduling']}): {_figures(doc, 'limit_ms')}; worst wake-up {lat_max:.2f} ms "
        f"(LVDT timeout {doc['lvdt_timeout_ms']:g} ms); largest time scale that holds: "
        f"{doc['max_time_scale']:g} (--time-scale {doc['max_time_scale']:g}, or --ignore-preflight)"
    )


def warning(doc: dict[str, Any]) -> str | None:
    """One line when the run holds but some outputs will leave late, else None."""
    if doc["order_holds"] or not doc["holds"]:
        return None
    return (
        f"ehpv: warning: at time scale {doc['time_scale']:g} some frames will leave after the "
        f"other node's release ({_figures(doc, 'hold_ms')}); exact order up to time scale "
        f"{doc['order_time_scale']:g}"
    )


def check(doc: dict[str, Any], ignore: bool) -> None:
    """:class:`ConfigError` with :func:`refusal` when the run cannot be held and not
    ``ignore`` (``--ignore-preflight``)."""
    if not doc["holds"] and not ignore:
        raise ConfigError(refusal(doc))
