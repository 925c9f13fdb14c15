"""What the plant's 1 ms step costs after each way of waiting for its release.

The real-time runner sleeps in ``select`` between steps; the benchmarks that step the nodes back
to back find each step much cheaper than a run does. Is it the sleep (the CPU's exit to the host,
a cold cache) or any other work between two steps? This steps the plant of the paper case, one
step a millisecond, its drive changing every step, waiting for each release in turn by

- ``sleep``: ``select`` to the release (as a run's wait);
- ``spin``: a busy loop on the clock to the release (no system call, no exit);
- ``sleep+spin50``: ``select`` to 50 us before it, then the busy loop;
- ``hot``: no wait at all, the steps back to back;

in alternating blocks of 400 steps (the first 10 of each left out), SCHED_FIFO 20 on CPU 1 with
the idle CPUs polling (PM QoS; root), and prints each way's p50/p90/p99 of ``PlantNode.step``.

    python docs/experiments/step_after_wait.py
"""

from __future__ import annotations

import os
import select
import time

import numpy as np

from tools.hil import run as hil
from tools.hil.nodes import build_nodes, load_hil_scenario
from tools.hil.rt_floor import hold_cpu_idle_poll


def main() -> None:
    sc = load_hil_scenario("paper_1400_021_left", 60.0)
    hil.warm_up_plant(sc)
    node = build_nodes(sc)["plant_node"]
    node.cutoff_open = node.onoff_on = True
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(20))
        os.sched_setaffinity(0, {1})
    except OSError as exc:
        print(f"plain scheduling ({exc})")
    print("idle CPUs:", hold_cpu_idle_poll())
    pc, mono = time.perf_counter_ns, time.monotonic
    costs: dict[str, list[int]] = {"sleep": [], "spin": [], "sleep+spin50": [], "hot": []}
    modes = list(costs)
    t0, k, t = mono(), 0, 0.0
    for blk in range(4 * 8):
        mode = modes[blk % 4]
        for j in range(400):
            k += 1
            due = t0 + k * 1e-3
            if mode in ("sleep", "sleep+spin50"):
                rem = due - (50e-6 if mode == "sleep+spin50" else 0.0) - mono()
                if rem > 0:
                    select.select([], [], [], rem)
            if mode in ("spin", "sleep+spin50"):
                while mono() < due:
                    pass
            t += 1e-3
            node.drive = 0.05 * np.sin(t)
            c0 = pc()
            node.step(t)
            c1 = pc()
            if j >= 10 and blk >= 4:
                costs[mode].append(c1 - c0)
    for mode, ns in costs.items():
        x = np.asarray(ns) / 1e3
        p50, p90, p99 = np.percentile(x, [50, 90, 99])
        print(f"{mode:13s} p50 {p50:6.2f}  p90 {p90:6.2f}  p99 {p99:6.2f} us  ({x.size} steps)")


if __name__ == "__main__":
    main()
