"""Logging and replay: candump -L exact lines, .blf/.asc/.log/.csv/.mf4 round trips, replay."""

from __future__ import annotations

import json
import shutil
import subprocess
import threading

import can
import pytest

from dbc import Codec
from dbc.bus.virtual_time import VirtualTimeBus, VirtualTimeExecutor
from dbc.errors import ConfigError, DataError
from tools.cli import main
from tools.commands.replay import replay_cmd
from tools.data.can_log import (
    candump_line,
    open_writer,
    read_log,
    record,
    replay_into,
    replay_to_bus,
    write_log,
)

EEC1 = can.Message(
    timestamp=1700000000.123456,
    arbitration_id=0x0CF00400,
    data=bytes.fromhex("F07D859B0FFFFF85"),
    channel="vcan0",
)


def test_candump_exact_line_and_identical_read_back(tmp_path):
    assert candump_line(EEC1) == "(1700000000.123456) vcan0 0CF00400#F07D859B0FFFFF85"
    std = can.Message(timestamp=0.5, arbitration_id=0x110, is_extended_id=False, data=b"\x01\x02")
    assert candump_line(std) == "(0000000000.500000) vcan0 110#0102"
    rtr = can.Message(timestamp=1.0, arbitration_id=0x123, is_extended_id=False, dlc=8,
                      is_remote_frame=True, channel="can1")  # fmt: skip
    assert candump_line(rtr) == "(0000000001.000000) can1 123#R8"
    first = tmp_path / "a.log"
    write_log(first, [EEC1, std, rtr])
    text = first.read_text()
    assert text.splitlines()[0] == "(1700000000.123456) vcan0 0CF00400#F07D859B0FFFFF85"
    back = list(read_log(first))
    assert back[0].arbitration_id == 0x0CF00400 and back[0].is_extended_id
    assert bytes(back[0].data) == bytes(EEC1.data) and back[0].timestamp == EEC1.timestamp
    assert back[2].is_remote_frame and back[2].dlc == 8
    second = tmp_path / "b.log"
    write_log(second, back)
    assert second.read_text() == text


def _virtual_traffic():
    """Half a second of sensor frames on two buses, logged by a bus listener."""
    t_codec = Codec("tractor")
    io_codec = Codec("steering_io", "SteeringController")

    class Sensors:
        name, period = "sensors", 0.01

        def step(self, t):
            return [
                t_codec.encode("WheelAngleLeft", {"WheelAngle": 0.1 * t}, t),
                t_codec.encode("EEC1", {"EngineSpeed": 150.0}, t),
                io_codec.encode("CutoffCommand", {"CutoffOpen": 1, "OnOffSolenoid": 1}, t),
            ]

        def receive(self, msg, t):
            pass

    seen: list[can.Message] = []

    class Sink:
        name, period = "sink", 1.0

        def step(self, t):
            return []

        def receive(self, msg, t):
            seen.append(msg)

    buses = [VirtualTimeBus("tractor", 250_000), VirtualTimeBus("steering_io", 1_000_000)]
    ex = VirtualTimeExecutor([Sensors(), Sink()], buses)
    return ex, seen


def test_node_log_keeps_which_frames_were_sent(tmp_path):
    # a node's own log holds frames both ways; candump -L has no direction, so the node log
    # marks each line R/T as python-can does, and both readers take the mark back
    rx = can.Message(timestamp=1.0, arbitration_id=0x0CF00400, data=b"\x01", channel="vcan0")
    tx = can.Message(timestamp=1.001, arbitration_id=0x120, is_extended_id=False,
                     data=b"\x02\x03", channel="vcan1", is_rx=False)  # fmt: skip
    path = tmp_path / "node.log"
    w = open_writer(path, direction=True)
    for m in (rx, tx):
        w.on_message_received(m)
    w.stop()
    assert path.read_text().splitlines() == [
        "(0000000001.000000) vcan0 0CF00400#01 R",
        "(0000000001.001000) vcan1 120#0203 T",
    ]
    for back in (list(can.LogReader(str(path))), list(read_log(path))):
        assert [m.is_rx for m in back] == [True, False]
        assert [bytes(m.data) for m in back] == [b"\x01", b"\x02\x03"]
    # a bus recording stays can-utils' exact line, read back as received
    plain = tmp_path / "bus.log"
    w = open_writer(plain)
    w.on_message_received(tx)
    w.stop()
    assert plain.read_text() == "(0000000001.001000) vcan1 120#0203\n"
    assert [m.is_rx for m in read_log(plain)] == [True]


@pytest.mark.parametrize("suffix", [".blf", ".asc", ".log", ".csv", ".mf4"])
def test_virtual_run_log_round_trip(tmp_path, suffix):
    ex, seen = _virtual_traffic()
    path = tmp_path / f"run{suffix}"
    writer = open_writer(path)
    ex.add_listener("tractor", writer)
    ex.add_listener("steering_io", writer)
    ex.run(0.5)
    writer.stop()
    back = list(read_log(path))
    assert len(back) == len(seen) == 150
    t0, b0 = seen[0].timestamp, back[0].timestamp
    for a, b in zip(seen, back, strict=True):
        assert b.arbitration_id == a.arbitration_id and b.is_extended_id == a.is_extended_id
        assert bytes(b.data) == bytes(a.data)
        assert (b.timestamp - b0) == pytest.approx(a.timestamp - t0, abs=2e-6)
        if suffix != ".csv":  # CSV has no channel column
            assert b.channel == a.channel
    # the e2e state survives the log: every protected frame decodes again
    rx_t, rx_io = Codec("tractor"), Codec("steering_io")
    for b in back:
        codec = rx_io if not b.is_extended_id else rx_t
        assert codec.decode(b, b.timestamp - b0) is not None
    assert not rx_t.rejections and not rx_io.rejections


def _tractor_log(path):
    """0.2 s of the virtual traffic's tractor bus, written to the log ``path``."""
    ex, _ = _virtual_traffic()
    writer = open_writer(path)
    ex.add_listener("tractor", writer)
    ex.run(0.2)
    writer.stop()
    return path


def test_replay_into_node_and_cli_decode(tmp_path, capsys):
    path = _tractor_log(tmp_path / "run.log")

    class Firmware:
        name, period = "fw", 0.05

        def __init__(self):
            self.codec = Codec("tractor", "SteeringController")
            self.steps = []

        def step(self, t):
            self.steps.append(t)
            return [self.codec.encode("CutoffState", {}, t)]

        def receive(self, msg, t):
            self.codec.decode(msg, t)

    fw = Firmware()
    out = replay_into(fw, read_log(path))
    assert fw.steps == pytest.approx([0.0, 0.05, 0.1, 0.15]) and len(out) == 4
    assert fw.codec.age("EEC1", 0.2) < 0.011 and not fw.codec.rejections
    assert main(["replay", str(path), "--decode", "tractor"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["frames"] == 40 and summary["decoded"] == {"EEC1": 20, "WheelAngleLeft": 20}
    assert summary["rejections"] == {}


def test_record_and_replay_on_python_can_virtual_bus(tmp_path):
    ch = "ehpv_test_log"
    msgs = [
        can.Message(timestamp=100 + i * 0.002, arbitration_id=0x100 + i, is_extended_id=False,
                    data=bytes([i]))
        for i in range(20)
    ]  # fmt: skip
    path = tmp_path / "rec.blf"
    with (
        can.Bus(interface="virtual", channel=ch) as rx,
        can.Bus(interface="virtual", channel=ch) as tx,
    ):
        th = threading.Thread(target=lambda: replay_to_bus(msgs, tx, realtime=True))
        th.start()
        n = record(rx, path, duration=0.5, max_frames=20, channel="tractor")
        th.join()
    assert n == 20
    back = list(read_log(path))
    assert [m.arbitration_id for m in back] == [m.arbitration_id for m in msgs]
    assert back[-1].timestamp - back[0].timestamp == pytest.approx(0.038, abs=0.03)
    assert all(m.channel == "tractor" for m in back)


def test_bad_paths_are_user_errors(tmp_path):
    with pytest.raises(ConfigError, match="suffix"):
        open_writer(tmp_path / "x.txt")
    with pytest.raises(DataError, match="not found"):
        list(read_log(tmp_path / "missing.blf"))
    bad = tmp_path / "bad.blf"
    bad.write_bytes(b"not a blf file at all" * 10)
    with pytest.raises(DataError):
        list(read_log(bad))
    assert replay_cmd.name == "replay"
    assert main(["replay", str(tmp_path / "missing.log"), "--decode", "tractor"]) == 2


@pytest.mark.skipif(shutil.which("log2long") is None, reason="can-utils not installed")
def test_can_utils_parses_the_ehpv_log(tmp_path):
    """can-utils' own parser (log2long) reads every line ehpv writes."""
    ex, seen = _virtual_traffic()
    path = tmp_path / "run.log"
    writer = open_writer(path)
    ex.add_listener("tractor", writer)
    ex.add_listener("steering_io", writer)
    ex.run(0.05)
    writer.stop()
    with open(path) as f:
        out = subprocess.run(
            [shutil.which("log2long")], stdin=f, capture_output=True, text=True, check=True
        ).stdout.splitlines()
    assert len(out) == len(seen) == 15
    for line, m in zip(out, seen, strict=True):
        fields = line.split()
        assert fields[1] == m.channel and int(fields[2], 16) == m.arbitration_id
        assert fields[3] == f"[{m.dlc}]"
        assert bytes.fromhex("".join(fields[4 : 4 + m.dlc])) == bytes(m.data)


def test_cli_replay_into_node(tmp_path, capsys):
    path = _tractor_log(tmp_path / "in.log")
    out = tmp_path / "out.blf"
    spec = "tests.helpers:EchoNode"
    assert main(["replay", str(path), "--node", spec, "--fast", "--out", str(out)]) == 0
    # steps at 0, 50, 100, 150 ms in the 0.2 s log, then 0.1 s on: 200, 250 ms
    assert json.loads(capsys.readouterr().out)["frames_out"] == 6
    assert [m.arbitration_id for m in read_log(out)] == [0x0CFF308A] * 6
    assert main(["replay", str(path), "--node", "no_such_module:X"]) == 2
