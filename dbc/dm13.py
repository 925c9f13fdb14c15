"""SAE J1939-73 DM13, Stop/Start Broadcast (PGN 57088, 0xDF00), and its suspension timer.

DM13 goes to one node or to the global address. Data (8 bytes), each network a 2-bit command
(0 stop broadcast, 1 start broadcast, 2 reserved, 3 don't care / no action):

- byte 1: bits 7-8 the current data link (the bus the DM13 came on), bits 5-6 SAE J1587,
  bits 3-4 SAE J1922, bits 1-2 SAE J1939 network #1 (the primary vehicle network);
- byte 2: J1939 network #2, ISO 9141, J1850, a manufacturer port; byte 3: J1939 network #3,
  proprietary networks #1 and #2, J1939 network #4;
- byte 4: bits 5-8 the hold signal (0 all devices, 1 the devices whose broadcast state was
  modified, 15 not available), bits 1-4 the suspend signal (0 indefinite suspension of all
  broadcasts, 1 of some, 2 temporary suspension of all, 3 of some, 4 resuming, 15 n/a);
- bytes 5-6: the suspend duration in s (0 to 64255, 0xFFFF not available).

A node told to stop broadcasting stays silent (network management and answers to requests
excepted) until a start command, or until it has heard no DM13 for 6 s: the tool sends a hold
DM13 (every network "don't care", a hold signal 0 or 1) every 5 s to keep it suspended. A
temporary suspension with a duration lasts that long (or 6 s after the last hold, if later).

:class:`BroadcastControl` is the state of one node on one bus, driven by received DM13 data.
"""

from __future__ import annotations

PGN_DM13 = 0xDF00  # 57088
STOP, START, DONT_CARE = 0, 1, 3
HOLD_TIMEOUT_S = 6.0  # J1939-73: no DM13 for 6 s -> broadcasts resume
HOLD_PERIOD_S = 5.0  # the tool's hold signal period
_TEMPORARY = (2, 3)
_MAX_DURATION_S = 64255


def dm13(
    current: int = DONT_CARE,
    network1: int = DONT_CARE,
    *,
    hold: int = 15,
    suspend: int = 15,
    duration_s: int | None = None,
) -> bytes:
    """DM13 data bytes: commands for the current data link and J1939 network #1 (every other
    network "don't care"), the hold and suspend signals and the suspend duration."""
    for v in (current, network1):
        if not 0 <= v <= 3:
            raise ValueError(f"DM13 network command {v}: expected 0..3")
    b1 = (current & 3) << 6 | 0x3C | (network1 & 3)
    dur = 0xFFFF if duration_s is None else duration_s
    return bytes((b1, 0xFF, 0xFF, (hold & 15) << 4 | (suspend & 15))) + dur.to_bytes(
        2, "little"
    ) + b"\xff\xff"  # fmt: skip


class BroadcastControl:
    """Whether a node may broadcast, per the DM13 commands it received (module docstring).

    The node's bus counts as both the current data link and J1939 network #1; the command for
    the current data link wins when both are given.
    """

    def __init__(self) -> None:
        self._until: float | None = None  # suspended until (None: broadcasting)
        self.log: list[tuple[float, str]] = []  # (t, "stop" / "hold" / "start" / "timeout")

    def suspended(self, t: float) -> bool:
        """True while the node's broadcasts are stopped (the 6 s timeout checked at ``t``)."""
        if self._until is not None and t >= self._until:
            self.log.append((self._until, "timeout"))
            self._until = None
        return self._until is not None

    def receive(self, data: bytes, t: float) -> None:
        """Apply one DM13 (malformed data, fewer than 8 bytes, is ignored)."""
        d = bytes(data)
        if len(d) < 8:
            return
        current, network1 = d[0] >> 6 & 3, d[0] & 3
        cmd = current if current in (STOP, START) else network1
        suspend, hold = d[3] & 15, d[3] >> 4
        duration = int.from_bytes(d[4:6], "little")
        was = self.suspended(t)
        if cmd == START:
            if was:
                self.log.append((t, "start"))
            self._until = None
        elif cmd == STOP:
            temporary = suspend in _TEMPORARY and duration <= _MAX_DURATION_S
            self._until = t + (float(duration) if temporary else HOLD_TIMEOUT_S)
            self.log.append((t, "stop"))
        elif was and hold in (0, 1):  # the hold signal keeps the suspension
            self._until = max(self._until, t + HOLD_TIMEOUT_S)
            self.log.append((t, "hold"))
