"""SAE J1939-21 Request (PGN 59904) handling and the Acknowledgement (PGN 59392).

A Request carries the requested PGN in 3 bytes (least significant first), to one destination or
to the global address 255. J1939-21 5.4.2: a node answers a request for a PGN it supports (to
the global address for a broadcast PGN or a global request, else to the requester); a
destination-specific request for a PGN it does not support is answered with an Acknowledgement
(PGN 59392, 0xE800) with control byte 1 (NACK); a global request it cannot serve gets no answer
(a flood of NACKs from every node would be pointless).

Acknowledgement data: control byte (0 ACK, 1 NACK, 2 access denied, 3 cannot respond), group
function 0xFF, two bytes 0xFF, the address acknowledged (the requester), the PGN (3 bytes).
It goes to the global address, as J1939-21 specifies.

Software Identification (PGN 65242, 0xFEDA): byte 1 the number of fields, then the fields each
ended by ``*``. Component Identification (PGN 65259, 0xFEEB): make, model, serial number and
unit number, each ended by ``*``. Both are usually longer than 8 bytes and go by the transport
protocol.
"""

from __future__ import annotations

PGN_REQUEST = 0xEA00  # 59904
PGN_ACK = 0xE800  # 59392
PGN_SOFTWARE_ID = 0xFEDA  # 65242
PGN_COMPONENT_ID = 0xFEEB  # 65259
ACK, NACK, ACCESS_DENIED, CANNOT_RESPOND = 0, 1, 2, 3


def requested_pgn(data: bytes) -> int | None:
    """The PGN a Request asks for (None when the frame has fewer than 3 bytes)."""
    if len(data) < 3:
        return None
    return int.from_bytes(bytes(data[:3]), "little")


def acknowledgement(control: int, requester: int, pgn: int) -> bytes:
    """The 8 data bytes of an Acknowledgement (PGN 59392)."""
    return bytes((control, 0xFF, 0xFF, 0xFF, requester & 0xFF)) + (pgn & 0xFFFFFF).to_bytes(
        3, "little"
    )


def software_identification(*fields: str) -> bytes:
    """PGN 65242's data: the number of fields, then each field ended by ``*``."""
    body = "".join(f"{f}*" for f in fields).encode("ascii")
    return bytes((len(fields),)) + body


def component_identification(make: str, model: str, serial: str, unit: str) -> bytes:
    """PGN 65259's data: make, model, serial number, unit number, each ended by ``*``."""
    return "".join(f"{f}*" for f in (make, model, serial, unit)).encode("ascii")
