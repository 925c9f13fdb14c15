"""The firmware's J1939 layer in virtual time: multi-DTC DM1 by BAM, the DBC's DM1 fields,
filters that follow the held address, the NAME-seeded Cannot Claim delay, address moves."""

from __future__ import annotations

import can

from dbc import Codec
from dbc.address_claim import NULL, AddressClaimer, Name, claim_frame, request_frame
from dbc.address_layer import J1939Layer, J1939Node
from dbc.dm1 import PGN_DM1, Dtc, decode_dm1, encode_dm1
from dbc.transport import Transport
from firmware_sim import status_tx
from firmware_sim.cutoff_logic import ExitReason
from firmware_sim.node import FirmwareNode


def _run(fw, t0, t1, inbox=()):
    out = []
    inbox = sorted(inbox, key=lambda x: x[0])
    k = round(t0 * 1000)
    while k * 1e-3 <= t1 + 1e-12:
        t = k * 1e-3
        while inbox and inbox[0][0] <= t:
            fw.receive(inbox.pop(0)[1], t)
        out += [f for f in fw.step(t) if f.channel == "tractor"]
        k += 1
    return out


def test_j1939_firmware_sends_a_multi_dtc_dm1_by_bam_and_clamps_nothing():
    fw = FirmwareNode()
    fw.hang_main_loop(0.3)  # the watchdog trips; no sensor has ever been heard either
    frames = _run(fw, 0.0, 2.5)
    spy = Transport(sniff=True)
    for f in frames:
        spy.receive(f, f.timestamp)
    dm1s = [pg for pg in spy.take() if pg.pgn == PGN_DM1]
    assert dm1s and all(pg.via == "bam" and pg.sa == 0x13 for pg in dm1s)
    doc = decode_dm1(dm1s[-1].data)
    got = [(d["spn"], d["fmi"]) for d in doc["dtcs"]]
    assert got[0] == (ExitReason.WATCHDOG.spn, ExitReason.WATCHDOG.fmi)  # the latched fault
    assert (ExitReason.LVDT_TIMEOUT.spn, 9) in got and (ExitReason.ENGINE_TIMEOUT.spn, 9) in got
    assert len(dm1s[-1].data) == 2 + 4 * len(got) and len(got) >= 3
    assert doc["lamps"]["amber_warning"] == 1 and set(doc["flash"].values()) == {3}
    assert all(d["oc"] == 1 for d in doc["dtcs"])  # each active once
    rep = fw.report()
    assert rep["defects"] == [] and rep["tx_clamped"] == {}


def test_j1939_single_frame_dm1_from_the_dbc_equals_j1939_73_bytes():
    c = Codec("tractor", node="SteeringController")
    for dtc in (None, Dtc(520192, 9, 3)):
        m = c.encode("DM1", status_tx.dm1(dtc))
        lamps, flash = status_tx.dm1_lamps(dtc is not None)
        assert bytes(m.data) == encode_dm1([dtc] if dtc else [], lamps, flash)
    assert sum(c.clamped.values()) == 0  # the flash fields' 3 fits the DBC range now
    assert bytes(c.encode("DM1", status_tx.dm1(None)).data)[:2] == b"\x00\xff"


def test_j1939_firmware_filters_follow_the_held_address():
    fw = FirmwareNode()
    fw.j1939.set_claim(True)
    winner = Name(identity_number=1, function=130, vehicle_system=1)  # lower NAME than ours
    req_to_us = request_frame(0xFEDA, 0x2A, da=0x13)
    inbox = [(0.4, claim_frame(winner, 0x13)), (0.8, req_to_us),
             (0.9, request_frame(0xEE00, 0x2A))]  # fmt: skip
    for _, m in inbox:
        m.channel = "tractor"
    ctrl = fw.mcu.can["tractor"]
    assert ctrl.accepts(req_to_us)
    frames = _run(fw, 0.0, 1.2, inbox)
    assert fw.j1939.claimer.state == "cannot_claim"
    assert not ctrl.accepts(req_to_us)  # 0x13 is not ours any more: filtered in hardware
    assert fw.j1939.requests.get("answered", 0) == 0
    ext = [f for f in frames if f.is_extended_id]
    assert {f.arbitration_id for f in ext if f.timestamp > 0.45} == {0x18EEFFFE}
    assert len([f for f in ext if f.arbitration_id == 0x18EEFFFE]) == 2  # Cannot Claim, answer
    assert sum(fw.j1939.suppressed.values()) > 0


def test_j1939_cannot_claim_delay_is_pseudo_random_from_the_name():
    delays = []
    for ident in range(40):
        c = AddressClaimer(Name(identity_number=ident + 10), 0x13)
        c.start(0.0)
        c.receive(claim_frame(Name(identity_number=1), 0x13), 0.0)
        c2 = AddressClaimer(Name(identity_number=ident + 10), 0x13)
        c2.start(0.0)
        c2.receive(claim_frame(Name(identity_number=1), 0x13), 0.0)
        assert c._cannot_at == c2._cannot_at  # the same NAME, the same delay
        delays.append(c._cannot_at)
    assert min(delays) >= 0.0 and max(delays) <= 0.153 + 1e-12
    assert len(set(delays)) > 20  # spread, not one fixed value


class _Talker:
    name, period, buses = "talker", 1e-3, ("tractor",)

    def step(self, t):
        return [
            can.Message(timestamp=t, arbitration_id=0x18FF4013, data=bytes(8), channel="tractor")
        ]

    def receive(self, msg, t):
        pass


def test_j1939_moved_address_is_used_for_every_frame_and_reported_to_the_filters():
    seen = []
    name = Name(identity_number=9, arbitrary_address_capable=1)
    layer = J1939Layer(name, 0x80, claim=True, on_address=seen.append)
    node = J1939Node(_Talker(), layer)
    out = node.step(0.0)
    node.receive(claim_frame(Name(identity_number=1), 0x80), 0.1)  # a stronger NAME takes 0x80
    for k in range(1, 500):
        out += node.step(k * 1e-3 + 0.1)
    moved = layer.claimer.address
    assert 128 <= moved <= 247 and moved != 0x80 and seen == [moved]
    late = [f for f in out if f.timestamp > 0.36 and f.arbitration_id >> 8 & 0xFFFF == 0xFF40]
    assert late and {f.arbitration_id & 0xFF for f in late} == {moved}
    assert not [
        f for f in out if f.arbitration_id & 0xFF == 0x80 and f.arbitration_id >> 16 != 0x18EE
    ]
    # after the move: 250 ms of silence before normal traffic from the new address
    quiet = [f for f in out if 0.1 < f.timestamp < 0.349 and f.arbitration_id >> 16 != 0x18EE]
    assert quiet == [] and NULL not in seen


def test_j1939_hil_firmware_claims_on_a_virtual_bus_with_claim(capsys):
    import json

    from tools.cli import main

    args = ["hil", "firmware", "--interface", "virtual", "--claim", "--duration", "0.6", "--json"]
    args.append("--ignore-preflight")  # about the claim, not whether a loaded machine holds 1 ms
    assert main(args) == 0
    out = capsys.readouterr().out
    rep = json.loads(out[out.index("{") :])["address_claim"]
    assert rep["claim"] and rep["state"] == "claimed" and rep["address"] == 0x13
    assert [ev for _, ev, _ in rep["log"]] == ["claim", "claimed"]
    assert rep["suppressed_frames"]["claiming"] > 0  # held back during the 250 ms
