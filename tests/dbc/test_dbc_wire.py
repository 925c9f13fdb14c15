"""dbc.bus.wire: the hot-path socket I/O speaks exactly python-can's formats."""

import random
import socket
import time

import can
import msgpack
import pytest
from can.interfaces.udp_multicast.utils import pack_message, unpack_message

from dbc.bus.wire import CAN_FRAME, SocketcanWire, UdpWire, keep_on_host, wire_for
from tools.hil import buses as hil_buses


def _frames(rng, n=200):
    out = []
    for _ in range(n):
        ext = rng.random() < 0.5
        aid = rng.randrange(1 << 29) if ext else rng.randrange(1 << 11)
        data = bytearray(rng.randrange(256) for _ in range(rng.randrange(9)))
        out.append(
            can.Message(
                timestamp=rng.uniform(0, 2e9),
                arbitration_id=aid,
                is_extended_id=ext,
                data=data,
                channel="tractor",
            )
        )
    return out


@pytest.fixture
def udp_pair():
    specs = hil_buses.per_run_channels(hil_buses.bus_specs("udp_multicast"))
    spec = specs["tractor"]
    a, b = spec.open(), spec.open()
    yield a, b, spec
    a.shutdown()
    b.shutdown()


def test_udp_datagram_is_python_cans_map_for_every_frame(udp_pair):
    a, _, _ = udp_pair
    w = wire_for(a, "tractor")
    assert isinstance(w, UdpWire)
    for m in _frames(random.Random(1)):
        raw = w.pack(m, m.timestamp)
        assert msgpack.unpackb(raw) == msgpack.unpackb(pack_message(m))
        back = unpack_message(raw, check=True)
        assert back.equals(m, timestamp_delta=None, check_channel=True)


def test_udp_receive_parses_ours_and_python_cans_and_drops_its_own(udp_pair):
    a, b, _ = udp_pair
    wa, wb = wire_for(a, "tractor"), wire_for(b, "tractor")
    sent = _frames(random.Random(2), 40)
    for m in sent[:20]:
        wa.send(wa.pack(m, m.timestamp))
    for m in sent[20:]:
        a.send(m)  # python-can's own packing: another program on the bus
    time.sleep(0.05)
    got: list[can.Message] = []
    while wb.recv(got.append):
        pass
    assert len(got) == 40
    for g, m in zip(got, sent, strict=True):
        assert (g.arbitration_id, g.is_extended_id, bytes(g.data), g.dlc) == (
            m.arbitration_id,
            m.is_extended_id,
            bytes(m.data),
            m.dlc,
        )
        assert abs(g.timestamp - time.time()) < 5.0  # the kernel's reception stamp
    mine: list[can.Message] = []
    while wa.recv(mine.append):
        pass
    # its own 20 datagrams never reached it (dropped by the kernel's filter, or by their bytes
    # where there is none); python-can's 20, sent from the bus socket, are not "its own"
    assert len(mine) == 20
    assert [m.arbitration_id for m in mine] == [m.arbitration_id for m in sent[20:]]
    assert wa.own in (0, 20)


def test_an_ehpv_bus_and_a_plain_python_can_bus_hear_each_other(udp_pair):
    a, _, spec = udp_pair
    plain = can.Bus(interface="udp_multicast", channel=spec.channel, port=spec.port)
    try:
        m = can.Message(arbitration_id=0x123, data=b"\x01\x02", is_extended_id=False)
        a.send(m)
        got = plain.recv(timeout=1.0)
        assert got is not None and got.arbitration_id == 0x123
        plain.send(can.Message(arbitration_id=0x124, data=b"\x03", is_extended_id=False))
        got = a.recv(timeout=1.0)
        while got is not None and got.arbitration_id != 0x124:
            got = a.recv(timeout=1.0)
        assert got is not None and bytes(got.data) == b"\x03"
    finally:
        plain.shutdown()
    assert keep_on_host(a)  # idempotent on an already confined bus


def test_other_groups_on_the_same_port_are_not_heard():
    port = hil_buses.per_run_channels(hil_buses.bus_specs("udp_multicast"))["tractor"].port
    specs = {
        g: hil_buses.BusSpec("tractor", "udp_multicast", g, 250_000, {"port": port})
        for g in ("239.74.200.1", "239.74.200.2")
    }
    a, b = specs["239.74.200.1"].open(), specs["239.74.200.2"].open()
    try:
        a.send(can.Message(arbitration_id=0x55, data=b"", is_extended_id=False))
        assert b.recv(timeout=0.3) is None
    finally:
        a.shutdown()
        b.shutdown()


class _FakeSocketcanBus:
    def __init__(self, sock):
        self.socket = sock


def test_socketcan_frames_round_trip_as_struct_can_frame():
    left, right = socket.socketpair(socket.AF_UNIX, socket.SOCK_DGRAM)
    try:
        wl = SocketcanWire(_FakeSocketcanBus(left), "steering_io")
        wr = SocketcanWire(_FakeSocketcanBus(right), "steering_io")
        sent = _frames(random.Random(3), 30)
        for m in sent:
            raw = wl.pack(m, 0.0)
            cid, n, data = CAN_FRAME.unpack(raw)
            assert n == len(m.data) and data[:n] == bytes(m.data)
            assert bool(cid & 0x80000000) == m.is_extended_id
            wl.send(raw)
        got: list[can.Message] = []
        while wr.recv(got.append):
            pass
        assert [(g.arbitration_id, g.is_extended_id, bytes(g.data)) for g in got] == [
            (m.arbitration_id, m.is_extended_id, bytes(m.data)) for m in sent
        ]
    finally:
        left.close()
        right.close()


def test_other_interfaces_keep_python_can():
    bus = can.Bus(interface="virtual", channel="ehpv_wire_test")
    try:
        assert wire_for(bus, "tractor") is None
    finally:
        bus.shutdown()
