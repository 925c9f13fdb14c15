"""Virtual-time bus: transmission time, arbitration, TX queues, faults, determinism."""

from __future__ import annotations

import itertools

import can
import pytest

from dbc import Codec, load_database
from dbc.bus.virtual_time import (
    Fault,
    VirtualTimeBus,
    VirtualTimeExecutor,
    frame_bits_exact,
    frame_bits_worst,
)
from dbc.errors import ConfigError


class Sender:
    def __init__(self, name, period, ids, channel="b", ext=False, offset=0.0):
        self.name, self.period, self.ids, self.channel, self.ext = name, period, ids, channel, ext
        self.offset = offset
        self.rx = []

    def step(self, t):
        return [
            can.Message(
                arbitration_id=i, is_extended_id=self.ext, data=bytes(8), channel=self.channel
            )
            for i in self.ids
        ]

    def receive(self, msg, t):
        self.rx.append((round(t * 1e9), msg.arbitration_id, bytes(msg.data), msg.is_error_frame))


def test_worst_case_frame_lengths():
    # Davis et al. 2007: 135 bits (11-bit, 8 bytes), 160 bits (29-bit, 8 bytes), IFS included
    assert frame_bits_worst(8, False) == 135
    assert frame_bits_worst(8, True) == 160
    assert frame_bits_worst(0, False) == 55


def test_exact_stuffing_bounded_by_worst_case():
    for aid, ext, data in [
        (0x0CF00400, True, bytes.fromhex("F07D859B0FFFFF85")),
        (0x000, False, bytes(8)),
        (0x7FF, False, b"\xff" * 8),
        (0x110, False, bytes.fromhex("e803f026")),
    ]:
        m = can.Message(arbitration_id=aid, is_extended_id=ext, data=data)
        n = frame_bits_exact(m)
        assert 47 + 8 * len(data) + (20 if ext else 0) <= n <= frame_bits_worst(len(data), ext)
    # all-zero payload on id 0: many stuff bits
    zero = frame_bits_exact(can.Message(arbitration_id=0, is_extended_id=False, data=bytes(8)))
    assert zero > 111 + 3 + 10


def test_delivery_after_transmission_time():
    a, obs = Sender("a", 1e-3, [0x100]), Sender("obs", 1.0, [])
    bus = VirtualTimeBus("b", 1_000_000)
    VirtualTimeExecutor([a, obs], [bus]).run(0.0015)
    # 135 bits at 1 Mbit/s; delivered at end of EOF, 3 bit times before the bus is free
    assert [r[0] for r in obs.rx] == [132_000, 1_132_000]
    assert bus.counters["frames_sent"] == 2
    assert bus.busy_ns == 270_000


def test_arbitration_by_identifier_and_back_to_back():
    a = Sender("a", 0.01, [0x300, 0x200])
    b = Sender("b", 0.01, [0x100, 0x7FF])
    c = Sender("c", 0.01, [0x0CF00400], ext=True)  # 11-bit base id 0x33C
    obs = Sender("obs", 1.0, [])
    bus = VirtualTimeBus("b", 250_000)
    VirtualTimeExecutor([a, b, c, obs], [bus]).run(0.005)
    ids = [r[1] for r in obs.rx]
    assert ids == [0x100, 0x200, 0x300, 0x0CF00400, 0x7FF]
    times = [r[0] for r in obs.rx]
    # back to back: each starts when the previous frame (and its IFS) ends; 4 us per bit
    assert times[0] == (135 - 3) * 4000
    assert [t1 - t0 for t0, t1 in itertools.pairwise(times)] == [
        135 * 4000,
        135 * 4000,
        160 * 4000,
        135 * 4000,
    ]


def test_standard_beats_extended_with_same_base_id():
    a = Sender("a", 0.01, [0x033 << 18 | 0x1234], ext=True)
    b = Sender("b", 0.01, [0x033])
    obs = Sender("obs", 1.0, [])
    VirtualTimeExecutor([a, b, obs], [VirtualTimeBus("b", 500_000)]).run(0.002)
    assert [r[1] for r in obs.rx] == [0x033, 0x033 << 18 | 0x1234]


def test_fifo_queue_gives_priority_inversion():
    lo = Sender("lo", 1e-3, [0x500, 0x050])  # FIFO: 0x500 leaves first, 0x050 waits
    other = Sender("other", 1e-3, [0x100])
    obs = Sender("obs", 1.0, [])
    bus = VirtualTimeBus("b", 1_000_000, tx_queue="fifo")
    VirtualTimeExecutor([lo, other, obs], [bus]).run(0.0005)
    assert [r[1] for r in obs.rx] == [0x100, 0x500, 0x050]
    bus = VirtualTimeBus("b", 1_000_000)
    obs.rx.clear()
    VirtualTimeExecutor([lo, other, obs], [bus]).run(0.0005)
    assert [r[1] for r in obs.rx] == [0x050, 0x100, 0x500]


def _run_with(fault, t_end=0.0105):
    a, obs = Sender("a", 1e-3, [0x100]), Sender("obs", 1.0, [])
    bus = VirtualTimeBus("b", 1_000_000, faults=[fault])
    VirtualTimeExecutor([a, obs], [bus]).run(t_end)
    return obs.rx, bus.counters


def test_fault_drop_every_third():
    rx, c = _run_with(Fault("drop", every=3))
    assert len(rx) == 11 - 3 and c["dropped"] == 3


def test_fault_delay_window():
    rx, c = _run_with(Fault("delay", start=0.002, end=0.004, delay=0.0005))
    times = [r[0] for r in rx]
    assert times[2] == 2_132_000 + 500_000 and times[3] == 3_632_000 and c["delayed"] == 2


def test_fault_corrupt_is_caught_by_e2e():
    io = load_database("steering_io")
    tx, rx_codec = Codec(io, "ValveIO"), Codec(io, "SteeringController")

    class Lvdt:
        name, period = "lvdt", 1e-3

        def step(self, t):
            return [tx.encode("LVDT", {"SpoolPosition": 1e-3}, t)]

        def receive(self, msg, t):
            pass

    class Mcu:
        name, period = "mcu", 1.0

        def step(self, t):
            return []

        def receive(self, msg, t):
            rx_codec.decode(msg, t)

    bus = VirtualTimeBus("steering_io", io.bitrate, faults=[Fault("corrupt", ids=[0x110], every=4)])
    VirtualTimeExecutor([Lvdt(), Mcu()], [bus]).run(0.0199)
    assert bus.counters["corrupted"] == 5 and rx_codec.rejections["checksum"] == 5


def test_fault_duplicate_and_error_frame():
    rx, c = _run_with(Fault("duplicate", count=2))
    assert len(rx) == 13 and c["duplicated"] == 2
    rx, c = _run_with(Fault("error_frame", start=0.005, count=1))
    assert sum(r[3] for r in rx) == 1 and c["error_frames"] == 1


def test_fault_bus_off_node():
    a, b, obs = Sender("a", 1e-3, [0x100]), Sender("b", 1e-3, [0x200]), Sender("obs", 1.0, [])
    bus = VirtualTimeBus(
        "b", 1_000_000, faults=[Fault("bus_off", start=0.002, end=0.005, node="a")]
    )
    VirtualTimeExecutor([a, b, obs], [bus]).run(0.0095)
    from_a = [r[0] // 1_000_000 for r in obs.rx if r[1] == 0x100]
    from_b = [r for r in obs.rx if r[1] == 0x200]
    assert from_a == [0, 1, 5, 6, 7, 8, 9] and len(from_b) == 10
    assert bus.counters["bus_off_lost"] == 3


def test_routing_by_channel_and_membership():
    t = Sender("t", 1e-3, [0x0CF00400], channel="tractor", ext=True)
    s = Sender("s", 1e-3, [0x110], channel="steering_io")
    only_t = Sender("only_t", 1.0, [])
    only_t.buses = ("tractor",)
    both = Sender("both", 1.0, [])
    ex = VirtualTimeExecutor(
        [t, s, only_t, both],
        [VirtualTimeBus("tractor", 250_000), VirtualTimeBus("steering_io", 10**6)],
    )
    seen = []
    ex.add_listener("tractor", lambda m: seen.append(m.arbitration_id))
    ex.run(0.0029)
    assert {r[1] for r in only_t.rx} == {0x0CF00400}
    assert {r[1] for r in both.rx} == {0x0CF00400, 0x110}
    assert seen == [0x0CF00400] * 3
    bad = Sender("bad", 1e-3, [1], channel="nope")
    with pytest.raises(ConfigError, match="nope"):
        VirtualTimeExecutor([bad], [VirtualTimeBus("tractor", 250_000)]).run(0.001)


def test_run_is_deterministic_and_resumable():
    def once(split):
        a = Sender("a", 1e-3, [0x120, 0x110])
        b = Sender("b", 1e-4, [0x200], offset=5e-5)
        obs = Sender("obs", 1.0, [])
        bus = VirtualTimeBus(
            "b", 1_000_000, faults=[Fault("drop", probability=0.2, seed=3)], stuffing="exact"
        )
        ex = VirtualTimeExecutor([a, b, obs], [bus])
        if split:
            ex.run(0.0123)
        ex.run(0.05)
        return obs.rx, dict(bus.counters)

    first = once(False)
    assert first == once(False) == once(True)
    assert first[1]["dropped"] > 0


def test_bad_fault_is_a_config_error():
    with pytest.raises(ConfigError):
        Fault("explode")
    with pytest.raises(ConfigError):
        Fault.from_dict({"kind": "drop", "sometimes": True})
