"""A spool position loop closed over both buses in virtual time, through the codec.

Toy nodes (not the project's plant and firmware): a valve I/O node whose spool follows the
solenoid drive as a first-order lag and reports it on the LVDT frame, and a controller that
reads LVDT and the wheel-angle frames and sends SolenoidDrive (1 kHz) and the spool set-point
on the tractor bus. It exercises the whole path: SI values, e2e protection, arbitration,
transmission delay, faults, and determinism.
"""

from __future__ import annotations

import math

from dbc import Codec
from dbc.bus.virtual_time import Fault, VirtualTimeBus, VirtualTimeExecutor

TARGET = 2e-3  # m


class ValveIO:
    name, period = "valve_io", 1e-3
    buses = ("steering_io", "tractor")

    def __init__(self):
        self.io = Codec("steering_io", "ValveIO")
        self.tr = Codec("tractor")  # plays the wheel-angle sensors with their DBC addresses
        self.x = 0.0
        self.drive = 0.0
        self.last = 0.0

    def step(self, t):
        dt = t - self.last
        self.last = t
        # spool: first-order lag to 4 mm * drive, 20 ms time constant
        self.x += (4e-3 * self.drive - self.x) * (1 - math.exp(-dt / 0.02))
        out = [self.io.encode("LVDT", {"SpoolPosition": self.x, "LvdtFault": 0}, t)]
        if round(t * 1000) % 10 == 0:
            angle = 5.0 * self.x  # rad, a stand-in linkage
            out.append(self.tr.encode("WheelAngleLeft", {"WheelAngle": angle}, t))
            out.append(self.tr.encode("WheelAngleRight", {"WheelAngle": angle}, t))
        return out

    def receive(self, msg, t):
        d = self.io.decode(msg, t) if not msg.is_extended_id else None
        if d is not None and d.name == "SolenoidDrive" and d.signals["Drive"] is not None:
            self.drive = d.signals["Drive"]


class Controller:
    name, period = "mcu", 1e-3

    def __init__(self):
        self.io = Codec("steering_io", "SteeringController")
        self.tr = Codec("tractor", "SteeringController")
        self.x = None
        self.angle = None
        self.trace = []

    def step(self, t):
        self.io.check_timeouts(t)
        fresh = self.x is not None and self.io.age("LVDT", t) < 0.005
        u = TARGET / 4e-3 + 300.0 * (TARGET - self.x) if fresh else 0.0  # feedforward + P
        drive = max(-1.0, min(1.0, u))
        self.trace.append((t, self.x, drive))
        out = [self.io.encode("SolenoidDrive", {"Drive": drive}, t)]
        if round(t * 1000) % 10 == 0:
            out.append(self.tr.encode("EHPV_SpoolSetpoint", {"SpoolSetpoint": TARGET}, t))
        return out

    def receive(self, msg, t):
        codec = self.tr if msg.is_extended_id else self.io
        d = codec.decode(msg, t)
        if d is None:
            return
        if d.name == "LVDT":
            self.x = d.signals["SpoolPosition"]
        elif d.name == "WheelAngleLeft":
            self.angle = d.signals["WheelAngle"]


def _run(faults_io=(), t_end=0.3):
    valve, mcu = ValveIO(), Controller()
    buses = [
        VirtualTimeBus("tractor", 250_000),
        VirtualTimeBus("steering_io", 1_000_000, faults=faults_io),
    ]
    ex = VirtualTimeExecutor([valve, mcu], buses)
    ex.run(t_end)
    return valve, mcu, buses


def test_loop_converges_without_rejections():
    valve, mcu, buses = _run()
    assert abs(valve.x - TARGET) < 5e-5
    assert mcu.angle is not None and abs(mcu.angle - 5 * TARGET) < 1e-3
    assert not mcu.io.rejections and not mcu.tr.rejections and not valve.io.rejections
    assert buses[1].counters["frames_queued"] == 2 * 301
    assert 0.15 < buses[1].load(0.3) < 0.25


def test_loop_survives_faults_and_counts_them():
    faults = [
        Fault("corrupt", ids=[0x110], every=7, byte=1, xor=0x40),
        Fault("drop", ids=[0x120], every=5),
        Fault("duplicate", ids=[0x110], start=0.1, end=0.12),
        Fault("bus_off", node="valve_io", start=0.2, end=0.22),
    ]
    valve, mcu, buses = _run(faults)
    rej = mcu.io.rejections
    assert rej["checksum"] > 30 and rej["counter_repeat"] >= 15 and rej["timeout"] >= 1
    assert buses[1].counters["dropped"] > 50 and buses[1].counters["bus_off_lost"] >= 19
    # during the bus-off the controller saw stale LVDT data and stopped driving
    during = [d for t, _, d in mcu.trace if 0.21 < t < 0.22]
    assert during and all(d == 0.0 for d in during)
    assert abs(valve.x - TARGET) < 1e-4


def test_loop_is_bit_reproducible():
    a = _run([Fault("drop", probability=0.1, seed=5)])[1].trace
    b = _run([Fault("drop", probability=0.1, seed=5)])[1].trace
    assert a == b
