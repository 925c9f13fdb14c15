"""Why the demo's maximum power hardly rises with engine speed: the candidate mechanisms, measured.

The study's field table (its Table 9) has the maximum hydraulic power from 235 to 1084 W over
the 18 cases, rising with engine speed and rate. ``ehpv demo`` gives 227 to 786 W with the
maximum at the end of each ramp, +2 % from 900 to 2200 rpm at 0.26 rad/s. This script runs the
four corner cases (900 / 2200 rpm x 16 deg at 0.16 / 54 deg at 0.26 rad/s, left turn) through
the firmware closed loop, as the demo does, once per candidate, each at or beyond its physical
bound, and prints the demo's figures in the study's window (:func:`tools.cosim.ramp.ramp_metrics`):

- ``nominal``: the plant and firmware as they are.
- ``step``: the controller's initial angular-velocity input applied at once (the test mode's
  acceleration limit off): the spool jumps to the feed-forward opening at engagement, the step
  the study's model drove ("spool position control step input").
- ``ef13``: the priority valve's EF line at 13 bar instead of 3 (the tractor circuit it feeds
  loaded by the excess flow); raises the stand-by pressure the start of control releases.
- ``tank10``: a back pressure of 10 bar on the EHPV's return path (the EF and the EHPV return
  sharing one return line): more than a return hose and filter give at the pump's 46 L/min
  (a few bar).
- ``flowforce``: the steady flow force on the priority spool's EF edge at 2200 rpm, F = 2 Cq
  cos(69 deg) A dp = 27 N (A = 7.4 mm^2 for 40 L/min at 73 bar, Cq 0.7), added to the spring
  preload (it acts to close the EF edge, like the spring).
- ``fluct``: the paper case's "field" fluctuations (README): the pump's flow ripple (20 % peak to
  peak, 11 teeth, its amplitude proportional to the pump flow, so growing with engine speed) and
  the priority valve's limit cycle (0.25 at 30 Hz).
- ``const+step``: the study's own kind of load, a constant axial load on the cylinder (its
  Table 4), at the end-of-ramp level of 0.26 rad/s (2050 N m), with the step input.

Past the study's window (which ends at the first arrival at the target) the script also gives
the largest power up to 0.5 s after that arrival and the largest angle reached: the 54 deg
cases steer to the axle's end stop (54 deg is 100 % of the maximum front-wheel angle), and a
run into the stop with the spool still open would make a pressure peak that grows with the
supply flow.

Run from the repository root (about 2 min on 2 cores, shared)::

    python docs/experiments/field_power_candidates.py
"""

from __future__ import annotations

import dataclasses
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent.parent))

from tools.cosim.engine import run_scenario
from tools.cosim.ramp import ramp_metrics
from tools.cosim.scenario import paper_case

STEP = {"guidance": {"test_ramp": {"accel_rad_s2": 1e6}}}
CANDIDATES = {
    "nominal": ({}, {}),
    "step": ({}, STEP),
    "ef13": ({"priority_valve.ef_back_pressure": 13.0}, {}),
    "tank10": ({"hose.tank_pressure": 10.0}, {}),
    "flowforce": ({"priority_valve.spring_preload": 154.301 + 27.0}, {}),
    "fluct": (
        {
            "effects.pump_ripple": 0.2,
            "effects.pump_ripple_teeth": 11.0,
            "effects.priority_instability": 0.25,
            "effects.priority_instability_frequency": 30.0,
        },
        {},
    ),
    "const+step": (
        {
            "steering_load.scrub_torque": 2050.0,
            "steering_load.scrub_gradient": 0.0,
            "steering_load.centring_stiffness": 0.0,
        },
        STEP,
    ),
}
CASES = ((900.0, 0.16, 16.0), (2200.0, 0.16, 16.0), (900.0, 0.26, 54.0), (2200.0, 0.26, 54.0))


def run(job: tuple[str, float, float, float]) -> tuple:
    name, rpm, rate, target = job
    over, fw = CANDIDATES[name]
    sc = paper_case(rpm, rate, target, "left")
    sc = dataclasses.replace(sc, plant_overrides={**(sc.plant_overrides or {}), **over})
    res = run_scenario(sc, fw or None)
    m = ramp_metrics(sc, res.trace)
    tr = res.trace
    start = (tr["t"] >= sc.engage_s) & (tr["t"] <= sc.engage_s + 0.3)
    first = float(np.max(tr["hydraulic_power"][start]))
    # past the window's end: the arrival, where the 54 deg cases meet the axle's end stop
    # (54 deg = 100 % of the maximum angle); from engagement to 0.5 s after the first arrival
    ang = np.abs(tr["front_axle_angle"])
    arrive = tr["t"][int(np.argmax(ang >= 0.99 * np.radians(target)))]
    upto = (tr["t"] >= sc.engage_s) & (tr["t"] <= arrive + 0.5)
    arrival = (float(np.max(tr["hydraulic_power"][upto])), float(np.degrees(ang.max())))
    trace = None
    if name == "nominal" and rate == 0.26:
        w = (tr["t"] >= sc.engage_s) & (tr["t"] <= sc.engage_s + 0.3 + 1e-9)
        trace = (tr["t"][w][::25] - sc.engage_s, tr["hydraulic_power"][w][::25],
                 tr["pressure_a"][w][::25] / 1e5, tr["flow_a"][w][::25] * 6e4)  # fmt: skip
    return job, m, first, trace, arrival


def main() -> None:
    jobs = [(n, *c) for n in CANDIDATES for c in CASES]
    with ProcessPoolExecutor(max_workers=2) as pool:
        out = list(pool.map(run, jobs))
    print("candidate   | 900/0.16 max mean | 2200/0.16 max mean | 900/0.26 max mean |"
          " 2200/0.26 max mean | gain 0.26 | max in first 0.3 s (4 cases) |"
          " max to arrival + 0.5 s, largest angle [deg] (4 cases)")  # fmt: skip
    for n in CANDIDATES:
        rows = [(m, f) for (j, m, f, _, _) in out if j[0] == n]
        arr = [a for (j, _, _, _, a) in out if j[0] == n]
        cells = " | ".join(
            f"{m['max_power_w']:5.0f} {m['mean_power_w']:4.0f} @{m['peak_time_s']:4.2f}s"
            for m, _ in rows
        )
        gain = rows[3][0]["max_power_w"] / rows[2][0]["max_power_w"]
        firsts = " ".join(f"{f:4.0f}" for _, f in rows)
        arrs = " ".join(f"{p:4.0f} {a:6.3f}" for p, a in arr)
        print(f"{n:11s} | {cells} | {gain:5.3f} | {firsts} | {arrs}")
    for j, _, _, trace, _ in out:
        if trace is None:
            continue
        print(
            f"\nnominal {j[1]:.0f} rpm, 0.26 rad/s, first 0.3 s: "
            "t [s], P [W], p_A [bar], Q_A [L/min]"
        )
        for row in zip(*trace, strict=True):
            print(
                "  " + "  ".join(f"{v:7.3f}" if i == 0 else f"{v:6.1f}" for i, v in enumerate(row))
            )


if __name__ == "__main__":
    main()
