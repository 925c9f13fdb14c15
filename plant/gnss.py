"""GNSS receiver on the tractor cab: position, course and speed as an RTK receiver reports them.

The antenna sits ``antenna_offset`` m ahead of the rear-axle centre on the centreline. Its position
is the vehicle's plus the lever arm; its velocity adds the yaw-rate term of rigid-body motion,

    v_ant = v [cos psi, sin psi] + r * offset [-sin psi, cos psi]

Position noise is Gaussian per horizontal axis (``noise_m`` = standard deviation, e.g. 2 cm for
RTK fixed), optionally a first-order Gauss-Markov process with correlation time ``tau`` (the slow
wander real RTK shows; tau = 0 gives white noise):

    n[k+1] = a n[k] + sigma sqrt(1 - a^2) w[k],   a = exp(-T / tau)

Course over ground (COG, clockwise from north, NMEA 2000 PGN 129026 "true" reference) and speed
over ground (SOG) come from the noisy Doppler velocity, as receivers compute them; below
``cog_hold_speed`` the course is held at its last value because it is undefined at standstill.
Every random number comes from ``numpy.random.default_rng(seed)``: runs are reproducible.
"""

from __future__ import annotations

import math

import numpy as np

from dbc.errors import ConfigError
from dbc.schedule import slot
from plant.vehicle import LocalFrame, Vehicle


class GnssReceiver:
    """Noisy position (lat/lon) and COG/SOG of the antenna of a :class:`Vehicle`."""

    def __init__(
        self,
        frame: LocalFrame,
        noise_m: float = 0.02,
        velocity_noise_m_s: float = 0.01,
        seed: int = 0,
        antenna_offset: float = 0.0,
        tau: float = 0.0,
        cog_hold_speed: float = 0.1,
    ) -> None:
        checks = (
            ("gnss noise_m", noise_m, 0.0, 10.0),
            ("gnss velocity_noise_m_s", velocity_noise_m_s, 0.0, 5.0),
            ("gnss antenna_offset", antenna_offset, -5.0, 5.0),
            ("gnss tau", tau, 0.0, 3600.0),
            ("gnss cog_hold_speed", cog_hold_speed, 0.0, 5.0),
        )
        for name, value, lo, hi in checks:
            if not (math.isfinite(value) and lo <= value <= hi):
                raise ConfigError(f"{name} = {value}: expected {lo} to {hi}")
        self.frame = frame
        self.noise_m = float(noise_m)
        self.velocity_noise_m_s = float(velocity_noise_m_s)
        self.antenna_offset = float(antenna_offset)
        self.tau = float(tau)
        self.cog_hold_speed = float(cog_hold_speed)
        self._rng = np.random.default_rng(seed)
        self._n = [0.0, 0.0]
        if self.tau > 0.0:
            # Start the Gauss-Markov process in its stationary distribution.
            self._n = list(self._rng.normal(0.0, self.noise_m, 2))
        self._last_t: float | None = None
        self._cog = 0.0
        self.sid = 0  # NMEA 2000 sequence id, shared by the messages of one fix

    def antenna_local(self, vehicle: Vehicle) -> tuple[float, float]:
        """True local (east, north) [m] of the antenna."""
        return vehicle.point_ahead(self.antenna_offset)

    def _position_noise(self, t: float) -> tuple[float, float]:
        sigma = self.noise_m
        if sigma == 0.0:
            return 0.0, 0.0
        w = self._rng.standard_normal(2)
        if self.tau <= 0.0:
            return sigma * float(w[0]), sigma * float(w[1])
        # before the first fix: one cycle of NMEA 2000 129025 Position Rapid Update
        last = self._last_t
        dt = slot("GNSSPositionRapid").cycle if last is None else max(t - last, 0.0)
        a = math.exp(-dt / self.tau)
        b = sigma * math.sqrt(1.0 - a * a)
        self._n = [a * self._n[0] + b * float(w[0]), a * self._n[1] + b * float(w[1])]
        return self._n[0], self._n[1]

    def position(self, vehicle: Vehicle, t: float) -> tuple[float, float]:
        """Measured (latitude, longitude) [rad] of the antenna at time ``t`` [s]."""
        x, y = self.antenna_local(vehicle)
        nx, ny = self._position_noise(t)
        self._last_t = t
        self.sid = (self.sid + 1) % 253  # 0..252; 253-255 are reserved in NMEA 2000
        return self.frame.to_geodetic(x + nx, y + ny)

    def position_local(self, vehicle: Vehicle, t: float) -> tuple[float, float]:
        """Measured local (east, north) [m] of the antenna (same noise draw as :meth:`position`)."""
        lat, lon = self.position(vehicle, t)
        return self.frame.to_local(lat, lon)

    def cog_sog(self, vehicle: Vehicle) -> tuple[float, float]:
        """Measured (COG [rad, clockwise from north, 0..2pi), SOG [m/s]) of the antenna."""
        c = math.cos(vehicle.psi)
        s = math.sin(vehicle.psi)
        lever = vehicle.yaw_rate * self.antenna_offset
        ve = vehicle.speed * c - lever * s
        vn = vehicle.speed * s + lever * c
        if self.velocity_noise_m_s > 0.0:
            w = self._rng.standard_normal(2)
            ve += self.velocity_noise_m_s * float(w[0])
            vn += self.velocity_noise_m_s * float(w[1])
        sog = math.hypot(ve, vn)
        if sog >= self.cog_hold_speed:
            self._cog = math.atan2(ve, vn) % (2.0 * math.pi)
        return self._cog, sog
