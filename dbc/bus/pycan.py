"""Run the same :class:`dbc.node.Node` objects on any python-can bus, in real time.

``run_node(node, {"tractor": bus_a, "steering_io": bus_b}, duration=10.0)`` calls
``node.step(t)`` at ``t = k * node.period`` on the wall clock (``clock``, monotonic by default;
``t`` counts from the start of the run), sends the returned frames on the bus named by each
frame's ``channel``, and hands every received frame to ``node.receive(msg, t)`` with ``t`` the
time it was taken off the queue and ``msg.channel`` set to the bus name. Reception runs in one
python-can :class:`can.Notifier` thread per bus; stepping, sending and delivering run in the
caller's thread, so the node needs no locking.

Deadline policy: a step that starts more than one period late is skipped and counted
(``overruns``), never made up in a burst; ``max_lateness`` records the worst start delay.

Transmitting on a bus that could be a real vehicle needs ``allow_transmit=True``: python-can's
``virtual`` and ``udp_multicast`` interfaces and SocketCAN ``vcan*`` channels are simulation
buses and always allowed; on anything else the node runs listen-only (its frames are counted as
``tx_suppressed``). Send errors are counted (``tx_errors``), never raised.
"""

from __future__ import annotations

import queue
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field

import can

from dbc.errors import ConfigError
from dbc.node import Node

SIMULATION_INTERFACES = ("virtual", "udp_multicast")


def open_bus(interface: str, channel: str | int, **kwargs) -> can.BusABC:
    """``can.Bus(interface=..., channel=...)`` with a one-line :class:`ConfigError` on failure
    (udp_multicast confined to this host and group, :func:`dbc.bus.wire.keep_on_host`)."""
    try:
        bus = can.Bus(interface=interface, channel=channel, **kwargs)
    except Exception as exc:  # python-can raises interface-specific errors
        raise ConfigError(
            f"cannot open CAN bus interface={interface!r} channel={channel!r}: {exc}"
        ) from None
    if interface == "udp_multicast":
        from dbc.bus.wire import keep_on_host

        keep_on_host(bus)  # as the HIL's buses: on this host, this group only
    return bus


def is_simulation_bus(bus: can.BusABC) -> bool:
    """True for python-can virtual / udp_multicast buses and SocketCAN vcan channels."""
    cls = type(bus).__name__.lower()
    if "virtual" in cls or "udpmulticast" in cls:
        return True
    info = str(getattr(bus, "channel_info", "")) + " " + str(getattr(bus, "channel", ""))
    return "vcan" in info


class Inbox(can.Listener):
    """A python-can listener that puts each received frame, with its bus's name, into one queue
    (both real-time executors merge their buses' frames this way)."""

    def __init__(self, name: str, q: queue.SimpleQueue) -> None:
        self.name = name
        self.q = q

    def on_message_received(self, msg: can.Message) -> None:
        self.q.put((self.name, msg))

    def on_error(self, exc: Exception) -> None:  # keep the notifier alive
        self.q.put((self.name, None))


@dataclass
class RunStats:
    """What a real-time run did: counts and the worst step lateness [s]."""

    steps: int = 0
    overruns: int = 0
    max_lateness: float = 0.0
    counters: Counter = field(default_factory=Counter)


class PyCanRunner:
    """Deadline loop for one node on named python-can buses (see module docstring)."""

    def __init__(
        self,
        node: Node,
        buses: dict[str, can.BusABC],
        *,
        clock: Callable[[], float] = time.monotonic,
        allow_transmit: bool = False,
    ) -> None:
        if not buses:
            raise ConfigError("run_node: expected at least one bus")
        period = getattr(node, "period", None)
        if not period or period <= 0:
            raise ConfigError(f"node {node.name!r}: period {period}, expected > 0 s")
        self.node = node
        self.buses = dict(buses)
        self.clock = clock
        self.tx_ok = {
            name: allow_transmit or is_simulation_bus(bus) for name, bus in self.buses.items()
        }
        self.stats = RunStats()
        self._q: queue.SimpleQueue = queue.SimpleQueue()
        self._notifiers: list[can.Notifier] = []

    def _send(self, msg: can.Message) -> None:
        c = self.stats.counters
        name = msg.channel
        if name not in self.buses:
            if len(self.buses) == 1:
                name = next(iter(self.buses))
            else:
                c["unroutable"] += 1
                return
        if not self.tx_ok[name]:
            c["tx_suppressed"] += 1
            return
        try:
            self.buses[name].send(msg, timeout=0.01)
            c["tx"] += 1
        except can.CanError:
            c["tx_errors"] += 1

    def _drain(self, t0: float, timeout: float) -> None:
        """Deliver received frames until ``timeout`` s have passed (at least one poll)."""
        end = self.clock() + max(timeout, 0.0)
        c = self.stats.counters
        while True:
            remaining = end - self.clock()
            try:
                if remaining > 0:
                    name, msg = self._q.get(timeout=remaining)
                else:
                    name, msg = self._q.get_nowait()
            except queue.Empty:
                return
            if msg is None:
                c["rx_errors"] += 1
                continue
            msg.channel = name
            c["rx"] += 1
            try:
                self.node.receive(msg, self.clock() - t0)
            except Exception:  # a node must not raise; if it does, count it and go on
                c["receive_exceptions"] += 1

    def run(self, duration: float) -> RunStats:
        """Run for ``duration`` seconds of wall clock; return the statistics."""
        period = self.node.period
        self._notifiers = [
            can.Notifier(bus, [Inbox(name, self._q)], timeout=0.05)
            for name, bus in self.buses.items()
        ]
        st = self.stats
        try:
            t0 = self.clock()
            k = 0
            while True:
                t_k = k * period
                if t_k > duration:
                    break
                now = self.clock() - t0
                if now < t_k:
                    self._drain(t0, t_k - now)
                    now = self.clock() - t0
                late = now - t_k
                if late > period:
                    st.overruns += 1
                    k = int(now / period) + 1
                    continue
                st.max_lateness = max(st.max_lateness, late)
                frames = self.node.step(t_k)
                st.steps += 1
                for msg in frames or ():
                    self._send(msg)
                self._drain(t0, 0.0)
                k += 1
        finally:
            for n in self._notifiers:
                n.stop(timeout=0.2)
            self._notifiers = []
        return st


def run_node(
    node: Node,
    buses: dict[str, can.BusABC],
    duration: float,
    clock: Callable[[], float] = time.monotonic,
    *,
    allow_transmit: bool = False,
) -> RunStats:
    """Run ``node`` on ``buses`` for ``duration`` seconds of wall clock (see module docstring)."""
    return PyCanRunner(node, buses, clock=clock, allow_transmit=allow_transmit).run(duration)
