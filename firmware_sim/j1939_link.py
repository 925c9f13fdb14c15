"""The steering controller's J1939 glue: what it answers, what it accepts, its DM1 content.

- :func:`make_layer`: the node's :class:`dbc.address_layer.J1939Layer` with the controller's
  NAME and its DBC address; requests are answered for DM1, Software Identification and
  Component Identification (Address Claimed is the claimer's), everything else is NACKed when
  asked of this node alone.
- :func:`network_filters`: acceptance filters for the frames the layer needs: Address Claimed
  and Request to everybody or to the held address, TP.CM/TP.DT and Acknowledgement likewise,
  and the NMEA 2000 GNSS Position Data fast packets (PGN 129029).
- :class:`DtcTable`: the active DTCs of J1939-73 DM1 while in FAULT: the latched fault first
  (its occurrence count is the cut-off logic's), then every other fault condition present at
  the same time, each counted once per activation.
"""

from __future__ import annotations

from dbc.address_claim import PGN_ADDRESS_CLAIMED, Name
from dbc.address_layer import J1939Layer
from dbc.dm1 import PGN_DM1, Dtc
from dbc.fast_packet import PGN_GNSS_POSITION_DATA
from dbc.requests import (
    PGN_ACK,
    PGN_COMPONENT_ID,
    PGN_REQUEST,
    PGN_SOFTWARE_ID,
    component_identification,
    software_identification,
)
from dbc.transport import GLOBAL, PGN_TP_CM, PGN_TP_DT
from firmware_sim.cutoff_logic import CutoffLogic, ExitReason, SafetyInputs

SOFTWARE_VERSION = "ehpv-firmware_sim 0.1.0"
_PDU1_NM = (PGN_REQUEST, PGN_TP_CM, PGN_TP_DT, PGN_ACK)


def network_filters(own: int | None) -> list[tuple[int, int, bool]]:
    """Identifier/mask filters (any priority, any source) for the layer's frames."""
    das = (GLOBAL,) if own is None else (GLOBAL, own)
    out = [((PGN_ADDRESS_CLAIMED | GLOBAL) << 8, 0x03FFFF00, True)]
    for pgn in _PDU1_NM:
        out += [((pgn | da) << 8, 0x03FFFF00, True) for da in das]
    out.append((PGN_GNSS_POSITION_DATA << 8, 0x03FFFF00, True))
    return out


def make_layer(name: Name, address: int, dm1, on_address) -> J1939Layer:
    """The controller's layer; ``dm1(t) -> bytes`` gives the DM1 a request is answered with."""
    software = software_identification(SOFTWARE_VERSION)
    component = component_identification(
        "ehpv", "SteeringController", f"{name.identity_number:07d}", f"{name.ecu_instance}"
    )

    def provide(pgn: int, t: float) -> bytes | None:
        if pgn == PGN_DM1:
            return dm1(t)
        if pgn == PGN_SOFTWARE_ID:
            return software
        if pgn == PGN_COMPONENT_ID:
            return component
        return None

    return J1939Layer(name, address, provider=provide, on_address=on_address)


class DtcTable:
    """Active DTCs for DM1 (see the module docstring)."""

    def __init__(self) -> None:
        self.occurrences: dict[ExitReason, int] = {}
        self._active: set[ExitReason] = set()

    def active(self, cut: CutoffLogic, fault: ExitReason | None, inp: SafetyInputs | None):
        """The DTC list: the latched ``fault`` (None: nothing active), then the others present."""
        if fault is None:
            self._active = set()
            return []
        present: list[ExitReason] = []
        if inp is not None:
            f = cut._integrity_fault(inp)
            present = ([f] if f is not None else []) + cut._timeouts(inp)
        reasons = [fault] + [r for r in dict.fromkeys(present) if r != fault]
        reasons = [r for r in reasons if r.spn > 0]
        now = set(reasons)
        for r in now - self._active:
            self.occurrences[r] = min(126, self.occurrences.get(r, 0) + 1)
        self._active = now
        oc = {r: self.occurrences[r] for r in reasons}
        oc[fault] = cut.occurrences.get(fault, 1)
        return [Dtc(r.spn, r.fmi, oc[r]) for r in reasons]
