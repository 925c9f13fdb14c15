"""The message schedule of both buses: when each periodic message is sent.

Both halves are DBC attributes of the message, the one place each is written: its cycle,
``GenMsgCycleTime`` (:attr:`dbc.database.MessageSpec.cycle`), and its phase, where in the cycle
the sender's frame falls, ``GenMsgStartDelayTime`` (the delay of the first cyclic frame after
the sender starts, :attr:`dbc.database.MessageSpec.phase`). Every simulated sender, and every
stand-in for one (the plant node, the firmware node, the navigation node, the real-time
preflight's synthetic peer), reads both from :func:`slot`.

A sender that steps every ``period`` s sends a message at step ``k`` when ``k % every == at``
with ``(every, at) = slot(name).steps(period)``; a firmware task counts its jobs the same way
(``period`` = the task's period, ``k`` = its job number from 0). So the plant's 10 ms sensor
frames leave at ``k % 10 == 1, 6, 3, 8``: spread over the period, as unsynchronised ECUs send.

The firmware's phases are counted from its sending task's first release (the task's offset in
``firmware_sim/firmware.toml`` and its response time come on top): the cut-off command every
second cut-off job from the second, DM1 on every tenth status job. A firmware message is also
sent on the events its task names (the cut-off command on every state change, DM1 on a new
fault).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cache

from dbc.errors import ConfigError


@dataclass(frozen=True)
class Slot:
    """One periodic message: its bus, cycle and phase (both DBC attributes), in s."""

    message: str
    bus: str
    cycle: float
    phase: float

    def steps(self, period: float) -> tuple[int, int]:
        """``(every, at)``: due at step (or job) ``k`` of a sender stepping every ``period`` s
        when ``k % every == at``; :class:`ConfigError` if the cycle is not a whole number of
        periods (a sender of that period cannot keep the DBC's cycle)."""
        every = round(self.cycle / period)
        if every < 1 or abs(every * period - self.cycle) > 1e-9 * self.cycle:
            raise ConfigError(
                f"{self.message}: its DBC cycle of {self.cycle * 1e3:g} ms is not a whole number "
                f"of its sender's period {period * 1e3:g} ms"
            )
        return every, round(self.phase / period) % every


@cache
def slot(message: str) -> Slot:
    """The schedule of ``message``; :class:`ConfigError` if no DBC gives it a cycle and a
    phase."""
    from dbc.database import BUS_NAMES, load_database  # cantools, on first use only

    for bus in BUS_NAMES:
        db = load_database(bus)
        if message in db.message_names():
            spec = db.message(message)
            if spec.cycle is None:
                raise ConfigError(f"{message}: {db.path.name} gives it no GenMsgCycleTime")
            if spec.phase is None:
                raise ConfigError(f"{message}: {db.path.name} gives it no GenMsgStartDelayTime")
            return Slot(message, bus, spec.cycle, spec.phase)
    raise ConfigError(f"message {message!r} is in no DBC of {BUS_NAMES}")


def timetable(messages: tuple[str, ...], period: float) -> tuple[tuple[str, ...], ...]:
    """The messages due at each step of one hyperperiod of a sender stepping every ``period``
    s: at step ``k`` those of ``table[k % len(table)]``, in the order of ``messages``."""
    steps = [slot(n).steps(period) for n in messages]
    hyper = math.lcm(*(every for every, _ in steps)) if steps else 1
    return tuple(
        tuple(n for n, (every, at) in zip(messages, steps, strict=True) if k % every == at)
        for k in range(hyper)
    )
