"""SocketCAN (vcan0 = tractor, vcan1 = steering I/O): two nodes under the real-time executor, and
can-utils' own candump -L output against the ehpv log writer."""

from __future__ import annotations

import os
import re
import shutil
import signal
import subprocess
import threading
import time

import can
import pytest

from dbc import Codec
from dbc.bus.pycan import is_simulation_bus
from tests.helpers import run_node
from tools.data.can_log import candump_line, read_log

pytestmark = pytest.mark.vcan


class Nav:
    name, period = "nav", 0.02

    def __init__(self):
        self.tr = Codec("tractor", "NavigationController")
        self.io = Codec("steering_io", "ValveIO")

    def step(self, t):
        return [
            self.tr.encode("GuidanceSystemCmd", {"Curvature": -0.01, "CurvatureCmdStatus": 1}, t),
            self.io.encode("LVDT", {"SpoolPosition": 1.5e-3}, t),
        ]

    def receive(self, msg, t):
        pass


class Steering:
    name, period = "sc", 0.02

    def __init__(self):
        self.codecs = {
            "tractor": Codec("tractor", "SteeringController"),
            "steering_io": Codec("steering_io", "SteeringController"),
        }
        self.got: dict[str, list] = {"tractor": [], "steering_io": []}

    def step(self, t):
        return []

    def receive(self, msg, t):
        # the LVDT timeout (5 ms) is far below this test's 20 ms period: only check checksums
        d = self.codecs[msg.channel].decode(msg, t)
        if d is not None:
            self.got[msg.channel].append(d)


def test_nodes_over_socketcan_both_buses():
    with (
        can.Bus(interface="socketcan", channel="vcan0") as a0,
        can.Bus(interface="socketcan", channel="vcan1") as a1,
        can.Bus(interface="socketcan", channel="vcan0") as b0,
        can.Bus(interface="socketcan", channel="vcan1") as b1,
    ):
        assert is_simulation_bus(a0)
        sc = Steering()
        th = threading.Thread(target=run_node, args=(sc, {"tractor": b0, "steering_io": b1}, 1.5))
        th.start()
        time.sleep(0.2)
        st = run_node(Nav(), {"tractor": a0, "steering_io": a1}, 0.6)
        th.join()
    assert st.counters["tx"] == 2 * st.steps
    assert len(sc.got["tractor"]) >= 10 and len(sc.got["steering_io"]) >= 10
    g = sc.got["tractor"][0]
    assert g.name == "GuidanceSystemCmd" and g.protected and g.sa == 0x1C and g.da == 0x13
    assert g.signals["Curvature"] == pytest.approx(-0.01)
    assert sc.got["steering_io"][0].signals["SpoolPosition"] == pytest.approx(1.5e-3)
    for c in sc.codecs.values():
        assert c.rejections["checksum"] == 0 and c.rejections["unknown_id"] == 0


@pytest.mark.skipif(shutil.which("candump") is None, reason="can-utils candump not installed")
def test_candump_lines_equal_ehpv_lines(tmp_path):
    out = tmp_path / "candump.log"
    with open(out, "w") as f:
        proc = subprocess.Popen(
            [shutil.which("candump"), "-L", "vcan0"], stdout=f, stderr=subprocess.DEVNULL
        )
    try:
        time.sleep(1.0)  # candump opens its socket
        frames = [
            can.Message(arbitration_id=0x0CF00400, data=bytes.fromhex("F07D859B0FFFFF85")),
            can.Message(arbitration_id=0x0CAD131C, data=bytes.fromhex("807DFDFFFFFFFFFF")),
            can.Message(arbitration_id=0x110, is_extended_id=False, data=bytes.fromhex("E803")),
        ]
        with can.Bus(interface="socketcan", channel="vcan0") as bus:
            for m in frames:
                bus.send(m)
            time.sleep(1.0)
    finally:
        proc.send_signal(signal.SIGINT)
        proc.wait(timeout=10)
    lines = [ln for ln in out.read_text().splitlines() if ln.strip()]
    assert len(lines) == 3, lines
    for line, m in zip(lines, frames, strict=True):
        assert re.fullmatch(r"\(\d{10}\.\d{6}\) vcan0 [0-9A-F]+#[0-9A-F]*", line), line
        ts = float(line[1:18])
        m.timestamp, m.channel = ts, "vcan0"
        assert candump_line(m) == line  # the ehpv writer prints exactly what candump prints
    back = list(read_log(out))
    assert [bytes(b.data) for b in back] == [bytes(m.data) for m in frames]
    os.remove(out)
