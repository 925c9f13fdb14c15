"""Timer tick interrupt (10 kHz): the time base every release is a multiple of.

Its logic (counting ticks) is not simulated; it is in the task set for the CPU time it takes
from every other task, so the schedule and the response-time analysis include it. Its period
must be the MCU's tick (``mcu.tick_s``).
"""

from __future__ import annotations

from dbc.errors import ConfigError
from firmware_sim.tasks.base import Task


class TickIsrTask(Task):
    """The tick interrupt: CPU load only (no events, no logic)."""

    name = "tick_isr"
    runs = False

    @classmethod
    def check_config(cls, cfg) -> None:
        period, tick = cfg.tasks["tick_isr"].period_s, cfg.mcu.tick_s
        if abs(period - tick) > 1e-12:
            raise ConfigError(
                f"firmware config: tasks.tick_isr.period_s = {period} must equal "
                f"mcu.tick_s = {tick}"
            )


TASK = TickIsrTask
