"""Interoperability with an independent J1939 stack: the ``can-j1939`` package (PyPI), one
ControllerApplication on python-can's virtual bus, against the firmware node's J1939 layer and
a bare layer node, in wall-clock time.

Covered: both claim orders and both NAME orders of an address conflict; requests answered
(Address Claimed, DM1, Software Identification by RTS/CTS) and NACKed (destination-specific,
unsupported PGN) or left unanswered (global); a 14-byte DM1 both ways by BAM and by RTS/CTS;
a stop after a lost claim that sends nothing from the lost address; our CTS(0) hold against
can-j1939's sender (repeated within Th it waits, too late it aborts); a Commanded Address sent
by can-j1939 (BAM); DM2, DM3 and DM11 requests and DM13 stop/start from can-j1939.
"""

from __future__ import annotations

import contextlib
import itertools
import threading
import time

import can
import pytest

j1939 = pytest.importorskip("j1939")

from dbc.address_claim import NULL, PGN_COMMANDED_ADDRESS, Name  # noqa: E402
from dbc.address_layer import J1939Layer, J1939Node  # noqa: E402
from dbc.dm1 import PGN_DM1, PGN_DM2, PGN_DM3, PGN_DM11, Dtc, decode_dm1, encode_dm1  # noqa: E402
from dbc.dm13 import PGN_DM13, START, STOP, dm13  # noqa: E402
from dbc.requests import PGN_ACK, PGN_SOFTWARE_ID  # noqa: E402
from dbc.transport import TH_S, TR_S, AbortReason  # noqa: E402
from firmware_sim.node import FirmwareNode  # noqa: E402

OURS = Name.for_steering_controller()
SA = 0x13
PEER_SA = 0x2A
_channels = itertools.count()
DM1_3 = encode_dm1([Dtc(520192, 9, 2), Dtc(1807, 9, 1), Dtc(190, 9, 5)], (0, 1, 0, 0))


class Runner:
    """Steps one node on a virtual bus in wall-clock time (tractor frames only)."""

    def __init__(self, node, channel: str) -> None:
        self.node = node
        self.bus = can.Bus(interface="virtual", channel=channel)
        self.t0 = time.monotonic()
        self.sent: list[can.Message] = []

    @property
    def t(self) -> float:
        return time.monotonic() - self.t0

    def run(self, seconds: float, until=None) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            while (msg := self.bus.recv(timeout=0)) is not None:
                msg.channel = "tractor"
                self.node.receive(msg, self.t)
            for f in self.node.step(self.t) or ():
                self.send(f)
            if until is not None and until():
                return
            time.sleep(0.0005)

    def send(self, f: can.Message) -> None:
        if f.is_extended_id and f.channel == "tractor":
            self.bus.send(f)
            self.sent.append(f)

    def close(self) -> None:
        self.bus.shutdown()


class Peer:
    """A can-j1939 ECU with one ControllerApplication; what it receives, by PGN."""

    def __init__(self, channel: str, name_value: int, address: int) -> None:
        self.ecu = j1939.ElectronicControlUnit()
        self.ecu.connect(interface="virtual", channel=channel)
        self.ca = j1939.ControllerApplication(j1939.Name(value=name_value), address)
        self.ecu.add_ca(controller_application=self.ca)
        self.got: list[tuple[int, int, bytes]] = []
        self.lock = threading.Lock()
        self.ca.subscribe(self._on)

    def _on(self, priority, pgn, sa, timestamp, data) -> None:
        with self.lock:
            self.got.append((pgn, sa, bytes(data)))

    def of(self, pgn: int) -> list[tuple[int, bytes]]:
        with self.lock:
            return [(sa, d) for p, sa, d in self.got if p == pgn]

    def start_and_wait(self, timeout: float = 2.0) -> None:
        self.ca.start()
        end = time.monotonic() + timeout
        while self.ca.state != j1939.ControllerApplication.State.NORMAL:
            assert time.monotonic() < end, "can-j1939 did not claim"
            time.sleep(0.01)

    def close(self) -> None:
        self.ca.stop()
        self.ecu.disconnect()
        self.ecu.stop()


class Sniffer:
    def __init__(self, channel: str) -> None:
        self.bus = can.Bus(interface="virtual", channel=channel)

    def frames(self) -> list[can.Message]:
        out = []
        while (m := self.bus.recv(timeout=0)) is not None:
            out.append(m)
        self.bus.shutdown()
        return out


@pytest.fixture
def channel():
    return f"ehpv-j1939-{next(_channels)}"


def _firmware(channel, claim=True):
    fw = FirmwareNode()
    fw.j1939.set_claim(claim)
    return fw, Runner(fw, channel)


@contextlib.contextmanager
def _firmware_pair(channel, name_offset: int):
    """The claiming firmware and a can-j1939 peer at PEER_SA (NAME ours + ``name_offset``),
    both claimed; closed after the block."""
    fw, run = _firmware(channel)
    peer = Peer(channel, OURS.value + name_offset, PEER_SA)
    try:
        peer.start_and_wait()
        run.run(0.4)
        yield fw, run, peer
    finally:
        peer.close()
        run.close()


# ---------------------------------------------------------------------------- address conflicts
@pytest.mark.parametrize("we_first", [True, False], ids=["we_claim_first", "peer_claims_first"])
@pytest.mark.parametrize("we_win", [True, False], ids=["our_name_lower", "peer_name_lower"])
def test_j1939_address_conflict_with_can_j1939(channel, we_first, we_win):
    sniff = Sniffer(channel)
    fw, run = _firmware(channel)
    peer = Peer(channel, OURS.value + (1 if we_win else -1), SA)
    try:
        if we_first:
            run.run(0.3)
            assert fw.j1939.claimer.state == "claimed"
            peer.ca.start()
            run.run(1.2)
        else:
            peer.start_and_wait()
            run.run(0.6)
        ours, theirs = fw.j1939.claimer, peer.ca
        if we_win:
            assert ours.state == "claimed" and ours.address == SA
            assert theirs.state == j1939.ControllerApplication.State.CANNOT_CLAIM
        else:
            assert ours.state == "cannot_claim" and ours.address == NULL
            assert theirs.state == j1939.ControllerApplication.State.NORMAL
            assert theirs.device_address == SA
    finally:
        peer.close()
        run.close()
    frames = sniff.frames()
    cannot = [f for f in frames if f.arbitration_id == 0x18EEFFFE]
    loser = bytes(peer.ca._name.bytes) if we_win else OURS.to_bytes()
    assert [bytes(f.data) for f in cannot] == [bytes(loser)]  # one Cannot Claim, by the loser
    if not we_win:
        lost_at = next(t for t, ev, _ in fw.j1939.claimer.log if ev == "lost")
        cannot_at = next(t for t, ev, _ in fw.j1939.claimer.log if ev == "cannot_claim")
        assert 0.0 <= cannot_at - lost_at <= 0.1535  # J1939-81: 0 to 153 ms


def test_j1939_stop_after_a_lost_claim_sends_nothing_from_the_lost_address(channel):
    sniff = Sniffer(channel)
    fw, run = _firmware(channel)
    peer = Peer(channel, OURS.value - 1, SA)  # the peer's NAME wins
    try:
        peer.start_and_wait()
        run.run(0.6)
        assert fw.j1939.claimer.state == "cannot_claim"
        stop = fw.shutdown(run.t)  # the stop hook: safe state and final status
        for f in stop:
            run.send(f)
        io = [f for f in stop if not f.is_extended_id]
        assert {f.arbitration_id for f in io}, "the steering I/O safe-state frames still leave"
        time.sleep(0.05)
    finally:
        peer.close()
        run.close()
    peer_name = bytes(peer.ca._name.bytes)
    ours = [f for f in sniff.frames() if f.is_extended_id and bytes(f.data) != peer_name]
    from_sa = [f for f in ours if f.arbitration_id & 0xFF == SA]
    # before the conflict: only our claim left from 0x13; after it nothing but Cannot Claim
    assert [hex(f.arbitration_id) for f in from_sa] == ["0x18eeff13"]
    assert all(f.arbitration_id == 0x18EEFFFE for f in ours if f not in from_sa)
    assert sum(fw.j1939.suppressed.values()) > 0


# ---------------------------------------------------------------------------- requests
def test_j1939_requests_answered_nacked_and_silent_with_can_j1939(channel):
    sniff = Sniffer(channel)
    with _firmware_pair(channel, 7) as (fw, run, peer):
        peer.ca.send_request(0, 0xEE00, SA)  # Address Claimed
        peer.ca.send_request(0, PGN_DM1, SA)  # DM1: 8 bytes, one frame
        peer.ca.send_request(0, PGN_SOFTWARE_ID, SA)  # > 8 bytes: RTS/CTS to the requester
        peer.ca.send_request(0, 0xFEE5, SA)  # Engine Hours: not served -> NACK
        peer.ca.send_request(0, 0xFEE6, 0xFF)  # Time/Date, global: not served -> silent
        run.run(0.6, until=lambda: peer.of(PGN_SOFTWARE_ID))
        run.run(0.2)
    assert fw.j1939.requests == {"answered": 2, "nacked": 1, "ignored": 1}
    ((sa, sw),) = peer.of(PGN_SOFTWARE_ID)
    assert sa == SA and sw[0] == 1 and sw.endswith(b"*") and len(sw) > 8
    dm1s = peer.of(PGN_DM1)  # the answer (and the 1 s broadcast, when one fell in the run)
    assert dm1s and all(sa == SA for sa, _ in dm1s)
    for _, dm1 in dm1s:
        assert decode_dm1(dm1)["dtcs"] == [] and dm1[1] == 0xFF  # flash: "do not flash"
    acks = peer.of(PGN_ACK)
    assert [(sa, d[0], d[4], d[5:8]) for sa, d in acks] == [(SA, 1, PEER_SA, b"\xe5\xfe\x00")]
    wire = sniff.frames()
    claims = [f for f in wire if f.arbitration_id == 0x18EEFF13]
    assert len(claims) == 2 and bytes(claims[1].data) == OURS.to_bytes()  # claim, answer
    # J1939-21 Tr: every answer within 200 ms of its request (the firmware reads its tractor
    # FIFO at 100 Hz)
    asked = [f for f in wire if f.arbitration_id == 0x18EA132A]
    answered = [claims[1]] + [f for f in wire if f.arbitration_id & 0xFFFF00FF == 0x18E80013]
    assert len(asked) == 4 and len(answered) == 2
    assert max(a.timestamp for a in answered) - asked[0].timestamp < TR_S


# ---------------------------------------------------------------------------- DM1 both ways
class _Quiet:
    name, period, buses = "dm1_node", 1e-3, ("tractor",)

    def __init__(self):
        self.pgs = []

    def step(self, t):
        return []

    def receive(self, msg, t):
        pass

    def receive_pg(self, pg):
        self.pgs.append(pg)


def _layer_node(channel):
    quiet = _Quiet()
    layer = J1939Layer(
        OURS, SA, claim=True, provider=lambda pgn, t: DM1_3 if pgn == PGN_DM1 else None
    )
    return quiet, layer, Runner(J1939Node(quiet, layer), channel)


@contextlib.contextmanager
def _dm1_pair(channel):
    """The layer node and a can-j1939 peer, both claimed; closed after the block."""
    quiet, layer, run = _layer_node(channel)
    peer = Peer(channel, OURS.value + 3, PEER_SA)
    try:
        peer.start_and_wait()
        run.run(0.4)
        yield quiet, layer, run, peer
    finally:
        peer.close()
        run.close()


def test_j1939_14_byte_dm1_to_can_j1939_by_bam_and_by_rts_cts(channel):
    with _dm1_pair(channel) as (_, layer, run, peer):
        peer.ca.send_request(0, PGN_DM1, 0xFF)  # global request: answered by BAM
        run.run(0.5, until=lambda: peer.of(PGN_DM1))
        peer.ca.send_request(0, PGN_DM1, SA)  # to us: answered to the requester by RTS/CTS
        run.run(0.8, until=lambda: len(peer.of(PGN_DM1)) >= 2)
        run.run(0.05)
    got = peer.of(PGN_DM1)
    assert len(DM1_3) == 14 and [d for _, d in got] == [DM1_3, DM1_3]
    modes = [m for _, _, _, m in layer.transport.sent]
    assert modes == ["bam", "rts_cts"] and not layer.transport.aborts
    assert [x["spn"] for x in decode_dm1(got[1][1])["dtcs"]] == [520192, 1807, 190]


def _peer_rts(peer: Peer, pgn: int, data: bytes):
    """can-j1939's connection-mode sender, to us (its send_pgn broadcasts every PDU2 PGN):
    its own RTS, then its CTS/DT/EndOfMsgAck handling. Returns its data link layer."""
    dll = peer.ecu.j1939_dll
    n = (len(data) + 6) // 7
    dll._snd_buffer[dll._buffer_hash(PEER_SA, SA)] = {
        "pgn": pgn, "priority": 6, "message_size": len(data), "num_packages": n,
        "data": list(data), "state": dll.SendBufferState.WAITING_CTS,
        "deadline": time.time() + dll.Timeout.T3, "src_address": PEER_SA,
        "dest_address": SA, "next_packet_to_send": 0, "next_wait_on_cts": 0,
    }  # fmt: skip
    dll._J1939_21__send_tp_rts(PEER_SA, SA, 6, pgn, len(data), n, 1)
    return dll


def test_j1939_14_byte_dm1_from_can_j1939_by_bam_and_by_rts_cts(channel):
    with _dm1_pair(channel) as (quiet, _, run, peer):
        peer.ecu.send_pgn(0, 0xFE, 0xCA, 6, PEER_SA, list(DM1_3))  # BAM
        run.run(0.6, until=lambda: quiet.pgs)
        dll = _peer_rts(peer, PGN_DM1, DM1_3)
        run.run(0.8, until=lambda: len(quiet.pgs) >= 2)
        run.run(0.1)
        left = dict(dll._snd_buffer)
    assert [(pg.pgn, pg.sa, pg.data, pg.via) for pg in quiet.pgs] == [
        (PGN_DM1, PEER_SA, DM1_3, "bam"),
        (PGN_DM1, PEER_SA, DM1_3, "rts_cts"),
    ]
    assert left == {}  # our EndOfMsgAck closed the peer's session
    cts = [f for f in run.sent if (f.arbitration_id >> 8) & 0xFFFF == 0xEC2A and f.data[0] == 17]
    assert cts, "we sent CTS to the peer"


# ---------------------------------------------------------------------------- flow control
@pytest.mark.parametrize("repeat", [0.4, 0.8], ids=["cts0_within_th", "cts0_too_late"])
def test_j1939_our_cts0_hold_keeps_a_can_j1939_sender_waiting(channel, repeat):
    with _dm1_pair(channel) as (quiet, layer, run, peer):
        layer.transport.hold_repeat_s = repeat
        layer.hold(True, run.t)  # we cannot take data: the peer's RTS gets CTS(0)
        dll = _peer_rts(peer, PGN_DM1, DM1_3)
        run.run(1.5)
        held = dict(dll._snd_buffer)
        layer.hold(False, run.t)
        run.run(0.5, until=lambda: quiet.pgs)
        run.run(0.05)
    holds = [f for f in run.sent if f.arbitration_id == 0x1CEC2A13 and f.data[:2] == b"\x11\x00"]
    gaps = [b.timestamp - a.timestamp for a, b in itertools.pairwise(holds)]
    if repeat < TH_S:  # repeated within Th: can-j1939 keeps the connection, then sends
        assert len(holds) >= 4 and max(gaps) < TH_S and held
        assert [(pg.data, pg.via) for pg in quiet.pgs] == [(DM1_3, "rts_cts")]
        assert not layer.transport.aborts
    else:  # can-j1939 gives up after Th without a repeat: its abort, reason 3 (timeout)
        assert not held and quiet.pgs == []
        assert [a[1:] for a in layer.transport.aborts] == [
            ("peer_aborted_receive", PGN_DM1, PEER_SA, AbortReason.TIMEOUT)
        ]


# ---------------------------------------------------------------------------- J1939-81, -73
def test_j1939_commanded_address_from_can_j1939_moves_the_firmware(channel):
    sniff = Sniffer(channel)
    with _firmware_pair(channel, 5) as (fw, run, peer):
        cmd = OURS.to_bytes() + bytes([0x1C])  # 9 bytes: can-j1939 sends them by BAM
        peer.ecu.send_pgn(0, PGN_COMMANDED_ADDRESS >> 8, PGN_COMMANDED_ADDRESS & 0xFF, 6,
                          PEER_SA, list(cmd))  # fmt: skip
        run.run(0.8, until=lambda: fw.j1939.held(run.t) == 0x1C)
        peer.ca.send_request(0, PGN_SOFTWARE_ID, SA)  # the old address: nobody answers
        peer.ca.send_request(0, PGN_SOFTWARE_ID, 0x1C)
        run.run(0.8, until=lambda: peer.of(PGN_SOFTWARE_ID))
        run.run(0.1)
    assert fw.j1939.held(run.t) == 0x1C
    assert [sa for sa, _ in peer.of(PGN_SOFTWARE_ID)] == [0x1C]
    assert not [a for a in peer.of(PGN_ACK) if a[0] == SA]
    wire = sniff.frames()
    claim = next(f for f in wire if f.arbitration_id == 0x18EEFF1C)
    assert bytes(claim.data) == OURS.to_bytes()
    late = [f for f in wire if f.arbitration_id & 0xFF == SA and f.timestamp > claim.timestamp]
    assert late == []
    log = {ev: t for t, ev, a in fw.j1939.claimer.log if a == 0x1C}
    assert 0.25 <= log["claimed"] - log["commanded"] < 0.3  # claimed, then 250 ms of silence


def test_j1939_dm2_dm3_dm11_and_dm13_with_can_j1939(channel):
    with _firmware_pair(channel, 9) as (_, run, peer):
        for pgn in (PGN_DM2, PGN_DM3, PGN_DM11):
            peer.ca.send_request(0, pgn, SA)
        run.run(0.5, until=lambda: len(peer.of(PGN_ACK)) >= 2 and peer.of(PGN_DM2))
        peer.ecu.send_pgn(0, PGN_DM13 >> 8, 0xFF, 6, PEER_SA, list(dm13(current=STOP)))
        t_stop = run.t
        run.run(1.2)
        peer.ecu.send_pgn(0, PGN_DM13 >> 8, 0xFF, 6, PEER_SA, list(dm13(current=START)))
        t_start = run.t
        run.run(0.4)
    ((sa, dm2),) = peer.of(PGN_DM2)
    assert sa == SA and decode_dm1(dm2)["dtcs"] == [] and len(dm2) == 8
    acks = [(sa, d[0], d[4], int.from_bytes(d[5:8], "little")) for sa, d in peer.of(PGN_ACK)]
    assert acks == [(SA, 0, PEER_SA, PGN_DM3), (SA, 0, PEER_SA, PGN_DM11)]  # ACK: cleared
    status = [f.timestamp for f in run.sent if f.arbitration_id == 0x18FF4013]
    assert not [t for t in status if t_stop + 0.03 < t < t_start]  # stopped by DM13
    assert len([t for t in status if t > t_start + 0.03]) >= 2  # started again
    assert len([t for t in status if t < t_stop]) >= 2
