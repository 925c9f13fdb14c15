"""``ehpv bench plant``: real-time factor of the compiled plant against one scipy LSODA call.

A field-like spool command (the paper's steering manoeuvres: openings below 50 %, left and
right, with ramps, holds and a little command noise; seeded) is replayed for 10 s of simulated
time at 1 kHz on one core. numba compiles before timing (and caches on disk), so the real-time
factor excludes compilation. The memory figure is the peak RSS of a fresh process running 60 s
at 1 kHz output.
"""

from __future__ import annotations

import subprocess
import sys
import time

import numpy as np

from plant.params import load_params

RPM = np.pi / 30.0


def field_like_command(duration: float = 10.0, dt: float = 1e-3, seed: int = 0):
    """(t, spool set-point [m]) of a closed-loop-like steering sequence (deterministic)."""
    rng = np.random.default_rng(seed)
    t = np.arange(0.0, duration + 1e-9, dt)
    x = np.zeros_like(t)
    t0 = 0.2
    sign = 1.0
    while t0 < duration:
        amp = rng.uniform(0.1, 0.45) * 4e-3 * sign  # below 50 % of 4 mm, as in the field runs
        rise, hold, fall = rng.uniform(0.1, 0.3), rng.uniform(0.3, 1.2), rng.uniform(0.1, 0.3)
        seg = (t >= t0) & (t < t0 + rise + hold + fall)
        tau = t[seg] - t0
        shape = np.clip(np.minimum(tau / rise, (rise + hold + fall - tau) / fall), 0.0, 1.0)
        x[seg] = amp * shape
        t0 += rise + hold + fall + rng.uniform(0.2, 0.6)
        sign = -sign
    x += rng.normal(0.0, 0.01e-3, t.shape)  # LVDT-loop command noise
    return t, x


def bench(seconds: float = 10.0, reps: int = 7) -> dict:
    # lazy: numba kernels and scipy: loaded when the benchmark runs, not for --help
    from plant.solve.batch import run_open_loop, settled_state
    from plant.solve.reference import nrmse, solve_reference

    params = load_params()
    t, x = field_like_command(seconds)
    n = 1400.0 * RPM
    temp = 313.15
    z0 = settled_state(params, n, temp)
    run_open_loop(params, t[:200], x[:200], n, temp, initial_state=z0)  # compile / load cache
    best = np.inf
    for _ in range(reps):
        w0 = time.perf_counter()
        r = run_open_loop(params, t, x, n, temp, initial_state=z0)
        best = min(best, time.perf_counter() - w0)
    w0 = time.perf_counter()
    ref = solve_reference(
        params, t, x, n, temp, method="LSODA", rtol=1e-6, initial_state=z0, split_at_inputs=False
    )
    wall_ref = time.perf_counter() - w0
    channels = ("pressure_a", "pressure_b", "flow_a", "flow_b", "cylinder_position")
    err = max(nrmse(ref[c], r[c]) for c in channels)
    rtf = seconds / best
    rtf_ref = seconds / wall_ref
    return {
        "rtf": round(rtf, 1),
        "reference": {"solver": "LSODA", "rtf": round(rtf_ref, 2), "nrmse": round(err, 5)},
        "speedup": round(rtf / rtf_ref, 1),
    }


_RSS_SNIPPET = """
import resource, sys, numpy as np
from plant.params import load_params
from plant.solve.batch import run_open_loop
from tools.bench.plant import field_like_command
t, x = field_like_command(60.0)
r = run_open_loop(load_params(), t, x, 1400 * np.pi / 30, 313.15)
assert np.all(np.isfinite(r["pressure_a"]))
print(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0)
"""


def peak_rss_60s() -> float:
    """Peak resident set size [MB] of a fresh process running 60 s at 1 kHz output."""
    proc = subprocess.run(
        [sys.executable, "-c", _RSS_SNIPPET], capture_output=True, text=True, check=False
    )
    if proc.returncode != 0:
        raise RuntimeError(proc.stderr.strip().splitlines()[-1] if proc.stderr else "failed")
    return float(proc.stdout.strip().splitlines()[-1])
