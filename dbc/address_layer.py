"""One J1939 layer between a node and the tractor bus: every frame the node sends passes here.

:class:`J1939Layer` holds the node's network management (J1939-81 address claim,
:class:`dbc.address_claim.AddressClaimer`), its request handling (J1939-21 5.4.2,
:mod:`dbc.requests`), the transport protocol (J1939-21 5.10, :class:`dbc.transport.Transport`)
and the reception of NMEA 2000 fast packets (:class:`dbc.fast_packet.FastPacketReceiver`).
Address discipline, in :meth:`J1939Layer.outgoing`, for every 29-bit frame:

- an Address Claimed frame leaves only from the address being claimed, or from 254 (Cannot
  Claim);
- any other frame leaves only while an address is held (claimed and 250 ms without a winning
  contender), and with that address as its source; otherwise it is dropped and counted;
- after Cannot Claim nothing but address-claim traffic from 254 leaves.

A Commanded Address (J1939-81, PGN 65240 by the transport protocol) naming the node's NAME moves
it: its open connections are aborted from the old address (reason 2, the resources are needed
elsewhere), then it claims the new one. Requests for command PGNs (a DM3 or DM11 clear) go to
``command(pgn, t)``, which does the work and returns the Acknowledgement control byte (ACK or
NACK), sent for a destination-specific request only. DM13 (stop/start broadcast, J1939-73) to
the node or to everybody sets :attr:`J1939Layer.dm13`; the node asks :meth:`broadcasting`
before each broadcast (network management and answers to requests do not stop).

11-bit frames (the steering I/O bus has no network management) pass unchanged.

``claim=False`` (the default, the virtual-time co-simulation) holds the preferred address from
the start without claiming it: the node then sends exactly what it sent before, but requests
are still answered and long messages still go by the transport protocol. When the held address
changes, ``on_address(address or None)`` is called so the node's acceptance filters follow it.

:class:`J1939Node` puts a layer in front of any :class:`dbc.node.Node` that has none of its own.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable

import can

from dbc.address_claim import (
    NULL,
    PGN_ADDRESS_CLAIMED,
    PGN_COMMANDED_ADDRESS,
    AddressClaimer,
    Name,
)
from dbc.dm13 import PGN_DM13, BroadcastControl
from dbc.fast_packet import FastPacketReceiver
from dbc.requests import ACK, NACK, PGN_ACK, PGN_REQUEST, acknowledgement, requested_pgn
from dbc.transport import (
    GLOBAL,
    PGN_TP_CM,
    PGN_TP_DT,
    AbortReason,
    Assembled,
    Transport,
    frame,
    pgn_of,
)

#: Parameter groups the layer itself handles on reception (network management, requests,
#: transport protocol, DM13), and their PDU formats.
NM_PGNS = (PGN_REQUEST, PGN_ADDRESS_CLAIMED, PGN_TP_CM, PGN_TP_DT, PGN_ACK, PGN_DM13)
NM_PF = frozenset(pgn >> 8 for pgn in NM_PGNS)
_INF = float("inf")


class J1939Layer:
    """A node's J1939 data link and network management (see the module docstring).

    ``provider(pgn, t)`` returns the data of a requested PGN the node supports, else None;
    ``command(pgn, t)`` carries out a requested command PGN and returns the Acknowledgement
    control byte, else None (not a command of this node); ``rx_buffer`` is the transport
    protocol's reassembly buffer in bytes (None: unlimited).
    """

    def __init__(
        self,
        name: Name,
        preferred: int,
        *,
        claim: bool = False,
        channel: str = "tractor",
        provider: Callable[[int, float], bytes | None] | None = None,
        on_address: Callable[[int | None], None] | None = None,
        command: Callable[[int, float], int | None] | None = None,
        rx_buffer: int | None = None,
    ) -> None:
        self.name = name
        self.claimer = AddressClaimer(name, preferred)
        self.claim = claim
        self.channel = channel
        self.provider = provider
        self.on_address = on_address
        self.command = command
        self.transport = Transport(None, channel=channel, rx_buffer=rx_buffer)
        self.fast = FastPacketReceiver()
        self.dm13 = BroadcastControl()
        self.suppressed: Counter[str] = Counter()
        self.requests: Counter[str] = Counter()  # answered, nacked, ignored
        self._out: list[can.Message] = []
        self._ready: list[can.Message] = []  # already through the address discipline
        self._started = False
        self._held: int | None = None
        self.next_due = 0.0  # start() is due at once

    # ------------------------------------------------------------------ state
    def set_claim(self, on: bool) -> None:
        """Claim the address on the bus (True) or hold it without claiming (before start)."""
        if self._started:
            raise RuntimeError("J1939Layer.set_claim: the layer has already started")
        self.claim = bool(on)

    @property
    def passthrough(self) -> bool:
        """True while the node's frames need no change (fixed address, nothing pending)."""
        return self._started and not self.claim and self._held == self.claimer.preferred

    def broadcasting(self, t: float) -> bool:
        """False while a DM13 has stopped the node's broadcasts."""
        return not self.dm13.suspended(t)

    def held(self, t: float) -> int | None:
        """The address the node holds at ``t`` (None: none, it may send no normal traffic)."""
        c = self.claimer
        if c.address != NULL and c.may_transmit(t):
            return c.address
        return None

    def sync(self, t: float) -> None:
        """Bring the held address (and ``on_address``) up to ``t`` now: a node calls it before
        its hardware filters a received frame, so the filters change at the instant the address
        is held (claim + 250 ms), not at the layer's next poll."""
        self._sync(t)

    def _sync(self, t: float) -> None:
        h = self.held(t)
        if h != self._held:
            if self._held is not None:
                self.transport.reset()  # sessions of the old address end with it
            self._held = h
            self.transport.address = h
            if self.on_address is not None:
                self.on_address(h)

    def _due(self, t: float) -> None:
        c = self.claimer
        due = self.transport.next_due
        if self._out or self._ready or not self._started:
            due = t
        if c.state == "claiming":
            due = min(due, c._claimed_at + c.wait_s)
        if c._cannot_at is not None:
            due = min(due, c._cannot_at)
        self.next_due = due

    # ------------------------------------------------------------------ sending
    def outgoing(self, frames: list[can.Message], t: float) -> list[can.Message]:
        """The frames of ``frames`` that may leave now, each from the held address."""
        if not frames or self.passthrough:
            return frames
        out = []
        held = self.held(t)
        c = self.claimer
        for m in frames:
            if not m.is_extended_id:
                out.append(m)
                continue
            aid = m.arbitration_id
            sa = aid & 0xFF
            if (aid >> 16) & 0xFF == PGN_ADDRESS_CLAIMED >> 8:
                if sa == NULL or (c.state in ("claiming", "claimed") and sa == c.address):
                    out.append(m)
                else:
                    self.suppressed["claim_not_ours"] += 1
                continue
            if held is None:
                self.suppressed[c.state] += 1
                continue
            if sa != held:
                m.arbitration_id = (aid & ~0xFF) | held
            out.append(m)
        return out

    def hold(self, on: bool, t: float) -> None:
        """The node cannot take transport data now (True: CTS(0) holds) or can again."""
        self._out += self.transport.hold(on, t)
        self._due(t)

    def send_pg(
        self, pgn: int, data: bytes, t: float, da: int = GLOBAL, priority: int = 6
    ) -> list[can.Message]:
        """Send a parameter group of any length (up to 1785 bytes) from the held address."""
        held = self.held(t)
        if held is None:
            self.suppressed[self.claimer.state] += 1
            return []
        out = self.outgoing(self.transport.send(pgn, data, held, da, t, priority), t)
        self._due(t)
        return out

    # ------------------------------------------------------------------ events
    def poll(self, t: float) -> list[can.Message]:
        """Timers up to ``t``: the claim, Cannot Claim, transport timeouts and BAM pacing."""
        out: list[can.Message] = []
        if not self._started:
            self._started = True
            if self.claim:
                out += self.claimer.start(t)
            else:
                self.claimer.assume(t)
        out += self.claimer.poll(t)
        self._sync(t)
        out += self._out
        self._out = []
        out += self.transport.poll(t)
        out = self.outgoing(out, t)
        if self._ready:
            out = self._ready + out
            self._ready = []
        self._due(t)
        return out

    def handles(self, msg: can.Message) -> bool:
        """Whether ``msg`` is for this layer (network management, transport, fast packet)."""
        if not msg.is_extended_id:
            return False
        aid = msg.arbitration_id
        return (aid >> 16) & 0xFF in NM_PF or ((aid >> 8) & 0x3FFFF) in self.fast.pgns

    def receive(self, msg: can.Message, t: float) -> list[Assembled]:
        """Take one frame :meth:`handles`; return the parameter groups it completes."""
        try:
            return self._receive(msg, t)
        except Exception:  # never raise into the node
            return []
        finally:
            self._due(t)

    def _receive(self, msg: can.Message, t: float) -> list[Assembled]:
        pgn, da, sa = pgn_of(msg)
        c = self.claimer
        if pgn == PGN_ADDRESS_CLAIMED:
            self._out += c.receive(msg, t)
            self._sync(t)
            return []
        if pgn == PGN_REQUEST:
            self._request(msg, da, sa, t)
            return []
        if pgn == PGN_DM13:
            held = self.held(t)
            if da == GLOBAL or (held is not None and da == held):
                self.dm13.receive(bytes(msg.data), t)
            return []
        if pgn in (PGN_TP_CM, PGN_TP_DT):
            self._out += self.transport.receive(msg, t)
            pgs = self.transport.take()
            for pg in pgs:
                if pg.pgn == PGN_COMMANDED_ADDRESS:
                    self._commanded(pg.data, t)
            return [pg for pg in pgs if pg.pgn != PGN_COMMANDED_ADDRESS]
        if pgn in self.fast.pgns:
            self.fast.receive(msg, t)
            return self.fast.take()
        return []

    def _commanded(self, data: bytes, t: float) -> None:
        """J1939-81 Commanded Address: NAME (8 bytes) and the new address (byte 9)."""
        c = self.claimer
        if len(data) < 9 or int.from_bytes(data[:8], "little") != self.name.value:
            return  # another node's command
        new = data[8]
        if new > 253 or c.state == "idle":
            c.log.append((t, "commanded_refused", new))
            return
        # what the old address still owes (the command's own EndOfMsgAck) and the aborts of
        # its other sessions leave now, from it, while it is still held
        pending, self._out = self._out, []
        pending += self.transport.abort_all(AbortReason.RESOURCES, t)
        self._ready += self.outgoing(pending, t)
        self._out += c.command(new, t)
        self._sync(t)

    def _request(self, msg: can.Message, da: int, sa: int, t: float) -> None:
        want = requested_pgn(msg.data)
        if want is None:
            return
        if want == PGN_ADDRESS_CLAIMED:
            self._out += self.claimer.receive(msg, t)
            return
        held = self.held(t)
        if held is None or da not in (GLOBAL, held):
            self.requests["ignored"] += 1
            return
        data = self.provider(want, t) if self.provider is not None else None
        if data is not None:
            # to the requester when asked by one (RTS/CTS when long), else to everybody (BAM)
            to = sa if da != GLOBAL and sa != NULL else GLOBAL
            self._out += self.transport.send(want, data, held, to, t)
            self.requests["answered"] += 1
        elif (ctl := self.command(want, t) if self.command is not None else None) is not None:
            self.requests["executed" if ctl == ACK else "refused"] += 1
            if da == held:  # J1939-21: no Acknowledgement to a global request
                ack = acknowledgement(ctl, sa, want)
                self._out.append(frame(PGN_ACK, ack, held, GLOBAL, 6, t, self.channel))
        elif da == held:
            ack = acknowledgement(NACK, sa, want)
            self._out.append(frame(PGN_ACK, ack, held, GLOBAL, 6, t, self.channel))
            self.requests["nacked"] += 1
        else:
            self.requests["ignored"] += 1  # global request for a PGN we do not serve: silent

    def report(self) -> dict:
        """Address, claim log, suppressed frames, requests, transport and fast-packet counts."""
        c = self.claimer
        tp = self.transport
        return {
            "claim": self.claim,
            "state": c.state,
            "address": None if self._held is None else self._held,
            "name": str(c.name),
            "log": list(c.log),
            "suppressed_frames": dict(self.suppressed),
            "requests": dict(self.requests),
            "transport_sent": [(round(t, 6), p, d, m) for t, p, d, m in tp.sent],
            "transport_aborts": list(tp.aborts),
            "transport_holds": len(tp.holds),
            "dm13": list(self.dm13.log),
            "fast_packet_dropped": self.fast.dropped,
        }


class J1939Node:
    """Any :class:`dbc.node.Node` behind a :class:`J1939Layer` (for nodes without their own).

    Frames for the layer (claims, requests, transport, fast packet) are handled by it and do
    not reach the node; reassembled parameter groups go to ``node.receive_pg(pg)`` if the node
    has it.
    """

    def __init__(self, node, layer: J1939Layer) -> None:
        self.node = node
        self.layer = layer
        self.name = node.name
        self.period = node.period
        self.offset = getattr(node, "offset", 0.0)
        self.buses = getattr(node, "buses", ("tractor",))

    def __getattr__(self, item):  # reports, codecs, hooks of the wrapped node
        return getattr(self.__dict__["node"], item)

    @property
    def suppressed(self) -> int:
        return sum(self.layer.suppressed.values())

    def receive(self, msg: can.Message, t: float) -> None:
        if self.layer.handles(msg):
            for pg in self.layer.receive(msg, t):
                hook = getattr(self.node, "receive_pg", None)
                if hook is not None:
                    hook(pg)
            return
        self.node.receive(msg, t)

    def step(self, t: float) -> list[can.Message]:
        out = self.layer.poll(t) if self.layer.next_due <= t else []
        return out + self.layer.outgoing(self.node.step(t) or [], t)

    def stop(self, frames: list[can.Message], t: float) -> list[can.Message]:
        """The node's last frames (a stop hook's) through the same discipline."""
        return self.layer.outgoing(frames, t)
