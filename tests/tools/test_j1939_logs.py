"""Logs as users have them, through the J1939 layer: a capture-like candump file (comments,
can0/slcan0, unknown PGNs, fast-packet and TP frames) replayed into the firmware, the monitor
on a multi-DTC DM1, ASC absolute times, TRC, channel names kept through numbered formats."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import can
import pytest

from dbc.dm1 import PGN_DM1, Dtc, encode_dm1
from dbc.fast_packet import encode_gnss_position_data, fast_packet_frames
from dbc.transport import Transport
from tools.cli import main
from tools.data.can_log import read_log, write_log
from tools.data.log_formats import CandumpReader, format_of, parse_map

ROOT = Path(__file__).resolve().parents[2]
LAT, LON = 48.137154321987654, 11.575382198765432  # deg, more digits than 1e-7 deg frames carry
T0 = 1765000000.0
DTCS = [Dtc(520192, 9, 2), Dtc(1807, 9, 1), Dtc(190, 9, 5)]


def _line(m: can.Message) -> str:
    cid = f"{m.arbitration_id:08X}" if m.is_extended_id else f"{m.arbitration_id:03X}"
    return f"({m.timestamp:.6f}) {m.channel} {cid}#{bytes(m.data).hex().upper()}"


def capture_lines() -> list[str]:
    """A capture as candump -l writes it, with a header someone added, on two interfaces."""
    lines = [
        "# candump -l can0 slcan0, field test 2026-03-02, tractor bus + NMEA 2000 GPS",
        "# slcan0: GPS receiver on the implement bus",
        "",
    ]
    tp = Transport(0x00, channel="can0")  # the engine's DM1 with three DTCs, by BAM
    frames: list[can.Message] = list(tp.send(PGN_DM1, encode_dm1(DTCS, (0, 1, 0, 0)), 0, 255, 0))
    t = 0.0
    while tp.busy:
        t += 0.05
        frames += tp.poll(t)
    for k in range(20):  # 2 s of traffic
        tk = 0.1 * k
        frames.append(
            can.Message(
                timestamp=tk + 0.001, arbitration_id=0x18FEF100, data=bytes(8), channel="can0"
            )
        )  # CCVS: no DBC message
        frames.append(
            can.Message(
                timestamp=tk + 0.002, arbitration_id=0x09F11301, data=bytes(8), channel="slcan0"
            )
        )  # 127251 rate of turn
        data = encode_gnss_position_data(LAT + 1e-7 * k, LON, 520.0, sid=k, time_s=tk)
        for i, f in enumerate(fast_packet_frames(129029, data, 0x1C, seq=k % 8)):
            f.timestamp, f.channel = tk + 0.003 + 1e-4 * i, "slcan0"
            frames.append(f)
    frames.sort(key=lambda m: m.timestamp)
    for m in frames:
        m.timestamp += T0
        m.channel = m.channel or "can0"
        lines.append(_line(m))
    lines.insert(10, "this line is not a frame")
    return lines


@pytest.fixture
def capture(tmp_path) -> Path:
    p = tmp_path / "field_capture.txt"
    p.write_text("\n".join(capture_lines()) + "\n")
    return p


def _tools(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "tools", *args], cwd=ROOT, capture_output=True, text=True,
        env={"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin"}, timeout=300,
    )  # fmt: skip


def test_j1939_capture_replayed_into_the_firmware_gives_it_the_fast_packet_gnss_position(capture):
    r = _tools("replay", str(capture), "--map", "can0=tractor,slcan0=tractor",
               "--node", "firmware", "--fast")  # fmt: skip
    assert r.returncode == 0, r.stderr
    doc = json.loads(r.stdout.strip().splitlines()[-1])
    assert doc["channels"] == {"tractor": doc["channels"]["tractor"]}
    gnss = doc["gnss"]
    assert gnss["fixes"] == {"129029": 20}
    last = gnss["last"]
    assert last["pgn"] == 129029
    assert math.degrees(last["lat_rad"]) == pytest.approx(LAT + 19e-7, abs=1e-12)
    assert math.degrees(last["lon_rad"]) == pytest.approx(LON, abs=1e-12)
    dm1 = doc["peer_dm1"]["0x00"]
    assert [(d["spn"], d["fmi"], d["oc"]) for d in dm1["dtcs"]] == [(520192, 9, 2), (1807, 9, 1),
                                                                    (190, 9, 5)]  # fmt: skip


def test_j1939_replay_without_a_map_says_how_to_give_one(capture, capsys):
    assert main(["replay", str(capture), "--node", "firmware", "--fast"]) == 0
    out = capsys.readouterr()
    assert "--map can0=tractor" in out.err
    assert json.loads(out.out.strip().splitlines()[-1])["gnss"]["fixes"] == {}
    assert main(["replay", str(capture), "--node", "firmware", "--map", "can0=trac"]) == 2


def test_j1939_monitor_json_on_a_log_shows_the_reassembled_dtc_list(capture, capsys):
    args = ["monitor", "--log", str(capture), "--map", "can0=tractor,slcan0=tractor", "--json"]
    assert main(args) == 0
    doc = json.loads(capsys.readouterr().out)
    dm1 = doc["messages"]["DM1"]
    assert dm1["via"] == {"bam": 1} and dm1["sources"] == ["0x00"]
    assert dm1["content"]["lamps"]["amber_warning"] == 1
    assert [(d["spn"], d["fmi"], d["oc"]) for d in dm1["content"]["dtcs"]] == [
        (520192, 9, 2), (1807, 9, 1), (190, 9, 5)
    ]  # fmt: skip
    pos = doc["messages"]["PGN 129029"]
    assert pos["count"] == 20 and pos["via"] == {"fast_packet": 20}
    assert math.degrees(pos["content"]["lat"]) == pytest.approx(LAT + 19e-7, abs=1e-12)
    assert doc["unknown"]["tractor"]["0x18FEF100"] == 20


def test_j1939_monitor_json_keeps_gnss_radians_at_full_precision(tmp_path, capsys):
    from dbc import Codec

    c = Codec("tractor", node="GNSSReceiver")
    lat = math.radians(LAT)
    m = c.encode("GNSSPositionRapid", {"Latitude": lat, "Longitude": math.radians(LON)}, T0)
    m.channel = "can1"
    p = tmp_path / "gps.log"
    write_log(p, [m])
    assert main(["monitor", "--log", str(p), "--map", "can1=tractor", "--json"]) == 0
    got = json.loads(capsys.readouterr().out)["messages"]["GNSSPositionRapid"]["last"]["Latitude"]
    # the frame's 1e-7 deg step is 1.7e-9 rad: 6 decimals of a radian (1e-6, 6 m) would lose it
    assert got == pytest.approx(lat, abs=2e-9) and round(got, 6) != got


def test_j1939_candump_reader_skips_comments_any_suffix_and_counts_non_frames(capture, tmp_path):
    assert format_of(capture) == "candump"
    r = CandumpReader(capture)
    msgs = list(r)
    assert r.skipped == 1 and r.first_skipped == 11
    assert {m.channel for m in msgs} == {"can0", "slcan0"}
    odd = tmp_path / "capture.dump"
    odd.write_text("# nothing but a comment\n  can0  18FEF100   [8]  00 01 02 03 04 05 06 07\n")
    (m,) = read_log(odd, channel_map=parse_map("can0=tractor"))
    assert m.channel == "tractor" and bytes(m.data) == bytes(range(8)) and m.is_extended_id
    with pytest.raises(Exception, match="--format"):
        format_of(tmp_path / "x.bin") if (tmp_path / "x.bin").write_text("zz") else None


def test_j1939_asc_absolute_times_exact_and_bus_names_kept(tmp_path):
    times = [T0 + 0.010, T0 + 0.0105, T0 + 0.999, T0 + 1.007]
    chans = ["tractor", "steering_io", "implement", "tractor"]
    msgs = [
        can.Message(timestamp=t, arbitration_id=0x18FECA13 + k, data=bytes([k]), channel=ch)
        for k, (t, ch) in enumerate(zip(times, chans, strict=True))
    ]
    for suffix in (".asc", ".blf", ".trc"):
        p = tmp_path / f"run{suffix}"
        write_log(p, [can.Message(**_kw(m)) for m in msgs])
        back = list(read_log(p))
        assert [m.channel for m in back] == chans, suffix
        assert [m.arbitration_id for m in back] == [m.arbitration_id for m in msgs]
        if suffix != ".trc":  # TRC 2.1 stores times relative to its start
            assert [m.timestamp for m in back] == pytest.approx(times, abs=2e-6), suffix
    head = (tmp_path / "run.asc").read_text().splitlines()[0]
    assert head.split()[4].endswith(".010"), head  # zero-padded milliseconds


def _kw(m: can.Message) -> dict:
    return {"timestamp": m.timestamp, "arbitration_id": m.arbitration_id,
            "is_extended_id": True, "data": m.data, "channel": m.channel}  # fmt: skip
