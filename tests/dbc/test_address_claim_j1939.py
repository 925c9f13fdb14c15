"""J1939-81 address claim: NAME layout, claim before traffic, contention, cannot-claim, requests."""

import can
import pytest

from dbc.address_claim import (
    NULL,
    PGN_ADDRESS_CLAIMED,
    AddressClaimer,
    Name,
    claim_frame,
    request_frame,
)
from dbc.address_layer import J1939Layer, J1939Node
from dbc.errors import ConfigError


def test_name_fields_sit_where_j1939_81_puts_them():
    n = Name(
        identity_number=0x1FFFFF,
        manufacturer_code=0x7FF,
        ecu_instance=5,
        function_instance=17,
        function=130,
        vehicle_system=1,
        vehicle_system_instance=3,
        industry_group=2,
        arbitrary_address_capable=1,
    )
    v = n.value
    assert v & 0x1FFFFF == 0x1FFFFF
    assert (v >> 21) & 0x7FF == 0x7FF
    assert (v >> 32) & 0x7 == 5
    assert (v >> 35) & 0x1F == 17
    assert (v >> 40) & 0xFF == 130
    assert (v >> 48) & 1 == 0
    assert (v >> 49) & 0x7F == 1
    assert (v >> 56) & 0xF == 3
    assert (v >> 60) & 0x7 == 2
    assert v >> 63 == 1
    assert Name.from_bytes(n.to_bytes()) == n
    assert n.to_bytes() == v.to_bytes(8, "little")


def test_name_field_out_of_range_is_a_config_error():
    with pytest.raises(ConfigError, match="function"):
        Name(function=256)


def test_claim_frame_id_is_pgn_60928_global_priority_6():
    m = claim_frame(Name(), 0x13)
    assert m.arbitration_id == 0x18EEFF13
    assert request_frame(PGN_ADDRESS_CLAIMED, 0x1C).arbitration_id == 0x18EAFF1C
    assert bytes(request_frame(PGN_ADDRESS_CLAIMED, 0x1C).data) == b"\x00\xee\x00"


class _Bus:
    """Two claimants on one simulated bus: every frame reaches every other claimant."""

    def __init__(self, *claimers):
        self.claimers = claimers
        self.frames: list[tuple[int, can.Message]] = []

    def deliver(self, sender, frames, t):
        pending = [(sender, f) for f in frames]
        while pending:
            src, f = pending.pop(0)
            self.frames.append((src, f))
            for i, c in enumerate(self.claimers):
                if i != src:
                    pending += [(i, r) for r in c.receive(f, t)]


def test_two_claimants_lower_name_wins_and_the_other_cannot_claim():
    hi = AddressClaimer(Name(identity_number=1), 0x13)  # lower NAME: wins
    lo = AddressClaimer(Name(identity_number=2), 0x13, seed=3)
    bus = _Bus(hi, lo)
    bus.deliver(0, hi.start(0.0), 0.0)
    bus.deliver(1, lo.start(0.001), 0.001)
    # lo lost; it sends Cannot Claim after its pseudo-random delay (at most 153 ms)
    for k in range(1, 400):
        t = k * 1e-3
        bus.deliver(0, hi.poll(t), t)
        bus.deliver(1, lo.poll(t), t)
    assert hi.state == "claimed" and hi.address == 0x13
    assert lo.state == "cannot_claim" and lo.address == NULL
    cannot = [f for s, f in bus.frames if s == 1 and f.arbitration_id & 0xFF == NULL]
    assert len(cannot) == 1 and bytes(cannot[0].data) == lo.name.to_bytes()
    assert not lo.may_transmit(1.0) and hi.may_transmit(1.0)


def test_winner_defends_when_a_weaker_name_claims_later():
    hi = AddressClaimer(Name(identity_number=1), 0x13)
    lo = AddressClaimer(Name(identity_number=9), 0x13)
    bus = _Bus(hi, lo)
    bus.deliver(0, hi.start(0.0), 0.0)
    bus.deliver(0, hi.poll(0.3), 0.3)
    assert hi.state == "claimed"
    bus.deliver(1, lo.start(0.5), 0.5)
    defends = [f for s, f in bus.frames if s == 0 and f.arbitration_id == 0x18EEFF13]
    assert len(defends) == 2  # first claim and the defence
    assert hi.state == "claimed" and lo.state == "cannot_claim"


def test_arbitrary_address_capable_loser_moves_to_a_free_address():
    hi = AddressClaimer(Name(identity_number=1), 0x80)
    lo = AddressClaimer(Name(identity_number=2, arbitrary_address_capable=1), 0x80)
    bus = _Bus(hi, lo)
    bus.deliver(0, hi.start(0.0), 0.0)
    bus.deliver(1, lo.start(0.0), 0.0)
    for t in (0.1, 0.3, 0.6):
        bus.deliver(0, hi.poll(t), t)
        bus.deliver(1, lo.poll(t), t)
    assert hi.address == 0x80 and lo.state == "claimed"
    assert 128 <= lo.address <= 247 and lo.address != 0x80


def test_no_traffic_before_250_ms_after_the_claim():
    c = AddressClaimer(Name(), 0x13)
    c.start(0.0)
    assert not c.may_transmit(0.249)
    c.poll(0.25)
    assert c.may_transmit(0.25)


def test_request_for_address_claimed_is_answered():
    c = AddressClaimer(Name(identity_number=7), 0x13)
    assert c.receive(request_frame(PGN_ADDRESS_CLAIMED, 0x1C), 0.0) == []  # nothing claimed
    c.start(0.0)
    out = c.receive(request_frame(PGN_ADDRESS_CLAIMED, 0x1C), 0.1)
    assert len(out) == 1 and out[0].arbitration_id == 0x18EEFF13
    assert c.receive(request_frame(PGN_ADDRESS_CLAIMED, 0x1C, da=0x13), 0.1)
    assert c.receive(request_frame(PGN_ADDRESS_CLAIMED, 0x1C, da=0x20), 0.1) == []
    assert c.receive(request_frame(0xFECA, 0x1C), 0.1) == []  # other PGN: not ours to answer
    assert c.receive(can.Message(arbitration_id=0x18EAFF1C, data=b"\x00"), 0.1) == []


def test_cannot_claim_node_answers_requests_from_the_null_address():
    c = AddressClaimer(Name(identity_number=5), 0x13)
    c.start(0.0)
    c.receive(claim_frame(Name(identity_number=1), 0x13), 0.01)
    c.poll(1.0)
    out = c.receive(request_frame(PGN_ADDRESS_CLAIMED, 0x1C), 1.1)
    assert out and out[0].arbitration_id & 0xFF == NULL


class _Talker:
    name, period, buses = "talker", 1e-3, ("tractor", "steering_io")

    def step(self, t):
        return [
            can.Message(arbitration_id=0x0CFF4000 | 0x13, is_extended_id=True, channel="tractor"),
            can.Message(arbitration_id=0x120, is_extended_id=False, channel="steering_io"),
        ]

    def receive(self, msg, t):
        pass


def test_claiming_node_holds_j1939_frames_until_claimed():
    node = J1939Node(_Talker(), J1939Layer(Name(), 0x13, claim=True))
    first = node.step(0.0)
    assert first[0].arbitration_id == 0x18EEFF13  # the claim goes first
    assert [m.arbitration_id for m in first[1:]] == [0x120]  # only the 11-bit frame
    late = node.step(0.3)
    assert {m.arbitration_id for m in late} == {0x0CFF4013, 0x120}
    assert node.suppressed == 1
