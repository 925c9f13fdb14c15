"""``ehpv demo``: the reference paper's 18-case field test, closed loop over CAN in virtual time.

Engine speed 900 / 1400 / 2200 rpm x (16 deg at 0.16, 38 deg at 0.21, 54 deg at 0.26 rad/s) x
left / right. In each case the firmware's test mode ramps the target front-axle angle at the
given rate after engagement and holds it; the plant steers the stationary tractor. Per case:

- ``max_power_w`` / ``mean_power_w``: hydraulic power (paper Eq. 1, eta = 0.9) in the study's
  window: from the start of EHPV control (engagement) to the point of maximum power while the
  axle steers (up to its first arrival at the target; "evaluated up to the point where the EHPV
  reached its maximum power under steering angular velocity conditions"); ``peak_time_s`` is
  that point, from engagement;
- ``max_power_ramp_w`` / ``mean_power_ramp_w``: the same over the whole commanded ramp
  (engagement to target / rate);
- ``max_spool_pct``: the largest spool opening, % of the 4 mm stroke;
- ``angle_error_deg``: |front-axle angle - target| averaged over the last 0.2 s of the hold;
- ``rate_achieved_rad_s``: least-squares slope of the front-axle angle between 10 % and 90 % of
  its travel.

Targets: spool opening < 50 %, angle error <= 1 deg, rate within 10 % (each case); the study's
field table (its Table 9) over the 18 cases: maximum power 235 to 1084 W and mean 139 to 438 W,
each end within 10 %; the maximum rising with engine speed at each rate and with the rate at
each engine speed ("the maximum hydraulic power increased with higher engine speeds and larger
steering angular velocities"), at 0.26 rad/s at least 20 % more at 2200 than at 900 rpm (a lower
bound of ours: the study gives only the range and the trend). The mean is not required to rise:
"the average hydraulic power did not always follow this trend".
"""

from __future__ import annotations

import itertools
import math
import time
from concurrent.futures import ProcessPoolExecutor
from typing import Any

import click
import numpy as np

from plant.paper_matrix import DIRECTIONS, ENGINE_RPM, RATES, field_cases
from tools.cosim.ramp import STROKE, ramp_metrics
from tools.cosim.scenario import Scenario, paper_case
from tools.data.outputs import save_figure

TARGETS = {
    "max_spool_pct": (0.0, 50.0),
    "angle_error_deg": (0.0, 1.0),
    "rate_rel_error": (0.0, 0.10),
}
# The study's field figures over the 18 cases (Table 9, paper_facts.md), each end within 10 %.
STUDY_RANGES = {"max_power_w": (235.0, 1084.0), "mean_power_w": (139.0, 438.0)}
STUDY_TOLERANCE = 0.10
RATED_GAIN = 1.20  # at 0.26 rad/s: max power at 2200 rpm / at 900 rpm, at least (ours)


def paper_cases() -> list[Scenario]:
    """The 18 scenarios in the paper's order: rpm, then rate/target, then direction."""
    return [paper_case(rpm, rate, target, d) for rpm, rate, target, d in field_cases()]


def case_record(sc: Scenario, m: dict[str, float]) -> dict[str, Any]:
    """One entry of the demo JSON's ``cases`` list."""
    assert sc.ramp is not None
    return {
        "engine_rpm": round(sc.engine_speed * 30.0 / math.pi, 3),
        "rate_rad_s": sc.ramp["rate_rad_s"],
        "target_deg": sc.ramp["target_deg"],
        "direction": sc.ramp["direction"],
        "max_power_w": round(m["max_power_w"], 2),
        "mean_power_w": round(m["mean_power_w"], 2),
        "peak_time_s": round(m["peak_time_s"], 3),
        "max_power_ramp_w": round(m["max_power_ramp_w"], 2),
        "mean_power_ramp_w": round(m["mean_power_ramp_w"], 2),
        "max_spool_pct": round(m["max_spool_pct"], 3),
        "angle_error_deg": round(m["angle_error_deg"], 4),
        "rate_achieved_rad_s": round(m["rate_achieved_rad_s"], 5),
    }


def _tag(c: dict[str, Any]) -> str:
    return f"{c['engine_rpm']:.0f} rpm {c['target_deg']:.0f} deg {c['direction']}"


def power_summary(cases: list[dict[str, Any]]) -> dict[str, Any]:
    """The study's Table 9 figures of the cases: ranges of the maximum and mean power, and the
    gain of the maximum from 900 to 2200 rpm at 0.26 rad/s (the smaller of the two directions)."""
    low, rated, fastest = ENGINE_RPM[0], ENGINE_RPM[-1], RATES[-1]
    out: dict[str, Any] = {}
    for key in STUDY_RANGES:
        v = [c[key] for c in cases]
        out[key] = [round(min(v), 2), round(max(v), 2)]
    gains = []
    for d in DIRECTIONS:
        at = {c["engine_rpm"]: c["max_power_w"] for c in cases if c["rate_rad_s"] == fastest
              and c["direction"] == d}  # fmt: skip
        if at.get(low) and rated in at:
            gains.append(at[rated] / at[low])
    out["max_gain_2200_900_at_026"] = round(min(gains), 4) if gains else None
    return out


def check_cases(cases: list[dict[str, Any]]) -> list[str]:
    """Every target the cases miss, as readable lines (empty: all met)."""
    bad = []
    for c in cases:
        for key in ("max_spool_pct", "angle_error_deg"):
            lo, hi = TARGETS[key]
            if not (lo <= c[key] <= hi):
                bad.append(f"{_tag(c)}: {key} = {c[key]:g}, expected {lo:g} to {hi:g}")
        rel = abs(c["rate_achieved_rad_s"] - c["rate_rad_s"]) / c["rate_rad_s"]
        if rel > TARGETS["rate_rel_error"][1]:
            bad.append(
                f"{_tag(c)}: rate_achieved_rad_s = {c['rate_achieved_rad_s']:g}, expected "
                f"{c['rate_rad_s']:g} within 10 %"
            )
    summary = power_summary(cases)
    for key, ends in STUDY_RANGES.items():
        for end, got, study in zip(("lowest", "highest"), summary[key], ends, strict=True):
            if abs(got - study) > STUDY_TOLERANCE * study:
                bad.append(
                    f"{end} {key} over the cases = {got:g}, expected the study's {study:g} "
                    f"within 10 %"
                )
    # The maximum rises with engine speed (same rate and direction) and with rate (same rpm).
    key = "max_power_w"
    for rate in RATES:
        for d in DIRECTIONS:
            seq = [c[key] for c in cases if c["rate_rad_s"] == rate and c["direction"] == d]
            if any(b <= a for a, b in itertools.pairwise(seq)):
                bad.append(f"{key} at {rate} rad/s {d} not rising with engine speed: {seq}")
    for rpm in ENGINE_RPM:
        for d in DIRECTIONS:
            seq = [c[key] for c in cases if c["engine_rpm"] == rpm and c["direction"] == d]
            if any(b <= a for a, b in itertools.pairwise(seq)):
                bad.append(f"{key} at {rpm:.0f} rpm {d} not rising with steering rate: {seq}")
    gain = summary["max_gain_2200_900_at_026"]
    if gain is not None and gain < RATED_GAIN:
        bad.append(
            f"max_power_w at 0.26 rad/s: 2200 rpm / 900 rpm = {gain:.3f}, expected at least "
            f"{RATED_GAIN:g}"
        )
    return bad


def _run_case(sc: Scenario) -> Any:
    # lazy: the closed loop loads the numba plant, the firmware and python-can
    from tools.cosim.engine import run_scenario

    return run_scenario(sc)


def run_demo(progress: bool = False, jobs: int = 1) -> tuple[dict[str, Any], list]:
    """Run the 18 cases (``jobs`` worker processes); return the JSON document and the results.

    Each case is an independent deterministic run, so the figures do not depend on ``jobs``.
    """
    t0 = time.perf_counter()
    scenarios = paper_cases()
    if jobs > 1:
        with ProcessPoolExecutor(max_workers=jobs) as pool:
            results = list(pool.map(_run_case, scenarios))
    else:
        results = []
    cases, sim = [], 0.0
    for i, sc in enumerate(scenarios):
        if jobs <= 1:
            results.append(_run_case(sc))
        res = results[i]
        sim += res.sim_seconds
        cases.append(case_record(sc, ramp_metrics(sc, res.trace)))
        if progress:
            c = cases[-1]
            click.echo(
                f"  {c['engine_rpm']:6.0f} rpm {c['target_deg']:4.0f} deg {c['rate_rad_s']:.2f} "
                f"rad/s {c['direction']:5s}  max {c['max_power_w']:7.1f} W at "
                f"{c['peak_time_s']:5.2f} s  mean {c['mean_power_w']:6.1f} W  spool "
                f"{c['max_spool_pct']:5.1f} %  err "
                f"{c['angle_error_deg']:.3f} deg  rate {c['rate_achieved_rad_s']:.3f} rad/s",
                err=True,
            )
    doc = {
        "cases": cases,
        "power": power_summary(cases),
        "sim_seconds": round(sim, 3),
        "wall_seconds": round(time.perf_counter() - t0, 3),
    }
    return doc, results


def _plot_power_summary(axes, results: list) -> None:
    """Top row: max and mean power (study window) against engine speed per rate, the study's
    ranges drawn in; the first 0.3 s of EHPV control at 900 and 2200 rpm, 0.26 rad/s."""
    cases = [case_record(r.scenario, ramp_metrics(r.scenario, r.trace)) for r in results]
    colors = dict(zip(RATES, ("tab:green", "tab:purple", "tab:brown"), strict=True))
    for ax, key in zip(axes[:2], STUDY_RANGES, strict=True):
        lo, hi = STUDY_RANGES[key]
        for end in (lo, hi):
            ax.axhspan(end * (1 - STUDY_TOLERANCE), end * (1 + STUDY_TOLERANCE), color="0.85")
            ax.axhline(end, color="k", lw=0.8, ls=":")
        for rate in RATES:
            for d, style in (("left", "-o"), ("right", "--s")):
                pts = [(c["engine_rpm"], c[key]) for c in cases
                       if c["rate_rad_s"] == rate and c["direction"] == d]  # fmt: skip
                if pts:
                    x, y = zip(*sorted(pts), strict=True)
                    ax.plot(x, y, style, c=colors[rate], ms=4, label=f"{rate} rad/s {d}")
        what = "maximum" if key == "max_power_w" else "mean (engagement to the maximum)"
        ax.set_title(f"{what} power; study {lo:g} to {hi:g} W (band: 10 %)", fontsize=9)
        ax.set_xlabel("engine speed [rpm]")
        ax.set_xticks(ENGINE_RPM)
    axes[0].set_ylabel("hydraulic power [W]")
    axes[0].legend(fontsize=6, ncol=2)
    ax = axes[2]
    for res in results:
        sc = res.scenario
        rpm = round(sc.engine_speed * 30 / math.pi)
        if sc.ramp["rate_rad_s"] != RATES[-1] or rpm not in (ENGINE_RPM[0], ENGINE_RPM[-1]):
            continue
        tr = res.trace
        w = (tr["t"] >= sc.engage_s - 0.02) & (tr["t"] <= sc.engage_s + 0.3)
        style = "-" if sc.ramp["direction"] == "left" else "--"
        color = "tab:blue" if rpm == ENGINE_RPM[0] else "tab:red"
        ax.plot(tr["t"][w] - sc.engage_s, tr["hydraulic_power"][w], style, c=color, lw=0.9,
                label=f"{rpm} rpm {sc.ramp['direction']}")  # fmt: skip
    ax.set_title("first 0.3 s of EHPV control, 0.26 rad/s", fontsize=9)
    ax.set_xlabel("time from engagement [s]")
    ax.legend(fontsize=7)


def plot_demo(results: list, path: str, force: bool = False) -> None:
    """Power against engine speed per rate (with the study's ranges) and the start of control;
    below, front-axle angle, hydraulic power and spool opening of every case over time."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(4, 3, figsize=(15, 13))
    _plot_power_summary(axes[0], results)
    for res in results:
        sc = res.scenario
        col = RATES.index(sc.ramp["rate_rad_s"])
        tr = res.trace
        rpm = sc.engine_speed * 30 / math.pi
        style = "-" if sc.ramp["direction"] == "left" else "--"
        color = dict(zip(ENGINE_RPM, ("tab:blue", "tab:orange", "tab:red"), strict=True))[
            round(rpm)
        ]
        lbl = f"{rpm:.0f} rpm {sc.ramp['direction']}"
        axes[1, col].plot(tr["t"], np.degrees(tr["front_axle_angle"]), style, c=color, label=lbl)
        axes[2, col].plot(tr["t"], tr["hydraulic_power"], style, c=color, lw=0.8)
        axes[3, col].plot(tr["t"], tr["spool_position"] / STROKE * 100, style, c=color, lw=0.8)
        axes[1, col].set_title(f"{sc.ramp['target_deg']:.0f} deg at {sc.ramp['rate_rad_s']} rad/s")
    axes[1, 0].set_ylabel("front-axle angle [deg]")
    axes[2, 0].set_ylabel("hydraulic power [W]")
    axes[3, 0].set_ylabel("spool opening [% of 4 mm]")
    for ax in axes[3]:
        ax.set_xlabel("time [s]")
    for col in range(3):
        for row in (1, 2):
            axes[row, col].sharex(axes[3, col])
    axes[1, 0].legend(fontsize=7)
    for ax in axes.flat:
        ax.grid(alpha=0.3)
    fig.suptitle("ehpv demo: paper test matrix, closed loop over CAN in virtual time")
    fig.tight_layout()
    save_figure(fig, path, force, dpi=110)
    plt.close(fig)
