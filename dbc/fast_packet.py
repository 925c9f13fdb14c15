"""NMEA 2000 fast packet reception (IEC 61162-3 / NMEA 2000 3.4) and PGN 129029.

A fast-packet parameter group of up to 223 bytes travels in up to 32 frames of one PGN from one
source: byte 1 of every frame holds a 3-bit sequence counter (bits 6-8, the same in all frames of
one group) and a 5-bit frame counter (bits 1-5, 0 for the first frame). The first frame carries
the group's length in byte 2 and 6 data bytes, every later frame 7. A frame out of order, a new
sequence counter or more than :data:`TIMEOUT_S` between frames drops the partial group.

Which PGNs are fast packet is not visible on the wire; :data:`FAST_PACKET_PGNS` lists the ones
this project receives (GNSS and the product information a receiver sends).

PGN 129029 GNSS Position Data (43 bytes plus 4 per reference station): SID, date (days since
1970-01-01), time of day (0.1 ms), latitude and longitude (int64, 1e-16 deg), altitude (int64,
1e-6 m), GNSS type and method (4 bits each), integrity, satellites, HDOP and PDOP (0.01),
geoidal separation (0.01 m), reference stations. :func:`gnss_position_data` decodes it to SI.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass

import can

from dbc.transport import Assembled, pgn_of

PGN_GNSS_POSITION_DATA = 129029  # 0x1F805
FAST_PACKET_PGNS = frozenset(
    {
        126464,  # PGN list
        126996,  # product information
        126998,  # configuration information
        129029,  # GNSS position data
        129038,  # AIS class A position report
        129284,  # navigation data
        129540,  # GNSS satellites in view
        129542,  # GNSS pseudorange noise statistics
        129545,  # GNSS RAIM output
    }
)
TIMEOUT_S = 0.75
MAX_LEN = 223
_NA64 = 0x7FFFFFFFFFFFFFFF
GNSS_FIX_METHODS = {1: "gnss", 2: "dgnss", 3: "precise", 4: "rtk_fixed", 5: "rtk_float"}


class FastPacketReceiver:
    """Reassembles fast-packet groups, one per (source, PGN) (see the module docstring)."""

    def __init__(self, pgns: frozenset[int] = FAST_PACKET_PGNS) -> None:
        self.pgns = pgns
        self._open: dict[tuple[int, int], list] = {}  # (sa, pgn) -> [seq, next, len, buf, t]
        self.completed: list[Assembled] = []
        self.dropped = 0

    def wants(self, msg: can.Message) -> bool:
        """Whether ``msg`` is a frame of a fast-packet PGN."""
        return msg.is_extended_id and pgn_of(msg)[0] in self.pgns

    def receive(self, msg: can.Message, t: float) -> None:
        """Take one frame of a fast-packet PGN; never raises."""
        d = bytes(msg.data)
        if len(d) < 2:
            self.dropped += 1
            return
        pgn, da, sa = pgn_of(msg)
        key = (sa, pgn)
        seq, n = d[0] >> 5, d[0] & 0x1F
        s = self._open.get(key)
        if s is not None and (s[0] != seq or s[1] != n or t - s[4] > TIMEOUT_S):
            del self._open[key]
            self.dropped += 1
            s = None
        if n == 0:
            if s is not None:
                self.dropped += 1
            size = d[1]
            if size > MAX_LEN:
                self.dropped += 1
                return
            s = self._open[key] = [seq, 1, size, bytearray(d[2:8]), t]
        elif s is None:
            self.dropped += 1  # a later frame without its first one
            return
        else:
            s[3] += d[1:8]
            s[1] += 1
            s[4] = t
        if len(s[3]) >= s[2]:
            del self._open[key]
            self.completed.append(Assembled(pgn, bytes(s[3][: s[2]]), sa, da, t, "fast_packet"))

    def take(self) -> list[Assembled]:
        """The groups completed since the last call."""
        out, self.completed = self.completed, []
        return out


def fast_packet_frames(
    pgn: int, data: bytes, sa: int, seq: int = 0, priority: int = 3, t: float = 0.0,
    channel: str = "tractor",
) -> list[can.Message]:  # fmt: skip
    """The frames that send ``data`` as one fast-packet group (a sender, for tests and tools)."""
    if len(data) > MAX_LEN:
        raise ValueError(f"fast packet: {len(data)} bytes, at most {MAX_LEN}")
    chunks = [bytes([seq << 5, len(data)]) + data[:6]]
    rest = data[6:]
    k = 1
    while rest:
        chunks.append(bytes([(seq << 5) | k]) + rest[:7])
        rest = rest[7:]
        k += 1
    aid = (priority & 7) << 26 | (pgn & 0x3FFFF) << 8 | (sa & 0xFF)
    return [
        can.Message(
            timestamp=t,
            arbitration_id=aid,
            is_extended_id=True,
            data=c + b"\xff" * (8 - len(c)),
            channel=channel,
        )
        for c in chunks
    ]


@dataclass(frozen=True)
class GnssPosition:
    """PGN 129029 in SI: latitude/longitude [rad], altitude [m], time of day [s]."""

    sid: int
    days: int
    time_s: float
    lat: float
    lon: float
    alt_m: float
    gnss_type: int
    method: int
    satellites: int
    hdop: float | None

    @property
    def has_fix(self) -> bool:
        return self.method in GNSS_FIX_METHODS


def gnss_position_data(data: bytes) -> GnssPosition | None:
    """Decode PGN 129029 (None when short or when the position is "not available")."""
    if len(data) < 43:
        return None
    sid, days, tod, lat, lon, alt = struct.unpack_from("<BHIqqq", data, 0)
    if lat == _NA64 or lon == _NA64:
        return None
    hdop = struct.unpack_from("<h", data, 34)[0]
    return GnssPosition(
        sid=sid,
        days=days,
        time_s=tod * 1e-4,
        lat=math.radians(lat * 1e-16),
        lon=math.radians(lon * 1e-16),
        alt_m=alt * 1e-6,
        gnss_type=data[31] & 0x0F,
        method=data[31] >> 4,
        satellites=data[33],
        hdop=None if hdop == 0x7FFF else hdop * 0.01,
    )


def encode_gnss_position_data(
    lat_deg: float, lon_deg: float, alt_m: float = 0.0, *, sid: int = 0, days: int = 20000,
    time_s: float = 0.0, method: int = 4, satellites: int = 12, hdop: float = 0.8,
) -> bytes:  # fmt: skip
    """PGN 129029's 43 bytes (no reference station), the inverse of :func:`gnss_position_data`."""
    head = struct.pack(
        "<BHIqqq", sid, days, round(time_s * 1e4), round(lat_deg * 1e16), round(lon_deg * 1e16),
        round(alt_m * 1e6),
    )  # fmt: skip
    tail = struct.pack(
        "<BBBhhiB", (method << 4) | 0, 0xFC, satellites, round(hdop * 100), 150, 0, 0
    )
    return head + tail
