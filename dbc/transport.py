"""SAE J1939-21 transport protocol: parameter groups of 9 to 1785 bytes over 8-byte frames.

Two PGNs carry it (J1939-21 5.10):

- TP.CM, connection management, PGN 60416 (0xEC00), to the destination or to 255. Control byte:
  16 RTS (request to send: size, packets, max packets per CTS, PGN), 17 CTS (clear to send:
  packets, next packet number; 0 packets = hold the connection), 19 EndOfMsgAck (size, packets),
  32 BAM (broadcast announce: size, packets), 255 Connection Abort (reason, PGN).
- TP.DT, data transfer, PGN 60160 (0xEB00): sequence number 1..255, 7 data bytes (the last
  packet padded with 0xFF).

Modes: BAM to the global address (packets 50 to 200 ms apart, no handshake) and connection mode
(RTS/CTS) to one destination. Timeouts (J1939-21 transport timing): Tr = 200 ms (a response is due
within it), Th = 500 ms (a receiver holding a connection repeats CTS(0) within it),
T1 = 750 ms (receiver: after a DT packet, when more are expected), T2 = 1250 ms (receiver:
after its CTS), T3 = 1250 ms (sender: after the last packet of a block, waiting for CTS or
EndOfMsgAck), T4 = 1050 ms (sender: after a CTS(0), waiting for the next CTS). A connection that
times out is aborted with reason 3; a BAM that times out is dropped (nobody to tell).

Flow control (J1939-21 5.10.3): a receiver that cannot take more data answers an RTS, or ends a
block, with CTS(0), a hold; it repeats CTS(0) every ``hold_repeat_s`` (400 ms, within Th) for as
long as it holds, and sends CTS(n) when it can take data again. Two things make it hold: its
reassembly buffer (``rx_buffer`` bytes shared by every open connection; a message is admitted
when its whole size fits, so admitted sessions always finish) and the application
(:meth:`Transport.hold`). A hold longer than ``max_hold_s`` ends in an abort with reason 2 (the
resources were needed elsewhere), as does an RTS larger than the whole buffer. A DT packet that
arrives while the receiver holds is aborted with reason 6. The sender waits T4 after every
CTS(0). A sender that paces its packets inside a block (``dt_gap_s`` > 0) and receives a CTS
before the block is out aborts with reason 4; with ``dt_gap_s`` = 0 (the default) a block leaves
at once and that cannot happen. :meth:`Transport.abort_all` ends every connection with a reason
(the node's layer uses reason 2 when its address is commanded elsewhere).

Sessions: a receiver holds one connection per (source, destination) pair, so one BAM per source
and one RTS/CTS connection per source to this node; a BAM from a source that has one open
replaces it; an RTS for the PGN of an open connection restarts it, for another PGN it is aborted
with reason 1 (already in a session). A sender holds one session per destination (one BAM at a
time); further messages to the same destination wait in order.

:class:`Transport` is the state machine with no bus of its own: every method returns the frames
to send now; completed messages collect in :attr:`Transport.completed`. ``sniff=True`` makes it a
silent observer that reassembles every session on the bus in both directions (for the monitor
and the log readers).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field
from enum import IntEnum

import can

from dbc.address_claim import pdu1_head

PGN_TP_CM = 0xEC00  # 60416
PGN_TP_DT = 0xEB00  # 60160
GLOBAL = 0xFF
TP_PRIORITY = 7
MAX_SIZE = 1785  # 255 packets x 7 bytes

RTS, CTS, EOMA, BAM, ABORT = 16, 17, 19, 32, 255

TR_S = 0.200
TH_S = 0.500
T1_S = 0.750
T2_S = 1.250
T3_S = 1.250
T4_S = 1.050
BAM_GAP_S = 0.050  # J1939-21: 50 to 200 ms between BAM data packets
HOLD_REPEAT_S = 0.400  # CTS(0) repeated with 100 ms of margin inside Th
MAX_HOLD_S = 10.0  # a receiver gives a connection up after holding it this long (reason 2)


class AbortReason(IntEnum):
    """Connection Abort reasons (J1939-21, Connection Abort control byte 255, byte 2)."""

    BUSY = 1  # already in one or more connection-managed sessions
    RESOURCES = 2  # system resources were needed for another task
    TIMEOUT = 3
    CTS_WHILE_DT = 4  # CTS received while a data transfer is in progress
    RETRANSMIT_LIMIT = 5
    UNEXPECTED_DT = 6
    BAD_SEQUENCE = 7
    DUPLICATE_SEQUENCE = 8
    TOO_LARGE = 9  # total message size > 1785 bytes
    OTHER = 250


@dataclass
class Assembled:
    """A complete parameter group received (one frame or reassembled)."""

    pgn: int
    data: bytes
    sa: int
    da: int
    t: float
    via: str = "single"  # "single", "bam", "rts_cts" or "fast_packet"


@dataclass
class _Rx:
    pgn: int
    size: int
    packets: int
    sa: int
    da: int
    deadline: float
    per_cts: int = 255
    next_seq: int = 1
    block_end: int = 0  # last sequence number of the current CTS block
    held_since: float | None = None  # CTS(0) sent, no CTS(n) since
    admitted: bool = False  # its size is reserved in the reassembly buffer
    buf: bytearray = field(default_factory=bytearray)


@dataclass
class _Tx:
    pgn: int
    data: bytes
    sa: int
    da: int
    priority: int
    deadline: float
    state: str = "wait_cts"  # "wait_cts", "hold", "sending", "wait_eoma", "bam"
    next_seq: int = 1
    block_last: int = 0  # last packet of the block being paced out ("sending")
    retransmits: int = 0

    @property
    def packets(self) -> int:
        return (len(self.data) + 6) // 7


def frame(
    pgn: int, data: bytes, sa: int, da: int = GLOBAL, priority: int = 6, t: float = 0.0,
    channel: str = "tractor",
) -> can.Message:  # fmt: skip
    """One 29-bit J1939 frame of ``pgn`` (a PDU1 PGN gets ``da`` in its PS byte)."""
    pf = (pgn >> 8) & 0xFF
    aid = (priority & 7) << 26 | (pgn & 0x3FFFF) << 8 | (sa & 0xFF)
    if pf < 240:
        aid = (aid & ~0xFF00) | (da & 0xFF) << 8
    return can.Message(
        timestamp=t, arbitration_id=aid, is_extended_id=True, data=bytes(data), channel=channel
    )


def pgn_of(msg: can.Message) -> tuple[int, int, int]:
    """(PGN, destination, source) of a 29-bit frame (PDU2: destination 255)."""
    aid = msg.arbitration_id
    pgn = (aid >> 8) & 0x3FFFF
    if (pgn >> 8) & 0xFF < 240:
        return pgn & 0x3FF00, pgn & 0xFF, aid & 0xFF
    return pgn, GLOBAL, aid & 0xFF


def _pgn3(pgn: int) -> bytes:
    return (pgn & 0xFFFFFF).to_bytes(3, "little")


class Transport:
    """One node's J1939-21 transport protocol (see the module docstring).

    ``address`` is the node's own address (None: it holds none and takes no connection);
    ``max_per_cts`` the packets this receiver allows per CTS; ``max_retransmits`` how often a
    sender resends packets a CTS asks for again before it aborts (reason 5); ``sniff`` makes
    it an observer. ``rx_buffer`` (bytes, None: unlimited), ``hold_repeat_s``, ``max_hold_s``
    and ``dt_gap_s`` are the flow-control parameters of the module docstring.
    """

    def __init__(
        self,
        address: int | None = None,
        *,
        max_per_cts: int = 16,
        max_retransmits: int = 2,
        bam_gap_s: float = BAM_GAP_S,
        sniff: bool = False,
        channel: str = "tractor",
        rx_buffer: int | None = None,
        hold_repeat_s: float = HOLD_REPEAT_S,
        max_hold_s: float = MAX_HOLD_S,
        dt_gap_s: float = 0.0,
    ) -> None:
        self.address = address
        self.max_per_cts = max(1, min(255, max_per_cts))
        self.max_retransmits = max_retransmits
        self.bam_gap_s = bam_gap_s
        self.rx_buffer = rx_buffer
        self.hold_repeat_s = hold_repeat_s
        self.max_hold_s = max_hold_s
        self.dt_gap_s = dt_gap_s
        self._app_hold = False
        self.sniff = sniff
        self.channel = channel
        self._rx: dict[tuple[int, int], _Rx] = {}
        self._tx: dict[int, _Tx] = {}  # destination -> session
        self._waiting: dict[int, deque[_Tx]] = {}
        self.completed: list[Assembled] = []
        self.sent: list[tuple[float, int, int, str]] = []  # (t, pgn, da, "bam"/"rts_cts")
        self.aborts: list[tuple[float, str, int, int, int]] = []  # (t, role, pgn, peer, reason)
        self.dropped: list[tuple[float, int, int, str]] = []  # BAM lost: (t, pgn, sa, why)
        self.holds: list[tuple[float, int, int]] = []  # CTS(0) sent: (t, pgn, sender)

    # ------------------------------------------------------------------ helpers
    def _cm(self, sa: int, da: int, data: bytes, t: float, priority: int = TP_PRIORITY):
        return frame(PGN_TP_CM, data, sa, da, priority, t, self.channel)

    def _abort(self, sa: int, da: int, pgn: int, reason: int, t: float, role: str):
        self.aborts.append((t, role, pgn, da, int(reason)))
        if self.sniff:
            return []
        return [self._cm(sa, da, bytes([ABORT, int(reason), 255, 255, 255]) + _pgn3(pgn), t)]

    @property
    def next_due(self) -> float:
        """The earliest time :meth:`poll` has something to do."""
        ds = [s.deadline for s in self._rx.values()] + [s.deadline for s in self._tx.values()]
        return min(ds, default=float("inf"))

    @property
    def busy(self) -> bool:
        return bool(self._tx or self._rx)

    def reset(self) -> None:
        """Forget every session (the node lost its address: it may not answer any more)."""
        self._rx.clear()
        self._tx.clear()
        self._waiting.clear()

    def abort_all(self, reason: int, t: float) -> list[can.Message]:
        """End every connection-mode session, both roles, with a Connection Abort of
        ``reason``; BAM sessions (which cannot be aborted) and queued messages are dropped."""
        out: list[can.Message] = []
        for r in list(self._rx.values()):
            if r.da != GLOBAL:
                out += self._abort(r.da, r.sa, r.pgn, reason, t, "receiver")
        for s in list(self._tx.values()):
            if s.da != GLOBAL:
                out += self._abort(s.sa, s.da, s.pgn, reason, t, "sender")
        self.reset()
        return out

    # ------------------------------------------------------------------ flow control
    def hold(self, on: bool, t: float) -> list[can.Message]:
        """The application cannot take more data (True) or can again (False). While on, every
        RTS and every block end is answered with CTS(0); off, held sessions get CTS(n) now."""
        self._app_hold = bool(on)
        return [] if on else self._release(t)

    def _free(self) -> float:
        if self.rx_buffer is None or self.sniff:
            return float("inf")
        used = sum(r.size for r in self._rx.values() if r.admitted)
        return self.rx_buffer - used

    def _hold_cts(self, r: _Rx, t: float) -> list[can.Message]:
        if r.held_since is None:
            r.held_since = t
            r.deadline = t + self.hold_repeat_s
        else:  # a repeat: on the schedule of the first hold (a late poll does not drift it)
            r.deadline = max(r.deadline + self.hold_repeat_s, t)
        self.holds.append((t, r.pgn, r.sa))
        data = bytes([CTS, 0, 255, 255, 255]) + _pgn3(r.pgn)
        return [self._cm(r.da, r.sa, data, t)]

    def _may_send(self, r: _Rx) -> bool:
        """Whether ``r`` may get CTS(n) now (admitting it to the buffer if it fits)."""
        if self._app_hold:
            return False
        if not r.admitted:
            if r.size > self._free():
                return False
            r.admitted = True
        return True

    def _release(self, t: float) -> list[can.Message]:
        """CTS(n) to every held session that may go on, oldest hold first."""
        out: list[can.Message] = []
        held = [r for r in self._rx.values() if r.held_since is not None]
        for r in sorted(held, key=lambda x: x.held_since):
            if self._may_send(r):
                r.held_since = None
                out += self._cts(r, t)
        return out

    # ------------------------------------------------------------------ sender
    def send(
        self, pgn: int, data: bytes, sa: int, da: int, t: float, priority: int = 6
    ) -> list[can.Message]:
        """Send a parameter group: one frame up to 8 bytes, else BAM (``da`` 255) or RTS/CTS."""
        data = bytes(data)
        if len(data) <= 8:
            return [frame(pgn, data, sa, da, priority, t, self.channel)]
        if len(data) > MAX_SIZE:
            raise ValueError(f"PGN {pgn}: {len(data)} bytes, the transport protocol carries 1785")
        s = _Tx(pgn, data, sa, da, priority, t)
        if da in self._tx:
            self._waiting.setdefault(da, deque()).append(s)
            return []
        return self._open(s, t)

    def _open(self, s: _Tx, t: float) -> list[can.Message]:
        self._tx[s.da] = s
        size, n = len(s.data), s.packets
        head = bytes([size & 0xFF, size >> 8, n])
        if s.da == GLOBAL:
            s.state = "bam"
            s.deadline = t + self.bam_gap_s
            self.sent.append((t, s.pgn, s.da, "bam"))
            return [self._cm(s.sa, GLOBAL, bytes([BAM]) + head + b"\xff" + _pgn3(s.pgn), t)]
        s.state = "wait_cts"
        s.deadline = t + T3_S
        self.sent.append((t, s.pgn, s.da, "rts_cts"))
        return [self._cm(s.sa, s.da, bytes([RTS]) + head + b"\xff" + _pgn3(s.pgn), t)]

    def _dt(self, s: _Tx, seq: int, t: float) -> can.Message:
        chunk = s.data[(seq - 1) * 7 : seq * 7]
        payload = bytes([seq]) + chunk + b"\xff" * (7 - len(chunk))
        return frame(PGN_TP_DT, payload, s.sa, s.da, TP_PRIORITY, t, self.channel)

    def _close_tx(self, s: _Tx, t: float) -> list[can.Message]:
        self._tx.pop(s.da, None)
        q = self._waiting.get(s.da)
        if q:
            nxt = q.popleft()
            return self._open(nxt, t)
        return []

    # ------------------------------------------------------------------ events
    def poll(self, t: float) -> list[can.Message]:
        """Timeouts and BAM pacing up to ``t``."""
        out: list[can.Message] = []
        t += 1e-9  # a timer due "at" t fires at t despite rounding
        freed = False
        for key, r in list(self._rx.items()):
            if t >= r.deadline and r.held_since is not None:
                if t >= r.held_since + self.max_hold_s:  # the buffer stays needed elsewhere
                    del self._rx[key]
                    freed = True
                    out += self._abort(r.da, r.sa, r.pgn, AbortReason.RESOURCES, t, "receiver")
                elif self._may_send(r):
                    r.held_since = None
                    out += self._cts(r, t)
                else:  # still holding: CTS(0) again within Th
                    out += self._hold_cts(r, t)
                continue
            if t >= r.deadline:
                del self._rx[key]
                freed = freed or r.admitted
                if r.da == GLOBAL or self.sniff:
                    self.dropped.append((t, r.pgn, r.sa, "timeout"))
                    if r.da != GLOBAL:
                        self.aborts.append((t, "receiver", r.pgn, r.sa, AbortReason.TIMEOUT))
                else:
                    out += self._abort(r.da, r.sa, r.pgn, AbortReason.TIMEOUT, t, "receiver")
        if freed:
            out += self._release(t)
        for s in list(self._tx.values()):
            if t < s.deadline:
                continue
            if s.state == "sending":  # a paced block: the next packet
                out.append(self._dt(s, s.next_seq, t))
                s.next_seq += 1
                self._block_sent(s, t)
                continue
            if s.state == "bam":
                out.append(self._dt(s, s.next_seq, t))
                s.next_seq += 1
                if s.next_seq > s.packets:
                    out += self._close_tx(s, t)
                else:
                    s.deadline = t + self.bam_gap_s
            else:  # no CTS / EndOfMsgAck in T3, no CTS after a hold in T4
                out += self._abort(s.sa, s.da, s.pgn, AbortReason.TIMEOUT, t, "sender")
                out += self._close_tx(s, t)
        return out

    def receive(self, msg: can.Message, t: float) -> list[can.Message]:
        """Handle a TP.CM or TP.DT frame (anything else is ignored); never raises."""
        head = pdu1_head(msg)
        if head is None or len(msg.data) < 8:
            return []
        pgn, da, sa = head
        pf = pgn >> 8 & 0xFF
        try:
            if pf == PGN_TP_CM >> 8:
                return self._on_cm(bytes(msg.data), sa, da, t)
            if pf == PGN_TP_DT >> 8:
                return self._on_dt(bytes(msg.data), sa, da, t)
        except Exception:
            return []
        return []

    def _for_me(self, da: int) -> bool:
        return self.sniff or da == GLOBAL or (self.address is not None and da == self.address)

    def _on_cm(self, d: bytes, sa: int, da: int, t: float) -> list[can.Message]:
        ctrl = d[0]
        pgn = int.from_bytes(d[5:8], "little")
        if ctrl == BAM:
            if da != GLOBAL:
                return []
            size, n = d[1] | d[2] << 8, d[3]
            if 9 <= size <= MAX_SIZE and n == (size + 6) // 7:
                if (sa, GLOBAL) in self._rx:
                    self.dropped.append((t, self._rx[(sa, GLOBAL)].pgn, sa, "new_bam"))
                self._rx[(sa, GLOBAL)] = _Rx(pgn, size, n, sa, GLOBAL, t + T1_S, block_end=n)
            return []
        if ctrl == RTS:
            if da == GLOBAL or not self._for_me(da):
                return []
            size, n, per = d[1] | d[2] << 8, d[3], d[4]
            old = self._rx.get((sa, da))
            if old is not None and old.pgn != pgn:
                return self._abort(da, sa, pgn, AbortReason.BUSY, t, "receiver")
            if size > MAX_SIZE:
                return self._abort(da, sa, pgn, AbortReason.TOO_LARGE, t, "receiver")
            if size < 9 or n != (size + 6) // 7:
                return self._abort(da, sa, pgn, AbortReason.OTHER, t, "receiver")
            if old is not None:
                del self._rx[(sa, da)]  # the same PGN again: the sender restarts
            if self.rx_buffer is not None and not self.sniff and size > self.rx_buffer:
                return self._abort(da, sa, pgn, AbortReason.RESOURCES, t, "receiver")
            per = min(per or 255, self.max_per_cts if not self.sniff else 255)
            r = _Rx(pgn, size, n, sa, da, t + T2_S, per_cts=per)
            self._rx[(sa, da)] = r
            if self.sniff:
                r.block_end = n
                return []
            if not self._may_send(r):
                return self._hold_cts(r, t)
            return self._cts(r, t)
        if ctrl == CTS:
            if self.sniff:
                r = self._rx.get((da, sa))  # the CTS goes from the receiver to the sender
                if r is not None:  # a hold CTS(0) too: repeated within Th, T2 covers it
                    r.deadline = t + T2_S
                return []
            s = self._tx.get(sa)
            if s is None or s.da == GLOBAL or s.sa != da or s.pgn != pgn:
                return []
            n, nxt = d[1], d[2]
            if s.state == "sending":  # a CTS while our block is still going out
                out = self._abort(s.sa, s.da, s.pgn, AbortReason.CTS_WHILE_DT, t, "sender")
                return out + self._close_tx(s, t)
            if n == 0:  # hold: the receiver repeats CTS(0) within Th, we wait up to T4
                s.state = "hold"
                s.deadline = t + T4_S
                return []
            if not 1 <= nxt <= s.packets:
                out = self._abort(s.sa, s.da, s.pgn, AbortReason.BAD_SEQUENCE, t, "sender")
                return out + self._close_tx(s, t)
            if nxt < s.next_seq:  # the receiver asks again for packets it had
                s.retransmits += 1
                if s.retransmits > self.max_retransmits:
                    out = self._abort(s.sa, s.da, s.pgn, AbortReason.RETRANSMIT_LIMIT, t, "sender")
                    return out + self._close_tx(s, t)
            last = min(s.packets, nxt + n - 1)
            if self.dt_gap_s > 0:  # paced: the first packet now, the others from poll()
                s.block_last = last
                s.next_seq = nxt + 1
                s.state = "sending"
                out = [self._dt(s, nxt, t)]
                self._block_sent(s, t)
                return out
            out = [self._dt(s, q, t) for q in range(nxt, last + 1)]
            s.next_seq = max(s.next_seq, last + 1)
            s.state = "wait_eoma" if s.next_seq > s.packets else "wait_cts"
            s.deadline = t + T3_S
            return out
        if ctrl == EOMA:
            if self.sniff:
                return []
            s = self._tx.get(sa)  # (another sender's EndOfMsgAck from the same node is not ours)
            if s is not None and s.da != GLOBAL and s.sa == da and s.pgn == pgn:
                return self._close_tx(s, t)
            return []
        if ctrl == ABORT:
            reason = d[1]
            s = self._tx.get(sa)
            if not self.sniff and s is not None and s.pgn == pgn and s.da != GLOBAL and s.sa == da:
                self.aborts.append((t, "peer_aborted_send", pgn, sa, reason))
                return self._close_tx(s, t)
            out: list[can.Message] = []
            for key in ((sa, da), (da, sa)):
                r = self._rx.get(key)
                if r is not None and r.pgn == pgn:
                    del self._rx[key]
                    self.aborts.append((t, "peer_aborted_receive", pgn, sa, reason))
                    if r.admitted and not self.sniff:
                        out += self._release(t)
            return out
        return []

    def _block_sent(self, s: _Tx, t: float) -> None:
        """After a paced packet: the next one after ``dt_gap_s``, or wait (T3) once the block
        is out."""
        if s.next_seq <= s.block_last:
            s.deadline = t + self.dt_gap_s
            return
        s.state = "wait_eoma" if s.next_seq > s.packets else "wait_cts"
        s.deadline = t + T3_S

    def _cts(self, r: _Rx, t: float) -> list[can.Message]:
        n = min(r.per_cts, r.packets - r.next_seq + 1)
        r.block_end = r.next_seq + n - 1
        r.deadline = t + T2_S
        data = bytes([CTS, n, r.next_seq, 255, 255]) + _pgn3(r.pgn)
        return [self._cm(r.da, r.sa, data, t)]

    def _on_dt(self, d: bytes, sa: int, da: int, t: float) -> list[can.Message]:
        r = self._rx.get((sa, da))
        if r is None:
            return []  # J1939-21: a DT outside a session is ignored
        seq = d[0]
        if r.held_since is not None and da != GLOBAL and not self.sniff:
            del self._rx[(sa, da)]  # data while we hold the connection
            out = self._abort(da, sa, r.pgn, AbortReason.UNEXPECTED_DT, t, "receiver")
            return out + (self._release(t) if r.admitted else [])
        if seq != r.next_seq:
            del self._rx[(sa, da)]
            reason = (
                AbortReason.DUPLICATE_SEQUENCE
                if seq == r.next_seq - 1
                else AbortReason.BAD_SEQUENCE
            )
            if da == GLOBAL or self.sniff:
                self.dropped.append((t, r.pgn, sa, reason.name.lower()))
                return []
            out = self._abort(da, sa, r.pgn, reason, t, "receiver")
            return out + (self._release(t) if r.admitted else [])
        r.buf += d[1:8]
        r.next_seq += 1
        if r.next_seq > r.packets:
            del self._rx[(sa, da)]
            via = "bam" if da == GLOBAL else "rts_cts"
            self.completed.append(Assembled(r.pgn, bytes(r.buf[: r.size]), sa, da, t, via))
            if da == GLOBAL or self.sniff:
                return []
            eoma = bytes([EOMA, r.size & 0xFF, r.size >> 8, r.packets, 255]) + _pgn3(r.pgn)
            return [self._cm(da, sa, eoma, t), *self._release(t)]
        if da != GLOBAL and not self.sniff and r.next_seq > r.block_end:
            if self._app_hold:
                return self._hold_cts(r, t)
            return self._cts(r, t)
        r.deadline = t + T1_S
        return []

    def take(self) -> list[Assembled]:
        """The messages completed since the last call."""
        out, self.completed = self.completed, []
        return out
