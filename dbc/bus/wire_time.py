"""The CAN bus that a transmission-free interface stands for, as one receiver sees it.

vcan, ``ehpv_shm`` and udp_multicast carry a frame in no time: it is at every receiver the
instant it is sent. On the CAN bus they stand for, a frame occupies the wire for its length in
bits, and a receiver gets it at the end of its transmission, which is also what a real
interface stamps. Without that, a soft-HIL over vcan hears its peer earlier than the tractor's
bus would deliver it: the firmware's 10 ms tasks, released 0.3 ms after the plant sends its
wheel angles, take the angles of this period over vcan and those of the last one on a
250 kbit/s bus (where each frame takes 0.64 ms), and the maximum power of the paper case
differs by 1.6 %.

:class:`WireTime` gives each received frame the end of its own transmission: sent at ``t``, it
arrives at ``t + bits / bitrate`` with :func:`~dbc.bus.virtual_time.frame_bits_worst` bits (the
virtual-time bus's rule: worst-case stuffing, the 3-bit interframe space included), and never
before the frame received before it on the same bus (a bus delivers in order).

What it leaves out, on purpose: the bus's load, that is the queueing of frames sent at one
instant and their arbitration. A receiver cannot know the senders' transmit queues, and
modelling one queue for all of them makes a flood that no real bus could carry (``cangen`` on
vcan in an emulated guest, a thousand frames per wall second at a time scale of 0.14: seven
thousand per simulated second on a bus that carries two) starve every other sender's frames
without bound. The virtual-time bus (:mod:`dbc.bus.virtual_time`), which knows every sender,
models both; against it the paper case's maximum power over the HIL differs by 0.2 % with this
rule (queueing and arbitration added at the receiver: 0.17 %).
"""

from __future__ import annotations

from collections import deque

import can

from dbc.bus.virtual_time import frame_bits_worst
from dbc.errors import ConfigError


class WireTime:
    """One modelled CAN bus at ``bitrate`` [bit/s] (module docstring).

    ``sent(msg, t)`` takes a received frame that its interface stamped as sent at simulated
    ``t`` [s]; ``arrived(t)`` returns those whose transmission has ended by ``t``, as
    ``(t_end, msg)`` in the order received.
    """

    def __init__(self, bitrate: int) -> None:
        if not (isinstance(bitrate, int) and bitrate > 0):
            raise ConfigError(f"modelled wire bitrate {bitrate!r}: expected bit/s > 0")
        self.bitrate = bitrate
        self._last_end = float("-inf")
        self._bits: dict[tuple[int, bool], float] = {}  # (dlc, extended) -> s on the wire
        self._on: deque[tuple[float, can.Message]] = deque()

    def __len__(self) -> int:
        """Frames received and still in transmission."""
        return len(self._on)

    def sent(self, msg: can.Message, t: float) -> float:
        """Put ``msg``, sent at ``t`` [s], on the wire; the end of its transmission, not before
        that of the frame received before it."""
        key = (msg.dlc, msg.is_extended_id)
        d = self._bits.get(key)
        if d is None:
            d = self._bits[key] = frame_bits_worst(msg.dlc, msg.is_extended_id) / self.bitrate
        end = t + d
        if end < self._last_end:
            end = self._last_end
        self._last_end = end
        self._on.append((end, msg))
        return end

    def arrived(self, t: float) -> list[tuple[float, can.Message]]:
        """The frames whose transmission ended by ``t`` [s], each with that end."""
        on = self._on
        out = []
        while on and on[0][0] <= t:
            out.append(on.popleft())
        return out
