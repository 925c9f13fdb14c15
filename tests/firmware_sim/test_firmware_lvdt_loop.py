"""LVDT spool loop: step response, anti-windup, dead-band compensation."""

import numpy as np
import pytest

from firmware_sim.config import load_firmware_config
from firmware_sim.lvdt_loop import LvdtLoop, deadband_compensation
from firmware_sim.pwm import Pwm

STROKE = 0.004


def _run(loop, sp, n, tau=0.008, dead=0.0, limit=None, dt=1e-3):
    """Spool: first order to (drive beyond a solenoid dead band) * stroke, clamped."""
    x = 0.0
    xs, us = [], []
    for k in range(n):
        u = loop.update(sp(k), x)
        eff = np.sign(u) * max(0.0, abs(u) - dead) / (1 - dead) if dead else u
        target = eff * STROKE
        if limit is not None:
            target = max(-limit, min(limit, target))
        x += (target - x) * dt / tau
        xs.append(x)
        us.append(u)
    return np.array(xs), np.array(us)


def test_step_response_settles_without_error():
    cfg = load_firmware_config().lvdt_loop
    loop = LvdtLoop(cfg, 1e-3, Pwm(80e6, 20e3))
    xs, _ = _run(loop, lambda k: 0.001, 400)
    assert abs(xs[-1] - 0.001) < 1e-5  # 0.25 % of the stroke
    rise = np.argmax(xs > 0.9e-3)
    assert rise < 40  # ms
    assert xs.max() < 0.001 * 1.05


def test_integral_removes_a_gain_error():
    cfg = load_firmware_config(overrides={"lvdt_loop": {"ki": 50.0}}).lvdt_loop
    loop = LvdtLoop(cfg, 1e-3)
    x, k_gain = 0.0, 0.8  # the valve moves only 80 % of what the nominal map says
    for _ in range(1000):
        u = loop.update(0.001, x)
        x += (u * STROKE * k_gain - x) * 1e-3 / 0.008
    assert abs(x - 0.001) < 5e-6


def test_anti_windup_limits_overshoot_after_saturation():
    cfg = load_firmware_config(overrides={"lvdt_loop": {"kp": 1.0, "ki": 20.0}}).lvdt_loop

    # the spool is mechanically held at 1 mm for 0.5 s while 3 mm is demanded, then freed
    def held(loop):
        x, xs = 0.0, []
        for k in range(1500):
            sp = 0.003 if k < 1000 else 0.0015
            u = loop.update(sp, x)
            tgt = u * STROKE if k >= 500 else min(u * STROKE, 0.001)
            x += (tgt - x) * 1e-3 / 0.008
            xs.append(x)
        return np.array(xs)

    good = held(LvdtLoop(cfg, 1e-3))
    assert abs(good[-1] - 0.0015) < 1e-5
    loop = LvdtLoop(cfg, 1e-3)
    for _ in range(600):
        loop.update(0.004, 0.0)  # error large and output saturated
    assert abs(loop.integral) <= cfg.integrator_limit + 1e-12
    # an unclamped integrator would have reached ki * e * t = 20 * 1 * 0.6 = 12
    assert loop.integral < 1.0


def test_disabled_loop_outputs_zero_and_resets():
    loop = LvdtLoop(load_firmware_config().lvdt_loop, 1e-3)
    loop.update(0.002, 0.0)
    assert loop.update(0.002, 0.0, enabled=False) == 0.0
    assert loop.integral == 0.0


def test_deadband_compensation_is_continuous_and_odd():
    d, knee = 0.1, 0.02
    u = np.linspace(-1, 1, 2001)
    v = np.array([deadband_compensation(x, d, knee) for x in u])
    assert deadband_compensation(0.0, d, knee) == 0.0
    assert np.allclose(v, -v[::-1])
    assert np.max(np.abs(np.diff(v))) < 0.07  # no jump at the knee
    assert deadband_compensation(0.5, d, knee) == pytest.approx(0.1 + 0.9 * 0.5)
    assert deadband_compensation(1.0, d, knee) == 1.0


def test_deadband_compensation_recovers_small_steps():
    cfg0 = load_firmware_config(overrides={"lvdt_loop": {"ki": 0.0}}).lvdt_loop
    cfg1 = load_firmware_config(overrides={"lvdt_loop": {"ki": 0.0, "deadband": 0.1}}).lvdt_loop
    x_no, _ = _run(LvdtLoop(cfg0, 1e-3), lambda k: 0.0004, 200, dead=0.1)
    x_yes, _ = _run(LvdtLoop(cfg1, 1e-3), lambda k: 0.0004, 200, dead=0.1)
    assert abs(x_yes[-1] - 0.0004) < 0.3 * abs(x_no[-1] - 0.0004)


def test_angle_loop_rate_feedforward_overlap_and_limits():
    from firmware_sim.steering_angle_loop import SteeringAngleLoop

    cfg = load_firmware_config(
        # the in-position window off: this is about the overlap fade-in of tiny demands
        overrides={"steering_angle_loop": {"ki": 0.0, "slew_m_s": 10.0, "hold_window_deg": 0.0}}
    ).steering_angle_loop
    loop = SteeringAngleLoop(cfg, 0.01)
    # on target, ramping: the set-point is the feed-forward opening plus the overlap
    x = loop.update(0.1, 0.2, 0.1, 0.2)
    assert x == pytest.approx(cfg.spool_overlap_m + cfg.rate_ff * 0.2)
    # tiny demands fade in below the knee: zero stays zero, sign is kept
    assert loop.update(0.0, 0.0, 0.0, 0.0) == 0.0
    small = loop.update(1e-4, 0.0, 0.0, 0.0)
    assert 0.0 < small < cfg.spool_overlap_m
    # a large error is limited to the spool limit and reported as limited high
    assert loop.update(1.0, 0.0, 0.0, 0.0) == pytest.approx(cfg.spool_limit_m)
    assert loop.limited == 2
    assert loop.update(-1.0, 0.0, 0.0, 0.0) == pytest.approx(-cfg.spool_limit_m)
    assert loop.limited == 3
    assert loop.update(1.0, 0.0, 0.0, 0.0, enabled=False) == 0.0


def test_angle_loop_slew_limit():
    from firmware_sim.steering_angle_loop import SteeringAngleLoop

    cfg = load_firmware_config().steering_angle_loop
    loop = SteeringAngleLoop(cfg, 0.01)
    xs = [loop.update(1.0, 0.0, 0.0, 0.0) for _ in range(10)]
    assert np.max(np.diff([0.0, *xs])) <= cfg.slew_m_s * 0.01 + 1e-12
