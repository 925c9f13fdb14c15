"""Cut-off valve safety logic: an explicit state machine with named exit reasons.

States: OFF (not ready), READY (every input fresh and valid, waiting for engage), ENGAGED (cut-off
valve open, on/off solenoid on, spool under control), FAULT (latched; cut-off closed, spool
neutral, a DM1 trouble code active). Outside ENGAGED the firmware commands the cut-off valve
closed and the solenoid drive to 0 ("fail safe: on doubt, closed and neutral").

Transitions (evaluated in this order every ``cutoff_logic`` period):

| from    | condition                                          | to      | exit reason (code)     |
|---------|----------------------------------------------------|---------|------------------------|
| any     | watchdog trip                                      | FAULT   | WATCHDOG (62)          |
| any     | CAN RX FIFO overflow                               | FAULT   | RX_OVERFLOW (62)       |
| any     | end-to-end error (checksum / repeated counter)     | FAULT   | E2E_FAILURE (62)       |
| any     | LVDT out of range (limit, ADC rail, fault bit)     | FAULT   | LVDT_OUT_OF_RANGE (62) |
| any     | left/right wheel-angle disagreement (filter flag)  | FAULT   | WHEEL_DISAGREEMENT (62)|
| ENGAGED | a sensor older than its timeout (LVDT, wheel L/R,  | FAULT   | *_TIMEOUT (62)         |
|         | column SASA, EEC1; GNSS in path mode)              |         |                        |
| ENGAGED | spool off its set-point by > limit for the debounce| FAULT   | SPOOL_TRACKING (62)    |
| ENGAGED | column SASA rate, or angle since engage, over limit| READY   | OPERATOR_OVERRIDE (3)  |
| ENGAGED | guidance command older than 150 ms (ISO mode)      | READY   | REMOTE_COMMAND_TIMEOUT |
|         |                                                    |         | (5)                    |
| ENGAGED | guidance curvature out of range (ISO mode)         | READY   | COMMAND_OUT_OF_RANGE   |
|         |                                                    |         | (6)                    |
| ENGAGED | command status not "intended to steer" (ISO mode)  | READY   | REMOTE_DISENGAGE (63)  |
| ENGAGED | engine speed below the minimum                     | READY   | ENGINE_STOPPED (62)    |
| ENGAGED | engage switch released                             | READY   | OPERATOR_DISENGAGE (63)|
| OFF     | every input fresh and valid                        | READY   | -                      |
| READY   | some input stale or invalid                        | OFF     | -                      |
| READY   | engage switch rising edge, all valid, no override  | ENGAGED | -                      |
| FAULT   | reset request and no fault condition present       | OFF     | -                      |

Where ISO 11783-7 has no code for a cause, the exit reason is 62 ("error") for faults and 63
("not available") for plain operator/remote disengagement. A READY -> ENGAGED transition needs
a new rising edge of the engage switch after every exit (no silent re-engagement). The DM1 code
of each fault is its (SPN, FMI) below: standard SPNs where one exists (1807 steering wheel
angle, 190 engine speed, 5239 guidance curvature command), proprietary SPNs 520192+ otherwise.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import Enum, IntEnum

import can

from firmware_sim.settings import setting
from firmware_sim.tasks.base import NodeServices, Task

RPM = 2.0 * 3.141592653589793 / 60.0


@dataclass(frozen=True)
class CutoffLogicConfig:
    """``[cutoff_logic]``: input timeouts, engine speed, override, tracking and E2E limits."""

    lvdt_timeout_s: float = setting(1e-4, 10.0)
    wheel_timeout_s: float = setting(1e-4, 10.0)
    column_timeout_s: float = setting(1e-4, 10.0)
    engine_timeout_s: float = setting(1e-4, 10.0)
    gnss_timeout_s: float = setting(1e-4, 10.0)
    guidance_timeout_s: float = setting(1e-4, 10.0)
    min_engine_speed_rpm: float = setting(0.0, 5000.0)
    override_rate_rad_s: float = setting(1e-3, 100.0)
    override_angle_rad: float = setting(1e-3, 100.0)
    override_debounce_s: float = setting(0.0, 10.0)
    tracking_limit: float = setting(0.0, 1.0)
    tracking_debounce_s: float = setting(0.0, 10.0)
    e2e_error_limit: int = setting(1, 1000)
    e2e_window_s: float = setting(1e-3, 100.0)


class State(IntEnum):
    OFF = 0
    READY = 1
    ENGAGED = 2
    FAULT = 3


class ExitReason(Enum):
    """(internal number, ISO 11783-7 SPN 5725 code, DM1 SPN, DM1 FMI, is a fault)."""

    NONE = (0, 0, 0, 0, False)
    OPERATOR_OVERRIDE = (1, 3, 0, 0, False)
    REMOTE_COMMAND_TIMEOUT = (2, 5, 0, 0, False)
    COMMAND_OUT_OF_RANGE = (3, 6, 0, 0, False)
    REMOTE_DISENGAGE = (4, 63, 0, 0, False)
    OPERATOR_DISENGAGE = (5, 63, 0, 0, False)
    ENGINE_STOPPED = (6, 62, 0, 0, False)
    LVDT_TIMEOUT = (10, 62, 520192, 9, True)
    LVDT_OUT_OF_RANGE = (11, 62, 520192, 2, True)
    WHEEL_LEFT_TIMEOUT = (12, 62, 520193, 9, True)
    WHEEL_RIGHT_TIMEOUT = (13, 62, 520194, 9, True)
    WHEEL_DISAGREEMENT = (14, 62, 520195, 2, True)
    COLUMN_TIMEOUT = (15, 62, 1807, 9, True)
    ENGINE_TIMEOUT = (16, 62, 190, 9, True)
    GNSS_TIMEOUT = (17, 62, 520196, 9, True)
    SPOOL_TRACKING = (18, 62, 520197, 7, True)
    E2E_FAILURE = (19, 62, 520198, 19, True)
    RX_OVERFLOW = (20, 62, 520199, 12, True)
    WATCHDOG = (21, 62, 520200, 12, True)

    @property
    def number(self) -> int:
        return self.value[0]

    @property
    def iso_code(self) -> int:
        return self.value[1]

    @property
    def spn(self) -> int:
        return self.value[2]

    @property
    def fmi(self) -> int:
        return self.value[3]

    @property
    def is_fault(self) -> bool:
        return self.value[4]


@dataclass
class SafetyInputs:
    """What the cut-off logic looks at, filled by the node every period (SI units)."""

    lvdt_age: float = float("inf")
    left_age: float = float("inf")
    right_age: float = float("inf")
    column_age: float = float("inf")
    engine_age: float = float("inf")
    gnss_age: float = float("inf")
    cog_age: float = float("inf")
    guidance_age: float = float("inf")
    engine_speed: float = 0.0
    lvdt_out_of_range: bool = False
    disagreement: str | None = None
    e2e_errors: int = 0  # in the last e2e_window_s
    rx_overflow: bool = False
    watchdog: bool = False
    spool_error: float = 0.0  # |set-point - LVDT| / stroke
    column_angle: float = 0.0
    column_rate: float = 0.0
    guidance_status: int = 3
    guidance_out_of_range: bool = False
    engage_switch: bool = False
    reset_request: bool = False
    filter_ready: bool = False
    extra: dict = field(default_factory=dict)


class CutoffLogic:
    """The state machine. ``update(t, inputs) -> State``; ``history`` lists every transition."""

    def __init__(self, cfg: CutoffLogicConfig, mode: str):
        self.cfg = cfg
        self.mode = mode
        self.state = State.OFF
        self.exit_reason = ExitReason.NONE
        self.fault: ExitReason | None = None
        self.history: list[tuple[float, str, str, str]] = []
        self.not_ready: list[str] = []
        self.occurrences: dict[ExitReason, int] = {}
        self._switch_prev = False
        self._armed = True  # a rising edge of the switch has not been used yet
        self._engage_column = 0.0
        self._override_since: float | None = None
        self._tracking_since: float | None = None
        self.fault_time: float | None = None

    # -- helpers ---------------------------------------------------------------------------
    def _go(self, t: float, to: State, reason: ExitReason) -> None:
        self.history.append((t, self.state.name, to.name, reason.name))
        if to == State.FAULT:
            self.fault = reason
            self.fault_time = t
            self.occurrences[reason] = min(126, self.occurrences.get(reason, 0) + 1)
        if self.state == State.ENGAGED and to != State.ENGAGED:
            self.exit_reason = reason
        self.state = to

    def force_fault(self, t: float, reason: ExitReason) -> None:
        """A fault from outside the inputs (the watchdog's early-warning interrupt): FAULT with
        ``reason`` unless a fault is latched already."""
        if self.state != State.FAULT:
            self._go(t, State.FAULT, reason)

    def shutdown(self, t: float) -> State:
        """The controller is being switched off: ENGAGED or READY go to OFF with the
        operator-disengage reason (ISO 11783-7 exit reason of a deliberate switch-off); a FAULT
        stays FAULT so the fault and its DM1 survive the final broadcast. Returns the state."""
        if self.state in (State.ENGAGED, State.READY):
            self._go(t, State.OFF, ExitReason.OPERATOR_DISENGAGE)
        return self.state

    def fault_conditions(self, inp: SafetyInputs) -> list[ExitReason]:
        """The fault conditions ``inp`` shows now: the first integrity fault (in the order of
        the table above), then every input timeout; repeats possible."""
        f = self._integrity_fault(inp)
        return ([f] if f is not None else []) + self._timeouts(inp)

    def _integrity_fault(self, inp: SafetyInputs) -> ExitReason | None:
        if inp.watchdog:
            return ExitReason.WATCHDOG
        if inp.rx_overflow:
            return ExitReason.RX_OVERFLOW
        if inp.e2e_errors >= self.cfg.e2e_error_limit:
            return ExitReason.E2E_FAILURE
        if inp.lvdt_out_of_range:
            return ExitReason.LVDT_OUT_OF_RANGE
        if inp.disagreement is not None:
            return ExitReason.WHEEL_DISAGREEMENT
        return None

    def _timeouts(self, inp: SafetyInputs) -> list[ExitReason]:
        c = self.cfg
        out = []
        if inp.lvdt_age > c.lvdt_timeout_s:
            out.append(ExitReason.LVDT_TIMEOUT)
        if inp.left_age > c.wheel_timeout_s:
            out.append(ExitReason.WHEEL_LEFT_TIMEOUT)
        if inp.right_age > c.wheel_timeout_s:
            out.append(ExitReason.WHEEL_RIGHT_TIMEOUT)
        if inp.column_age > c.column_timeout_s:
            out.append(ExitReason.COLUMN_TIMEOUT)
        if inp.engine_age > c.engine_timeout_s:
            out.append(ExitReason.ENGINE_TIMEOUT)
        if self.mode == "path" and max(inp.gnss_age, inp.cog_age) > c.gnss_timeout_s:
            out.append(ExitReason.GNSS_TIMEOUT)
        return out

    def _disengage_reason(self, inp: SafetyInputs) -> ExitReason | None:
        c = self.cfg
        if self.mode == "iso_curvature":
            if inp.guidance_age > c.guidance_timeout_s:
                return ExitReason.REMOTE_COMMAND_TIMEOUT
            if inp.guidance_out_of_range:
                return ExitReason.COMMAND_OUT_OF_RANGE
            if inp.guidance_status != 1:
                return ExitReason.REMOTE_DISENGAGE
        if inp.engine_speed < c.min_engine_speed_rpm * RPM:
            return ExitReason.ENGINE_STOPPED
        if not inp.engage_switch:
            return ExitReason.OPERATOR_DISENGAGE
        return None

    def _override(self, t: float, inp: SafetyInputs) -> bool:
        c = self.cfg
        moving = (
            abs(inp.column_rate) > c.override_rate_rad_s
            or abs(inp.column_angle - self._engage_column) > c.override_angle_rad
        )
        if not moving:
            self._override_since = None
            return False
        if self._override_since is None:
            self._override_since = t
        return t - self._override_since >= c.override_debounce_s - 1e-9

    def _ready_problems(self, inp: SafetyInputs) -> list[str]:
        probs = [r.name for r in self._timeouts(inp)]
        if not inp.filter_ready:
            probs.append("FILTER_NOT_READY")
        if inp.engine_speed < self.cfg.min_engine_speed_rpm * RPM:
            probs.append("ENGINE_STOPPED")
        if self.mode == "iso_curvature":
            if inp.guidance_age > self.cfg.guidance_timeout_s:
                probs.append("REMOTE_COMMAND_TIMEOUT")
            if inp.guidance_out_of_range:
                probs.append("COMMAND_OUT_OF_RANGE")
        if abs(inp.column_rate) > self.cfg.override_rate_rad_s:
            probs.append("OPERATOR_OVERRIDE")
        return probs

    # -- the machine -----------------------------------------------------------------------
    def update(self, t: float, inp: SafetyInputs) -> State:
        """Evaluate the transitions table once at time ``t``."""
        rising = inp.engage_switch and not self._switch_prev
        self._switch_prev = inp.engage_switch
        if rising:
            self._armed = True
        st = self.state
        fault = self._integrity_fault(inp)
        if fault is not None and st != State.FAULT:
            self._go(t, State.FAULT, fault)
            return self.state
        if st == State.ENGAGED:
            touts = self._timeouts(inp)
            if touts:
                self._go(t, State.FAULT, touts[0])
                return self.state
            if inp.spool_error > self.cfg.tracking_limit:
                if self._tracking_since is None:
                    self._tracking_since = t
                if t - self._tracking_since >= self.cfg.tracking_debounce_s - 1e-9:
                    self._go(t, State.FAULT, ExitReason.SPOOL_TRACKING)
                    return self.state
            else:
                self._tracking_since = None
            if self._override(t, inp):
                self._go(t, State.READY, ExitReason.OPERATOR_OVERRIDE)
                return self.state
            reason = self._disengage_reason(inp)
            if reason is not None:
                self._go(t, State.READY, reason)
            return self.state
        if st == State.FAULT:
            if inp.reset_request and fault is None:
                self.fault = None
                self._go(t, State.OFF, ExitReason.NONE)
            return self.state
        self.not_ready = self._ready_problems(inp)
        if st == State.OFF:
            if not self.not_ready:
                self._go(t, State.READY, ExitReason.NONE)
            return self.state
        # READY
        if self.not_ready:
            self._go(t, State.OFF, ExitReason.NONE)
            return self.state
        if inp.engage_switch and self._armed and self._disengage_reason(inp) is None:
            self._armed = False
            self._engage_column = inp.column_angle
            self._override_since = None
            self._tracking_since = None
            self._go(t, State.ENGAGED, ExitReason.NONE)
        return self.state

    @property
    def engaged(self) -> bool:
        return self.state == State.ENGAGED


class CutoffLogicTask(Task):
    """200 Hz: the safety inputs from every task's published values and the mailbox ages, one
    step of :class:`CutoffLogic`, and the cut-off command.

    Sends ``CutoffCommand`` (valve open and on/off solenoid on only while ENGAGED) on its DBC
    cycle and at once on every state change; on leaving ENGAGED the spool and angle loops are
    stopped and a neutral ``SolenoidDrive`` is sent; on entering FAULT a DM1 is broadcast. The
    operator's inputs are the node's (``engage_switch``, ``engage_at``, ``reset_request``); a
    reset is honoured when no fault condition remains. Published: ``state`` and the
    ``last_inputs`` the DTC memory reads. Mailbox: the engine speed (``EEC1``).
    """

    name = "cutoff_logic"
    config = CutoffLogicConfig
    sends_some = ("CutoffCommand",)

    def __init__(self, node: NodeServices) -> None:
        super().__init__(node)
        cfg = self.section
        self.logic = CutoffLogic(cfg, node.cfg.guidance.mode)
        self.e2e_window = cfg.e2e_window_s
        self.rx_t = node.rx_t
        self.codec = node.codec["steering_io"]
        self.tx = node.mcu.can["steering_io"]
        self.engine_speed = 0.0  # mailbox
        self.state = State.OFF  # published
        self.last_inputs: SafetyInputs | None = None
        self._pending = (State.OFF, False)
        self._jobs = 0

    def bind(self) -> None:
        tasks = self.node.tasks
        self.lvdt = tasks["lvdt_loop"]
        self.sasa = tasks["sasa_filter"]
        self.gps = tasks["gps_target"]
        self.angle = tasks["steering_angle_loop"]
        self.status = tasks["status_tx"]

    def handlers(self) -> dict:
        return {"EEC1": self._rx_eec1}

    def _rx_eec1(self, dec, t: float) -> None:
        w = dec.signals["EngineSpeed"]
        if w is not None:
            self.engine_speed = w
            self.rx_t["EEC1"] = t

    def safety_inputs(self, t: float) -> SafetyInputs:
        """What the state machine sees at ``t`` (kept as ``last_inputs``)."""
        node, rx = self.node, self.rx_t
        mcu = node.mcu
        ov = sum(c.rx_overflow for c in mcu.can.values())
        if node.engage_at >= 0.0:
            node.engage_switch = t >= node.engage_at
        lvdt, sasa, gps = self.lvdt, self.sasa, self.gps
        inp = self.last_inputs = SafetyInputs(
            lvdt_age=t - rx["LVDT"],
            left_age=t - rx["WheelAngleLeft"],
            right_age=t - rx["WheelAngleRight"],
            column_age=t - rx["VDC2"],
            engine_age=t - rx["EEC1"],
            gnss_age=t - rx["GNSSPositionRapid"],
            cog_age=t - rx["GNSSCogSogRapid"],
            guidance_age=t - rx["GuidanceSystemCmd"],
            engine_speed=self.engine_speed,
            lvdt_out_of_range=lvdt.out_of_range,
            disagreement=sasa.flagged,
            e2e_errors=node.e2e_errors(t, self.e2e_window),
            rx_overflow=ov > 0,
            watchdog=bool(mcu.watchdog_trips) and not node.reset_request,
            spool_error=lvdt.spool_error,
            column_angle=sasa.column_angle,
            column_rate=sasa.column_rate,
            guidance_status=gps.curv_status,
            guidance_out_of_range=gps.curv_out_of_range,
            engage_switch=node.engage_switch,
            reset_request=node.reset_request,
            filter_ready=sasa.kf.initialised,
        )
        return inp

    def start(self, t: float) -> None:
        inp = self.safety_inputs(t)
        logic = self.logic
        before = logic.state
        st = logic.update(t, inp)
        if self.node.reset_request and st != State.FAULT:
            self.node.clear_faults()
        self._pending = (st, st != before)

    def finish(self, t: float) -> None:
        st, changed = self._pending
        self.state = st
        n, (every, at) = self._jobs, self.slots["CutoffCommand"]
        self._jobs = n + 1
        if changed or n % every == at:
            on = int(st == State.ENGAGED)
            self.tx.queue(
                self.codec.encode("CutoffCommand", {"CutoffOpen": on, "OnOffSolenoid": on}, t)
            )
        if changed and st != State.ENGAGED:
            self.node.safe_events.append((t, st.name))
            self.lvdt.safe_state(t, "disengaged")
            self.angle.safe_state(t, "disengaged")
            self.tx.queue(self.codec.encode("SolenoidDrive", {"Drive": 0.0}, t))
        if changed and st == State.FAULT:
            self.status.send_dm1(t)

    def safe_state(self, t: float, why: str) -> list[can.Message]:
        if why == "watchdog":
            self.logic.force_fault(t, ExitReason.WATCHDOG)
            self.state = State.FAULT
        else:  # a shutdown: ENGAGED and READY go to OFF, a FAULT stays
            self.state = self.logic.shutdown(t)
        io = self.codec
        return [
            io.encode("CutoffCommand", {"CutoffOpen": 0, "OnOffSolenoid": 0}, t),
            io.encode("SolenoidDrive", {"Drive": 0.0}, t),
        ]

    def report(self) -> dict:
        c = self.logic
        return {
            "state": c.state.name,
            "exit_reason": c.exit_reason.name,
            "exit_reason_code": c.exit_reason.iso_code,
            "fault": c.fault.name if c.fault else None,
            "dtc": (c.fault.spn, c.fault.fmi) if c.fault else None,
            "history": list(c.history),
            "not_ready": list(c.not_ready),
        }


TASK = CutoffLogicTask
