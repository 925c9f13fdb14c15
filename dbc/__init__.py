"""The CAN contract of ehpv: the DBC files, the codec and the bus executors.

``load_database`` and ``Codec`` are the API the firmware and the plant code against;
``dbc.virtual_bus`` runs nodes in virtual time, ``dbc.pycan_adapter`` on any python-can bus.
"""

from dbc.codec import REJECTION_REASONS, Codec, Decoded
from dbc.database import BusDatabase, MessageSpec, SignalSpec, load_database
from dbc.units import UNIT_TO_SI, from_si, to_si

__all__ = [
    "REJECTION_REASONS",
    "UNIT_TO_SI",
    "BusDatabase",
    "Codec",
    "Decoded",
    "MessageSpec",
    "SignalSpec",
    "from_si",
    "load_database",
    "to_si",
]
