"""SASA fusion: Kalman filter of the front-axle angle and rate, with innovation gating.

State x = [delta, omega]: front-axle (bicycle) angle [rad, + = left] and its rate [rad/s].
Process model: constant rate driven by white angular acceleration of PSD q (the discrete
white-noise-acceleration model, Bar-Shalom 2001, 6.2.2):

    F = [[1, T], [0, 1]],   Q = q [[T^3/3, T^2/2], [T^2/2, T]]

Measurements: the left and right wheel-angle sensors. Each wheel angle is mapped to the axle
angle through inverse Ackermann (track b, wheelbase L, turn centre on the rear-axle line):

    cot(delta) = cot(delta_L) + b / (2 L)          (left wheel, inner in a left turn)
    cot(delta) = cot(delta_R) - b / (2 L)          (right wheel)

written in tan form, tan delta = tan delta_L / (1 + (b/2L) tan delta_L), so it is smooth
through zero. Each becomes a linear scalar measurement z = H x + v, H = [1, 0], R = sigma^2,
which is why a linear Kalman filter (filterpy ``KalmanFilter``; here the same equations
unrolled for 2 x 2 so the 100 Hz task allocates nothing) is exact for it.

Gating: each innovation y = z - H x^- is tested by its normalised innovation squared
NIS = y^2 / S, S = H P^- H^T + R, against a chi-square(1) gate g. Both sensors are tested
against the prediction before either is used: a sensor whose NIS exceeds the gate is rejected
and counted; ``reject_limit`` consecutive rejections of the same sensor flag it as the one
that disagrees (``flagged``). When both fail the gate but agree with each other, the axle really
moved faster than the model expected and both are accepted; when both fail and disagree,
neither is used. A left/right difference beyond ``disagreement_rad`` for
``disagreement_time_s`` raises the disagreement flag too: at once for a jump (the default time is
0: 2 deg is over 30 sigma of the sensors' noise), and it also catches a slow drift that the gate
absorbs; it blames the sensor with the larger NIS when the gate tells them apart, else "both".
A reading at the sensor's range end (``wheel_sensor_limit_deg``, the DBC range of +-80 deg;
the inner wheel reaches about 69 deg at full lock) is saturated and not fused; the other wheel
carries the estimate there.

The column SASA (VDC2 steering-wheel angle) is not fused into the axle angle. In this
non-load-reaction steering the hand wheel drives the hydrostatic steering unit and is not
turned by the cylinder: under autosteer the wheel stands still while the axle moves, and when
the operator turns it the unit adds flow on top of the EHPV's. So the column angle carries no
information about the axle angle (its offset to the axle drifts with every leak and every
override); what it does reveal is operator input. The filter therefore only differentiates it
(``ColumnRate``: difference over a window of ``column_rate_window_s``) and the cut-off logic uses
that rate, and the angle moved since engagement, for override detection.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

from firmware_sim.settings import setting
from firmware_sim.tasks.base import NodeServices, Task


@dataclass(frozen=True)
class SasaFilterConfig:
    """``[sasa_filter]``: process and sensor noise, gating, disagreement, column-rate window."""

    accel_psd: float = setting(1e-9, 1e6)
    wheel_sensor_std_rad: float = setting(1e-6, 1.0)
    gate_nis: float = setting(1.0, 1e4)
    reject_limit: int = setting(1, 1000)
    disagreement_rad: float = setting(1e-4, 1.0)
    disagreement_time_s: float = setting(0.0, 10.0)
    column_rate_window_s: float = setting(1e-3, 1.0)
    wheel_sensor_limit_deg: float = setting(1.0, 180.0)


def axle_from_left(delta_left: float, track: float, wheelbase: float) -> float:
    """Front-axle (bicycle) angle from the left wheel's angle, inverse Ackermann [rad]."""
    t = math.tan(delta_left)
    return math.atan(t / (1.0 + 0.5 * track / wheelbase * t))


def axle_from_right(delta_right: float, track: float, wheelbase: float) -> float:
    """Front-axle (bicycle) angle from the right wheel's angle, inverse Ackermann [rad]."""
    t = math.tan(delta_right)
    return math.atan(t / (1.0 - 0.5 * track / wheelbase * t))


def wheels_from_axle(delta: float, track: float, wheelbase: float) -> tuple[float, float]:
    """Ackermann left and right wheel angles for a front-axle angle (the forward map) [rad]."""
    t = math.tan(delta)
    a = 0.5 * track / wheelbase
    return math.atan(t / (1.0 - a * t)), math.atan(t / (1.0 + a * t))


class ColumnRate:
    """Steering-wheel rate from successive column angles over a time window [rad/s]."""

    __slots__ = ("hist", "rate", "window")

    def __init__(self, window_s: float):
        self.window = window_s
        self.hist: deque[tuple[float, float]] = deque()
        self.rate = 0.0

    def update(self, t: float, angle: float) -> float:
        h = self.hist
        h.append((t, angle))
        while len(h) > 2 and t - h[1][0] >= self.window:
            h.popleft()
        t0, a0 = h[0]
        self.rate = (angle - a0) / (t - t0) if t - t0 > 0.0 else 0.0
        return self.rate


class SasaFilter:
    """Two-state Kalman filter over the two axle-angle measurements, with NIS gating."""

    def __init__(self, cfg: SasaFilterConfig, track: float, wheelbase: float):
        self.q = cfg.accel_psd
        self.r = cfg.wheel_sensor_std_rad**2
        self.gate = cfg.gate_nis
        self.reject_limit = cfg.reject_limit
        self.dis_rad = cfg.disagreement_rad
        self.dis_time = cfg.disagreement_time_s
        self.track = track
        self.wheelbase = wheelbase
        self.sat = math.radians(cfg.wheel_sensor_limit_deg)
        self.saturated = [0, 0]
        self.reset()

    def reset(self) -> None:
        self.x0 = 0.0  # angle
        self.x1 = 0.0  # rate
        self.p00 = self.p01 = self.p11 = 0.0
        self.t = None
        self.initialised = False
        self.rejected = [0, 0]  # total rejections (left, right)
        self.consecutive = [0, 0]
        self.flagged: str | None = None  # "left", "right" or "both" once a sensor disagrees
        self.last_nis = [0.0, 0.0]
        self._dis_since: float | None = None

    def predict(self, t: float) -> None:
        """Propagate the state and covariance to time ``t``."""
        if self.t is None:
            self.t = t
            return
        T = t - self.t
        self.t = t
        if T <= 0.0:
            return
        p00, p01, p11 = self.p00, self.p01, self.p11
        q = self.q
        self.x0 += T * self.x1
        self.p00 = p00 + 2.0 * T * p01 + T * T * p11 + q * T * T * T / 3.0
        self.p01 = p01 + T * p11 + q * T * T / 2.0
        self.p11 = p11 + q * T

    def _update(self, z: float) -> None:
        s = self.p00 + self.r
        y = z - self.x0
        k0 = self.p00 / s
        k1 = self.p01 / s
        self.x0 += k0 * y
        self.x1 += k1 * y
        p00, p01, p11 = self.p00, self.p01, self.p11
        self.p00 = p00 - k0 * p00
        self.p01 = p01 - k0 * p01
        self.p11 = p11 - k1 * p01

    def nis(self, z: float) -> float:
        """Normalised innovation squared of a measurement against the current prediction."""
        y = z - self.x0
        return y * y / (self.p00 + self.r)

    def step(
        self,
        t: float,
        left: float | None,
        right: float | None,
        age_left: float = 0.0,
        age_right: float = 0.0,
    ) -> tuple[float, float]:
        """Predict to ``t`` and fuse the new wheel angles [rad] (None = no new sample).

        ``age_*`` [s]: how long before ``t`` each sample arrived; the axle moved on meanwhile, so
        the measurement is carried forward with the predicted rate, z + omega^- age (a
        first-order latency compensation; the task runs every 10 ms and the sensors are not
        synchronised with it). Returns (axle angle, axle rate).
        """
        if left is not None and abs(left) >= self.sat:
            self.saturated[0] += 1
            left = None  # at the sensor's range end: the reading says only "beyond"
        if right is not None and abs(right) >= self.sat:
            self.saturated[1] += 1
            right = None
        zl = axle_from_left(left, self.track, self.wheelbase) if left is not None else None
        zr = axle_from_right(right, self.track, self.wheelbase) if right is not None else None
        if not self.initialised:
            zs = [z for z in (zl, zr) if z is not None]
            if not zs:
                return self.x0, self.x1
            self.x0 = sum(zs) / len(zs)
            self.x1 = 0.0
            self.p00 = self.r
            self.p01 = 0.0
            self.p11 = 0.1
            self.t = t
            self.initialised = True
            return self.x0, self.x1
        self.predict(t)
        w = self.x1
        if zl is not None and age_left > 0.0:
            zl += w * age_left
        if zr is not None and age_right > 0.0:
            zr += w * age_right
        ok = [zl is not None, zr is not None]
        if zl is not None:
            self.last_nis[0] = self.nis(zl)
            ok[0] = self.last_nis[0] <= self.gate
        if zr is not None:
            self.last_nis[1] = self.nis(zr)
            ok[1] = self.last_nis[1] <= self.gate
        both_bad = zl is not None and zr is not None and not ok[0] and not ok[1]
        if both_bad and abs(zl - zr) <= self.dis_rad:
            ok = [True, True]  # the axle moved faster than modelled: believe both
        for i, z in enumerate((zl, zr)):
            if z is None:
                continue
            if ok[i]:
                self.consecutive[i] = 0
                self._update(z)
            else:
                self.rejected[i] += 1
                self.consecutive[i] += 1
        if self.flagged is None:
            lim = self.reject_limit
            bad_l, bad_r = self.consecutive[0] >= lim, self.consecutive[1] >= lim
            if bad_l or bad_r:
                self.flagged = "both" if bad_l and bad_r else ("left" if bad_l else "right")
        if zl is not None and zr is not None:
            if abs(zl - zr) > self.dis_rad:
                if self._dis_since is None:
                    self._dis_since = t
                if t - self._dis_since >= self.dis_time - 1e-12 and self.flagged is None:
                    # blame the sensor the prediction disagrees with more
                    nl, nr = self.last_nis
                    if max(nl, nr) > self.gate and abs(nl - nr) > self.gate:
                        self.flagged = "left" if nl > nr else "right"
                    else:
                        self.flagged = "both"
            else:
                self._dis_since = None
        return self.x0, self.x1


class SasaFilterTask(Task):
    """100 Hz: drains the tractor RX FIFO, fuses the wheel angles (``WheelAngleLeft``/``Right``,
    taken only with a good sensor status) and derives the column rate (``VDC2``).

    Published: ``fused`` angle and ``fused_rate`` [rad, rad/s], ``column_rate`` [rad/s] (0 when
    no column sample is fresher than its window: no rate evidence; the timeout handles it) and
    ``flagged`` (the sensor the filter flags as disagreeing, or None); ``column_angle`` is the
    last column angle received.
    """

    name = "sasa_filter"
    config = SasaFilterConfig

    def __init__(self, node: NodeServices) -> None:
        super().__init__(node)
        cfg = self.section
        v = node.cfg.vehicle
        self.kf = SasaFilter(cfg, v.track_m, v.wheelbase_m)
        self.column = ColumnRate(cfg.column_rate_window_s)
        self.rx_t = node.rx_t
        self.wheel_new: list[float | None] = [None, None]  # mailbox
        self.column_angle = 0.0
        self.fused = 0.0  # published
        self.fused_rate = 0.0
        self.column_rate = 0.0
        self.flagged: str | None = None
        self._pending: tuple = (0.0, 0.0, 0.0, None)

    def handlers(self) -> dict:
        return {
            "WheelAngleLeft": self._rx_wheel_left,
            "WheelAngleRight": self._rx_wheel_right,
            "VDC2": self._rx_vdc2,
        }

    def _rx_wheel_left(self, dec, t: float) -> None:
        s = dec.signals
        a = s["WheelAngle"]
        if a is not None and s.get("SensorStatus") in (0, None):
            self.wheel_new[0] = a
            self.rx_t["WheelAngleLeft"] = t

    def _rx_wheel_right(self, dec, t: float) -> None:
        s = dec.signals
        a = s["WheelAngle"]
        if a is not None and s.get("SensorStatus") in (0, None):
            self.wheel_new[1] = a
            self.rx_t["WheelAngleRight"] = t

    def _rx_vdc2(self, dec, t: float) -> None:
        a = dec.signals["SteeringWheelAngle"]
        if a is not None:
            self.column_angle = a
            self.column.update(t, a)
            self.rx_t["VDC2"] = t

    def start(self, t: float) -> None:
        self.node.drain("tractor", t)
        left, right = self.wheel_new
        self.wheel_new = [None, None]
        rx = self.rx_t
        a, w = self.kf.step(t, left, right, t - rx["WheelAngleLeft"], t - rx["WheelAngleRight"])
        if rx["VDC2"] >= 0.0 and t - rx["VDC2"] > self.column.window:
            rate = 0.0
        else:
            rate = self.column.rate
        self._pending = (a, w, rate, self.kf.flagged)

    def finish(self, t: float) -> None:
        self.fused, self.fused_rate, self.column_rate, self.flagged = self._pending

    def clear_faults(self) -> None:
        self.kf.flagged = None
        self.flagged = None

    def report(self) -> dict:
        kf = self.kf
        return {
            "filter": {
                "rejected_left": kf.rejected[0],
                "rejected_right": kf.rejected[1],
                "flagged": kf.flagged,
            }
        }


TASK = SasaFilterTask
