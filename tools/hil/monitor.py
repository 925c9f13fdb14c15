"""``ehpv monitor``: live decoding of the tractor and steering I/O buses through the DBCs.

Every frame goes through :class:`dbc.Codec` (neutral observer, no node): J1939 frames are found
by PGN (SAE J1939-21: PDU1 PGNs without their destination byte), whatever their source address,
and the end-to-end checks (counter, checksum) run as on a receiving node. Per message: frames,
rate [Hz] over the last interval and the whole run, the last decoded values (engineering units
of the DBC are converted to SI by the codec), the source addresses seen, and the rejections
(bad length, checksum, counter, out of range, ...) charged to the message they came under;
frames of no known message are counted by identifier.

Multi-frame parameter groups are reassembled as an observer: J1939-21 transport sessions (BAM
and RTS/CTS, both directions, :class:`dbc.transport.Transport` with ``sniff=True``) and NMEA
2000 fast packets (:mod:`dbc.fast_packet`); each completed group counts under its message (a
DM1 shows its lamps and its whole DTC list, PGN 129029 its position) or under ``PGN <n>``.

The monitor never transmits: it is safe on a tractor's bus. ``--duration`` and ``--json`` make
it a tool for scripts: the summary is printed once at the end as JSON. ``--log FILE`` decodes a
log file instead of a live bus (``--format``, ``--map can0=tractor`` as ``ehpv replay``). Values
are printed at full precision (GNSS latitude in radians needs more than 6 decimals).
"""

from __future__ import annotations

import queue
import time
from collections import Counter
from dataclasses import dataclass, field
from typing import Any, TextIO

import can

from dbc import Codec, load_database
from dbc.dm1 import PGN_DM1, decode_dm1
from dbc.fast_packet import PGN_GNSS_POSITION_DATA, gnss_position_data
from dbc.reassembly import Reassembler


@dataclass
class MessageView:
    """What the monitor knows about one message."""

    name: str
    bus: str
    pgn: int | None
    count: int = 0
    window: int = 0
    first_t: float | None = None
    last_t: float | None = None
    rate_hz: float = 0.0
    last: dict[str, float | None] = field(default_factory=dict)
    sources: set[int] = field(default_factory=set)
    rejections: Counter = field(default_factory=Counter)
    via: Counter = field(default_factory=Counter)  # single, bam, rts_cts, fast_packet
    content: dict[str, Any] | None = None  # a DM1's lamps and DTCs, a 129029's fields

    def as_dict(self, elapsed: float) -> dict[str, Any]:
        """JSON-ready summary."""
        return {
            "bus": self.bus,
            "pgn": None if self.pgn is None else f"0x{self.pgn:04X}",
            "count": self.count,
            "rate_hz": round(self.rate_hz, 3),
            "mean_rate_hz": round(self.count / elapsed, 3) if elapsed > 0 else None,
            "last": dict(self.last),
            "sources": [f"0x{s:02X}" for s in sorted(self.sources)],
            "rejections": dict(self.rejections),
            **({"via": dict(self.via)} if self.via else {}),
            **({"content": self.content} if self.content is not None else {}),
        }


class BusMonitor:
    """Decoder and statistics for named buses (``"tractor"``, ``"steering_io"``)."""

    def __init__(self, bus_names: list[str]) -> None:
        self.codecs = {b: Codec(load_database(b), node=None) for b in bus_names}
        self.views: dict[str, MessageView] = {}
        self.unknown: dict[str, Counter] = {b: Counter() for b in bus_names}
        self.frames: Counter = Counter()
        self.reassembly = {b: Reassembler(b) for b in bus_names}
        self._pgn_names = {
            m.pgn: m.name for c in self.codecs.values() for m in c.db.messages if m.is_extended
        }
        self._ids: dict[str, dict[tuple[int, bool], str | None]] = {b: {} for b in bus_names}
        self.t0 = time.monotonic()
        self._win_t = self.t0

    def _message_of(self, bus: str, msg: can.Message) -> str | None:
        key = (msg.arbitration_id, msg.is_extended_id)
        cache = self._ids[bus]
        if key in cache:
            return cache[key]
        codec = self.codecs[bus]
        name = None
        aid = msg.arbitration_id
        for m in codec.db.messages:
            if m.is_extended != msg.is_extended_id:
                continue
            if m.is_extended:
                pgn = (aid >> 8) & 0x3FFFF
                if (pgn >> 8) & 0xFF < 240:
                    pgn &= 0x3FF00
                if m.pgn == pgn:
                    name = m.name
                    break
            elif m.frame_id == aid:
                name = m.name
                break
        cache[key] = name
        return name

    def feed(self, bus: str, msg: can.Message, t: float | None = None) -> None:
        """Decode one frame received on ``bus``."""
        t = time.monotonic() if t is None else t
        codec = self.codecs[bus]
        self.frames[bus] += 1
        done = self.reassembly[bus].feed(msg, t - self.t0)
        if done is not None:
            for pg in done:
                self._assembled(bus, pg, t)
            return
        before = Counter(codec.rejections)
        dec = codec.decode(msg, t - self.t0)
        name = dec.name if dec is not None else self._message_of(bus, msg)
        if name is None:
            ident = (
                f"0x{msg.arbitration_id:08X}"
                if msg.is_extended_id
                else f"0x{msg.arbitration_id:03X}"
            )
            self.unknown[bus][ident] += 1
            return
        v = self.views.get(name)
        if v is None:
            spec = codec.message(name)
            v = self.views[name] = MessageView(name, bus, spec.pgn if spec.is_extended else None)
        v.count += 1
        v.window += 1
        v.first_t = t if v.first_t is None else v.first_t
        v.last_t = t
        if msg.is_extended_id:
            v.sources.add(msg.arbitration_id & 0xFF)
        if dec is None:
            v.rejections.update(codec.rejections - before)
        else:
            v.last = dict(dec.signals)
            v.via["single"] += 1
            if spec_pgn(msg) == PGN_DM1:
                v.content = decode_dm1(bytes(msg.data))

    def _assembled(self, bus: str, pg, t: float) -> None:
        name = self._pgn_names.get(pg.pgn, f"PGN {pg.pgn}")
        v = self.views.get(name)
        if v is None:
            v = self.views[name] = MessageView(name, bus, pg.pgn)
        v.count += 1
        v.window += 1
        v.first_t = t if v.first_t is None else v.first_t
        v.last_t = t
        v.sources.add(pg.sa)
        v.via[pg.via] += 1
        if pg.pgn == PGN_DM1:
            try:
                v.content = decode_dm1(pg.data)
            except ValueError:
                v.rejections["malformed"] += 1
        elif pg.pgn == PGN_GNSS_POSITION_DATA:
            g = gnss_position_data(pg.data)
            v.content = None if g is None else dict(vars(g))
        else:
            v.content = {"data": pg.data.hex()}

    def tick(self, now: float | None = None) -> None:
        """Close a rate window: rate = frames since the last tick / its length."""
        now = time.monotonic() if now is None else now
        dt = now - self._win_t
        if dt <= 0:
            return
        for v in self.views.values():
            v.rate_hz = v.window / dt
            v.window = 0
        self._win_t = now

    def summary(self, now: float | None = None) -> dict[str, Any]:
        """Everything as one JSON-ready document."""
        elapsed = (time.monotonic() if now is None else now) - self.t0
        return {
            "elapsed_s": round(elapsed, 3),
            "frames": dict(self.frames),
            "multi_frame": {b: r.frames for b, r in self.reassembly.items() if r.frames},
            "transport_aborts": {
                b: r.transport.aborts for b, r in self.reassembly.items() if r.transport.aborts
            },
            "messages": {n: v.as_dict(elapsed) for n, v in sorted(self.views.items())},
            "unknown": {b: dict(c) for b, c in self.unknown.items() if c},
            "rejections": {b: dict(c.rejections) for b, c in self.codecs.items()},
        }

    def table(self) -> str:
        """A plain-text table for the live view."""
        rows = [f"{'message':26s} {'bus':11s} {'pgn':>7s} {'Hz':>8s} {'count':>8s} rej  last"]
        for n, v in sorted(self.views.items()):
            last = ", ".join(
                f"{k}={'-' if x is None else f'{x:.4g}'}" for k, x in list(v.last.items())[:4]
            )
            pgn = "" if v.pgn is None else f"{v.pgn:05X}"
            rej = sum(v.rejections.values())
            rows.append(
                f"{n:26s} {v.bus:11s} {pgn:>7s} {v.rate_hz:8.1f} {v.count:8d} {rej:3d}  {last}"
            )
        for b, c in self.unknown.items():
            if c:
                rows.append(f"unknown on {b}: {sum(c.values())} frames, {len(c)} ids")
        return "\n".join(rows)


def spec_pgn(msg: can.Message) -> int | None:
    """The PGN of a 29-bit frame (PDU1 without its destination), None for 11-bit."""
    if not msg.is_extended_id:
        return None
    pgn = (msg.arbitration_id >> 8) & 0x3FFFF
    return pgn & 0x3FF00 if (pgn >> 8) & 0xFF < 240 else pgn


def monitor_log(path: str, fmt: str | None, mapping: dict[str, str], names: list[str]):
    """Decode a log file's frames on the buses ``names`` (other channels are counted)."""
    # lazy: python-can: loaded only when a frame log is read or written
    from tools.data.can_log import read_log

    mon = BusMonitor(names)
    first = last = None
    for msg in read_log(path, fmt=fmt, channel_map=mapping):
        t = msg.timestamp or 0.0
        if first is None:
            first = mon.t0 = mon._win_t = t
        last = t
        ch = str(msg.channel)
        if ch in mon.codecs:
            mon.feed(ch, msg, t)
        else:
            mon.unknown.setdefault(f"channel {ch}", Counter())["frames"] += 1
    mon.tick(last if last is not None else mon.t0)
    return mon, (last if last is not None else mon.t0)


class _Inbox(can.Listener):
    def __init__(self, name: str, q: queue.SimpleQueue) -> None:
        self.name, self.q = name, q

    def on_message_received(self, msg: can.Message) -> None:
        self.q.put((self.name, msg, time.monotonic()))

    def on_error(self, exc: Exception) -> None:
        pass


def monitor_buses(
    buses: dict[str, can.BusABC],
    duration: float | None,
    *,
    interval: float = 1.0,
    out: TextIO | None = None,
) -> BusMonitor:
    """Listen to ``buses`` for ``duration`` s (None: until Ctrl-C); print a table each interval."""
    mon = BusMonitor(list(buses))
    q: queue.SimpleQueue = queue.SimpleQueue()
    notifiers = [can.Notifier(b, [_Inbox(n, q)], timeout=0.05) for n, b in buses.items()]
    end = None if duration is None else time.monotonic() + duration
    next_tick = time.monotonic() + interval
    try:
        while end is None or time.monotonic() < end:
            wait = min(next_tick, end if end is not None else next_tick) - time.monotonic()
            try:
                name, msg, t = q.get(timeout=max(wait, 0.0))
                mon.feed(name, msg, t)
            except queue.Empty:
                pass
            if time.monotonic() >= next_tick:
                mon.tick()
                next_tick += interval
                if out is not None:
                    out.write("\x1b[2J\x1b[H" if out.isatty() else "\n")
                    out.write(mon.table() + "\n")
                    out.flush()
    except KeyboardInterrupt:
        pass
    finally:
        for n in notifiers:
            n.stop(timeout=0.2)
        while True:  # frames already received still count
            try:
                name, msg, t = q.get_nowait()
            except queue.Empty:
                break
            mon.feed(name, msg, t)
        mon.tick()
    return mon
