"""Virtual-time CAN: a bus model with transmission time, arbitration and faults, and the executor.

:class:`VirtualTimeBus` models one CAN bus at its bitrate. A frame occupies the bus for its length
in bits, bit stuffing included: worst case by default (Davis et al., "Controller Area Network
(CAN) schedulability analysis: refuted, revisited and revised", 2007):

    bits = g + 8 n + 13 + floor((g + 8 n - 1) / 4),   g = 34 (11-bit id) or 54 (29-bit id)

or the exact stuff-bit count of the frame's bit stream (``stuffing="exact"``, CRC-15 included).
A frame is delivered to the other nodes at the end of its end-of-frame field (the 3-bit
interframe space follows before the next start of frame). When the bus falls idle, the
pending frames of all nodes arbitrate: the lowest identifier wins, bit by bit as on the wire
(11-bit base id first, a standard frame beats an extended one with the same base id, a data
frame beats a remote frame). Each node has its own TX queue: ``"priority"`` (mailboxes, the
node's lowest id competes) or ``"fifo"`` (the oldest frame competes: priority inversion).

Faults (:class:`Fault`) act by schedule on the frames that match them:
``drop`` (the frame never reaches the receivers), ``delay`` (delivered ``delay`` s late),
``corrupt`` (payload bytes XOR-ed after the CAN CRC, e.g. a faulty gateway or transceiver: the
end-to-end checksum must catch it), ``duplicate`` (delivered twice), ``bus_off`` (the sender,
or every node, transmits nothing while the fault is active; queued frames are lost) and
``error_frame`` (an error frame is delivered in place of the frame).

:class:`VirtualTimeExecutor` steps nodes at their periods and moves frames between them in
integer nanoseconds, so a run is bit-reproducible.
"""

from __future__ import annotations

import heapq
import math
from collections import Counter
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import Any

import can
import numpy as np

from dbc.errors import ConfigError
from dbc.node import Node

FAULT_KINDS = ("drop", "delay", "corrupt", "duplicate", "bus_off", "error_frame")
_NS = 1_000_000_000
_NO_KINDS: frozenset[str] = frozenset()
_NO_FAULTS: tuple = ()


def frame_bits_worst(dlc: int, extended: bool) -> int:
    """Worst-case bits of a data frame with ``dlc`` bytes, stuffing and 3-bit IFS included."""
    g = 54 if extended else 34
    n = min(int(dlc), 8)
    return g + 8 * n + 13 + (g + 8 * n - 1) // 4


def _crc15(bits: list[int]) -> int:
    crc = 0
    for b in bits:
        nxt = b ^ ((crc >> 14) & 1)
        crc = (crc << 1) & 0x7FFF
        if nxt:
            crc ^= 0x4599
    return crc


def frame_bits_exact(msg: can.Message) -> int:
    """Exact bits of ``msg`` on the wire: stuff bits counted from SOF to the CRC, 3-bit IFS.

    The bit stream follows ISO 11898-1 (classical CAN): SOF, identifier (SRR/IDE for 29-bit),
    RTR, r0/r1, DLC, data, CRC-15 (poly 0x4599); a stuff bit follows five equal bits.
    """
    aid = msg.arbitration_id
    dlc = msg.dlc
    rtr = 1 if msg.is_remote_frame else 0
    bits: list[int] = [0]  # SOF (dominant)
    if msg.is_extended_id:
        base, ext = (aid >> 18) & 0x7FF, aid & 0x3FFFF
        bits += [(base >> i) & 1 for i in range(10, -1, -1)]
        bits += [1, 1]  # SRR, IDE
        bits += [(ext >> i) & 1 for i in range(17, -1, -1)]
        bits += [rtr, 0, 0]  # RTR, r1, r0
    else:
        bits += [(aid >> i) & 1 for i in range(10, -1, -1)]
        bits += [rtr, 0, 0]  # RTR, IDE, r0
    bits += [(dlc >> i) & 1 for i in range(3, -1, -1)]
    if not rtr:
        for byte in bytes(msg.data)[: min(dlc, 8)]:
            bits += [(byte >> i) & 1 for i in range(7, -1, -1)]
    crc = _crc15(bits)
    bits += [(crc >> i) & 1 for i in range(14, -1, -1)]
    stuff = 0
    run_bit, run = bits[0], 0
    for b in bits:
        if b == run_bit:
            run += 1
        else:
            run_bit, run = b, 1
        if run == 5:
            stuff += 1
            run_bit, run = 1 - b, 1  # the stuff bit starts a new run
    # + CRC delimiter, ACK slot, ACK delimiter, EOF (7), IFS (3)
    return len(bits) + stuff + 13


def arbitration_key(msg: can.Message) -> tuple[int, int, int, int]:
    """Sort key that reproduces bitwise CAN arbitration (smaller wins)."""
    aid = msg.arbitration_id
    rtr = 1 if msg.is_remote_frame else 0
    if msg.is_extended_id:
        return ((aid >> 18) & 0x7FF, 1, aid & 0x3FFFF, rtr)
    return (aid & 0x7FF, 0, 0, rtr)


@dataclass
class Fault:
    """A scheduled fault: ``kind`` on matching frames sent in [start, end) seconds.

    A frame matches when its id is in ``ids`` (all ids if None), its sender is ``node`` (any if
    None); of the matching frames every ``every``-th is hit (or each with ``probability``, from
    a generator seeded with ``seed``), at most ``count`` times. ``delay`` [s] for ``delay``;
    ``xor`` and ``byte`` for ``corrupt`` (``data[byte] ^= xor``).
    """

    kind: str
    start: float = 0.0
    end: float = math.inf
    ids: frozenset[int] | None = None
    node: str | None = None
    every: int = 1
    probability: float | None = None
    count: int | None = None
    delay: float = 0.0
    xor: int = 0x01
    byte: int = 0
    seed: int = 0
    _matched: int = field(default=0, init=False, repr=False)
    _applied: int = field(default=0, init=False, repr=False)
    _rng: Any = field(default=None, init=False, repr=False)

    def __post_init__(self) -> None:
        if self.kind not in FAULT_KINDS:
            raise ConfigError(f"fault kind {self.kind!r}: expected one of {list(FAULT_KINDS)}")
        if self.ids is not None:
            self.ids = frozenset(int(i) for i in self.ids)
        if self.every < 1:
            raise ConfigError(f"fault {self.kind}: every={self.every}, expected >= 1")
        if self.end < self.start:
            raise ConfigError(f"fault {self.kind}: end {self.end} before start {self.start}")
        if self.probability is not None:
            self._rng = np.random.default_rng(self.seed)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Fault:
        """Build from a scenario table, e.g. ``{"kind": "drop", "start": 1.0, "ids": [0x110]}``."""
        known = {
            "kind",
            "start",
            "end",
            "ids",
            "node",
            "every",
            "probability",
            "count",
            "delay",
            "xor",
            "byte",
            "seed",
        }
        bad = set(d) - known
        if bad:
            raise ConfigError(f"fault {d}: unknown keys {sorted(bad)}, expected {sorted(known)}")
        return cls(**d)

    def hits(self, msg: can.Message, sender: str | None, t: float) -> bool:
        """Whether this fault hits ``msg`` sent by ``sender`` at ``t`` (advances its counters)."""
        if not (self.start <= t < self.end):
            return False
        if self.ids is not None and msg.arbitration_id not in self.ids:
            return False
        if self.node is not None and sender != self.node:
            return False
        if self.count is not None and self._applied >= self.count:
            return False
        self._matched += 1
        if self.probability is not None:
            hit = bool(self._rng.random() < self.probability)
        else:
            hit = self._matched % self.every == 0
        if hit:
            self._applied += 1
        return hit


class VirtualTimeBus:
    """One CAN bus in virtual time: bitrate, TX queues, arbitration, faults, counters.

    ``counters``: frames_queued, frames_sent, frames_delivered (per frame, not per receiver),
    dropped, delayed, corrupted, duplicated, error_frames, bus_off_lost, tx_overflow.
    ``busy_ns`` accumulates the time the bus carried frames; :meth:`load` divides it.
    ``listeners``: callables ``f(msg)`` or ``can.Listener`` objects (e.g. ``can.Logger``) that see
    every frame as the receivers do.
    """

    def __init__(
        self,
        name: str,
        bitrate: int,
        faults: Iterable[Fault | dict[str, Any]] | None = None,
        *,
        stuffing: str = "worst",
        tx_queue: str = "priority",
        tx_depth: int = 64,
    ) -> None:
        if bitrate <= 0:
            raise ConfigError(f"bus {name!r}: bitrate {bitrate}, expected > 0 bit/s")
        if stuffing not in ("worst", "exact"):
            raise ConfigError(f"bus {name!r}: stuffing {stuffing!r}, expected 'worst' or 'exact'")
        if tx_queue not in ("priority", "fifo"):
            raise ConfigError(f"bus {name!r}: tx_queue {tx_queue!r}, expected priority or fifo")
        self.name = name
        self.bitrate = int(bitrate)
        self.faults = [f if isinstance(f, Fault) else Fault.from_dict(f) for f in faults or ()]
        self.stuffing = stuffing
        self.tx_queue = tx_queue
        self.tx_depth = tx_depth
        self._priority = tx_queue == "priority"
        self._counts: Counter[str] = Counter()  # rare events (faults, overflow)
        self.n_queued = self.n_sent = self.n_delivered = 0
        self.busy_ns = 0
        self.listeners: list[Any] = []
        self._listener_fns: tuple | None = None
        self._listener_src: tuple[int, int] = (0, -1)
        self._ns_per_bit = _NS / self.bitrate
        self._ifs_ns = round(3 * self._ns_per_bit)
        self._fast_len = stuffing == "worst"
        self._worst = {
            (dlc, ext): round(frame_bits_worst(dlc, ext) * self._ns_per_bit)
            for dlc in range(9)
            for ext in (False, True)
        }
        # per sender: heap of (queue order, seq, arbitration key, msg)
        self._queues: dict[str | None, list] = {}
        self._npending = 0
        self.idle_at = 0  # ns at which the bus is free (end of the last IFS)
        self.transmitting = False  # a frame is on the wire (or the bus is reserved for one)

    @property
    def counters(self) -> Counter[str]:
        """Frame and fault counters (a fresh Counter; see the class docstring)."""
        c = Counter(self._counts)
        for k, v in (
            ("frames_queued", self.n_queued),
            ("frames_sent", self.n_sent),
            ("frames_delivered", self.n_delivered),
        ):
            if v:
                c[k] = v
        return c

    def frame_ns(self, msg: can.Message) -> int:
        """Time [ns] ``msg`` occupies the bus (IFS included)."""
        if self.stuffing == "exact":
            return round(frame_bits_exact(msg) * self._ns_per_bit)
        return self._worst[(min(msg.dlc, 8), bool(msg.is_extended_id))]

    def queue(self, msg: can.Message, sender: str | None, seq: int) -> None:
        """Put ``msg`` in ``sender``'s TX queue."""
        q = self._queues.get(sender)
        if q is None:
            q = self._queues[sender] = []
        if len(q) >= self.tx_depth:
            self._counts["tx_overflow"] += 1
            return
        key = (arbitration_key(msg), seq)
        heapq.heappush(q, (key if self._priority else seq, key, msg))
        self._npending += 1
        self.n_queued += 1

    def pending(self) -> int:
        """Number of frames waiting in all TX queues."""
        return self._npending

    def arbitrate(self) -> tuple[can.Message, str | None] | None:
        """Remove and return the frame that wins arbitration now, with its sender."""
        if not self._npending:
            return None
        best = best_q = sender = None
        for s, q in self._queues.items():
            if q:
                k = q[0][1]
                if best is None or k < best:
                    best, best_q, sender = k, q, s
        self._npending -= 1
        return heapq.heappop(best_q)[2], sender

    def drop_queue(self, sender: str | None) -> int:
        """Discard ``sender``'s queued frames (all senders if None); return how many."""
        n = 0
        for s, q in self._queues.items():
            if sender is None or s == sender:
                n += len(q)
                q.clear()
        self._npending -= n
        return n

    def load(self, elapsed: float) -> float:
        """Fraction of ``elapsed`` seconds the bus was busy."""
        return self.busy_ns / (elapsed * _NS) if elapsed > 0 else 0.0

    def _notify(self, msg: can.Message) -> None:
        lst = self.listeners
        fns = self._listener_fns
        if fns is None or self._listener_src != (id(lst), len(lst)):
            # resolved once per change of the list (isinstance on an ABC is not free)
            fns = self._listener_fns = tuple(
                f if callable(f) and not isinstance(f, can.Listener) else f.on_message_received
                for f in lst
            )
            self._listener_src = (id(lst), len(lst))
        for f in fns:
            f(msg)


def restamped(
    msg: can.Message, timestamp: float, channel: str | None, *, is_rx: bool, data=None
) -> can.Message:
    """A copy of data frame ``msg`` with a new time stamp, channel and direction (and ``data``
    in place of its bytes if given); the original frame is not changed."""
    return can.Message(
        timestamp=timestamp,
        arbitration_id=msg.arbitration_id,
        is_extended_id=msg.is_extended_id,
        is_remote_frame=msg.is_remote_frame,
        dlc=msg.dlc,
        data=msg.data if data is None else data,
        channel=channel,
        is_rx=is_rx,
        check=False,
    )


def corrupted(
    msg: can.Message, faults, timestamp: float, channel: str | None, *, is_rx: bool
) -> can.Message:
    """A copy of ``msg`` with the ``corrupt`` faults' ``data[byte] ^= xor`` applied (bytes the
    frame does not have are left alone); the original frame is not changed."""
    data = bytearray(msg.data)
    for f in faults:
        if f.byte < len(data):
            data[f.byte] ^= f.xor & 0xFF
    return restamped(msg, timestamp, channel, is_rx=is_rx, data=data)


@dataclass(slots=True)
class _DelayedFrame:
    bus: VirtualTimeBus
    msg: can.Message
    sender: str | None
    kinds: set
    corrupt: list


class VirtualTimeExecutor:
    """Run nodes and buses in virtual time: ``VirtualTimeExecutor(nodes, buses).run(t_end)``.

    Each node's ``step(t)`` is called at ``t = offset + k * period`` (``node.offset`` if it has
    one; a period of 0 or None means every ``tick``). Frames it returns go, by ``msg.channel``,
    to that bus's TX queue (a single bus takes frames without a channel); frames arrive at the
    other nodes on the bus (all nodes, or those whose ``buses`` attribute names it) through
    ``receive(msg, t_arrival)``, before any node steps at that same instant. Frames queued at
    the same instant arbitrate together. ``run`` may be called again to continue.

    A delivered frame is the sender's own ``can.Message``, stamped with the arrival time,
    ``channel`` = bus name and ``is_rx`` (not copied, for speed; corrupted and error frames
    are new objects): receivers must not modify it, senders must not reuse it.
    """

    _DELIVER, _STEP = 0, 1

    def __init__(
        self,
        nodes: list[Node],
        buses: list[VirtualTimeBus],
        tick: float = 1e-4,
    ) -> None:
        if tick <= 0:
            raise ConfigError(f"tick {tick}: expected > 0 s")
        self.nodes = list(nodes)
        self.buses = {b.name: b for b in buses}
        if len(self.buses) != len(buses):
            raise ConfigError("two buses with the same name: expected unique bus names")
        self.tick = tick
        self.tick_ns = round(tick * _NS)
        self.now_ns = 0
        self.counters: Counter[str] = Counter()
        self._seq = 0
        self._events: list = []
        self._dirty: set[str] = set()
        self._members: dict[str, list[Node]] = {}
        self._rx_cache: dict[tuple, list] = {}
        for bname in self.buses:
            self._members[bname] = [
                n for n in self.nodes if getattr(n, "buses", None) is None or bname in n.buses
            ]
        self._period_ns: list[int] = []
        for i, n in enumerate(self.nodes):
            p = getattr(n, "period", None) or tick
            p_ns = round(p * _NS)
            if p_ns <= 0:
                raise ConfigError(f"node {n.name!r}: period {p}, expected > 0 s")
            self._period_ns.append(p_ns)
            off = round((getattr(n, "offset", 0.0) or 0.0) * _NS)
            heapq.heappush(self._events, (off, self._STEP, i, 0))

    @property
    def t(self) -> float:
        """Current virtual time [s]."""
        return self.now_ns / _NS

    def _bus_for(self, msg: can.Message, node: Node) -> VirtualTimeBus:
        ch = msg.channel
        bus = self.buses.get(ch) if ch is not None else None
        if bus is None:
            if ch is None and len(self.buses) == 1:
                return next(iter(self.buses.values()))
            raise ConfigError(
                f"node {node.name!r} sent a frame on channel {ch!r}: expected one of "
                f"{sorted(self.buses)}"
            )
        return bus

    def _start_tx(self, bus: VirtualTimeBus, t_ns: int) -> None:
        """Start the next transmission on an idle ``bus`` at ``t_ns`` (or reserve the bus)."""
        if t_ns < bus.idle_at:
            # frames queued during the interframe space wait for the bus to be free
            bus.transmitting = True
            self._seq += 1
            heapq.heappush(self._events, (bus.idle_at, self._DELIVER, self._seq, bus))
            return
        faults = bus.faults
        queues = bus._queues
        while True:
            if not bus._npending:
                bus.transmitting = False
                return
            # arbitration (inlined VirtualTimeBus.arbitrate: this is the hot path)
            best = best_q = sender = None
            for s, q in queues.items():
                if q:
                    k = q[0][1]
                    if best is None or k < best:
                        best, best_q, sender = k, q, s
            bus._npending -= 1
            msg = heapq.heappop(best_q)[2]
            kinds = _NO_KINDS
            delay_ns = 0
            corrupt = _NO_FAULTS
            if faults:
                kinds, corrupt, t, off, delay = set(), [], t_ns / _NS, None, 0.0
                for f in faults:
                    if f.hits(msg, sender, t):
                        kinds.add(f.kind)
                        if f.kind == "delay":
                            delay += f.delay
                        elif f.kind == "corrupt":
                            corrupt.append(f)
                        elif f.kind == "bus_off":
                            off = f
                if off is not None:
                    # the sender (or, without a node, every controller) is off the bus
                    bus._counts["bus_off_lost"] += 1 + bus.drop_queue(off.node)
                    continue
                delay_ns = round(delay * _NS)
            dur = (
                bus._worst[(msg.dlc if msg.dlc < 8 else 8, msg.is_extended_id)]
                if (bus._fast_len)
                else bus.frame_ns(msg)
            )
            bus.busy_ns += dur
            bus.n_sent += 1
            bus.transmitting = True
            bus.idle_at = t_ns + dur
            self._seq += 1
            # delivered at the end of EOF, 3 bit times before the bus is free again
            heapq.heappush(
                self._events,
                (
                    t_ns + dur - bus._ifs_ns,
                    self._DELIVER,
                    self._seq,
                    (bus, msg, sender, kinds, corrupt, delay_ns),
                ),
            )
            return

    def _receivers(self, bus: VirtualTimeBus, sender: str | None) -> list:
        key = (bus.name, sender)
        r = self._rx_cache.get(key)
        if r is None:
            r = self._rx_cache[key] = [
                n.receive for n in self._members[bus.name] if n.name != sender
            ]
        return r

    def _deliver(self, payload, t_ns: int) -> None:
        bus, msg, sender, kinds, corrupt, delay_ns = payload
        if bus._npending:
            # arbitration for the next frame starts when the IFS ends
            self._seq += 1
            heapq.heappush(self._events, (bus.idle_at, self._DELIVER, self._seq, bus))
        else:
            bus.transmitting = False
        if kinds:
            if "drop" in kinds:
                bus._counts["dropped"] += 1
                return
            if delay_ns:
                bus._counts["delayed"] += 1
                self._seq += 1
                heapq.heappush(
                    self._events,
                    (
                        t_ns + delay_ns,
                        self._DELIVER,
                        self._seq,
                        (_DelayedFrame(bus, msg, sender, kinds - {"delay"}, corrupt),),
                    ),
                )
                return
        self._hand_out(bus, msg, sender, kinds, corrupt, t_ns)

    def _hand_out(self, bus, msg, sender, kinds, corrupt, t_ns: int) -> None:
        t = t_ns / _NS
        if kinds and "error_frame" in kinds:
            bus._counts["error_frames"] += 1
            rx = can.Message(
                timestamp=t, is_error_frame=True, channel=bus.name, is_rx=True, check=False
            )
        elif not corrupt:
            # the frame now belongs to the bus: stamp it as received (no copy, it is hot)
            rx = msg
            rx.timestamp = t
            rx.channel = bus.name
            rx.is_rx = True
        else:
            bus._counts["corrupted"] += 1
            rx = corrupted(msg, corrupt, t, bus.name, is_rx=True)
        receivers = self._receivers(bus, sender)
        copies = 1
        if kinds and "duplicate" in kinds:
            bus._counts["duplicated"] += 1
            copies = 2
        for _ in range(copies):
            bus.n_delivered += 1
            if bus.listeners:
                bus._notify(rx)
            for receive in receivers:
                receive(rx, t)

    def run(self, t_end: float) -> VirtualTimeExecutor:
        """Advance virtual time to ``t_end`` [s] (events at exactly ``t_end`` included)."""
        end_ns = round(t_end * _NS)
        ev = self._events
        pop, push = heapq.heappop, heapq.heappush
        STEP, DELIVER = self._STEP, self._DELIVER
        buses = self.buses
        nodes = self.nodes
        period_ns = self._period_ns
        rx_cache = self._rx_cache
        dirty = self._dirty
        cur = self.now_ns
        while True:
            if dirty and (not ev or ev[0][0] != cur):
                # everything queued at this instant arbitrates now, on each idle bus
                for bname in dirty:
                    bus = buses[bname]
                    if not bus.transmitting:
                        self._start_tx(bus, cur)
                dirty.clear()
            if not ev or ev[0][0] > end_ns:
                break
            cur = ev[0][0]
            self.now_ns = cur
            _, kind, order, item = pop(ev)
            if kind == STEP:
                node = nodes[order]
                frames = node.step(cur / _NS)
                if frames:
                    nname = node.name
                    for msg in frames:
                        ch = msg.channel
                        bus = buses.get(ch) if ch is not None else None
                        if bus is None:
                            bus = self._bus_for(msg, node)
                        self._seq += 1
                        # inlined VirtualTimeBus.queue
                        q = bus._queues.get(nname)
                        if q is None:
                            q = bus._queues[nname] = []
                        if len(q) >= bus.tx_depth:
                            bus._counts["tx_overflow"] += 1
                        else:
                            aid = msg.arbitration_id
                            rtr = 1 if msg.is_remote_frame else 0
                            if msg.is_extended_id:
                                akey = ((aid >> 18) & 0x7FF, 1, aid & 0x3FFFF, rtr)
                            else:
                                akey = (aid & 0x7FF, 0, 0, rtr)
                            key = (akey, self._seq)
                            push(q, (key if bus._priority else self._seq, key, msg))
                            bus._npending += 1
                            bus.n_queued += 1
                        dirty.add(bus.name)
                push(ev, (cur + period_ns[order], STEP, order, item + 1))
            elif type(item) is tuple:
                if len(item) == 1:  # a delayed frame arrives
                    d = item[0]
                    self._hand_out(d.bus, d.msg, d.sender, d.kinds, d.corrupt, cur)
                elif item[3]:
                    self._deliver(item, cur)
                else:
                    # fast path of _deliver + _hand_out: no fault on this frame
                    bus, msg, sender = item[0], item[1], item[2]
                    if bus._npending:
                        # arbitration for the next frame starts when the IFS ends
                        self._seq += 1
                        push(ev, (bus.idle_at, DELIVER, self._seq, bus))
                    else:
                        bus.transmitting = False
                    t = cur / _NS
                    msg.timestamp = t
                    msg.channel = bus.name
                    msg.is_rx = True
                    receivers = rx_cache.get((bus.name, sender))
                    if receivers is None:
                        receivers = self._receivers(bus, sender)
                    bus.n_delivered += 1
                    if bus.listeners:
                        bus._notify(msg)
                    for receive in receivers:
                        receive(msg, t)
            else:  # the bus is free again after its IFS
                item.transmitting = False
                if item._npending:
                    dirty.add(item.name)
        self.now_ns = max(cur, end_ns)
        return self

    def add_listener(self, bus: str, listener: Callable[[can.Message], None] | Any) -> None:
        """Let ``listener`` (callable or ``can.Listener``) see every frame on ``bus``."""
        if bus not in self.buses:
            raise ConfigError(f"bus {bus!r}: expected one of {sorted(self.buses)}")
        self.buses[bus].listeners.append(listener)
