"""The reference study's test matrix and the timings of every run made of it: one table.

The study's stationary field test (paper Table 9, reference/paper_facts.md): engine speed
900 / 1400 / 2200 rpm x the front-axle angle ramped at 0.16 / 0.21 / 0.26 rad/s to 16 / 38 /
54 deg (each rate with its own target) x left / right: 18 cases. Its simulation tests: spool
steps to 25 / 50 / 75 % of the stroke at the same three engine speeds (Fig. 8, Table 8) and
the priority valve's control flow at those openings (Fig. 6/7).

A run of a field case starts, ramps, then holds the target. How long it waits before the ramp
and how long it holds after it differs between the kinds of run, on purpose of what each is
scored on; each kind is one :class:`Timing` here:

- :data:`CLOSED_LOOP` (hold 1.5 s): the closed loop over CAN with the firmware's test mode
  (``tools.cosim.scenario.paper_case``: ``ehpv demo``, the closed-loop benchmark; the golden
  scenarios ``tools/cosim/scenarios/paper_*.toml`` carry its durations, rounded to 10 ms). The demo
  takes the angle error over the last 0.2 s of the hold, after the firmware's trapezoidal ramp
  and in-position hold have settled.
- :data:`FIELD_RECORD` (hold 1.0 s): the field-like DAQ records of ``ehpv simulate`` (its rate
  tracker), which ``validate`` and ``diagnose`` score: the README's figures, whose whole-record
  MAPE includes this hold.
- :data:`FIRMWARE_RECORD` (engaged at once, hold 1.0 s): ``ehpv simulate --controller
  firmware``; the record must show the cut-off valve open from its start.
- :data:`PLANT_RAMP` (no wait, hold 1.0 s): :func:`plant.paper_runs.field_ramp`, the plant
  with a plain angle loop.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

ENGINE_RPM = (900.0, 1400.0, 2200.0)
RAMPS = ((0.16, 16.0), (0.21, 38.0), (0.26, 54.0))  # (rate [rad/s], target [deg]), paired
RATES = tuple(rate for rate, _ in RAMPS)
TARGET_DEG = dict(RAMPS)  # rate [rad/s] -> target [deg]
DIRECTIONS = ("left", "right")

STEP_SPEEDS = ENGINE_RPM  # rpm, spool step responses (Fig. 8)
STEP_OPENINGS = (25.0, 50.0, 75.0)  # % of the EHPV stroke
PRIORITY_OPENINGS = (25.0, 50.0, 75.0)  # % of the EHPV stroke, control flow (Fig. 6/7)


@dataclass(frozen=True)
class Timing:
    """When a run of a field case ramps: ``engage_s`` before the ramp, ``hold_s`` after it."""

    engage_s: float
    hold_s: float

    def duration(self, target_deg: float, rate: float) -> float:
        """Run length [s]: the wait, the ramp ``|target| / rate``, the hold."""
        return self.engage_s + math.radians(abs(target_deg)) / rate + self.hold_s


CLOSED_LOOP = Timing(engage_s=0.5, hold_s=1.5)
FIELD_RECORD = Timing(engage_s=0.5, hold_s=1.0)
FIRMWARE_RECORD = Timing(engage_s=0.0, hold_s=1.0)
PLANT_RAMP = Timing(engage_s=0.0, hold_s=1.0)


def field_cases() -> list[tuple[float, float, float, str]]:
    """The 18 cases as ``(rpm, rate [rad/s], target [deg], direction)``, in the study's order:
    engine speed, then rate, then direction."""
    return [(rpm, rate, deg, d) for rpm in ENGINE_RPM for rate, deg in RAMPS for d in DIRECTIONS]
