"""Safety fault matrix, closed loop over CAN in virtual time.

Each fault is injected where it happens on a tractor: on the bus (frames dropped, corrupted, a
babbling node, a silent navigation controller) or in the plant (operator steering, a sensor
reading wrong, a jammed spool, a sender repeating its frame), or in the MCU (main loop hang).
For each: the firmware commands the cut-off valve closed and the spool to neutral within 20 ms
of the fault becoming detectable (measured where the plant receives the commands, so bus
latency counts), the cylinder stops, and the exit reason is the right one. "Detectable" is the
earliest time the fault's criterion in the firmware configuration can be met by the frames
actually received (last frame + timeout, first bad frame, first bad frame + debounce, ...).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from tools.cosim.engine import run_scenario
from tools.cosim.scenario import SCENARIO_DIR, load_scenario

REACTION = 0.020  # s, fault detectable -> cut-off closed and spool neutral at the plant

# scenario -> (expected state after the trip, exit reason, ISO 11783-7 exit code, cylinder stops)
EXPECTED = {
    "fault_operator_override": ("READY", "OPERATOR_OVERRIDE", 3, False),
    "fault_lvdt_timeout": ("FAULT", "LVDT_TIMEOUT", 62, True),
    "fault_wheel_left_timeout": ("FAULT", "WHEEL_LEFT_TIMEOUT", 62, True),
    "fault_wheel_right_timeout": ("FAULT", "WHEEL_RIGHT_TIMEOUT", 62, True),
    "fault_column_timeout": ("FAULT", "COLUMN_TIMEOUT", 62, True),
    "fault_engine_timeout": ("FAULT", "ENGINE_TIMEOUT", 62, True),
    "fault_gnss_timeout": ("FAULT", "GNSS_TIMEOUT", 62, True),
    "fault_wheel_disagreement": ("FAULT", "WHEEL_DISAGREEMENT", 62, True),
    "fault_lvdt_out_of_range": ("FAULT", "LVDT_OUT_OF_RANGE", 62, True),
    "fault_spool_stuck": ("FAULT", "SPOOL_TRACKING", 62, True),
    "fault_e2e_checksum": ("FAULT", "E2E_FAILURE", 62, True),
    "fault_e2e_counter": ("FAULT", "E2E_FAILURE", 62, True),
    "fault_stale_guidance": ("READY", "REMOTE_COMMAND_TIMEOUT", 5, True),
    "fault_rx_overflow": ("FAULT", "RX_OVERFLOW", 62, True),
    "fault_watchdog": ("FAULT", "WATCHDOG", 62, True),
}

_TIMEOUT_KEY = {
    "LVDT": "lvdt_timeout_s",
    "WheelAngleLeft": "wheel_timeout_s",
    "WheelAngleRight": "wheel_timeout_s",
    "VDC2": "column_timeout_s",
    "EEC1": "engine_timeout_s",
    "GNSSPositionRapid": "gnss_timeout_s",
}


def _after(times: list[float], t: float, k: int = 0) -> float:
    a = np.asarray(times)
    later = a[a >= t]
    return float(later[k]) if later.size > k else math.inf


def _before(times: list[float], t: float) -> float:
    a = np.asarray(times)
    earlier = a[a < t]
    return float(earlier[-1]) if earlier.size else -math.inf


def detectable_time(res) -> float:
    """Earliest time the injected fault can meet its detection criterion (see module doc)."""
    sc = res.scenario
    f = sc.faults[0]
    cut = res.firmware_config.cutoff_logic
    arr = res.arrivals
    if f.kind == "sensor_timeout":
        m = f.args["message"]
        return _before(arr[m], f.at_s) + getattr(cut, _TIMEOUT_KEY[m])
    if f.kind == "stale_guidance":
        return _before(arr["GuidanceSystemCmd"], f.at_s) + cut.guidance_timeout_s
    if f.kind == "e2e_failure":
        m = f.args["message"]
        # checksum: the first corrupted frame; counter: the first repeat (the second frame)
        return _after(arr[m], f.at_s, 0 if f.args["how"] == "checksum" else 1)
    if f.kind == "lvdt_out_of_range":
        return _after(arr["LVDT"], f.at_s)
    if f.kind == "wheel_disagreement":
        msg = "WheelAngleRight" if f.args["side"] == "right" else "WheelAngleLeft"
        return _after(arr[msg], f.at_s) + res.firmware_config.sasa_filter.disagreement_time_s
    if f.kind == "spool_stuck":
        tr = res.trace
        t = tr["t"]
        stroke = res.firmware_config.lvdt_loop.stroke_m
        # set-point as broadcast (EHPV_SpoolSetpoint) against the LVDT reading; the error has to
        # stay beyond the limit for the whole debounce time
        err = np.abs(tr["spool_setpoint"] - tr["lvdt"]) / stroke
        over = (t >= f.at_s) & (err > cut.tracking_limit)
        n = max(1, round(cut.tracking_debounce_s / float(t[1] - t[0])))
        run = 0
        for i in np.nonzero(t >= f.at_s)[0]:
            run = run + 1 if over[i] else 0
            if run > n:
                return float(t[i])
        return math.inf
    if f.kind == "operator_override":
        # The column moves from at_s. Replay the firmware's criterion on the SASA frames as
        # received: rate over the configured window, or angle moved since engagement, beyond
        # its limit; then it has to persist for the debounce time.
        from firmware_sim.sasa_filter import ColumnRate

        tr = res.trace
        rate = ColumnRate(res.firmware_config.sasa_filter.column_rate_window_s)
        a_eng = None
        for ta in arr["VDC2"]:
            i = max(int(np.searchsorted(tr["t"], ta)) - 1, 0)
            a = float(tr["sasa_meas"][i])
            r = rate.update(ta, a)
            if a_eng is None and ta >= sc.engage_s:
                a_eng = a
            if ta >= f.at_s and (
                abs(r) > cut.override_rate_rad_s or abs(a - a_eng) > cut.override_angle_rad
            ):
                return ta + cut.override_debounce_s
        return math.inf
    if f.kind == "watchdog":
        # The last kick is at most one background period before the hang.
        cfg = res.firmware_config
        return f.at_s - cfg.tasks["background"].period_s + cfg.mcu.watchdog_timeout_s
    if f.kind == "rx_overflow":
        return f.at_s  # the flood fills the FIFO within the first millisecond
    raise AssertionError(f.kind)


FAULT_SCENARIOS = sorted(EXPECTED)


@pytest.fixture(scope="module")
def results():
    return {}


def _run(name, cache):
    if name not in cache:
        cache[name] = run_scenario(load_scenario(SCENARIO_DIR / f"{name}.toml"))
    return cache[name]


def test_every_fault_kind_has_a_shipped_scenario():
    from tools.cosim.scenario import FAULT_KINDS

    kinds = {load_scenario(SCENARIO_DIR / f"{n}.toml").faults[0].kind for n in EXPECTED}
    assert kinds == set(FAULT_KINDS) - {"bus_off"}


@pytest.mark.parametrize("name", FAULT_SCENARIOS)
def test_fault_trips_safely_and_in_time(name, results):
    res = _run(name, results)
    sc = res.scenario
    fault = sc.faults[0]
    state, reason, iso, stops = EXPECTED[name]
    hist = [(t, _n(a), _n(b), _n(r)) for t, a, b, r in res.firmware["history"]]
    # engaged before the fault, no trip before it
    engaged = [h for h in hist if h[2] == "ENGAGED"]
    assert engaged and engaged[0][0] < fault.at_s, hist
    exits = [h for h in hist if h[1] == "ENGAGED"]
    assert exits, f"{name}: never left ENGAGED: {hist}"
    t_trip, _, to, why = exits[0]
    assert t_trip >= fault.at_s, f"{name}: tripped before the fault: {exits[0]}"
    assert (to, why) == (state, reason), hist
    # the broadcast ISO 11783-7 exit reason code
    codes = [c for t, _, c in res.guidance_status if t >= t_trip]
    assert iso in codes, f"{name}: GuidanceMachineStatus exit codes after the trip {codes}"
    # a latched fault is on DM1 with its SPN/FMI
    if state == "FAULT":
        from firmware_sim.cutoff_logic import ExitReason

        er = ExitReason[reason]
        dtcs = [(spn, fmi) for t, spn, fmi in res.dm1 if t >= t_trip]
        assert (er.spn, er.fmi) in dtcs, f"{name}: DM1 after the trip {dtcs}"
    # safe commands at the plant within 20 ms of detectability
    t_det = detectable_time(res)
    assert math.isfinite(t_det)
    closed = [c[0] for c in res.commands if c[0] >= fault.at_s and not c[2]]
    neutral = [c[0] for c in res.commands if c[0] >= fault.at_s and c[1] == 0.0]
    assert closed and neutral, f"{name}: no safe command after the fault"
    tr = res.trace
    t = tr["t"]
    i_c = int(np.searchsorted(t, closed[0]))
    assert tr["cutoff_cmd"][i_c + 1] == 0.0
    assert closed[0] - t_det <= REACTION, (
        f"{name}: cut-off closed {1e3 * (closed[0] - t_det):.1f} ms after detectable"
    )
    assert neutral[0] - t_det <= REACTION, (
        f"{name}: spool neutral {1e3 * (neutral[0] - t_det):.1f} ms after detectable"
    )
    # commands stay safe to the end
    assert np.all(tr["cutoff_cmd"][i_c + 1 :] == 0.0)
    if stops:
        # the cylinder stops: cut-off valve switching, then (next to) no motion
        late = t >= closed[0] + 0.15
        v = np.abs(tr["cylinder_velocity"][late])
        assert float(np.max(v)) < 1e-3, f"{name}: cylinder still moving {np.max(v)} m/s"
        x = tr["cylinder_position"][late]
        assert float(np.ptp(x)) < 0.5e-3, f"{name}: cylinder moved {np.ptp(x)} m after cut-off"


def _n(v):
    return getattr(v, "name", v)


@pytest.mark.slow
def test_ten_minute_nominal_run_has_no_false_trip():
    res = run_scenario(load_scenario(SCENARIO_DIR / "nominal_10min.toml"))
    hist = [(t, _n(a), _n(b), _n(r)) for t, a, b, r in res.firmware["history"]]
    assert [h[2] for h in hist] == ["READY", "ENGAGED"], hist
    assert res.firmware["state"] == "ENGAGED"
    assert res.firmware["e2e_errors"] == 0
    assert res.firmware["deadline_misses"] == 0
    for bus in res.firmware["can"].values():
        assert bus["rx_overflow"] == 0
    assert res.sim_seconds == pytest.approx(600.0)
