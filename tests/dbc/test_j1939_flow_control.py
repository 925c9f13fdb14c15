"""J1939-21 connection-mode flow control between two stacks in virtual time: the receiver's
CTS(0) hold repeated within Th, the sender's T4 after a hold, the reassembly buffer, and the
abort reasons 2 (resources), 4 (CTS during a block) and 6 (data while held)."""

import itertools

import can
import pytest

from dbc.transport import (
    ABORT,
    CTS,
    EOMA,
    PGN_TP_CM,
    PGN_TP_DT,
    T4_S,
    TH_S,
    AbortReason,
    Transport,
)

PAYLOAD = bytes(range(1, 31))  # 30 bytes: 5 packets
PGN = 0xEF00


def _ctrl(f: can.Message) -> int | None:
    return f.data[0] if (f.arbitration_id >> 8) & 0xFF00 == PGN_TP_CM else None


def _is_dt(f: can.Message) -> bool:
    return (f.arbitration_id >> 8) & 0xFF00 == PGN_TP_DT


class Wire:
    """Transports on one wire in virtual time: every frame goes to every other stack at once;
    ``run`` polls them all every ``dt``. Every frame is kept, with its time."""

    def __init__(self, *stacks: Transport) -> None:
        self.stacks = stacks
        self.frames: list[tuple[float, Transport, can.Message]] = []

    def put(self, src: Transport, frames, t: float) -> None:
        pending = [(src, f) for f in frames]
        while pending:
            s, f = pending.pop(0)
            self.frames.append((t, s, f))
            for dst in self.stacks:
                if dst is not s:
                    pending += [(dst, r) for r in dst.receive(f, t)]

    def run(self, t0: float, t1: float, dt: float = 0.01) -> None:
        k = 0
        while (t := round(t0 + k * dt, 6)) <= t1:
            for s in self.stacks:
                self.put(s, s.poll(t), t)
            k += 1

    def sent_by(self, src: Transport, ctrl: int | None = None):
        return [
            (t, f) for t, s, f in self.frames if s is src and (ctrl is None or _ctrl(f) == ctrl)
        ]


def test_j1939_receiver_holds_with_cts0_within_th_and_the_sender_waits():
    tx, rx, spy = Transport(0x13), Transport(0x20, max_per_cts=2), Transport(sniff=True)
    w = Wire(tx, rx, spy)
    rx.hold(True, 0.0)  # the application cannot take data now
    w.put(tx, tx.send(PGN, PAYLOAD, 0x13, 0x20, 0.0), 0.0)
    w.run(0.0, 2.0)
    holds = [t for t, f in w.sent_by(rx, CTS)]
    assert all(f.data[1] == 0 for _, f in w.sent_by(rx, CTS))  # only CTS(0) while held
    gaps = [b - a for a, b in itertools.pairwise(holds)]
    assert len(holds) == 6 and max(gaps) < TH_S  # at 0, 0.4, ..., 2.0 s: within Th
    assert not tx.aborts and not rx.aborts and not any(_is_dt(f) for _, _, f in w.frames)
    w.put(rx, rx.hold(False, 2.005), 2.005)  # it can take data again: CTS(2)
    w.run(2.01, 2.1)
    (pg,) = rx.take()
    assert pg.data == PAYLOAD and not tx.busy and not rx.busy
    assert [f.data[1] for _, f in w.sent_by(rx, CTS)][-3:] == [2, 2, 1]
    (seen,) = spy.take()  # an observer follows the held connection too (monitor, logs)
    assert seen.data == PAYLOAD and not w.sent_by(spy)


def test_j1939_sender_honours_a_hold_for_t4_then_aborts_with_timeout():
    # a receiver that holds but does not repeat its CTS(0) in time (every 2 s > T4)
    tx, rx = Transport(0x13), Transport(0x20, hold_repeat_s=2.0)
    w = Wire(tx, rx)
    rx.hold(True, 0.0)
    w.put(tx, tx.send(PGN, PAYLOAD, 0x13, 0x20, 0.1), 0.1)
    w.run(0.1, 1.5, dt=0.001)
    ((t_ab, ab),) = w.sent_by(tx, ABORT)
    assert ab.data[1] == AbortReason.TIMEOUT and bytes(ab.data[5:]) == b"\x00\xef\x00"
    assert t_ab == pytest.approx(0.1 + T4_S, abs=0.0015)  # T4 after the CTS(0), not T3
    assert rx.aborts[-1][1:] == ("peer_aborted_receive", PGN, 0x13, 3) and not rx.busy


def test_j1939_receiver_holds_in_the_middle_of_a_transfer():
    tx, rx = Transport(0x13), Transport(0x20, max_per_cts=2)
    w = Wire(tx, rx)
    (rts,) = tx.send(PGN, PAYLOAD, 0x13, 0x20, 0.0)
    (cts,) = rx.receive(rts, 0.0)
    rx.hold(True, 0.0)  # after the first CTS: the block ends in a hold
    w.put(rx, [cts], 0.0)
    assert [f.data[1] for _, f in w.sent_by(rx, CTS)] == [2, 0]  # CTS(0) after packets 1-2
    w.run(0.0, 1.5)
    assert not tx.aborts and tx.busy
    w.put(rx, rx.hold(False, 1.5), 1.5)
    (pg,) = rx.take()
    assert pg.data == PAYLOAD and [f.data[2] for _, f in w.sent_by(rx, CTS)][-2:] == [3, 5]


def test_j1939_reassembly_buffer_holds_a_second_connection_until_the_first_is_done():
    a, b = Transport(0x13), Transport(0x14)
    rx = Transport(0x20, rx_buffer=40, max_per_cts=1)
    w = Wire(a, b, rx)
    (rts_a,) = a.send(PGN, PAYLOAD, 0x13, 0x20, 0.0)
    (rts_b,) = b.send(PGN, PAYLOAD, 0x14, 0x20, 0.0)
    (cts_a,) = rx.receive(rts_a, 0.0)
    (hold_b,) = rx.receive(rts_b, 0.0)  # 30 + 30 > 40 bytes: b waits
    assert (cts_a.data[1], hold_b.data[1]) == (1, 0)
    w.put(rx, [cts_a, hold_b], 0.0)  # a's whole message goes through, then b is released
    done = rx.take()
    assert [pg.sa for pg in done] == [0x13, 0x14] and all(pg.data == PAYLOAD for pg in done)
    assert not rx.aborts and not rx.busy
    # a message larger than the whole buffer can never be taken: abort, reason 2
    (rts,) = a.send(PGN, bytes(50), 0x13, 0x20, 1.0)
    (ab,) = rx.receive(rts, 1.0)
    assert list(ab.data[:2]) == [ABORT, AbortReason.RESOURCES]


def test_j1939_a_hold_that_lasts_too_long_ends_with_reason_2():
    tx, rx = Transport(0x13), Transport(0x20, max_hold_s=1.0)
    w = Wire(tx, rx)
    rx.hold(True, 0.0)
    w.put(tx, tx.send(PGN, PAYLOAD, 0x13, 0x20, 0.0), 0.0)
    w.run(0.0, 1.5)
    ((t_ab, ab),) = w.sent_by(rx, ABORT)
    assert ab.data[1] == AbortReason.RESOURCES and t_ab == pytest.approx(1.2, abs=0.011)
    assert not tx.busy and tx.aborts[-1][1:] == ("peer_aborted_send", PGN, 0x20, 2)


def test_j1939_data_while_held_aborts_with_reason_6():
    tx, rx = Transport(0x13), Transport(0x20)
    rx.hold(True, 0.0)
    (rts,) = tx.send(PGN, PAYLOAD, 0x13, 0x20, 0.0)
    rx.receive(rts, 0.0)
    go = can.Message(
        arbitration_id=0x1CEC1320, data=bytes([CTS, 5, 1, 255, 255, 0, 0xEF, 0])
    )  # a CTS the receiver never sent: the sender starts although the receiver holds
    dts = tx.receive(go, 0.0)
    (ab,) = rx.receive(dts[0], 0.01)
    assert list(ab.data[:2]) == [ABORT, AbortReason.UNEXPECTED_DT] and not rx.busy


def test_j1939_paced_sender_aborts_on_a_cts_during_its_block_with_reason_4():
    tx, rx = Transport(0x13, dt_gap_s=0.05), Transport(0x20)
    w = Wire(tx, rx)
    w.put(tx, tx.send(PGN, PAYLOAD, 0x13, 0x20, 0.0), 0.0)
    w.run(0.0, 0.5)
    (pg,) = rx.take()  # paced packets 50 ms apart, one block of 5
    dts = [t for t, s, f in w.frames if s is tx and _is_dt(f)]
    gaps = [b - a for a, b in itertools.pairwise(dts)]
    assert pg.data == PAYLOAD and len(dts) == 5 and all(0.05 - 1e-9 <= g <= 0.0601 for g in gaps)
    assert [_ctrl(f) for _, f in w.sent_by(rx) if _ctrl(f)] == [CTS, EOMA]
    # a CTS while packets 2-5 are still to go out
    tx = Transport(0x13, dt_gap_s=0.05)
    assert len(tx.send(PGN, PAYLOAD, 0x13, 0x20, 0.0)) == 1  # the RTS
    cts = can.Message(arbitration_id=0x1CEC1320, data=bytes([CTS, 5, 1, 255, 255, 0, 0xEF, 0]))
    assert len(tx.receive(cts, 0.0)) == 1
    assert len(tx.poll(0.05)) == 1
    (ab,) = tx.receive(cts, 0.06)
    assert list(ab.data[:2]) == [ABORT, AbortReason.CTS_WHILE_DT] and not tx.busy


def test_j1939_abort_all_ends_both_roles_with_reason_2():
    tx, rx = Transport(0x13), Transport(0x20)
    (rts,) = tx.send(PGN, PAYLOAD, 0x13, 0x20, 0.0)
    rx.receive(rts, 0.0)
    assert len(rx.send(0xEF00, PAYLOAD, 0x20, 0x13, 0.0)) == 1  # an RTS back to 0x13
    out = rx.abort_all(AbortReason.RESOURCES, 0.1)
    assert sorted((f.arbitration_id, f.data[1]) for f in out) == [(0x1CEC1320, 2)] * 2
    assert not rx.busy
