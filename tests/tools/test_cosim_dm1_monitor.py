"""The closed loop's DM1 record (CosimResult.dm1): single-frame DM1s and those of several DTCs,
which J1939-73 sends by the transport protocol (BAM, J1939-21), each DTC recorded when the set
of active DTCs changes."""

from __future__ import annotations

import can

from dbc.dm1 import PGN_DM1, Dtc, encode_dm1
from dbc.transport import Transport
from tools.cosim.engine import _StatusMonitor

SA = 0x13  # the steering controller


def _single(dtc: Dtc | None, t: float) -> can.Message:
    data = encode_dm1([dtc] if dtc else [], (1 if dtc else 0, 0, 0, 0))
    return can.Message(
        timestamp=t,
        arbitration_id=(6 << 26) | (PGN_DM1 << 8) | SA,
        is_extended_id=True,
        data=data,
    )


def _bam(dtcs: list[Dtc], t0: float) -> list[can.Message]:
    tp = Transport(SA, channel="tractor")
    frames = list(tp.send(PGN_DM1, encode_dm1(dtcs, (0, 1, 0, 0)), SA, 255, t0))
    t = t0
    while tp.busy:
        t += 0.05
        frames += tp.poll(t)
    return frames


def test_dm1_of_several_dtcs_by_bam_is_recorded_dtc_by_dtc():
    mon = _StatusMonitor({})
    a, b = Dtc(520199, 12), Dtc(520192, 9)
    mon(_single(None, 0.9))
    mon(_single(a, 1.5))
    mon(_single(a, 1.6))  # the same set again: nothing new
    frames = _bam([a, b], 2.0)
    assert len(frames) >= 3  # TP.CM BAM and its TP.DT frames
    for f in frames:
        mon(f)
    mon(_single(None, 3.0))
    got = [(spn, fmi) for _, spn, fmi in mon.dm1]
    assert got == [(0, 0), (520199, 12), (520199, 12), (520192, 9), (0, 0)], mon.dm1
    t_bam = [t for t, *_ in mon.dm1][2:4]
    assert t_bam[0] == t_bam[1] and t_bam[0] > 2.0  # when the last TP.DT completed it
