"""What a CPU that polls instead of halting while idle does to the 1 ms step, beside one that halts.

The question behind the step-work tail (docs/realtime.md, "Where the p99 comes from"): every
small operation after the sleep of a period costs several times what it costs back to back,
because an idle CPU of this virtual machine halts (``HLT``, a VM exit) and the step after it
runs on a CPU the host may have given to someone else and from cold caches. Linux lets a
process ask that no CPU enter an idle state with an exit latency above a bound (PM QoS,
``/dev/cpu_dma_latency``: write a 32-bit bound in us and keep the file open; the request ends
when it is closed, Documentation/power/pm_qos_interface.rst). With a bound of 0 the cpuidle
governor picks only the polling state: the idle CPU spins in the kernel's idle loop, which any
runnable task preempts at once. ``cyclictest`` (rt-tests) does this by default for the same
reason.

Both ways do, in alternating blocks of 500 steps (the first 10 of each block left out), each
step after a 0.5 ms ``select`` sleep to an absolute deadline, as the real-time runner waits:

- the wake-up lateness (wake-up minus the deadline, as the floor loop measures it);
- the plant's 1 ms work of the paper case through today's Python (the firmware's
  ``SolenoidDrive`` frame read from an ``ehpv_shm`` ring, ``PlantNode.receive`` and ``step``, its
  frames written into another ring), as ``docs/experiments/compiled_step.py`` measures it.

    python docs/experiments/idle_latency.py [--steps 3000] [--load N]

prints p50 / p99 / max per way in us; ``--load N`` runs N CPU-bound processes at normal
priority beside it (:class:`tools.hil.rt_floor.CpuLoad`). It takes the nodes' scheduling
(:func:`tools.hil.rt_floor.best_scheduling`: SCHED_FIFO 20 where granted) after starting
them. Needs root for ``/dev/cpu_dma_latency`` (it says so and stops otherwise).
"""

from __future__ import annotations

import argparse
import os
import select
import struct
import time

import numpy as np

from dbc import Codec, load_database
from dbc.bus.shm import ShmBus
from tools.hil.nodes import build_nodes, load_hil_scenario
from tools.hil.rt_floor import CpuLoad, best_scheduling

QOS = "/dev/cpu_dma_latency"


def _figures(ns: list[int]) -> str:
    x = np.asarray(ns, dtype=float) / 1e3
    p50, p99 = np.percentile(x, [50, 99])
    return f"p50 {p50:7.1f}  p99 {p99:7.1f}  max {x.max():8.1f} us  ({x.size} steps)"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--steps", type=int, default=3000)
    ap.add_argument("--load", type=int, default=0)
    a = ap.parse_args()
    try:
        fd = os.open(QOS, os.O_WRONLY)
    except OSError as exc:
        raise SystemExit(f"{QOS}: {exc} (the request needs root)") from None
    os.close(fd)
    sc = load_hil_scenario("paper_1400_021_left", 8.0)
    node = build_nodes(sc)["plant_node"]
    fw = Codec(load_database("steering_io"), node="SteeringController")
    tag = f"idle-{time.monotonic_ns() % 10**9}"
    tx, rx, out = ShmBus(tag), ShmBus(tag), ShmBus(tag + "-o")
    hogs = CpuLoad(a.load).__enter__()  # at normal priority: started before ours is raised
    sched = best_scheduling()
    late: dict[str, list[int]] = {"halt": [], "poll": []}
    work: dict[str, list[int]] = {"halt": [], "poll": []}
    sink: list = []
    pc = time.perf_counter_ns
    t = 1e-3
    block, settle = 500, 10
    qos = -1
    try:
        for blk in range(2 * (a.steps // (block - settle) + 1) + 2):
            way = "poll" if blk % 2 else "halt"
            if way == "poll":
                qos = os.open(QOS, os.O_WRONLY)
                os.write(qos, struct.pack("i", 0))  # no idle state above 0 us exit latency
            deadline = pc() + 1_000_000
            for j in range(block):
                t += 1e-3
                tx.send(fw.encode("SolenoidDrive", {"Drive": 0.2}, t))  # untimed
                rest = (deadline - pc()) / 1e9
                if rest > 0:
                    select.select([], [], [], rest)
                w0 = pc()
                rx.read(sink.append)
                for m in sink:
                    node.receive(m, t)
                sink.clear()
                for m in node.step(t):
                    out.write(out.pack(m), t)
                w1 = pc()
                if blk >= 2 and j >= settle and len(work[way]) < a.steps:
                    late[way].append(w0 - deadline)
                    work[way].append(w1 - w0)
                deadline += 1_000_000
                if deadline < pc():  # never burst to catch up
                    deadline = pc() + 1_000_000
            if qos >= 0:
                os.close(qos)
                qos = -1
    finally:
        if qos >= 0:
            os.close(qos)
        hogs.__exit__()
        for b in (tx, rx, out):
            b.shutdown()
    print(f"load {a.load}, {sched['policy']}, 1 ms period, select to an absolute deadline")
    for way in ("halt", "poll"):
        print(f"{way}: lateness {_figures(late[way])}")
        print(f"{way}: work     {_figures(work[way])}")


if __name__ == "__main__":
    main()
