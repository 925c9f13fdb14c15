"""Kinematic bicycle model of the tractor and the local ENU frame it drives in.

The tractor is reduced to one rear wheel (the reference point, centre of the rear axle) and one
front wheel steered by the front-axle (centre, bicycle) angle ``delta`` the plant's linkage gives:

    x' = v cos(psi),   y' = v sin(psi),   psi' = v tan(delta) / L

with ``x`` east, ``y`` north (a local East-North-Up tangent plane), ``psi`` the heading measured
counter-clockwise from east, ``v`` the ground speed along the heading (+ forward) and ``L`` the
wheelbase. ``delta > 0`` turns left (counter-clockwise), matching the plant's angle convention.
No tyre slip: at the low speeds of field guidance (< 5 m/s) the kinematic model is the usual
choice (Rajamani, *Vehicle Dynamics and Control*, 2nd ed., sec. 2.2).

Over one step the steering angle and speed are held, so the motion is an exact circular arc;
the integration has no step-size error and costs a handful of flops.

Conversions to geodetic latitude/longitude use the local tangent-plane approximation on the
WGS-84 ellipsoid (meridian radius M and prime-vertical radius N at the origin latitude), accurate
to millimetres within a few kilometres of the origin:

    lat = lat0 + y / M(lat0),   lon = lon0 + x / (N(lat0) cos lat0)
"""

from __future__ import annotations

import math

from dbc.errors import ConfigError

# WGS-84 ellipsoid (NIMA TR8350.2).
WGS84_A = 6378137.0  # m, semi-major axis
WGS84_F = 1.0 / 298.257223563
WGS84_E2 = WGS84_F * (2.0 - WGS84_F)

# Assumption: a 4 t, 93 kW four-wheel tractor of the reference class has a wheelbase of
# 2.5-2.8 m; the middle of that range is used unless a scenario says otherwise.
DEFAULT_WHEELBASE = 2.65  # m


def earth_radii(lat0: float) -> tuple[float, float]:
    """Meridian radius M and prime-vertical radius N [m] of WGS-84 at latitude ``lat0`` [rad]."""
    s2 = math.sin(lat0) ** 2
    w = math.sqrt(1.0 - WGS84_E2 * s2)
    n = WGS84_A / w
    m = WGS84_A * (1.0 - WGS84_E2) / (w * w * w)
    return m, n


class LocalFrame:
    """A local East-North tangent plane at geodetic origin ``lat0``, ``lon0`` [rad]."""

    __slots__ = ("_m", "_n_cos", "lat0", "lon0")

    def __init__(self, lat0: float, lon0: float) -> None:
        if not (math.isfinite(lat0) and abs(lat0) < math.radians(89.0)):
            raise ConfigError(f"origin latitude {math.degrees(lat0)} deg: expected |lat| < 89")
        if not (math.isfinite(lon0) and abs(lon0) <= math.pi):
            raise ConfigError(f"origin longitude {math.degrees(lon0)} deg: expected -180..180")
        self.lat0 = float(lat0)
        self.lon0 = float(lon0)
        m, n = earth_radii(self.lat0)
        self._m = m
        self._n_cos = n * math.cos(self.lat0)

    def to_geodetic(self, x: float, y: float) -> tuple[float, float]:
        """(lat, lon) [rad] of the local point east ``x``, north ``y`` [m]."""
        return self.lat0 + y / self._m, self.lon0 + x / self._n_cos

    def to_local(self, lat: float, lon: float) -> tuple[float, float]:
        """(east, north) [m] of the geodetic point ``lat``, ``lon`` [rad]."""
        return (lon - self.lon0) * self._n_cos, (lat - self.lat0) * self._m


def heading_to_cog(psi: float) -> float:
    """Course over ground [rad, 0..2pi, clockwise from north] of an ENU heading ``psi``."""
    return (math.pi / 2.0 - psi) % (2.0 * math.pi)


def cog_to_heading(cog: float) -> float:
    """ENU heading [rad, -pi..pi, counter-clockwise from east] of a course over ground."""
    return math.remainder(math.pi / 2.0 - cog, 2.0 * math.pi)


class Vehicle:
    """Kinematic bicycle at the rear-axle centre; state ``x``, ``y`` [m], ``psi`` [rad].

    ``step(dt, speed, delta)`` advances by ``dt`` [s] at ground speed ``speed`` [m/s] with
    front-axle angle ``delta`` [rad, + = left] held over the step (exact arc).
    """

    __slots__ = ("distance", "psi", "speed", "wheelbase", "x", "y", "yaw_rate")

    def __init__(
        self,
        wheelbase: float = DEFAULT_WHEELBASE,
        x: float = 0.0,
        y: float = 0.0,
        psi: float = 0.0,
    ) -> None:
        if not (math.isfinite(wheelbase) and 1.0 <= wheelbase <= 5.0):
            raise ConfigError(f"vehicle wheelbase {wheelbase} m: expected 1 to 5 m")
        for name, v in (("x", x), ("y", y), ("heading", psi)):
            if not math.isfinite(v):
                raise ConfigError(f"vehicle initial {name} {v}: expected a finite number")
        self.wheelbase = float(wheelbase)
        self.x = float(x)
        self.y = float(y)
        self.psi = float(psi)
        self.speed = 0.0
        self.yaw_rate = 0.0
        self.distance = 0.0  # m, odometer along the path (wheel-based distance)

    def step(self, dt: float, speed: float, delta: float) -> None:
        """Advance the pose by ``dt`` [s]: exact arc of curvature tan(delta)/L."""
        kappa = math.tan(delta) / self.wheelbase
        ds = speed * dt
        dpsi = kappa * ds
        psi0 = self.psi
        if abs(dpsi) < 1e-9:
            # Straight segment (second-order term keeps the small-angle arc exact to 1e-18 m).
            c = math.cos(psi0 + 0.5 * dpsi)
            s = math.sin(psi0 + 0.5 * dpsi)
            self.x += ds * c
            self.y += ds * s
        else:
            r = 1.0 / kappa
            psi1 = psi0 + dpsi
            self.x += r * (math.sin(psi1) - math.sin(psi0))
            self.y -= r * (math.cos(psi1) - math.cos(psi0))
        self.psi = math.remainder(psi0 + dpsi, 2.0 * math.pi)
        self.speed = speed
        self.yaw_rate = kappa * speed
        self.distance += abs(ds)

    @property
    def curvature_iso(self) -> float:
        """Path curvature [1/m] with ISO 11783-7's sign (+ = turning right) at the last step."""
        return -self.yaw_rate / self.speed if self.speed != 0.0 else 0.0

    def point_ahead(self, offset: float) -> tuple[float, float]:
        """Local (east, north) [m] of the point ``offset`` m ahead of the rear axle."""
        return self.x + offset * math.cos(self.psi), self.y + offset * math.sin(self.psi)
