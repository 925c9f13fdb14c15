"""GPS target generation: pure pursuit with a kinematic bicycle, ISO curvature, the test ramp."""

import math

import numpy as np
import pytest

from firmware_sim.gps_target import (
    AbLine,
    CirclePath,
    LocalFrame,
    PathFollower,
    Polyline,
    PoseEstimator,
    TestRamp,
    angle_to_curvature,
    curvature_to_angle,
    pure_pursuit_curvature,
)

L = 2.65
MAX = math.radians(54)


def drive(path, x, y, psi, v=2.5, t_end=40.0, dt=0.01, lag=0.15, noise=0.0, seed=0):
    """Kinematic bicycle with a first-order steering lag following the pure pursuit target."""
    f = PathFollower(path, L, MAX, 3.0, 1.2, 0.3)
    pose = PoseEstimator(L, 0.0, 0.3)
    rng = np.random.default_rng(seed)
    delta = 0.0
    out = []
    for k in range(int(t_end / dt)):
        pose.x = x + (rng.normal(0, noise) if noise else 0.0)
        pose.y = y + (rng.normal(0, noise) if noise else 0.0)
        pose.psi, pose.v = psi, v
        target = f.target(pose, delta)
        delta += (target - delta) * dt / lag
        x += v * math.cos(psi) * dt
        y += v * math.sin(psi) * dt
        psi += v * math.tan(delta) / L * dt
        out.append((k * dt, x, y, path.cross_track(x, y)))
    return np.array(out)


def test_pure_pursuit_converges_to_an_ab_line():
    path = AbLine((0.0, 0.0), (1000.0, 0.0))
    tr = drive(path, 0.0, 1.0, 0.0)
    assert tr[0, 3] == pytest.approx(1.0, abs=0.01)
    after = tr[tr[:, 1] > 30.0]
    assert np.max(np.abs(after[:, 3])) < 0.05
    assert abs(tr[-1, 3]) < 0.005
    # no large overshoot to the other side (damping ~ 1/sqrt 2)
    assert tr[:, 3].min() > -0.15


def test_pure_pursuit_holds_a_30_m_circle():
    path = CirclePath((0.0, 30.0), 30.0, "left")
    tr = drive(path, 0.0, 0.0, 0.0, t_end=60.0)
    late = tr[tr[:, 0] > 10.0]
    assert np.sqrt(np.mean(late[:, 3] ** 2)) < 0.05
    right = CirclePath((0.0, -30.0), 30.0, "right")
    tr = drive(right, 0.0, 0.0, 0.0, t_end=40.0)
    assert np.max(np.abs(tr[tr[:, 0] > 10.0][:, 3])) < 0.1


def test_noise_is_filtered():
    path = AbLine((0.0, 0.0), (1000.0, 0.0))
    tr = drive(path, 0.0, 0.0, 0.0, noise=0.02, t_end=40.0)
    assert np.sqrt(np.mean(tr[:, 3] ** 2)) < 0.03


def test_polyline_path_is_followed():
    pts = [(0.0, 0.0), (50.0, 0.0), (100.0, 20.0), (200.0, 20.0)]
    tr = drive(Polyline(pts), 0.0, 0.5, 0.0, t_end=70.0)
    end = tr[tr[:, 1] > 130.0]
    assert np.max(np.abs(end[:, 2] - 20.0)) < 0.1


def test_pure_pursuit_geometry():
    # goal straight ahead: no curvature; goal 90 deg left at distance d: kappa = 2/d
    assert pure_pursuit_curvature(0, 0, 0.0, 5.0, 0.0) == 0.0
    assert pure_pursuit_curvature(0, 0, 0.0, 0.0, 4.0) == pytest.approx(0.5)
    assert pure_pursuit_curvature(0, 0, math.pi / 2, -4.0, 0.0) == pytest.approx(0.5)


def test_iso_curvature_to_angle_signs():
    # ISO + = right; the firmware's angle + = left
    assert curvature_to_angle(0.1, L) == pytest.approx(-math.atan(0.265))
    assert curvature_to_angle(-0.1, L) > 0
    for d in (-0.5, 0.0, 0.3):
        assert curvature_to_angle(angle_to_curvature(d, L), L) == pytest.approx(d)


@pytest.mark.parametrize(
    ("deg", "rate", "direction"),
    [(16, 0.16, "left"), (38, 0.21, "right"), (54, 0.26, "left")],
)
def test_test_ramp_rate_and_hold(deg, rate, direction):
    r = TestRamp(math.radians(deg), rate, direction)
    r.start(1.0, 0.0)
    sign = 1 if direction == "left" else -1
    a, w = r.target(1.5)
    assert a == pytest.approx(sign * rate * 0.5) and w == pytest.approx(sign * rate)
    t_end = math.radians(deg) / rate
    a, w = r.target(1.0 + t_end + 0.01)
    assert a == pytest.approx(sign * math.radians(deg)) and w == 0.0
    assert r.target(0.5) == (0.0, 0.0)


def test_local_frame_round_trip_and_scale():
    f = LocalFrame(math.radians(48.0), math.radians(11.0))
    e, n = f.to_local(*f.to_geodetic(120.0, -40.0))
    assert (e, n) == pytest.approx((120.0, -40.0), abs=1e-9)
    # 1e-5 deg of latitude is about 1.11 m
    assert f.to_local(math.radians(48.00001), math.radians(11.0))[1] == pytest.approx(1.11, 0.01)


def test_pose_estimator_dead_reckons_between_fixes():
    p = PoseEstimator(L, 1.0, 0.3)
    p.course(math.pi / 2, 2.0)  # east
    assert p.psi == pytest.approx(0.0)
    p.fix(1.0, 0.0)  # antenna 1 m ahead of the rear axle
    assert p.x == pytest.approx(0.0)
    p.propagate(0.0, 0.0)
    p.propagate(0.5, 0.0)
    assert p.x == pytest.approx(1.0)


def test_test_ramp_trapezoid_limits_acceleration_and_ends_on_target():
    r = TestRamp(math.radians(38), 0.21, "left", accel=2.0)
    r.start(0.0, 0.0)
    ts = np.arange(0.0, 4.0, 0.001)
    a = np.array([r.target(t)[0] for t in ts])
    w = np.array([r.target(t)[1] for t in ts])
    assert np.max(np.abs(np.diff(w))) <= 2.0 * 0.001 + 1e-12
    assert w.max() == pytest.approx(0.21)
    assert a[-1] == pytest.approx(math.radians(38))
    assert np.all(np.diff(a) >= -1e-15)
    # the rate over 10 %..90 % of the travel is the ramp rate
    sel = (a > 0.1 * a[-1]) & (a < 0.9 * a[-1])
    assert np.polyfit(ts[sel], a[sel], 1)[0] == pytest.approx(0.21, rel=1e-3)
    short = TestRamp(0.005, 0.26, "right", accel=2.0)  # too short to reach the rate: triangle
    short.start(1.0, 0.0)
    assert short.target(5.0) == (-0.005, 0.0)
    assert max(abs(short.target(1.0 + k * 1e-3)[1]) for k in range(200)) < 0.26
