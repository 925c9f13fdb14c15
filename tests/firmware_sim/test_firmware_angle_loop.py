"""Steering-angle loop: overlap compensation, anti-windup and the in-position hold window."""

import math
from dataclasses import replace

import pytest

from firmware_sim.config import load_firmware_config
from firmware_sim.steering_angle_loop import SteeringAngleLoop

DT = 0.01


def loop(**over):
    cfg = load_firmware_config().steering_angle_loop
    return SteeringAngleLoop(replace(cfg, **over), DT)


def run(lp, target, rate, fused, n=50):
    x = 0.0
    for _ in range(n):
        x = lp.update(target, rate, fused, 0.0)
    return x


def test_inside_the_window_the_valve_closes_and_the_integral_is_frozen():
    lp = loop(hold_window_deg=0.05)
    run(lp, math.radians(10.0), 0.0, math.radians(9.5))  # outside: the loop drives
    i_before = lp.integral
    assert lp.out > 0.0 and not lp.holding
    x = run(lp, math.radians(10.0), 0.0, math.radians(9.97))  # 0.03 deg inside the window
    assert lp.holding and x == 0.0 and lp.integral == i_before
    # hysteresis: still holding at 1.5x the window, driving again beyond 2x
    assert run(lp, math.radians(10.0), 0.0, math.radians(9.925)) == 0.0
    assert run(lp, math.radians(10.0), 0.0, math.radians(9.88), n=1) != 0.0
    assert not lp.holding


def test_a_moving_target_is_never_held():
    lp = loop(hold_window_deg=0.05)
    x = run(lp, math.radians(10.0), 0.2, math.radians(10.0))
    assert not lp.holding and x > lp.overlap  # rate feed-forward beyond the overlap


def test_window_zero_is_the_plain_loop():
    a, b = loop(hold_window_deg=0.0), loop(hold_window_deg=0.05)
    xa = run(a, math.radians(10.0), 0.0, math.radians(9.99))
    xb = run(b, math.radians(10.0), 0.0, math.radians(9.99))
    assert xb == 0.0 and xa == pytest.approx(a.out) and xa != 0.0


def test_the_set_point_returns_to_neutral_at_the_slew_limit():
    lp = loop(hold_window_deg=0.05)
    run(lp, math.radians(10.0), 0.0, math.radians(9.0))
    out = lp.out
    x = lp.update(math.radians(10.0), 0.0, math.radians(9.99), 0.0)
    assert x == pytest.approx(max(0.0, out - lp.slew))
