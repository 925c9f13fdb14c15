"""J1939-21 transport protocol between two stacks: BAM, RTS/CTS, timeouts T1-T4, aborts."""

import can
import pytest

from dbc.transport import (
    ABORT,
    CTS,
    PGN_TP_CM,
    PGN_TP_DT,
    RTS,
    T1_S,
    T2_S,
    T3_S,
    T4_S,
    AbortReason,
    Transport,
    frame,
)

PAYLOAD = bytes(range(1, 31))  # 30 bytes: 5 packets


def _exchange(a: Transport, b: Transport, frames, t: float) -> list[can.Message]:
    """Deliver frames back and forth until both are quiet; every frame in wire order."""
    wire = []
    pending = [(a, f) for f in frames]
    while pending:
        src, f = pending.pop(0)
        wire.append(f)
        dst = b if src is a else a
        pending += [(dst, r) for r in dst.receive(f, t)]
    return wire


def _cm(f):
    return (f.arbitration_id >> 8) & 0xFF00 == PGN_TP_CM and f.data[0]


def test_j1939_bam_reassembles_with_50_ms_between_packets():
    tx, rx = Transport(0x13), Transport(0x20)
    first = tx.send(0xFECA, PAYLOAD, 0x13, 0xFF, 0.0)
    assert len(first) == 1 and first[0].arbitration_id == 0x1CECFF13  # TP.CM, priority 7
    assert bytes(first[0].data) == bytes([32, 30, 0, 5, 0xFF, 0xCA, 0xFE, 0x00])
    rx.receive(first[0], 0.0)
    times = []
    t = 0.0
    while tx.busy:
        t = round(t + 0.01, 3)
        for f in tx.poll(t):
            times.append(t)
            assert f.arbitration_id == 0x1CEBFF13
            rx.receive(f, t)
    assert times == pytest.approx([0.05, 0.10, 0.15, 0.20, 0.25])
    (pg,) = rx.take()
    assert (pg.pgn, pg.data, pg.sa, pg.da, pg.via) == (0xFECA, PAYLOAD, 0x13, 0xFF, "bam")


def test_j1939_rts_cts_in_blocks_ends_with_eoma():
    tx, rx = Transport(0x13), Transport(0x20, max_per_cts=2)
    wire = _exchange(tx, rx, tx.send(0xEF00, PAYLOAD, 0x13, 0x20, 0.0), 0.0)
    ctrl = [f.data[0] for f in wire if _cm(f)]
    assert ctrl == [RTS, CTS, CTS, CTS, 19]  # 5 packets in blocks of 2, 2, 1
    assert sum(1 for f in wire if (f.arbitration_id >> 8) & 0xFF00 == PGN_TP_DT) == 5
    (pg,) = rx.take()
    assert pg.data == PAYLOAD and pg.via == "rts_cts" and not tx.busy and not rx.busy


def test_j1939_receiver_aborts_on_t2_and_t1_timeouts():
    tx, rx = Transport(0x13), Transport(0x20, max_per_cts=2)
    (rts,) = tx.send(0xEF00, PAYLOAD, 0x13, 0x20, 0.0)
    (cts,) = rx.receive(rts, 0.0)
    assert rx.poll(T2_S - 0.01) == []
    (ab,) = rx.poll(T2_S + 0.001)  # no DT after the CTS
    assert ab.arbitration_id == 0x1CEC1320 and list(ab.data[:2]) == [ABORT, AbortReason.TIMEOUT]
    # T1: the first packet of a block came, the second did not
    tx, rx = Transport(0x13), Transport(0x20, max_per_cts=2)
    (rts,) = tx.send(0xEF00, PAYLOAD, 0x13, 0x20, 0.0)
    (cts,) = rx.receive(rts, 0.0)
    dt1, _dt2 = tx.receive(cts, 0.0)
    rx.receive(dt1, 0.01)
    assert rx.poll(0.01 + T1_S - 0.01) == []
    (ab,) = rx.poll(0.01 + T1_S + 0.001)
    assert ab.data[1] == AbortReason.TIMEOUT


def test_j1939_sender_aborts_on_t3_and_waits_t4_after_a_hold():
    tx = Transport(0x13)
    tx.send(0xEF00, PAYLOAD, 0x13, 0x20, 0.0)
    (ab,) = tx.poll(T3_S + 0.001)  # nobody answers the RTS
    assert ab.arbitration_id == 0x1CEC2013 and ab.data[1] == AbortReason.TIMEOUT
    assert tx.aborts[-1][1:] == ("sender", 0xEF00, 0x20, 3)
    tx = Transport(0x13)
    tx.send(0xEF00, PAYLOAD, 0x13, 0x20, 0.0)
    hold = frame(PGN_TP_CM, bytes([CTS, 0, 1, 255, 255, 0, 0xEF, 0]), 0x20, 0x13, 7)
    assert tx.receive(hold, 0.1) == []
    assert tx.poll(0.1 + T4_S - 0.01) == []  # held: T4, not T3
    (ab,) = tx.poll(0.1 + T4_S + 0.001)
    assert ab.data[1] == AbortReason.TIMEOUT


def test_j1939_bad_sequence_busy_and_retransmit_limit_abort_with_their_reasons():
    tx, rx = Transport(0x13), Transport(0x20, max_per_cts=5)
    (rts,) = tx.send(0xEF00, PAYLOAD, 0x13, 0x20, 0.0)
    (cts,) = rx.receive(rts, 0.0)
    dts = tx.receive(cts, 0.0)
    rx.receive(dts[0], 0.0)
    (ab,) = rx.receive(dts[2], 0.0)  # packet 2 skipped
    assert ab.data[1] == AbortReason.BAD_SEQUENCE
    # a second RTS for another PGN from the same source while one is open: busy
    rx = Transport(0x20)
    rx.receive(rts, 0.0)
    other = frame(PGN_TP_CM, bytes([RTS, 30, 0, 5, 255, 0, 0xEE, 0]), 0x13, 0x20, 7)
    (ab,) = rx.receive(other, 0.0)
    assert ab.data[1] == AbortReason.BUSY and bytes(ab.data[5:]) == b"\x00\xee\x00"
    # a receiver may ask for packets again (retransmission); a third time ends it: abort 5
    tx = Transport(0x13)
    (rts,) = tx.send(0xEF00, PAYLOAD, 0x13, 0x20, 0.0)
    cts_all = frame(PGN_TP_CM, bytes([CTS, 5, 1, 255, 255, 0, 0xEF, 0]), 0x20, 0x13, 7)
    again = frame(PGN_TP_CM, bytes([CTS, 2, 4, 255, 255, 0, 0xEF, 0]), 0x20, 0x13, 7)
    assert len(tx.receive(cts_all, 0.0)) == 5
    assert [f.data[0] for f in tx.receive(again, 0.1)] == [4, 5]
    assert [f.data[0] for f in tx.receive(again, 0.2)] == [4, 5]
    (ab,) = tx.receive(again, 0.3)
    assert ab.data[1] == AbortReason.RETRANSMIT_LIMIT and not tx.busy


def test_j1939_oversize_and_one_session_per_destination():
    tx = Transport(0x13)
    with pytest.raises(ValueError, match="1785"):
        tx.send(0xEF00, bytes(1786), 0x13, 0x20, 0.0)
    a = tx.send(0xFECA, PAYLOAD, 0x13, 0xFF, 0.0)
    b = tx.send(0xFEDA, PAYLOAD, 0x13, 0xFF, 0.0)
    assert len(a) == 1 and b == []  # the second BAM waits for the first
    out = []
    t = 0.0
    while tx.busy:
        t = round(t + 0.05, 3)
        out += tx.poll(t)
    bams = [f for f in out if _cm(f) == 32]
    assert len(bams) == 1 and bytes(bams[0].data[5:]) == b"\xda\xfe\x00"
    rx = Transport(0x20)
    big = frame(PGN_TP_CM, bytes([RTS, 0xFA, 0x06, 255, 255, 0, 0xEF, 0]), 0x13, 0x20, 7)
    (ab,) = rx.receive(big, 0.0)  # 1786 bytes announced
    assert ab.data[1] == AbortReason.TOO_LARGE


def test_j1939_sniffer_reassembles_a_connection_between_two_others():
    tx, rx, spy = Transport(0x13), Transport(0x20, max_per_cts=2), Transport(sniff=True)
    wire = _exchange(tx, rx, tx.send(0xEF00, PAYLOAD, 0x13, 0x20, 0.0), 0.0)
    for f in wire:
        assert spy.receive(f, 0.0) == []  # it never sends
    (pg,) = spy.take()
    assert pg.data == PAYLOAD and (pg.sa, pg.da) == (0x13, 0x20)
