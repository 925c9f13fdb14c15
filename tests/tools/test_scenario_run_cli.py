"""``ehpv run``: a scenario file in, figures out (text and JSON), a plot, one-line errors."""

import json

from tools.cli import main
from tools.cosim.scenario import SCENARIO_DIR


def test_run_fault_scenario_json_and_plot(tmp_path, capsys):
    png = tmp_path / "run.png"
    rc = main(["run", str(SCENARIO_DIR / "fault_lvdt_timeout.toml"), "--json", "--plot", str(png)])
    assert rc == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["scenario"] == "fault_lvdt_timeout"
    assert doc["safety"]["first_trip"]["reason"] == "LVDT_TIMEOUT"
    assert doc["safety"]["cutoff_closed_at_plant_s"] is not None
    assert set(doc["metrics"]) >= {"max_power_w", "angle_error_deg"}
    assert len(doc["trace_sha256"]) == 64
    assert png.stat().st_size > 10_000


def test_run_by_shipped_name_text_output(capsys):
    assert main(["run", "paper_900_016_left"]) == 0
    out = capsys.readouterr().out
    assert "READY -> ENGAGED" in out and "angle_error_deg" in out


def test_run_missing_file_is_one_line_error(capsys):
    assert main(["run", "no/such/scenario.toml"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "not found" in err[0]
