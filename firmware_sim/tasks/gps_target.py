"""GPS target generation: the target front-axle angle (and its rate) from one of three sources.

1. Path following (``mode = "path"``): pure pursuit (Coulter 1992) on an AB line, a circle or
   a polyline given in WGS84 latitude/longitude. The pose is the rear-axle centre, from the
   GNSS position (NMEA 2000 PGN 129025) and course over ground (PGN 129026), dead-reckoned
   between fixes with the kinematic bicycle (x' = v cos psi, y' = v sin psi,
   psi' = v tan(delta) / L) using the fused axle angle. The goal point G lies on the path at the
   lookahead distance L_d = max(L_d,min, v t_la) ahead; in vehicle coordinates (x_G, y_G):

       kappa = 2 y_G / (x_G^2 + y_G^2),   delta_t = atan(L kappa)

   Why pure pursuit and not Stanley: it needs only position and heading (Stanley needs the
   heading error and the cross-track error at the front axle, and its heading term passes the
   GNSS course noise straight to the wheels at field speeds); linearised on a straight line it
   is e'' + (2v/L_d) e' + (2 v^2/L_d^2) e = 0, i.e. damping 1/sqrt(2) at any speed when L_d
   scales with v, and on a circle its steady state has no cross-track error (the arc through the
   vehicle and the goal is the path itself). Lookahead trades noise rejection against corner
   cutting at curvature changes.
2. ISO 11783-7 Guidance System Command (``mode = "iso_curvature"``): the commanded curvature
   kappa (1/m, + = turning right) becomes delta = atan(-kappa L) (+ = left).
3. The paper's test mode (``mode = "test_ramp"``): from the angle at engagement, ramp at
   ``rate_rad_s`` to +-``target_deg`` (left +, right -), then hold; the ramp's rate is the
   feed-forward rate (trapezoidal profile with ``accel_rad_s2``, see :class:`TestRamp`).
``mode = "hold"`` keeps the angle at engagement.

Local frame: east/north metres from the path's first point with the WGS84 meridian and prime
vertical radii there; heading psi from east, counter-clockwise (psi = pi/2 - COG).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from dbc.fast_packet import PGN_GNSS_POSITION_DATA, gnss_position_data
from firmware_sim.settings import setting
from firmware_sim.tasks.base import NodeServices, Task
from firmware_sim.tasks.cutoff_logic import State

WGS84_A = 6378137.0
WGS84_E2 = 6.69437999014e-3


@dataclass(frozen=True)
class GpsTargetConfig:
    """``[gps_target]``: the path follower's lookahead, heading blend and minimum speed."""

    lookahead_min_m: float = setting(0.1, 100.0)
    lookahead_time_s: float = setting(0.0, 20.0)
    heading_blend: float = setting(0.0, 1.0)
    min_speed_m_s: float = setting(0.0, 10.0)


class LocalFrame:
    """Equirectangular tangent plane at (lat0, lon0) [rad]: ``to_local(lat, lon) -> (e, n)``."""

    def __init__(self, lat0: float, lon0: float):
        self.lat0 = lat0
        self.lon0 = lon0
        s = math.sin(lat0)
        w = math.sqrt(1.0 - WGS84_E2 * s * s)
        self.rm = WGS84_A * (1.0 - WGS84_E2) / (w * w * w)  # meridian radius
        self.rn = WGS84_A / w * math.cos(lat0)  # parallel radius

    def to_local(self, lat: float, lon: float) -> tuple[float, float]:
        return (lon - self.lon0) * self.rn, (lat - self.lat0) * self.rm

    def to_geodetic(self, e: float, n: float) -> tuple[float, float]:
        return self.lat0 + n / self.rm, self.lon0 + e / self.rn


class AbLine:
    """The infinite line through A and B, travelled from A towards B."""

    def __init__(self, a: tuple[float, float], b: tuple[float, float]):
        self.ax, self.ay = a
        d = math.hypot(b[0] - a[0], b[1] - a[1])
        self.ux, self.uy = (b[0] - a[0]) / d, (b[1] - a[1]) / d

    def cross_track(self, x: float, y: float) -> float:
        """Signed distance [m], + = vehicle left of the line (in the direction of travel)."""
        return self.ux * (y - self.ay) - self.uy * (x - self.ax)

    def goal(self, x: float, y: float, ld: float) -> tuple[float, float]:
        s = self.ux * (x - self.ax) + self.uy * (y - self.ay)
        d = self.cross_track(x, y)
        ahead = math.sqrt(ld * ld - d * d) if ld > abs(d) else 0.0
        return self.ax + self.ux * (s + ahead), self.ay + self.uy * (s + ahead)


class CirclePath:
    """A circle of radius R about C, travelled counter-clockwise (left) or clockwise (right)."""

    def __init__(self, c: tuple[float, float], radius: float, turn: str):
        self.cx, self.cy = c
        self.r = radius
        self.sign = 1.0 if turn == "left" else -1.0

    def cross_track(self, x: float, y: float) -> float:
        d = math.hypot(x - self.cx, y - self.cy)
        # left of travel is towards the centre for a left (CCW) circle
        return self.sign * (self.r - d)

    def goal(self, x: float, y: float, ld: float) -> tuple[float, float]:
        dx, dy = x - self.cx, y - self.cy
        d = math.hypot(dx, dy)
        phi = math.atan2(dy, dx)
        if d < 1e-9:
            dphi = ld / self.r
        else:
            c = (d * d + self.r * self.r - ld * ld) / (2.0 * d * self.r)
            dphi = math.acos(max(-1.0, min(1.0, c)))
            if dphi < 1e-6:  # lookahead circle misses the path: aim along it
                dphi = min(ld / self.r, math.pi / 2)
        a = phi + self.sign * dphi
        return self.cx + self.r * math.cos(a), self.cy + self.r * math.sin(a)


class Polyline:
    """Straight segments through the points, travelled first to last; progress is monotone."""

    def __init__(self, pts: list[tuple[float, float]]):
        self.pts = pts
        self.seg = 0

    def _nearest(self, x: float, y: float) -> tuple[int, float, float]:
        best = (math.inf, self.seg, 0.0)
        for i in range(self.seg, min(self.seg + 20, len(self.pts) - 1)):
            (x0, y0), (x1, y1) = self.pts[i], self.pts[i + 1]
            vx, vy = x1 - x0, y1 - y0
            ll = vx * vx + vy * vy
            u = max(0.0, min(1.0, ((x - x0) * vx + (y - y0) * vy) / ll)) if ll > 0 else 0.0
            d = math.hypot(x0 + u * vx - x, y0 + u * vy - y)
            if d < best[0]:
                best = (d, i, u)
        return best[1], best[2], best[0]

    def cross_track(self, x: float, y: float) -> float:
        i, _u, d = self._nearest(x, y)
        (x0, y0), (x1, y1) = self.pts[i], self.pts[i + 1]
        side = (x1 - x0) * (y - y0) - (y1 - y0) * (x - x0)
        return math.copysign(d, side)

    def goal(self, x: float, y: float, ld: float) -> tuple[float, float]:
        i, u, _ = self._nearest(x, y)
        self.seg = i
        for j in range(i, len(self.pts) - 1):
            (x0, y0), (x1, y1) = self.pts[j], self.pts[j + 1]
            # first point of segment j beyond parameter u at distance ld from (x, y)
            vx, vy = x1 - x0, y1 - y0
            fx, fy = x0 - x, y0 - y
            a = vx * vx + vy * vy
            b = 2.0 * (fx * vx + fy * vy)
            c = fx * fx + fy * fy - ld * ld
            disc = b * b - 4.0 * a * c
            if a > 0 and disc >= 0.0:
                s = (-b + math.sqrt(disc)) / (2.0 * a)
                if (u if j == i else 0.0) <= s <= 1.0:
                    return x0 + s * vx, y0 + s * vy
        x1, y1 = self.pts[-1]
        x0, y0 = self.pts[-2]
        n = math.hypot(x1 - x0, y1 - y0)
        return x1 + (x1 - x0) / n * ld, y1 + (y1 - y0) / n * ld


def pure_pursuit_curvature(x: float, y: float, heading: float, gx: float, gy: float) -> float:
    """kappa = 2 y_G / (x_G^2 + y_G^2) [1/m, + = left] of the arc to the goal point."""
    dx, dy = gx - x, gy - y
    c, s = math.cos(heading), math.sin(heading)
    xg = c * dx + s * dy
    yg = -s * dx + c * dy
    d2 = xg * xg + yg * yg
    return 2.0 * yg / d2 if d2 > 1e-9 else 0.0


def curvature_to_angle(kappa_iso: float, wheelbase: float) -> float:
    """ISO 11783-7 curvature [1/m, + = right] -> front-axle angle [rad, + = left]."""
    return math.atan(-kappa_iso * wheelbase)


def angle_to_curvature(delta: float, wheelbase: float) -> float:
    """Front-axle angle [rad, + = left] -> ISO 11783-7 curvature [1/m, + = right]."""
    return -math.tan(delta) / wheelbase


class TestRamp:
    """The paper's test mode: from the start angle to +-target at a rate, then hold.

    A trapezoidal velocity profile: the angle accelerates at ``accel`` to the ramp rate, holds
    it, and decelerates at ``accel`` to stop exactly on the target (a triangle when the travel is
    too short to reach the rate). The limited acceleration keeps the spool from jumping at the
    start and the steering from overshooting at the end; with the default 2 rad/s^2 both
    transitions lie outside the 10 %..90 % travel over which the rate is measured.
    """

    __test__ = False  # not a pytest class

    def __init__(self, target_rad: float, rate: float, direction: str, accel: float = math.inf):
        self.goal = target_rad if direction == "left" else -target_rad
        self.rate = rate
        self.accel = accel
        self.t0: float | None = None
        self.a0 = 0.0
        self._plan(0.0)

    def _plan(self, a0: float) -> None:
        self.a0 = a0
        span = abs(self.goal - a0)
        self.sign = 1.0 if self.goal >= a0 else -1.0
        v, a = self.rate, self.accel
        if math.isinf(a):
            self.v_peak, self.t_acc, self.t_end = v, 0.0, span / v
        elif span >= v * v / a:
            self.v_peak, self.t_acc = v, v / a
            self.t_end = 2.0 * self.t_acc + (span - v * v / a) / v
        else:
            self.v_peak = math.sqrt(span * a)
            self.t_acc = self.v_peak / a
            self.t_end = 2.0 * self.t_acc
        self.span = span

    def start(self, t: float, angle: float) -> None:
        self.t0 = t
        self._plan(angle)

    def target(self, t: float) -> tuple[float, float]:
        """(target angle [rad], target rate [rad/s]) at ``t``."""
        if self.t0 is None:
            return self.a0, 0.0
        dt = t - self.t0
        if dt >= self.t_end:
            return self.goal, 0.0
        if dt <= 0.0:
            return self.a0, 0.0
        vp, ta, te, a = self.v_peak, self.t_acc, self.t_end, self.accel
        if dt < ta:
            s, v = 0.5 * a * dt * dt, a * dt
        elif dt <= te - ta:
            s, v = 0.5 * vp * ta + vp * (dt - ta), vp
        else:
            r = te - dt
            s, v = self.span - 0.5 * a * r * r, a * r
        return self.a0 + self.sign * s, self.sign * v


class PoseEstimator:
    """Rear-axle pose from GNSS fixes and course, dead-reckoned with the kinematic bicycle."""

    def __init__(self, wheelbase: float, antenna_forward: float, heading_blend: float):
        self.L = wheelbase
        self.a = antenna_forward
        self.blend = heading_blend
        self.x = self.y = self.psi = 0.0
        self.v = 0.0
        self.t: float | None = None
        self.have_pos = False
        self.have_heading = False

    def propagate(self, t: float, delta: float) -> None:
        if self.t is not None and t > self.t:
            dt = t - self.t
            self.x += self.v * math.cos(self.psi) * dt
            self.y += self.v * math.sin(self.psi) * dt
            self.psi += self.v * math.tan(delta) / self.L * dt
        self.t = t

    def fix(self, e: float, n: float) -> None:
        """A GNSS position (antenna, local metres)."""
        self.x = e - self.a * math.cos(self.psi)
        self.y = n - self.a * math.sin(self.psi)
        self.have_pos = True

    def course(self, cog: float, sog: float) -> None:
        """A course over ground [rad from north, clockwise] and speed over ground [m/s]."""
        psi_m = math.pi / 2 - cog
        if not self.have_heading:
            self.psi = psi_m
            self.have_heading = True
        else:
            err = math.atan2(math.sin(psi_m - self.psi), math.cos(psi_m - self.psi))
            self.psi += self.blend * err
        self.v = sog


def make_path(kind: str, pts: list[tuple[float, float]], radius: float, turn: str):
    """Path object from local points: AB line (A, B), circle (centre), polyline."""
    if kind == "ab_line":
        return AbLine(pts[0], pts[1])
    if kind == "circle":
        return CirclePath(pts[0], radius, turn)
    return Polyline(pts)


class PathFollower:
    """Pure pursuit on a path: ``target(pose, fused_angle) -> target angle [rad]``."""

    def __init__(
        self,
        path,
        wheelbase: float,
        max_angle: float,
        ld_min: float,
        ld_time: float,
        min_speed: float,
    ):
        self.path = path
        self.L = wheelbase
        self.max_angle = max_angle
        self.ld_min = ld_min
        self.ld_time = ld_time
        self.min_speed = min_speed
        self.goal_point = (0.0, 0.0)

    def lookahead(self, v: float) -> float:
        return max(self.ld_min, abs(v) * self.ld_time)

    def target(self, pose: PoseEstimator, hold: float) -> float:
        if pose.v < self.min_speed:
            return hold
        gx, gy = self.path.goal(pose.x, pose.y, self.lookahead(pose.v))
        self.goal_point = (gx, gy)
        k = pure_pursuit_curvature(pose.x, pose.y, pose.psi, gx, gy)
        d = math.atan(self.L * k)
        return max(-self.max_angle, min(self.max_angle, d))


DEG = math.pi / 180.0
PGN_GNSS_POSITION_RAPID = 129025  # NMEA 2000 Position, Rapid Update


class GpsTargetTask(Task):
    """100 Hz: the target angle and rate in the configured ``guidance.mode``.

    ``test_ramp``: the paper's ramp from the angle at engagement; ``iso_curvature``: the
    ISO 11783-7 curvature command (``GuidanceSystemCmd``) as an angle, clamped to the maximum;
    ``path``: pure pursuit along ``guidance.path`` from the dead-reckoned pose, corrected by the
    GNSS position (``GNSSPositionRapid`` or the fast-packet GNSS Position Data, PGN 129029) and
    course (``GNSSCogSogRapid``); ``hold``: the angle at engagement. Off engagement the target
    is the fused angle. Published: ``target``, ``target_rate``, and from the curvature command
    ``curvature``, ``curv_status`` and ``curv_out_of_range`` (for the cut-off logic).
    """

    name = "gps_target"
    config = GpsTargetConfig

    def __init__(self, node: NodeServices) -> None:
        super().__init__(node)
        cfg = node.cfg
        v, g = cfg.vehicle, self.section
        self.L = v.wheelbase_m
        self.max_angle = v.max_angle_deg * DEG
        self.mode = cfg.guidance.mode
        tr = cfg.guidance.test_ramp
        self.ramp = TestRamp(tr.target_deg * DEG, tr.rate_rad_s, tr.direction, tr.accel_rad_s2)
        p = cfg.guidance.path
        self.frame = LocalFrame(p.points_deg[0][0] * DEG, p.points_deg[0][1] * DEG)
        pts = [self.frame.to_local(a * DEG, b * DEG) for a, b in p.points_deg]
        self.path = make_path(p.kind, pts, p.radius_m, p.turn)
        self.follower = PathFollower(
            self.path, self.L, self.max_angle, g.lookahead_min_m, g.lookahead_time_s,
            g.min_speed_m_s,
        )  # fmt: skip
        self.pose = PoseEstimator(self.L, v.gnss_antenna_forward_m, g.heading_blend)
        self.rx_t = node.rx_t
        self.gnss_new: tuple[float, float] | None = None  # mailbox
        self.cog_new: tuple[float, float] | None = None
        self.wheel_speed = 0.0
        self.curvature = 0.0
        self.curv_status = 3
        self.curv_out_of_range = False
        self.gnss_fix: tuple | None = None  # (t, lat, lon, PGN) of the last position taken
        self.gnss_fixes: dict[int, int] = {}  # PGN -> positions taken
        self.target = 0.0  # published
        self.target_rate = 0.0
        self._pending = (0.0, 0.0)
        self._engaged_at: float | None = None
        self._hold = 0.0

    def bind(self) -> None:
        self.cutoff = self.node.tasks["cutoff_logic"]
        self.sasa = self.node.tasks["sasa_filter"]

    def handlers(self) -> dict:
        return {
            "GNSSPositionRapid": self._rx_gnss,
            "GNSSCogSogRapid": self._rx_cog,
            "GuidanceSystemCmd": self._rx_guidance,
            "WBSD": self._rx_wbsd,
        }

    def pg_handlers(self) -> dict:
        return {PGN_GNSS_POSITION_DATA: self._rx_position_data}

    def _rx_gnss(self, dec, t: float) -> None:
        s = dec.signals
        lat, lon = s["Latitude"], s["Longitude"]
        if lat is not None and lon is not None:
            self.gnss_new = (lat, lon)
            self.rx_t["GNSSPositionRapid"] = t
            self._took_fix(t, lat, lon, PGN_GNSS_POSITION_RAPID)

    def _rx_position_data(self, pg, t: float) -> None:
        g = gnss_position_data(pg.data)
        if g is not None and g.has_fix:  # NMEA 2000 129029 as a position source
            self.gnss_new = (g.lat, g.lon)
            self.rx_t["GNSSPositionRapid"] = t
            self._took_fix(t, g.lat, g.lon, PGN_GNSS_POSITION_DATA)

    def _took_fix(self, t: float, lat: float, lon: float, pgn: int) -> None:
        self.gnss_fix = (t, lat, lon, pgn)
        self.gnss_fixes[pgn] = self.gnss_fixes.get(pgn, 0) + 1

    def _rx_cog(self, dec, t: float) -> None:
        s = dec.signals
        cog, sog = s["COG"], s["SOG"]
        if cog is not None and sog is not None:
            self.cog_new = (cog, sog)
            self.rx_t["GNSSCogSogRapid"] = t

    def _rx_guidance(self, dec, t: float) -> None:
        s = dec.signals
        k = s["Curvature"]
        st = s["CurvatureCmdStatus"]
        self.rx_t["GuidanceSystemCmd"] = t
        if k is None:
            self.curv_out_of_range = True
            return
        self.curv_out_of_range = abs(math.atan(k * self.L)) > self.max_angle
        self.curvature = k
        self.curv_status = 3 if st is None else int(st)

    def _rx_wbsd(self, dec, t: float) -> None:
        v = dec.signals["WheelBasedSpeed"]
        if v is not None:
            self.wheel_speed = v
            self.rx_t["WBSD"] = t

    def start(self, t: float) -> None:
        engaged = self.cutoff.state == State.ENGAGED
        fused = self.sasa.fused
        if engaged and self._engaged_at is None:
            self._engaged_at = t
            self.ramp.start(t, fused)
            self._hold = fused
        elif not engaged:
            self._engaged_at = None
        mode = self.mode
        if mode == "test_ramp":
            self._pending = self.ramp.target(t) if engaged else (fused, 0.0)
        elif mode == "iso_curvature":
            a = curvature_to_angle(self.curvature, self.L)
            self._pending = (max(-self.max_angle, min(self.max_angle, a)), 0.0)
        elif mode == "path":
            pose = self.pose
            pose.propagate(t, fused)
            if self.cog_new is not None:
                pose.course(*self.cog_new)
                self.cog_new = None
            if self.gnss_new is not None:
                pose.fix(*self.frame.to_local(*self.gnss_new))
                self.gnss_new = None
            if pose.have_pos and pose.have_heading:
                self._pending = (self.follower.target(pose, fused), 0.0)
            else:
                self._pending = (fused, 0.0)
        else:  # hold
            self._pending = (self._hold if engaged else fused, 0.0)

    def finish(self, t: float) -> None:
        self.target, self.target_rate = self._pending

    def report(self) -> dict:
        fix = self.gnss_fix
        return {
            "gnss": {
                "fixes": {str(k): v for k, v in self.gnss_fixes.items()},
                "last": None
                if fix is None
                else dict(zip(("t", "lat_rad", "lon_rad", "pgn"), fix, strict=True)),
            }
        }


TASK = GpsTargetTask
