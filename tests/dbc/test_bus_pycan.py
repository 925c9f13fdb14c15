"""The real-time executor runs the same nodes on any python-can bus; it sends only where asked."""

from __future__ import annotations

import threading
import time

import can

from dbc import Codec
from dbc.bus.pycan import is_simulation_bus
from tests.helpers import run_node
from tools.hil.realtime import RealtimeRunner


class Nav:
    name, period = "nav", 0.01

    def __init__(self):
        self.codec = Codec("tractor", "NavigationController")

    def step(self, t):
        return [self.codec.encode("GuidanceSystemCmd", {"Curvature": 0.002}, t)]

    def receive(self, msg, t):
        pass


class Steering:
    name, period = "sc", 0.01

    def __init__(self):
        self.codec = Codec("tractor", "SteeringController")
        self.got = []
        self.started = threading.Event()

    def step(self, t):
        self.started.set()
        return []

    def receive(self, msg, t):
        d = self.codec.decode(msg, t)
        if d is not None:
            self.got.append((msg.channel, d.signals["Curvature"]))


def test_two_nodes_on_python_can_virtual_bus():
    ch = "ehpv_test_pycan"
    with (
        can.Bus(interface="virtual", channel=ch) as b1,
        can.Bus(interface="virtual", channel=ch) as b2,
    ):
        assert is_simulation_bus(b1)
        sc = Steering()
        # Both runners built before either runs, and the sender started once the receiver's
        # loop runs: building a runner (both DBCs for its period statistics) and the full
        # collection a runner makes before its loop (gc.collect, 110 ms in a CI run) hold the
        # GIL, and in one process they stopped the other thread's loop (11 of 26 steps
        # skipped). In a HIL each node has a process of its own.
        steer = RealtimeRunner(sc, {"tractor": b2})
        nav = RealtimeRunner(Nav(), {"tractor": b1})
        th = threading.Thread(target=steer.run, args=(1.0,))
        th.start()
        assert sc.started.wait(10.0)
        stats = nav.run(0.25)
        th.join()
    # 26 releases in 0.25 s; a late one is skipped (counted), never made up in a burst
    assert stats.steps + stats.skipped == 26 and stats.steps >= 20
    assert stats.counters["tx"] == stats.steps  # one frame a step
    # every frame crossed (the receiver runs on after the sender), on the bus it was sent on
    assert len(sc.got) == stats.counters["tx"] and all(c == "tractor" for c, _ in sc.got)
    assert abs(sc.got[0][1] - 0.002) < 1e-9
    assert not sc.codec.rejections


class FakeVehicleBus(can.BusABC):
    """Stands for a real adapter: not a simulation bus."""

    def __init__(self):
        self.sent = []
        self.channel_info = "pcan:PCAN_USBBUS1"
        super().__init__(channel="PCAN_USBBUS1")

    def send(self, msg, timeout=None):
        self.sent.append(msg)

    def _recv_internal(self, timeout):
        time.sleep(min(timeout or 0.01, 0.01))
        return None, False


def test_listen_only_on_a_vehicle_bus_unless_allowed():
    bus = FakeVehicleBus()
    assert not is_simulation_bus(bus)
    st = run_node(Nav(), {"tractor": bus}, 0.05)
    assert st.counters["tx_suppressed"] == st.steps and not bus.sent
    st = run_node(Nav(), {"tractor": bus}, 0.05, transmit={"tractor": True})
    assert len(bus.sent) == st.steps
    bus.shutdown()
