"""What one frame's decoding costs after a sleep, by how often the same code runs.

A real-time node decodes its 1 ms frame in every period and a 10 ms frame in one of ten. Back to
back either decode costs 1.4 to 2 us (``Codec.decode``, timeit). After the runner's sleep, and
when the same code last ran 10 ms ago, it costs many times that (docs/realtime.md, "The steps
with a 10 ms frame"). This sleeps 0.5 ms (``select``, as a run waits) 6000 times; after each
sleep it decodes a ``SolenoidDrive`` frame (the plant's 1 ms frame), then in a first pass an
``EHPV_SpoolSetpoint`` frame (a 10 ms frame on the tractor bus) after every tenth sleep, in a
second pass after every sleep, and prints p50/p99 of each decode in us:

- ``SolenoidDrive, first after the sleep``: the 1 ms frame's decode;
- ``EHPV_SpoolSetpoint, every 10 ms``: a frame decoded once every ten periods;
- ``EHPV_SpoolSetpoint, every 1 ms``: the same frame decoded every period (after the other).

    python docs/experiments/cold_decode.py
"""

from __future__ import annotations

import select
import time

import numpy as np

from dbc import Codec

N = 6000


def main() -> None:
    io, io_tx = Codec("steering_io", channel="steering_io"), Codec("steering_io")
    tr_tx = Codec("tractor", node="SteeringController", channel="tractor")
    drive = [io_tx.encode("SolenoidDrive", {"Drive": 0.1}, 1e-3 * i) for i in range(N)]
    setpoint = [
        tr_tx.encode("EHPV_SpoolSetpoint", {"SpoolSetpoint": 1e-3}, 1e-3 * i) for i in range(N)
    ]
    pc = time.perf_counter_ns
    res: dict[str, list[int]] = {}
    for every in (10, 1):
        tr = Codec("tractor", channel="tractor")  # a fresh receiver: its counters start anew
        for i in range(N):
            select.select([], [], [], 0.0005)
            a = pc()
            io.decode(drive[i], 1e-3 * i)
            b = pc()
            if every == 10:
                res.setdefault("SolenoidDrive, first after the sleep", []).append(b - a)
            if i % every == 0:
                a = pc()
                tr.decode(setpoint[i], 1e-3 * i)
                b = pc()
                res.setdefault(f"EHPV_SpoolSetpoint, every {every} ms", []).append(b - a)
    for name, v in res.items():
        x = np.asarray(v[20:], dtype=float) / 1e3  # the first ones load the code
        print(f"{name:40s} p50 {np.median(x):5.1f}  p99 {np.percentile(x, 99):5.1f} us")


if __name__ == "__main__":
    main()
