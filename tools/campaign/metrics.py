"""The figures a campaign requirement can bound, each computed from one closed-loop run.

Every metric returns a float in the unit its name ends with, ``nan`` where it does not apply
to the run (a path figure of a ramp scenario, the time to the safe state of a run without a
fault) and ``inf`` where the run never reached it (never converged, never safe). A requirement
on a ``nan`` figure is "n/a"; ``inf`` fails a ``max`` bound.

- ``xte_rms_m`` / ``xte_max_m`` / ``convergence_distance_m``: the field-run figures of
  :func:`tools.cosim.run_metrics.path_metrics` (RMS and peak after the first 30 m after engagement).
- ``angle_error_deg``, ``rate_achieved_rad_s``, ``max_spool_pct``, ``max_power_w``: the
  paper test mode's figures of :func:`tools.cosim.ramp.ramp_metrics` (final angle error: mean of the
  last 0.2 s against the target).
- ``overshoot_deg``: ramp mode, the largest front-axle angle beyond the target in the ramp's
  direction after engagement (0 if none).
- ``time_to_safe_s``: from the first injected fault's start to both the cut-off valve commanded
  closed and the spool drive at 0, as received by the plant.
- ``false_trips``: exits from ENGAGED (or entries to FAULT) broadcast before the first fault
  (the whole run if there is none).
- ``deadline_misses``: the firmware's deadline misses summed over its tasks.
- ``cpu_load_pct``: the firmware MCU's utilisation.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np

from tools.cosim.ramp import ramp_metrics
from tools.cosim.run_metrics import path_metrics

_PATH = ("xte_rms_m", "xte_max_m", "convergence_distance_m")
_RAMP = ("angle_error_deg", "rate_achieved_rad_s", "max_spool_pct", "max_power_w")

METRICS: dict[str, str] = {
    "xte_rms_m": "cross-track RMS after convergence (path modes)",
    "xte_max_m": "peak |cross-track| after convergence (path modes)",
    "convergence_distance_m": "distance to stay within 0.10 m of the path (path modes)",
    "angle_error_deg": "final front-axle angle error (ramp mode)",
    "overshoot_deg": "front-axle angle beyond the target (ramp mode)",
    "rate_achieved_rad_s": "front-axle rate achieved on the ramp (ramp mode)",
    "max_spool_pct": "peak spool travel, % of stroke (ramp mode)",
    "max_power_w": "peak hydraulic power (ramp mode)",
    "time_to_safe_s": "fault start -> cut-off closed and spool drive 0 at the plant",
    "false_trips": "trips before the first fault (or in a run without one)",
    "deadline_misses": "firmware task deadline misses",
    "cpu_load_pct": "firmware CPU load",
}


def _overshoot(sc: Any, trace: dict[str, np.ndarray]) -> float:
    if sc.ramp is None:
        return math.nan
    t = trace["t"]
    target = sc.target_angle
    after = t >= sc.engage_s
    beyond = np.sign(target) * (trace["front_axle_angle"][after] - target)
    return math.degrees(max(0.0, float(np.max(beyond)))) if beyond.size else 0.0


def _time_to_safe(res: Any) -> float:
    faults = res.scenario.faults
    if not faults:
        return math.nan
    t0 = faults[0].at_s
    closed = next((c[0] for c in res.commands if c[0] >= t0 and not c[2]), math.inf)
    neutral = next((c[0] for c in res.commands if c[0] >= t0 and c[1] == 0.0), math.inf)
    return max(closed, neutral) - t0


def _false_trips(res: Any) -> float:
    faults = res.scenario.faults
    t_end = faults[0].at_s if faults else math.inf
    n, engaged = 0, False
    for t, state, reason in res.states:
        if t >= t_end:
            break
        if state == 2:
            engaged = True
        elif state == 3 or (engaged and reason != 0):
            n += 1
            engaged = False
    return float(n)


def run_figures(res: Any, wanted: tuple[str, ...]) -> dict[str, float]:
    """The ``wanted`` metrics of one :class:`tools.cosim.engine.CosimResult`."""
    sc = res.scenario
    out: dict[str, float] = {}
    if any(m in _PATH for m in wanted):
        if sc.mode in ("path", "guidance"):
            out.update({k: v for k, v in path_metrics(sc, res.trace).items() if k in _PATH})
        else:
            out.update(dict.fromkeys(_PATH, math.nan))
    if any(m in _RAMP for m in wanted):
        if sc.mode == "ramp":
            out.update({k: v for k, v in ramp_metrics(sc, res.trace).items() if k in _RAMP})
        else:
            out.update(dict.fromkeys(_RAMP, math.nan))
    fw = res.firmware
    extra: dict[str, Callable[[], float]] = {
        "overshoot_deg": lambda: _overshoot(sc, res.trace),
        "time_to_safe_s": lambda: _time_to_safe(res),
        "false_trips": lambda: _false_trips(res),
        "deadline_misses": lambda: float(fw.get("deadline_misses", math.nan)),
        "cpu_load_pct": lambda: 100.0 * float(fw.get("cpu_load", math.nan)),
    }
    for m in wanted:
        if m in extra:
            out[m] = extra[m]()
    return {m: float(out[m]) for m in wanted}


def verdict(value: float, bound: str, limit: float) -> str:
    """The verdict of ``value`` against ``bound`` ``limit``: pass, fail or n/a (no figure)."""
    if math.isnan(value):
        return "n/a"
    ok = value <= limit if bound == "max" else value >= limit
    return "pass" if ok else "fail"
