"""The MCU's CAN controller: acceptance filters, a fixed-depth RX FIFO, a priority TX queue.

- Acceptance filters (id, mask, extended): a frame passes when (frame_id & mask) == (id & mask)
  for any filter of its frame format (as bxCAN/FDCAN identifier-mask filters). Filtered frames
  never reach the FIFO.
- RX FIFO of ``depth`` frames, drained by the firmware; a frame arriving on a full FIFO is lost
  and counted in ``rx_overflow`` (the firmware treats any overflow as a safety fault).
- :func:`acceptance_filters` makes the filters that pass exactly the named messages of a DBC.
- TX queue: frames queued by the tasks leave lowest identifier first (CAN arbitration order,
  as a controller with several TX mailboxes in "priority by identifier" mode); a frame queued on
  a full queue is dropped and counted in ``tx_dropped``.
"""

from __future__ import annotations

from collections import deque
from typing import TYPE_CHECKING

import can

if TYPE_CHECKING:
    from dbc import Codec


def acceptance_filters(
    codec: Codec, names: tuple[str, ...], own: int | None = -1
) -> list[tuple[int, int, bool]]:
    """Identifier/mask filters that pass exactly the named messages of a codec's database.

    11-bit: the id itself. J1939: the PGN (and, for PDU1, ``own`` as destination: by default the
    codec's node address, None for a node without an address, which then takes only frames to
    the global address), any priority and any source address.
    """
    out = []
    if own == -1:
        own = codec.sa
    own = own if own is not None else 0xFF
    for n in names:
        m = codec.message(n)
        if not m.is_extended:
            out.append((m.frame_id, 0x7FF, False))
        elif m.pdu1:
            out.append(((m.pgn & 0x3FF00) << 8 | own << 8, 0x03FFFF00, True))
        else:
            out.append(((m.pgn & 0x3FFFF) << 8, 0x03FFFF00, True))
    return out


class CanController:
    """One CAN controller (one bus)."""

    def __init__(
        self,
        bus: str,
        filters: list[tuple[int, int, bool]],
        rx_fifo_depth: int,
        tx_queue_depth: int,
    ):
        self.bus = bus
        self.filters = list(filters)
        self.rx_depth = rx_fifo_depth
        self.tx_depth = tx_queue_depth
        self._fifo: deque[tuple[float, can.Message]] = deque()
        self._tx: list[can.Message] = []
        self._accept_cache: dict[tuple[int, bool], bool] = {}
        self.rx_accepted = 0
        self.rx_filtered = 0
        self.rx_overflow = 0
        self.rx_max_fill = 0
        self.tx_sent = 0
        self.tx_dropped = 0

    def set_filters(self, filters: list[tuple[int, int, bool]]) -> None:
        """Replace the acceptance filters (e.g. when the node's J1939 address changes)."""
        self.filters = list(filters)
        self._accept_cache.clear()

    def accepts(self, msg: can.Message) -> bool:
        """Whether a frame passes the acceptance filters (error/remote frames never do)."""
        if msg.is_error_frame or msg.is_remote_frame:
            return False
        key = (msg.arbitration_id, msg.is_extended_id)
        ok = self._accept_cache.get(key)
        if ok is None:
            fid, ext = key
            ok = any(e == ext and (fid & m) == (i & m) for i, m, e in self.filters)
            self._accept_cache[key] = ok
        return ok

    def push(self, msg: can.Message, t: float) -> bool:
        """A frame arrives at ``t``: filter, then store it unless the FIFO is full."""
        if not self.accepts(msg):
            self.rx_filtered += 1
            return False
        return self.store(msg, t)

    def store(self, msg: can.Message, t: float) -> bool:
        """An accepted frame arrives at ``t``: into the FIFO, or counted as an overflow."""
        if len(self._fifo) >= self.rx_depth:
            self.rx_overflow += 1
            return False
        self._fifo.append((t, msg))
        self.rx_accepted += 1
        n = len(self._fifo)
        if n > self.rx_max_fill:
            self.rx_max_fill = n
        return True

    def drain(self) -> list[tuple[float, can.Message]]:
        """Take every frame in the FIFO, oldest first."""
        out = list(self._fifo)
        self._fifo.clear()
        return out

    def __len__(self) -> int:
        """Frames waiting in the RX FIFO."""
        return len(self._fifo)

    def queued(self) -> int:
        """Frames waiting in the TX queue."""
        return len(self._tx)

    def clear_overflow(self) -> None:
        """Forget the RX overflows counted so far (the firmware's fault reset)."""
        self.rx_overflow = 0

    def queue(self, msg: can.Message) -> bool:
        """Queue a frame for transmission; False (and counted) when the queue is full."""
        if len(self._tx) >= self.tx_depth:
            self.tx_dropped += 1
            return False
        self._tx.append(msg)
        return True

    def transmit(self) -> list[can.Message]:
        """Hand every queued frame to the bus, lowest identifier (highest priority) first."""
        tx = self._tx
        if not tx:
            return []
        if len(tx) > 1:
            tx.sort(key=lambda m: m.arbitration_id)
        self._tx = []
        self.tx_sent += len(tx)
        return tx
