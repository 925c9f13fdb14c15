"""End-to-end protection (CRC-8/SAE-J1850 + rolling counter) and the rejection reasons."""

from __future__ import annotations

import math

import can
import pytest

from dbc import Codec, load_database
from dbc.e2e import crc8_sae_j1850, e2e_crc

TRACTOR = load_database("tractor")
IO = load_database("steering_io")

PROTECTED = {
    "tractor": ["EHPV_SpoolSetpoint", "WheelAngleLeft", "WheelAngleRight", "GuidanceSystemCmd"],
    "steering_io": ["LVDT", "SolenoidDrive", "CutoffCommand"],
}


def test_crc8_sae_j1850_check_value():
    # the catalogue's check value of CRC-8/SAE-J1850 (poly 0x1D, init 0xFF, xorout 0xFF)
    assert crc8_sae_j1850(b"123456789") == 0x4B


@pytest.mark.parametrize("bus", ["tractor", "steering_io"])
def test_safety_messages_are_protected_with_distinct_data_ids(bus):
    db = load_database(bus)
    ids = []
    for name in PROTECTED[bus]:
        m = db.message(name)
        assert m.e2e_mode and m.data_id and m.counter is not None and m.checksum_byte >= 0
        ids.append(m.data_id)
    assert len(set(ids)) == len(ids)


def test_checksum_covers_data_id():
    tx = Codec(TRACTOR)
    f = tx.encode("WheelAngleLeft", {"WheelAngle": 0.1})
    m = TRACTOR.message("WheelAngleLeft")
    assert f.data[m.checksum_byte] == e2e_crc(m.data_id, bytes(f.data[:7]))
    assert f.data[m.checksum_byte] != e2e_crc(m.data_id + 1, bytes(f.data[:7]))


def _lvdt(tx, t, x=1e-3):
    return tx.encode("LVDT", {"SpoolPosition": x, "LvdtFault": 0}, t=t)


def test_counter_sequence_and_rejections():
    tx, rx = Codec(IO, "ValveIO"), Codec(IO, "SteeringController")
    frames = [_lvdt(tx, k * 1e-3) for k in range(40)]
    assert [f.data[2] & 0xF for f in frames[:17]] == [*range(16), 0]
    # normal sequence
    for k in range(5):
        assert rx.decode(frames[k], k * 1e-3) is not None
    # repeated frame
    assert rx.decode(frames[4], 4.5e-3) is None
    assert rx.rejections["counter_repeat"] == 1
    # two lost frames: within tolerance (max delta 3)
    assert rx.decode(frames[7], 7e-3) is not None
    # five lost: jump, rejected; the next consecutive frame is accepted again
    assert rx.decode(frames[13], 8e-3) is None
    assert rx.rejections["counter_jump"] == 1
    assert rx.decode(frames[14], 9e-3) is not None
    # bad checksum
    bad = frames[15]
    bad.data = bytearray(bad.data)
    bad.data[0] ^= 0x10
    assert rx.decode(bad, 10e-3) is None
    assert rx.rejections["checksum"] == 1
    assert rx.decode(frames[16], 11e-3) is not None
    # timeout: silence longer than 5 ms, then the next frame re-synchronises
    assert rx.decode(frames[30], 30e-3) is not None
    assert rx.rejections["timeout"] == 1
    assert sum(rx.rejections.values()) == 4


def test_check_timeouts_counts_once_per_outage_and_age():
    tx, rx = Codec(TRACTOR, "NavigationController"), Codec(TRACTOR, "SteeringController")
    assert rx.age("GuidanceSystemCmd", 0.0) == math.inf
    rx.decode(tx.encode("GuidanceSystemCmd", {"Curvature": 0.0, "CurvatureCmdStatus": 1}), 0.0)
    assert rx.age("GuidanceSystemCmd", 0.1) == pytest.approx(0.1)
    assert rx.check_timeouts(0.1) == []
    assert rx.check_timeouts(0.16) == ["GuidanceSystemCmd"]  # ISO 11783-7: 150 ms stale
    assert rx.check_timeouts(0.5) == []
    d = rx.decode(tx.encode("GuidanceSystemCmd", {"Curvature": 0.0}, t=0.6), 0.6)
    assert d is not None and rx.rejections["timeout"] == 1


def test_cutoff_command_bit_flip_detected_everywhere():
    """Every single-bit corruption of a protected frame is caught by the CRC."""
    tx = Codec(IO, "SteeringController")
    f = tx.encode("CutoffCommand", {"CutoffOpen": 1, "OnOffSolenoid": 1})
    for byte in range(f.dlc):
        for bit in range(8):
            rx = Codec(IO)
            g = can.Message(arbitration_id=f.arbitration_id, is_extended_id=False, data=f.data)
            g.data = bytearray(f.data)
            g.data[byte] ^= 1 << bit
            assert rx.decode(g, 0.0) is None
            assert rx.rejections["checksum"] == 1


def test_bad_input_reasons():
    rx = Codec(TRACTOR)
    ok = Codec(TRACTOR).encode("EEC1", {"EngineSpeed": 100.0})
    cases = [
        (can.Message(arbitration_id=0x0CF00500, data=bytes(8)), "unknown_id"),
        (can.Message(arbitration_id=0x123, is_extended_id=False, data=bytes(8)), "unknown_id"),
        (can.Message(arbitration_id=ok.arbitration_id, data=bytes(ok.data[:6])), "bad_dlc"),
        (
            can.Message(arbitration_id=ok.arbitration_id, dlc=8, data=bytes(4), check=False),
            "truncated",
        ),
        (can.Message(is_error_frame=True), "error_frame"),
        (
            can.Message(arbitration_id=ok.arbitration_id, is_remote_frame=True, dlc=8),
            "remote_frame",
        ),
        (
            can.Message(
                arbitration_id=0x0CFF2055,
                data=Codec(TRACTOR).encode("WheelAngleLeft", {"WheelAngle": 0}).data,
            ),
            "unexpected_sa",
        ),
    ]
    for msg, reason in cases:
        before = rx.rejections[reason]
        assert rx.decode(msg, 0.0) is None, reason
        assert rx.rejections[reason] == before + 1, reason
    # out of range raw: the signal is missing, the rest of the frame stays usable
    d = rx.decode(can.Message(arbitration_id=0x0CF00400, data=bytes.fromhex("F0FC859B0FFFFF85")))
    assert d.signals["DriversDemandEngineTorque"] is None and rx.rejections["out_of_range"] == 1
    assert d.signals["EngineSpeed"] == pytest.approx(499.375 * math.pi / 30)
    # not even a frame
    assert rx.decode(None) is None and rx.rejections["malformed"] == 1
