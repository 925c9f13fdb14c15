"""A minimal stand-in plant for firmware tests: sensors and valve I/O over the real codec.

Spool: first order to drive * stroke (tau 8 ms). Axle rate = gain * spool (an ideal flow
valve into the cylinder), gated by the cut-off valve. Wheel angles by Ackermann. It sends LVDT
(1 ms) on steering_io and WheelAngleLeft/Right, VDC2, EEC1 (10 ms) on tractor, through the dbc
codec, so the firmware sees exactly the frames of the real plant.
"""

from __future__ import annotations

import math

from dbc import Codec, load_database
from firmware_sim.sasa_filter import wheels_from_axle


class StubPlant:
    name = "stub_plant"
    period = 1e-3
    buses = ("tractor", "steering_io")

    def __init__(self, gain: float = 60.0, engine_rpm: float = 1400.0, wheelbase: float = 2.65):
        self.io = Codec(load_database("steering_io"), node="ValveIO")
        self.tr = Codec(load_database("tractor"))
        self.gain = gain  # rad/s of axle rate per m of spool
        self.rpm = engine_rpm
        self.L = wheelbase
        self.drive = 0.0
        self.cutoff_open = False
        self.spool = 0.0
        self.angle = 0.0
        self.column = 0.0
        self.column_rate = 0.0  # operator's wheel rate
        self.left_bias = 0.0
        self.lvdt_override: float | None = None
        self.spool_stuck: float | None = None
        self.silent: set[str] = set()
        self.corrupt: set[str] = set()
        self.t = 0.0
        self.k = 0
        self.log: list[tuple] = []
        self.commands: list[tuple[float, str, float]] = []  # (t, signal, value) as received
        self.status: list[tuple[float, str, dict]] = []  # tractor-bus frames of the firmware

    def receive(self, msg, t):
        bus = self.io if msg.channel == "steering_io" else self.tr
        d = bus.decode(msg, t)
        if d is None:
            return
        if d.name == "SolenoidDrive":
            self.drive = d.signals["Drive"]
            self.commands.append((t, "Drive", self.drive))
        elif d.name == "CutoffCommand":
            self.cutoff_open = d.signals["CutoffOpen"] == 1
            self.commands.append((t, "CutoffOpen", d.signals["CutoffOpen"]))
        else:
            self.status.append((t, d.name, d.signals))

    def step(self, t):
        dt = t - self.t
        self.t = t
        if self.spool_stuck is None:
            self.spool += (self.drive * 0.004 - self.spool) * min(1.0, dt / 0.008)
        else:
            self.spool = self.spool_stuck
        rate = (self.gain * self.spool if self.cutoff_open else 0.0) + 0.05 * self.column_rate
        self.angle += rate * dt
        self.column += self.column_rate * dt
        self.log.append((t, self.drive, self.spool, self.angle, self.cutoff_open))
        out = []
        x = self.spool if self.lvdt_override is None else self.lvdt_override
        if "LVDT" not in self.silent:
            out.append(self._enc(self.io, "LVDT", {"SpoolPosition": x, "LvdtFault": 0}, t))
        if self.k % 10 == 0:
            left, right = wheels_from_axle(self.angle, 1.68, self.L)
            for name, sig in (
                ("WheelAngleLeft", {"WheelAngle": left + self.left_bias, "SensorStatus": 0}),
                ("WheelAngleRight", {"WheelAngle": right, "SensorStatus": 0}),
                ("VDC2", {"SteeringWheelAngle": self.column, "YawRate": 0.0}),
                ("EEC1", {"EngineSpeed": self.rpm * math.pi / 30}),
            ):
                if name not in self.silent:
                    out.append(self._enc(self.tr, name, sig, t))
        self.k += 1
        return out

    def _enc(self, codec, name, sig, t):
        m = codec.encode(name, sig, t)
        if name in self.corrupt:
            m.data[0] ^= 0x55
        return m
