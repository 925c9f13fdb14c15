"""The paper's test matrix and timings: one table, and the shipped scenarios agree with it."""

import math

import pytest

from plant.paper_matrix import CLOSED_LOOP, FIELD_RECORD, RAMPS, field_cases
from tools.bench.diagnose import paper_matrix
from tools.cosim.demo import paper_cases
from tools.cosim.field_runs import parse_scenario
from tools.cosim.scenario import load_scenario


def test_eighteen_cases_in_the_study_order_for_every_consumer():
    cases = field_cases()
    assert len(cases) == 18 and len(set(cases)) == 18
    assert [(sc.ramp["rate_rad_s"], sc.ramp["target_deg"]) for sc in paper_cases()] == [
        (rate, deg) for _, rate, deg, _ in cases
    ]
    assert [(c.rpm, c.rate, c.direction) for c in paper_matrix()] == [
        (rpm, rate, d) for rpm, rate, _, d in cases
    ]


@pytest.mark.parametrize(
    "name", ["paper_900_016_left", "paper_1400_021_left", "paper_2200_026_right"]
)
def test_shipped_paper_scenarios_are_closed_loop_cases(name):
    sc = load_scenario(name)
    rate, deg = sc.ramp["rate_rad_s"], sc.ramp["target_deg"]
    assert (rate, deg) in RAMPS
    assert sc.engage_s == CLOSED_LOOP.engage_s
    assert sc.duration == pytest.approx(CLOSED_LOOP.duration(deg, rate), abs=0.005)


def test_a_field_record_holds_for_its_own_time_not_the_closed_loop_one():
    case = parse_scenario("paper:1400:0.21:left")
    ramp = math.radians(38.0) / 0.21
    assert case.duration == pytest.approx(FIELD_RECORD.engage_s + ramp + FIELD_RECORD.hold_s)
    assert case.duration != pytest.approx(CLOSED_LOOP.duration(38.0, 0.21))
