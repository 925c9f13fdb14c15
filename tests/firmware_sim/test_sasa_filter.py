"""SASA fusion: inverse Ackermann, the Kalman filter against filterpy, innovation gating."""

import math

import numpy as np
import pytest
from filterpy.common import Q_continuous_white_noise
from filterpy.kalman import KalmanFilter

from firmware_sim.config import load_firmware_config
from firmware_sim.sasa_filter import (
    ColumnRate,
    SasaFilter,
    axle_from_left,
    axle_from_right,
    wheels_from_axle,
)

TRACK, L = 1.68, 2.65


@pytest.mark.parametrize("deg", [-54, -30, -5, 0, 0.3, 16, 38, 54])
def test_inverse_ackermann_round_trip(deg):
    d = math.radians(deg)
    left, right = wheels_from_axle(d, TRACK, L)
    assert axle_from_left(left, TRACK, L) == pytest.approx(d, abs=1e-12)
    assert axle_from_right(right, TRACK, L) == pytest.approx(d, abs=1e-12)
    if deg > 0:
        assert left > d > right  # left wheel is the inner one in a left turn


def test_ackermann_geometry_by_hand():
    # left turn, axle 30 deg: rear-axle turn radius R = L / tan 30; inner wheel sees R - b/2
    d = math.radians(30)
    r = L / math.tan(d)
    left, right = wheels_from_axle(d, TRACK, L)
    assert left == pytest.approx(math.atan(L / (r - TRACK / 2)))
    assert right == pytest.approx(math.atan(L / (r + TRACK / 2)))


def _cfg(**kw):
    return load_firmware_config(overrides={"sasa_filter": kw} if kw else None).sasa_filter


def test_filter_equals_filterpy_reference():
    cfg = _cfg()
    kf = SasaFilter(cfg, TRACK, L)
    rng = np.random.default_rng(0)
    dt = 0.01
    truth = [0.3 * math.sin(0.8 * k * dt) for k in range(300)]
    ref = None
    for k, d in enumerate(truth):
        left, right = wheels_from_axle(d, TRACK, L)
        left += rng.normal(0, 0.002)
        right += rng.normal(0, 0.002)
        x = kf.step(k * dt, left, right)
        zl, zr = axle_from_left(left, TRACK, L), axle_from_right(right, TRACK, L)
        r = cfg.wheel_sensor_std_rad**2
        if ref is None:
            ref = KalmanFilter(dim_x=2, dim_z=1)
            ref.x = np.array([(zl + zr) / 2, 0.0])
            ref.P = np.diag([r, 0.1])
            ref.F = np.array([[1.0, dt], [0.0, 1.0]])
            ref.Q = Q_continuous_white_noise(dim=2, dt=dt, spectral_density=cfg.accel_psd)
            ref.H = np.array([[1.0, 0.0]])
            ref.R = np.array([[r]])
            continue
        ref.predict()
        ref.update(zl)
        ref.update(zr)
        assert x[0] == pytest.approx(ref.x[0], abs=1e-12)
        assert x[1] == pytest.approx(ref.x[1], abs=1e-10)
        assert kf.p00 == pytest.approx(ref.P[0, 0], rel=1e-9)
        assert kf.p01 == pytest.approx(ref.P[0, 1], rel=1e-9)
        assert kf.p11 == pytest.approx(ref.P[1, 1], rel=1e-9)
    assert kf.rejected == [0, 0] and kf.flagged is None
    # the estimate beats a single sensor
    assert abs(x[0] - truth[-1]) < 0.004


def _ramp_run(kf, n, bias_left=0.0, bias_from=0, rate=0.2):
    for k in range(n):
        t = k * 0.01
        d = rate * t
        left, right = wheels_from_axle(d, TRACK, L)
        if k >= bias_from:
            left += bias_left
        kf.step(t, left, right)


def test_ramp_is_tracked_with_rate():
    kf = SasaFilter(_cfg(), TRACK, L)
    _ramp_run(kf, 200)
    assert kf.x0 == pytest.approx(0.2 * 1.99, abs=2e-3)
    assert kf.x1 == pytest.approx(0.2, abs=0.02)
    assert kf.flagged is None


def test_gate_rejects_and_flags_a_biased_left_sensor():
    cfg = _cfg()
    kf = SasaFilter(cfg, TRACK, L)
    _ramp_run(kf, 200, bias_left=math.radians(5), bias_from=100)
    assert kf.flagged == "left"
    assert kf.rejected[0] >= cfg.reject_limit and kf.rejected[1] == 0
    # the estimate stayed with the good sensor
    assert kf.x0 == pytest.approx(0.2 * 1.99, abs=3e-3)


def test_gate_flags_a_biased_right_sensor():
    kf = SasaFilter(_cfg(), TRACK, L)
    for k in range(150):
        left, right = wheels_from_axle(0.1, TRACK, L)
        kf.step(k * 0.01, left, right + (0.1 if k > 80 else 0.0))
    assert kf.flagged == "right"


def test_slow_drift_is_caught_by_the_disagreement_check():
    cfg = _cfg()
    kf = SasaFilter(cfg, TRACK, L)
    for k in range(400):
        left, right = wheels_from_axle(0.0, TRACK, L)
        kf.step(k * 0.01, left + 0.0005 * k, right)  # 0.05 rad/s drift: absorbed by the gate
    assert kf.flagged is not None


def test_no_false_flag_with_sensor_noise():
    kf = SasaFilter(_cfg(), TRACK, L)
    rng = np.random.default_rng(3)
    for k in range(6000):
        d = 0.5 * math.sin(0.5 * k * 0.01)
        left, right = wheels_from_axle(d, TRACK, L)
        kf.step(k * 0.01, left + rng.normal(0, 0.002), right + rng.normal(0, 0.002))
    assert kf.flagged is None


def test_column_rate_over_a_window():
    c = ColumnRate(0.03)
    for k in range(10):
        c.update(k * 0.01, 2.0 * k * 0.01)
    assert c.rate == pytest.approx(2.0)
    c.update(0.1, 0.18)  # stops
    c.update(0.11, 0.18)
    c.update(0.12, 0.18)
    c.update(0.13, 0.18)
    assert c.rate == pytest.approx(0.0)


def test_sample_age_is_compensated_on_a_ramp():
    def run(use_age):
        kf = SasaFilter(_cfg(), TRACK, L)
        for k in range(300):
            t = k * 0.01
            age = 0.009  # the sample arrived 9 ms before the task ran
            left, right = wheels_from_axle(0.2 * (t - age), TRACK, L)
            kf.step(t, left, right, age if use_age else 0.0, age if use_age else 0.0)
        return abs(kf.x0 - 0.2 * 2.99)

    assert run(True) < 1e-4 < run(False)
