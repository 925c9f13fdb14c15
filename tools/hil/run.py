"""``ehpv hil plant|firmware|run``: the plant and the firmware as real-time processes on CAN.

Each node runs in its own process under :class:`tools.hil.realtime.RealtimeRunner` on two python-can
buses: ``tractor`` (ISO 11783 / J1939, 250 kbit/s) and ``steering_io`` (1 Mbit/s). The nodes are
built exactly as the virtual-time co-simulation builds them (:func:`tools.cosim.engine.build`) from
the same scenario, so a real-time run and a virtual-time run of one scenario are comparable.

Interfaces, channels and the ``--config`` file: :mod:`tools.hil.buses`. Options on the command
line win over the file. On anything but a simulation bus (``virtual``, ``udp_multicast``,
SocketCAN ``vcan*``) the node listens only and says so, unless ``--allow-transmit``; on a
shared J1939 bus it then first claims its source address (:mod:`dbc.address_claim`, ISO 11783-5).

``hil run`` starts both nodes as separate processes with one start epoch and one time scale,
waits for them, and prints (``--json``) ``{"lateness_ms": {"p50", "p99", "max"}, "overruns",
"skipped", "tx_late", "drift_ms", "period_dev_pct_p99": {message: %}, "result": {...},
"nodes": {...}}`` where the timing figures are the worse of the two nodes (counts: the sum) and
``result`` holds the manoeuvre's figures from the plant's trace (final front-axle angle, maximum
and mean hydraulic power, paper Eq. 1). Each message's period figure is taken at its receiver,
from the interface's reception time stamps (see :mod:`tools.hil.realtime`).

Timing (:func:`tools.hil.nodes.node_timing`): both nodes send time-triggered. The plant computes
each step in the 0.5 ms before its instant and sends at it; the firmware computes from its LVDT
loop's release and sends 0.25 ms later. That keeps the order of the loop as in virtual time (sensor
frame before the loop's release, drive before the plant's next step) and makes the 1 ms
frames' spacing independent of how long a step computes. Scheduling: by default each node
takes the best policy the machine grants (:func:`tools.hil.rt_floor.best_scheduling`: SCHED_FIFO
and ``mlockall`` where permitted, else a short EEVDF slice; the report's ``scheduling`` says
which); ``--rt-priority N`` asks for SCHED_FIFO at N, ``--rt-priority 0`` for plain
SCHED_OTHER. ``--pin`` (``hil run``) or ``--cpu`` (one node) pins a node to a CPU.
``--timeline`` writes every step's timing and every frame's reception stamp for analysis.

Faults: a scenario's ``[[fault]]`` schedule is staged in the nodes at its simulated times
(:func:`realtime_faults`): plant faults in the plant process, the watchdog hang in the firmware
process, sensor timeouts, checksum failures and bus-off on the frames each node sends. A fault
that needs another node (stale guidance, RX overflow) is refused with a :class:`ConfigError`.

SIGINT/SIGTERM: the firmware commands the safe state (cut-off closed, spool neutral), sends its
final status and exits; every node closes its frame log, so the log stays valid.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import math
import os
import resource
import select
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import can
import click
import numpy as np

from dbc.bus.virtual_time import corrupted
from dbc.errors import ConfigError, SignalError
from tools import interrupts
from tools.cosim.faults import KINDS, Staging, stage_faults
from tools.cosim.ramp import ramp_metrics
from tools.data.outputs import atomic_path, check_file, check_folder, write_with
from tools.hil import preflight
from tools.hil.buses import (
    BUS_NAMES,
    BusSpec,
    bus_flag,
    listen_only_notice,
    per_run_channels,
    transmit_policy,
)
from tools.hil.nodes import (
    build_firmware_node,
    build_nodes,
    load_hil_scenario,
    node_timing,
)
from tools.hil.realtime import TIMELINE_COLUMNS, RealtimeReport, RealtimeRunner, pin_to_cpu
from tools.hil.rt_floor import scheduling_for
from tools.hil.vcan_vm import in_vm

DEFAULT_SCENARIO = "paper_1400_021_left"


def warm_up_plant(sc: Any) -> None:
    """Build a throwaway plant and step it through one 10 ms cycle, before the run.

    The first ``Plant.advance`` of a process loads the compiled kernels and fills their caches
    (10-25 ms here), and so does the first step that takes the compiled millisecond
    (:mod:`plant.node_step`, with each kind of sensor reading): in the run either would
    skip a dozen deadlines. Built again afterwards, the run's plant starts from the scenario's
    own initial state. The command frames' lane (:mod:`tools.hil.lane`) loads its kernel here
    too: in the run it would load after the shared start, and on a cold cache (a fresh install,
    a changed kernel) its compilation took the run's first 0.75 s (745 skipped plant steps).
    """
    from dbc.bus import shm_lane  # numba: the plant's process has it already

    shm_lane.warm_up()
    node = build_nodes(sc)["plant_node"]
    for k in range(11):  # every step of the 10 ms cycle of frames, the Python path's and the other
        node.step(k * node.period)


def check_realtime_faults(sc: Any) -> None:
    """:class:`ConfigError` for a scenario with a fault the real-time HIL cannot inject."""
    for f in sc.faults:
        why = KINDS[f.kind].realtime_refused  # it would need another node
        if why is not None:
            raise ConfigError(
                f"{sc.source}: fault {f.kind!r} at {f.at_s} s {why}; run this scenario in "
                f"virtual time (ehpv run)"
            )


def realtime_faults(
    sc: Any, role: str, inner: Any
) -> tuple[list[tuple[float, int, Callable[[], None]]], list[Any]]:
    """The scenario's faults as this node's share: (timed actions, faults on its sent frames).

    As :func:`tools.cosim.engine.build` stages them in virtual time: plant faults are switched by
    :meth:`PlantNode.set_fault` at their simulated times (a frozen counter for an end-to-end
    counter failure); the firmware's watchdog fault hangs its main loop; bus faults (a sensor
    timeout drops the message's frames, an end-to-end checksum failure corrupts them, bus-off
    drops every frame of that bus) act on the frames each node puts on the wire, which is the
    same as on the bus when every frame has one sender.
    """
    check_realtime_faults(sc)
    # each fault's injections stage themselves (tools.cosim.faults), in schedule order
    st = Staging(
        "realtime",
        inner if role == "plant" else None,
        inner if role == "firmware" else None,
    )
    stage_faults(sc.faults, st)
    actions, wire = st.actions, st.wire
    return sorted(actions, key=lambda x: (x[0], x[1])), wire


class FaultInjectingNode:
    """A node with the scenario's faults: timed actions before each step, faults on its frames.

    ``injected`` counts what happened: ``actions`` run, frames ``dropped`` / ``corrupted``.
    """

    def __init__(self, node: Any, actions: list, wire: list) -> None:
        self.inner = node
        self.name = node.name
        self.period = node.period
        self.offset = getattr(node, "offset", 0.0)
        self.buses = getattr(node, "buses", BUS_NAMES)
        self._actions = list(actions)
        self._wire = list(wire)
        self.injected = {"actions": 0, "dropped": 0, "corrupted": 0}

    def __getattr__(self, item: str) -> Any:  # codecs, reports, hooks of the wrapped node
        return getattr(self.__dict__["inner"], item)

    def receive(self, msg: can.Message, t: float) -> None:
        self.inner.receive(msg, t)

    def step(self, t: float) -> list[can.Message]:
        acts = self._actions
        while acts and acts[0][0] <= t + 1e-12:
            acts.pop(0)[2]()
            self.injected["actions"] += 1
        frames = self.inner.step(t)
        if not self._wire or not frames:
            return frames
        out = []
        for msg in frames:
            for bus, fault in self._wire:
                if msg.channel != bus or not fault.hits(msg, None, t):
                    continue
                if fault.kind == "corrupt":
                    msg = corrupted(msg, (fault,), msg.timestamp, msg.channel, is_rx=False)
                    self.injected["corrupted"] += 1
                else:  # drop, bus_off
                    msg = None
                    self.injected["dropped"] += 1
                    break
            if msg is not None:
                out.append(msg)
        return out


def firmware_safe_state(fnode: Any) -> Callable[[float], list[can.Message]]:
    """The firmware's stop hook: safe state (cut-off closed, drive 0) and its final status.

    The state machine leaves ENGAGED/READY for OFF with the operator-disengage reason (a FAULT
    stays FAULT), as when the operator switches the system off; then the cut-off command, the
    neutral solenoid drive and spool set-point, and the final status broadcast go out.
    """

    def stop(t: float) -> list[can.Message]:
        return fnode.shutdown(t)

    return stop


def ramp_result(sc: Any, trace: dict[str, np.ndarray]) -> dict[str, float]:
    """Manoeuvre figures from a plant trace: final angle, max/mean power (paper Eq. 1)."""
    t = trace["t"]
    if t.size < 10:
        return {"samples": int(t.size)}
    ang = trace["front_axle_angle"]
    hold = t >= t[-1] - 0.2
    res: dict[str, float] = {
        "final_angle_deg": round(math.degrees(float(np.mean(ang[hold]))), 4),
        "max_power_w": round(float(np.max(trace["hydraulic_power"])), 3),
        "mean_power_w": round(float(np.mean(trace["hydraulic_power"])), 3),
        "sim_s": round(float(t[-1]), 4),
        "samples": int(t.size),
    }
    if getattr(sc, "ramp", None) is not None:
        with contextlib.suppress(Exception):
            m = ramp_metrics(sc, trace)
            res["mean_power_w"] = round(m["mean_power_ramp_w"], 3)  # over the commanded ramp
            res["angle_error_deg"] = round(m["angle_error_deg"], 4)
            res["rate_achieved_rad_s"] = round(m["rate_achieved_rad_s"], 5)
    return res


def virtual_result(sc: Any) -> dict[str, float]:
    """The same figures from the virtual-time run of ``sc`` (the reference)."""
    # lazy: the closed loop loads the numba plant, the firmware and python-can
    from tools.cosim.engine import run_scenario

    return ramp_result(sc, run_scenario(sc).trace)


# ---------------------------------------------------------------------------- one node
NPZ = (".npz",)  # --trace and --timeline: NumPy archives


def check_node_outputs(
    log_path: Path | None,
    trace_path: Path | None,
    timeline_path: Path | None,
    stats_path: Path | None,
    force: bool,
) -> None:
    """Every file a node will write, checked by :mod:`tools.data.outputs` before it starts: a
    new file (an existing one only with ``force``) in a writable folder, of a known suffix."""
    # lazy: python-can: loaded only when a frame log is read or written
    from tools.data.can_log import check_log_file

    if log_path is not None:
        check_log_file(log_path, force)
    if trace_path is not None:
        check_file(trace_path, force, "trace file", NPZ)
    if timeline_path is not None:
        check_file(timeline_path, force, "timeline file", NPZ)
    if stats_path is not None:
        check_file(stats_path, force, "stats file")


def check_run_outputs(
    log_dir: Path | None,
    timeline_dir: Path | None,
    log_roles: tuple[str, ...] = ("plant", "firmware"),
    force: bool = False,
) -> tuple[dict[str, Path | None], dict[str, Path | None]]:
    """The logs and timelines of ``hil run`` per node, checked by :mod:`tools.data.outputs`: the
    folders writable (they may hold other files, or be made), ``plant.log`` etc. new unless
    ``force``."""
    roles = ("plant", "firmware")
    logs = {r: log_dir / f"{r}.log" if log_dir and r in log_roles else None for r in roles}
    lines = {r: timeline_dir / f"{r}.npz" if timeline_dir else None for r in roles}
    for d, what in ((log_dir, "log folder"), (timeline_dir, "timeline folder")):
        if d:
            check_folder(d, True, what)
    for r in roles:
        check_node_outputs(
            logs[r] if log_dir and log_dir.is_dir() else None,
            None,
            lines[r] if timeline_dir and timeline_dir.is_dir() else None,
            None,
            force,
        )
    return logs, lines


def save_npz(path: Path, force: bool, what: str, **arrays: Any) -> None:
    """``np.savez_compressed`` by :mod:`tools.data.outputs` (into an open file: given a name,
    numpy would append ``.npz`` to the temporary one)."""

    def write(tmp: Path) -> None:
        with open(tmp, "wb") as f:
            np.savez_compressed(f, **arrays)

    write_with(path, write, force, what)


def run_node_process(
    role: str,
    scenario: str,
    specs: dict[str, BusSpec],
    *,
    duration: float | None,
    time_scale: float,
    allow_transmit: bool,
    start_at: float | None,
    log_path: Path | None,
    trace_path: Path | None = None,
    rt_priority: int = -1,
    spin_s: float | None = None,
    budget_s: float | None = None,
    cpu: int | None = None,
    mlock: bool | None = None,
    timeline_path: Path | None = None,
    claim: bool | None = None,
    pin_if_fifo: bool = False,
    preflight: bool = False,
    ignore_preflight: bool = False,
    force: bool = False,
) -> dict[str, Any]:
    """Run the plant or the firmware in this process; its report as a dict.

    ``preflight``: measure this machine first (:mod:`tools.hil.preflight`) and refuse with one
    line when it cannot hold ``time_scale``, unless ``ignore_preflight``. The log, the trace
    and the timeline follow :mod:`tools.data.outputs`: checked before anything starts, an existing
    file refused unless ``force``, written to a temporary file in the target's folder and
    renamed into place (the log also when the run failed or was interrupted: what was
    recorded is kept)."""
    from tools.data.can_log import open_writer  # exact ASC times, bus names kept

    check_node_outputs(log_path, trace_path, timeline_path, None, force)
    sc = load_hil_scenario(scenario, duration)
    check_realtime_faults(sc)
    pre = None
    if preflight:
        pre = run_preflight(
            sc, (role,), time_scale, rt_priority, ignore_preflight, _host_transport(specs)
        )
    if role == "plant":
        warm_up_plant(sc)
        inner = build_nodes(sc)["plant_node"]
        node = inner
    else:
        inner = node = build_firmware_node(sc)
    injector = None
    if sc.faults:
        actions, wire = realtime_faults(sc, role, inner)
        if actions or wire:
            injector = node = FaultInjectingNode(node, actions, wire)
    transmit = transmit_policy(specs, allow_transmit)
    notice = listen_only_notice(specs, transmit)
    if notice:
        click.echo(notice, err=True)
    # On a shared J1939 bus (or with --claim on any) the firmware first claims its source
    # address (ISO 11783-5); its J1939 layer, which every frame and the stop hook pass, keeps
    # it from sending from an address it does not hold.
    do_claim = (not specs["tractor"].simulation) if claim is None else claim
    layer = getattr(inner, "j1939", None) if role == "firmware" else None
    if layer is not None and do_claim and transmit["tractor"]:
        layer.set_claim(True)
    timing = node_timing(role, inner, budget_s, spin_s)
    if mlock is None:
        # In the emulated VM mlockall faults in every mapped page of every library over 9p:
        # minutes of start-up, for no timing benefit there (the guest is for function).
        mlock = None if not in_vm() else False
    sched = scheduling_for(rt_priority, mlock)
    fifo = sched["policy"].startswith("SCHED_FIFO")
    pinned = pin_to_cpu(cpu if (fifo or not pin_if_fifo) else None)
    with contextlib.ExitStack() as keep:
        buses = {n: s.open() for n, s in specs.items()}
        log = None
        try:
            if log_path is not None:
                tmp = atomic_path(log_path, force, "log file", keep_partial=True)
                # a node's log: frames both ways, each marked received or sent
                log = open_writer(keep.enter_context(tmp), target=log_path, direction=True)
            udp = any(s.interface == "udp_multicast" for s in specs.values())
            runner = RealtimeRunner(
                node,
                buses,
                time_scale=time_scale,
                transmit=transmit,
                start_at=start_at,
                log=log,
                filter_own=udp,
                on_stop=firmware_safe_state(inner) if role == "firmware" else None,
                spin_s=timing.spin_s,
                budget_s=timing.budget_s,
                tx_phase_s=timing.tx_phase_s,
                # vcan, ehpv_shm, udp_multicast carry a frame in no time: the CAN bus each
                # stands for takes its transmission time (a real bus's stamps have it)
                wire_bitrates={n: s.bitrate for n, s in specs.items() if s.simulation},
            )
            runner.install_signal_handlers()
            if start_at is not None and start_at < 0:
                # Handshake with ``hil run``: say ready, then read the shared start epoch.
                sys.stdout.write("ehpv-ready\n")
                sys.stdout.flush()
                line = sys.stdin.readline()
                try:
                    runner.start_at = float(line)
                except ValueError:
                    raise ConfigError(
                        f"--start-at -1: expected an epoch on stdin, got {line!r}"
                    ) from None
            ru0 = resource.getrusage(resource.RUSAGE_SELF)
            rep: RealtimeReport = runner.run(sc.duration)
            ru1 = resource.getrusage(resource.RUSAGE_SELF)
        finally:
            if log is not None:
                with contextlib.suppress(Exception):
                    log.stop()
            for b in buses.values():
                with contextlib.suppress(Exception):
                    b.shutdown()
    out = rep.as_dict()
    out["role"] = role
    out["scenario"] = sc.name
    if pre is not None:
        out["preflight"] = pre
    out["scheduling"] = sched["policy"]
    out["scheduling_refused"] = sched.get("refused", [])
    out["cpu_idle"] = sched["cpu_idle"]
    if sc.faults:
        out["faults"] = {
            "scheduled": [{"kind": f.kind, "at_s": f.at_s, **f.args} for f in sc.faults],
            "injected": injector.injected if injector is not None else {},
        }
    out["cpu"] = pinned
    out["memory"] = sched["memory"]
    cpu_s = (ru1.ru_utime - ru0.ru_utime) + (ru1.ru_stime - ru0.ru_stime)
    out["cpu_pct"] = round(100.0 * cpu_s / rep.wall_s, 1) if rep.wall_s > 0 else None
    out["spin_s"] = timing.spin_s
    if timeline_path is not None:
        save_npz(
            timeline_path,
            force,
            "timeline file",
            timeline=runner.timeline,
            columns=np.array(TIMELINE_COLUMNS),
            epoch=rep.extra["epoch"],
            **{f"rx_{n}": np.asarray(st) for n, st in runner.periods.stamps.items()},
        )
    out["buses"] = {n: dataclasses.asdict(s) for n, s in specs.items()}
    if layer is not None:
        out["address_claim"] = layer.report()
    if role == "plant":
        out["schedule_realigned"] = getattr(inner, "realigned", 0)
        trace = inner.trace()
        out["result"] = ramp_result(sc, trace)
        out["codec_rejections"] = {
            bus: dict(getattr(inner, attr).rejections)
            for bus, attr in (("steering_io", "_io"), ("tractor", "_tr"))
            if hasattr(inner, attr)
        }
        if trace_path is not None:
            save_npz(trace_path, force, "trace file", **trace)
    else:
        fw = inner.report() if hasattr(inner, "report") else {}
        out["firmware"] = {
            "state": int(inner.state),
            "safe_events": [(round(t, 4), s) for t, s in inner.safe_events],
            "history": fw.get("history", []),
            "fault": fw.get("fault"),
            "exit_reason": fw.get("exit_reason"),
            "can": fw.get("can", {}),
            "e2e_errors": fw.get("e2e_errors"),
            "deadline_misses": fw.get("deadline_misses"),
            "defects": fw.get("defects", []),  # e.g. a value clamped to its DBC range
        }
    return _jsonable(out)


def _host_transport(specs: dict[str, Any]) -> str:
    """The host transport the preflight measures the nodes' work on: ``ehpv_shm`` when every
    bus of the run is one, else ``udp_multicast`` (:mod:`tools.hil.preflight`)."""
    shm = all(s.interface == "ehpv_shm" for s in specs.values())
    return "ehpv_shm" if shm else "udp_multicast"


def run_preflight(
    sc: Any,
    roles: tuple[str, ...],
    time_scale: float,
    rt_priority: int,
    ignore: bool,
    interface: str = "udp_multicast",
) -> dict[str, Any]:
    """:func:`tools.hil.preflight.measure` for ``roles``; refuses (ConfigError) or warns on stderr
    (``ignore``: ``--ignore-preflight``, a refusal becomes a warning)."""
    doc = preflight.measure(
        sc, roles, time_scale=time_scale, rt_priority=rt_priority, interface=interface
    )
    preflight.check(doc, ignore)
    note = preflight.warning(doc) if doc["holds"] else None
    if not doc["holds"]:
        note = "ehpv: warning: --ignore-preflight: " + preflight.refusal(doc)
    if note:
        click.echo(note, err=True)
    return doc


def _jsonable(x: Any) -> Any:
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.integer | np.floating):
        return x.item()
    if isinstance(x, float) and not math.isfinite(x):
        return None
    if isinstance(x, int | float | str | bool) or x is None:
        return x
    return str(x)


# ---------------------------------------------------------------------------- two nodes
def summarise(plant: dict[str, Any], firmware: dict[str, Any]) -> dict[str, Any]:
    """The ``hil run --json`` document from the two nodes' reports (worse of the two)."""
    nodes = {"plant": plant, "firmware": firmware}
    lat = {
        q: max(
            (n["lateness_ms"][q] for n in nodes.values() if n["lateness_ms"][q] is not None),
            default=None,
        )
        for q in ("p50", "p99", "max")
    }
    dev: dict[str, float] = {}
    for n in nodes.values():
        for k, v in n["period_dev_pct_p99"].items():
            dev[k] = max(dev.get(k, 0.0), v)
    drifts = [abs(n["drift_ms"]) for n in nodes.values() if n["drift_ms"] is not None]
    return {
        "lateness_ms": lat,
        "overruns": int(sum(n["overruns"] for n in nodes.values())),
        "skipped": int(sum(n.get("skipped", 0) for n in nodes.values())),
        "tx_late": int(sum(n.get("tx_late", 0) for n in nodes.values())),
        "drift_ms": max(drifts) if drifts else None,
        "period_dev_pct_p99": dict(sorted(dev.items())),
        "result": {**plant.get("result", {}), "firmware": firmware.get("firmware", {})},
        "faults": {k: n["faults"] for k, n in nodes.items() if "faults" in n},
        "time_scale": plant["time_scale"],
        "nodes": {
            k: {kk: v for kk, v in n.items() if kk not in ("result", "firmware")}
            for k, n in nodes.items()
        },
    }


def _node_argv(
    role: str,
    common: list[str],
    stats: Path,
    log: Path | None,
    cpu: int | None = None,
    timeline: Path | None = None,
    pin_if_fifo: bool = False,
    trace: Path | None = None,
) -> list[str]:
    argv = [sys.executable, "-m", "tools", "hil", role, *common, "--stats", str(stats)]
    if log is not None:
        argv += ["--log", str(log)]
    if trace is not None:
        argv += ["--trace", str(trace)]
    if cpu is not None:
        argv += ["--cpu", str(cpu)]
        if pin_if_fifo:
            argv.append("--pin-if-fifo")
    if timeline is not None:
        argv += ["--timeline", str(timeline)]
    return argv


def node_cpus(pin: bool | None) -> dict[str, int | None]:
    """CPUs for the plant and the firmware with ``--pin`` (or by default, None): the first two
    this process may use.

    Pinned apart, two SCHED_FIFO nodes never share a CPU: on one CPU, their wake-ups plus the
    time-triggered waits (about 90 % of it on a slow machine) run into the kernel's real-time
    throttling (``sched_rt_runtime_us``, 95 %), which freezes both for tens of ms."""
    if not pin:
        return {"plant": None, "firmware": None}
    try:
        cpus = sorted(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return {"plant": None, "firmware": None}
    if len(cpus) < 2:
        return {"plant": None, "firmware": None}
    return {"plant": cpus[0], "firmware": cpus[1]}


def run_hil(
    scenario: str,
    specs: dict[str, BusSpec],
    *,
    duration: float | None,
    time_scale: float,
    allow_transmit: bool = False,
    log_dir: Path | None = None,
    rt_priority: int = -1,
    spin_s: float | None = None,
    budget_s: float | None = None,
    pin: bool | None = None,
    mlock: bool | None = None,
    timeline_dir: Path | None = None,
    startup_s: float | None = None,
    log_roles: tuple[str, ...] = ("plant", "firmware"),
    on_start: Callable[[float], None] | None = None,
    announce: Callable[[dict[str, BusSpec]], None] | None = None,
    preflight: bool = False,
    ignore_preflight: bool = False,
    force: bool = False,
    claim: bool | None = None,
    trace_path: Path | None = None,
) -> dict[str, Any]:
    """Start plant and firmware as processes on one epoch, wait, return the summary.

    ``trace_path``: the plant's 1 kHz trace (``.npz``, :data:`plant.can_node.TRACE_CHANNELS`
    in SI units), the one ``result`` is computed from: to set beside the virtual-time run's.

    The logs in ``log_dir`` and the timelines in ``timeline_dir`` follow :mod:`tools.data.outputs`:
    all checked before any node starts, an existing ``plant.log``, ``firmware.log``,
    ``plant.npz`` or ``firmware.npz`` refused unless ``force``; each node writes a temporary
    file there, renamed into place when the run ends (a log also when the run failed or was
    interrupted: what was recorded is kept). SIGINT and SIGTERM are passed on to both nodes as
    they came; a run they stopped is reported as stopped by that signal
    (:class:`dbc.errors.SignalError` if a node could not finish its report).

    ``announce`` gets the buses as they will be used (the per-run groups and ports) before
    the nodes start, so a monitor or a logger can join the run. ``preflight``: measure this
    machine for both nodes first (:mod:`tools.hil.preflight`; the figures go into the document as
    ``preflight``) and refuse with one line when it cannot hold ``time_scale``, unless
    ``ignore_preflight``."""
    roles = ("plant", "firmware")
    logs, lines = check_run_outputs(log_dir, timeline_dir, log_roles, force)
    check_node_outputs(None, trace_path, None, None, force)
    sc = load_hil_scenario(scenario, duration)
    check_realtime_faults(sc)
    pre = None
    if preflight:
        pre = run_preflight(
            sc, roles, time_scale, rt_priority, ignore_preflight, _host_transport(specs)
        )
    common = ["--scenario", scenario, "--duration", repr(sc.duration), "--skip-preflight"]
    if force:  # checked above; the nodes write them by the same policy
        common.append("--force")
    common += ["--time-scale", repr(time_scale), "--rt-priority", str(rt_priority)]
    if spin_s is not None:
        common += ["--spin", repr(spin_s)]
    if budget_s is not None:
        common += ["--budget", repr(budget_s)]
    if mlock is not None:
        common.append("--mlock" if mlock else "--no-mlock")
    specs = per_run_channels(specs)
    if announce is not None:
        announce(specs)
    for name, s in specs.items():
        common += [f"--{bus_flag(name)}-channel", s.channel]
        if s.port is not None:
            common += [f"--{bus_flag(name)}-port", str(s.port)]
    ifaces = {s.interface for s in specs.values()}
    if len(ifaces) == 1:
        common += ["--interface", ifaces.pop()]
    else:
        raise ConfigError(
            "hil run: both buses need the same interface here (use hil plant/firmware)"
        )
    if allow_transmit:
        common.append("--allow-transmit")
    if claim is not None:
        common.append("--claim" if claim else "--no-claim")
    # Both processes import and build for a few seconds (far longer in the emulated VM):
    # start them at one epoch after that, so they share one simulated clock from t = 0.

    startup = startup_s if startup_s is not None else (900.0 if in_vm() else 300.0)
    common += ["--start-at", "-1"]
    lead = 2.0 if in_vm() else 0.5  # s between the start message and t = 0
    got: list[int] = []  # signals received, in order
    with tempfile.TemporaryDirectory(prefix="ehpv-hil-") as tmp:
        tmpd = Path(tmp)
        for d in (log_dir, timeline_dir):
            if d:
                d.mkdir(parents=True, exist_ok=True)
        cpus = node_cpus(pin is not False)  # None: pinned when SCHED_FIFO is granted
        interrupts.raise_pending()  # a Ctrl-C swallowed while this process loaded: no nodes
        errf = {r: open(tmpd / f"{r}.err", "w+") for r in ("plant", "firmware")}  # noqa: SIM115
        procs = {
            r: subprocess.Popen(
                _node_argv(
                    r,
                    common,
                    tmpd / f"{r}.json",
                    logs[r],
                    cpus[r],
                    lines[r],
                    pin_if_fifo=pin is None,
                    trace=trace_path if r == "plant" else None,
                ),
                stdin=subprocess.PIPE,
                stdout=subprocess.PIPE,
                stderr=errf[r],
                text=True,
                start_new_session=True,
            )
            for r in ("plant", "firmware")
        }
        errs: dict[str, str] = {}

        def forward(signum, frame):  # Ctrl-C / SIGTERM: each node stops cleanly (safe state)
            got.append(signum)
            for p in procs.values():
                with contextlib.suppress(ProcessLookupError):
                    p.send_signal(signum)  # the signal as it came: the nodes report it

        old = {}
        with contextlib.suppress(ValueError):  # not the main thread: no forwarding
            old = {s: signal.signal(s, forward) for s in (signal.SIGINT, signal.SIGTERM)}
        try:
            start = _start_together(procs, startup, lead)
            if on_start is not None:
                on_start(start)
            deadline = time.monotonic() + lead + sc.duration / time_scale * 1.5 + 60.0
            for p in procs.values():
                try:
                    p.communicate(timeout=max(1.0, deadline - time.monotonic()))
                except subprocess.TimeoutExpired:
                    p.send_signal(signal.SIGTERM)
                    p.communicate(timeout=20)
        finally:
            for sig, handler in old.items():
                signal.signal(sig, handler)
            for r, p in procs.items():
                if p.poll() is None:
                    with contextlib.suppress(ProcessLookupError):
                        os.killpg(p.pid, signal.SIGKILL)
                    p.wait()
                errf[r].seek(0)
                errs[r] = errf[r].read()
                errf[r].close()
        reports = {}
        for r, p in procs.items():
            f = tmpd / f"{r}.json"
            if got and (p.returncode != 0 or not f.exists()):
                name = signal.Signals(got[0]).name
                status = (
                    f"ended by {signal.Signals(-p.returncode).name}"
                    if p.returncode < 0 and -p.returncode in signal.Signals._value2member_map_
                    else f"status {p.returncode}"
                )
                raise SignalError(
                    f"hil run: stopped by {name} before the {r} process finished its report "
                    f"({status}); both nodes were stopped",
                    got[0],
                )
            if p.returncode != 0 or not f.exists():
                tail = (errs.get(r) or "").strip().splitlines()[-5:]
                raise ConfigError(
                    f"hil run: the {r} process failed (status {p.returncode}): "
                    + (" | ".join(tail) or "no output")
                )
            reports[r] = json.loads(f.read_text())
    doc = summarise(reports["plant"], reports["firmware"])
    if got:
        doc["stopped_by"] = signal.Signals(got[0]).name
    if pre is not None:
        doc["preflight"] = pre
    return doc


def _start_together(procs: dict[str, subprocess.Popen], startup: float, lead: float) -> float:
    """Wait until every node process says ``ehpv-ready``; send all one start epoch."""
    end = time.monotonic() + startup
    for r, p in procs.items():
        assert p.stdout is not None
        while True:
            if time.monotonic() > end:
                raise ConfigError(f"hil run: the {r} process was not ready within {startup:.0f} s")
            ready, _, _ = select.select([p.stdout], [], [], 1.0)
            if ready:
                line = p.stdout.readline()
                if line.strip() == "ehpv-ready":
                    break
                if line == "":
                    return time.time()  # it ended: its status and stderr tell why
    start = time.time() + lead
    for p in procs.values():
        assert p.stdin is not None
        with contextlib.suppress(BrokenPipeError):
            p.stdin.write(f"{start!r}\n")
            p.stdin.flush()
    return start


timeline_dir_option = click.option(
    "--timeline-dir",
    type=click.Path(file_okay=False, path_type=Path),
    default=None,
    help="write plant.npz and firmware.npz (per-step timing, reception stamps) here",
)

run_trace_option = click.option(
    "--trace",
    "trace_path",
    type=click.Path(dir_okay=False, path_type=Path),
    default=None,
    help="write the plant's 1 kHz trace (the result's) as .npz",
)


def result_deviation(res: dict[str, Any], ref: dict[str, Any]) -> dict[str, float]:
    """Relative deviation [%] of final angle, max and mean power from the reference."""
    out = {}
    for k in ("final_angle_deg", "max_power_w", "mean_power_w"):
        a, b = res.get(k), ref.get(k)
        if isinstance(a, int | float) and isinstance(b, int | float) and b != 0:
            out[k] = round(abs(a - b) / abs(b) * 100.0, 3)
    return out
