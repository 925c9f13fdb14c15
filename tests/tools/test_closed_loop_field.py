"""Field runs closed over CAN: AB line and 30 m curve with 2 cm GNSS noise, external guidance."""

import pytest

from tools.cosim.engine import run_scenario
from tools.cosim.run_metrics import path_metrics, run_metrics
from tools.cosim.scenario import load_scenario


@pytest.fixture(scope="module")
def ab_line():
    return run_scenario(load_scenario("ab_line"))


def test_ab_line_converges_within_30_m_and_holds_5_cm(ab_line):
    m = path_metrics(ab_line.scenario, ab_line.trace)
    assert m["initial_xte_m"] == pytest.approx(1.0, abs=0.01)
    assert m["convergence_distance_m"] <= 30.0, m
    assert m["xte_rms_m"] <= 0.05, m
    hist = ab_line.firmware["history"]
    assert [h[2] for h in hist] == ["READY", "ENGAGED"], hist


def test_ab_line_run_json_has_the_figures(ab_line):
    doc = run_metrics(ab_line)
    assert doc["scenario"] == "ab_line"
    assert set(doc["metrics"]) >= {"convergence_distance_m", "xte_rms_m", "xte_max_m"}
    assert doc["safety"]["trips"] == 0


def test_curve_30m_holds_10_cm():
    res = run_scenario(load_scenario("curve_30m"))
    m = path_metrics(res.scenario, res.trace)
    assert m["xte_rms_m"] <= 0.10, m
    assert [h[2] for h in res.firmware["history"]] == ["READY", "ENGAGED"]


def test_external_guidance_command_steers_onto_the_line():
    res = run_scenario(load_scenario("guidance_ab_line"))
    m = path_metrics(res.scenario, res.trace)
    assert [h[2] for h in res.firmware["history"]] == ["READY", "ENGAGED"]
    assert m["convergence_distance_m"] <= 40.0, m
    assert m["xte_rms_m"] <= 0.10, m
