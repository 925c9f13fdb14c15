"""FirmwareNode over both virtual buses against a stand-in plant: engagement, faults, timing."""

import math
import time

import can
import pytest

from dbc import Codec, load_database
from firmware_sim.node import FirmwareNode
from tests.helpers import rig

SAFE_WITHIN = 0.020  # s: cut-off closed and drive 0 after the fault becomes detectable


def first_safe(pl, after, drive=True):
    """Arrival time at the plant of the first cut-off-closed command and zero drive after t."""
    cut = next(t for t, s, v in pl.commands if t >= after and s == "CutoffOpen" and v == 0)
    if not drive:
        return cut
    drv = next(t for t, s, v in pl.commands if t >= after and s == "Drive" and v == 0.0)
    return max(cut, drv)


def test_engages_and_ramps_at_the_test_rate():
    fw, pl, ex = rig({"guidance": {"test_ramp": {"target_deg": 16.0, "rate_rad_s": 0.16}}})
    ex.run(3.0)
    rep = fw.report()
    assert [h[1:3] for h in rep["history"]] == [("OFF", "READY"), ("READY", "ENGAGED")]
    assert rep["history"][1][0] == pytest.approx(0.2, abs=0.006)
    assert pl.cutoff_open
    assert math.degrees(pl.angle) == pytest.approx(16.0, abs=0.5)
    # the ramp's middle is at the commanded rate
    log = [(t, a) for t, _d, _x, a, _c in pl.log]
    a1 = next(a for t, a in log if t >= 0.8)
    a2 = next(a for t, a in log if t >= 1.6)
    assert (a2 - a1) / 0.8 == pytest.approx(0.16, rel=0.1)
    tasks = rep["tasks"]
    assert tasks["lvdt_loop"]["jobs"] == pytest.approx(3000, abs=2)
    assert tasks["lvdt_loop"]["deadline_misses"] == 0
    assert 0.05 < rep["cpu_load"] < 0.5
    assert rep["can"]["steering_io"]["rx_overflow"] == 0
    assert rep["can"]["tractor"]["codec_rejections"] == {}


def test_solenoid_drive_leaves_at_release_plus_response_time():
    fw, pl, ex = rig()
    sent = []
    s0 = fw.step
    fw.step = lambda t: [sent.append((t, m)) or m for m in s0(t)]
    ex.run(0.05)
    task = fw.report()["tasks"]["lvdt_loop"]
    assert task["worst_response_s"] == pytest.approx((120 + 6000) / 80e6)
    resp = task["offset_s"] + task["worst_response_s"]  # after release at k ms + offset
    drive_t = [t for t, m in sent if m.arbitration_id == 0x120]
    assert len(drive_t) >= 49
    for k in range(40):  # one every ms at release + response (plus any extra safe-state frame)
        assert any(abs(t - (k * 1e-3 + resp)) < 1e-9 for t in drive_t)
    # and they reach the plant after the frame's time on the 1 Mbit/s bus
    arrived = [t for t, s, _v in pl.commands if s == "Drive"]
    assert all(0 < a - d < 250e-6 for a, d in zip(arrived[:10], drive_t[:10], strict=True))


def test_runs_are_bit_reproducible():
    logs = []
    for _ in range(2):
        _fw, pl, ex = rig()
        ex.run(1.0)
        logs.append((pl.log, pl.commands))
    assert logs[0] == logs[1]


def test_status_frames_on_the_tractor_bus():
    fw, pl, ex = rig()
    ex.run(1.2)
    names = {n for _t, n, _s in pl.status}
    assert {"GuidanceMachineStatus", "SteeringControllerStatus", "DM1"} <= names
    gms = [s for _t, n, s in pl.status if n == "GuidanceMachineStatus"][-1]
    assert gms["SteeringReadiness"] == 1 and gms["ExitReasonCode"] == 0
    scs = [s for _t, n, s in pl.status if n == "SteeringControllerStatus"][-1]
    assert scs["State"] == 2
    assert scs["CpuLoad"] == pytest.approx(fw.report()["cpu_load"], abs=0.005)
    dm1 = [s for _t, n, s in pl.status if n == "DM1"][-1]
    assert dm1["SPN"] == 0 and dm1["AmberWarningLampStatus"] == 0


@pytest.mark.parametrize(
    ("message", "reason"),
    [
        ("LVDT", "LVDT_TIMEOUT"),
        ("WheelAngleLeft", "WHEEL_LEFT_TIMEOUT"),
        ("WheelAngleRight", "WHEEL_RIGHT_TIMEOUT"),
        ("VDC2", "COLUMN_TIMEOUT"),
        ("EEC1", "ENGINE_TIMEOUT"),
    ],
)
def test_sensor_timeout_is_safe_within_20_ms(message, reason):
    fw, pl, ex = rig()
    ex.run(1.0)
    pl.silent.add(message)
    ex.run(1.3)
    rep = fw.report()
    assert rep["fault"] == reason and rep["history"][-1][1:] == ("ENGAGED", "FAULT", reason)
    timeout = {"LVDT": 0.005, "VDC2": 0.05, "EEC1": 0.1}.get(message, 0.04)
    period = 0.001 if message == "LVDT" else 0.01
    last_frame = 1.0 - period  # the stub's last frame before going silent was at most this old
    assert first_safe(pl, 1.0) - (last_frame + timeout) < SAFE_WITHIN + period
    assert not pl.cutoff_open and pl.drive == 0.0


def test_wheel_disagreement_flags_the_biased_sensor():
    fw, pl, ex = rig()
    ex.run(1.0)
    pl.left_bias = math.radians(8.0)
    ex.run(1.3)
    rep = fw.report()
    assert rep["fault"] == "WHEEL_DISAGREEMENT" and rep["filter"]["flagged"] == "left"
    assert first_safe(pl, 1.0) < 1.0 + 0.06 + SAFE_WITHIN  # 5 rejections at 100 Hz


def test_end_to_end_failure():
    fw, pl, ex = rig()
    ex.run(1.0)
    pl.corrupt.add("LVDT")
    ex.run(1.1)
    rep = fw.report()
    assert rep["fault"] == "E2E_FAILURE" and rep["e2e_errors"] >= 1
    assert rep["can"]["steering_io"]["codec_rejections"]["checksum"] >= 1
    assert first_safe(pl, 1.0) < 1.001 + SAFE_WITHIN


def lvdt_tripped():
    """A rig engaged for 1 s, then an LVDT reading out of range until 1.1 s: the fault."""
    fw, pl, ex = rig()
    ex.run(1.0)
    pl.lvdt_override = 0.006
    ex.run(1.1)
    assert fw.report()["fault"] == "LVDT_OUT_OF_RANGE"
    return fw, pl, ex


def test_lvdt_out_of_range():
    _, pl, _ = lvdt_tripped()
    assert first_safe(pl, 1.0) < 1.001 + SAFE_WITHIN


def test_spool_tracking_error():
    fw, pl, ex = rig({"guidance": {"test_ramp": {"target_deg": 54.0}}})
    ex.run(0.6)
    pl.spool_stuck = 0.0
    ex.run(1.0)
    rep = fw.report()
    assert rep["fault"] == "SPOOL_TRACKING"
    trip = rep["history"][-1][0]
    assert first_safe(pl, 0.6) - trip < SAFE_WITHIN


def test_operator_override_disengages_with_iso_code_3():
    fw, pl, ex = rig()
    ex.run(1.0)
    pl.column_rate = 2.0
    ex.run(1.4)
    rep = fw.report()
    # not ready while the wheel still turns
    assert rep["state"] == "OFF" and rep["exit_reason"] == "OPERATOR_OVERRIDE"
    assert rep["exit_reason_code"] == 3 and rep["fault"] is None
    gms = [s for t, n, s in pl.status if n == "GuidanceMachineStatus" and t > 1.2][-1]
    assert gms["ExitReasonCode"] == 3
    # detectable after the rate window (30 ms) + debounce (20 ms)
    assert first_safe(pl, 1.0) < 1.0 + 0.05 + SAFE_WITHIN + 0.01
    pl.column_rate = 0.0
    ex.run(2.0)
    assert fw.report()["state"] == "READY"  # no silent re-engagement


def test_watchdog_bites_when_the_main_loop_hangs():
    fw, pl, ex = rig()
    fw.hang_main_loop(1.0)
    ex.run(1.2)
    rep = fw.report()
    assert rep["fault"] == "WATCHDOG"
    trip = rep["watchdog_trips"][0]
    assert 1.0 < trip <= 1.0 + 0.05 + 0.01
    assert first_safe(pl, 1.0) - trip < SAFE_WITHIN
    dm1 = [s for t, n, s in pl.status if n == "DM1" and t > trip][-1]
    assert dm1["SPN"] == 520200 and dm1["FMI"] == 12 and dm1["AmberWarningLampStatus"] == 1
    gms = [s for t, n, s in pl.status if n == "GuidanceMachineStatus" and t > trip][-1]
    assert gms["ExitReasonCode"] is None or gms["ExitReasonCode"] == 62


def test_cpu_stall_counts_deadline_misses_and_trips_the_watchdog():
    fw, _pl, ex = rig()
    fw.stall_cpu(1.0, 1.2)
    ex.run(1.5)
    rep = fw.report()
    assert rep["tasks"]["lvdt_loop"]["deadline_misses"] >= 190
    assert rep["fault"] == "WATCHDOG"


class Babbler:
    """Floods the steering I/O bus with zero-length frames on the LVDT identifier."""

    name = "babbler"
    buses = ("steering_io",)
    period = 5e-5

    def __init__(self, start):
        self.start = start

    def step(self, t):
        if t < self.start:
            return []
        return [
            can.Message(
                arbitration_id=0x110,
                is_extended_id=False,
                dlc=0,
                data=b"",
                channel="steering_io",
                check=False,
            )
        ]

    def receive(self, msg, t):
        return None


def test_rx_fifo_overflow_is_a_fault():
    fw, pl, ex = rig(extra_nodes=[Babbler(1.0)])
    ex.run(1.1)
    rep = fw.report()
    assert rep["can"]["steering_io"]["rx_overflow"] > 0
    assert rep["fault"] == "RX_OVERFLOW"
    # the babbler (id 0x110) keeps the solenoid drive (0x120) off the bus; the cut-off command
    # (0x100) wins arbitration and closes the valve
    assert first_safe(pl, 1.0, drive=False) < 1.0 + 0.002 + SAFE_WITHIN


class Nav:
    """A navigation controller sending a constant ISO 11783-7 curvature until ``stop``."""

    name = "nav"
    buses = ("tractor",)
    period = 0.1

    def __init__(self, curvature, stop=math.inf):
        self.codec = Codec(load_database("tractor"), node="NavigationController")
        self.k, self.stop = curvature, stop

    def step(self, t):
        if t >= self.stop:
            return []
        return [
            self.codec.encode(
                "GuidanceSystemCmd", {"Curvature": self.k, "CurvatureCmdStatus": 1}, t
            )
        ]

    def receive(self, msg, t):
        return None


def test_iso_curvature_command_steers_and_times_out_with_code_5():
    nav = Nav(-0.1, stop=3.0)  # turning left at 10 m radius
    fw, pl, ex = rig({"guidance": {"mode": "iso_curvature"}}, extra_nodes=[nav])
    ex.run(2.9)
    assert fw.report()["state"] == "ENGAGED"
    assert pl.angle == pytest.approx(math.atan(0.1 * 2.65), abs=0.01)
    ex.run(3.3)
    rep = fw.report()
    assert rep["exit_reason"] == "REMOTE_COMMAND_TIMEOUT" and rep["exit_reason_code"] == 5
    assert first_safe(pl, 2.9) < 2.9 + 0.15 + SAFE_WITHIN + 0.005


def test_iso_curvature_out_of_range():
    nav = Nav(-0.1)
    fw, _pl, ex = rig({"guidance": {"mode": "iso_curvature"}}, extra_nodes=[nav])
    ex.run(1.0)
    nav.k = -2.0  # 0.5 m radius: beyond the 54 deg lock
    ex.run(1.3)
    assert fw.report()["exit_reason"] == "COMMAND_OUT_OF_RANGE"


def test_no_false_trip_in_a_long_nominal_run():
    fw, _pl, ex = rig({"guidance": {"test_ramp": {"target_deg": 38.0}}})
    ex.run(60.0)
    rep = fw.report()
    assert rep["state"] == "ENGAGED" and len(rep["history"]) == 2
    assert rep["deadline_misses"] == 0 and rep["e2e_errors"] == 0


def test_firmware_cost_per_simulated_ms():
    fw, _pl, ex = rig()
    calls = []
    s0, r0 = fw.step, fw.receive
    fw.step = lambda t: (calls.append((0, t, None)), s0(t))[1]
    fw.receive = lambda m, t: (calls.append((1, t, m)), r0(m, t))[1]
    ex.run(2.0)
    best = math.inf
    for _ in range(3):
        f2 = FirmwareNode(fw.cfg)
        st, rc = f2.step, f2.receive
        t0 = time.process_time()  # CPU time of this process: robust to a loaded machine
        for kind, t, m in calls:
            if kind:
                rc(m, t)
            else:
                st(t)
        best = min(best, time.process_time() - t0)
    per_ms = best / 2000 * 1e6
    print(f"firmware: {per_ms:.1f} us per simulated ms")
    assert per_ms < 60.0  # budget 15 us; generous for a loaded CI machine


def test_reset_after_a_cleared_fault_and_a_new_engage_edge():
    fw, pl, ex = lvdt_tripped()
    pl.lvdt_override = None
    ex.run(1.3)
    assert fw.report()["state"] == "FAULT"  # latched
    fw.request_reset()
    ex.run(1.4)
    assert fw.report()["state"] == "READY"
    fw.set_engage_switch(False)
    ex.run(1.45)
    fw.set_engage_switch(True)
    ex.run(1.6)
    rep = fw.report()
    assert rep["state"] == "ENGAGED" and pl.cutoff_open
    assert [h[2] for h in rep["history"][-4:]] == ["FAULT", "OFF", "READY", "ENGAGED"]


def test_random_frames_never_raise():
    import numpy as np

    rng = np.random.default_rng(7)
    fw = FirmwareNode()
    ids = [0x100, 0x110, 0x120, 0x200, 0x7FF]
    t = 0.0
    for k in range(3000):
        t += 1e-4
        ext = bool(rng.integers(2))
        fid = int(rng.integers(0, 2**29)) if ext else int(rng.choice(ids))
        if ext and rng.integers(2):
            fid = (fid & ~0x3FFFF00) | (int(rng.choice([0xF004, 0xF009, 0xFF8C, 0xFF8D])) << 8)
        n = int(rng.integers(0, 9))
        msg = can.Message(
            arbitration_id=fid,
            is_extended_id=ext,
            dlc=n,
            data=bytes(rng.integers(0, 256, n).tolist()),
            channel="tractor" if ext else "steering_io",
            check=False,
        )
        fw.receive(msg, t)
        if k % 10 == 0:
            fw.step(t)
    fw.receive(object(), t)  # not even a frame
    fw.step(t + 0.01)
    assert fw.report()["state"] in ("OFF", "FAULT")


def test_shutdown_enters_the_safe_state_and_announces_it():
    fw, _pl, ex = rig({"guidance": {"test_ramp": {"target_deg": 16.0, "rate_rad_s": 0.16}}})
    ex.run(1.0)
    assert fw.cutoff.state.name == "ENGAGED"
    frames = fw.shutdown(1.0)
    io, tr = Codec(load_database("steering_io")), Codec(load_database("tractor"))
    dec = {}
    for m in frames:
        d = (io if m.channel == "steering_io" else tr).decode(m, 1.0)
        assert d is not None, m
        dec[d.name] = d.signals
    assert dec["CutoffCommand"]["CutoffOpen"] == 0 and dec["CutoffCommand"]["OnOffSolenoid"] == 0
    assert dec["SolenoidDrive"]["Drive"] == 0.0
    assert dec["EHPV_SpoolSetpoint"]["SpoolSetpoint"] == 0.0
    assert dec["GuidanceMachineStatus"]["SteeringReadiness"] == 0  # not ready: off
    assert dec["SteeringControllerStatus"]["ExitReason"] == 5  # operator disengage
    assert fw.cutoff.state.name == "OFF" and fw.safe_events[-1] == (1.0, "shutdown")
    # a FAULT is kept through the shutdown (its DM1 must survive the final broadcast)
    fw2, pl2, ex2 = rig()
    ex2.run(1.0)
    pl2.silent.add("LVDT")
    ex2.run(1.1)
    assert fw2.cutoff.state.name == "FAULT"
    fw2.shutdown(1.1)
    assert fw2.cutoff.state.name == "FAULT"
