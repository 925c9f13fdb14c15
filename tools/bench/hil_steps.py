"""``ehpv bench hil-steps``: where one real-time step of each node spends its time.

Both nodes of the paper case (plant and firmware, throwaway copies) are stepped in lock-step in
this process, each on its own pair of buses of private channels, with a pause
between steps as in a run (caches as cold as in a run), through the real-time runner's own
methods (:class:`tools.hil.realtime.RealtimeRunner`). Each step is split into its stages, timed on
the thread's CPU clock (time the process is preempted does not count) and on the wall clock:

- ``rx``: ``select`` and reading every frame waiting, decoding it and handing it to the node;
- ``step``: ``node.step``;
- ``idle``: the firmware's slow tasks' jobs due by ``IDLE_GUARD_S`` before its release, run
  in the wait before it as a run does (:func:`tools.hil.realtime.idle_before_release`; wire
  and shm paths);
- ``pack``: building what goes on the socket; ``send``: the system calls.

Three paths, taken in turn in blocks of 100 steps so that all see the same machine (the first
block, warm-up, left out): ``python-can`` (``bus.recv`` / ``bus.send`` on udp_multicast, msgpack
per frame, the firmware's slow tasks inside its next step: the runner before
:mod:`dbc.bus.wire`), ``wire`` (:mod:`dbc.bus.wire` on udp_multicast and the idle hook) and
``shm`` (the same runner on ``ehpv_shm`` buses, :mod:`dbc.bus.shm`: the host's default now).
Figures: per node, path and stage p50/p99 [us] and ``total`` (rx + step + pack + send: the
step's own work; idle apart).

``phases``: each node's ``step`` cost by the step's phase in the 5, 10 and 100 step cycles of
its schedule (:func:`step_cost_by_phase`): which phases (tasks released, messages due) set its
p99.

``firmware_fault``: the firmware's first FAULT (time, reason, step) or None. Its figures after
a fault are of its safe state: a benchmark that faulted says so, and its firmware figures are not
those of a run.

``transport``: the floor of those stages that no node code can lower, measured in the same run
on buses of another private group (``transport_shm``: the same on an ``ehpv_shm`` channel of
its own, without ``select``): one 8-byte frame a step sent by one :mod:`dbc.bus.wire` and
received by another (``send``: the system call; ``select``; ``recv``: reading and parsing the
datagram into a :class:`can.Message`), the least a node with one input and one output frame
does each period. For udp_multicast, ``send`` includes the kernel's delivery of the datagram to
every socket of the group (multicast loopback runs in the sender's system call).
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

STAGES = ("rx", "step", "idle", "pack", "send", "total")
PATHS = ("python-can", "wire", "shm")
BLOCK = 100
PHASE_CYCLES = (5, 10, 100)  # steps: the firmware's 5, 10 and 100 ms tasks at 1 ms


def measure(steps: int = 4000, pause_s: float = 0.2e-3) -> dict[str, Any]:
    """Lock-step both nodes ``steps`` times; figures per node, path and stage (module doc)."""
    # lazy: python-can and the nodes: loaded when the benchmark runs, not for --help
    from tools.hil import buses as hil_buses
    from tools.hil import nodes as hil_nodes
    from tools.hil import run as hil
    from tools.hil.realtime import RealtimeRunner, idle_before_release

    sc = hil_nodes.load_hil_scenario("paper_1400_021_left", steps * 1e-3 + 0.01)
    hil.warm_up_plant(sc)
    nodes = hil_nodes.build_nodes(sc)
    pn, fn = nodes["plant_node"], nodes["firmware_node"]
    specs = hil_buses.per_run_channels(hil_buses.bus_specs("udp_multicast"))
    shm_specs = hil_buses.per_run_channels(hil_buses.bus_specs("ehpv_shm"))
    buses = {
        (t, r): {n: s.open() for n, s in sp.items()}
        for t, sp in (("udp", specs), ("shm", shm_specs))
        for r in ("plant", "firmware")
    }
    budgets = {"plant": 0.5e-3, "firmware": 0.25e-3}
    # each loop's release: its step time less its response (tools.hil.nodes; 0 for the plant)
    response = {r: hil_nodes.firmware_response_s(n) for r, n in (("plant", pn), ("firmware", fn))}
    by_transport = {
        t: {
            r: RealtimeRunner(
                (pn if r == "plant" else fn), buses[(t, r)], filter_own=True, budget_s=budgets[r]
            )
            for r in ("plant", "firmware")
        }
        for t in ("udp", "shm")
    }
    wires = {}
    for t, rs in by_transport.items():
        for role, r in rs.items():
            r.sort_buses()  # udp: the select set; shm: looked at (as in a run)
            wires[(t, role)] = dict(r._wires)
    runners = by_transport["udp"]
    cpu = {(r, p, s): [] for r in runners for p in PATHS for s in STAGES}
    wall = {(r, p, s): [] for r in runners for p in PATHS for s in STAGES}
    tn, pc = time.thread_time_ns, time.perf_counter_ns

    step_cpu: dict[str, list[tuple[int, int]]] = {r: [] for r in runners}  # idle-hook paths

    def one(role: str, path: str, k: int, t: float) -> None:
        r = by_transport["shm" if path == "shm" else "udp"][role]
        node = r.node
        # the lock-step runs at its own pace: now is this step's time, or the frames' stamps
        # would drift from it and the firmware would find its inputs stale (LVDT_TIMEOUT)
        r.start_clock(t)
        c0, w0 = tn(), pc()
        r._poll(0.0)
        c5, w5 = tn(), pc()
        if path != "python-can":  # the slow tasks' jobs run in the wait, as in a run
            idle_before_release(node, t - response[role])
        c1, w1 = tn(), pc()
        frames = node.step(t)
        c2, w2 = tn(), pc()
        items = [it for it in map(r._prepare, frames or ()) if it is not None]
        c3, w3 = tn(), pc()
        sent = [r._emit(it) for it in items]
        r._logged(items, sent)
        c4, w4 = tn(), pc()
        if k < BLOCK:
            return  # the first block loads code and fills caches once: left out
        if path != "python-can":
            step_cpu[role].append((k, c2 - c1))
        cs, ws = (c0, c5, c1, c2, c3, c4), (w0, w5, w1, w2, w3, w4)
        for key, a, b in (("rx", 0, 1), ("idle", 1, 2), ("step", 2, 3), ("pack", 3, 4)):
            cpu[(role, path, key)].append(cs[b] - cs[a])
            wall[(role, path, key)].append(ws[b] - ws[a])
        cpu[(role, path, "send")].append(c4 - c3)
        wall[(role, path, "send")].append(w4 - w3)
        # the step's own work: reception, step, packing, sending (the jobs of the wait apart)
        cpu[(role, path, "total")].append(c4 - c0 - (c1 - c5))
        wall[(role, path, "total")].append(w4 - w0 - (w1 - w5))

    try:
        last = None
        for k in range(steps):
            path = _path_of(k)
            if path != last:
                for role, r in runners.items():
                    w = wires[("udp", role)]
                    r._wires = w if path == "wire" else dict.fromkeys(w)
                if last is not None:  # what the last block's transport still holds, first
                    for r in by_transport["shm" if last == "shm" else "udp"].values():
                        r._poll(0.0)
                last = path
            t = k * 1e-3
            one("plant", path, k, t)
            if pause_s:
                time.sleep(pause_s)
            one("firmware", path, k, t + fn.offset)
            if pause_s:
                time.sleep(pause_s)
    finally:
        for bs in buses.values():
            for b in bs.values():
                b.shutdown()
    out: dict[str, Any] = {"steps": steps, "pause_s": pause_s, "nodes": {}}
    for role in runners:
        out["nodes"][role] = {}
        for path in PATHS:
            out["nodes"][role][path] = {
                s: _figures(cpu[(role, path, s)], wall[(role, path, s)]) for s in STAGES
            }
    out["phases"] = {
        role: step_cost_by_phase(
            [k for k, _ in step_cpu[role]],
            [c for _, c in step_cpu[role]],
        )
        for role in runners
    }
    out["transport"] = transport_floor(steps, pause_s)
    out["transport_shm"] = transport_floor(steps, pause_s, "ehpv_shm")
    out["firmware_history"] = [list(h) for h in fn.report()["history"]]
    out["firmware_fault"] = firmware_fault(out["firmware_history"], fn.period)
    return out


def firmware_fault(history: list[list], period: float = 1e-3) -> dict[str, Any] | None:
    """The firmware's first FAULT in its state history (``[t, from, to, reason]`` rows) as
    ``{"t_s", "reason", "step"}`` (the step of ``period`` s it fell in), or None: the
    firmware's figures after it are of its safe state, not of the loop a run holds."""
    for t, _, to, reason in history:
        if to == "FAULT":
            return {"t_s": float(t), "reason": str(reason), "step": round(float(t) / period)}
    return None


def _path_of(k: int) -> str:
    """The path step ``k`` takes: the two alternate in blocks of ``BLOCK`` steps."""
    return PATHS[(k // BLOCK) % len(PATHS)]


def step_cost_by_phase(ks: list[int], cpu_ns: list[int]) -> dict[str, Any]:
    """Median thread CPU [us] of ``node.step`` by the step's phase in the cycles of the
    schedule: for each cycle of N steps (5, 10, 100: the firmware's 5, 10 and 100 ms tasks at
    1 ms), the residues ``k % N`` whose steps cost most, with their medians, beside the median
    of all steps. A residue well above the rest is a task (or message) released in that step:
    which one is read off its offset in ``firmware_sim/firmware.toml`` or its phase in the
    DBC."""
    k = np.asarray(ks)
    c = np.asarray(cpu_ns) / 1e3
    out: dict[str, Any] = {"median_us": round(float(np.median(c)), 1), "top": {}}
    for n in PHASE_CYCLES:
        med = [(r, float(np.median(c[k % n == r]))) for r in range(n) if np.any(k % n == r)]
        med.sort(key=lambda rm: -rm[1])
        out["top"][str(n)] = [[r, round(m, 1)] for r, m in med[:3]]
    return out


def transport_floor(
    steps: int = 4000, pause_s: float = 0.2e-3, interface: str = "udp_multicast"
) -> dict[str, Any]:
    """p50/p99 [us] (thread CPU and wall) of one frame's ``send``, ``select`` and ``recv``
    through :mod:`dbc.bus.wire` on a private udp_multicast group (module doc, ``transport``);
    for ``ehpv_shm`` (:mod:`dbc.bus.shm`, a channel of its own) ``send`` and ``recv`` only:
    there is nothing to ``select`` on, the receiver looks."""
    import select

    import can

    from dbc.bus.wire import wire_for
    from tools.hil import buses as hil_buses

    spec = hil_buses.per_run_channels(hil_buses.bus_specs(interface))["steering_io"]
    a, b = spec.open(), spec.open()
    polled = interface == "ehpv_shm"
    try:
        tx, rx = wire_for(a, "steering_io"), wire_for(b, "steering_io")
        if tx is None or rx is None:
            return {"error": f"no direct wire for {interface} here"}
        msg = can.Message(arbitration_id=0x110, is_extended_id=False, data=bytes(8))
        msg.channel = "steering_io"
        fd = None if polled else b.fileno()
        got: list = []
        tn, pc = time.thread_time_ns, time.perf_counter_ns
        keys = ("send", "recv", "total") if polled else ("send", "select", "recv", "total")
        cpu: dict[str, list[int]] = {k: [] for k in keys}
        wall: dict[str, list[int]] = {k: [] for k in keys}
        lost = 0
        for _ in range(steps):
            payload = tx.pack(msg, time.time())
            c0, w0 = tn(), pc()
            tx.send(payload)
            c1, w1 = tn(), pc()
            ready = True if polled else select.select([fd], [], [], 0.01)[0]
            c2, w2 = tn(), pc()
            n = rx.recv(got.append) if ready else 0
            c3, w3 = tn(), pc()
            lost += n != 1
            got.clear()
            for k, i, j in (("send", 0, 1), ("select", 1, 2), ("recv", 2, 3), ("total", 0, 3)):
                if k not in cpu:
                    continue
                cpu[k].append((c0, c1, c2, c3)[j] - (c0, c1, c2, c3)[i])
                wall[k].append((w0, w1, w2, w3)[j] - (w0, w1, w2, w3)[i])
            if pause_s:
                time.sleep(pause_s)
    finally:
        a.shutdown()
        b.shutdown()
    out: dict[str, Any] = {"interface": interface, "steps": steps, "not_one_frame": lost}
    for k in keys:
        out[k] = _figures(cpu[k][BLOCK:], wall[k][BLOCK:])  # the first block: warm-up
    return out


def _figures(cpu_ns: list[int], wall_ns: list[int]) -> dict[str, float]:
    """p50/p99 [us] of a stage's thread CPU and wall times [ns]."""
    c = np.asarray(cpu_ns) / 1e3
    w = np.asarray(wall_ns) / 1e3
    return {
        "cpu_p50_us": round(float(np.percentile(c, 50)), 1),
        "cpu_p99_us": round(float(np.percentile(c, 99)), 1),
        "wall_p50_us": round(float(np.percentile(w, 50)), 1),
        "wall_p99_us": round(float(np.percentile(w, 99)), 1),
    }
