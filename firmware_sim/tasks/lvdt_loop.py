"""LVDT spool-position loop (1 kHz): spool set-point -> signed solenoid PWM drive.

Discrete PI with feed-forward, normalised to the stroke s (4 mm):

    e_k = (x_sp - x_lvdt) / s
    u_k = k_ff x_sp / s + k_p e_k + I_k,      I_{k+1} = clamp(I_k + k_i e_k T, +-I_max)

Anti-windup by conditional integration (clamping): the integral is not advanced while the
output is saturated at +-1 and the error would drive it further into saturation, and it is
bounded by I_max. The feed-forward carries the valve's nominal map (drive 1 = full stroke), so
the PI only corrects what the map gets wrong (offsets, flow forces, a dead band).

Dead-band compensation: a proportional solenoid does not move the spool until its current
exceeds a threshold d (fraction of full drive). The demand u is mapped to
u' = sign(u) (d + (1 - d) |u|) for |u| >= knee and faded in linearly below the knee
(u' = u (d + (1 - d) knee) / knee), so zero demand is zero drive and the map has no jump that
would make the loop chatter around neutral. Finally the drive is quantised to PWM counts.
"""

from __future__ import annotations

from firmware_sim.config import LvdtLoopConfig
from firmware_sim.mcu.pwm import Pwm


def deadband_compensation(u: float, deadband: float, knee: float) -> float:
    """Inverse of a solenoid dead band ``deadband`` with a linear fade-in below ``knee``."""
    if deadband <= 0.0:
        return u
    a = -u if u < 0.0 else u
    if a >= knee:
        out = deadband + (1.0 - deadband) * a
    else:
        out = a * (deadband + (1.0 - deadband) * knee) / knee
    if out > 1.0:
        out = 1.0
    return -out if u < 0.0 else out


class LvdtLoop:
    """The spool-position PI loop. ``update(x_sp, x_lvdt, enabled) -> drive``."""

    __slots__ = ("db", "dt", "ff", "i_max", "integral", "inv_s", "ki", "knee", "kp", "pwm", "u")

    def __init__(self, cfg: LvdtLoopConfig, period_s: float, pwm: Pwm | None = None):
        self.inv_s = 1.0 / cfg.stroke_m
        self.kp = cfg.kp
        self.ki = cfg.ki
        self.ff = cfg.feedforward
        self.i_max = cfg.integrator_limit
        self.db = cfg.deadband
        self.knee = cfg.deadband_knee
        self.dt = period_s
        self.pwm = pwm
        self.integral = 0.0
        self.u = 0.0

    def reset(self) -> None:
        self.integral = 0.0
        self.u = 0.0

    def update(self, x_sp: float, x_lvdt: float, enabled: bool = True) -> float:
        """One control period: the signed drive in [-1, 1] (0 when disabled)."""
        if not enabled:
            self.integral = 0.0
            self.u = 0.0
            return 0.0
        e = (x_sp - x_lvdt) * self.inv_s
        base = self.ff * x_sp * self.inv_s + self.kp * e
        i = self.integral
        u = base + i
        if not ((u >= 1.0 and e > 0.0) or (u <= -1.0 and e < 0.0)):
            i += self.ki * e * self.dt
            if i > self.i_max:
                i = self.i_max
            elif i < -self.i_max:
                i = -self.i_max
            self.integral = i
            u = base + i
        if u > 1.0:
            u = 1.0
        elif u < -1.0:
            u = -1.0
        u = deadband_compensation(u, self.db, self.knee)
        if self.pwm is not None:
            u = self.pwm.quantise(u)
        self.u = u
        return u
