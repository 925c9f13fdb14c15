"""The two buses of a real-time HIL run: which python-can interface and channel each opens.

Interfaces: any python-can interface by name. Defaults: SocketCAN ``vcan0``/``vcan1`` where they
exist, else ``ehpv_shm`` (:mod:`dbc.bus.shm`: the processes of one host in shared memory;
channels ``ehpv_tractor`` and ``ehpv_steering_io``). ``udp_multicast`` also crosses processes
on one host (groups 239.74.163.2 and 239.74.163.3, ports 43113 and 43114), at a system call
per frame sent and received. A TOML file (``--config``) can give the interface, channel,
bitrate and any other python-can argument of each bus::

    interface = "pcan"            # both buses, unless a bus table says otherwise
    [tractor]
    channel = "PCAN_USBBUS1"
    bitrate = 250000
    [steering_io]
    interface = "socketcan"
    channel = "can1"

Command-line options win over the file, the file over the defaults (:func:`bus_specs`). On
anything but a simulation bus (``virtual``, ``udp_multicast``, ``ehpv_shm``, SocketCAN
``vcan*``) a node listens only unless allowed to send (:func:`transmit_policy`).
"""

from __future__ import annotations

import dataclasses
import random
import socket
import tomllib
from pathlib import Path
from typing import Any

import can

from dbc.bus.pycan import is_simulation
from dbc.bus.wire import keep_on_host
from dbc.errors import ConfigError
from tools.hil.vcan_vm import host_has_vcan

BUS_NAMES = ("tractor", "steering_io")
BITRATES = {"tractor": 250_000, "steering_io": 1_000_000}
DEFAULT_CHANNELS: dict[str, dict[str, str]] = {
    "udp_multicast": {"tractor": "239.74.163.2", "steering_io": "239.74.163.3"},
    "socketcan": {"tractor": "vcan0", "steering_io": "vcan1"},
    "virtual": {"tractor": "ehpv_tractor", "steering_io": "ehpv_steering_io"},
    "ehpv_shm": {"tractor": "ehpv_tractor", "steering_io": "ehpv_steering_io"},
}
UDP_PORTS = {"tractor": 43113, "steering_io": 43114}


@dataclasses.dataclass
class BusSpec:
    """How to open one bus: python-can interface, channel and any further arguments."""

    name: str
    interface: str
    channel: str
    bitrate: int
    kwargs: dict[str, Any] = dataclasses.field(default_factory=dict)
    auto: bool = False  # udp_multicast or ehpv_shm with no channel (nor port) given: per run

    @property
    def simulation(self) -> bool:
        """True for a bus that cannot be a vehicle's (virtual, udp_multicast, vcan)."""
        return is_simulation(self.interface, self.channel)

    def open(self) -> can.BusABC:
        """The open python-can bus; :class:`ConfigError` with the reason if it cannot open."""
        kw = dict(self.kwargs)
        host_only = True
        if self.interface == "udp_multicast":
            kw.setdefault("port", UDP_PORTS.get(self.name, 43113))
            host_only = bool(kw.pop("host_only", True))
        elif not self.simulation and self.interface != "socketcan":
            kw.setdefault("bitrate", self.bitrate)
        try:
            bus = can.Bus(interface=self.interface, channel=self.channel, **kw)
        except Exception as exc:  # interface-specific errors
            raise ConfigError(
                f"cannot open the {self.name} bus (interface={self.interface!r}, "
                f"channel={self.channel!r}): {exc}"
            ) from None
        if self.interface == "udp_multicast" and host_only:
            keep_on_host(bus)
        return bus

    @property
    def port(self) -> int | None:
        """The UDP port of a udp_multicast bus, else None."""
        if self.interface != "udp_multicast":
            return None
        return int(self.kwargs.get("port", UDP_PORTS.get(self.name, 43113)))


def default_interface() -> str:
    """``socketcan`` where vcan0 and vcan1 exist, else ``ehpv_shm`` (:mod:`dbc.bus.shm`: the
    host's processes in shared memory, no system call per frame)."""
    return "socketcan" if host_has_vcan() else "ehpv_shm"


def read_bus_config(path: Path | None) -> dict[str, Any]:
    """The TOML interface settings file (see the module docstring); {} without a file."""
    if path is None:
        return {}
    try:
        data = tomllib.loads(Path(path).read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ConfigError(f"bus config file {str(path)!r} not found") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{path}: not a valid TOML file: {exc}") from None
    for key in data:
        if key not in (*BUS_NAMES, "interface", "bitrate"):
            raise ConfigError(
                f"{path}: unknown key {key!r}, expected interface, bitrate, "
                f"[tractor] or [steering_io]"
            )
    return data


def bus_specs(
    interface: str | None = None,
    channels: dict[str, str | None] | None = None,
    bitrates: dict[str, int | None] | None = None,
    config: Path | None = None,
    ports: dict[str, int | None] | None = None,
) -> dict[str, BusSpec]:
    """Both buses' settings: command line over config file over defaults.

    A udp_multicast bus given neither a group (channel) nor a port is marked ``auto``: ``hil
    run`` then gives it a group and a port of its own (:func:`per_run_channels`); one node
    alone (``hil plant``/``hil firmware``) uses the fixed defaults.
    """
    cfg = read_bus_config(config)
    channels = channels or {}
    bitrates = bitrates or {}
    ports = ports or {}
    out = {}
    for name in BUS_NAMES:
        table = dict(cfg.get(name, {}))
        iface = interface or table.pop("interface", None) or cfg.get("interface")
        table.pop("interface", None)
        iface = iface or default_interface()
        if not isinstance(iface, str):
            raise ConfigError(f"interface {iface!r}: expected a python-can interface name")
        channel = channels.get(name) or table.pop("channel", None)
        table.pop("channel", None)
        port = ports.get(name)
        if port is not None:
            if iface != "udp_multicast":
                raise ConfigError(f"--{bus_flag(name)}-port {port}: only for udp_multicast buses")
            if not 1 <= int(port) <= 65535:
                raise ConfigError(f"--{bus_flag(name)}-port {port}: expected 1 to 65535")
            table["port"] = int(port)
        auto = channel is None and (
            (iface == "udp_multicast" and "port" not in table) or iface == "ehpv_shm"
        )
        if channel is None:
            if iface not in DEFAULT_CHANNELS:
                raise ConfigError(
                    f"interface {iface!r} needs a channel for the {name} bus "
                    f"(--{'tractor' if name == 'tractor' else 'io'}-channel or the config file)"
                )
            channel = DEFAULT_CHANNELS[iface][name]
        bitrate = bitrates.get(name) or table.pop("bitrate", None) or cfg.get("bitrate")
        table.pop("bitrate", None)
        bitrate = int(bitrate or BITRATES[name])
        out[name] = BusSpec(name, iface, str(channel), bitrate, table, auto)
    return out


def bus_notice(specs: dict[str, BusSpec]) -> str:
    """One line naming the buses of a run as the bus options of ``ehpv monitor``/``log``."""
    parts = []
    for name, s in specs.items():
        opt = f"--{bus_flag(name)}-channel {s.channel}"
        if s.port is not None:
            opt += f" --{bus_flag(name)}-port {s.port}"
        parts.append(opt)
    iface = {s.interface for s in specs.values()}
    return f"ehpv: buses: --interface {'/'.join(sorted(iface))} " + " ".join(parts)


def bus_flag(name: str) -> str:
    """The bus's word in the command-line options: ``--tractor-...`` or ``--io-...``."""
    return "tractor" if name == "tractor" else "io"


def per_run_channels(specs: dict[str, BusSpec], rng: Any = None) -> dict[str, BusSpec]:
    """``specs`` with every ``auto`` bus given a multicast group and a UDP port of this run
    (an ``ehpv_shm`` bus: a channel name of this run).

    Two runs on one host then never hear each other: the port is one the kernel hands out as
    free (a socket bound to port 0), and the group a random one of 239.74.128.0/17 (each bus
    socket receives only its own group, :func:`dbc.bus.wire.keep_on_host`). Buses given a group or
    a port keep them, so tools can still join a run on known channels.
    """
    rng = rng or random.SystemRandom()
    out = {}
    tag = f"{rng.getrandbits(48):012x}"
    for name, s in specs.items():
        if not s.auto:
            out[name] = s
            continue
        if s.interface == "ehpv_shm":  # a channel file of this run's own (dbc.bus.shm)
            out[name] = dataclasses.replace(s, channel=f"ehpv-{tag}-{name}")
            continue
        probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            probe.bind(("", 0))
            port = probe.getsockname()[1]
        finally:
            probe.close()
        group = f"239.74.{rng.randrange(128, 256)}.{rng.randrange(1, 255)}"
        out[name] = dataclasses.replace(s, channel=group, kwargs={**s.kwargs, "port": port})
    return out


def transmit_policy(specs: dict[str, BusSpec], allow_transmit: bool) -> dict[str, bool]:
    """Which buses this node may send on: simulation buses, others only when allowed."""
    return {n: s.simulation or allow_transmit for n, s in specs.items()}


def listen_only_notice(specs: dict[str, BusSpec], transmit: dict[str, bool]) -> str | None:
    """The one-line notice for buses where this node only listens, or None."""
    quiet = [
        f"{s.name} ({s.interface} {s.channel})" for s in specs.values() if not transmit[s.name]
    ]
    if not quiet:
        return None
    return (
        f"ehpv: listening only on {', '.join(quiet)}: not a simulation bus "
        f"(give --allow-transmit to send)"
    )
