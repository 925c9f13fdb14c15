"""PWM duty quantisation of the solenoid drive.

A timer counting at the CPU clock with a PWM period of ``clock / f_pwm`` counts gives a duty
resolution of one count: duty_q = round(duty * counts) / counts, clamped to [-1, 1] (sign =
which solenoid of the pair is driven).
"""

from __future__ import annotations


class Pwm:
    """Signed PWM duty quantiser: ``quantise(duty) -> duty_q``."""

    __slots__ = ("counts", "inv")

    def __init__(self, clock_hz: float, frequency_hz: float):
        self.counts = max(1, round(clock_hz / frequency_hz))
        self.inv = 1.0 / self.counts

    def quantise(self, duty: float) -> float:
        if duty != duty:
            return 0.0
        if duty > 1.0:
            duty = 1.0
        elif duty < -1.0:
            duty = -1.0
        return round(duty * self.counts) * self.inv
