"""A silent observer that reassembles every multi-frame parameter group on a J1939 bus.

J1939-21 transport sessions (BAM and RTS/CTS, in both directions, between any two nodes) through
:class:`dbc.transport.Transport` with ``sniff=True``, and NMEA 2000 fast packets through
:class:`dbc.fast_packet.FastPacketReceiver`. It never sends anything: for monitors and log
readers.
"""

from __future__ import annotations

import can

from dbc.fast_packet import FastPacketReceiver
from dbc.transport import PGN_TP_CM, PGN_TP_DT, Assembled, Transport

_TP_PF = (PGN_TP_CM >> 8, PGN_TP_DT >> 8)


class Reassembler:
    """``feed(msg, t)``: None for a frame of no multi-frame protocol, else the groups it
    completes (often none)."""

    def __init__(self, channel: str = "tractor") -> None:
        self.transport = Transport(sniff=True, channel=channel)
        self.fast = FastPacketReceiver()
        self.frames = 0  # TP.CM, TP.DT and fast-packet frames seen

    def feed(self, msg: can.Message, t: float) -> list[Assembled] | None:
        if not msg.is_extended_id:
            return None
        if (msg.arbitration_id >> 16) & 0xFF in _TP_PF:
            tp = self.transport
            tp.receive(msg, t)
            tp.poll(t)
            done = tp.take()
        elif self.fast.wants(msg):
            self.fast.receive(msg, t)
            done = self.fast.take()
        else:
            return None
        self.frames += 1
        return done
