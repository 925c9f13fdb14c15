"""The CAN contract of ehpv: the DBC files, the codec and the bus executors.

``load_database`` and ``Codec`` are the API the firmware and the plant code against;
``dbc.bus.virtual_time`` runs nodes in virtual time, ``dbc.bus.pycan`` on any python-can bus.
The names below are imported on first use (PEP 562), so ``import dbc.errors`` stays light:
the plant alone never pays for cantools.
"""

from __future__ import annotations

import importlib
from typing import Any

_EXPORTS = {
    "REJECTION_REASONS": "dbc.codec",
    "Codec": "dbc.codec",
    "Decoded": "dbc.codec",
    "BusDatabase": "dbc.database",
    "MessageSpec": "dbc.database",
    "SignalSpec": "dbc.database",
    "load_database": "dbc.database",
    "UNIT_TO_SI": "dbc.units",
    "from_si": "dbc.units",
    "to_si": "dbc.units",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'dbc' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value
