"""python-can buses for the nodes: opening one, and which ones are simulations.

:func:`open_bus` opens any python-can interface with a one-line error; :func:`is_simulation_bus`
tells python-can's ``virtual`` and ``udp_multicast`` buses and SocketCAN ``vcan*`` channels from
a bus that could be a real vehicle's. The one real-time executor (``RealtimeRunner``) transmits
by default only on simulation buses: on anything else a node runs listen-only unless sending
is asked for explicitly. :class:`Inbox` is the listener that feeds frames of buses without a
file descriptor (vendor drivers) from a :class:`can.Notifier` thread into the executor's queue.
"""

from __future__ import annotations

import queue

import can

from dbc.errors import ConfigError

# python-can interfaces (and SocketCAN channel prefixes) that are simulations, never a vehicle
SIMULATION_INTERFACES = ("virtual", "udp_multicast", "ehpv_shm")
SIMULATION_CHANNELS = ("vcan", "vxcan")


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


def is_simulation(interface: str, channel: str | int | None) -> bool:
    """True for python-can's ``virtual``/``udp_multicast``, ``ehpv_shm`` (:mod:`dbc.bus.shm`)
    and SocketCAN ``vcan*``/``vxcan*``: an interface and channel that cannot be a vehicle's."""
    if interface in SIMULATION_INTERFACES:
        return True
    return interface == "socketcan" and str(channel).startswith(SIMULATION_CHANNELS)


def is_simulation_bus(bus: can.BusABC) -> bool:
    """True for python-can virtual / udp_multicast buses, ``ehpv_shm`` buses
    (:mod:`dbc.bus.shm`) and SocketCAN vcan/vxcan channels (the same as :func:`is_simulation`,
    told from the open bus)."""
    cls = type(bus).__name__.lower()
    if "virtual" in cls or "udpmulticast" in cls or cls == "shmbus":
        return True
    info = str(getattr(bus, "channel_info", "")) + " " + str(getattr(bus, "channel", ""))
    return any(p in info for p in SIMULATION_CHANNELS)


class Inbox(can.Listener):
    """A python-can listener that puts each received frame, with its bus's name, into one queue
    (the real-time executor merges its buses' frames this way)."""

    def __init__(self, name: str, q: queue.SimpleQueue) -> None:
        self.name = name
        self.q = q

    def on_message_received(self, msg: can.Message) -> None:
        self.q.put((self.name, msg))

    def on_error(self, exc: Exception) -> None:  # keep the notifier alive
        self.q.put((self.name, None))
