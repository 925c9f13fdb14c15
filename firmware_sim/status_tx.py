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
  fault's SPN/FMI/occurrence count; all zero with the lamps off when nothing is active.

Each function returns the SI signal dict for ``Codec.encode``; the node sends them.
"""

from __future__ import annotations

from firmware_sim.cutoff_logic import ExitReason, State
from firmware_sim.gps_target import angle_to_curvature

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


def dm1(fault: ExitReason | None, occurrences: int) -> dict[str, float]:
    """Signals of J1939-73 DM1 for the active fault (or none)."""
    active = fault is not None and fault.spn > 0
    return {
        "ProtectLampStatus": 0,
        "AmberWarningLampStatus": int(active),
        "RedStopLampStatus": 0,
        "MalfunctionIndicatorLampStatus": 0,
        "FlashProtectLamp": LAMP_FLASH_NA,
        "FlashAmberWarningLamp": LAMP_FLASH_NA,
        "FlashRedStopLamp": LAMP_FLASH_NA,
        "FlashMalfunctionIndicatorLamp": LAMP_FLASH_NA,
        "SPN": fault.spn if active else 0,
        "FMI": fault.fmi if active else 0,
        "SPNConversionMethod": 0,
        "OC": occurrences if active else 0,
    }
