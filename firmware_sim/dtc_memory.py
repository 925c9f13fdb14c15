"""The steering controller's diagnostic trouble codes (SAE J1939-73): active, previously active,
their occurrence counts, and the two clears.

- Active (DM1): while in FAULT, the latched fault first, then every other fault condition
  present at the same time (an integrity fault, input timeouts); none outside FAULT.
- Previously active (DM2): a DTC that was active and is not any more (the fault was reset, the
  condition went away), most recent last, with its occurrence count.
- Occurrence count (J1939-73 5.7.1.9): how often the DTC went from not active to active, 1 to
  126; it is kept while the DTC is previously active and grows when it comes back.
- DM3 (:meth:`DtcMemory.clear_previous`): the previously active DTCs and their counts are
  erased; the active ones are untouched.
- DM11 (:meth:`DtcMemory.clear_active`): the active DTCs' diagnostic data (their counts) are
  erased; a condition still present is found again at once and comes back with a count of 1.
  The cut-off logic's latch is not touched: only the operator's reset leaves FAULT (the clear
  is a diagnostic tool's, the safe state is the machine's).

This is the one DTC model: DM1, DM2 and the clears all read and change it.
"""

from __future__ import annotations

from dbc.dm1 import Dtc
from firmware_sim.tasks.cutoff_logic import CutoffLogic, ExitReason, SafetyInputs

MAX_OC = 126  # 127 = not available


class DtcMemory:
    """Active and previously active DTCs (see the module docstring)."""

    def __init__(self) -> None:
        self.occurrences: dict[ExitReason, int] = {}
        self._active: list[ExitReason] = []
        self._previous: dict[ExitReason, None] = {}  # insertion order = became inactive

    def update(
        self, cut: CutoffLogic, fault: ExitReason | None, inp: SafetyInputs | None
    ) -> list[Dtc]:
        """The active DTCs now: the latched ``fault`` (None: nothing active), then the other
        fault conditions present; DTCs that left the active set become previously active."""
        reasons: list[ExitReason] = []
        if fault is not None:
            present = cut.fault_conditions(inp) if inp is not None else []
            reasons = [fault] + [r for r in dict.fromkeys(present) if r != fault]
            reasons = [r for r in reasons if r.spn > 0]
        for r in self._active:
            if r not in reasons:
                self._previous.pop(r, None)
                self._previous[r] = None
        for r in reasons:
            if r not in self._active:
                self._previous.pop(r, None)
                self.occurrences[r] = min(MAX_OC, self.occurrences.get(r, 0) + 1)
        self._active = reasons
        return [Dtc(r.spn, r.fmi, self.occurrences[r]) for r in reasons]

    def previously_active(self) -> list[Dtc]:
        """DM2's DTCs, in the order they stopped being active."""
        return [Dtc(r.spn, r.fmi, self.occurrences.get(r, 1)) for r in self._previous]

    def clear_previous(self) -> int:
        """DM3: erase the previously active DTCs; returns how many."""
        n = len(self._previous)
        for r in self._previous:
            self.occurrences.pop(r, None)
        self._previous.clear()
        return n

    def clear_active(self) -> int:
        """DM11: erase the active DTCs' data; returns how many (see the module docstring)."""
        n = len(self._active)
        for r in self._active:
            self.occurrences.pop(r, None)
        self._active = []
        return n
