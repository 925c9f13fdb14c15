"""Record any python-can bus to a log file and replay a log onto a bus or into a node.

Formats by suffix, through python-can: ``.blf`` (Vector binary), ``.asc`` (Vector ASCII),
``.log`` (can-utils ``candump -L``), ``.csv`` and ``.mf4`` (ASAM MDF4, via asammdf).
The ``.log`` writer here prints exactly can-utils' line,
``(%010lu.%06lu) <dev> <id>#<data>`` as ``candump -L`` writes it: seconds zero-padded to ten
digits, ids as 3 (11-bit) or 8 (29-bit) upper-case hex digits, no direction suffix, ``R`` and
the DLC for remote frames. python-can's reader reads it back. A node's own log (``hil --log``,
``replay --node --log``) holds frames both ways, so there each line ends in python-can's
direction mark, `` R`` received or `` T`` sent (its reader and :mod:`tools.data.log_formats` take
it; can-utils' ``canplayer`` reads the first three fields and ignores it).

BLF, ASC, TRC and MF4 number their channels; the ehpv bus names map to numbers through
:data:`CHANNEL_NUMBERS` on writing (other names get the next numbers) and back on reading, with
the map kept in a sidecar ``<log>.channels.json``, so a two-bus log keeps its buses. Reading
takes logs as users have them (:mod:`tools.data.log_formats`): candump text with comments under any
suffix, ``.trc``, an explicit format, and a channel map (``--map can0=tractor``).
"""

from __future__ import annotations

import heapq
import importlib
import math
import time
from collections import Counter
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

import can

from dbc import Codec
from dbc.errors import ConfigError, DataError
from dbc.node import Node
from tools.data import log_formats
from tools.data.outputs import atomic_path, check_file, refuse_fifo

#: bus name -> python-can channel number in BLF/ASC files (written there as number + 1).
CHANNEL_NUMBERS: dict[str, int] = {"tractor": 0, "steering_io": 1}
SUFFIXES = (".blf", ".asc", ".log", ".csv", ".mf4", ".trc")
_NUMBERED = (".blf", ".asc", ".mf4", ".trc")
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
    """Write frames as can-utils ``candump -L`` lines (see :func:`candump_line`); with
    ``direction`` each ends in `` R`` (received) or `` T`` (sent), as python-can writes it."""

    def __init__(
        self, path: str | Path, channel: str = "vcan0", width: int = 0, direction: bool = False
    ) -> None:
        self.file = open(path, "w", encoding="ascii", newline="\n")  # noqa: SIM115
        self.channel = channel
        self.width = width
        self.direction = direction

    def on_message_received(self, msg: can.Message) -> None:
        line = candump_line(msg, self.channel, self.width)
        if self.direction and not msg.is_error_frame:
            line += " R" if msg.is_rx else " T"
        self.file.write(line + "\n")

    def stop(self) -> None:
        if not self.file.closed:
            self.file.close()

    def __enter__(self) -> CandumpLogWriter:
        return self

    def __exit__(self, *exc) -> None:
        self.stop()


class _NumberedChannels(can.Listener):
    """Map bus names to channel numbers for formats that only store numbers."""

    def __init__(self, writer: can.Listener, path: str | Path | None = None) -> None:
        self.writer = writer
        self.path = path
        self.numbers = dict(CHANNEL_NUMBERS)
        self._used: set[str] = set()

    def on_message_received(self, msg: can.Message) -> None:
        ch = msg.channel
        if isinstance(ch, str) and not ch.isdigit():
            n = self.numbers.get(ch)
            if n is None:
                n = self.numbers[ch] = max(self.numbers.values(), default=-1) + 1
            self._used.add(ch)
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
        if self.path is not None and self._used:  # the format keeps numbers only
            log_formats.write_sidecar(
                self.path, {b: n for b, n in self.numbers.items() if b in self._used}
            )

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.stop()


def _suffix(path: str | Path) -> str:
    suf = Path(path).suffix.lower()
    if suf not in SUFFIXES:
        raise ConfigError(f"log file {path}: suffix {suf!r} unknown, expected one of {SUFFIXES}")
    return suf


def check_log_file(path: str | Path, force: bool = False) -> Path:
    """A log target by :mod:`tools.data.outputs`: a suffix this module writes, a new file unless
    ``force``, a folder that can be written (checked before any work starts)."""
    _suffix(path)
    return check_file(path, force, "log file")


def open_writer(
    path: str | Path,
    channel: str = "vcan0",
    width: int = 0,
    target: str | Path | None = None,
    direction: bool = False,
) -> can.Listener:
    """A listener writing ``path`` in the format its suffix names; ``.stop()`` closes it.

    ``target``: the name ``path`` will be renamed to (a temporary file's), for the sidecar.
    ``direction``: a ``.log`` marks each frame received or sent (a node's own log; the other
    formats always keep the direction)."""
    suf = _suffix(path)
    if suf == ".log":
        return CandumpLogWriter(path, channel=channel, width=width, direction=direction)
    try:
        # python-can's ASC writer gets the header's milliseconds wrong (tools.data.log_formats)
        writer = log_formats.AscWriter(str(path)) if suf == ".asc" else can.Logger(str(path))
    except Exception as exc:
        raise DataError(f"cannot write log {path}: {exc}") from None
    return _NumberedChannels(writer, target or path) if suf in _NUMBERED else writer


def write_log(
    path: str | Path, messages: Iterable[can.Message], force: bool = False, direction: bool = False
) -> int:
    """Write ``messages`` to ``path`` (by :mod:`tools.data.outputs`: a new file unless ``force``,
    through a temporary file renamed into place); return how many."""
    _suffix(path)
    n = 0
    with atomic_path(path, force, "log file") as tmp:
        w = open_writer(tmp, target=path, direction=direction)
        try:
            for msg in messages:
                w.on_message_received(msg)
                n += 1
        finally:
            w.stop()
    return n


def read_log(
    path: str | Path,
    channel_names: dict[int, str] | None = None,
    *,
    fmt: str | None = None,
    channel_map: dict[str, str] | None = None,
) -> Iterator[can.Message]:
    """Frames of a log file in file order; channel numbers map back to bus names (sidecar or
    :data:`CHANNEL_NUMBERS`), then ``channel_map`` renames channels (``{"can0": "tractor"}``).
    The format is ``fmt``, else the suffix's, else the content's (candump text)."""
    if not Path(path).exists():
        raise DataError(f"log file {path} not found")
    refuse_fifo(path, "a CAN log file")  # a FIFO would block the reader
    kind = log_formats.format_of(path, fmt)
    names = channel_names
    if names is None and kind in log_formats.NUMBERED:
        names = log_formats.read_sidecar(path) or {v: k for k, v in CHANNEL_NUMBERS.items()}
    mapping = channel_map or {}
    try:
        if kind == "candump":
            reader = log_formats.CandumpReader(path)
        else:
            reader = log_formats.python_can_reader(path, kind)
        one_based = kind == "trc"  # python-can writes TRC buses 1-based and reads them as is
        for msg in reader:
            if one_based and isinstance(msg.channel, int):
                msg.channel -= 1
            if names and isinstance(msg.channel, int) and msg.channel in names:
                msg.channel = names[msg.channel]
            if mapping:
                new = mapping.get(str(msg.channel))
                if new is not None:
                    msg.channel = new
            yield msg
    except DataError:
        raise
    except Exception as exc:  # python-can raises format-specific errors on a broken file
        raise DataError(f"cannot read log {path}: {exc}") from None


#: s: how far out of time order a log's frames may be and still be put back in order on replay
REORDER_WINDOW_S = 2.0


@dataclass
class TimeOrder:
    """What :func:`in_time_order` did: ``out_of_order``, frames stamped before one earlier in
    the file (put back in their place); ``beyond_window``, frames stamped before one already
    given out (more than the window late: given out at once, where they were)."""

    out_of_order: int = 0
    beyond_window: int = 0


def in_time_order(
    messages: Iterable[can.Message],
    window_s: float = REORDER_WINDOW_S,
    account: TimeOrder | None = None,
) -> Iterator[can.Message]:
    """``messages`` in the order of their time stamps, within a window of ``window_s`` s.

    ``candump -L can0 can1`` writes each interface's frames as it reads them, stamped with the
    kernel's reception time: when candump was held up, one interface's backlog comes before the
    other's, and the file is out of time order by as long as the hold-up. Played in file order,
    one frame stamped ahead holds back every frame after it (a replay that waits for the stamps
    then sends them in a burst). The stamps are right, so their order is the bus as it was: a
    heap holds the frames of the last ``window_s`` s of stamps and gives out the earliest
    (frames of one stamp in file order), with memory bounded by the window, not the log. What
    it put back, and what was too late to, is counted in ``account``.
    """
    heap: list[tuple[float, int, can.Message]] = []
    newest = -math.inf
    last_out = -math.inf
    acc = account if account is not None else TimeOrder()
    for seq, msg in enumerate(messages):
        ts = msg.timestamp
        if ts < newest:
            acc.out_of_order += 1
        if ts < last_out:  # later than the window allows: it goes out now, where it was
            acc.beyond_window += 1
            yield msg
            continue
        newest = max(newest, ts)
        heapq.heappush(heap, (ts, seq, msg))
        while heap and heap[0][0] <= newest - window_s:
            last_out, _, out = heapq.heappop(heap)
            yield out
    while heap:
        last_out, _, out = heapq.heappop(heap)
        yield out


def record(
    bus: can.BusABC,
    path: str | Path,
    duration: float | None = None,
    max_frames: int | None = None,
    channel: str | None = None,
    clock=time.monotonic,
    target: str | Path | None = None,
) -> int:
    """Record frames from ``bus`` to ``path`` until ``duration`` s or ``max_frames``.

    ``path`` is written as it comes (callers give a temporary file, see :func:`log_cmd`)."""
    dev = channel or str(getattr(bus, "channel", "vcan0") or "vcan0")
    w = open_writer(path, channel=dev, target=target)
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
    node: Node,
    messages: Iterable[can.Message],
    realtime: bool = False,
    speed: float = 1.0,
    tail_s: float = 0.0,
) -> list[can.Message]:
    """Feed a log into ``node`` in log time, stepping it at its period; return what it sent.

    Times count from the first frame's timestamp: frames go to ``node.receive(msg, t)`` and
    ``node.step(t)`` runs at ``t = k * node.period`` in between; as in the virtual executor, a
    frame stamped ``t`` is delivered before a step at the same ``t``. ``tail_s`` steps on after
    the last frame (a node's slower tasks then still read what came last).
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
    if t0 is not None and period and tail_s > 0:
        end = t + tail_s
        while k * period <= end:
            out.extend(node.step(k * period) or ())
            k += 1
    return out


#: ``--node`` shorthands: the project's own nodes with their default configuration.
NODE_SHORTHANDS = {"firmware": "firmware_sim.node:FirmwareNode"}


def make_node(spec: str) -> Node:
    """Build a node from ``"module:callable"`` (a class or factory taking no arguments) or a
    shorthand of :data:`NODE_SHORTHANDS`."""
    spec = NODE_SHORTHANDS.get(spec, spec)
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


def open_command_bus(interface: str, channel: str, bitrate: int | None, port: int | None = None):
    """The bus ``ehpv log`` and ``ehpv replay`` name by their options (``--port`` only for
    udp_multicast, as ``ehpv hil``)."""
    # lazy: python-can: loaded only when a bus is opened
    from dbc.bus.pycan import open_bus

    kw: dict = {"bitrate": bitrate} if bitrate else {}
    if port is not None:
        if interface != "udp_multicast":
            raise ConfigError(f"--port {port}: only for the udp_multicast interface")
        kw["port"] = port
    return open_bus(interface, channel, **kw)


def decode_summary(msgs: Iterable[can.Message], dbc_name: str) -> dict:
    """Frames of a log decoded through the codec ``dbc_name``: the count per message, the
    multi-frame groups reassembled (J1939 transport, NMEA 2000 fast packet; each counted once,
    when complete), the codec's rejections and the frames without end-to-end protection."""
    # lazy: python-can: loaded only when a log is decoded
    from dbc.reassembly import Reassembler

    codec = Codec(dbc_name)
    names = {m.pgn: m.name for m in codec.db.messages if m.is_extended}
    counts: Counter[str] = Counter()
    multi: Counter[str] = Counter()
    asm = Reassembler()
    total = 0
    for msg in msgs:
        total += 1
        done = asm.feed(msg, msg.timestamp or 0.0)
        if done is not None:  # a transport or fast-packet frame: counted when complete
            multi.update(f"{names.get(pg.pgn, f'PGN {pg.pgn}')} ({pg.via})" for pg in done)
            continue
        d = codec.decode(msg)
        if d is not None:
            counts[d.name] += 1
    return {
        "frames": total,
        "decoded": dict(sorted(counts.items())),
        "reassembled": dict(sorted(multi.items())),
        "rejections": dict(sorted(codec.rejections.items())),
        "unprotected": dict(codec.unprotected),
    }
