"""The codec against the contract, the J1939 interop frames and cantools as the reference."""

from __future__ import annotations

import math

import can
import numpy as np
import pytest

from dbc import Codec, load_database
from dbc.errors import ConfigError
from dbc.units import from_si, to_si

TRACTOR = load_database("tractor")
IO = load_database("steering_io")

CONTRACT = {
    "tractor": {
        "EEC1": ["EngineSpeed"],
        "WBSD": ["WheelBasedSpeed", "WheelBasedDistance", "MachineDirection"],
        "VDC2": ["SteeringWheelAngle", "YawRate"],
        "GNSSPositionRapid": ["Latitude", "Longitude"],
        "GNSSCogSogRapid": ["SID", "CogReference", "COG", "SOG"],
        "GuidanceSystemCmd": ["Curvature", "CurvatureCmdStatus"],
        "GuidanceMachineStatus": [
            "EstimatedCurvature",
            "MechanicalLockout",
            "SteeringReadiness",
            "InputPositionStatus",
            "RequestResetCmdStatus",
            "GuidanceLimitStatus",
            "ExitReasonCode",
            "RemoteEngageSwitch",
        ],
        "DM1": ["SPN", "FMI", "OC", "AmberWarningLampStatus", "RedStopLampStatus"],
        "EHPV_SpoolSetpoint": ["SpoolSetpoint", "Counter", "Checksum"],
        "EHPV_SpoolStatus": ["SpoolPosition", "ValveState"],
        "WheelAngleLeft": ["WheelAngle", "Counter", "Checksum"],
        "WheelAngleRight": ["WheelAngle", "Counter", "Checksum"],
        "CutoffState": ["CutoffValveOpen", "OnOffSolenoidOn"],
        "SteeringControllerStatus": ["State", "ExitReason", "FusedAngle", "TargetAngle", "CpuLoad"],
    },
    "steering_io": {
        "LVDT": ["SpoolPosition", "Counter", "Checksum"],
        "SolenoidDrive": ["Drive", "Counter", "Checksum"],
        "CutoffCommand": ["CutoffOpen", "OnOffSolenoid", "Counter", "Checksum"],
        "DAQ_Hydraulics": ["PressureA", "PressureB", "FlowA", "FlowB"],
        "DAQ_Status": ["OilTemperature", "EngineSpeedDaq"],
    },
}


@pytest.mark.parametrize("bus", ["tractor", "steering_io"])
def test_contract_names_exist(bus):
    db = load_database(bus)
    assert db.name == bus
    for msg, sigs in CONTRACT[bus].items():
        m = db.message(msg)
        assert set(sigs) <= set(m.by_signal), (msg, set(sigs) - set(m.by_signal))


def test_bitrates_and_addresses():
    assert TRACTOR.bitrate == 250_000 and IO.bitrate == 1_000_000
    assert TRACTOR.extended and not IO.extended
    assert TRACTOR.nodes["SteeringController"] == 0x13
    assert TRACTOR.nodes["NavigationController"] == 0x1C
    assert TRACTOR.nodes["Engine"] == 0x00
    assert TRACTOR.cantools.get_message_by_name("EEC1").cycle_time == 10


def test_eec1_interop_frame():
    c = Codec(TRACTOR, node="SteeringController")
    msg = can.Message(arbitration_id=0x0CF00400, data=bytes.fromhex("F07D859B0FFFFF85"))
    d = c.decode(msg, 0.0)
    assert d is not None and d.name == "EEC1" and d.pgn == 0xF004 and d.sa == 0x00
    assert d.signals["EngineSpeed"] * 60 / (2 * math.pi) == pytest.approx(499.375, abs=1e-9)
    assert d.signals["DriversDemandEngineTorque"] == pytest.approx(0.0)
    assert d.signals["ActualEngineTorque"] == pytest.approx(0.08)
    # raw "not available" decodes as missing, not as a number
    assert d.signals["ControllingDeviceSA"] is None
    assert d.signals["EngineStarterMode"] is None
    assert d.signals["ActualEngineTorqueHighRes"] is None
    assert not c.rejections


def test_eec1_any_source_address_and_priority():
    c = Codec(TRACTOR)
    for fid in (0x0CF00401, 0x18F00400, 0x0CF004FE):
        d = c.decode(can.Message(arbitration_id=fid, data=bytes.fromhex("F07D859B0FFFFF85")))
        assert d is not None and d.name == "EEC1" and d.sa == fid & 0xFF
    assert not c.rejections


@pytest.mark.parametrize("fill", [b"\xff" * 5, b"\x00" * 5])
@pytest.mark.parametrize("fid", [0x0CAD131C, 0x0CAD2A80, 0x18AD1C26])
def test_guidance_from_third_party(fid, fill):
    """A real navigation controller sends bytes 4-8 0xFF (some makes 0x00): must decode."""
    c = Codec(TRACTOR, node="SteeringController")
    # curvature raw 32128 + 8 = +2 km^-1 (turning right), intended to steer
    raw = 32128 + 8
    data = bytes([raw & 0xFF, raw >> 8, 0xFD]) + fill
    d = c.decode(can.Message(arbitration_id=fid, data=data), 0.0)
    assert d is not None and d.name == "GuidanceSystemCmd"
    assert d.sa == fid & 0xFF and d.da == (fid >> 8) & 0xFF and d.pgn == 0xAD00
    assert d.signals["Curvature"] == pytest.approx(2e-3)
    assert d.signals["CurvatureCmdStatus"] == 1
    assert not d.protected and d.signals["Counter"] is None
    assert c.unprotected["GuidanceSystemCmd"] == 1 and not c.rejections


def test_guidance_straight_and_status_codes():
    c = Codec(TRACTOR)
    d = c.decode(can.Message(arbitration_id=0x0CAD131C, data=bytes.fromhex("807DFCFFFFFFFFFF")))
    assert d.signals["Curvature"] == 0.0 and d.signals["CurvatureCmdStatus"] == 0
    # status 2 = error, 3 = not available: missing
    for b3, want in ((0xFE, None), (0xFF, None)):
        d = c.decode(
            can.Message(arbitration_id=0x0CAD131C, data=bytes([0x80, 0x7D, b3]) + b"\xff" * 5)
        )
        assert d.signals["CurvatureCmdStatus"] is want


def test_guidance_between_ehpv_nodes_is_protected():
    nav = Codec(TRACTOR, node="NavigationController")
    sc = Codec(TRACTOR, node="SteeringController")
    f = nav.encode("GuidanceSystemCmd", {"Curvature": -0.004, "CurvatureCmdStatus": 1}, t=0.1)
    assert f.arbitration_id == 0x0CAD131C and f.is_extended_id and f.channel == "tractor"
    assert f.data[3:6] == b"\xff\xff\xff"  # J1939 padding where the standard reserves
    d = sc.decode(f, 0.1)
    assert d.protected and d.signals["Curvature"] == pytest.approx(-0.004)
    bad = bytearray(f.data)
    bad[0] ^= 0x04
    f2 = nav.encode("GuidanceSystemCmd", {"Curvature": -0.004, "CurvatureCmdStatus": 1}, t=0.2)
    f2.data = bad
    assert sc.decode(f2, 0.2) is None and sc.rejections["checksum"] == 1
    strict = Codec(TRACTOR, strict_e2e=True)
    third = can.Message(arbitration_id=0x0CAD131C, data=bytes.fromhex("807DFDFFFFFFFFFF"))
    assert strict.decode(third) is None and strict.rejections["checksum"] == 1


def test_machine_status_real_layout():
    sc = Codec(TRACTOR, node="SteeringController")
    f = sc.encode(
        "GuidanceMachineStatus",
        {
            "EstimatedCurvature": 0.0,
            "MechanicalLockout": 0,
            "SteeringReadiness": 1,
            "InputPositionStatus": 0,
            "RequestResetCmdStatus": 0,
            "GuidanceLimitStatus": 0,
            "ExitReasonCode": 3,
            "RemoteEngageSwitch": 1,
        },
    )
    assert f.arbitration_id == 0x0CAC1C13
    assert f.data[0:2] == bytes([0x80, 0x7D])  # raw 32128 = straight
    assert f.data[2] == 0b00_00_01_00  # SPN 5243 bits 1-2, 5242 bits 3-4, ...
    assert f.data[3] >> 5 == 0  # SPN 5726 bits 6-8
    assert f.data[4] == 3 | 1 << 6  # SPN 5725 bits 1-6, SPN 9726 bits 7-8
    assert f.data[5:] == b"\xff\xff\xff"


def test_pdu1_destination_and_source_override():
    c = Codec(TRACTOR, node="SteeringController")
    f = c.encode("EHPV_SpoolSetpoint", {"SpoolSetpoint": 1e-3, "SpoolEnable": 1})
    assert f.arbitration_id == 0x0CEF8A13
    f2 = c.encode("EHPV_SpoolSetpoint", {"SpoolSetpoint": 1e-3}, da=0x8B, sa=0x14)
    assert f2.arbitration_id == 0x0CEF8B14
    rx = Codec(TRACTOR, node="EHPV")
    d = rx.decode(f, 0)
    assert d.da == 0x8A and d.signals["SpoolSetpoint"] == pytest.approx(1e-3, abs=3.5e-6)


def test_proprietary_from_unexpected_sa_rejected():
    tx = Codec(TRACTOR)
    rx = Codec(TRACTOR)
    f = tx.encode("WheelAngleLeft", {"WheelAngle": 0.1}, sa=0x55)
    assert rx.decode(f) is None and rx.rejections["unexpected_sa"] == 1


def test_si_units_at_the_api():
    io = Codec(IO)
    f = io.encode(
        "DAQ_Hydraulics",
        {"PressureA": 150e5, "PressureB": 3e5, "FlowA": 20e-3 / 60, "FlowB": -20e-3 / 60},
    )
    d = Codec(IO).decode(f)
    assert d.signals["PressureA"] == pytest.approx(150e5)
    assert d.signals["FlowB"] == pytest.approx(-20e-3 / 60)
    f = io.encode("DAQ_Status", {"OilTemperature": 323.15, "EngineSpeedDaq": 2 * math.pi * 25})
    d = Codec(IO).decode(f)
    assert d.signals["OilTemperature"] == pytest.approx(323.15)
    assert d.signals["EngineSpeedDaq"] == pytest.approx(2 * math.pi * 25)
    f = io.encode("SolenoidDrive", {"Drive": -0.5})
    assert Codec(IO).decode(f).signals["Drive"] == pytest.approx(-0.5)
    assert to_si(1.0, "bar") == 1e5 and from_si(273.15, "degC") == 0.0


def test_missing_signal_is_not_available_and_clamp_counted():
    c = Codec(TRACTOR)
    f = c.encode("WBSD", {"WheelBasedSpeed": 2.5})
    assert f.data[2:6] == b"\xff\xff\xff\xff"
    d = Codec(TRACTOR).decode(f)
    assert d.signals["WheelBasedDistance"] is None and d.signals["WheelBasedSpeed"] == 2.5
    f = c.encode("GNSSPositionRapid", {"Latitude": None, "Longitude": math.radians(10)})
    assert f.data[:4] == bytes.fromhex("FFFFFF7F")  # NMEA 2000 signed n/a 0x7FFFFFFF
    f = c.encode("EHPV_SpoolSetpoint", {"SpoolSetpoint": 0.05})  # 50 mm: beyond the 7 mm
    assert c.clamped["EHPV_SpoolSetpoint"] == 1
    assert Codec(TRACTOR).decode(f).signals["SpoolSetpoint"] == pytest.approx(7e-3)


def test_dm1_19_bit_spn():
    c = Codec(TRACTOR, node="SteeringController")
    f = c.encode("DM1", {"AmberWarningLampStatus": 1, "SPN": 520200, "FMI": 7, "OC": 3})
    # J1939-73 conversion method 4: SPN LSB bytes 3-4, 3 MSB in byte 5 bits 6-8, FMI bits 1-5
    assert f.data[2] == 520200 & 0xFF and f.data[3] == (520200 >> 8) & 0xFF
    assert f.data[4] == (520200 >> 16) << 5 | 7
    d = Codec(TRACTOR).decode(f)
    assert d.signals["SPN"] == 520200 and d.signals["FMI"] == 7 and d.signals["OC"] == 3


def test_unknown_name_is_a_config_error():
    with pytest.raises(ConfigError, match="NoSuchMessage"):
        Codec(TRACTOR).encode("NoSuchMessage", {})
    with pytest.raises(ConfigError, match="NoSuchNode"):
        Codec(TRACTOR, node="NoSuchNode")
    with pytest.raises(ConfigError):
        load_database("/no/such/file.dbc")


def _random_si(m, rng):
    vals = {}
    for s in m.signals:
        raw = int(rng.integers(s.raw_min, s.raw_max + 1))
        vals[s.name] = raw * s.k + s.c
    return vals


@pytest.mark.parametrize("bus", ["tractor", "steering_io"])
def test_round_trip_against_cantools(bus):
    """Encode here, decode with cantools (and back): equal within one step."""
    db = load_database(bus)
    rng = np.random.default_rng(7)
    tx, rx = Codec(db), Codec(db)
    for m in db.messages:
        ref = db.cantools.get_message_by_name(m.name)
        for i in range(200):
            vals = _random_si(m, rng)
            if m.composite_spn:
                vals["SPN"] = int(rng.integers(0, 1 << 19))
            f = tx.encode(m.name, vals, t=i * 1e-3)
            phys = ref.decode(bytes(f.data), decode_choices=False, scaling=True)
            d = rx.decode(f, i * 1e-3)
            assert d is not None, (m.name, rx.rejections)
            for s in m.signals:
                step = s.scale
                want = from_si(vals[s.name], s.unit)
                if s.name in ("SPN", "SPNHigh") and m.composite_spn:
                    continue
                assert phys[s.name] == pytest.approx(want, abs=step * 1.0001), (m.name, s.name)
                assert d.signals[s.name] == pytest.approx(vals[s.name], abs=abs(s.k) * 1.0001)
            # cantools encodes the same payload from the same engineering values
            eng = {k: v for k, v in phys.items()}
            again = ref.encode(eng, scaling=True, padding=True, strict=False)
            assert again == bytes(f.data), m.name
    assert not rx.rejections


def test_wheel_angle_covers_the_inner_wheel_at_full_lock():
    # At the maximum front-axle angle (54 deg) Ackermann puts the inner wheel near 69 deg: the
    # wheel-angle messages must carry it without clamping.
    import math

    from plant.components.steering_linkage import wheel_angles
    from plant.params import load_params

    p = load_params()
    c = Codec(load_database("tractor"), node="WheelAngleSensorLeft")
    track, wb = p["linkage.track_width"], p["linkage.wheelbase"]
    inner, _outer = wheel_angles(p["linkage.max_angle"], track, wb)
    assert math.degrees(abs(inner)) > 60.0
    for name in ("WheelAngleLeft", "WheelAngleRight"):
        msg = c.encode(name, {"WheelAngle": inner, "SensorStatus": 0})
        d = Codec(load_database("tractor")).decode(msg, 0.0)
        assert d is not None and d["WheelAngle"] == pytest.approx(inner, abs=math.radians(0.003))
    assert sum(c.clamped.values()) == 0


def test_raw_field_values_for_the_reserved_codes():
    c = Codec(load_database("tractor"), node="SteeringController")
    msg = c.encode("GuidanceMachineStatus", {"ExitReasonCode": 5}, raw={"ExitReasonCode": 62})
    assert msg.data[4] & 0x3F == 62
    assert Codec(load_database("tractor")).decode(msg, 0.0)["ExitReasonCode"] is None  # error
    with pytest.raises(ConfigError, match="ExitReasonCode: raw value 64"):
        c.encode("GuidanceMachineStatus", {}, raw={"ExitReasonCode": 64})
    with pytest.raises(ConfigError, match="no signal 'Nope'"):
        c.encode("GuidanceMachineStatus", {}, raw={"Nope": 1})
    # a protected message: the checksum covers the raw value
    m = c.encode("WheelAngleLeft", {"WheelAngle": 0.1}, raw={"SensorStatus": 3})
    d = Codec(load_database("tractor")).decode(m, 0.0)
    assert d is not None and d["SensorStatus"] is None  # n/a, and the checksum still holds
