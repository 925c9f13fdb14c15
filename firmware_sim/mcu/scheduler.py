"""Fixed-priority preemptive scheduling of periodic tasks, exact in integer CPU cycles.

Each task i has a period T_i, an offset O_i, a unique priority (1 = highest), a worst-case
execution cost C_i (cycles) and an implicit deadline D_i = T_i. Job n is released at
r = O_i + n T_i.

Admission (refusal with the numbers):
- utilisation U = sum C_i / T_i must not exceed 1 (Liu & Layland's necessary condition);
- response-time analysis (Joseph & Pandya 1986; Audsley et al. 1993), worst case at the
  synchronous critical instant, ignoring offsets (so it is safe for any offsets):
  R_i = C_i + sum_{j in hp(i)} ceil(R_i / T_j) C_j, iterated from R_i = C_i to a fixed point,
  must give R_i <= D_i for every task.

Execution: the schedule is simulated exactly, event by event, over the first hyperperiods
H = lcm(T_i) (with offsets it is periodic with period H from O_max + H on; Leung & Merrill
1980). Each job's start (first instant on the CPU) and finish are tabulated, so at run time
the firmware only looks up "task i's job n starts at s_n, finishes at f_n": inputs are read at
s_n, outputs leave at f_n = r_n + response time. No per-cycle simulation happens at run time.
"""

from __future__ import annotations

import heapq
import math
from dataclasses import dataclass

from dbc.errors import ConfigError


@dataclass(frozen=True)
class TaskTiming:
    """A periodic task in CPU cycles."""

    name: str
    period: int
    offset: int
    priority: int
    cost: int

    @property
    def deadline(self) -> int:
        return self.period


def utilisation(tasks: list[TaskTiming]) -> float:
    """U = sum C_i / T_i."""
    return sum(t.cost / t.period for t in tasks)


def response_times(tasks: list[TaskTiming]) -> dict[str, int | None]:
    """Worst-case response time [cycles] of each task by RTA; None where it exceeds D_i."""
    out: dict[str, int | None] = {}
    by_prio = sorted(tasks, key=lambda t: t.priority)
    for i, task in enumerate(by_prio):
        hp = by_prio[:i]
        r = task.cost + sum(t.cost for t in hp)
        while True:
            nxt = task.cost + sum(-(-r // t.period) * t.cost for t in hp)
            if nxt > task.deadline:
                out[task.name] = None
                break
            if nxt == r:
                out[task.name] = r
                break
            r = nxt
    return out


def check_schedulable(tasks: list[TaskTiming], clock_hz: float) -> dict[str, int]:
    """Refuse a task set that cannot be scheduled; return the RTA response times [cycles].

    Raises :class:`ConfigError` with the utilisation and each task's response time against its
    deadline (in microseconds).
    """
    u = utilisation(tasks)
    rta = response_times(tasks)
    bad = [n for n, r in rta.items() if r is None]
    if u > 1.0 or bad:
        us = 1e6 / clock_hz
        rows = []
        for t in sorted(tasks, key=lambda t: t.priority):
            r = rta[t.name]
            rows.append(
                f"{t.name}: C={t.cost * us:.1f} us T={t.period * us:.1f} us "
                f"R={'>' + format(t.deadline * us, '.1f') if r is None else format(r * us, '.1f')}"
                f" us"
            )
        why = f"utilisation {u:.3f} > 1" if u > 1.0 else f"deadline missed by {', '.join(bad)}"
        raise ConfigError(
            f"firmware config: task set is not schedulable ({why}); U = {u:.3f}; " + "; ".join(rows)
        )
    return {k: v for k, v in rta.items() if v is not None}


def simulate(tasks: list[TaskTiming], horizon: int) -> list[tuple[int, int, int, int, int]]:
    """Exact preemptive fixed-priority schedule of all jobs released before ``horizon``.

    Returns (task index, job number, release, start, finish) per job, in cycles, sorted by
    finish. Jobs still running at the horizon are completed (the CPU keeps going).
    """
    releases: list[tuple[int, int, int, int]] = []  # (time, priority, index, job)
    for i, t in enumerate(tasks):
        n = 0
        while t.offset + n * t.period < horizon:
            releases.append((t.offset + n * t.period, t.priority, i, n))
            n += 1
    releases.sort()
    ready: list[tuple[int, int, int, int]] = []  # (priority, release, index, job)
    remaining: dict[tuple[int, int], int] = {}
    start: dict[tuple[int, int], int] = {}
    done: list[tuple[int, int, int, int, int]] = []
    now = 0
    k = 0
    nrel = len(releases)
    while k < nrel or ready:
        if not ready:
            now = max(now, releases[k][0])
        while k < nrel and releases[k][0] <= now:
            r, prio, i, n = releases[k]
            heapq.heappush(ready, (prio, r, i, n))
            remaining[(i, n)] = tasks[i].cost
            k += 1
        prio, r, i, n = ready[0]
        key = (i, n)
        start.setdefault(key, now)
        next_rel = releases[k][0] if k < nrel else math.inf
        run = min(remaining[key], next_rel - now)
        now += run
        remaining[key] -= run
        if remaining[key] == 0:
            heapq.heappop(ready)
            done.append((i, n, r, start[key], now))
    done.sort(key=lambda j: j[4])
    return done


class StaticSchedule:
    """The tabulated schedule of a task set, replayed at run time in seconds.

    ``events()`` yields (time [s], kind, task index, job number) in time order forever, kind 0 =
    finish, 1 = start (a finish and a start at the same instant: finish first). Only tasks whose
    index is in ``active`` produce events (the tick ISR costs CPU but has no logic).
    """

    MAX_HYPERPERIOD_JOBS = 200_000

    def __init__(self, tasks: list[TaskTiming], clock_hz: float, active: set[int] | None = None):
        self.tasks = tasks
        self.clock_hz = clock_hz
        self.rta = check_schedulable(tasks, clock_hz)
        self.hyper = math.lcm(*(t.period for t in tasks))
        jobs_per_h = sum(self.hyper // t.period for t in tasks)
        if jobs_per_h > self.MAX_HYPERPERIOD_JOBS:
            raise ConfigError(
                f"firmware config: task periods give a hyperperiod of {self.hyper / clock_hz} s "
                f"with {jobs_per_h} jobs (limit {self.MAX_HYPERPERIOD_JOBS}); use harmonic periods"
            )
        o_max = max(t.offset for t in tasks)
        self.steady_from = o_max + self.hyper  # cycles: periodic from here on
        jobs = simulate(tasks, o_max + 4 * self.hyper)  # last H only pads the horizon
        self.worst_response = [0] * len(tasks)
        for i, _n, r, _s, f in jobs:
            if r < o_max + 3 * self.hyper:
                self.worst_response[i] = max(self.worst_response[i], f - r)
        active = set(range(len(tasks))) if active is None else active
        lo, hi = self.steady_from, self.steady_from + self.hyper
        pre = [j for j in jobs if j[2] < lo]
        pat = [j for j in jobs if lo <= j[2] < hi]
        nxt = [(j[0], j[1], j[2] - self.hyper, j[3] - self.hyper, j[4] - self.hyper) for j in jobs]
        nxt = [j for j in nxt if lo <= j[2] < hi]
        if sorted(pat) != sorted(
            (i, n - self.hyper // tasks[i].period, r, s, f) for i, n, r, s, f in nxt
        ):  # pragma: no cover - guaranteed for U <= 1
            raise ConfigError("firmware config: schedule did not become periodic")
        self._pre = self._event_table(pre, active)
        self._pat = self._event_table(pat, active)
        self.hyper_s = self.hyper / clock_hz
        self.jobs_per_h = [self.hyper // t.period for t in tasks]

    def _event_table(self, jobs: list, active: set[int]) -> list[tuple[int, int, int, int]]:
        ev = []
        for i, n, _r, s, f in jobs:
            if i in active:
                ev.append((s, 1, i, n))
                ev.append((f, 0, i, n))
        ev.sort(key=lambda e: (e[0], e[1], self.tasks[e[2]].priority))
        return ev

    def tables(self) -> tuple[list, list]:
        """(transient, periodic) event tables as (t [s], kind, task index, job number).

        The transient table covers [0, O_max + H) once; the periodic one [O_max + H,
        O_max + 2 H) and repeats with t + k H and job number + k * jobs_per_h[i].
        """
        hz = self.clock_hz
        pre = [(c / hz, kind, i, n) for c, kind, i, n in self._pre]
        pat = [(c / hz, kind, i, n) for c, kind, i, n in self._pat]
        return pre, pat

    def events(self):
        """Yield (t [s], kind, task index, job number) forever, in time order."""
        hz = self.clock_hz
        for c, kind, i, n in self._pre:
            yield c / hz, kind, i, n
        k = 0
        while True:
            shift = k * self.hyper
            for c, kind, i, n in self._pat:
                yield (c + shift) / hz, kind, i, n + k * self.jobs_per_h[i]
            k += 1

    def response_of(self, i: int) -> int:
        """Worst simulated response time [cycles] of task i over the tabulated schedule."""
        return self.worst_response[i]
