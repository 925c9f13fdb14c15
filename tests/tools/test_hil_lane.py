"""The 1 ms lane (tools.hil.lane, dbc.bus.shm_lane) against the runner's Python path.

Two plant nodes, each behind its own real-time runner on its own ``ehpv_shm`` channels, one with
the lane and one without, get the same frames in the same rings with the same stamps: the
firmware's ``SolenoidDrive`` every millisecond and ``CutoffCommand`` every ten (both the
lane's), and among them every kind of frame the lane must leave to the Python path (a bad CRC,
a repeated and a jumping counter, a silence beyond the timeout, a value out of range and not
available, a burst after a stall, a frame still in transmission at its step). Both are stepped
on the same simulated clock (a clock of the test's: the stamps never lie after "now").
Everything the node and the runner keep must be the same: the command log and the valve state,
the codec's rejections and end-to-end state, the period statistics' stamps, the counts, the
modelled wire.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from dbc import Codec
from tools.hil import buses as hil_buses
from tools.hil import nodes as hil_nodes
from tools.hil.realtime import RealtimeRunner

PERIOD = 1e-3
STEPS = 400
EPOCH = 1.8e9  # the runners' wall time of simulated 0 (fixed: both stamp alike)
WIRE = {"tractor": 250000, "steering_io": 1000000}


def _frames(codec: Codec) -> list[tuple[int, float, bytes]]:
    """(step, send time [simulated s], the frame's bytes) of the test's traffic, in order."""
    out = []
    for k in range(STEPS):
        t = k * PERIOD - 0.4e-3  # sent 0.4 ms before the step: its transmission ends before it
        if 200 <= k < 212:
            continue  # silence: 12 ms without a drive frame, beyond its 5 ms timeout
        if k in (300, 301, 302):
            t = 299 * PERIOD + 0.1e-3 * (k - 299)  # a burst: three in the step of 300
        if k == 330:
            t = k * PERIOD - 0.05e-3  # still in transmission at its step: the next one takes it
        drive = 0.4 * math.sin(k / 37.0)
        raw = {"Drive": 20000} if k == 120 else None  # beyond the range (and its CRC right)
        msg = codec.encode("SolenoidDrive", {"Drive": drive}, t, raw=raw)
        data = bytearray(msg.data)
        if k in (90, 100):
            data[3] ^= 0x5A  # a bad CRC
        if k == 150:
            codec._tx_counter["SolenoidDrive"] -= 1  # the next frame repeats this counter
        if k == 250:
            codec._tx_counter["SolenoidDrive"] += 5  # a jump beyond max_delta
        if k == 260:
            data = bytearray(codec.encode("SolenoidDrive", {"Drive": None}, t).data)  # n/a
        out.append((k, t, msg.arbitration_id, bytes(data)))
        if k == 100:  # behind the bad one, still in transmission at the step: the Python path
            # reads it with the bad one, and the lane goes on after it has arrived
            late = codec.encode("SolenoidDrive", {"Drive": drive}, k * PERIOD - 0.05e-3)
            out.append((k, k * PERIOD - 0.05e-3, late.arbitration_id, bytes(late.data)))
        if k % 10 == 5:
            cmd = codec.encode("CutoffCommand", {"CutoffOpen": k > 20, "OnOffSolenoid": 1}, t)
            out.append((k, t + 0.05e-3, cmd.arbitration_id, bytes(cmd.data)))
    return out


class _Clock:
    def __init__(self) -> None:
        self.now = 0.0

    def __call__(self) -> float:
        return self.now


def _run(use_lane: bool) -> dict:
    sc = hil_nodes.load_hil_scenario("paper_1400_021_left", STEPS * PERIOD + 0.1)
    node = hil_nodes.build_nodes(sc)["plant_node"]
    specs = hil_buses.per_run_channels(hil_buses.bus_specs("ehpv_shm"))
    buses = {n: s.open() for n, s in specs.items()}
    sender = specs["steering_io"].open()  # the firmware's end of the steering I/O bus
    clock = _Clock()
    runner = RealtimeRunner(
        node, buses, filter_own=True, budget_s=0.5e-3, wire_bitrates=WIRE, clock=clock,
        use_lane=use_lane,
    )  # fmt: skip
    try:
        runner.sort_buses()
        runner.periods.reserve(STEPS * PERIOD)
        runner._poll(0.0)  # the bus reads the senders' table once, as the run's warm-up does
        runner._t0 = 0.0
        runner._epoch = EPOCH
        lane = runner.start_lane()
        assert (lane is not None) == use_lane
        codec = Codec("steering_io", node="SteeringController")
        traffic = _frames(codec)
        i = 0
        for k in range(STEPS):
            t = k * PERIOD
            while i < len(traffic) and traffic[i][0] <= k:
                _, ts, fid, data = traffic[i]
                sender.write((fid, len(data), data), EPOCH + ts)
                i += 1
            clock.now = t + 0.2e-3  # the step's release, after every stamp written for it
            runner._poll(0.0)
            runner.hand_over(t)
            node.step(t)
        if lane is not None:
            lane.close()
        io = node._io
        return {
            "cmd_log": node.cmd_log,
            "valves": (node.drive, node.cutoff_open, node.onoff_on),
            "rejections": dict(io.rejections),
            "rx_state": [io.rx_state(n) for n in ("SolenoidDrive", "CutoffCommand")],
            "last_by_name": dict(io._last_by_name),
            "stamps": {n: v.tolist() for n, v in runner.periods.stamps.items()},
            "rx": runner.counters.get("rx"),
            "on_wire": {n: len(w) for n, w in runner._wire.items()},
            "last_end": {n: w._last_end for n, w in runner._wire.items()},
            "last_rx": dict(runner._last_rx),
            "trace": node.trace()["solenoid_drive"].tobytes(),
            "taken": lane.taken if lane is not None else 0,
            "fallbacks": lane.fallbacks if lane is not None else 0,
        }
    finally:
        sender.shutdown()
        for b in buses.values():
            b.shutdown()


@pytest.fixture(scope="module")
def both():
    return _run(True), _run(False)


def test_the_lane_took_most_frames_and_left_the_rest(both):
    lane, _ = both
    frames = sum(1 for k in range(STEPS) if not 200 <= k < 212) + STEPS // 10
    assert lane["taken"] >= 0.9 * frames, lane["taken"]
    assert lane["taken"] < frames  # the odd ones (and those right behind them): Python's
    assert lane["fallbacks"] >= 6  # at least each odd frame


@pytest.mark.parametrize(
    "key",
    ["cmd_log", "valves", "rejections", "rx_state", "last_by_name", "stamps", "rx", "on_wire",
     "last_end", "last_rx", "trace"],
)  # fmt: skip
def test_a_runner_with_the_lane_keeps_what_one_without_it_keeps(both, key):
    lane, python = both
    assert lane[key] == python[key]


def test_the_odd_frames_were_seen_and_counted(both):
    _, python = both
    rej = python["rejections"]
    for reason in ("checksum", "counter_repeat", "counter_jump", "timeout", "out_of_range"):
        assert rej.get(reason, 0) >= 1, (reason, rej)
    assert python["on_wire"] == {"tractor": 0, "steering_io": 0}
    assert np.isfinite(python["last_end"]["steering_io"])


def test_the_plant_warm_up_loads_the_kernel_the_lane_calls(both):
    """The plant's warm-up (before a run's shared start) loads the lane's kernel, for the
    argument types the lane passes: the run then compiles nothing (one signature, the same)."""
    import subprocess
    import sys
    from pathlib import Path

    from dbc.bus import shm_lane

    assert len(shm_lane.take.signatures) == 1  # this process's lane (both) used one
    code = (
        "from dbc.bus import shm_lane\n"
        "from tools.hil import run as hil\n"
        "from tools.hil.nodes import load_hil_scenario\n"
        "assert not shm_lane.take.signatures\n"
        "hil.warm_up_plant(load_hil_scenario('paper_1400_021_left', 1.0))\n"
        "print(shm_lane.take.signatures)\n"
    )
    repo = Path(__file__).resolve().parents[2]
    out = subprocess.run(
        [sys.executable, "-c", code], cwd=repo, capture_output=True, text=True, check=True
    )
    assert out.stdout.strip() == str(shm_lane.take.signatures)
