"""Paper Fig. 8 / Table 8: EHPV spool step responses at 900/1400/2200 rpm."""

import json
import math

import pytest

from plant import paper_runs as pt
from plant.params import load_params
from tools.cli import main


@pytest.fixture(scope="module")
def cases():
    rep = pt.step_report(load_params())
    return {(c["engine_rpm"], c["spool_pct"]): c for c in rep["cases"]}


def _os(cases, rpm, spool, what="flow"):
    return cases[(rpm, spool)][what]["overshoot_pct"]


def test_flow_overshoot_minimal_at_idle(cases):
    for s in pt.STEP_OPENINGS:
        assert _os(cases, 900.0, s) <= 5.0


def test_flow_overshoot_above_5_percent_at_1400_in_two_of_three(cases):
    assert sum(_os(cases, 1400.0, s) > 5.0 for s in pt.STEP_OPENINGS) >= 2


@pytest.mark.parametrize("spool", pt.STEP_OPENINGS)
def test_flow_overshoot_at_least_12_percent_at_2200(cases, spool):
    assert _os(cases, 2200.0, spool) >= 12.0


def test_pressure_overshoot_above_flow_overshoot_in_most_cases(cases):
    above = sum(_os(cases, *k, "pressure") > _os(cases, *k) for k in cases)
    assert above > len(cases) / 2


def test_largest_power_overshoot_near_the_paper(cases):
    assert 35.0 <= max(_os(cases, *k, "power") for k in cases) <= 55.0


def _t(v):
    return math.inf if v is None else v


@pytest.mark.parametrize("spool", [50.0, 75.0])
def test_rise_falls_and_settling_grows_with_engine_speed(cases, spool):
    rise = [_t(cases[(r, spool)]["flow"]["rise_time_s"]) for r in pt.STEP_SPEEDS]
    settle = [_t(cases[(r, spool)]["flow"]["settling_time_s"]) for r in pt.STEP_SPEEDS]
    assert rise[0] > rise[1] > rise[2]
    assert settle[0] < settle[1] < settle[2]


def test_steady_state_flow_grows_with_opening(cases):
    for rpm in pt.STEP_SPEEDS:
        q = [cases[(rpm, s)]["flow"]["steady_state"] for s in pt.STEP_OPENINGS]
        assert q[0] < q[1] < q[2] <= 25.5


def test_step_command_json_shape(capsys, tmp_path):
    png = tmp_path / "step.png"
    assert main(["step", "--json", "--plot", str(png)]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert len(rep["cases"]) == 9 and png.stat().st_size > 10000
    c = rep["cases"][0]
    assert set(c) == {"engine_rpm", "spool_pct", "flow", "pressure", "power"}
    assert set(c["flow"]) == {"rise_time_s", "settling_time_s", "overshoot_pct", "steady_state"}
