"""The CAN bus that a transmission-free interface stands for, as one node on it sees it.

vcan, ``ehpv_shm`` and udp_multicast carry a frame in no time: it is at every receiver the
instant it is sent. On the CAN bus they stand for, a frame occupies the wire for its length in
bits, the frames waiting arbitrate when the wire falls idle (lowest identifier first), and a
receiver gets a frame at the end of its transmission, which is also what a real interface
stamps. Without that, a soft-HIL over vcan hears its peer earlier than the tractor's bus would
deliver it: the firmware's 10 ms tasks, released 0.3 ms after the plant sends its wheel angles,
take the angles of this period over vcan and those of the last one on a 250 kbit/s bus (where
each frame takes 0.64 ms), and the maximum power of the paper case differs by 1.6 %.

:class:`WireTime` rebuilds that timing at one node from what it sees: every frame on the bus,
sent by the others (received, with the interface's time stamp of its sending) and by itself. The
rule is the virtual-time bus's (:mod:`dbc.bus.virtual_time`): a frame lasts
:func:`~dbc.bus.virtual_time.frame_bits_worst` bits (worst-case stuffing, the 3-bit interframe
space included) at the bitrate; when the wire is free, the frames sent by then arbitrate by
:func:`~dbc.bus.virtual_time.arbitration_key`. What it cannot know: a frame sent after the
instant asked about (it lost no arbitration it could have won). A bus offered more than it can
carry (``cangen -g 0``) has a backlog that a real sender would hold in its controller; with
``limit`` frames waiting, a further frame is not modelled: the caller takes it at its
interface's time and it is counted (``overflow``), so the model never grows without bound and
no frame is lost.
"""

from __future__ import annotations

import heapq
from collections import deque

import can

from dbc.bus.virtual_time import arbitration_key, frame_bits_worst
from dbc.errors import ConfigError


class WireTime:
    """One modelled CAN bus at ``bitrate`` [bit/s] (module docstring).

    ``sent(msg, t, received)`` adds a frame sent at simulated ``t`` [s]: ``received`` for one
    another node sent (it is handed out when its transmission ends), not for this node's own
    (it only takes the wire). ``arrived(t)`` returns the received frames whose transmission has
    ended by ``t``, as ``(t_end, msg)`` in that order.
    """

    def __init__(self, bitrate: int, limit: int = 4096) -> None:
        if not (isinstance(bitrate, int) and bitrate > 0):
            raise ConfigError(f"modelled wire: bitrate {bitrate!r}, expected bit/s > 0")
        self.bitrate = bitrate
        self.limit = int(limit)
        self.free = float("-inf")  # when the wire is idle again [s]
        self.overflow = 0
        self._seq = 0
        self._sent: list = []  # heap (t_sent, seq, received, msg): not yet arbitrating
        self._waiting: list = []  # heap (arbitration key, seq, t_sent, received, msg)
        self._done: deque[tuple[float, can.Message]] = deque()  # received, on or off the wire

    def __len__(self) -> int:
        """Received frames not handed out yet (waiting, or still in transmission)."""
        return (
            sum(r for _, _, r, _ in self._sent) + sum(e[3] for e in self._waiting) + len(self._done)
        )

    def sent(self, msg: can.Message, t: float, received: bool = True) -> bool:
        """A frame sent at ``t`` [s] on this bus (by another node if ``received``); False, and
        counted in ``overflow``, when ``limit`` frames are already waiting for the wire: the
        caller then takes the frame at its interface's time."""
        if len(self._sent) + len(self._waiting) >= self.limit:
            self.overflow += 1
            return False
        heapq.heappush(self._sent, (t, self._seq, received, msg))
        self._seq += 1
        return True

    def arrived(self, t: float) -> list[tuple[float, can.Message]]:
        """The received frames whose transmission ended by ``t`` [s], each with that end."""
        sent, waiting, done = self._sent, self._waiting, self._done
        br = self.bitrate
        while sent or waiting:
            start = self.free
            if not waiting:
                start = max(start, sent[0][0])  # the wire idles until the next is sent
            if start > t:
                break
            while sent and sent[0][0] <= start:  # every frame sent by then arbitrates
                ts, seq, rx, msg = heapq.heappop(sent)
                heapq.heappush(waiting, (arbitration_key(msg), seq, ts, rx, msg))
            _, _, _, rx, msg = heapq.heappop(waiting)
            end = start + frame_bits_worst(msg.dlc, msg.is_extended_id) / br
            self.free = end
            if rx:
                done.append((end, msg))
        out = []
        while done and done[0][0] <= t:
            out.append(done.popleft())
        return out
