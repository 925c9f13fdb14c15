"""The firmware's J1939-73 diagnostic side and J1939-81 Commanded Address in virtual time, against
a service tool node on the tractor bus: DM2 on request, DM3/DM11 clears with ACK/NACK (PGN
59392), DM13 stop/start broadcast with its 6 s timeout, and a commanded address move."""

from __future__ import annotations

import can
import pytest

from dbc.address_claim import PGN_COMMANDED_ADDRESS, Name, request_frame
from dbc.dm1 import PGN_DM1, PGN_DM2, PGN_DM3, PGN_DM11, decode_dm1
from dbc.dm13 import HOLD_TIMEOUT_S, PGN_DM13, START, STOP, BroadcastControl, dm13
from dbc.requests import PGN_ACK, PGN_SOFTWARE_ID
from dbc.transport import PGN_TP_CM, PGN_TP_DT, RTS, AbortReason, Transport, frame, pgn_of
from firmware_sim.cutoff_logic import ExitReason
from firmware_sim.dtc_memory import DtcMemory
from tests.helpers import rig

TOOL = 0x2A
SA = 0x13
LVDT_OOR = (ExitReason.LVDT_OUT_OF_RANGE.spn, ExitReason.LVDT_OUT_OF_RANGE.fmi)


class ServiceTool:
    """A diagnostic tool at 0x2A: sends what it is told at its next step, answers transport
    sessions to it, keeps every tractor frame and every parameter group it completes."""

    name, period, buses = "service_tool", 1e-3, ("tractor",)

    def __init__(self) -> None:
        self.tp = Transport(TOOL)
        self.spy = Transport(sniff=True)  # every reassembled group on the bus
        self.queue: list[can.Message] = []
        self.frames: list[can.Message] = []
        self.pgs = []
        self.t = 0.0

    def send(self, pgn: int, data: bytes, da: int = 0xFF) -> None:
        self.queue += self.tp.send(pgn, data, TOOL, da, self.t)

    def request(self, pgn: int, da: int = SA) -> None:
        self.queue.append(request_frame(pgn, TOOL, da, self.t))

    def step(self, t: float) -> list[can.Message]:
        self.t = t
        out, self.queue = self.queue + self.tp.poll(t), []
        for m in out:
            m.channel = "tractor"
        return out

    def receive(self, msg: can.Message, t: float) -> None:
        self.frames.append(msg)
        if (msg.arbitration_id >> 16) & 0xFF in (PGN_TP_CM >> 8, PGN_TP_DT >> 8):
            self.queue += self.tp.receive(msg, t)
            self.spy.receive(msg, t)
            self.tp.take()  # the spy has them too
            self.pgs += [pg for pg in self.spy.take() if pg.sa != TOOL]

    def acks(self, since: float = 0.0) -> list[tuple[int, int, int, int]]:
        """(source, control byte, requester, PGN) of every Acknowledgement after ``since``."""
        return [
            (pgn_of(f)[2], f.data[0], f.data[4], int.from_bytes(f.data[5:8], "little"))
            for f in self.frames
            if pgn_of(f)[0] == PGN_ACK and f.timestamp > since
        ]

    def answers(self, pgn: int, since: float = 0.0) -> list[bytes]:
        """Data of every ``pgn`` group from the controller after ``since`` (frame or TP)."""
        single = [bytes(f.data) for f in self.frames if pgn_of(f)[0] == pgn and f.timestamp > since]
        return single + [pg.data for pg in self.pgs if pg.pgn == pgn and pg.t > since]

    def from_controller(self, t0: float, t1: float, sa: int = SA) -> list[can.Message]:
        return [
            f
            for f in self.frames
            if f.is_extended_id and f.arbitration_id & 0xFF == sa and t0 < f.timestamp <= t1
        ]


def _setup():
    tool = ServiceTool()
    fw, pl, ex = rig(extra_nodes=(tool,))
    return fw, pl, ex, tool


def _dtcs(data: bytes) -> list[tuple[int, int, int]]:
    return [(d["spn"], d["fmi"], d["oc"]) for d in decode_dm1(data)["dtcs"]]


def _fault(fw, pl, ex, t: float) -> None:
    """An LVDT out of range from t: FAULT latches within 0.1 s; the cause then goes away."""
    pl.lvdt_override = 0.006
    ex.run(t + 0.1)
    assert fw.report()["state"] == "FAULT"
    pl.lvdt_override = None


def test_j1939_dm2_dm3_dm11_through_one_dtc_memory_with_ack_and_nack():
    fw, pl, ex, tool = _setup()
    ex.run(0.5)
    assert fw.report()["state"] == "ENGAGED"
    tool.request(PGN_DM11)
    tool.request(PGN_DM3)
    ex.run(0.6)  # while steering: both refused
    assert tool.acks() == [(SA, 1, TOOL, PGN_DM11), (SA, 1, TOOL, PGN_DM3)]
    _fault(fw, pl, ex, 0.6)
    tool.request(PGN_DM1)
    ex.run(0.8)
    assert _dtcs(tool.answers(PGN_DM1, 0.7)[-1])[0] == (*LVDT_OOR, 1)
    fw.request_reset()
    ex.run(0.9)
    assert fw.report()["state"] == "READY"
    tool.request(PGN_DM2)
    ex.run(1.0)  # DM2: the fault is previously active now, with its occurrence count
    (dm2,) = tool.answers(PGN_DM2)
    assert _dtcs(dm2)[0] == (*LVDT_OOR, 1) and decode_dm1(dm2)["lamps"]["amber_warning"] == 0
    # the same fault again: its count goes on (2); it is active, so not in DM2
    fw.set_engage_switch(False)
    ex.run(1.05)
    fw.set_engage_switch(True)
    ex.run(1.3)
    assert fw.report()["state"] == "ENGAGED"
    _fault(fw, pl, ex, 1.3)
    tool.request(PGN_DM1)
    tool.request(PGN_DM2)
    ex.run(1.5)
    assert _dtcs(tool.answers(PGN_DM1, 1.4)[-1])[0] == (*LVDT_OOR, 2)
    assert LVDT_OOR not in [d[:2] for d in _dtcs(tool.answers(PGN_DM2, 1.4)[-1])]
    # DM11 in FAULT: the active DTCs' data are erased, ACK; the latch holds, so the fault is
    # found again at once with a count of 1, and the controller stays in FAULT
    tool.request(PGN_DM11)
    ex.run(1.55)
    tool.request(PGN_DM1)
    ex.run(1.65)
    assert tool.acks(1.5) == [(SA, 0, TOOL, PGN_DM11)]
    assert _dtcs(tool.answers(PGN_DM1, 1.55)[-1])[0] == (*LVDT_OOR, 1)
    assert fw.report()["state"] == "FAULT"
    # after a reset: DM2 has it; a global DM3 clears it without an Acknowledgement
    fw.request_reset()
    ex.run(1.75)
    tool.request(PGN_DM2)
    ex.run(1.85)
    assert (*LVDT_OOR, 1) in _dtcs(tool.answers(PGN_DM2, 1.75)[-1])
    tool.request(PGN_DM3, da=0xFF)
    ex.run(1.9)
    tool.request(PGN_DM2)
    ex.run(2.0)
    assert tool.acks(1.85) == [] and _dtcs(tool.answers(PGN_DM2, 1.9)[-1]) == []
    assert fw.report()["j1939"]["requests"]["executed"] == 2
    assert fw.report()["j1939"]["requests"]["refused"] == 2


def test_j1939_dtc_memory_counts_occurrences_across_activations():
    mem = DtcMemory()
    a, b = ExitReason.LVDT_OUT_OF_RANGE, ExitReason.WATCHDOG
    assert [d.oc for d in mem.update(None, a, None)] == [1]
    assert mem.update(None, None, None) == [] and [d.oc for d in mem.previously_active()] == [1]
    assert [d.oc for d in mem.update(None, a, None)] == [2] and mem.previously_active() == []
    mem.update(None, b, None)  # a leaves, b comes: a is previously active, b active
    assert [(d.spn, d.oc) for d in mem.previously_active()] == [(a.spn, 2)]
    assert mem.clear_active() == 1 and mem.clear_previous() == 1
    assert mem.previously_active() == [] and [d.oc for d in mem.update(None, b, None)] == [1]


def test_j1939_dm13_stops_the_broadcasts_for_6_s_and_start_resumes_them():
    fw, _, ex, tool = _setup()
    ex.run(0.5)
    tool.send(PGN_DM13, dm13(current=STOP, suspend=0), da=0xFF)
    ex.run(3.0)
    tool.request(PGN_DM1)  # requests are still answered
    ex.run(7.0)
    quiet = tool.from_controller(0.52, 0.5 + HOLD_TIMEOUT_S - 0.01)
    kinds = [pgn_of(f)[0] for f in quiet]
    assert set(kinds) == {0xEF00, PGN_DM1}  # the spool set-point to the valve, and the answer
    assert kinds.count(PGN_DM1) == 1
    back = tool.from_controller(0.5 + HOLD_TIMEOUT_S, 7.0)
    assert {0xFF40, 0xAC00} <= {pgn_of(f)[0] for f in back}
    assert fw.suspended_broadcasts > 100
    log = [ev for _, ev in fw.j1939.dm13.log]
    assert log == ["stop", "timeout"]
    assert fw.j1939.dm13.log[1][0] == pytest.approx(0.5 + HOLD_TIMEOUT_S, abs=0.02)
    # a stop, then a start command: broadcasts come back at once
    tool.send(PGN_DM13, dm13(network1=STOP), da=SA)
    ex.run(7.5)
    tool.send(PGN_DM13, dm13(network1=START), da=SA)
    ex.run(7.8)

    def status(t0, t1):
        return [f for f in tool.from_controller(t0, t1) if f.arbitration_id >> 8 == 0x18FF40]

    assert status(7.05, 7.5) == [] and len(status(7.5, 7.8)) >= 2


def test_j1939_dm13_hold_signal_temporary_duration_and_other_networks():
    bc = BroadcastControl()
    bc.receive(dm13(current=STOP, suspend=0), 0.0)
    bc.receive(dm13(hold=0), 5.0)  # the tool's hold, 5 s later
    assert bc.suspended(10.9) and not bc.suspended(11.0)  # 6 s after the last hold
    bc.receive(dm13(network1=STOP, suspend=2, duration_s=20), 12.0)  # temporary, 20 s
    assert bc.suspended(31.9) and not bc.suspended(32.0)
    bc.receive(bytes([0xFF, 0xFC, 0xFF, 0xF0, 0xFF, 0xFF, 0xFF, 0xFF]), 40.0)  # network #2 only
    assert not bc.suspended(40.1)
    bc.receive(dm13(current=START, network1=STOP), 41.0)  # the current data link wins
    assert not bc.suspended(41.1)
    assert [e for _, e in bc.log] == ["stop", "hold", "timeout", "stop", "timeout"]
    bc.receive(b"\x00\x00", 42.0)  # malformed: ignored
    assert not bc.suspended(42.0)


def test_j1939_commanded_address_moves_the_controller_and_aborts_its_sessions():
    fw, _, ex, tool = _setup()
    ex.run(0.3)
    # an open connection to the controller (the tool never sends the data it announced)
    tool.queue.append(frame(PGN_TP_CM, bytes([RTS, 20, 0, 3, 255, 0xCA, 0xFE, 0]), TOOL, SA, 7))
    other = Name(identity_number=77).to_bytes() + bytes([0x1D])
    tool.send(PGN_COMMANDED_ADDRESS, other)  # another NAME: ignored
    ex.run(0.5)
    assert fw.j1939.claimer.address == SA
    tool.send(PGN_COMMANDED_ADDRESS, Name.for_steering_controller().to_bytes() + bytes([0x1C]))
    ex.run(0.7)
    tool.request(PGN_SOFTWARE_ID, da=SA)  # the old address: filtered, no answer
    ex.run(1.0)
    tool.request(PGN_SOFTWARE_ID, da=0x1C)
    ex.run(1.3)
    log = fw.j1939.claimer.log
    t_cmd = next(t for t, ev, a in log if ev == "commanded" and a == 0x1C)
    assert [ev for _, ev, _ in log] == ["assumed", "commanded", "claim", "claimed"]
    # the session of 0x13 aborted from 0x13 with reason 2, and the claim from 0x1C
    aborts = [f for f in tool.frames if f.arbitration_id == 0x1CEC2A13 and f.data[0] == 255]
    assert [f.data[1] for f in aborts] == [AbortReason.RESOURCES]
    claim = next(f for f in tool.frames if f.arbitration_id == 0x18EEFF1C)
    assert bytes(claim.data) == Name.for_steering_controller().to_bytes()
    # sent at the same step (the claim, priority 6, wins the arbitration over the abort's 7)
    assert abs(aborts[0].timestamp - claim.timestamp) < 0.002
    after = [f for f in tool.from_controller(t_cmd, 1.3, sa=SA) if f not in aborts]
    assert [f for f in after if f.timestamp > t_cmd + 0.002] == []  # nothing from 0x13 now
    moved = tool.from_controller(t_cmd, 1.3, sa=0x1C)
    quiet = [f for f in moved if f.timestamp < t_cmd + 0.249 and f.arbitration_id >> 16 != 0x18EE]
    assert quiet == [] and len(moved) > 40  # 250 ms of silence, then normal traffic
    (sw,) = [pg for pg in tool.pgs if pg.pgn == PGN_SOFTWARE_ID]
    assert sw.sa == 0x1C and sw.t > 1.0
    assert fw.report()["j1939"]["address"] == 0x1C


def _bam(pgn: int, data: bytes, t0: float) -> list[tuple[float, can.Message]]:
    """The frames of a BAM from the tool, with the times they leave."""
    tx = Transport(TOOL)
    out = [(t0, f) for f in tx.send(pgn, data, TOOL, 0xFF, t0)]
    t = t0
    while tx.busy:
        t = round(t + 0.05, 6)
        out += [(t, f) for f in tx.poll(t)]
    return out


def test_j1939_commanded_address_gives_an_address_back_after_cannot_claim():
    from dbc.address_claim import claim_frame
    from dbc.address_layer import J1939Layer

    ours = Name.for_steering_controller()
    layer = J1939Layer(ours, SA, claim=True)
    layer.poll(0.0)
    layer.receive(claim_frame(Name(identity_number=1), SA), 0.1)  # a lower NAME wins 0x13
    out = layer.poll(0.3)
    assert layer.claimer.state == "cannot_claim" and layer.held(0.3) is None
    for t, f in _bam(PGN_COMMANDED_ADDRESS, ours.to_bytes() + bytes([254]), 0.4):
        layer.receive(f, t)  # 254 is no address: refused
    assert layer.claimer.state == "cannot_claim"
    for t, f in _bam(PGN_COMMANDED_ADDRESS, ours.to_bytes() + bytes([0x1E]), 0.6):
        layer.receive(f, t)
    t_cmd = t  # the BAM's last packet
    out = layer.poll(t_cmd)
    assert [f.arbitration_id for f in out] == [0x18EEFF1E]
    assert layer.held(t_cmd + 0.249) is None and layer.held(t_cmd + 0.251) == 0x1E  # 250 ms
    assert [ev for _, ev, _ in layer.claimer.log][-4:] == [
        "cannot_claim", "commanded_refused", "commanded", "claim",
    ]  # fmt: skip


def test_j1939_commanded_address_by_rts_cts_to_the_node():
    from dbc.address_layer import J1939Layer

    ours = Name.for_steering_controller()
    layer = J1939Layer(ours, SA)  # holds 0x13 without claiming (the co-simulation's way)
    layer.poll(0.0)
    tool = Transport(TOOL)
    pending = tool.send(PGN_COMMANDED_ADDRESS, ours.to_bytes() + bytes([0x20]), TOOL, SA, 0.1)
    wire = []
    while pending:  # RTS, CTS, DT, DT, EndOfMsgAck
        f = pending.pop(0)
        wire.append(f)
        if f.arbitration_id & 0xFF == TOOL:
            layer.receive(f, 0.1)
            pending += layer.poll(0.1)
        else:
            pending += tool.receive(f, 0.1)
    assert [f.data[0] for f in wire if pgn_of(f)[0] == PGN_TP_CM] == [16, 17, 19]
    assert layer.claimer.address == 0x20 and not tool.busy
    assert [f.arbitration_id for f in layer.poll(0.2)] == [] and layer.held(0.36) == 0x20
