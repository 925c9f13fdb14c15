"""Cut-off safety state machine: every transition of the table, with its exit reason."""

import math

import pytest

from firmware_sim.config import load_firmware_config
from firmware_sim.cutoff_logic import CutoffLogic, ExitReason, SafetyInputs, State

# a debounced override, to see the debounce work
CFG = load_firmware_config(overrides={"cutoff_logic": {"override_debounce_s": 0.02}}).cutoff_logic


def good(**kw) -> SafetyInputs:
    base = dict(
        lvdt_age=0.001,
        left_age=0.005,
        right_age=0.005,
        column_age=0.005,
        engine_age=0.005,
        gnss_age=0.05,
        cog_age=0.1,
        guidance_age=0.05,
        engine_speed=1400 * math.pi / 30,
        filter_ready=True,
        engage_switch=True,
        guidance_status=1,
    )
    base.update(kw)
    return SafetyInputs(**base)


def engaged(mode="test_ramp") -> CutoffLogic:
    sm = CutoffLogic(CFG, mode)
    sm.update(0.0, good())
    sm.update(0.005, good())
    assert sm.state == State.ENGAGED
    return sm


def test_off_ready_engaged_needs_every_input():
    sm = CutoffLogic(CFG, "test_ramp")
    sm.update(0.0, good(left_age=math.inf))
    assert sm.state == State.OFF and "WHEEL_LEFT_TIMEOUT" in sm.not_ready
    sm.update(0.005, good(filter_ready=False, engage_switch=False))
    assert sm.state == State.OFF
    sm.update(0.010, good(engage_switch=False))
    assert sm.state == State.READY
    sm.update(0.015, good(engine_speed=0.0))
    assert sm.state == State.OFF  # ready -> off when an input becomes invalid
    sm.update(0.020, good(engage_switch=False))
    sm.update(0.025, good())
    assert sm.state == State.ENGAGED
    assert [h[1:3] for h in sm.history] == [
        ("OFF", "READY"),
        ("READY", "OFF"),
        ("OFF", "READY"),
        ("READY", "ENGAGED"),
    ]


@pytest.mark.parametrize(
    ("inputs", "reason", "code"),
    [
        (dict(lvdt_age=0.006), ExitReason.LVDT_TIMEOUT, 62),
        (dict(left_age=0.05), ExitReason.WHEEL_LEFT_TIMEOUT, 62),
        (dict(right_age=0.05), ExitReason.WHEEL_RIGHT_TIMEOUT, 62),
        (dict(column_age=0.06), ExitReason.COLUMN_TIMEOUT, 62),
        (dict(engine_age=0.2), ExitReason.ENGINE_TIMEOUT, 62),
        (dict(lvdt_out_of_range=True), ExitReason.LVDT_OUT_OF_RANGE, 62),
        (dict(disagreement="left"), ExitReason.WHEEL_DISAGREEMENT, 62),
        (dict(e2e_errors=1), ExitReason.E2E_FAILURE, 62),
        (dict(rx_overflow=True), ExitReason.RX_OVERFLOW, 62),
        (dict(watchdog=True), ExitReason.WATCHDOG, 62),
    ],
)
def test_faults_go_to_fault_with_their_reason(inputs, reason, code):
    sm = engaged()
    sm.update(0.01, good(**inputs))
    assert sm.state == State.FAULT
    assert sm.fault == reason and sm.exit_reason == reason
    assert reason.iso_code == code and reason.is_fault and reason.spn > 0
    assert sm.history[-1] == (0.01, "ENGAGED", "FAULT", reason.name)


def test_operator_override_by_rate_and_by_angle():
    sm = engaged()
    sm.update(0.010, good(column_rate=1.0))
    assert sm.state == State.ENGAGED  # debounced
    sm.update(0.015, good(column_rate=1.0))
    assert sm.state == State.ENGAGED
    sm.update(0.030, good(column_rate=1.0))
    assert sm.state == State.READY and sm.exit_reason == ExitReason.OPERATOR_OVERRIDE
    assert sm.exit_reason.iso_code == 3 and not sm.exit_reason.is_fault
    sm2 = engaged()
    sm2.update(0.01, good(column_angle=0.3))
    sm2.update(0.04, good(column_angle=0.3))
    assert sm2.exit_reason == ExitReason.OPERATOR_OVERRIDE


def test_no_reengagement_without_a_new_switch_edge():
    sm = engaged()
    sm.update(0.01, good(column_rate=1.0))
    sm.update(0.04, good(column_rate=1.0))
    assert sm.state == State.READY
    for k in range(5):
        sm.update(0.05 + k * 0.005, good())
    assert sm.state == State.READY
    sm.update(0.1, good(engage_switch=False))
    sm.update(0.105, good())
    assert sm.state == State.ENGAGED


def test_spool_tracking_error_after_debounce():
    sm = engaged()
    sm.update(0.01, good(spool_error=0.2))
    sm.update(0.05, good(spool_error=0.2))
    assert sm.state == State.ENGAGED
    sm.update(0.01 + CFG.tracking_debounce_s, good(spool_error=0.2))
    assert sm.fault == ExitReason.SPOOL_TRACKING
    # a short excursion does not trip
    sm2 = engaged()
    sm2.update(0.01, good(spool_error=0.2))
    sm2.update(0.05, good(spool_error=0.05))
    sm2.update(0.2, good(spool_error=0.2))
    assert sm2.state == State.ENGAGED


@pytest.mark.parametrize(
    ("inputs", "reason", "code"),
    [
        (dict(guidance_age=0.16), ExitReason.REMOTE_COMMAND_TIMEOUT, 5),
        (dict(guidance_out_of_range=True), ExitReason.COMMAND_OUT_OF_RANGE, 6),
        (dict(guidance_status=0), ExitReason.REMOTE_DISENGAGE, 63),
    ],
)
def test_iso_guidance_disengagements(inputs, reason, code):
    sm = engaged("iso_curvature")
    sm.update(0.01, good(**inputs))
    assert sm.state == State.READY and sm.exit_reason == reason and reason.iso_code == code


def test_iso_mode_needs_a_fresh_command_to_engage():
    sm = CutoffLogic(CFG, "iso_curvature")
    sm.update(0.0, good(guidance_age=math.inf))
    assert sm.state == State.OFF and "REMOTE_COMMAND_TIMEOUT" in sm.not_ready
    sm.update(0.005, good(guidance_status=0))
    assert sm.state == State.READY  # fresh, but not intended to steer: waits
    sm.update(0.010, good(guidance_status=0))
    assert sm.state == State.READY
    sm.update(0.015, good())
    assert sm.state == State.ENGAGED


def test_engine_stop_and_switch_release():
    sm = engaged()
    sm.update(0.01, good(engine_speed=10.0))
    assert sm.exit_reason == ExitReason.ENGINE_STOPPED and sm.state == State.READY
    sm = engaged()
    sm.update(0.01, good(engage_switch=False))
    assert sm.exit_reason == ExitReason.OPERATOR_DISENGAGE


def test_gnss_timeout_only_in_path_mode():
    sm = engaged("path")
    sm.update(0.01, good(gnss_age=0.6))
    assert sm.fault == ExitReason.GNSS_TIMEOUT
    sm = engaged("test_ramp")
    sm.update(0.01, good(gnss_age=math.inf))
    assert sm.state == State.ENGAGED


def test_fault_from_ready_and_reset():
    sm = CutoffLogic(CFG, "test_ramp")
    sm.update(0.0, good(engage_switch=False))
    assert sm.state == State.READY
    sm.update(0.005, good(rx_overflow=True, engage_switch=False))
    assert sm.state == State.FAULT and sm.exit_reason == ExitReason.NONE
    sm.update(0.01, good(rx_overflow=True, reset_request=True))
    assert sm.state == State.FAULT  # condition still present
    sm.update(0.015, good(reset_request=True))
    assert sm.state == State.OFF
    sm.update(0.02, good())
    sm.update(0.025, good())
    assert sm.state == State.ENGAGED  # the switch edge seen during the fault is used
    assert sm.occurrences[ExitReason.RX_OVERFLOW] == 1


def test_shipped_override_has_no_debounce():
    sm = CutoffLogic(load_firmware_config().cutoff_logic, "test_ramp")
    sm.update(0.0, good())
    sm.update(0.005, good())
    sm.update(0.010, good(column_rate=-0.6))
    assert sm.exit_reason == ExitReason.OPERATOR_OVERRIDE
