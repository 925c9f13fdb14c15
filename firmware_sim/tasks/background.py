"""The main loop (background task, lowest priority): kicks the watchdog at each job's finish.

Everything the firmware does outside the periodic tasks would run here; what is modelled is
that it gets the CPU only when every other task is done, and that its finish kicks the
independent watchdog (:mod:`firmware_sim.mcu.mcu`). So a main loop starved or hung for longer
than ``mcu.watchdog_timeout_s`` trips the watchdog, whose timeout must therefore exceed the
loop's period.
"""

from __future__ import annotations

from dbc.errors import ConfigError
from firmware_sim.tasks.base import Task


class BackgroundTask(Task):
    """The main loop: kicks the watchdog."""

    name = "background"

    @classmethod
    def check_config(cls, cfg) -> None:
        timeout, period = cfg.mcu.watchdog_timeout_s, cfg.tasks["background"].period_s
        if timeout <= period:
            raise ConfigError(
                f"firmware config: mcu.watchdog_timeout_s = {timeout} must exceed "
                f"tasks.background.period_s = {period} (it kicks the dog)"
            )

    def finish(self, t: float) -> None:
        self.node.mcu.kick(t)


TASK = BackgroundTask
