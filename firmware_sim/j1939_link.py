"""The steering controller's J1939 glue: what it answers, what it accepts, what it clears.

- :func:`make_layer`: the node's :class:`dbc.address_layer.J1939Layer` with the controller's
  NAME and its DBC address. Requests are answered for DM1, DM2 (previously active DTCs),
  Software Identification and Component Identification (Address Claimed is the claimer's);
  requests for DM3 and DM11 clear the previously active or the active DTCs (J1939-73) and are
  acknowledged (ACK, or NACK while the steering is engaged: the diagnostic memory is not changed
  while the controller steers); everything else is NACKed when asked of this node alone.
  The transport protocol reassembles into one buffer of :data:`TP_RX_BUFFER` bytes (the MCU's
  static buffer): a second connection waits (CTS hold) until the first is done.
- :func:`network_filters`: acceptance filters for the frames the layer needs: Address Claimed
  and Request to everybody or to the held address, TP.CM/TP.DT, Acknowledgement and DM13
  likewise, and the NMEA 2000 GNSS Position Data fast packets (PGN 129029).

The DTCs themselves are :class:`firmware_sim.dtc_memory.DtcMemory`'s.
"""

from __future__ import annotations

from collections.abc import Callable

from dbc.address_claim import PGN_ADDRESS_CLAIMED, Name
from dbc.address_layer import NM_PGNS, J1939Layer
from dbc.fast_packet import PGN_GNSS_POSITION_DATA
from dbc.requests import (
    PGN_COMPONENT_ID,
    PGN_SOFTWARE_ID,
    component_identification,
    software_identification,
)
from dbc.transport import GLOBAL

SOFTWARE_VERSION = "ehpv-firmware_sim 0.1.0"
# the layer's own groups, to this node or to all (Address Claimed: to all only, below)
_PDU1_NM = tuple(pgn for pgn in NM_PGNS if pgn != PGN_ADDRESS_CLAIMED)
TP_RX_BUFFER = 1785  # bytes: one message of the largest size


def network_filters(own: int | None) -> list[tuple[int, int, bool]]:
    """Identifier/mask filters (any priority, any source) for the layer's frames."""
    das = (GLOBAL,) if own is None else (GLOBAL, own)
    out = [((PGN_ADDRESS_CLAIMED | GLOBAL) << 8, 0x03FFFF00, True)]
    for pgn in _PDU1_NM:
        out += [((pgn | da) << 8, 0x03FFFF00, True) for da in das]
    out.append((PGN_GNSS_POSITION_DATA << 8, 0x03FFFF00, True))
    return out


def make_layer(
    name: Name,
    address: int,
    answers: dict[int, Callable[[float], bytes]],
    commands: dict[int, Callable[[int, float], int]],
    on_address: Callable[[int | None], None],
) -> J1939Layer:
    """The controller's layer: ``answers[pgn](t)`` gives the data of a requested parameter group
    (the tasks': DM1, DM2), ``commands[pgn](pgn, t)`` carries out a request (DM3, DM11) and
    returns the Acknowledgement control byte; Software and Component Identification are the
    layer's own."""
    software = software_identification(SOFTWARE_VERSION)
    component = component_identification(
        "ehpv", "SteeringController", f"{name.identity_number:07d}", f"{name.ecu_instance}"
    )

    def provide(pgn: int, t: float) -> bytes | None:
        answer = answers.get(pgn)
        if answer is not None:
            return answer(t)
        if pgn == PGN_SOFTWARE_ID:
            return software
        if pgn == PGN_COMPONENT_ID:
            return component
        return None

    def command(pgn: int, t: float) -> int | None:
        fn = commands.get(pgn)
        return fn(pgn, t) if fn is not None else None

    return J1939Layer(
        name, address, provider=provide, on_address=on_address, command=command,
        rx_buffer=TP_RX_BUFFER,
    )  # fmt: skip
