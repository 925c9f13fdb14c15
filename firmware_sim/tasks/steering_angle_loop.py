"""Steering-angle loop: target front-axle angle (and rate) + fused angle -> spool set-point.

The EHPV with its cylinder is, to first order, an integrator: the spool opening sets a flow and
the flow a cylinder (axle) rate. So the set-point is a rate feed-forward plus a PI on the angle
error and an optional rate-error term:

    x_sp = k_ff w_t + k_p (d_t - d_f) + k_d (w_t - w_f) + I,   I' = k_i (d_t - d_f)

with w_t the target rate (the ramp rate of the test mode) so a ramp is tracked without a
velocity lag, d_f / w_f the Kalman estimate. The set-point is limited to +-x_max (the paper saw
openings below 50 % of the 4 mm stroke) and slew-limited so the spool loop can follow it; the
integral is clamped and frozen while the output is limited (anti-windup). Units: m, rad, rad/s.

Overlap compensation: a closed-centre spool passes no flow until it has travelled its
metering-edge overlap o (a calibrated valve parameter), so the demand u (an opening) becomes the
set-point sign(u) (o + |u|), faded in linearly below a knee so zero stays zero:
x_sp = u (o + knee) / knee for |u| < knee.

In-position window: with a constant target (zero target rate) and |d_t - d_f| below
``hold_window_deg``, the set-point goes to neutral (slew-limited) and the integral is frozen; the
loop takes over again beyond twice the window. Without it the integral and the overlap jump form
a relay loop that dithers the spool across its overlap while holding (about 1 Hz, 0.2 mm rms,
30 W in the 1400 rpm / 38 deg case).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import can

from firmware_sim.settings import setting
from firmware_sim.tasks.base import NodeServices, Task
from firmware_sim.tasks.cutoff_logic import State


@dataclass(frozen=True)
class SteeringAngleLoopConfig:
    """``[steering_angle_loop]``: the angle loop's gains, spool limits and overlap."""

    kp: float = setting(0.0, 1.0)
    ki: float = setting(0.0, 10.0)
    kd: float = setting(0.0, 1.0)
    rate_ff: float = setting(0.0, 1.0)
    integrator_limit_m: float = setting(0.0, 0.05)
    spool_limit_m: float = setting(1e-5, 0.05)
    slew_m_s: float = setting(1e-4, 10.0)
    spool_overlap_m: float = setting(0.0, 0.01)
    overlap_knee_m: float = setting(1e-7, 0.01)
    hold_window_deg: float = setting(0.0, 5.0)


class SteeringAngleLoop:
    """``update(target, target_rate, fused, fused_rate, enabled) -> spool set-point [m]``."""

    __slots__ = (
        "dt",
        "hold",
        "holding",
        "i_max",
        "integral",
        "kd",
        "ki",
        "knee",
        "kp",
        "limit",
        "limited",
        "out",
        "overlap",
        "rff",
        "slew",
    )

    def __init__(self, cfg: SteeringAngleLoopConfig, period_s: float):
        self.kp = cfg.kp
        self.ki = cfg.ki
        self.kd = cfg.kd
        self.rff = cfg.rate_ff
        self.i_max = cfg.integrator_limit_m
        self.limit = cfg.spool_limit_m
        self.slew = cfg.slew_m_s * period_s
        self.dt = period_s
        self.overlap = cfg.spool_overlap_m
        self.knee = cfg.overlap_knee_m
        self.hold = math.radians(cfg.hold_window_deg)
        self.holding = False
        self.integral = 0.0
        self.out = 0.0
        self.limited = 0  # 0 not limited, 2 limited high, 3 limited low (ISO 11783-7 SPN 5726)

    def reset(self) -> None:
        self.integral = 0.0
        self.out = 0.0
        self.limited = 0
        self.holding = False

    def update(
        self,
        target: float,
        target_rate: float,
        fused: float,
        fused_rate: float,
        enabled: bool = True,
    ) -> float:
        if not enabled:
            self.reset()
            return 0.0
        e = target - fused
        if self.hold > 0.0:
            # In position: with a constant target, an error inside the window closes the valve
            # (integral frozen) instead of dithering the spool across its overlap; the loop
            # takes over again beyond twice the window.
            a = -e if e < 0.0 else e
            if target_rate == 0.0 and (a < self.hold or (self.holding and a < 2.0 * self.hold)):
                self.holding = True
                self.limited = 0
                return self._slewed(0.0)
            self.holding = False
        base = self.rff * target_rate + self.kp * e + self.kd * (target_rate - fused_rate)
        x = base + self.integral
        lim = self.limit - self.overlap
        if not ((x >= lim and e > 0.0) or (x <= -lim and e < 0.0)):
            i = self.integral + self.ki * e * self.dt
            i = self.i_max if i > self.i_max else (-self.i_max if i < -self.i_max else i)
            self.integral = i
            x = base + i
        self.limited = 0
        if x > lim:
            x, self.limited = lim, 2
        elif x < -lim:
            x, self.limited = -lim, 3
        if self.overlap > 0.0:
            o = self.overlap
            a = -x if x < 0.0 else x
            y = o + a if a >= self.knee else a * (o + self.knee) / self.knee
            x = -y if x < 0.0 else y
        return self._slewed(x)

    def _slewed(self, x: float) -> float:
        """``x`` limited to a change of at most the slew step from the last output (kept)."""
        d = x - self.out
        if d > self.slew:
            x = self.out + self.slew
        elif d < -self.slew:
            x = self.out - self.slew
        self.out = x
        return x


class SteeringAngleLoopTask(Task):
    """100 Hz: the spool set-point from the target (gps_target) and the fused angle and rate
    (sasa_filter), enabled while the published state is ENGAGED; sends it as
    ``EHPV_SpoolSetpoint``. With ``record=True`` each job adds a row to the node's trace:
    (t, state, target, fused, fused rate, spool set-point, drive, column rate)."""

    name = "steering_angle_loop"
    config = SteeringAngleLoopConfig
    sends = ("EHPV_SpoolSetpoint",)

    def __init__(self, node: NodeServices) -> None:
        super().__init__(node)
        self.loop = SteeringAngleLoop(self.section, self.period_s)
        self.codec = node.codec["tractor"]
        self.tx = node.mcu.can["tractor"]
        self.spool_sp = 0.0  # published
        self._pending = 0.0

    def bind(self) -> None:
        tasks = self.node.tasks
        self.cutoff = tasks["cutoff_logic"]
        self.sasa = tasks["sasa_filter"]
        self.gps = tasks["gps_target"]
        self.lvdt = tasks["lvdt_loop"]

    def start(self, t: float) -> None:
        gps, sasa = self.gps, self.sasa
        self._pending = self.loop.update(
            gps.target,
            gps.target_rate,
            sasa.fused,
            sasa.fused_rate,
            self.cutoff.state == State.ENGAGED,
        )

    def finish(self, t: float) -> None:
        self.spool_sp = sp = self._pending
        state = self.cutoff.state
        self.tx.queue(
            self.codec.encode(
                "EHPV_SpoolSetpoint",
                {"SpoolSetpoint": sp, "SpoolEnable": int(state == State.ENGAGED)},
                t,
            )
        )
        node = self.node
        if node.record:
            sasa = self.sasa
            node.trace.append(
                (
                    t,
                    int(state),
                    self.gps.target,
                    sasa.fused,
                    sasa.fused_rate,
                    sp,
                    self.lvdt.drive,
                    sasa.column_rate,
                )
            )

    def safe_state(self, t: float, why: str) -> list[can.Message]:
        self.spool_sp = 0.0
        if why != "shutdown":
            self.loop.reset()
            return []
        # the loop is left as it is: the final status reports its limit state
        return [self.codec.encode("EHPV_SpoolSetpoint", {"SpoolSetpoint": 0.0}, t)]


TASK = SteeringAngleLoopTask
