"""A configuration field with its allowed values, for the dataclasses of ``firmware.toml``.

Each section of the firmware configuration is a frozen dataclass whose fields are made by
:func:`setting`; :mod:`firmware_sim.config` checks every value read against the range or the
choices kept in the field's metadata. A task's section lives in the task's module.
"""

from __future__ import annotations

from dataclasses import field
from typing import Any


def setting(lo: float | None = None, hi: float | None = None, *, choices: tuple = (), **kw) -> Any:
    """A dataclass field with its allowed range (inclusive) or choices, checked on load."""
    return field(metadata={"lo": lo, "hi": hi, "choices": choices, **kw})
