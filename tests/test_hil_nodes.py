"""Real-time HIL on the host over udp_multicast: two processes, JSON figures, safe stop."""

import json
import os
import signal
import subprocess
import sys
import time

import can
import pytest

from dbc import Codec, load_database
from dbc.errors import ConfigError
from tools import hil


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
    specs = hil.bus_specs(config=cfg)
    assert (specs["tractor"].interface, specs["tractor"].channel) == ("pcan", "PCAN_USBBUS1")
    assert specs["tractor"].bitrate == 250_000
    assert (specs["steering_io"].interface, specs["steering_io"].bitrate) == ("kvaser", 500_000)
    over = hil.bus_specs("gs_usb", {"tractor": "7", "steering_io": "8"}, {}, cfg)
    assert over["tractor"].interface == "gs_usb" and over["steering_io"].channel == "8"


def test_vehicle_buses_are_listen_only_unless_allowed():
    specs = hil.bus_specs("socketcan", {"tractor": "can0", "steering_io": "vcan1"})
    tx = hil.transmit_policy(specs, allow_transmit=False)
    assert tx == {"tractor": False, "steering_io": True}
    note = hil.listen_only_notice(specs, tx)
    assert "listening only" in note and "can0" in note and "--allow-transmit" in note
    assert hil.transmit_policy(specs, allow_transmit=True) == {"tractor": True, "steering_io": True}
    sim = hil.bus_specs("udp_multicast")
    assert hil.listen_only_notice(sim, hil.transmit_policy(sim, False)) is None


def test_bad_config_is_one_clear_error(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[tractr]\nchannel = 1\n")
    with pytest.raises(ConfigError, match="tractr"):
        hil.bus_specs(config=bad)
    with pytest.raises(ConfigError, match="needs a channel"):
        hil.bus_specs("pcan")
    with pytest.raises(ConfigError, match="not found"):
        hil.bus_specs(config=tmp_path / "none.toml")


def test_hil_run_two_processes_json(tmp_path):
    specs = hil.bus_specs(config=_udp_config(tmp_path, _port()))
    doc = hil.run_hil("paper_1400_021_left", specs, duration=1.0, time_scale=1.0)
    assert set(doc) >= {"lateness_ms", "overruns", "drift_ms", "period_dev_pct_p99", "result"}
    assert set(doc["lateness_ms"]) == {"p50", "p99", "max"}
    assert doc["nodes"]["plant"]["steps"] > 100 and doc["nodes"]["firmware"]["steps"] > 100
    # frames crossed both ways: the plant heard the firmware and the firmware the plant
    assert "SolenoidDrive" in doc["period_dev_pct_p99"]
    assert "LVDT" in doc["period_dev_pct_p99"]
    assert doc["result"]["samples"] > 100
    json.dumps(doc)


def test_sigterm_puts_the_firmware_in_the_safe_state_and_keeps_the_log(tmp_path):
    cfg = _udp_config(tmp_path, _port())
    log = tmp_path / "fw.log"
    stats = tmp_path / "fw.json"
    proc = subprocess.Popen(
        [
            *(sys.executable, "-m", "tools", "hil", "firmware", "--config", str(cfg)),
            *("--duration", "60", "--log", str(log), "--stats", str(stats)),
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        end = time.monotonic() + 60
        while time.monotonic() < end and (not log.exists() or log.stat().st_size < 2000):
            time.sleep(0.2)
        time.sleep(0.5)
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0, err
    rep = json.loads(stats.read_text())
    assert rep["stopped_by"] == "SIGTERM"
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
