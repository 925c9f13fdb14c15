"""External navigation controller: follows a path from GNSS and sends ISO 11783-7 guidance.

It listens to the GNSS receiver on the tractor bus (NMEA 2000 PGN 129025 position, 129026 COG/SOG)
and every 100 ms sends a Guidance System Command (PGN 0xAD00, SA 0x1C -> 0x13) carrying the
commanded curvature (+ = turning right, ISO 11783-7 SPN 5239) and "intended to steer".

Path following is pure pursuit (Coulter, CMU-RI-TR-92-01, 1992): aim at the point of the path a
look-ahead distance Ld ahead and command the arc through it,

    kappa = 2 sin(alpha) / Ld

with alpha the angle between the heading and the line to the goal point. It needs only the
position and the course (no path derivative), is exact on a circle in steady state, and its
look-ahead low-pass filters the GNSS position noise; Ld = max(Ld_min, T_la * v).
"""

from __future__ import annotations

import math

import can

from dbc import Codec, load_database
from dbc.schedule import slot
from plant.vehicle import LocalFrame, cog_to_heading
from tools.cosim.scenario import Path2D


def goal_point(path: Path2D, x: float, y: float, psi: float, ld: float) -> tuple[float, float]:
    """The point of ``path`` look-ahead ``ld`` [m] ahead of the projection of (x, y) on it."""
    if path.kind == "ab_line":
        ux, uy = path.b[0] - path.a[0], path.b[1] - path.a[1]
        n = math.hypot(ux, uy)
        ux, uy = ux / n, uy / n
        if ux * math.cos(psi) + uy * math.sin(psi) < 0.0:  # driving B -> A
            ux, uy = -ux, -uy
        s = (x - path.a[0]) * ux + (y - path.a[1]) * uy
        e = -(x - path.a[0]) * uy + (y - path.a[1]) * ux  # + = left of the line
        # Goal on the line at distance ld from the vehicle (or straight ahead if farther off).
        along = math.sqrt(max(ld * ld - e * e, 0.25 * ld * ld))
        s_goal = s + along
        return path.a[0] + s_goal * ux, path.a[1] + s_goal * uy
    cx, cy = path.centre
    theta = math.atan2(y - cy, x - cx)
    sign = 1.0 if path.turn == "left" else -1.0
    # Arc angle subtended by a chord ld (capped): goal ahead along the direction of travel.
    dtheta = 2.0 * math.asin(min(ld / (2.0 * path.radius), 1.0))
    th = theta + sign * dtheta
    return cx + path.radius * math.cos(th), cy + path.radius * math.sin(th)


def pure_pursuit_curvature(
    path: Path2D, x: float, y: float, psi: float, speed: float, ld_min: float, t_la: float
) -> float:
    """Left-positive path curvature [1/m] of pure pursuit, kappa = 2 sin(alpha) / Ld."""
    ld = max(ld_min, t_la * abs(speed))
    gx, gy = goal_point(path, x, y, psi, ld)
    dx, dy = gx - x, gy - y
    dist = math.hypot(dx, dy)
    if dist < 1e-6:
        return 0.0
    alpha = math.atan2(dy, dx) - psi
    return 2.0 * math.sin(alpha) / dist


class NavigationNode:
    """A navigation controller node (tractor bus): GNSS in, GuidanceSystemCmd out every DBC cycle
    (100 ms)."""

    def __init__(
        self,
        path: Path2D,
        frame: LocalFrame,
        engage_s: float = 0.5,
        ld_min: float = 4.0,
        t_la: float = 2.0,
        name: str = "navigation",
    ) -> None:

        self.name = name
        sent = slot("GuidanceSystemCmd")
        self.period = sent.cycle
        self.offset = sent.phase
        self.path = path
        self.frame = frame
        self.engage_s = engage_s
        self.ld_min = ld_min
        self.t_la = t_la
        db = load_database("tractor")
        self._codec = Codec(db, node=_sender_of(db, "GuidanceSystemCmd"))
        self._rx = Codec(db, node=_sender_of(db, "GuidanceSystemCmd"))
        self._xy: tuple[float, float] | None = None
        self._psi: float | None = None
        self._speed = 0.0
        self.silent_from = math.inf  # fault injection: stop sending from this time on
        self.silent_until = math.inf
        self.sent = 0

    def receive(self, msg: can.Message, t: float) -> None:
        """Take GNSS position and course frames; everything else is ignored."""
        dec = self._rx.decode(msg, t)
        if dec is None:
            return
        s = dec.signals
        if dec.name == "GNSSPositionRapid":
            lat, lon = s.get("Latitude"), s.get("Longitude")
            if lat is not None and lon is not None:
                self._xy = self.frame.to_local(lat, lon)
        elif dec.name == "GNSSCogSogRapid":
            cog, sog = s.get("COG"), s.get("SOG")
            if cog is not None:
                self._psi = cog_to_heading(cog)
            if sog is not None:
                self._speed = sog

    def step(self, t: float) -> list[can.Message]:
        """Send the Guidance System Command for the latest fix."""
        if self.silent_from <= t < self.silent_until:
            return []
        if self._xy is None or self._psi is None or t < self.engage_s:
            kappa_iso, status = 0.0, 0
        else:
            x, y = self._xy
            kappa = pure_pursuit_curvature(
                self.path, x, y, self._psi, self._speed, self.ld_min, self.t_la
            )
            kappa_iso, status = -kappa, 1  # ISO 11783-7: + = turning right
        self.sent += 1
        return [
            self._codec.encode(
                "GuidanceSystemCmd", {"Curvature": kappa_iso, "CurvatureCmdStatus": status}, t=t
            )
        ]


def _sender_of(db, message: str) -> str:
    """The DBC node that sends ``message`` (the navigation controller's name in the DBC)."""
    msg = db.get_message_by_name(message) if hasattr(db, "get_message_by_name") else None
    senders = getattr(msg, "senders", None) or []
    return senders[0] if senders else "NavigationController"
