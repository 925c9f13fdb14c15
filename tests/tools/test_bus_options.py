"""log, replay and monitor take the HIL's bus options (interface, channel or group, port), so
they can join a run: on udp_multicast (a group and a port of the run's own) and on ehpv_shm (a
channel of the run's own, the host's default)."""

import threading
import time

import can
import pytest

from tools.cli import main
from tools.hil import buses as hil_buses

IFACES = pytest.mark.parametrize("iface", ["udp_multicast", "ehpv_shm"])


def _run_bus(iface: str):
    spec = hil_buses.per_run_channels(hil_buses.bus_specs(iface))["steering_io"]
    return spec, spec.open()


def _options(spec) -> list[str]:
    return ["--port", str(spec.port)] if spec.port is not None else []


@IFACES
def test_log_records_a_run_bus_given_its_group_and_port(tmp_path, iface):
    spec, bus = _run_bus(iface)
    out = tmp_path / "run.log"
    stop = threading.Event()

    def talk():
        while not stop.is_set():
            bus.send(can.Message(arbitration_id=0x120, data=b"\x01\x02", is_extended_id=False))
            time.sleep(0.01)

    th = threading.Thread(target=talk)
    th.start()
    try:
        argv = ["log", str(out), "-i", iface, "-c", spec.channel]
        rc = main([*argv, *_options(spec), "-d", "1.0"])
    finally:
        stop.set()
        th.join()
        bus.shutdown()
    assert rc == 0
    frames = list(can.LogReader(str(out)))
    assert len(frames) > 10 and all(f.arbitration_id == 0x120 for f in frames)


@IFACES
def test_replay_feeds_a_run_bus_given_its_group_and_port(tmp_path, iface):
    log = tmp_path / "in.log"
    log.write_text("".join(f"({1.0 + i * 0.001:.6f}) vcan1 120#0{i % 10}\n" for i in range(20)))
    spec, bus = _run_bus(iface)
    try:
        argv = ["replay", str(log), "-i", iface, "-c", spec.channel]
        assert main([*argv, *_options(spec), "--fast"]) == 0
        got = []
        while (m := bus.recv(timeout=0.5)) is not None:
            got.append(m)
    finally:
        bus.shutdown()
    assert len(got) == 20


def test_a_port_on_a_bus_without_ports_is_one_clear_error(capsys):
    assert main(["monitor", "-h"]) == 0
    assert "--tractor-port" in capsys.readouterr().out
    argv = ["monitor", "--interface", "virtual", "--tractor-port", "5000", "--duration", "0.2"]
    assert main(argv) == 2
    assert "only for udp_multicast" in capsys.readouterr().err
    assert main(["log", "x.log", "-i", "virtual", "-c", "a", "--port", "5000", "-d", "0.1"]) == 2
