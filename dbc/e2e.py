"""End-to-end protection: CRC-8/SAE-J1850 checksum and a rolling 4-bit counter.

The scheme is built like AUTOSAR E2E profile 1 (CRC-8/SAE-J1850 over a 16-bit data ID and
the payload, 4-bit counter; data-ID mode "both"); it is specified here, not claimed
bit-compatible with any particular AUTOSAR stack:

- CRC-8/SAE-J1850: polynomial 0x1D, initial value 0xFF, no reflection, final XOR 0xFF
  (check value 0x4B over ASCII "123456789"). It runs over the message's 16-bit data ID
  (low byte, then high byte) followed by every payload byte except the checksum byte, with
  the counter already in place, so a frame of another message with equal payload fails.
- Counter: 4 bits, incremented by one per sent frame, wrapping 15 -> 0. The receiver
  accepts a delta of 1..max_delta (frames lost in between are tolerated), rejects delta 0 as
  ``counter_repeat`` and a larger delta as ``counter_jump``; after a jump or a timeout the next
  frame re-synchronises.
"""

from __future__ import annotations

CRC8_POLY = 0x1D
CRC8_INIT = 0xFF
CRC8_XOROUT = 0xFF


def _table() -> tuple[int, ...]:
    table = []
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = ((crc << 1) ^ CRC8_POLY) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
        table.append(crc)
    return tuple(table)


CRC8_TABLE: tuple[int, ...] = _table()


def crc8_sae_j1850(data: bytes, init: int = CRC8_INIT, xorout: int = CRC8_XOROUT) -> int:
    """CRC-8/SAE-J1850 (poly 0x1D, init 0xFF, xorout 0xFF) of ``data``."""
    crc = init
    table = CRC8_TABLE
    for b in data:
        crc = table[crc ^ b]
    return crc ^ xorout


def crc_seed(data_id: int) -> int:
    """The CRC register after the 16-bit data ID (low byte first), before the payload."""
    table = CRC8_TABLE
    crc = table[CRC8_INIT ^ (data_id & 0xFF)]
    return table[crc ^ ((data_id >> 8) & 0xFF)]


def e2e_crc(data_id: int, payload: bytes) -> int:
    """Checksum of ``payload`` (checksum byte excluded) protected with ``data_id``."""
    crc = crc_seed(data_id)
    table = CRC8_TABLE
    for b in payload:
        crc = table[crc ^ b]
    return crc ^ CRC8_XOROUT
