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

Each function returns the SI signal dict for ``Codec.encode``; :class:`StatusTxTask` sends them
and owns the DTC memory: DM1 as a broadcast and as a request's answer, DM2, the DM3 and DM11
clears (NACKed while the steering is engaged), and the last DM1 of every other ECU. A J1939-73
DM13 stops the status and DM1 broadcasts; what it keeps back is counted.
"""

from __future__ import annotations

import contextlib

import can

from dbc.dm1 import PGN_DM1, PGN_DM2, PGN_DM3, PGN_DM11, Dtc, decode_dm1, encode_dm1
from dbc.requests import ACK, NACK
from firmware_sim.dtc_memory import DtcMemory
from firmware_sim.tasks.base import NodeServices, Task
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


class StatusTxTask(Task):
    """10 Hz: GuidanceMachineStatus and SteeringControllerStatus on every job, DM1 on its DBC
    cycle (and, through :meth:`send_dm1`, whenever a fault latches); the DTC memory."""

    name = "status_tx"
    sends = ("GuidanceMachineStatus", "SteeringControllerStatus")
    sends_some = ("DM1",)

    def __init__(self, node: NodeServices) -> None:
        super().__init__(node)
        self.codec = node.codec["tractor"]
        self.tx = node.mcu.can["tractor"]
        self.L = node.cfg.vehicle.wheelbase_m
        self.override_rate = node.cfg.cutoff_logic.override_rate_rad_s
        self.dtcs = DtcMemory()
        self.suspended_broadcasts = 0  # frames a DM13 kept back
        self.peer_dm1: dict[int, dict] = {}  # source address -> last DM1 of another ECU
        self._jobs = 0

    def bind(self) -> None:
        tasks = self.node.tasks
        self.cutoff = tasks["cutoff_logic"]
        self.sasa = tasks["sasa_filter"]
        self.gps = tasks["gps_target"]
        self.angle = tasks["steering_angle_loop"]

    def pg_handlers(self) -> dict:
        return {PGN_DM1: self._rx_dm1}

    def answers(self) -> dict:
        return {PGN_DM1: self.dm1_data, PGN_DM2: self.dm2_data}

    def commands(self) -> dict:
        return {PGN_DM3: self.clear_dtcs, PGN_DM11: self.clear_dtcs}

    def _rx_dm1(self, pg, t: float) -> None:
        with contextlib.suppress(ValueError):
            self.peer_dm1[pg.sa] = {"t": t, **decode_dm1(pg.data)}

    def finish(self, t: float) -> None:
        n, (every, at) = self._jobs, self.slots["DM1"]
        self._jobs = n + 1
        if not self.node.j1939.broadcasting(t):  # J1939-73 DM13: the status broadcasts stop
            self.suspended_broadcasts += 2 + (n % every == at)
            return
        tr = self.codec
        cut = self.cutoff.logic
        st = self.cutoff.state
        fused = self.sasa.fused
        code = exit_code(st, cut.fault, cut.exit_reason)
        msg = tr.encode(
            "GuidanceMachineStatus",
            guidance_machine_status(
                st,
                code,
                fused,
                self.L,
                abs(self.sasa.column_rate) <= self.override_rate,
                self.angle.loop.limited,
                self.node.engage_switch,
            ),
            t,
            # The DBC range [0, 61] leaves out the ISO 11783-7 "error" (62) and "n/a" (63)
            # codes: those go in as raw field values.
            raw={"ExitReasonCode": code} if code > 61 else None,
        )
        self.tx.queue(msg)
        reason = cut.fault if (st == State.FAULT and cut.fault) else cut.exit_reason
        self.tx.queue(
            tr.encode(
                "SteeringControllerStatus",
                steering_controller_status(
                    st, reason, fused, self.gps.target, self.node.mcu.utilisation
                ),
                t,
            )
        )
        if n % every == at:
            self.send_dm1(t)

    def _active_dtcs(self) -> list[Dtc]:
        cut = self.cutoff.logic
        f = cut.fault if self.cutoff.state == State.FAULT else None
        return self.dtcs.update(cut, f, self.cutoff.last_inputs)

    def send_dm1(self, t: float) -> None:
        """Queue the DM1 of the DTCs active now (by the transport protocol for more than one)."""
        dtcs = self._active_dtcs()
        if not self.node.j1939.broadcasting(t):  # DM13: no DM1 broadcast (a request gets it)
            self.suspended_broadcasts += 1
            return
        if len(dtcs) > 1:  # J1939-73: 2 + 4 n bytes, broadcast by the transport protocol (BAM)
            lamps, flash = dm1_lamps(True)
            for m in self.node.j1939.send_pg(PGN_DM1, encode_dm1(dtcs, lamps, flash), t):
                self.tx.queue(m)
            return
        self.tx.queue(self.codec.encode("DM1", dm1(dtcs[0] if dtcs else None), t))

    def dm1_data(self, t: float) -> bytes:
        """DM1 as a request is answered with it (the same content as the broadcast)."""
        dtcs = self._active_dtcs()
        return encode_dm1(dtcs, *dm1_lamps(bool(dtcs)))

    def dm2_data(self, t: float) -> bytes:
        """J1939-73 DM2: the previously active DTCs, the lamps as they are now."""
        active = self._active_dtcs()  # brings the previously active set up to date
        return encode_dm1(self.dtcs.previously_active(), *dm1_lamps(bool(active)))

    def clear_dtcs(self, pgn: int, t: float) -> int:
        """DM3 (previously active) or DM11 (active) clear; NACK while the steering is engaged."""
        if self.cutoff.state == State.ENGAGED:
            return NACK
        self._active_dtcs()
        if pgn == PGN_DM3:
            self.dtcs.clear_previous()
        else:
            self.dtcs.clear_active()
        return ACK

    def safe_state(self, t: float, why: str) -> list[can.Message]:
        if why == "watchdog":
            self.send_dm1(t)
        else:  # a shutdown: the final status; it must never hold back the safe-state frames
            try:
                self.finish(t)
            except Exception:
                return []
        return self.tx.transmit()

    def report(self) -> dict:
        d = self.dtcs
        return {
            "dtcs": {
                "occurrences": {r.name: n for r, n in d.occurrences.items()},
                "previously_active": [(x.spn, x.fmi, x.oc) for x in d.previously_active()],
            },
            "suspended_broadcasts": self.suspended_broadcasts,
            "peer_dm1": {f"0x{sa:02X}": v for sa, v in self.peer_dm1.items()},
        }


TASK = StatusTxTask
