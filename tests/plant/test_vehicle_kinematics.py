"""Kinematic bicycle, ENU/geodetic conversions and the GNSS receiver."""

import math

import numpy as np
import pytest

from dbc.errors import ConfigError
from plant.gnss import GnssReceiver
from plant.vehicle import LocalFrame, Vehicle, cog_to_heading, heading_to_cog


def test_constant_steer_drives_a_circle_of_radius_l_over_tan_delta():
    veh = Vehicle(wheelbase=2.65)
    delta = math.radians(10.0)
    radius = 2.65 / math.tan(delta)
    dt = 1e-3
    for _ in range(20000):
        veh.step(dt, 2.5, delta)
    # Left turn from heading east: centre is at (0, R).
    assert math.hypot(veh.x, veh.y - radius) == pytest.approx(radius, abs=1e-9)
    assert veh.yaw_rate == pytest.approx(2.5 / radius)
    assert veh.curvature_iso == pytest.approx(-1.0 / radius)  # ISO: + = right
    assert veh.distance == pytest.approx(50.0)


def test_straight_line_and_heading():
    veh = Vehicle(x=1.0, y=2.0, psi=math.pi / 2)
    for _ in range(1000):
        veh.step(0.01, 2.0, 0.0)
    assert veh.x == pytest.approx(1.0, abs=1e-12)
    assert veh.y == pytest.approx(22.0)


def test_cog_heading_round_trip():
    assert heading_to_cog(math.pi / 2) == pytest.approx(0.0)  # north
    assert heading_to_cog(0.0) == pytest.approx(math.pi / 2)  # east
    for psi in np.linspace(-3.1, 3.1, 13):
        assert cog_to_heading(heading_to_cog(psi)) == pytest.approx(psi)


def test_local_frame_round_trip_and_scale():
    frame = LocalFrame(math.radians(37.5), math.radians(127.0))
    lat, lon = frame.to_geodetic(100.0, -50.0)
    x, y = frame.to_local(lat, lon)
    assert (x, y) == pytest.approx((100.0, -50.0), abs=1e-9)
    # One arc-minute of latitude is about one nautical mile at mid latitudes.
    _, y1 = frame.to_local(frame.lat0 + math.radians(1 / 60), frame.lon0)
    assert y1 == pytest.approx(1852.0, rel=3e-3)


def test_bad_vehicle_and_frame_values_raise_config_error():
    with pytest.raises(ConfigError, match="wheelbase"):
        Vehicle(wheelbase=0.0)
    with pytest.raises(ConfigError, match="latitude"):
        LocalFrame(math.radians(95.0), 0.0)
    with pytest.raises(ConfigError, match="noise_m"):
        GnssReceiver(LocalFrame(0.5, 0.5), noise_m=-1.0)


def test_gnss_noise_is_seeded_and_has_the_requested_spread():
    frame = LocalFrame(math.radians(48.0), math.radians(11.0))
    veh = Vehicle(psi=math.pi / 2)
    veh.step(0.0, 2.5, 0.0)

    def draws(seed):
        rx = GnssReceiver(frame, noise_m=0.02, seed=seed)
        return np.array([rx.position_local(veh, 0.1 * k) for k in range(4000)])

    a, b = draws(7), draws(7)
    assert np.array_equal(a, b)
    assert not np.array_equal(a, draws(8))
    assert np.std(a[:, 0]) == pytest.approx(0.02, rel=0.05)
    assert abs(np.mean(a[:, 1])) < 0.002
    rx = GnssReceiver(frame, noise_m=0.0, velocity_noise_m_s=0.0)
    cog, sog = rx.cog_sog(veh)
    assert cog == pytest.approx(0.0, abs=1e-12)  # heading north
    assert sog == pytest.approx(2.5)


def test_gnss_gauss_markov_noise_is_correlated():
    frame = LocalFrame(0.8, 0.2)
    veh = Vehicle()
    rx = GnssReceiver(frame, noise_m=0.02, tau=10.0, seed=1)
    n = np.array([rx.position_local(veh, 0.1 * k)[0] for k in range(3000)])
    r1 = np.corrcoef(n[:-1], n[1:])[0, 1]
    assert r1 > 0.95


def test_antenna_lever_arm_adds_yaw_rate_velocity():
    frame = LocalFrame(0.8, 0.2)
    veh = Vehicle()
    veh.step(1e-3, 2.0, math.radians(20.0))
    rx = GnssReceiver(frame, noise_m=0.0, velocity_noise_m_s=0.0, antenna_offset=1.0)
    _, sog = rx.cog_sog(veh)
    assert sog == pytest.approx(math.hypot(2.0, veh.yaw_rate * 1.0))
