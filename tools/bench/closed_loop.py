"""``ehpv bench closed-loop``: real-time factor of the whole closed loop in virtual time.

Firmware (MCU model and every task) + plant (hydraulics, sensors, vehicle, GNSS) + both virtual
CAN buses with every frame encoded, protected and decoded, on one core. A short warm-up run
compiles and caches what is compiled; the timed runs are the paper's 1400 rpm / 38 deg /
0.21 rad/s left case and 20 s of the AB-line field run (GNSS and path following included).
Each is run ``repeat`` times (default 3) and the fastest run counts.
``rtf`` = simulated seconds / CPU seconds of this (single-threaded) process over both: the time
on one core, which a machine shared with other jobs does not inflate the way it inflates the
wall clock (reported as ``rtf_wall`` with ``--detail``). ``--daq`` adds the DAQ's 1 kHz frames
on the steering I/O bus.
"""

from __future__ import annotations

import time
from dataclasses import replace

from tools.cosim.scenario import load_scenario, paper_case


def measure_rtf(
    field_seconds: float = 20.0, daq: bool = False, repeat: int = 3
) -> dict[str, float]:
    """Run the benchmark scenarios; return rtf overall and per scenario (CPU and wall)."""
    # lazy: the closed loop loads the numba plant, the firmware and python-can
    from tools.cosim.engine import build

    warm = paper_case(900.0, 0.16, 16.0, "left")
    build(replace(warm, duration=0.6))["executor"].run(0.6)
    runs = {
        "paper_1400_021_left": paper_case(1400.0, 0.21, 38.0, "left"),
        "ab_line_20s": replace(load_scenario("ab_line"), duration=field_seconds),
    }
    sim = cpu = wall = 0.0
    out: dict[str, float] = {}
    for name, sc in runs.items():
        c = w = float("inf")
        for _ in range(repeat):  # best of `repeat`: the figure least disturbed by other jobs
            ex = build(replace(sc, daq_frames=daq))["executor"]
            c0, w0 = time.process_time(), time.perf_counter()
            ex.run(sc.duration)
            c = min(c, time.process_time() - c0)
            w = min(w, time.perf_counter() - w0)
        sim += sc.duration
        cpu += c
        wall += w
        out[name] = round(sc.duration / c, 2)
    out["rtf"] = round(sim / cpu, 2)
    out["rtf_wall"] = round(sim / wall, 2)
    return out
