"""What a compiled call costs by its arguments and results, hot and after a pause.

The plant's millisecond (``plant.node_step.millisecond``) took 60 arguments (21 arrays, 39
floats) and returned 14 values. This times numba functions of the same shapes that do almost
nothing, each called back to back and after a 0.8 ms pause (a sleep, then a spin to the end),
as a real-time step follows the wait of its period, and prints p50/p99 [us] of each:

    python docs/experiments/call_cost.py [--steps 4000] [--pause-us 800]

On the 2-core development machine (25 December, 14:14 UTC), p50/p99 after the pause (back to
back): 21 arrays, 39 floats, 14 results 4.7/40.3 us (2.0/2.2); 21 arrays, one result 3.0/29.7;
two arrays, 20 floats, one result 2.3/25.4; two arrays, two floats, 14 results 3.8/17.1; two
arrays, one result 1.8/12.5. After a pause each argument and each result costs its cache misses.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from numba import njit


@njit
def _f60(a0, a1, a2, a3, a4, a5, a6, a7, a8, a9, a10, a11, a12, a13, a14, a15, a16, a17, a18,
         a19, a20, s0, s1, s2, s3, s4, s5, s6, s7, s8, s9, s10, s11, s12, s13, s14, s15, s16,
         s17, s18, s19, s20, s21, s22, s23, s24, s25, s26, s27, s28, s29, s30, s31, s32, s33,
         s34, s35, s36, s37, s38):  # fmt: skip
    a0[0] += s0 + a20[0] + s38
    return s1, s2, s3, s4, s5, s6, s7, s8, s9, s10, s11, s12, s13, s14


@njit
def _f21(a0, a1, a2, a3, a4, a5, a6, a7, a8, a9, a10, a11, a12, a13, a14, a15, a16, a17, a18,
         a19, a20):  # fmt: skip
    a0[0] += a20[0]
    return a0[1]


@njit
def _f22(a0, a1, s0, s1, s2, s3, s4, s5, s6, s7, s8, s9, s10, s11, s12, s13, s14, s15, s16,
         s17, s18, s19):  # fmt: skip
    a0[0] += a1[0] + s0 + s19
    return a0[1]


@njit
def _f4(a0, a1, s0, s1):
    a0[0] += a1[0] + s0 + s1
    return a0[1], a0[2], a0[3], a0[4], a0[5], a0[6], a0[7], a1[1], a1[2], a1[3], a1[4], s0, s1, s0


@njit
def _f2(a0, a1):
    a0[0] += a1[0]
    return a0[1]


def time_calls(call, steps: int, pause: float) -> np.ndarray:
    """Each of ``steps`` calls ``call(k)`` timed [us], after ``pause`` [s] of sleep (90 %) and
    spin to its end, or back to back (``pause`` 0): a real-time step after its period's wait.
    ``docs/experiments/plant_step_hot.py`` times the plant's step by it too."""
    pc = time.perf_counter_ns
    d = []
    for k in range(steps):
        if pause:
            end = time.perf_counter() + pause
            time.sleep(pause * 0.9)
            while time.perf_counter() < end:
                pass
        t0 = pc()
        call(k)
        d.append(pc() - t0)
    return np.array(d) / 1e3


def _time(call, steps: int, pause: float) -> tuple[float, float]:
    """p50, p99 [us] of :func:`time_calls`, its first eighth left out."""
    p50, p99 = np.percentile(time_calls(lambda k: call(), steps, pause)[steps // 8 :], [50, 99])
    return float(p50), float(p99)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--steps", type=int, default=4000)
    ap.add_argument("--pause-us", type=float, default=800.0)
    args = ap.parse_args()
    a = [np.zeros(8) for _ in range(21)]
    s = [float(i) for i in range(39)]
    calls = {
        "21 arrays, 39 floats, 14 results": lambda: _f60(*a, *s),
        "21 arrays, 1 result": lambda: _f21(*a),
        "2 arrays, 20 floats, 1 result": lambda: _f22(a[0], a[1], *s[:20]),
        "2 arrays, 2 floats, 14 results": lambda: _f4(a[0], a[1], s[0], s[1]),
        "2 arrays, 1 result": lambda: _f2(a[0], a[1]),
    }
    for call in calls.values():
        call()  # compiled before it is timed
    for name, call in calls.items():
        hot = _time(call, args.steps, 0.0)
        cold = _time(call, args.steps, args.pause_us * 1e-6)
        print(f"{name:34s} back to back {hot[0]:.2f}/{hot[1]:.2f} us, "
              f"after the pause {cold[0]:.2f}/{cold[1]:.2f} us")  # fmt: skip


if __name__ == "__main__":
    main()
