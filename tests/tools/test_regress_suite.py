"""Firmware regression suite: golden traces, tolerances, readable diffs, a gain change caught."""

import json

import pytest

from tools.cli import main
from tools.cosim.regress import GOLDEN_DIR, SUITE, compare, read_golden, run_suite, write_golden

NAME = "paper_900_016_left"


@pytest.fixture(scope="module")
def golden(tmp_path_factory):
    d = tmp_path_factory.mktemp("golden")
    doc = run_suite([NAME], update=True, golden_dir=d)
    assert doc["passed"] == 1
    return d


def test_golden_file_is_compact(golden):
    path = golden / f"{NAME}.npz"
    assert path.stat().st_size < 60_000
    meta, chans = read_golden(path)
    assert len(meta["sha256"]) == 64
    assert chans["front_axle_angle"].size == meta["n"]


def test_rerun_passes_bit_identical(golden):
    doc = run_suite([NAME], golden_dir=golden)
    assert doc["failed"] == []
    assert doc["details"][NAME]["bit_identical"]


def test_changing_one_firmware_gain_is_caught(golden):
    doc = run_suite(
        [NAME], golden_dir=golden, firmware_extra={"steering_angle_loop": {"kp": 0.006}}
    )
    assert doc["failed"] == [NAME]
    diffs = doc["details"][NAME]["diffs"]
    assert any(d.startswith("front_axle_angle") or d.startswith("spool_position") for d in diffs)
    assert "tolerance" in diffs[0]


def test_missing_golden_fails(tmp_path):
    from tools.cosim.engine import run_scenario
    from tools.cosim.scenario import paper_case

    res = run_scenario(paper_case(900.0, 0.16, 16.0, "left"))
    r = compare("nothing_here", res, tmp_path)
    assert not r["ok"] and "no golden file" in r["diffs"][0]
    write_golden("x", res, tmp_path)
    assert compare("x", res, tmp_path)["ok"]


def test_shipped_golden_files_cover_the_suite():
    for name in SUITE:
        assert (GOLDEN_DIR / f"{name}.npz").is_file(), name


def test_cli_regress_json_on_shipped_golden(capsys):
    rc = main(["regress", "--json", "--scenario", NAME, "--scenario", "fault_lvdt_timeout"])
    out = capsys.readouterr().out
    doc = json.loads(out)
    assert doc == {"scenarios": 2, "passed": 2, "failed": []}
    assert rc == 0


def test_cli_regress_unknown_scenario_is_one_line_error(capsys):
    assert main(["regress", "--scenario", "nope"]) == 2
    assert "nope" in capsys.readouterr().err


def test_cli_fails_with_a_readable_diff(golden, tmp_path, capsys):
    import numpy as np

    with np.load(golden / f"{NAME}.npz") as z:
        arrays = {k: z[k] for k in z.files}
    d = arrays["front_axle_angle"].copy()
    d[len(d) // 2] += 1000  # 0.01 rad step in the stored angle from mid-run on
    arrays["front_axle_angle"] = d
    np.savez_compressed(tmp_path / f"{NAME}.npz", **arrays)
    rc = main(["regress", "--scenario", NAME, "--golden-dir", str(tmp_path)])
    out = capsys.readouterr().out
    assert rc == 1
    assert "FAILED" in out and "front_axle_angle: max |diff|" in out and "tolerance" in out
