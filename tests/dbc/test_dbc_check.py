"""``ehpv dbc check``: lint problems are found, the shipped buses stay under 50 %."""

from __future__ import annotations

import json

from dbc.lint import check_database
from tools.bench.can import frame_mix, measure
from tools.cli import main

BAD_DBC = """VERSION ""

NS_ :

BS_:

BU_: A B

BO_ 2364540158 Overlap: 8 A
 SG_ One : 0|16@1+ (0.5,0) [0|100] "rpm" B
 SG_ Two : 8|8@1+ (1,0) [0|255] "" B
 SG_ NoUnit : 16|8@1+ (0.1,0) [0|25] "" B
 SG_ NoRange : 24|8@1+ (1,0) [0|0] "" B
 SG_ Huge : 32|8@1+ (1,0) [0|1000] "" B

BO_ 2382364672 EdpSet: 8 A
 SG_ X : 0|8@1+ (1,0) [0|250] "" B

BO_ 2364540415 Fast: 8 A
 SG_ Y : 0|8@1+ (1,0) [0|250] "furlong" B

BA_DEF_  "Baudrate" INT 10000 1000000;
BA_DEF_ BU_  "NmStationAddress" INT 0 255;
BA_DEF_ BO_  "GenMsgCycleTime" INT 0 65535;
BA_DEF_ BO_  "VFrameFormat" ENUM  "StandardCAN","ExtendedCAN","reserved","J1939PG";
BA_DEF_DEF_  "Baudrate" 250000;
BA_DEF_DEF_  "GenMsgCycleTime" 0;
BA_DEF_DEF_  "VFrameFormat" "StandardCAN";
BA_ "Baudrate" 250000;
BA_ "NmStationAddress" BU_ A 5;
BA_ "GenMsgCycleTime" BO_ 2364540415 1;
BA_ "VFrameFormat" BO_ 2364540415 3;
"""


def test_shipped_databases_are_clean_and_under_half_load(capsys):
    assert main(["dbc", "check", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    buses = {b["name"]: b for b in out["buses"]}
    assert set(buses) == {"tractor", "steering_io"}
    for b in buses.values():
        assert set(b) >= {"name", "bitrate", "load_pct", "messages", "problems"}
        assert b["problems"] == [] and 0 < b["load_pct"] <= 50.0
    assert buses["tractor"]["bitrate"] == 250_000 and buses["steering_io"]["bitrate"] == 10**6
    # 6 messages at 10 ms, 160 bits each at 250 kbit/s: 6 x 6.4 %, plus the slow ones
    assert 38.4 < buses["tractor"]["load_pct"] < 45


def test_lint_finds_each_problem(tmp_path):
    p = tmp_path / "bad.dbc"
    p.write_text(BAD_DBC)
    r = check_database(p)
    text = "\n".join(r.problems)
    assert "Overlap.Two: overlaps One" in text
    assert "Overlap.NoUnit: scaled signal without a unit" in text
    assert "Overlap.NoRange: no [min|max] range" in text
    assert "Overlap.Huge: range [0|1000] not representable" in text
    assert "Overlap (0xCF004FE): no GenMsgCycleTime" in text
    assert "without VFrameFormat J1939PG" in text
    assert "EdpSet (0xE000000): EDP bit set" in text
    assert "unit 'furlong' unknown" in text
    assert "id source address 0xFF but A is 0x05" in text
    assert r.load_pct > 50  # the 1 ms frame alone is 64 % of 250 kbit/s


def test_check_exit_status_and_text(tmp_path, capsys):
    p = tmp_path / "bad.dbc"
    p.write_text(BAD_DBC)
    assert main(["dbc", "check", str(p)]) == 1
    out = capsys.readouterr().out
    assert "problem(s)" in out and "worst-case bus load" in out
    assert main(["dbc", "check", str(tmp_path / "none.dbc")]) == 2


def test_bench_can_mix_and_figure():
    mix = frame_mix()
    assert len(mix) == 3775  # one second of the shipped schedule
    res = measure(frames=3000, repeats=1)
    assert res["rejected"] == 0 and 0 < res["us_per_frame"] < 100
