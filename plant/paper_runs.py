"""The reference paper's simulation tests, run on this plant.

* Priority-valve control flow (paper Fig. 6/7): CF against engine speed at EHPV spool openings of
  25/50/75 %, the full-stroke point (engine speed where the priority spool reaches its stroke),
  and CF against oil temperature (full opening, rated speed).
* Spool step responses (paper Fig. 8, Table 8): spool steps to 25/50/75 % of 4 mm at 900/1400/
  2200 rpm; rise time 10-90 %, settling time (5 % band), overshoot (Eq. 2), steady state of the
  flow, pressure and hydraulic power (Eq. 1) in hose A.
* The field test on the stationary tractor (ramps to 16/38/54 deg at 0.16/0.21/0.26 rad/s) with
  a plain angle loop standing in for the firmware: hydraulic power and spool opening.

The cases and timings are those of :mod:`plant.paper_matrix`.

As in the paper's AMESim model the actuator carries a constant axial load for the first two
tests (its Table 4 "estimated axial load"; here ``PAPER_AXIAL_LOAD``, an assumption calibrated
with the step tests) so that a steady state exists.

Where the step overshoot comes from in this model: with the EHPV closed the load-sense line is
drained and the excess flow leaves through the priority valve's EF edge, which at full stroke
throttles it; the stand-by pressure in the pump and CF lines therefore grows with the square of
the pump flow (about 10 / 25 / 60 bar at 900 / 1400 / 2200 rpm). When the spool steps open,
that stored pressure and the surplus pump flow drive a burst through the metering edge into the
compliant hose while the priority spool (slowed by its pilot damping orifice) moves back to
regulate: little at idle, where the pump hardly exceeds the demand, large at rated speed. The
lightly damped solenoid-spool response adds to it: a step to 75 % (3 mm) overshoots to about
4.3 mm, past the rated 4 mm stroke, so the EHPV's mechanical stop sits beyond it
(``ehpv.overtravel``); a stop at exactly 4 mm would clip the spool's overshoot at 75 % only and
cut that case's flow overshoot at 2200 rpm from about 14 % to 9 %. The cylinder's reflected
wheel inertia makes the pressure overshoot larger than the flow overshoot. This is the paper's
"supply flow / fluid inertia / low damping" explanation expressed with the components of the
circuit.
"""

from __future__ import annotations

import math

import numpy as np

from plant.paper_matrix import PLANT_RAMP, PRIORITY_OPENINGS, STEP_OPENINGS, STEP_SPEEDS
from plant.params import PlantParams
from plant.solve.batch import run_open_loop, settled_state

RPM = math.pi / 30.0  # rpm -> rad/s
LPM = 60000.0  # m^3/s -> L/min
PAPER_AXIAL_LOAD = 3650.0  # N, assumption (the value of the paper's Table 4 is not known)
PAPER_OIL_TEMP = 313.15  # K (40 C), assumption: the paper's reference oil temperature
# The stand-by burst of a spool step lasts a few ms: the reproduction integrates at 0.25 ms,
# where its overshoots agree with the Radau reference; the real-time plant runs at 1 ms.
STEP_TEST_INTEGRATOR_STEP = 0.25e-3  # s


def paper_load(params: PlantParams, axial_load: float | None = None) -> PlantParams:
    """Parameters with the tyre load replaced by a constant axial load [N] on the cylinder."""
    axial_load = PAPER_AXIAL_LOAD if axial_load is None else axial_load
    lever = 0.5 * params["cylinder.stroke"] / params["linkage.max_angle"]
    return params.replace(
        {
            "steering_load.scrub_torque": axial_load * lever,
            "steering_load.scrub_gradient": 0.0,
            "steering_load.centring_stiffness": 0.0,
        }
    )


def _steady_run(params, rpm, spool_pct, oil_temp, duration=1.0):
    """Spool held open from rest, cylinder starting near the retracted end; last 30 % averaged."""
    stroke = params["ehpv.stroke"]
    x0 = -0.5 * params["cylinder.stroke"] + 0.01
    z0 = settled_state(params, rpm * RPM, oil_temp, x0)
    t = np.arange(0.0, duration + 1e-9, 1e-3)
    r = run_open_loop(params, t, spool_pct / 100.0 * stroke, rpm * RPM, oil_temp, initial_state=z0)
    w = t >= 0.7 * duration
    return {
        "control_flow": float(np.mean(r["control_flow"][w])),
        "priority_spool": float(np.mean(r["priority_spool"][w])),
        "flow_a": float(np.mean(r["flow_a"][w])),
        "pressure_a": float(np.mean(r["pressure_a"][w])),
        "control_pressure": float(np.mean(r["control_pressure"][w])),
    }


def full_stroke_rpm(
    params: PlantParams, spool_pct: float, oil_temp: float = PAPER_OIL_TEMP, lo=600.0, hi=3200.0
) -> float:
    """Engine speed [rpm] at which the priority spool reaches its stroke (bisection, 2 rpm)."""
    ys = params["priority_valve.stroke"] - 1e-6

    def reached(rpm):
        return _steady_run(params, rpm, spool_pct, oil_temp)["priority_spool"] >= ys

    if not reached(hi):
        return float("nan")
    if reached(lo):
        return lo
    while hi - lo > 2.0:
        mid = 0.5 * (lo + hi)
        if reached(mid):
            hi = mid
        else:
            lo = mid
    return 0.5 * (lo + hi)


def priority_report(params: PlantParams, speed_step: float = 100.0) -> dict:
    """The ``ehpv priority`` figures: full-stroke points, CF vs speed, CF vs temperature."""
    p = paper_load(params)
    out = {"full_stroke_rpm": {}, "flow_vs_speed": [], "flow_vs_temperature": []}
    for s in PRIORITY_OPENINGS:
        out["full_stroke_rpm"][f"{s:.0f}"] = round(full_stroke_rpm(p, s), 1)
    for s in PRIORITY_OPENINGS:
        for rpm in np.arange(600.0, 2800.0 + 1e-9, speed_step):
            r = _steady_run(p, float(rpm), s, PAPER_OIL_TEMP)
            out["flow_vs_speed"].append(
                {
                    "engine_rpm": float(rpm),
                    "spool_pct": s,
                    "control_flow_lpm": round(r["control_flow"] * LPM, 3),
                }
            )
    for temp_c in range(20, 101, 10):
        out["flow_vs_temperature"].append(
            {
                "oil_temp_c": float(temp_c),
                "control_flow_lpm": round(control_flow_at(p, temp_c) * LPM, 3),
            }
        )
    return out


def control_flow_at(params: PlantParams, oil_temp_c: float, rpm: float = 2200.0, spool_pct=100.0):
    """Steady CF [m^3/s] at an oil temperature [C] (full EHPV opening, rated speed)."""
    return _steady_run(params, rpm, spool_pct, oil_temp_c + 273.15)["control_flow"]


# ---------------------------------------------------------------- step responses
def step_run(
    params: PlantParams,
    rpm: float,
    spool_pct: float,
    oil_temp: float = PAPER_OIL_TEMP,
    t_step: float = 0.1,
    duration: float = 1.0,
    dt: float = 1e-3,
) -> dict:
    """Spool step to ``spool_pct`` of the stroke at ``t_step`` from rest (cylinder at the right
    end), constant axial load; returns the run (arrays) with 'time' from the step."""
    p = paper_load(params)
    p = p.replace(
        {
            "integrator.step": min(p["integrator.step"], STEP_TEST_INTEGRATOR_STEP),
            "integrator.newton_tolerance": min(p["integrator.newton_tolerance"], 1e-5),
        }
    )
    x0 = -0.5 * p["cylinder.stroke"] + 0.01
    z0 = settled_state(p, rpm * RPM, oil_temp, x0)
    t = np.arange(0.0, duration + 1e-9, dt)
    x = np.where(t >= t_step - 1e-12, spool_pct / 100.0 * p["ehpv.stroke"], 0.0)
    r = run_open_loop(p, t, x, rpm * RPM, oil_temp, initial_state=z0)
    r["t_step"] = t_step
    return r


def response_metrics(t: np.ndarray, y: np.ndarray, t_step: float, ss_window: float = 0.2):
    """Rise time 10-90 %, settling time (5 % band), overshoot (Eq. 2), steady state.

    Steady state = mean over the last ``ss_window`` s; times from the step instant.
    """
    w = t >= t[-1] - ss_window
    ss = float(np.mean(y[w]))
    after = t >= t_step
    ta, ya = t[after] - t_step, y[after]
    if ss == 0.0 or not np.isfinite(ss):
        return {"rise_time_s": None, "settling_time_s": None, "overshoot_pct": None,
                "steady_state": ss}  # fmt: skip
    s = np.sign(ss)
    yn = ya * s
    ssn = abs(ss)
    i10 = np.argmax(yn >= 0.1 * ssn)
    i90 = np.argmax(yn >= 0.9 * ssn)
    rise = float(ta[i90] - ta[i10]) if yn[i90] >= 0.9 * ssn else None
    outside = np.nonzero(np.abs(yn - ssn) > 0.05 * ssn)[0]
    if outside.size == 0:
        settle = 0.0
    elif outside[-1] + 1 < ta.size - int(0.5 * np.count_nonzero(w)):
        settle = float(ta[outside[-1] + 1])
    else:
        settle = None  # still outside the band near the end of the window: not settled
    overshoot = float((np.max(yn) - ssn) / ssn * 100.0)
    return {
        "rise_time_s": rise,
        "settling_time_s": settle,
        "overshoot_pct": max(overshoot, 0.0),
        "steady_state": ss,
    }


def step_case(params: PlantParams, rpm: float, spool_pct: float) -> dict:
    """Metrics of one step case in engineering units (L/min, bar, W)."""
    r = step_run(params, rpm, spool_pct)
    t, ts = r["time"], r["t_step"]
    case = {"engine_rpm": rpm, "spool_pct": spool_pct}
    for name, key, scale in (
        ("flow", "flow_a", LPM),
        ("pressure", "pressure_a", 1e-5),
        ("power", "hydraulic_power", 1.0),
    ):
        m = response_metrics(t, r[key] * scale, ts)
        case[name] = {k: (round(v, 4) if isinstance(v, float) else v) for k, v in m.items()}
    return case


def step_report(params: PlantParams) -> dict:
    """The ``ehpv step`` figures: all nine cases."""
    return {"cases": [step_case(params, rpm, s) for rpm in STEP_SPEEDS for s in STEP_OPENINGS]}


# ---------------------------------------------------------------- field-like closed loop


def field_ramp(
    params: PlantParams,
    rpm: float,
    target_deg: float,
    rate: float,
    direction: float = 1.0,
    oil_temp: float = PAPER_OIL_TEMP,
    hold: float = PLANT_RAMP.hold_s,
    dt: float = 1e-3,
) -> dict:
    """The paper's field test on the stationary tractor, with a plain P + feed-forward angle
    loop standing in for the firmware: front-axle angle ramps to ``target_deg`` at ``rate``
    [rad/s] (left for direction +1), then holds for ``hold`` s. Returns hydraulic-power
    statistics [W] over the run and the largest spool opening [fraction of stroke]."""
    from plant.model import Plant

    plant = Plant(params, engine_speed=rpm * RPM, oil_temp=oil_temp)
    stroke = params["ehpv.stroke"]
    area = math.pi / 4 * (params["cylinder.bore"] ** 2 - params["cylinder.rod"] ** 2)
    lever = 0.5 * params["cylinder.stroke"] / params["linkage.max_angle"]
    overlap = params["ehpv.overlap_pa"]
    gain = 24.33 / LPM / (stroke - overlap)  # m^3/s per m of opening at the LS margin
    target = math.radians(target_deg) * direction
    t_ramp = abs(target) / rate
    n = round((t_ramp + hold) / dt)
    power = np.empty(n)
    opening = np.empty(n)
    angle = np.empty(n)
    for k in range(n):
        t = k * dt
        ref = direction * min(rate * t, abs(target))
        w_ref = direction * rate if t < t_ramp else 0.0
        o = plant.outputs()
        x_ff = (area * lever * abs(w_ref) / gain + overlap) * np.sign(w_ref) if w_ref else 0.0
        x = x_ff + 0.04 * (ref - o["front_axle_angle"])  # 40 mm/rad P gain
        x = max(-stroke, min(stroke, x))
        plant.set_inputs(solenoid_drive=x / stroke)
        plant.advance(dt)
        o = plant.outputs()
        power[k] = o["hydraulic_power"]
        opening[k] = abs(o["spool_position"]) / stroke
        angle[k] = o["front_axle_angle"]
    return {
        "max_power_w": float(np.max(power)),
        "mean_power_w": float(np.mean(power)),
        "max_opening": float(np.max(opening)),
        "final_angle_deg": float(math.degrees(angle[-1])),
    }
