"""Record any python-can bus to a log file and replay a log onto a bus or into a node.

Formats by suffix, through python-can: ``.blf`` (Vector binary), ``.asc`` (Vector ASCII),
``.log`` (can-utils ``candump -L``), ``.csv`` and ``.mf4`` (ASAM MDF4, via asammdf).
The ``.log`` writer here prints exactly can-utils' line,
``(%010lu.%06lu) <dev> <id>#<data>`` as ``candump -L`` writes it: seconds zero-padded to ten
digits, ids as 3 (11-bit) or 8 (29-bit) upper-case hex digits, no direction suffix, ``R`` and
the DLC for remote frames. python-can's reader reads it back.

BLF and ASC number their channels; the ehpv bus names map to numbers through
:data:`CHANNEL_NUMBERS` on writing and back on reading, so a two-bus log keeps its buses.
"""

from __future__ import annotations

import json
import time
from collections.abc import Iterable, Iterator
from pathlib import Path

import can
import click

from dbc.errors import ConfigError, DataError
from dbc.node import Node

#: bus name -> python-can channel number in BLF/ASC files (written there as number + 1).
CHANNEL_NUMBERS: dict[str, int] = {"tractor": 0, "steering_io": 1}
SUFFIXES = (".blf", ".asc", ".log", ".csv", ".mf4")
_NUMBERED = (".blf", ".asc", ".mf4")
CAN_ERR_FLAG = 0x20000000
CAN_ERR_BUSERROR = 0x00000080


def candump_line(msg: can.Message, channel: str = "vcan0", width: int = 0) -> str:
    """One ``candump -L`` line (without newline) for ``msg``; ``width`` right-aligns the device."""
    us = round((msg.timestamp or 0.0) * 1e6)
    sec, usec = divmod(us, 1_000_000)
    dev = msg.channel if isinstance(msg.channel, str) and msg.channel else None
    if dev is None:
        dev = f"can{msg.channel}" if isinstance(msg.channel, int) else channel
    if msg.is_error_frame:
        frame = f"{CAN_ERR_FLAG | CAN_ERR_BUSERROR:08X}#{bytes(msg.data).hex().upper()}"
    else:
        cid = f"{msg.arbitration_id:08X}" if msg.is_extended_id else f"{msg.arbitration_id:03X}"
        if msg.is_remote_frame:
            frame = f"{cid}#R{msg.dlc:X}" if msg.dlc else f"{cid}#R"
        elif msg.is_fd:
            flags = (1 if msg.bitrate_switch else 0) | (2 if msg.error_state_indicator else 0)
            frame = f"{cid}##{flags:X}{bytes(msg.data).hex().upper()}"
        else:
            frame = f"{cid}#{bytes(msg.data).hex().upper()}"
    return f"({sec:010d}.{usec:06d}) {dev:>{width}} {frame}"


class CandumpLogWriter(can.Listener):
    """Write frames as can-utils ``candump -L`` lines (see :func:`candump_line`)."""

    def __init__(self, path: str | Path, channel: str = "vcan0", width: int = 0) -> None:
        self.file = open(path, "w", encoding="ascii", newline="\n")  # noqa: SIM115
        self.channel = channel
        self.width = width

    def on_message_received(self, msg: can.Message) -> None:
        self.file.write(candump_line(msg, self.channel, self.width) + "\n")

    def stop(self) -> None:
        if not self.file.closed:
            self.file.close()

    def __enter__(self) -> CandumpLogWriter:
        return self

    def __exit__(self, *exc) -> None:
        self.stop()


class _NumberedChannels(can.Listener):
    """Map bus names to channel numbers for formats that only store numbers."""

    def __init__(self, writer: can.Listener) -> None:
        self.writer = writer
        self.numbers = dict(CHANNEL_NUMBERS)

    def on_message_received(self, msg: can.Message) -> None:
        ch = msg.channel
        if isinstance(ch, str) and not ch.isdigit():
            n = self.numbers.get(ch)
            if n is None:
                n = self.numbers[ch] = max(self.numbers.values(), default=-1) + 1
            msg = can.Message(
                timestamp=msg.timestamp,
                arbitration_id=msg.arbitration_id,
                is_extended_id=msg.is_extended_id,
                is_remote_frame=msg.is_remote_frame,
                is_error_frame=msg.is_error_frame,
                channel=n,
                dlc=msg.dlc,
                data=msg.data,
                is_fd=msg.is_fd,
                is_rx=msg.is_rx,
                bitrate_switch=msg.bitrate_switch,
                error_state_indicator=msg.error_state_indicator,
                check=False,
            )
        self.writer.on_message_received(msg)

    def stop(self) -> None:
        self.writer.stop()

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.stop()


def _suffix(path: str | Path) -> str:
    suf = Path(path).suffix.lower()
    if suf not in SUFFIXES:
        raise ConfigError(f"log file {path}: suffix {suf!r} unknown, expected one of {SUFFIXES}")
    return suf


def open_writer(path: str | Path, channel: str = "vcan0", width: int = 0) -> can.Listener:
    """A listener writing ``path`` in the format its suffix names; ``.stop()`` closes it."""
    suf = _suffix(path)
    if suf == ".log":
        return CandumpLogWriter(path, channel=channel, width=width)
    try:
        writer = can.Logger(str(path))
    except Exception as exc:
        raise DataError(f"cannot write log {path}: {exc}") from None
    return _NumberedChannels(writer) if suf in _NUMBERED else writer


def write_log(path: str | Path, messages: Iterable[can.Message]) -> int:
    """Write ``messages`` to ``path``; return how many."""
    n = 0
    w = open_writer(path)
    try:
        for msg in messages:
            w.on_message_received(msg)
            n += 1
    finally:
        w.stop()
    return n


def read_log(
    path: str | Path, channel_names: dict[int, str] | None = None
) -> Iterator[can.Message]:
    """Frames of a log file in file order; BLF/ASC channel numbers map back to bus names."""
    suf = _suffix(path)
    if not Path(path).is_file():
        raise DataError(f"log file {path} not found")
    names = channel_names
    if names is None and suf in _NUMBERED:
        names = {v: k for k, v in CHANNEL_NUMBERS.items()}
    kwargs = {"relative_timestamp": False} if suf == ".asc" else {}
    try:
        reader = can.LogReader(str(path), **kwargs)
        for msg in reader:
            if names and isinstance(msg.channel, int) and msg.channel in names:
                msg.channel = names[msg.channel]
            yield msg
    except DataError:
        raise
    except Exception as exc:  # python-can raises format-specific errors on a broken file
        raise DataError(f"cannot read log {path}: {exc}") from None


def record(
    bus: can.BusABC,
    path: str | Path,
    duration: float | None = None,
    max_frames: int | None = None,
    channel: str | None = None,
    clock=time.monotonic,
) -> int:
    """Record frames from ``bus`` to ``path`` until ``duration`` s or ``max_frames``."""
    w = open_writer(path, channel=channel or str(getattr(bus, "channel", "vcan0") or "vcan0"))
    n = 0
    t_end = None if duration is None else clock() + duration
    try:
        while max_frames is None or n < max_frames:
            timeout = 0.1 if t_end is None else t_end - clock()
            if t_end is not None and timeout <= 0:
                break
            msg = bus.recv(timeout=min(timeout, 0.1))
            if msg is None:
                continue
            if channel is not None:
                msg.channel = channel
            w.on_message_received(msg)
            n += 1
    except KeyboardInterrupt:
        pass
    finally:
        w.stop()
    return n


def replay_to_bus(
    messages: Iterable[can.Message], bus: can.BusABC, realtime: bool = True, speed: float = 1.0
) -> int:
    """Send ``messages`` on ``bus`` with their original spacing (``/ speed``) or at once."""
    n = 0
    t_first = w_first = None
    for msg in messages:
        if msg.is_error_frame:
            continue
        if realtime:
            if t_first is None:
                t_first, w_first = msg.timestamp, time.monotonic()
            delay = (msg.timestamp - t_first) / speed - (time.monotonic() - w_first)
            if delay > 0:
                time.sleep(delay)
        try:
            bus.send(msg, timeout=0.1)
            n += 1
        except can.CanError:
            pass
    return n


def replay_into(
    node: Node, messages: Iterable[can.Message], realtime: bool = False, speed: float = 1.0
) -> list[can.Message]:
    """Feed a log into ``node`` in log time, stepping it at its period; return what it sent.

    Times count from the first frame's timestamp: frames go to ``node.receive(msg, t)`` and
    ``node.step(t)`` runs at ``t = k * node.period`` in between; as in the virtual executor, a
    frame stamped ``t`` is delivered before a step at the same ``t``.
    """
    period = getattr(node, "period", None) or 0.0
    out: list[can.Message] = []
    t0 = None
    k = 0
    w0 = time.monotonic()
    for msg in messages:
        if t0 is None:
            t0 = msg.timestamp
        t = msg.timestamp - t0
        while period and k * period < t:
            tk = k * period
            if realtime:
                delay = tk / speed - (time.monotonic() - w0)
                if delay > 0:
                    time.sleep(delay)
            out.extend(node.step(tk) or ())
            k += 1
        node.receive(msg, t)
    return out


def _make_node(spec: str) -> Node:
    """Build a node from ``"module:callable"`` (a class or factory taking no arguments)."""
    import importlib

    mod_name, _, attr = spec.partition(":")
    if not mod_name or not attr:
        raise ConfigError(f"--node {spec!r}: expected MODULE:CALLABLE")
    try:
        factory = getattr(importlib.import_module(mod_name), attr)
    except (ImportError, AttributeError) as exc:
        raise ConfigError(f"--node {spec!r}: {exc}") from None
    node = factory()
    if not all(hasattr(node, a) for a in ("name", "period", "step", "receive")):
        raise ConfigError(f"--node {spec!r}: expected a Node (name, period, step, receive)")
    return node


def _open_bus(interface: str, channel: str, bitrate: int | None, port: int | None = None):
    from dbc.pycan_adapter import open_bus

    kw: dict = {"bitrate": bitrate} if bitrate else {}
    if port is not None:
        if interface != "udp_multicast":
            raise ConfigError(f"--port {port}: only for the udp_multicast interface")
        kw["port"] = port
    return open_bus(interface, channel, **kw)


@click.command("log")
@click.argument("output", type=click.Path(dir_okay=False))
@click.option("--interface", "-i", default="socketcan", show_default=True)
@click.option("--channel", "-c", default="vcan0", show_default=True)
@click.option("--bitrate", type=int, default=None, help="Bitrate for adapters that need it.")
@click.option("--port", type=int, default=None, help="UDP port (udp_multicast; as ehpv hil).")
@click.option("--duration", "-d", type=float, default=None, help="Seconds (default: Ctrl-C).")
@click.option("--max-frames", "-n", type=int, default=None)
@click.option("--name", default=None, help="Bus name to store as the channel (e.g. tractor).")
def log_cmd(output, interface, channel, bitrate, port, duration, max_frames, name) -> None:
    """Record a python-can bus to OUTPUT (.blf .asc .log .csv .mf4, by suffix)."""
    _suffix(output)
    bus = _open_bus(interface, channel, bitrate, port)
    try:
        n = record(bus, output, duration=duration, max_frames=max_frames, channel=name)
    finally:
        bus.shutdown()
    click.echo(f"{n} frames -> {output}")


@click.command("replay")
@click.argument("log", type=click.Path(dir_okay=False))
@click.option("--interface", "-i", default=None, help="python-can interface to replay onto.")
@click.option("--channel", "-c", default="vcan0", show_default=True)
@click.option("--bitrate", type=int, default=None)
@click.option("--port", type=int, default=None, help="UDP port (udp_multicast; as ehpv hil).")
@click.option("--fast", is_flag=True, help="As fast as possible instead of original timing.")
@click.option("--speed", type=float, default=1.0, show_default=True, help="Time scale.")
@click.option("--decode", "dbc_name", default=None, help="Decode into a codec (tractor, ...).")
@click.option(
    "--node",
    "node_spec",
    default=None,
    help="Replay into a node: MODULE:CALLABLE returning one (stepped at its period).",
)
@click.option("--out", "out_log", default=None, help="With --node: log the node's frames here.")
@click.option(
    "--allow-transmit",
    is_flag=True,
    help="Needed to send on an interface other than virtual, udp_multicast or vcan.",
)
def replay_cmd(
    log,
    interface,
    channel,
    bitrate,
    port,
    fast,
    speed,
    dbc_name,
    node_spec,
    out_log,
    allow_transmit,
) -> None:
    """Replay LOG onto a bus (--interface), into a node (--node) or a codec (--decode DBC)."""
    if interface is None and dbc_name is None and node_spec is None:
        raise ConfigError(
            "replay: expected --interface (onto a bus), --node MODULE:CALLABLE or --decode DBC"
        )
    msgs = read_log(log)
    if node_spec is not None:
        node = _make_node(node_spec)
        sent = replay_into(node, msgs, realtime=not fast, speed=speed)
        if out_log:
            write_log(out_log, sent)
        click.echo(json.dumps({"node": node.name, "frames_out": len(sent), "out": out_log}))
        return
    if interface is not None:
        from dbc.pycan_adapter import is_simulation_bus

        bus = _open_bus(interface, channel, bitrate, port)
        try:
            if not allow_transmit and not is_simulation_bus(bus):
                raise ConfigError(
                    f"replay onto {interface}:{channel} would transmit on a real bus: "
                    "pass --allow-transmit"
                )
            n = replay_to_bus(msgs, bus, realtime=not fast, speed=speed)
        finally:
            bus.shutdown()
        click.echo(f"{n} frames replayed onto {interface}:{channel}")
        return
    from collections import Counter

    from dbc import Codec

    codec = Codec(dbc_name)
    counts: Counter[str] = Counter()
    total = 0
    for msg in msgs:
        total += 1
        d = codec.decode(msg)
        if d is not None:
            counts[d.name] += 1
    click.echo(
        json.dumps(
            {
                "frames": total,
                "decoded": dict(sorted(counts.items())),
                "rejections": dict(sorted(codec.rejections.items())),
                "unprotected": dict(codec.unprotected),
            },
            indent=2,
        )
    )
