"""``ehpv demo``: the paper's 18 cases closed loop; JSON shape and every target of the demo.

The power figures are taken in the study's window (engagement to the point of maximum power);
the whole-ramp figures are kept beside them.
"""

import json

import numpy as np
import pytest

from tools.cli import main
from tools.cosim.demo import (
    ENGINE_RPM,
    RATED_GAIN,
    STUDY_RANGES,
    STUDY_TOLERANCE,
    check_cases,
    power_summary,
)
from tools.cosim.ramp import ramp_metrics
from tools.cosim.scenario import paper_case


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    import contextlib
    import io

    plot = tmp_path_factory.mktemp("demo") / "demo.png"
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        rc = main(["demo", "--json", "--plot", str(plot)])
    assert rc == 0
    return json.loads(buf.getvalue()), plot


def _within(got, study):
    return abs(got - study) <= STUDY_TOLERANCE * study


def test_json_shape(demo):
    doc, _ = demo
    assert set(doc) == {"cases", "power", "sim_seconds", "wall_seconds"}
    assert len(doc["cases"]) == 18
    keys = {
        "engine_rpm",
        "rate_rad_s",
        "target_deg",
        "direction",
        "max_power_w",
        "mean_power_w",
        "peak_time_s",
        "max_power_ramp_w",
        "mean_power_ramp_w",
        "max_spool_pct",
        "angle_error_deg",
        "rate_achieved_rad_s",
    }
    for c in doc["cases"]:
        assert set(c) == keys
    assert {c["engine_rpm"] for c in doc["cases"]} == set(ENGINE_RPM)
    assert doc["sim_seconds"] > 80
    assert doc["power"] == power_summary(doc["cases"])


def test_study_window_is_engagement_to_the_maximum(demo):
    """Mean over the window <= its maximum; the peak lies within the steering phase."""
    doc, _ = demo
    for c in doc["cases"]:
        assert c["mean_power_w"] <= c["max_power_w"]
        ramp_s = np.radians(c["target_deg"]) / c["rate_rad_s"]
        assert 0.0 < c["peak_time_s"] <= ramp_s + 0.5
        assert c["mean_power_ramp_w"] <= c["max_power_ramp_w"]


def test_window_metrics_on_a_synthetic_trace():
    """A triangle of power from engagement: the maximum at its apex, the mean half of it."""
    sc = paper_case(900.0, 0.16, 16.0, "left")
    t = np.arange(0.0, sc.duration, 1e-3)
    ramp_s = np.radians(16.0) / 0.16
    peak = sc.engage_s + 0.5 * ramp_s
    power = np.clip(np.where(t < peak, t - sc.engage_s, 2 * peak - sc.engage_s - t), 0, None)
    ang = np.radians(16.0) * np.clip((t - sc.engage_s) / ramp_s, 0.0, 1.0)
    tr = {"t": t, "front_axle_angle": ang, "hydraulic_power": 100.0 * power,
          "spool_position": np.zeros_like(t)}  # fmt: skip
    m = ramp_metrics(sc, tr)
    assert m["peak_time_s"] == pytest.approx(0.5 * ramp_s, abs=2e-3)
    assert m["mean_power_w"] == pytest.approx(0.5 * m["max_power_w"], rel=0.01)
    assert m["mean_power_ramp_w"] == pytest.approx(0.5 * m["max_power_w"], rel=0.01)


def test_tracking_targets_met(demo):
    """Firmware + plant: final angle within 1 deg, rate within 10 %, spool opening < 50 %."""
    doc, _ = demo
    bad = [b for b in check_cases(doc["cases"]) if "power" not in b]
    assert not bad, "\n".join(bad)


def test_lowest_maximum_and_highest_mean_at_the_study_figures(demo):
    doc, _ = demo
    assert _within(doc["power"]["max_power_w"][0], STUDY_RANGES["max_power_w"][0])
    assert _within(doc["power"]["mean_power_w"][1], STUDY_RANGES["mean_power_w"][1])


def test_maximum_rises_with_engine_speed_and_rate(demo):
    doc, _ = demo
    bad = [b for b in check_cases(doc["cases"]) if "not rising" in b]
    assert not bad, "\n".join(bad)


@pytest.mark.xfail(
    strict=True,
    reason="known gap (docs/paper_case.md, field power): the maximum sits at the end of the "
    "ramp, set by the angle-dependent steering load, 760-790 W at 0.26 rad/s at every engine "
    "speed; no candidate mechanism lifts it within its physical bound",
)
def test_highest_maximum_and_rated_speed_gain_at_the_study_figures(demo):
    doc, _ = demo
    assert _within(doc["power"]["max_power_w"][1], STUDY_RANGES["max_power_w"][1])
    assert doc["power"]["max_gain_2200_900_at_026"] >= RATED_GAIN


@pytest.mark.xfail(
    strict=True,
    reason="known gap (docs/paper_case.md, field power): the window's end flips between the "
    "start-of-control peak and the end of the ramp where the two are within a few W (2200 rpm, "
    "0.16 rad/s: 102 W right, 208 W left); where the end of the ramp wins the window is the "
    "whole ramp (900 rpm, 0.16 rad/s: about 170 W)",
)
def test_lowest_mean_at_the_study_figure(demo):
    doc, _ = demo
    assert _within(doc["power"]["mean_power_w"][0], STUDY_RANGES["mean_power_w"][0])


def test_check_cases_reports_the_power_targets_it_misses():
    """The checker itself: a case set off the study's ends and not rising is reported."""
    cases = []
    for rpm in ENGINE_RPM:
        for rate, target in ((0.16, 16.0), (0.21, 38.0), (0.26, 54.0)):
            for d in ("left", "right"):
                p = 300.0 * rate / 0.16
                cases.append({"engine_rpm": rpm, "rate_rad_s": rate, "target_deg": target,
                              "direction": d, "max_power_w": p, "mean_power_w": 0.6 * p,
                              "max_spool_pct": 30.0, "angle_error_deg": 0.1,
                              "rate_achieved_rad_s": rate})  # fmt: skip
    bad = check_cases(cases)
    assert any("lowest max_power_w" in b for b in bad)  # 300 W, study 235
    assert any("highest max_power_w" in b for b in bad)  # 488 W, study 1084
    assert any("not rising with engine speed" in b for b in bad)
    assert any("2200 rpm / 900 rpm = 1.000" in b for b in bad)
    assert not any("not rising with steering rate" in b for b in bad)


def test_plot_written(demo):
    _, plot = demo
    assert plot.stat().st_size > 10_000
