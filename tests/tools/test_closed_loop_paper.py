"""The paper's test-mode case closed over CAN in virtual time: frames, targets, reproducibility."""

import math

import numpy as np
import pytest

from tools.cosim.engine import run_scenario
from tools.cosim.ramp import ramp_metrics
from tools.cosim.scenario import paper_case


@pytest.fixture(scope="module")
def case():
    return run_scenario(paper_case(1400.0, 0.21, 38.0, "left"))


def test_loop_runs_through_the_frames(case):
    # Both buses carried traffic at their rates; nothing was rejected on either side.
    sim = case.sim_seconds
    io = case.buses["steering_io"]
    tr = case.buses["tractor"]
    # LVDT + SolenoidDrive at 1 kHz, CutoffCommand at 100 Hz at least
    assert io["frames_delivered"] >= 2.1 * 1000 * sim * 0.95
    # wheel angles, VDC2, EEC1 at 100 Hz at least
    assert tr["frames_delivered"] >= 4 * 100 * sim * 0.95
    for bus in case.firmware["can"].values():
        assert bus["rx_overflow"] == 0
        rej = {k: v for k, v in bus["codec_rejections"].items() if v}
        assert not rej, rej
    assert case.firmware["e2e_errors"] == 0
    assert case.firmware["deadline_misses"] == 0
    assert 0.0 < case.firmware["cpu_load"] < 1.0


def test_ramp_reaches_the_target_at_the_commanded_rate(case):
    m = ramp_metrics(case.scenario, case.trace)
    assert m["angle_error_deg"] <= 1.0
    assert abs(m["rate_achieved_rad_s"] - 0.21) / 0.21 <= 0.10
    assert m["max_spool_pct"] < 50.0
    # the left turn is positive
    assert case.trace["front_axle_angle"][-1] > math.radians(37.0)


def test_engaged_without_a_trip(case):
    hist = [(t, a, b, r) for t, a, b, r in case.firmware["history"]]
    assert [h[2] for h in hist] == ["READY", "ENGAGED"]
    # the plant saw the cut-off opened by the firmware, and the firmware sent it over CAN
    assert case.trace["cutoff_cmd"][-1] == 1.0


def test_rerun_is_bit_identical(case):
    again = run_scenario(paper_case(1400.0, 0.21, 38.0, "left"))
    assert again.trace_hash() == case.trace_hash()
    assert np.array_equal(again.trace["pressure_a"], case.trace["pressure_a"])


def test_right_turn_mirrors_left():
    res = run_scenario(paper_case(900.0, 0.16, 16.0, "right"))
    m = ramp_metrics(res.scenario, res.trace)
    assert res.trace["front_axle_angle"][-1] < 0.0
    assert m["angle_error_deg"] <= 1.0
