"""The MCU model: CPU clock, timer tick, task set, watchdog, ADC, PWM and two CAN controllers.

"Cycle-accurate" here means: every task job's start and finish instants are the exact ones of a
fixed-priority preemptive scheduler running the configured cycle costs at the CPU clock
(:mod:`firmware_sim.mcu.scheduler`), so a task reads its inputs when it first gets the CPU and its
outputs leave at release + response time. The schedule is tabulated once per hyperperiod; at run
time the MCU only walks that table (``events``), which costs a few hundred nanoseconds per job
instead of a per-cycle simulation.

Watchdog: an independent hardware watchdog with timeout ``watchdog_timeout_s`` is kicked at the
finish of every background (main-loop) job. It trips at last_kick + timeout; its early-warning
interrupt puts the outputs in the safe state (cut-off closed, drive 0) before the reset, and the
firmware comes back latched in FAULT (WATCHDOG).

Fault injection for tests and the fault matrix: ``hang_main_loop(t0, t1)`` (the background job
never finishes, so the dog is not kicked; the interrupt-driven tasks keep running) and
``stall_cpu(t0, t1)`` (no task runs: every job due in the window is lost and counted as a
deadline miss).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

from firmware_sim.mcu.adc import Adc
from firmware_sim.mcu.can_controller import CanController
from firmware_sim.mcu.pwm import Pwm
from firmware_sim.mcu.scheduler import StaticSchedule, TaskTiming

if TYPE_CHECKING:  # the configuration collects the tasks' sections, which may use the MCU's parts
    from firmware_sim.config import FirmwareConfig


class Mcu:
    """CPU, scheduler table, watchdog, ADC/PWM and CAN controllers of the steering controller."""

    def __init__(
        self,
        cfg: FirmwareConfig,
        filters: dict[str, list[tuple[int, int, bool]]],
        idle: tuple[str, ...] = ("tick_isr",),
    ):
        """The task set is ``cfg.tasks`` in priority order (task index = rank); the tasks named
        in ``idle`` cost CPU time but produce no events (no logic is simulated for them)."""
        m = cfg.mcu
        self.clock_hz = m.clock_hz
        self.tick_s = m.tick_s
        self.names = sorted(cfg.tasks, key=lambda n: cfg.tasks[n].priority)
        self.timings = [
            TaskTiming(
                n,
                round(cfg.tasks[n].period_s * m.clock_hz),
                round(cfg.tasks[n].offset_s * m.clock_hz),
                cfg.tasks[n].priority,
                cfg.tasks[n].cycles,
            )
            for n in self.names
        ]
        self.idle = frozenset(idle)
        active = {i for i, n in enumerate(self.names) if n not in self.idle}
        self.schedule = StaticSchedule(self.timings, m.clock_hz, active)
        self.utilisation = sum(t.cost / t.period for t in self.timings)
        self.adc = Adc(m.adc.bits, m.adc.full_scale_m)
        self.pwm = Pwm(m.clock_hz, m.pwm.frequency_hz)
        self.can = {
            bus: CanController(
                bus,
                filters.get(bus, []),
                getattr(cfg.can, bus).rx_fifo_depth,
                getattr(cfg.can, bus).tx_queue_depth,
            )
            for bus in ("tractor", "steering_io")
        }
        self.watchdog_timeout = m.watchdog_timeout_s
        self.last_kick = 0.0
        self.watchdog_trips: list[float] = []
        self.jobs = [0] * len(self.names)
        self.misses = [0] * len(self.names)
        self.hangs: list[tuple[float, float]] = []
        self.stalls: list[tuple[float, float]] = []
        self._skipped: set[tuple[int, int]] = set()
        pre, pat = self.schedule.tables()
        self._pat = pat
        self._table = pre if pre else pat
        self._base = 0.0
        self._k = 0  # repetitions of the periodic table done
        self._idx = 0
        self.next_time = self._table[0][0]

    # -- fault injection ----------------------------------------------------------------------
    def hang_main_loop(self, t0: float, t1: float = math.inf) -> None:
        self.hangs.append((t0, t1))

    def stall_cpu(self, t0: float, t1: float = math.inf) -> None:
        self.stalls.append((t0, t1))

    @staticmethod
    def _inside(windows: list[tuple[float, float]], t: float) -> bool:
        return any(a <= t < b for a, b in windows)

    def job_allowed(self, i: int, n: int, t: float, kind: int) -> bool:
        """Whether the event (start kind 1 / finish kind 0) of job n of task i happens."""
        key = (i, n)
        if kind == 1:
            if self.stalls and self._inside(self.stalls, t):
                self._skipped.add(key)
                self.misses[i] += 1
                return False
            return True
        if key in self._skipped:
            self._skipped.discard(key)
            return False
        if self.stalls and self._inside(self.stalls, t):
            self.misses[i] += 1
            return False
        if self.hangs and self.names[i] == "background" and self._inside(self.hangs, t):
            return False
        self.jobs[i] += 1
        return True

    def pop_event(self) -> tuple[float, int, int, int]:
        """The next scheduler event (t [s], kind, task, job); advances ``next_time``."""
        table = self._table
        idx = self._idx
        t_rel, kind, i, n = table[idx]
        t = self._base + t_rel
        k = self._k
        if k:
            n += k * self.schedule.jobs_per_h[i]
        idx += 1
        if idx == len(table):
            if table is self._pat:
                self._k = k = k + 1
                self._base = k * self.schedule.hyper_s
            table = self._table = self._pat
            idx = 0
        self._idx = idx
        self.next_time = self._base + table[idx][0]
        return t, kind, i, n

    # -- watchdog -------------------------------------------------------------------------------
    def kick(self, t: float) -> None:
        self.last_kick = t

    def watchdog_due(self, t: float) -> float | None:
        """The trip instant if the watchdog has expired by ``t`` (it then restarts)."""
        due = self.last_kick + self.watchdog_timeout
        if t >= due:
            self.watchdog_trips.append(due)
            self.last_kick = due  # reset: the dog runs again from the trip
            return due
        return None

    # -- reports --------------------------------------------------------------------------------
    def task_report(self, elapsed: float) -> dict[str, dict]:
        hz = self.clock_hz
        out = {}
        for i, (n, t) in enumerate(zip(self.names, self.timings, strict=True)):
            out[n] = {
                "period_s": t.period / hz,
                "offset_s": t.offset / hz,
                "priority": t.priority,
                "cycles": t.cost,
                "wcet_s": t.cost / hz,
                "load": t.cost / t.period,
                "rta_response_s": self.schedule.rta[n] / hz,
                "worst_response_s": self.schedule.response_of(i) / hz,
                "jobs": self.jobs[i] if n not in self.idle else round(elapsed / (t.period / hz)),
                "deadline_misses": self.misses[i],
                "measured_load": (
                    self.jobs[i] * t.cost / (elapsed * hz)
                    if elapsed > 0 and n not in self.idle
                    else t.cost / t.period
                ),
            }
        return out
