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

from dataclasses import dataclass

import can

from dbc.errors import ConfigError
from firmware_sim.mcu.pwm import Pwm
from firmware_sim.settings import setting
from firmware_sim.tasks.base import NodeServices, Task
from firmware_sim.tasks.cutoff_logic import State

_ENGAGED = State.ENGAGED  # read every millisecond: a global costs less than the enum's


@dataclass(frozen=True)
class LvdtLoopConfig:
    """``[lvdt_loop]``: the loop's gains and dead band, the LVDT's plausibility limit."""

    stroke_m: float = setting(1e-4, 0.05)
    kp: float = setting(0.0, 100.0)
    ki: float = setting(0.0, 1e5)
    feedforward: float = setting(0.0, 10.0)
    integrator_limit: float = setting(0.0, 1.0)
    deadband: float = setting(0.0, 0.9)
    deadband_knee: float = setting(1e-6, 0.5)
    out_of_range_m: float = setting(1e-4, 0.1)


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


class LvdtLoopTask(Task):
    """1 kHz: drains the steering_io RX FIFO, reads the LVDT through the ADC, drives the solenoid.

    Mailbox: the LVDT position and its fault bit (a frame whose position is out of the DBC
    range, or without one, is a sensor fault). The drive is enabled only while the published
    state is ENGAGED, the reading is plausible (inside ``out_of_range_m``, off the ADC rail)
    and fresh (``cutoff_logic.lvdt_timeout_s``). Published: ``drive``, ``spool_error`` (|set-point
    - position| / stroke, for the tracking supervision) and ``out_of_range``.
    """

    name = "lvdt_loop"
    config = LvdtLoopConfig
    sends = ("SolenoidDrive",)

    def __init__(self, node: NodeServices) -> None:
        super().__init__(node)
        cfg = self.section
        self.loop = LvdtLoop(cfg, self.period_s, node.mcu.pwm)
        self.stroke = cfg.stroke_m
        self.limit = cfg.out_of_range_m
        self.timeout = node.cfg.cutoff_logic.lvdt_timeout_s
        self.adc = node.mcu.adc
        self.rx_t = node.rx_t
        self.codec = node.codec["steering_io"]
        self.tx = node.mcu.can["steering_io"]
        self.position = 0.0  # mailbox
        self.fault = False
        self.drive = 0.0  # published
        self.spool_error = 0.0
        self.out_of_range = False
        self._pending = (0.0, 0.0, False)

    @classmethod
    def check_config(cls, cfg) -> None:
        if cfg.lvdt_loop.out_of_range_m <= cfg.lvdt_loop.stroke_m * 0.5:
            raise ConfigError(
                "firmware config: lvdt_loop.out_of_range_m must exceed half the stroke"
            )

    def bind(self) -> None:
        tasks = self.node.tasks
        self.cutoff = tasks["cutoff_logic"]
        self.angle = tasks["steering_angle_loop"]

    def handlers(self) -> dict:
        return {"LVDT": self._rx_lvdt}

    def range_fault_handlers(self) -> dict:
        return {"LVDT": self._range_fault}

    def _rx_lvdt(self, dec, t: float) -> None:
        s = dec.signals
        x = s["SpoolPosition"]
        self.rx_t["LVDT"] = t
        if x is None:
            self.fault = True
            return
        self.position = x
        self.fault = s.get("LvdtFault") == 1

    def _range_fault(self, t: float) -> None:
        self.fault = True

    def start(self, t: float) -> None:
        self.node.drain("steering_io", t)
        x, rail = self.adc.read(self.position)
        oor = rail or abs(x) > self.limit or self.fault
        fresh = t - self.rx_t["LVDT"] <= self.timeout
        ok = self.cutoff.state == _ENGAGED and not oor and fresh
        sp = self.angle.spool_sp
        self._pending = (self.loop.update(sp, x, ok), abs(sp - x) / self.stroke, oor)

    def finish(self, t: float) -> None:
        self.drive, self.spool_error, self.out_of_range = self._pending
        self.tx.queue(self.codec.encode("SolenoidDrive", {"Drive": self.drive}, t))

    def safe_state(self, t: float, why: str) -> list[can.Message]:
        self.drive = 0.0
        if why != "shutdown":  # at a shutdown the next (disabled) job resets the loop
            self.loop.reset()
        return []

    def clear_faults(self) -> None:
        self.fault = False


TASK = LvdtLoopTask
