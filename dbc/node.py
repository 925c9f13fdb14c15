"""The node model shared by every executor (virtual time, real time, real hardware).

A node is anything with ``step(t) -> list[can.Message]`` and ``receive(msg, t) -> None``.
Executors call ``step`` at the node's period and deliver received frames through ``receive``;
a node never touches a bus directly, so the same code runs in all three executors.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import can


@runtime_checkable
class Node(Protocol):
    """A CAN node: the firmware, the plant, a DAQ, a navigation controller."""

    name: str
    period: float  # s, the executor calls step() at t = k * period

    def step(self, t: float) -> list[can.Message]:
        """Advance the node to time ``t`` [s] and return the frames it sends now."""
        ...

    def receive(self, msg: can.Message, t: float) -> None:
        """Take one frame received at time ``t`` [s]. Must never raise on bad input."""
        ...
