"""The plant in the paper's field test (stationary tractor, angle ramps): power and opening."""

import pytest

from plant import paper_runs as pt
from plant.paper_matrix import PLANT_RAMP, RAMPS
from plant.params import load_params


@pytest.fixture(scope="module")
def runs():
    p = load_params()
    return {
        (rpm, tgt): pt.field_ramp(p, rpm, tgt, rate, hold=PLANT_RAMP.hold_s)
        for rpm in (900.0, 2200.0)
        for rate, tgt in RAMPS
    }


def test_power_in_the_paper_field_range(runs):
    # paper: maximum 235-1084 W, mean 139-438 W over the conditions (tolerance 20 %)
    maxima = [r["max_power_w"] for r in runs.values()]
    means = [r["mean_power_w"] for r in runs.values()]
    assert min(maxima) >= 0.8 * 235 and max(maxima) <= 1.2 * 1084
    assert min(means) >= 0.8 * 139 and max(means) <= 1.2 * 438
    assert max(maxima) > 2.5 * min(maxima)  # grows strongly from 16 deg/0.16 to 54 deg/0.26


def test_spool_opening_below_half_and_target_reached(runs):
    for (_, tgt), r in runs.items():
        assert r["max_opening"] < 0.5
        assert r["final_angle_deg"] == pytest.approx(tgt, abs=1.0)
