"""ehpv monitor: PGN-aware decoding, rates, last values, rejections per message."""

import json
import threading
import time

import can

from dbc import Codec, load_database
from tools.cli import main
from tools.hil.monitor import BusMonitor, monitor_buses


def test_decodes_by_pgn_whatever_the_source_address():
    mon = BusMonitor(["tractor", "steering_io"])
    tr = Codec(load_database("tractor"), node=None)
    for k in range(50):
        m = tr.encode("EEC1", {"EngineSpeed": 146.6}, k * 0.01)
        mon.feed("tractor", m, k * 0.01)
    other = tr.encode("EEC1", {"EngineSpeed": 146.6}, 0.5)
    other.arbitration_id = (other.arbitration_id & ~0xFF) | 0x01  # a second engine ECU
    mon.feed("tractor", other, 0.5)
    s = mon.summary()["messages"]["EEC1"]
    assert s["count"] == 51 and s["pgn"] == "0xF004"
    assert s["sources"] == ["0x00", "0x01"]
    assert abs(s["last"]["EngineSpeed"] - 146.6) < 0.02  # rad/s, one DBC step


def test_rejections_are_charged_to_their_message_and_unknown_ids_counted():
    mon = BusMonitor(["steering_io"])
    io = Codec(load_database("steering_io"), node="ValveIO")
    for k in range(10):
        mon.feed("steering_io", io.encode("LVDT", {"SpoolPosition": 0.001}, k * 1e-3), k * 1e-3)
    bad = io.encode("LVDT", {"SpoolPosition": 0.001}, 0.011)
    bad.data[0] ^= 0x40  # checksum no longer matches
    mon.feed("steering_io", bad, 0.011)
    mon.feed("steering_io", can.Message(arbitration_id=0x7AB, is_extended_id=False, data=b"1"))
    s = mon.summary()
    assert s["messages"]["LVDT"]["count"] == 11
    assert s["messages"]["LVDT"]["rejections"] == {"checksum": 1}
    assert s["unknown"]["steering_io"] == {"0x7AB": 1}


def test_live_rate_over_a_virtual_bus():
    tr = Codec(load_database("tractor"), node=None)
    with (
        can.Bus(interface="virtual", channel="mon-rate") as rx,
        can.Bus(interface="virtual", channel="mon-rate") as tx,
    ):

        def send():
            for k in range(40):
                tx.send(tr.encode("VDC2", {"SteeringWheelAngle": 0.1}, k * 0.01))
                time.sleep(0.01)

        th = threading.Thread(target=send)
        th.start()
        mon = monitor_buses({"tractor": rx}, 0.6, interval=0.2)
        th.join()
    v = mon.summary()["messages"]["VDC2"]
    assert v["count"] == 40
    assert 30 < v["mean_rate_hz"] < 110
    assert abs(v["last"]["SteeringWheelAngle"] - 0.1) < 0.002


def test_cli_json_summary(capsys):
    rc = main(["monitor", "--interface", "virtual", "--duration", "0.2", "--json"])
    assert rc == 0
    doc = json.loads(capsys.readouterr().out)
    assert set(doc) >= {"elapsed_s", "frames", "messages", "unknown", "rejections"}


def test_cli_bad_duration_is_one_line(capsys):
    assert main(["monitor", "--interface", "virtual", "--duration", "-1"]) == 2
    assert "duration" in capsys.readouterr().err
