"""Status task (10 Hz): what the steering controller tells the tractor bus.

- ISO 11783-7 Guidance Machine Status (PGN 0xAC00, every 100 ms): estimated curvature
  kappa = -tan(delta) / L (+ = right), steering readiness (0 off, 1 on = ready or engaged,
  2 error = fault), input position status (1 while the hand wheel is still, 0 while it turns),
  request-reset status (1 in fault), guidance limit status (SPN 5726: 0 not limited, 2/3 limited
  high/low by the spool limit, 6 non-recoverable fault), exit reason (SPN 5725) and the engage
  switch.
- SteeringControllerStatus (proprietary B, 100 ms): state, internal exit reason number, fused and
  target angle, CPU load (the task set's utilisation).
- J1939-73 DM1 (every 1 s and at once when a fault latches): amber warning lamp and the active
  DTCs' SPN/FMI/occurrence count (one frame for one DTC, the transport protocol for more); all
  zero with the lamps off when nothing is active; the flash fields are "do not flash" (3).

Each function returns the SI signal dict for ``Codec.encode``; the node sends them.
"""

from __future__ import annotations

from dbc.dm1 import Dtc
from firmware_sim.tasks.cutoff_logic import ExitReason, State
from firmware_sim.tasks.gps_target import angle_to_curvature

LAMP_FLASH_NA = 3  # J1939 "not available" for the flash fields


def exit_code(state: State, fault: ExitReason | None, exit_reason: ExitReason) -> int:
    """SPN 5725 code to report: the latched fault's while in FAULT, else the last exit's."""
    if state == State.FAULT and fault is not None:
        return fault.iso_code
    return exit_reason.iso_code


def guidance_machine_status(
    state: State,
    code: int,
    fused: float,
    wheelbase: float,
    operator_still: bool,
    limited: int,
    engage_switch: bool,
) -> dict[str, float]:
    """Signals of ISO 11783-7 Guidance Machine Status (code clamped to the DBC range)."""
    return {
        "EstimatedCurvature": angle_to_curvature(fused, wheelbase),
        "MechanicalLockout": 0,
        "SteeringReadiness": 2 if state == State.FAULT else int(state != State.OFF),
        "InputPositionStatus": int(operator_still),
        "RequestResetCmdStatus": int(state == State.FAULT),
        "GuidanceLimitStatus": 6 if state == State.FAULT else limited,
        "ExitReasonCode": min(code, 61),
        "RemoteEngageSwitch": int(engage_switch),
    }


def steering_controller_status(
    state: State, reason: ExitReason, fused: float, target: float, cpu_load: float
) -> dict[str, float]:
    """Signals of the proprietary SteeringControllerStatus."""
    return {
        "State": int(state),
        "ExitReason": reason.number,
        "FusedAngle": fused,
        "TargetAngle": target,
        "CpuLoad": cpu_load,
    }


def dm1_lamps(active: bool) -> tuple[tuple[int, ...], tuple[int, ...]]:
    """J1939-73 lamp status (protect, amber, red, MIL; amber on while a DTC is active) and
    flash fields (all 3, "do not flash")."""
    return (0, int(active), 0, 0), (LAMP_FLASH_NA,) * 4


def dm1(dtc: Dtc | None) -> dict[str, float]:
    """Signals of a single-frame J1939-73 DM1 for one active DTC (or none)."""
    (p, a, r, m), (fp, fa, fr, fm) = dm1_lamps(dtc is not None)
    return {
        "ProtectLampStatus": p,
        "AmberWarningLampStatus": a,
        "RedStopLampStatus": r,
        "MalfunctionIndicatorLampStatus": m,
        "FlashProtectLamp": fp,
        "FlashAmberWarningLamp": fa,
        "FlashRedStopLamp": fr,
        "FlashMalfunctionIndicatorLamp": fm,
        "SPN": dtc.spn if dtc else 0,
        "FMI": dtc.fmi if dtc else 0,
        "SPNConversionMethod": 0,
        "OC": dtc.oc if dtc else 0,
    }
