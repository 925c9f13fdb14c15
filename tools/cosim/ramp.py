"""The figures of one closed-loop ramp test: power, spool opening, angle error, achieved rate.

Shared by ``ehpv demo`` (the 18 cases), ``ehpv run`` (a ramp scenario) and the real-time HIL
(its result beside the virtual-time reference): hydraulic power is the paper's Eq. 1
(eta = 0.9), the spool opening is a share of the 4 mm stroke, the achieved rate the
least-squares slope of the front-axle angle between 10 % and 90 % of its travel.
"""

from __future__ import annotations

import math

import numpy as np

from tools.cosim.scenario import Scenario

STROKE = 0.004  # m


def ramp_metrics(sc: Scenario, trace: dict[str, np.ndarray]) -> dict[str, float]:
    """The demo's per-case figures from a ramp scenario's trace (see the module docstring)."""
    assert sc.ramp is not None
    t = trace["t"]
    ang = trace["front_axle_angle"]
    power = trace["hydraulic_power"]
    target = sc.target_angle
    rate = sc.ramp["rate_rad_s"]
    t_ramp_end = sc.engage_s + abs(target) / rate
    ramp = (t >= sc.engage_s) & (t <= t_ramp_end)
    a0 = float(ang[np.searchsorted(t, sc.engage_s)])
    travel = (ang - a0) / (target - a0)
    i10 = int(np.argmax(travel >= 0.1)) if np.any(travel >= 0.1) else 0
    i90 = int(np.argmax(travel >= 0.9)) if np.any(travel >= 0.9) else len(t) - 1
    slope = float(np.polyfit(t[i10:i90], ang[i10:i90], 1)[0]) if i90 - i10 >= 3 else 0.0
    hold = t >= t[-1] - 0.2
    err = abs(float(np.mean(ang[hold])) - target)
    # The study's window: from the start of EHPV control (engagement) up to the point of
    # maximum power while the axle steers ("under steering angular velocity conditions"), i.e.
    # before it first arrives at the target (99 % of the travel): the in-position hold that
    # follows is not part of the test and its small corrections must not count as its peak.
    i0 = min(int(np.searchsorted(t, sc.engage_s)), len(t) - 1)
    i_arrive = int(np.argmax(travel >= 0.99)) if np.any(travel >= 0.99) else len(t) - 1
    i_arrive = max(i_arrive, i0)
    i_peak = i0 + int(np.argmax(power[i0 : i_arrive + 1]))
    return {
        "max_power_w": float(power[i_peak]),
        "mean_power_w": float(np.mean(power[i0 : i_peak + 1])),
        "peak_time_s": float(t[i_peak] - sc.engage_s),
        "max_power_ramp_w": float(np.max(power[ramp])) if np.any(ramp) else 0.0,
        "mean_power_ramp_w": float(np.mean(power[ramp])) if np.any(ramp) else 0.0,
        "max_spool_pct": float(np.max(np.abs(trace["spool_position"])) / STROKE * 100.0),
        "angle_error_deg": math.degrees(err),
        "rate_achieved_rad_s": abs(slope),
    }
