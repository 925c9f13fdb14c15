"""Real-time HIL on the host over udp_multicast: two processes, JSON figures, safe stop."""

import json
import os
import signal
import subprocess
import sys
import time

import can
import numpy as np
import pytest

from dbc import Codec, load_database
from dbc.errors import ConfigError, DataError
from plant.can_node import TRACE_CHANNELS
from tools.hil import buses as hil_buses
from tools.hil import nodes as hil_nodes
from tools.hil import run as hil


def _udp_config(tmp_path, base_port):
    cfg = tmp_path / "buses.toml"
    cfg.write_text(
        'interface = "udp_multicast"\n'
        f'[tractor]\nchannel = "239.74.163.{base_port % 200 + 10}"\nport = {base_port}\n'
        f'[steering_io]\nchannel = "239.74.163.{base_port % 200 + 11}"\nport = {base_port + 1}\n'
    )
    return cfg


def _port():
    return 46000 + (os.getpid() * 7 + int(time.time() * 1000)) % 3000 * 2


def test_config_file_and_options_choose_each_bus(tmp_path):
    cfg = tmp_path / "hw.toml"
    cfg.write_text(
        'interface = "pcan"\n[tractor]\nchannel = "PCAN_USBBUS1"\n'
        '[steering_io]\ninterface = "kvaser"\nchannel = "0"\nbitrate = 500000\n'
    )
    specs = hil_buses.bus_specs(config=cfg)
    assert (specs["tractor"].interface, specs["tractor"].channel) == ("pcan", "PCAN_USBBUS1")
    assert specs["tractor"].bitrate == 250_000
    assert (specs["steering_io"].interface, specs["steering_io"].bitrate) == ("kvaser", 500_000)
    over = hil_buses.bus_specs("gs_usb", {"tractor": "7", "steering_io": "8"}, {}, cfg)
    assert over["tractor"].interface == "gs_usb" and over["steering_io"].channel == "8"


def test_vehicle_buses_are_listen_only_unless_allowed():
    specs = hil_buses.bus_specs("socketcan", {"tractor": "can0", "steering_io": "vcan1"})
    tx = hil_buses.transmit_policy(specs, allow_transmit=False)
    assert tx == {"tractor": False, "steering_io": True}
    note = hil_buses.listen_only_notice(specs, tx)
    assert "listening only" in note and "can0" in note and "--allow-transmit" in note
    assert hil_buses.transmit_policy(specs, allow_transmit=True) == {
        "tractor": True,
        "steering_io": True,
    }
    sim = hil_buses.bus_specs("udp_multicast")
    assert hil_buses.listen_only_notice(sim, hil_buses.transmit_policy(sim, False)) is None


def test_bad_config_is_one_clear_error(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[tractr]\nchannel = 1\n")
    with pytest.raises(ConfigError, match="tractr"):
        hil_buses.bus_specs(config=bad)
    with pytest.raises(ConfigError, match="needs a channel"):
        hil_buses.bus_specs("pcan")
    with pytest.raises(ConfigError, match="not found"):
        hil_buses.bus_specs(config=tmp_path / "none.toml")


def test_hil_run_two_processes_json(tmp_path):
    specs = hil_buses.bus_specs(config=_udp_config(tmp_path, _port()))
    logs, lines = tmp_path / "logs", tmp_path / "timelines"  # folders hil run makes
    trace = tmp_path / "run.npz"
    run = {"duration": 1.0, "time_scale": 1.0, "log_dir": logs, "timeline_dir": lines}
    doc = hil.run_hil("paper_1400_021_left", specs, **run, trace_path=trace)
    # the logs and timelines by the output policy: in place, complete, no temporary left
    assert sorted(p.name for p in logs.iterdir()) == ["firmware.log", "plant.log"]
    assert sorted(p.name for p in lines.iterdir()) == ["firmware.npz", "plant.npz"]
    assert len(list(can.LogReader(str(logs / "plant.log")))) > 100
    assert "timeline" in np.load(lines / "plant.npz")
    with pytest.raises(DataError, match=r"plant\.log: exists"):  # a second run: refused
        hil.run_hil("paper_1400_021_left", specs, **run)
    assert set(doc) >= {"lateness_ms", "overruns", "drift_ms", "period_dev_pct_p99", "result"}
    assert set(doc["lateness_ms"]) == {"p50", "p99", "max"}
    assert doc["nodes"]["plant"]["steps"] > 100 and doc["nodes"]["firmware"]["steps"] > 100
    # frames crossed both ways: the plant heard the firmware and the firmware the plant
    assert "SolenoidDrive" in doc["period_dev_pct_p99"]
    assert "LVDT" in doc["period_dev_pct_p99"]
    assert doc["result"]["samples"] > 100
    # the plant's trace, the one the result is computed from
    tr = np.load(trace)
    assert set(tr.files) == set(TRACE_CHANNELS) and tr["t"].size == doc["result"]["samples"]
    assert round(float(tr["hydraulic_power"].max()), 3) == doc["result"]["max_power_w"]
    with pytest.raises(DataError, match=r"run\.npz: exists"):
        hil.run_hil("paper_1400_021_left", specs, duration=1.0, time_scale=1.0, trace_path=trace)
    json.dumps(doc)


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT], ids=["SIGTERM", "SIGINT"])
def test_a_stop_signal_puts_the_firmware_in_the_safe_state_and_keeps_the_log(tmp_path, sig):
    cfg = _udp_config(tmp_path, _port())
    log = tmp_path / "fw.log"
    stats = tmp_path / "fw.json"
    proc = subprocess.Popen(
        [
            *(sys.executable, "-m", "tools", "hil", "firmware", "--config", str(cfg)),
            *("--duration", "60", "--log", str(log), "--stats", str(stats)),
            "--ignore-preflight",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )

    def recorded():  # the log is written to a temporary file beside it until the run ends
        return sum(p.stat().st_size for p in tmp_path.glob(".fw.*.log"))

    try:
        end = time.monotonic() + 60
        while time.monotonic() < end and recorded() < 2000:
            time.sleep(0.2)
        time.sleep(0.5)
        proc.send_signal(sig)
        _, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0, err
    assert not list(tmp_path.glob(".fw.*")), "the log's temporary file was left behind"
    rep = json.loads(stats.read_text())
    assert rep["stopped_by"] == sig.name
    assert rep["firmware"]["safe_events"][-1][1] == "shutdown"
    frames = list(can.LogReader(str(log)))  # the log parses to its last line
    io = Codec(load_database("steering_io"), node=None)
    tail = [d for d in (io.decode(f, 0.0) for f in frames[-8:] if not f.is_extended_id) if d]
    cut = [d for d in tail if d.name == "CutoffCommand"]
    drive = [d for d in tail if d.name == "SolenoidDrive"]
    assert cut and cut[-1]["CutoffOpen"] == 0 and cut[-1]["OnOffSolenoid"] == 0
    assert drive and drive[-1]["Drive"] == 0.0
    tr = Codec(load_database("tractor"), node=None)
    names = [d.name for d in (tr.decode(f, 0.0) for f in frames[-8:] if f.is_extended_id) if d]
    assert "SteeringControllerStatus" in names


class _Sensors:
    """Sends LVDT (steering I/O) and WheelAngleLeft (tractor) every step; records faults."""

    name = "plant"
    period = 1e-3

    def __init__(self):
        self.io = Codec(load_database("steering_io"), node=None)
        self.tr = Codec(load_database("tractor"), node=None)
        self.faults = []

    def set_fault(self, kind, active, **args):
        self.faults.append((kind, active, args))

    def step(self, t):
        return [
            self.io.encode("LVDT", {"SpoolPosition": 0.001, "LvdtFault": 0}, t),
            self.tr.encode("WheelAngleLeft", {"WheelAngle": 0.1, "SensorStatus": 0}, t),
        ]

    def receive(self, msg, t):
        pass


def _scenario(name):
    return hil_nodes.load_hil_scenario(name, None)


def test_bus_faults_act_on_the_frames_a_node_sends():
    sc = _scenario("fault_lvdt_timeout")  # LVDT frames dropped from 1.5 s on
    node = _Sensors()
    actions, wire = hil.realtime_faults(sc, "plant", node)
    inj = hil.FaultInjectingNode(node, actions, wire)
    before = inj.step(1.499)
    after = inj.step(1.5)
    assert [m.arbitration_id for m in before] == [0x110, before[1].arbitration_id]
    assert len(after) == 1 and after[0].is_extended_id  # only the wheel angle is left
    assert inj.injected["dropped"] == 1
    sc = _scenario("fault_e2e_checksum")
    node = _Sensors()
    inj = hil.FaultInjectingNode(node, *hil.realtime_faults(sc, "plant", node))
    tr = Codec(load_database("tractor"), node=None)
    at = sc.faults[0].at_s
    ok = [tr.decode(m, at - 0.01) for m in inj.step(at - 0.01) if m.is_extended_id]
    bad = [tr.decode(m, at) for m in inj.step(at) if m.is_extended_id]
    assert ok[0] is not None and bad == [None] and tr.rejections["checksum"] == 1


def test_plant_faults_switch_at_their_simulated_time_and_firmware_faults_stay_in_the_firmware():
    sc = _scenario("fault_lvdt_out_of_range")
    node = _Sensors()
    inj = hil.FaultInjectingNode(node, *hil.realtime_faults(sc, "plant", node))
    inj.step(sc.faults[0].at_s - 0.001)
    assert node.faults == []
    inj.step(sc.faults[0].at_s)
    assert node.faults == [("lvdt_out_of_range", True, {"value_mm": 6.0})]
    # the plant's faults are the plant's: the firmware process gets no action for them
    assert hil.realtime_faults(sc, "firmware", node) == ([], [])


def test_a_fault_the_realtime_nodes_cannot_stage_is_refused(tmp_path):
    specs = hil_buses.bus_specs(config=_udp_config(tmp_path, _port()))
    with pytest.raises(ConfigError, match=r"rx_overflow.*virtual time"):
        hil.run_hil("fault_rx_overflow", specs, duration=None, time_scale=1.0)


def test_hil_run_injects_the_firmware_watchdog_fault(tmp_path):
    specs = hil_buses.bus_specs(config=_udp_config(tmp_path, _port()))
    doc = hil.run_hil("fault_watchdog", specs, duration=2.0, time_scale=1.0)
    fw = doc["result"]["firmware"]
    assert doc["faults"]["firmware"]["scheduled"][0]["kind"] == "watchdog"
    faults = [h for h in fw["history"] if h[2] == "FAULT"]
    assert faults, fw["history"]
    if faults[0][0] >= 1.5:  # no earlier fault (a machine too busy to keep time can cause one)
        assert faults[0][3] == "WATCHDOG", fw["history"]


def test_the_plant_schedule_stays_on_the_time_grid_after_a_skipped_step():
    from plant.can_node import PlantNode

    sc = _scenario("paper_1400_021_left")
    plant = hil_nodes.build_nodes(sc)["plant_node"]
    assert isinstance(plant, PlantNode)
    node = plant
    tr = Codec(load_database("tractor"), node=None)

    def names(t):
        return {d.name for d in (tr.decode(m, t) for m in node.step(t) if m.is_extended_id) if d}

    sent = {}
    for k in (0, 1, 2, 3, 4, 5, 7, 8, 9, 10, 11):  # the step at 6 ms is skipped
        sent[k] = names(k * 1e-3)
    # the wheel angles keep their 10 ms slots (left at k % 10 == 1): not shifted by the skip
    assert "WheelAngleLeft" in sent[1] and "WheelAngleLeft" in sent[11]
    assert "EEC1" in sent[8] and node.realigned == 1
