"""dbc.bus.wire_time: a transmission-free interface's frames timed as on the CAN bus it stands
for (length in bits at the bitrate, arbitration when the wire falls idle, own frames too)."""

import can
import pytest

from dbc.bus.virtual_time import frame_bits_worst
from dbc.bus.wire_time import WireTime
from dbc.errors import ConfigError


def _frame(aid: int, ext: bool = False, n: int = 8) -> can.Message:
    return can.Message(arbitration_id=aid, is_extended_id=ext, data=bytes(n))


def test_frames_sent_at_once_follow_each_other_on_the_wire():
    w = WireTime(250_000)
    one = frame_bits_worst(8, True) / 250_000
    msgs = [_frame(0x18FE6E00 + i, ext=True) for i in range(3)]
    for m in msgs:
        assert w.sent(m, 1.0)
    assert w.arrived(1.0 + one - 1e-9) == []  # none before the end of its transmission
    got = w.arrived(2.0)
    assert [t for t, _ in got] == pytest.approx([1.0 + one, 1.0 + 2 * one, 1.0 + 3 * one])
    assert [m for _, m in got] == msgs  # extended ids in ascending order: their own order
    assert len(w) == 0


def test_the_lowest_identifier_waiting_wins_when_the_wire_falls_idle():
    w = WireTime(1_000_000)
    one = frame_bits_worst(8, False) / 1e6
    a, b, c = _frame(0x300), _frame(0x500), _frame(0x100)
    w.sent(a, 0.0)  # the wire is idle: a starts at once
    w.sent(b, 0.2 * one)  # b and c wait for a; c has the lower id
    w.sent(c, 0.5 * one)
    got = w.arrived(1.0)
    assert [m.arbitration_id for _, m in got] == [0x300, 0x100, 0x500]
    assert [t for t, _ in got] == pytest.approx([one, 2 * one, 3 * one])


def test_own_frames_take_the_wire_and_are_not_handed_out():
    w = WireTime(500_000)
    own, theirs = _frame(0x050), _frame(0x200, n=2)
    w.sent(own, 0.0, received=False)
    w.sent(theirs, 0.0)
    got = w.arrived(1.0)
    assert [m for _, m in got] == [theirs]
    t_own = frame_bits_worst(8, False) / 500_000
    assert got[0][0] == pytest.approx(t_own + frame_bits_worst(2, False) / 500_000)


def test_an_idle_wire_carries_a_frame_from_its_sending():
    w = WireTime(250_000)
    w.sent(_frame(0x10), 0.0)
    w.arrived(1.0)
    w.sent(_frame(0x10), 5.0)  # long after: no queue left from the first
    ((t, _),) = w.arrived(6.0)
    assert t == pytest.approx(5.0 + frame_bits_worst(8, False) / 250_000)


def test_an_overloaded_wire_refuses_to_model_more_and_counts_it():
    w = WireTime(250_000, limit=3)
    assert all(w.sent(_frame(0x100 + i), 0.0) for i in range(3))
    assert not w.sent(_frame(0x7FF), 0.0)
    assert w.overflow == 1 and len(w) == 3
    assert len(w.arrived(1.0)) == 3  # the three modelled ones still arrive


def test_bad_bitrate_is_a_config_error():
    with pytest.raises(ConfigError, match="bitrate"):
        WireTime(0)
