"""The residual account on synthetic records: noise is noise, and each shape is told apart."""

from __future__ import annotations

import math

import numpy as np
import pytest

from plant.sensor_effects import first_order_lag, inverse_lag
from plant.sensors import apparent_frequency
from tools.data.datafiles import Run
from tools.diagnosis.residual_account import account, hold_step

FS = 1000.0
CH = ("pressure_a", "flow_a", "wheel_angle_left")
NOISE = {"pressure_a": 1e4, "flow_a": 1e-6, "wheel_angle_left": 1e-3}


def runs_and_sims(seed: int, rpms=(900.0, 1400.0, 2200.0), n=4000, change=None):
    """Three records: a ramp-and-hold manoeuvre, white sensor noise on the measurement, the
    simulation noise-free; ``change(channel, t, sim, rpm)`` is added to a measured channel."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) / FS
    ramp = np.clip((t - 0.5) / 2.0, 0.0, 1.0)
    runs, sims = [], []
    for rpm in rpms:
        sim = {
            "pressure_a": 5e5 + 40e5 * ramp,
            "flow_a": 1e-4 * np.gradient(ramp, t) + 1e-5,
            "wheel_angle_left": 0.6 * ramp,
        }
        sim["wheel_angle_right"] = sim["wheel_angle_left"]
        data = {c: sim[c] + rng.normal(0.0, NOISE[c], n) for c in CH}
        data["wheel_angle_right"] = data["wheel_angle_left"]
        data["engine_speed"] = np.full(n, rpm * math.pi / 30.0)
        if change:
            for c in CH:
                data[c] = data[c] + change(c, t, sim[c], rpm)
        runs.append(Run(f"r{rpm:g}", t, data))
        sims.append(sim)
    return runs, sims


@pytest.mark.parametrize("seed", range(5))
def test_noise_alone_is_not_significant(seed):
    runs, sims = runs_and_sims(seed)
    acc = account(runs, sims, CH)
    assert acc["unexplained"] == [], acc["unexplained"]
    for c in CH:
        assert acc["channels"][c]["ratio"] == pytest.approx(1.0, abs=0.05)


def test_a_lag_on_one_channel_is_named_there_with_its_time_constant():
    def lagged(c, t, sim, rpm):
        return first_order_lag(sim, 1.0 / FS, 0.015) - sim if c == "pressure_a" else 0.0

    acc = account(*runs_and_sims(1, change=lagged), CH)
    (row,) = acc["unexplained"]
    assert row["channels"] == ["pressure_a"] and row["scope"] == "one sensor"
    assert row["looks_like"].startswith("pressure_a only: lag-like")
    assert acc["channels"]["pressure_a"]["lag_like_ms"] == pytest.approx(15.0, rel=0.1)


def test_an_aliased_engine_order_and_a_fixed_hum_are_told_apart():
    def ripple(c, t, sim, rpm):  # order 16: 587 Hz at 2200 rpm shows at 413 Hz
        return 2e-6 * np.sin(2 * math.pi * 16 * rpm / 60 * t) if c == "flow_a" else 0.0

    acc = account(*runs_and_sims(2, change=ripple), CH)
    pk = acc["channels"]["flow_a"]["peak"]
    assert pk["engine_order"] == 16, pk
    assert pk["freq_per_run_hz"][2] == pytest.approx(apparent_frequency(16 * 2200 / 60, FS), abs=1)

    def hum(c, t, sim, rpm):
        return 3e4 * np.sin(2 * math.pi * 50.0 * t) if c == "pressure_a" else 0.0

    acc = account(*runs_and_sims(3, change=hum), CH)
    pk = acc["channels"]["pressure_a"]["peak"]
    assert pk["fixed_frequency"] and pk["engine_order"] is None, pk
    assert "periodic at 50.00 Hz in every run" in acc["unexplained"][0]["looks_like"]


def test_an_offset_is_found_although_it_is_white():
    def off(c, t, sim, rpm):
        return math.radians(0.3) if c == "wheel_angle_left" else 0.0

    acc = account(*runs_and_sims(4, change=off), CH)
    (row,) = acc["unexplained"]
    assert row["channels"] == ["wheel_angle_left"] and "offset-like" in row["looks_like"]
    assert acc["channels"]["wheel_angle_left"]["offset"] == pytest.approx(0.3, rel=0.05)


def test_apparent_frequency_folds_at_nyquist():
    assert apparent_frequency(587.0, 1000.0) == pytest.approx(413.0)
    assert apparent_frequency(1050.0, 1000.0) == pytest.approx(50.0)
    assert apparent_frequency(300.0, 1000.0) == pytest.approx(300.0)


def test_inverse_lag_undoes_the_lag_and_hold_step_finds_the_hold():
    x = np.random.default_rng(5).normal(size=500)
    y = first_order_lag(x, 1e-3, 0.02)
    assert np.allclose(inverse_lag(y, 1e-3, 0.02)[1:], x[1:])
    held = np.repeat(np.random.default_rng(6).normal(size=50), 10)
    assert hold_step(held) == 10 and hold_step(x) == 1


def test_matched_frequency_refits_a_limit_cycle_the_model_has_slightly_off():
    """The model's oscillation at 30.019 Hz (amplitude-modulated over each record, its own
    phase), the data's at 30 Hz with the pump's ripple and white noise beside it: the refit
    lands within 2 mHz of 30 Hz."""
    from tools.diagnosis.signatures import matched_frequency

    rng = np.random.default_rng(8)
    records = []
    for length in (3.25, 4.66, 5.13):
        t = np.arange(0.0, length, 1.0 / FS)
        a = 1.0 + 0.5 * np.sin(2 * math.pi * 0.3 * t)  # the level follows the operating point
        data = a * np.sin(2 * math.pi * 30.0 * t + rng.uniform(0, 2 * math.pi))
        data += 0.5 * np.sin(2 * math.pi * 165.0 * t) + rng.normal(0.0, 1.0, t.size)
        model = 0.9 * a * np.sin(2 * math.pi * 30.019 * t + 1.0)
        records.append((t, [(data, model, 1.0)]))
    assert matched_frequency(records, 30.019) == pytest.approx(30.0, abs=2e-3)
    assert matched_frequency(records, 30.019, 10.0, 29.99) == 29.99  # clipped to the range
