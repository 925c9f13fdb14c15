"""Paper Fig. 6/7: priority-valve control flow, full-stroke points, CF vs oil temperature."""

import itertools

import pytest

from plant import paper_runs as pt
from plant.params import load_params
from tools.cli import main


@pytest.fixture(scope="module")
def report():
    return pt.priority_report(load_params(), speed_step=200.0)


@pytest.mark.parametrize(("spool", "paper_rpm"), [("25", 2091), ("50", 2494), ("75", 2697)])
def test_full_stroke_points_within_5_percent(report, spool, paper_rpm):
    assert report["full_stroke_rpm"][spool] == pytest.approx(paper_rpm, rel=0.05)


def test_smaller_opening_reaches_full_stroke_first(report):
    fs = report["full_stroke_rpm"]
    assert fs["25"] < fs["50"] < fs["75"]


def test_control_flow_rises_with_engine_speed(report):
    for s in pt.PRIORITY_OPENINGS:
        q = [r["control_flow_lpm"] for r in report["flow_vs_speed"] if r["spool_pct"] == s]
        assert all(b >= a - 0.05 for a, b in itertools.pairwise(q))
        assert q[-1] > q[0]


def test_control_flow_against_oil_temperature(report):
    q = {r["oil_temp_c"]: r["control_flow_lpm"] for r in report["flow_vs_temperature"]}
    assert q[40.0] == pytest.approx(24.33, rel=0.02)
    assert q[100.0] == pytest.approx(25.4, rel=0.02)
    assert q[100.0] - q[80.0] <= 0.15
    assert q[100.0] > q[40.0] > q[20.0]
    assert q[60.0] - q[20.0] > 0.5 * (q[100.0] - q[20.0])  # most of the rise below 60 C


def test_priority_command_json_shape(capsys):
    assert main(["priority", "--json", "--speed-step", "1100"]) == 0
    import json

    rep = json.loads(capsys.readouterr().out)
    assert set(rep) == {"full_stroke_rpm", "flow_vs_speed", "flow_vs_temperature"}
    assert set(rep["full_stroke_rpm"]) == {"25", "50", "75"}
    assert set(rep["flow_vs_speed"][0]) == {"engine_rpm", "spool_pct", "control_flow_lpm"}
    assert set(rep["flow_vs_temperature"][0]) == {"oil_temp_c", "control_flow_lpm"}
