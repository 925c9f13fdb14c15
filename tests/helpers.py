"""Helpers the tests share (one module: no test imports another test)."""

import math

import numpy as np

from dbc import Codec, load_database
from dbc.bus.virtual_time import VirtualTimeBus, VirtualTimeExecutor
from firmware_sim.config import load_firmware_config
from firmware_sim.node import FirmwareNode
from firmware_sim.tasks.sasa_filter import wheels_from_axle
from tools.data import channels as ch
from tools.data.datafiles import Run
from tools.diagnosis.engine import Candidate, Param

# A short ramp scenario, the base of the campaign tests.
BASE = """
[scenario]
name = "ramp_short"
duration_s = 2.0
[tractor]
engine_rpm = 1400
speed_m_s = 0.0
[steering]
mode = "ramp"
engage_s = 0.2
target_deg = 16.0
rate_rad_s = 0.26
direction = "left"
"""


def synthetic_run(n: int = 2000, name: str = "synthetic", seed: int = 0) -> Run:
    """A plausible left-turn record on the schema in SI (for tests; no physics)."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) * 1e-3
    x = np.clip(t / t[-1], 0, 1)
    d = {
        "engine_speed": np.full(n, 1400 * 2 * np.pi / 60),
        "oil_temp": np.full(n, 313.15),
        "spool_command": 1.2e-3 * np.sin(np.pi * x),
        "spool_position": 1.2e-3 * np.sin(np.pi * x) + rng.normal(0, 1e-6, n),
        "pressure_a": 3e6 + 1e6 * x + rng.normal(0, 2e4, n),
        "pressure_b": 3e5 + rng.normal(0, 2e4, n),
        "flow_a": 1e-4 * np.sin(np.pi * x),
        "flow_b": -1e-4 * np.sin(np.pi * x),
        "wheel_angle_left": 0.5 * x,
        "wheel_angle_right": 0.45 * x,
    }
    d["hydraulic_power"] = ch.hydraulic_power(
        d["pressure_a"], d["pressure_b"], d["flow_a"], d["flow_b"]
    )
    return Run(name, t, d)


TOY_DT = 1e-3  # s: the toy replay's sample period


class ToyReplay:
    """A made-up valve-cylinder: spool lag, flow ~ spool, angle = integral of flow."""

    teeth = 9

    def candidates(self):
        out = [
            Candidate("delay", (Param("delay", "ms", 0.0, 80.0),), "lag"),
            Candidate("deadband", (Param("width", "mm", 0.0, 0.5),), "small-command gain"),
        ]
        for c in ("pressure_a", "flow_a", "wheel_angle_left"):
            out.append(
                Candidate("sensor_offset", (Param("offset", "", -1.0, 1.0),), "", (("channel", c),))
            )
        return out

    def simulate(self, run, cand, values):
        cmd = run["spool_command"].copy()
        if cand.effect == "delay":
            k = round(values["delay"] * 1e-3 / TOY_DT)
            cmd = np.concatenate([np.full(k, cmd[0]), cmd[: len(cmd) - k]]) if k else cmd
        if cand.effect == "deadband":
            w = values["width"] * 1e-3
            cmd = np.sign(cmd) * np.maximum(np.abs(cmd) - w, 0.0)
        x = np.empty_like(cmd)
        acc = 0.0
        a = TOY_DT / 0.01
        for i, c in enumerate(cmd):
            acc += a * (c - acc)
            x[i] = acc
        q = 1e-4 * x / 1e-3
        ang = np.cumsum(q) * TOY_DT * 500
        out = {
            "spool_position": x,
            "flow_a": q,
            "flow_b": -q,
            "pressure_a": 3e6 + 2e6 * np.abs(ang),
            "pressure_b": 3e5 + 0 * q,
            "wheel_angle_left": ang,
            "wheel_angle_right": 0.9 * ang,
        }
        if cand.effect == "sensor_offset":
            ch = dict(cand.fixed)["channel"]
            scale = {"pressure_a": 1e6, "flow_a": 1e-5, "wheel_angle_left": 0.05}[ch]
            out[ch] = out[ch] + values["offset"] * scale
        return out


TOY_NOISE = {  # sensor noise of the toy runs, SI
    "spool_position": 5e-6,
    "flow_a": 5e-7,
    "flow_b": 5e-7,
    "pressure_a": 3e4,
    "pressure_b": 3e4,
    "wheel_angle_left": 2e-3,
    "wheel_angle_right": 2e-3,
}


def toy_runs(cand, values, seed, n_runs=3, n=3000):
    """``n_runs`` noisy runs of :class:`ToyReplay` with candidate ``cand`` at ``values``."""
    rng = np.random.default_rng(seed)
    rep = ToyReplay()
    runs = []
    for k in range(n_runs):
        t = np.arange(n) * TOY_DT
        amp = (0.6 + 0.3 * k) * 1e-3
        cmd = amp * np.clip(t / 0.5, 0, 1) * (1 - np.clip((t - 2.0) / 0.5, 0, 1))
        base = Run(
            f"r{k}",
            t,
            {
                "spool_command": cmd,
                "engine_speed": np.full(n, 150.0),
                "oil_temp": np.full(n, 313.0),
            },
        )
        sim = rep.simulate(base, cand, values)
        for c, s in TOY_NOISE.items():
            base.data[c] = sim[c] + rng.normal(0, s, n)
        runs.append(base)
    return runs


# A minimal stand-in plant: sensors and valve I/O over the real codec. Spool: first order to
# drive * stroke (tau 8 ms). Axle rate = gain * spool, gated by the cut-off valve; wheel angles by
# Ackermann. It sends LVDT (1 ms) on steering_io and WheelAngleLeft/Right, VDC2, EEC1 (10 ms) on
# tractor, so the firmware sees exactly the frames of the real plant.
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


def rig(overrides=None, gain=150.0, extra_nodes=()):
    cfg = load_firmware_config(overrides=overrides)
    fw = FirmwareNode(cfg)
    pl = StubPlant(gain=gain)
    buses = [VirtualTimeBus("tractor", 250_000), VirtualTimeBus("steering_io", 1_000_000)]
    ex = VirtualTimeExecutor([pl, fw, *extra_nodes], buses)
    return fw, pl, ex


def run_node(node, buses: dict, duration: float, **kw):
    """``node`` under the real-time executor on ``buses`` for ``duration`` s; its report."""
    from tools.hil.realtime import RealtimeRunner

    return RealtimeRunner(node, buses, **kw).run(duration)


class EchoNode:
    """A node for ``ehpv replay --node``: answers every 50 ms with a CutoffState frame."""

    name, period = "echo", 0.05

    def __init__(self):
        self.codec = Codec("tractor", "EHPV")

    def step(self, t):
        return [self.codec.encode("CutoffState", {"CutoffValveOpen": 1}, t)]

    def receive(self, msg, t):
        self.codec.decode(msg, t)
