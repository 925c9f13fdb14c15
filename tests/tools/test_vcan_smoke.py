"""SocketCAN smoke test: frames cross between two python-can buses on vcan0 and vcan1."""

import can
import pytest

pytestmark = pytest.mark.vcan


@pytest.mark.parametrize("channel", ["vcan0", "vcan1"])
def test_frames_cross_between_two_buses(channel):
    with (
        can.Bus(interface="socketcan", channel=channel) as tx,
        can.Bus(interface="socketcan", channel=channel) as rx,
    ):
        for i in range(50):
            tx.send(can.Message(arbitration_id=0x0CF00400, is_extended_id=True, data=[i] * 8))
        got = [rx.recv(timeout=2.0) for _ in range(50)]
    assert all(m is not None for m in got)
    assert [m.data[0] for m in got] == list(range(50))
