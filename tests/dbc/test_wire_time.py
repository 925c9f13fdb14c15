"""dbc.bus.wire_time: a transmission-free interface's frames received at the end of their
transmission on the CAN bus it stands for (length in bits at the bitrate), in order."""

import can
import pytest

from dbc.bus.virtual_time import frame_bits_worst
from dbc.bus.wire_time import WireTime
from dbc.errors import ConfigError


def _frame(aid: int, ext: bool = False, n: int = 8) -> can.Message:
    return can.Message(arbitration_id=aid, is_extended_id=ext, data=bytes(n))


def test_a_frame_arrives_at_the_end_of_its_transmission_and_not_before():
    w = WireTime(250_000)
    m = _frame(0x18FE6E00, ext=True)
    one = frame_bits_worst(8, True) / 250_000  # 160 bits: 0.64 ms
    assert w.sent(m, 1.0) == pytest.approx(1.0 + one)
    assert w.arrived(1.0 + one - 1e-9) == [] and len(w) == 1
    ((t, got),) = w.arrived(2.0)
    assert got is m and t == pytest.approx(1.0 + one) and len(w) == 0


def test_its_length_is_the_virtual_time_bus_s_by_dlc_and_id_length():
    w = WireTime(1_000_000)
    for i, (ext, n) in enumerate(((False, 0), (False, 8), (True, 3), (True, 8))):
        t = float(i)  # each on an idle bus
        assert w.sent(_frame(0x10, ext, n), t) - t == pytest.approx(frame_bits_worst(n, ext) / 1e6)


def test_a_bus_delivers_in_order_a_short_frame_waits_for_a_long_one_before_it():
    w = WireTime(250_000)
    long_end = w.sent(_frame(0x18FE6E00, ext=True), 0.0)
    short_end = w.sent(_frame(0x10, n=0), 1e-5)  # would end first: it follows the long one
    assert short_end == long_end
    assert [m.arbitration_id for _, m in w.arrived(1.0)] == [0x18FE6E00, 0x10]


def test_a_flood_does_not_pile_up():
    # a thousand frames sent within 1 ms: each still arrives within one frame time of its
    # sending (the load of the bus is not modelled: module docstring)
    w = WireTime(250_000)
    one = frame_bits_worst(8, True) / 250_000
    ends = [w.sent(_frame(0x18FE6E00 + i, ext=True), i * 1e-6) for i in range(1000)]
    assert max(e - i * 1e-6 for i, e in enumerate(ends)) <= one + 1e-12


def test_bad_bitrate_is_a_config_error():
    with pytest.raises(ConfigError, match="bitrate"):
        WireTime(0)
