"""The contract of a firmware task: what the node asks of each entry of the task registry.

A task is a periodic job on the MCU (period, offset, priority and cycle cost in
``[tasks.<name>]`` of ``firmware.toml``). The node calls, for each of its jobs,
:meth:`Task.start` when the job first gets the CPU (read the inputs, compute) and
:meth:`Task.finish` at release + response time (publish the outputs, queue the frames), so the
loop latency of the firmware is the schedule's. Between jobs the task's receive handlers keep
its mailbox: the latest valid value of each message it consumes and, in the node's ``rx_t``,
when that message last arrived.

What a task declares (class attributes) and what it may provide (methods):

- ``name``: its key in ``[tasks.*]``; ``config``: the dataclass of its own configuration
  section (``[<name>]`` in ``firmware.toml``, ``FirmwareConfig.<name>``), or None; the
  configuration collects these from the registry;
- ``sends``: the periodic messages its finish sends on every job, ``sends_some`` those it sends
  on some jobs (every k-th, or on a change); the cycle is the DBC's and the phase
  :mod:`dbc.schedule`'s, and :attr:`Task.slots` gives each one as (every, at) in jobs;
- ``runs = False`` for a task that only costs CPU time here (the tick interrupt);
- :meth:`handlers` (message name -> ``fn(decoded, t)``), :meth:`pg_handlers` (PGN of a parameter
  group the J1939 layer completed -> ``fn(pg, t)``), :meth:`range_fault_handlers` (message ->
  ``fn(t)`` when a frame is rejected for a value outside its DBC range);
- :meth:`answers` / :meth:`commands`: J1939 requests it answers (PGN -> data) and carries out
  (DM3/DM11 -> Acknowledgement control byte);
- :meth:`bind`: look up the tasks whose outputs it reads, once every task exists;
- :meth:`safe_state`: put its outputs in the safe state now and return the frames that
  announce it (``why``: "watchdog" or "shutdown", asked of every task by the node, or
  "disengaged", asked of the loops by the cut-off logic when it leaves ENGAGED);
  :meth:`clear_faults`: forget its latched fault inputs (an operator's reset was honoured);
  :meth:`report`: its part of the node report;
- :meth:`check_config`: cross-checks of its section against the rest of the configuration.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, ClassVar, Protocol

import can

from dbc import Codec
from dbc.address_layer import J1939Layer
from dbc.errors import ConfigError
from dbc.schedule import slot


class NodeServices(Protocol):
    """What a task may use of the node it runs on (:class:`firmware_sim.node.FirmwareNode`)."""

    cfg: Any  # firmware_sim.config.FirmwareConfig (collected from this registry)
    mcu: Any  # firmware_sim.mcu.Mcu: its ADC, PWM, CAN controllers, watchdog, utilisation
    codec: dict[str, Codec]  # bus -> the node's codec
    j1939: J1939Layer
    tasks: dict[str, Task]  # the node's tasks by name, for reading their published outputs
    rx_t: dict[str, float]  # message -> time of its last valid reception
    engage_at: float  # the operator's inputs
    engage_switch: bool
    reset_request: bool
    safe_events: list[tuple[float, str]]
    record: bool
    trace: list[tuple]

    def drain(self, bus: str, t: float) -> None: ...

    def e2e_errors(self, t: float, window: float) -> int: ...

    def clear_faults(self) -> None: ...


class Task:
    """One firmware task bound to its node (see the module docstring for the contract)."""

    name: ClassVar[str] = ""
    config: ClassVar[type | None] = None
    sends: ClassVar[tuple[str, ...]] = ()
    sends_some: ClassVar[tuple[str, ...]] = ()
    runs: ClassVar[bool] = True

    def __init__(self, node: NodeServices) -> None:
        self.node = node
        cfg = node.cfg
        self.period_s = cfg.tasks[self.name].period_s
        # its own section of the configuration ([<name>] in firmware.toml), if it has one
        self.section = getattr(cfg, self.name) if self.config is not None else None
        # (every, at) in jobs of this task of each periodic message it sends (dbc.schedule)
        self.slots = {m: slot(m).steps(self.period_s) for m in self.sends + self.sends_some}
        for m in self.sends:
            if self.slots[m] != (1, 0):
                raise ConfigError(
                    f"firmware config: tasks.{self.name}.period_s = {self.period_s} must be the "
                    f"DBC cycle of {m} ({slot(m).cycle} s): it sends on every job"
                )

    @classmethod
    def check_config(cls, cfg: Any) -> None:
        """Raise :class:`ConfigError` if its section does not fit the rest of ``cfg``."""

    def bind(self) -> None:
        """Look up the other tasks it reads (called once every task of the node exists)."""

    def handlers(self) -> dict[str, Callable[[Any, float], None]]:
        """Receive handlers of the messages it consumes, by DBC message name."""
        return {}

    def pg_handlers(self) -> dict[int, Callable[[Any, float], None]]:
        """Handlers of parameter groups completed by the J1939 layer, by PGN."""
        return {}

    def range_fault_handlers(self) -> dict[str, Callable[[float], None]]:
        """Handlers of a frame rejected for a value outside its DBC range, by message name."""
        return {}

    def answers(self) -> dict[int, Callable[[float], bytes]]:
        """J1939 requests it answers: PGN -> the parameter group's data at ``t``."""
        return {}

    def commands(self) -> dict[int, Callable[[int, float], int]]:
        """J1939 requests it carries out: PGN -> ``fn(pgn, t)`` giving the ACK/NACK byte."""
        return {}

    def start(self, t: float) -> None:
        """The job gets the CPU at ``t``: read the inputs, compute the outputs."""

    def finish(self, t: float) -> None:
        """The job ends at ``t``: publish the outputs, queue the frames."""

    def safe_state(self, t: float, why: str) -> list[can.Message]:
        """Outputs to the safe state at ``t``; the frames that announce it, sent at once."""
        return []

    def clear_faults(self) -> None:
        """An operator's reset was honoured: forget the latched fault inputs."""

    def report(self) -> dict:
        """Its entries in the node report."""
        return {}
